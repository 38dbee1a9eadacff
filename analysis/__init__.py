"""Formal analysis of the sampled-data haptic loop (passivity, stability, equilibria)."""

import vtc_drake  # noqa: F401,E402  (first: one BLAS thread before numpy loads)
from analysis.lti.observer_design import chen_condition, design_observer, simulate_error_dynamics
from analysis.sampled_loop.equilibrium import (
    Equilibrium,
    LoopStateMap,
    constant_human_scenario,
    find_equilibrium,
)
from analysis.sampled_loop.linearize import (
    LoopJacobians,
    lifted_port_model,
    linearize_loop,
    nonlinear_response,
    period_map_jacobian,
    reduce_inert,
)
from analysis.sampled_loop.loop_export import load_loop, save_loop
from analysis.sampled_loop.loop_passivity import (
    colgate_index,
    environment_tf,
    human_stiffness_boundary,
    loop_stability,
    minimal_realization,
    port_passivity_index,
    robust_stability,
)

__all__ = [
    "Equilibrium",
    "LoopJacobians",
    "LoopStateMap",
    "chen_condition",
    "colgate_index",
    "constant_human_scenario",
    "design_observer",
    "environment_tf",
    "find_equilibrium",
    "human_stiffness_boundary",
    "lifted_port_model",
    "linearize_loop",
    "load_loop",
    "loop_stability",
    "minimal_realization",
    "nonlinear_response",
    "period_map_jacobian",
    "port_passivity_index",
    "reduce_inert",
    "robust_stability",
    "save_loop",
    "simulate_error_dynamics",
]
