"""Linear time-invariant tools: LMIs, realisations, passivity, stability, Z-width.

This layer imports nothing of vtc_drake: it works on state-space models and transfer
functions of any origin.
"""

from analysis.lti.device_bounds import (
    abbott_okamura_bound,
    colgate_bound,
    delay_bound,
    delay_bounds,
    device_loop,
    estimator_tf,
    exact_damping_bound,
    filtered_bound,
    filtered_bound_sufficient,
    lowpass_tf,
    port_damping,
    stability_limit_low_frequency,
    stable_stiffness_intervals,
)

__all__ = [
    "abbott_okamura_bound",
    "colgate_bound",
    "delay_bound",
    "delay_bounds",
    "device_loop",
    "estimator_tf",
    "exact_damping_bound",
    "filtered_bound",
    "filtered_bound_sufficient",
    "lowpass_tf",
    "port_damping",
    "stability_limit_low_frequency",
    "stable_stiffness_intervals",
]
