"""Joint friction in the device (docs/model.md, Friction): the regularised Coulomb + Stribeck law
against its closed forms, the creep it allows below breakaway and how the regularisation bounds
it, the device's energy balance with friction from the log (the ledger), and friction off being
today's device.

The runs go through ``simulate`` (the scenario's wiring, ``diagram.add_device``) with the
project's error-controlled integrator (Drake's ``SimulatorConfig``); the friction slope
``F_s/v_r`` makes the device stiff, so these oracles tighten its accuracy (RK5 at 1e-10; the
default RK3 at 1e-4 is an absolute error of ~2e-5 rad/s in the sampled velocity, 3.4 % of a
0.55 mrad/s creep; docs/model.md, Friction). The MultibodyPlant device's error control
rejects many more steps on a stiff device (friction, or a stiff damper without it: 78 vs 13
shrinkages over 5 ms here) and its step falls below the guard's T/1000 at 1e-9, so it runs at
1e-8, with a tolerance to match.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydrake.autodiffutils import AutoDiffXd
from pydrake.symbolic import Variable
from scipy.optimize import brentq

from vtc_drake.config import (
    ArmConfig,
    DeviceConfig,
    ForceProfile,
    FrictionConfig,
    ProxyConfig,
    Scenario,
    VirtualCoupling,
)
from vtc_drake.errors import ConfigError
from vtc_drake.loop.simulate import simulate
from vtc_drake.measure.ledger import energy_ledger, log_columns
from vtc_drake.models import ClosedFormPlanarChain
from vtc_drake.scenarios import contact_task
from vtc_drake.systems.haptic_device import (
    ENERGY_STATES,
    HapticDevice,
    device_derivatives,
    device_friction,
    device_powers,
    energy_states,
    friction_torque,
)

#: the paper device's joint 0 as a 1-joint arm: M = I + m r² (r = l/2)
LINK = {"masses": [0.05352], "inertias": [8.2e-5], "lengths": [0.1356]}
M1 = LINK["inertias"][0] + LINK["masses"][0] * (LINK["lengths"][0] / 2) ** 2
#: (continuous, servo) of simulate: the Python device, the compiled one, the MultibodyPlant one,
#: with the RK5 accuracy each runs at and the relative tolerance that gives the creep
BACKENDS = {"reference": (("reference", "modular"), 1e-10, 1e-6),
            "compiled": (("compiled", "modular"), 1e-10, 1e-6),
            "plant": (("plant", "modular"), 1e-8, 3e-5)}


def tight(s: Scenario, accuracy: float = 1e-10) -> Scenario:
    s.simulator.integration_scheme = "runge_kutta5"
    s.simulator.accuracy = accuracy
    return s


def one_joint(tau: float, friction: FrictionConfig, *, damping: float = 0.0,
              duration: float = 0.05, accuracy: float = 1e-10) -> Scenario:
    """A 1-joint device at rest under a constant hand torque ``tau`` and no motor torque (a
    virtual coupling of zero gains: τ1 = 0 exactly), no walls."""
    s = Scenario(
        name="friction-1dof", duration=duration,
        device=DeviceConfig(arm=ArmConfig(**LINK), damping=[damping], torque_limit=[math.inf],
                            q0=[0.0], v0=[0.0], friction=friction),
        proxy=ProxyConfig(arm=ArmConfig(masses=[0.00167], inertias=[2.5589e-4],
                                        lengths=[1.356]), q0=[0.0], v0=[0.0]),
        coupling=VirtualCoupling(K_vc=[0.0], B_vc=[0.0], b_v=[0.0013]),
        human=ForceProfile(waypoints=[[0.0, tau]]), walls=[])
    return tight(s, accuracy).validate()


def creep(tau, friction, backend="compiled", **kw) -> float:
    """The joint's velocity once settled (the last 20 ticks: their spread is checked)."""
    (continuous, servo), accuracy, tol = BACKENDS[backend]
    r = simulate(one_joint(tau, friction, accuracy=accuracy, **kw), continuous=continuous,
                 servo=servo)
    v = r.qd_device[-20:, 0]
    assert np.ptp(v) <= tol * abs(v).max(), "not settled"
    return float(v.mean())


