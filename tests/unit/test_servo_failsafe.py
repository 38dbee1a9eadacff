"""The servo tick fails safe: a non-finite encoder reading, force or state, or a non-finite
result, gives zero torque and holds the state, with a fault code the caller can read (an
exception when asked); a sample of the wrong length is an error naming it."""

from __future__ import annotations

import functools

import numpy as np
import pytest

from vtc_drake.scenarios import contact_task, n_joint_contact_task
from vtc_drake.errors import ConfigError
from vtc_drake.loop.diagram import build_diagram
from vtc_drake.systems.haptic_servo import FAULTS, ServoFault

CASES = {"2-joint chain": lambda: contact_task("transparent"),
         "7-joint URDF arm": lambda: n_joint_contact_task(model_file="arm7.urdf")}


@functools.lru_cache(maxsize=None)
def _servo(case):
    d = build_diagram(CASES[case](), backend="fast", log=False)
    return d, d.GetSubsystemByName("servo")


def servo_and_state(case):
    """The case's servo (built once; ``tick_checked`` is a pure function of its arguments)
    and its initial state and torque."""
    _, servo = _servo(case)
    ctx = servo.CreateDefaultContext()
    return servo, ctx.get_discrete_state(0).CopyToVector(), ctx.get_discrete_state(1).CopyToVector()


@pytest.mark.parametrize("case", list(CASES))
@pytest.mark.parametrize("where", ["q1", "v1", "human_force", "applied_torque", "x"])
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_a_non_finite_input_gives_zero_torque_and_holds_the_state(case, where, bad):
    servo, x, tau = servo_and_state(case)
    n = servo.n
    args = {"x": x.copy(), "tau_prev": tau, "q1": np.full(n, 0.1), "v1": np.zeros(n),
            "human_force": np.zeros(n), "applied_torque": np.zeros(n)}
    ok_x, ok_tau, ok_f = servo.tick_checked(*args.values())
    assert ok_f == 0 and np.isfinite(ok_tau).all() and np.abs(ok_tau).max() > 0
    args[where] = args[where].copy()
    args[where][-1] = bad
    x_new, tau_new, f = servo.tick_checked(*args.values())
    assert f in FAULTS and "non-finite sample" in FAULTS[f]
    assert np.array_equal(tau_new, np.zeros(n))
    assert np.array_equal(x_new, args["x"], equal_nan=True)  # held
    with pytest.raises(ServoFault, match="non-finite sample or state: zero torque"):
        servo.tick(*args.values(), strict=True)
    _, t2 = servo.tick(*args.values())
    assert np.array_equal(t2, np.zeros(n))


def test_a_non_finite_result_gives_zero_torque():
    servo, x, tau = servo_and_state("2-joint chain")
    n = servo.n
    # a finite but absurd proxy velocity state: the NPMI's result overflows
    x = x.copy()
    x[servo.layout.proxy.nu] = 1e308
    x_new, t, f = servo.tick_checked(x, tau, np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n))
    assert FAULTS[f] == "a non-finite result"
    assert np.array_equal(t, np.zeros(n)) and np.array_equal(x_new, x)


@pytest.mark.parametrize("where,shape", [("q1", 3), ("v1", 1), ("human_force", 0),
                                         ("applied_torque", 5), ("x", 10), ("tau_prev", 3)])
def test_a_sample_of_the_wrong_length_is_an_error_naming_it(where, shape):
    servo, x, tau = servo_and_state("2-joint chain")
    n = servo.n
    args = {"x": x, "tau_prev": tau, "q1": np.zeros(n), "v1": np.zeros(n),
            "human_force": np.zeros(n), "applied_torque": np.zeros(n)}
    args[where] = np.zeros(shape)
    antiwindup = servo._antiwindup
    if where == "tau_prev":  # read only without anti-wind-up: the observer gets the applied one
        servo._antiwindup = False
    try:
        with pytest.raises(ConfigError, match=rf"{where} has shape \({shape},\), expected"):
            servo.tick(*args.values())
    finally:
        servo._antiwindup = antiwindup


def test_the_diagram_latches_the_fault_on_its_port_and_never_sends_a_non_finite_torque():
    s = contact_task("vc")
    d = build_diagram(s, backend="fast", log=False)
    servo = d.GetSubsystemByName("servo")
    ctx = d.CreateDefaultContext()
    sctx = servo.GetMyMutableContextFromRoot(ctx)
    assert servo.GetOutputPort("fault").Eval(sctx)[0] == 0
    x = sctx.get_discrete_state(0).CopyToVector()
    x[servo.layout.coupling.q1] = np.nan  # a corrupted servo state
    sctx.SetDiscreteState(0, x)
    upd = servo.EvalUniquePeriodicDiscreteUpdate(sctx)
    assert FAULTS[int(upd.get_vector(2).GetAtIndex(0))] == "a non-finite sample or state"
    assert np.array_equal(upd.get_vector(1).CopyToVector(), np.zeros(2))
