"""The human-force observer: convergence at the rate its gain sets, and wind-up under
saturation with the commanded torque but not with the applied one (paper eqs 23-27)."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import saturation_run
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput

from vtc_drake.models import ClosedFormPlanarChain
from vtc_drake.systems.force_observer import (
    DiscreteForceObserver,
    ForceObserver,
    chen_two_link_gain,
)
from vtc_drake.systems.haptic_device import HapticDevice


def observer_loop(model, Y, F, damping, t_end, dt_log=1e-3, sampling="continuous"):
    """Device pushed by a constant human torque F, no motor torque; observer estimates F
    (the continuous observer, or the sampled one at period ``dt_log``)."""
    n = model.n
    b = DiagramBuilder()
    dev = b.AddSystem(HapticDevice(model, damping))
    if sampling == "continuous":
        obs = b.AddSystem(ForceObserver(model, Y, damping, state_size=2 * n))
    else:
        obs = b.AddSystem(DiscreteForceObserver(model, Y, damping, dt_log, state_size=2 * n))
    zero = b.AddSystem(ConstantVectorSource(np.zeros(n)))
    push = b.AddSystem(ConstantVectorSource(np.asarray(F, float)))
    b.Connect(zero.get_output_port(), dev.GetInputPort("torque"))
    b.Connect(push.get_output_port(), dev.GetInputPort("human_torque"))
    b.Connect(dev.GetOutputPort("state"), obs.GetInputPort("device_state"))
    b.Connect(dev.GetOutputPort("applied_torque"), obs.GetInputPort("torque"))
    log = LogVectorOutput(obs.GetOutputPort("human_torque_estimate"), b, dt_log)
    d = b.Build()
    sim = Simulator(d)
    sim.get_mutable_integrator().set_target_accuracy(1e-10)
    sim.AdvanceTo(t_end)
    L = log.FindLog(sim.get_context())
    return L.sample_times(), L.data().T


@pytest.mark.parametrize("sampling", ["continuous", "discrete"])
def test_observer_error_decays_exactly_at_rate_c_over_inertia_for_one_link(sampling):
    # one link: M constant, so e(t) = e(0) exp(−c t / M) exactly; the sampled observer is the
    # exact zero-order-hold discretisation, so it gives the same values at the samples
    model = ClosedFormPlanarChain(masses=[0.05], inertias=[1e-4], lengths=[0.1])
    M = model.mass_matrix(np.zeros(1))[0, 0]
    c = 0.035
    F = 0.07
    t, d_hat = observer_loop(model, [[c]], [F], [0.002], 0.2, sampling=sampling)
    expected = F * (1.0 - np.exp(-c * t / M))
    assert np.allclose(d_hat[:, 0], expected, atol=1e-6 * F + 1e-9)
    assert d_hat[-1, 0] > 0.99 * F


def test_sampled_observer_converges_to_the_continuous_one_at_first_order_in_the_period():
    """Two links (L = Y M⁻¹ varies as the device moves): the sampled estimate differs from
    the continuous observer's by O(T), halving with the period."""
    model = ClosedFormPlanarChain(
        masses=[0.05352, 0.03277], inertias=[8.2e-5, 2.1e-5], lengths=[0.1356, 0.0877]
    )
    Y = chen_two_link_gain(0.035)
    F = np.array([0.02, -0.01])
    t_ref, d_ref = observer_loop(model, Y, F, [0.05, 0.05], 0.1, dt_log=2.5e-4)
    diffs = []
    for T in (2e-3, 1e-3, 5e-4):
        t, d = observer_loop(model, Y, F, [0.05, 0.05], 0.1, dt_log=T, sampling="discrete")
        k = np.searchsorted(t_ref, t[:-1] - 1e-12)  # the same instants
        diffs.append(np.abs(d[:-1] - d_ref[k]).max())
    r1, r2 = diffs[0] / diffs[1], diffs[1] / diffs[2]
    assert 1.6 < r1 < 2.5 and 1.6 < r2 < 2.5, diffs
    assert diffs[-1] < 0.05 * np.abs(F).max()


def test_two_link_observer_converges_at_the_rate_of_its_gain():
    model = ClosedFormPlanarChain(
        masses=[0.05352, 0.03277], inertias=[8.2e-5, 2.1e-5], lengths=[0.1356, 0.0877]
    )
    Y = chen_two_link_gain(0.035)
    F = np.array([0.02, -0.01])
    # slowest rate of ė = −Y M⁻¹ e near the start configuration
    rate = np.min(np.real(np.linalg.eigvals(Y @ np.linalg.inv(model.mass_matrix(np.zeros(2))))))
    tau = 1.0 / rate
    t, d_hat = observer_loop(model, Y, F, [0.05, 0.05], 6 * tau)
    err = np.linalg.norm(d_hat - F, axis=1) / np.linalg.norm(F)
    k1 = np.searchsorted(t, 3 * tau)
    k2 = np.searchsorted(t, 6 * tau)
    assert err[k2 - 1] < 0.02
    # decays by about e^-3 over three time constants (the device moves; allow a band)
    ratio = err[k2 - 1] / err[k1]
    assert np.exp(-3) * 0.3 < ratio < np.exp(-3) * 3.0


def test_commanded_torque_winds_up_the_observer_and_applied_torque_does_not():
    on = saturation_run(True)
    off = saturation_run(False)
    hold = (on.t > 2.0) & (on.t < 4.5)
    limit = 0.12
    for r in (on, off):
        # the device really saturates during the press
        assert np.mean(np.abs(r.tau_device_cmd[hold, 0]) > limit + 1e-9) > 0.5
        assert np.abs(r.tau_device[:, 0]).max() <= limit + 1e-12
    err_on = np.abs(on.f_human_est[hold, 0] - on.f_human[hold, 0]).max()
    err_off = np.abs(off.f_human_est[hold, 0] - off.f_human[hold, 0]).max()
    true_peak = np.abs(on.f_human[hold, 0]).max()
    assert err_on < 0.05 * true_peak
    assert err_off > 5.0 * true_peak  # winds up far beyond the real human force
    # wind-up: the estimate keeps growing during the hold
    est = off.f_human_est[hold, 0]
    assert est[-1] > 1.5 * est[len(est) // 4] > 0
    # and the proxy sinks into the wall, then is thrown out on release
    depth_on = (on.q_proxy[:, 0] - 0.75).max()
    depth_off = (off.q_proxy[:, 0] - 0.75).max()
    assert depth_off > 5 * depth_on


def test_observer_rejects_bad_gain_shape():
    model = ClosedFormPlanarChain(masses=[1.0, 1.0], inertias=[0.1, 0.1], lengths=[1.0, 1.0])
    with pytest.raises(ValueError, match="observer gain"):
        ForceObserver(model, np.ones((3, 3)), [0.0, 0.0])
    with pytest.raises(ValueError, match="observer gain"):
        DiscreteForceObserver(model, np.ones((3, 3)), [0.0, 0.0], 1e-3)
    with pytest.raises(ValueError, match="period=0"):
        DiscreteForceObserver(model, np.eye(2), [0.0, 0.0], 0.0)


def test_unknown_observer_sampling_is_rejected_naming_the_field():
    from vtc_drake.scenarios import contact_task
    from vtc_drake.errors import ConfigError

    s = contact_task("transparent")
    s.observer.sampling = "sometimes"
    with pytest.raises(ConfigError, match="observer.sampling='sometimes'"):
        s.validate()