def law(v, fc, fs, vs, vr):
    return -(fc + (fs - fc) * np.exp(-((v / vs) ** 2))) * np.tanh(v / vr)


# ---------------------------------------------------------------- the law, in every scalar type


def test_friction_torque_is_the_regularised_stribeck_law_in_every_scalar_type():
    cfg = FrictionConfig(coulomb=[0.01, 0.0, 0.004], stribeck=[0.02, 0.0, 0.004],
                         stribeck_velocity=0.02, regularization=2e-3)
    f = device_friction(cfg, 3)
    assert f.joints == [0, 2]  # joint 1 has none
    rng = np.random.default_rng(7)
    for v in [np.array([1e-3, 0.3, -2e-3]), *rng.normal(scale=0.03, size=(5, 3))]:
        want = [law(v[0], 0.01, 0.02, 0.02, 2e-3), 0.0, law(v[2], 0.004, 0.004, 0.02, 2e-3)]
        np.testing.assert_allclose(friction_torque(v, f), want, rtol=1e-15, atol=0)
        # AutoDiffXd: the slope ∂τ_f/∂v, against the law's own derivative by differences
        va = np.array([AutoDiffXd(x, np.eye(3)[i]) for i, x in enumerate(v)], dtype=object)
        ta = friction_torque(va, f)
        h = 1e-8
        slope = (law(v[0] + h, 0.01, 0.02, 0.02, 2e-3) - law(v[0] - h, 0.01, 0.02, 0.02,
                                                               2e-3)) / (2 * h)
        assert abs(ta[0].derivatives()[0] - slope) <= 1e-6 * abs(slope)
        assert [t.value() for t in ta] == pytest.approx(want, rel=1e-15, abs=0)
    # symbolic Expression (the compiled device builds from it): evaluated, the float value
    x = [Variable(f"v{i}") for i in range(3)]
    te = friction_torque(np.array([1.0 * xi for xi in x], dtype=object), f)
    v = np.array([1.5e-3, -0.7, -4e-3])
    env = {xi: vi for xi, vi in zip(x, v)}
    assert [t.Evaluate(env) for t in te] == pytest.approx(list(friction_torque(v, f)),
                                                          rel=1e-14, abs=0)


def test_friction_dissipates_and_its_power_is_the_fourth_energy_integral():
    f = device_friction(FrictionConfig(coulomb=[0.01, 0.003], stribeck=[0.02, 0.003]), 2)
    assert energy_states(f) == ENERGY_STATES + ("friction",)
    rng = np.random.default_rng(3)
    for v in rng.normal(scale=0.05, size=(20, 2)):
        p = device_powers(v, np.zeros(2), np.zeros(2), np.zeros(2), f)
        assert p[3] == pytest.approx(-friction_torque(v, f) @ v, rel=1e-15) and p[3] >= 0.0


# ---------------------------------------------------------------- breakaway and creep


@pytest.mark.parametrize("backend", BACKENDS)
def test_below_breakaway_the_joint_creeps_at_the_closed_form(backend):
    """Stribeck off, no damping: τ = F_c tanh(v/v_r) at rest, so v = v_r atanh(τ/F_c) (the
    simulated run to 1e-6 relative, 3e-5 for the plant at its 1e-8; measured 2e-8 at RK5
    1e-10, 1.6e-6 at 1e-8, where the sampled velocity jitters by 1.3e-5)."""
    fc, vr, tau = 0.02, 1e-3, 0.01
    v = creep(tau, FrictionConfig(coulomb=[fc], regularization=vr), backend)
    assert v == pytest.approx(vr * math.atanh(tau / fc), rel=BACKENDS[backend][2])


