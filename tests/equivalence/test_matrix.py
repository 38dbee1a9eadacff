"""One equivalence matrix: every way of building the loop (``build_diagram``'s two choices,
``continuous`` and ``servo``) against the reference (Python LeafSystems, modular servo), on one
list of scenarios covering both couplings, the C terms, a wrong device estimate, the
continuous and sampled observers, saturation with and without wind-up, a force-profile human,
a moving start, several walls, 3 joints, a 7-joint URDF arm, and objects (the closed forms of
a planar chain, and SceneGraph's query).

The same equations run every way (``vtc_drake.servo.equations`` plain or compiled; the compiled
continuous half's expressions from the same model functions), so runs agree to rounding and
integration tolerance. The hand is the one exception: the compiled human replays its
trajectory as a C2 spline through samples at the period (the reference evaluates it exactly).
"""

from __future__ import annotations

import functools

import numpy as np
import pytest

from vtc_drake.config import Box, make_human, with_coupling
from vtc_drake.scenarios import (
    contact_task,
    get_scenario,
    inertia_scaling,
    n_joint_contact_task,
    saturation,
)
from vtc_drake.errors import ConfigError
from vtc_drake.loop.diagram import build_diagram, build_loop, initialize_context
from vtc_drake.loop.simulate import collect_result, make_simulator
from vtc_drake.plan import resolve_choices, symbolic_supported


def _cases():
    true_force = contact_task("transparent")
    true_force.coupling.human_force = "true"
    terms = contact_task("transparent")
    terms.coupling.coupling_terms = True
    terms.device.inertia_estimate_scale = 0.7
    moving = contact_task("transparent")
    moving.device.inertia_estimate_scale = 0.7
    moving.device.v0 = [0.1, -0.2]
    cont = contact_task("transparent")
    cont.observer.sampling = "continuous"
    force = contact_task("vc")
    force.human = make_human("force", waypoints=[[0.0, 0.0, 0.0], [0.5, 0.15, -0.02],
                                                 [1.2, 0.15, -0.02]])
    three = n_joint_contact_task(3, coupling="transparent")
    three.walls.append(type(three.walls[0])(joint=1, position=-0.01, side=-1))
    tip = get_scenario("tip-wall")
    tip.coupling = with_coupling(tip.coupling, "transparent")
    # the elbow's obstacle as a box: SceneGraph's query (the sphere takes the closed forms)
    box = get_scenario("elbow-contact")
    ball = box.objects[0]
    box.objects = [Box(name="block", size=[0.2, 0.2, 0.2], pose=ball.pose,
                       point_contact_stiffness=ball.point_contact_stiffness)]
    return {
        "vc": contact_task("vc"),
        "transparent": contact_task("transparent"),
        "transparent-true-force": true_force,
        "transparent-C-terms-estimate-0.7": terms,
        "transparent-estimate-0.7-moving-start": moving,
        "transparent-continuous-observer": cont,
        "saturation-windup": saturation(False),
        "saturation-antiwindup": saturation(True),
        "inertia-eta-0.65": inertia_scaling(0.65),
        "force-human": force,
        "3-joint-two-walls": three,
        "7-joint-urdf": n_joint_contact_task(model_file="arm7.urdf"),
        "elbow-contact-sphere": get_scenario("elbow-contact").validate(),
        "tip-wall-transparent": tip.validate(),
        "elbow-contact-box-scenegraph": box.validate(),
    }


CASES = list(_cases())
CHOICES = [("compiled", "modular"), ("compiled", "fused"), ("plant", "modular"),
           ("plant", "fused"), ("reference", "fused")]
DURATION = {"7-joint-urdf": 0.7}


def applicable(case: str, continuous: str, servo: str) -> bool:
    """Every case with the compiled continuous half where it exists (closed-form chains,
    n <= 3); the plant device and the reference continuous half with the fused servo on one
    planar case and the URDF arm (their runs are the long ones)."""
    if continuous == "compiled":
        return symbolic_supported(_cases()[case])
    return case in ("transparent", "7-joint-urdf")


PAIRS = [(case, choice) for case in CASES for choice in CHOICES if applicable(case, *choice)]
KEYS = ("q_device", "qd_device", "q_proxy", "v_proxy", "tau_device", "tau_device_cmd",
        "tau_proxy", "f_env", "f_human", "f_human_est", "proxy_energy")


@functools.lru_cache(maxsize=None)
def run(case: str, continuous: str, servo: str):
    s = _cases()[case]
    s = s.replace(duration=DURATION.get(case, 1.5))
    built = build_loop(s, continuous=continuous, servo=servo)
    d = built.diagram
    sim = make_simulator(d, s)
    initialize_context(d, sim.get_mutable_context(), s)
    sim.Initialize()
    sim.AdvanceTo((s.num_ticks + 1) * s.period)
    return collect_result(built, sim.get_context(), s.num_ticks, 0.0)


@pytest.mark.parametrize(("case", "choice"), PAIRS,
                         ids=[f"{c}-{'-'.join(ch)}" for c, ch in PAIRS])
def test_every_way_of_building_the_loop_gives_the_reference_run(case, choice):
    ref = run(case, "reference", "modular")
    got = run(case, *choice)
    # same continuous half: the discrete half to rounding; another one: integration tolerance
    # (and for the compiled hand, its spline)
    exact = choice[0] == "reference"
    tol = 1e-9 if exact else 1e-7
    for key in KEYS:
        a, b = getattr(ref, key), getattr(got, key)
        assert np.abs(a - b).max() <= tol * max(1.0, np.abs(a).max()), key
    for k in ref.energy:
        assert np.abs(ref.energy[k] - got.energy[k]).max() <= tol * max(
            1.0, np.abs(ref.energy[k]).max()), k
    assert np.abs(ref.q_device).max() > 1e-3  # something happened
    if ref.contact.any():
        # the same contact ticks (an onset a tick early or late would be a different run)
        assert (ref.contact != got.contact).sum() <= (0 if exact else 2)


@pytest.mark.parametrize("case", [c for c in CASES if symbolic_supported(_cases()[c])])
def test_fused_and_modular_servos_agree_to_rounding_on_the_same_continuous_half(case):
    a, b = run(case, "compiled", "modular"), run(case, "compiled", "fused")
    for key in KEYS:
        x, y = getattr(a, key), getattr(b, key)
        assert np.abs(x - y).max() <= 1e-9 * max(1.0, np.abs(x).max()), key
    np.testing.assert_array_equal(a.contact, b.contact)


def test_the_choices_are_named_and_checked():
    s = n_joint_contact_task(model_file="arm7.urdf", duration=0.05)
    assert resolve_choices(s, "fast") == ("plant", "fused")
    assert resolve_choices(contact_task("vc"), "fast") == ("compiled", "fused")
    assert resolve_choices(contact_task("vc"), "python") == ("reference", "modular")
    with pytest.raises(ConfigError, match="backend='symbolic'"):
        build_diagram(s, backend="symbolic")
    with pytest.raises(ConfigError, match="servo='x' must be one of"):
        build_diagram(contact_task("vc"), servo="x")
    with pytest.raises(ConfigError, match="continuous='x' must be one of"):
        build_diagram(contact_task("vc"), continuous="x")