def test_below_breakaway_with_stribeck_and_damping_the_creep_is_the_root_of_the_balance():
    """With the Stribeck term and the damping b: the settled v solves
    τ = b v + (F_c + (F_s − F_c) exp(−(v/v_s)²)) tanh(v/v_r) (one root on (0, v_r atanh(τ/F_c)):
    the right side increases there)."""
    fc, fs, vs, vr, b, tau = 0.01, 0.02, 0.01, 1e-3, 0.0025, 0.008
    v = creep(tau, FrictionConfig(coulomb=[fc], stribeck=[fs], stribeck_velocity=vs,
                                  regularization=vr), damping=b)
    root = brentq(lambda x: b * x - law(x, fc, fs, vs, vr) - tau, 0.0,
                  vr * math.atanh(tau / fc), xtol=1e-16, rtol=1e-14)
    assert v == pytest.approx(root, rel=1e-6)


def test_the_creep_is_bounded_by_the_regularisation_and_halves_with_it():
    """What v_r bounds. At a creep v*, b v* ≥ 0 and exp(−x) ≥ 1 − x give
    τ ≥ F_s (1 − ε) tanh(v*/v_r) with ε = (F_s − F_c)/F_s (v*/v_s)², and v* ≤ v_r atanh(τ/F_c)
    (the friction is at least F_c tanh): so v* ≤ v_r atanh(τ/(F_s(1 − ε_max))), which tends
    to v_r atanh(τ/F_s) as v_r/v_s → 0. Halving v_r halves the creep (exactly without the
    Stribeck term and damping; here to the ε of the Stribeck term's curvature)."""
    fc, fs, vs, b, tau = 0.01, 0.02, 0.01, 0.0025, 0.008
    got = {}
    for vr in (1e-3, 5e-4):
        cfg = FrictionConfig(coulomb=[fc], stribeck=[fs], stribeck_velocity=vs,
                             regularization=vr)
        got[vr] = creep(tau, cfg, damping=b)
        eps = (fs - fc) / fs * (vr * math.atanh(tau / fc) / vs) ** 2
        bound = vr * math.atanh(tau / (fs * (1.0 - eps)))
        assert 0.0 < got[vr] <= bound * (1.0 + 1e-6)
        assert bound - vr * math.atanh(tau / fs) <= 0.02 * vr * math.atanh(tau / fs)
    assert got[1e-3] / got[5e-4] == pytest.approx(2.0, rel=5e-3)


@pytest.mark.parametrize("backend", BACKENDS)
def test_above_breakaway_it_accelerates_against_coulomb_and_damping(backend):
    """τ > F_s: the joint breaks away, and once v ≫ v_s (the Stribeck term and tanh's
    deficit below e^-100) M v̇ = τ − F_c − b v exactly, so from (t1, v1)
    v(t) = w + (v1 − w) exp(−b (t − t1)/M), w = (τ − F_c)/b."""
    fc, fs, vs, vr, b, tau = 0.01, 0.02, 0.01, 1e-3, 0.0025, 0.03
    (continuous, servo), accuracy, tol = BACKENDS[backend]
    s = one_joint(tau, FrictionConfig(coulomb=[fc], stribeck=[fs], stribeck_velocity=vs,
                                      regularization=vr), damping=b, duration=0.1,
                  accuracy=accuracy)
    r = simulate(s, continuous=continuous, servo=servo)
    v, t = r.qd_device[:, 0], r.t
    k1 = int(np.argmax(v > 0.2))  # 20 v_s: exp(−400)
    assert k1 > 0 and v[-1] > 1.0  # it broke away and runs
    w = (tau - fc) / b
    want = w + (v[k1] - w) * np.exp(-b * (t[k1:] - t[k1]) / M1)
    np.testing.assert_allclose(v[k1:], want, rtol=1e-2 * tol)
    # and the acceleration there is (τ − F_c − b v)/M (not τ − F_s: the breakaway is over)
    acc = np.gradient(v[k1:], t[k1:])[5:-5]
    np.testing.assert_allclose(acc, (tau - fc - b * v[k1:][5:-5]) / M1, rtol=1e-4)


# ---------------------------------------------------------------- the energy ledger


@pytest.mark.parametrize("continuous,duration,accuracy,tol", [
    ("compiled", 2.0, 1e-10, 1e-9), ("plant", 0.8, 1e-8, 1e-7)], ids=["compiled", "plant"])
def test_friction_dissipation_closes_the_device_balance_from_the_log(continuous, duration,
                                                                     accuracy, tol):
    """The paper's contact task with friction on both joints: from the log alone (the
    ledger), Δ(½ q̇ᵀM q̇) = human work + motor work − damping − friction, relative to the
    hand's work: 1e-9 with the compiled device at RK5 1e-10 (6e-14 measured; 1.2e-7 at the
    default RK3 1e-4). The plant device's energy integrals are their own system (the
    ``energy`` meter, as the reference device's): at its 1e-8 the balance closes to 2.5e-8
    (the integrator bounds each state's absolute error per step, and the hand's work here
    is 0.03 J), so 1e-7. The friction's share is its own column, out of the coupling's."""
    s = contact_task("vc")
    s.duration = duration
    s.device.friction = FrictionConfig(coulomb=[0.004, 0.002], stribeck=[0.006, 0.003])
    s = tight(s, accuracy).validate()
    r = simulate(s, continuous=continuous, servo="fused")
    cols = log_columns(r)
    assert "device_friction" in cols
    L = energy_ledger(s, cols)
    scale = np.abs(L["human_work"]).max()
    assert L["device_friction"][-1] > 0.02 * scale  # friction took a real share
    assert np.all(np.diff(L["device_friction"]) >= -1e-15)  # it only dissipates
    assert np.abs(L["device_balance"]).max() <= tol * scale
    # the rest of the loop's dissipation (coupling, contacts) keeps its sign: friction is
    # not double-booked (without the new column it would show as the coupling's)
    assert L["coupling_and_contacts"].min() >= -1e-9 * scale


# ---------------------------------------------------------------- friction off


def test_friction_off_is_todays_device():
    """No friction (the default, or every torque zero) is the device of before, bit for bit:
    no friction object, three energy integrals, the same diagram and the same log.
    (``benchmarks/compare_logs.py`` compares the built-in runs across commits.)"""
    from vtc_drake.loop.diagram import build_diagram

    for cfg in (None, FrictionConfig(), FrictionConfig(coulomb=[0.0, 0.0])):
        assert device_friction(cfg, 2) is None
    assert energy_states(FrictionConfig(coulomb=[0.0, 0.0])) == ENERGY_STATES
    base = contact_task("vc")
    base.duration = 0.3
    zero = base.replace()
    zero.device.friction = FrictionConfig(coulomb=[0.0, 0.0], stribeck=[0.0, 0.0])
    zero.validate()
    for backend in ("python", "fast"):
        names = [sorted(s.get_name() for s in build_diagram(x, backend=backend)
                        .GetSystems()) for x in (base, zero)]
        assert names[0] == names[1]
        a, b = simulate(base, backend=backend), simulate(zero, backend=backend)
        assert set(b.energy) == set(ENERGY_STATES)
        for k, col in log_columns(a).items():
            assert np.array_equal(col, log_columns(b)[k]), k
    model = ClosedFormPlanarChain(**{k: [*v, *v] for k, v in LINK.items()})
    x = (np.array([0.1, -0.2]), np.array([0.3, 0.01]), np.array([0.01, 0.0]),
         np.array([0.0, 0.002]), np.array([0.0025, 0.002]))
    assert device_derivatives(model, *x) == device_derivatives(model, *x, None, None)


def test_a_bad_friction_is_a_config_error_naming_the_field():
    model = ClosedFormPlanarChain(**LINK)
    with pytest.raises(ConfigError, match=r"friction\.coulomb"):
        HapticDevice(model, [0.0], friction=FrictionConfig(coulomb=[-0.01]))
    with pytest.raises(ConfigError, match=r"friction\.stribeck\[0\]"):
        HapticDevice(model, [0.0], friction=FrictionConfig(coulomb=[0.02], stribeck=[0.01]))
    d = HapticDevice(model, [0.0], friction=FrictionConfig(coulomb=[0.02]))
    assert d.friction.joints == [0] and d.ToAutoDiffXd() is not None
