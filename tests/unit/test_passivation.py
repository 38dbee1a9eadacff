"""Passivity of the transparent coupling (issue 15): the energy tank and the PO/PC.

The oracles: the ledger's entries rebuilt from the log's own torques and velocities (an
independent reconstruction, not the servo's bookkeeping), the modular systems against the
fused servo, the loop's energy balance (``vtc_drake.measure.ledger``: what the hand received never
exceeds what the loop held at the start), and the un-passivated coupling failing the same
check where the analysis says it is not passive.
"""

from __future__ import annotations

import numpy as np
import pytest

from vtc_drake.config import (
    EnergyTank,
    ImpedanceHand,
    NoPassivity,
    OnsetConfig,
    PoPc,
    WallConfig,
    load_scenario,
)
from vtc_drake.scenarios import contact_task
from vtc_drake.errors import ConfigError
from vtc_drake.loop.guard import SimulationStopped
from vtc_drake.loop.simulate import simulate
from vtc_drake.measure.ledger import energy_ledger, log_columns, read_log
from vtc_drake.plan import arm_models as device_models
from vtc_drake.plan import resolve

T = 1e-3


def free_space(stiffness, passivity, *, duration=6.0, damping=0.02):
    """The paper's device and proxy in free space, the hand holding set-points: the transparent
    coupling's free-space boundary is K_h ≈ 0.29 N m/rad (analysis)."""
    s = contact_task("transparent")
    s.walls = []
    s.duration = duration
    s.coupling.passivity = passivity
    s.human = ImpedanceHand(stiffness=[stiffness] * 2, damping=[damping] * 2,
                            waypoints=[[0, 0, 0], [0.3, 0, 0], [1.0, 0.5, 0.2], [3.0, 0.5, 0.2],
                                       [4.0, -0.3, 0.0]])
    return s.validate()


def run(s):
    try:
        return simulate(s)
    except SimulationStopped as e:  # the partial log of a run that ran away
        return e.result


def excess(s, r) -> float:
    """The most energy the hand has received beyond what the loop held at t = 0 [J]
    (≤ 0: passive by the ledger)."""
    L = energy_ledger(s, log_columns(r))
    return float((L["delivered"] - L["stored"][0]).max())


def vc_torques(s, r):
    """The standard coupling's part of the device and proxy torques at each tick, from the
    log alone (paper eq 1 with the log's velocities)."""
    B, K, bv = s.coupling.matrices(2)
    q1, q2, w = r.q_device, r.q_proxy, r.v_proxy
    y = np.vstack([np.zeros((1, 2)), np.diff(q1, axis=0) / T])
    w_prev = np.vstack([np.zeros((1, 2)), w[:-1]])
    q_bar = q2 + 0.5 * T * w
    dev = -(y - w_prev) @ B.T - (q1 - q_bar) @ K.T
    prx = -w @ bv.T - (w - y) @ B.T - (q_bar - q1) @ K.T
    return dev, prx


# ------------------------------------------------------------------ the ledger, rebuilt
def test_the_tanks_ledger_is_rebuilt_from_the_logs_torques(tmp_path):
    """The feedforward's torques are what the log's torques carry beyond the standard
    coupling's (recomputed from the log's positions and velocities); their work, summed with
    the loop's timing (the device's torque held over a tick, the proxy's NPMI power), and b_v's
    dissipation equal the ledger's columns, and the level is the initial charge plus the
    harvest minus the spend, from the CSV alone."""
    s = contact_task("transparent")
    s.duration = 5.0
    # the onset's device pulse off: the command is then the couplings' torques only
    s.walls = [WallConfig(joint=0, position=0.75, side=1, onset=OnsetConfig(pulse_gain=0.0))]
    s.coupling.passivity = EnergyTank()
    s = s.validate()
    r = simulate(s)
    cols = read_log(r.to_csv(tmp_path / "log.csv"))
    assert r.contact.mean() > 0.2 and r.passivity["ff_scale"].min() < 0.9  # it did scale
    dev, prx = vc_torques(s, r)
    ff1 = r.tau_device_cmd - dev
    ff2 = r.tau_proxy - prx
    dq1 = np.diff(r.q_device, axis=0)
    e_dev = np.concatenate([[0.0], np.cumsum(np.einsum("ki,ki->k", ff1[:-1], dq1))])
    e_prx = np.concatenate([[0.0], np.cumsum(T * np.einsum("ki,ki->k", ff2, r.v_proxy))[:-1]])
    bv = s.coupling.matrices(2)[2]
    h = np.concatenate([[0.0], np.cumsum(T * np.einsum("ki,ij,kj->k", r.v_proxy, bv,
                                                       r.v_proxy))[:-1]])
    scale = np.abs(e_dev).max() + np.abs(e_prx).max()
    np.testing.assert_allclose(cols["ff_device_work"], e_dev, atol=1e-9 * scale)
    np.testing.assert_allclose(cols["ff_proxy_work"], e_prx, atol=1e-9 * scale)
    np.testing.assert_allclose(cols["proxy_damping_dissipated"], h, atol=1e-12)
    p = s.coupling.passivity
    level = p.initial + p.harvest * h - e_dev - e_prx
    assert level.max() < p.capacity  # never capped here: the identity is exact
    np.testing.assert_allclose(cols["tank_level"], level, atol=1e-9 * scale)


def test_the_po_pcs_dissipation_is_rebuilt_from_the_log():
    """A stiff hand in free space makes the PO/PC act on both sides: its dissipation is the
    proxy damper's ``T α |w|²`` plus the device damper's work ``(γ/T) v1ᵀM̂ (q1,k+1 −
    q1,k)``, recomputed from the log's velocities and the device model."""
    s = free_space(2.0, PoPc())
    r = simulate(s)
    P = r.passivity
    assert P["pc_damping"].max() > 0 and P["pc_device_damping"].max() > 0
    M = [np.asarray(device_models(s)[1].mass_matrix(q), float) for q in r.q_device]
    dq1 = np.diff(r.q_device, axis=0)
    dev = np.array([(g / T) * v @ Mk @ d for g, v, Mk, d in zip(
        P["pc_device_damping"][:-1], r.qd_device[:-1], M[:-1], dq1)])
    prx = T * P["pc_damping"] * np.einsum("ki,ki->k", r.v_proxy, r.v_proxy)
    expected = np.concatenate([[0.0], np.cumsum(dev + prx[:-1])])
    np.testing.assert_allclose(P["pc_dissipated"], expected, atol=1e-12 + 1e-9 * expected.max())


@pytest.mark.parametrize("passivity", [EnergyTank(), PoPc()], ids=["tank", "po_pc"])
def test_the_modular_systems_and_the_fused_servo_passivate_alike(passivity):
    """One source (``equations.passivity_step``), two ways of building the loop: the modular
    coupling (which solves the proxy's step itself) and the fused servo agree to rounding, the
    ledger included, over the contact task's approach and first press (the default hand, a
    stable loop: with a hand beyond the transparent coupling's boundary the unstable loop
    amplifies the two builds' rounding until a mechanism steps in)."""
    s = contact_task("transparent")
    s.duration = 4.0
    s.coupling.passivity = passivity
    s = s.validate()
    fused, modular = simulate(s, backend="fast"), simulate(s, backend="python")
    np.testing.assert_allclose(modular.q_device, fused.q_device, atol=1e-8)
    np.testing.assert_allclose(modular.q_proxy, fused.q_proxy, atol=1e-8)
    for k, v in fused.passivity.items():
        # the PC's proxy damping is a quotient of two small numbers (deficit / T|w|²): it
        # agrees to a relative 1e-3 where the torques it makes agree to 1e-8
        tol = dict(rtol=1e-3, atol=1e-8) if k == "pc_damping" else dict(atol=1e-8)
        np.testing.assert_allclose(modular.passivity[k], v, **tol, err_msg=k)
    moved = fused.passivity["ff_scale"].min() < 1 or fused.passivity["pc_damping"].max() > 0
    assert moved


def test_the_ledger_alone_leaves_the_loop_as_it_is_and_shows_the_feedforward_active():
    """``!NoPassivity {ledger: true}``: the loop is the un-passivated one (to rounding), the
    scale always 1, and its ledger shows what the analysis says: the feedforward injects
    energy (its net work over the contact task is positive)."""
    s = contact_task("transparent")
    s.duration = 4.0
    bare = simulate(s.validate())
    s.coupling.passivity = NoPassivity(ledger=True)
    r = simulate(s.validate())
    np.testing.assert_allclose(r.q_device, bare.q_device, atol=1e-9)
    assert not bare.passivity and (r.passivity["ff_scale"] == 1).all()
    net = r.passivity["ff_device_work"] + r.passivity["ff_proxy_work"]
    assert net[-1] > 1e-4
    # the ledger's level is a record here, not a store: the un-passivated loop's own
    # dissipation goes negative (it creates energy) where a stored level would have hidden it
    L = energy_ledger(s, log_columns(r))
    assert not L["level"].any() and L["dissipated"].min() < -1e-4


# ------------------------------------------------------------------ passive by the ledger
def random_hand(seed, *, walls: bool):
    rng = np.random.default_rng(seed)
    s = contact_task("transparent")
    s.duration = 6.0
    times = np.arange(0.4, 6.0, 0.5)
    wps = [[0.0, 0.0, 0.0]] + [[float(t), *rng.uniform(-0.9, 1.6, 2).tolist()] for t in times]
    s.human = ImpedanceHand(stiffness=rng.uniform(0.0, 5.0, 2).tolist(),
                            damping=rng.uniform(0.0, 0.05, 2).tolist(), waypoints=wps)
    s.walls = [WallConfig(joint=0, position=0.75, side=1),
               WallConfig(joint=1, position=-0.6, side=-1)] if walls else []
    return s


@pytest.mark.parametrize("seed", [1, 2, 3])
@pytest.mark.parametrize("walls", [False, True], ids=["free", "walls"])
def test_the_tank_is_passive_by_the_ledger_with_random_stiff_hands(seed, walls):
    """Random passive hands (K_h up to 5 N m/rad, B_h, set-points) with and without walls:
    the hand never receives more than the loop held at t = 0 (the tank's charge included),
    and the tank never overdraws; the un-passivated coupling, same hand, fails that check."""
    s = random_hand(seed, walls=walls)
    s.coupling.passivity = EnergyTank()
    r = run(s.validate())
    assert r.status == "complete"
    assert excess(s, r) <= 1e-9
    assert r.passivity["tank_level"].min() >= 0.0
    if min(s.human.stiffness) > 0.5:  # beyond the free-space boundary on both joints
        s.coupling.passivity = NoPassivity()
        bare = run(s.validate())
        assert excess(s, bare) > 1e-2


@pytest.mark.slow
def test_the_tank_is_passive_by_the_ledger_over_a_long_run_among_walls():
    """A minute of a random stiff hand (K_h up to 5) among two walls: passive by the ledger
    at every tick, the tank never overdrawn."""
    s = random_hand(11, walls=True)
    rng = np.random.default_rng(11)
    s.duration = 60.0
    s.human.waypoints = [[0.0, 0.0, 0.0]] + [
        [float(t), *rng.uniform(-0.9, 1.6, 2).tolist()] for t in np.arange(0.4, 60.0, 0.5)]
    s.coupling.passivity = EnergyTank()
    r = run(s.validate())
    assert r.status == "complete" and r.contact.mean() > 0.1
    assert excess(s, r) <= 1e-9
    assert r.passivity["tank_level"].min() >= 0.0


@pytest.mark.parametrize("seed", [1, 2])
def test_the_po_pc_is_passive_by_the_ledger_with_random_stiff_hands_in_free_space(seed):
    s = random_hand(seed, walls=False)
    s.coupling.passivity = PoPc()
    r = run(s.validate())
    assert r.status == "complete"
    assert excess(s, r) <= 1e-9


def test_the_po_pc_falls_short_in_a_stiff_hold_and_the_ledger_says_so():
    """Where the PO/PC falls short (the README's account): a stiff hand (2 N m/rad) pressing
    the wall. In the holds the feedforward keeps doing positive work on a proxy that creeps
    into the wall and a device that hardly moves; a damper dissipates only what moves, so the
    bounded dampers cannot pay and the deficit grows past what the loop stores: the hand
    receives more than the loop held. The tank, same press, stays passive."""
    s = contact_task("transparent")
    s.human.stiffness = [2.0, 2.0]
    s.coupling.passivity = PoPc()
    r = run(s.validate())
    assert r.passivity["pc_damping"].max() == pytest.approx(s.coupling.passivity.max_damping)
    assert r.passivity["tank_level"].min() < -0.1
    assert excess(s, r) > 0.1
    s.coupling.passivity = EnergyTank()
    t = run(s.validate())
    assert excess(s, t) <= 1e-9


# ------------------------------------------------------------------ stable where it was not
@pytest.mark.parametrize("stiffness", [0.5, 5.0])
def test_stiff_hands_that_destabilise_the_transparent_coupling_stay_bounded(stiffness):
    """Beyond the free-space boundary (0.29 N m/rad) the transparent coupling runs away into a
    large oscillation (the error beyond 5 rad, the loop creating joules); with either
    mechanism the same hand stays within a fraction of a radian (tank) or a couple (PO/PC),
    and the motion dies out: the device's speed over the last 2 s is well under its peak over
    2-6 s (the PO/PC slowly: its proxy damper stays on while a deficit is unpaid)."""
    def peak(r, a, b):
        return np.abs(r.qd_device[int(a / T) : int(b / T)]).max()

    bare = run(free_space(stiffness, NoPassivity(), duration=10.0))
    assert np.abs(bare.error).max() > 5.0
    for p, bound, decay in ((EnergyTank(), 0.5, 0.2), (PoPc(), 3.0, 0.7)):
        r = run(free_space(stiffness, p, duration=10.0))
        assert r.status == "complete"
        assert np.abs(r.error).max() < bound, type(p).__name__
        assert peak(r, 8.0, 10.0) < decay * peak(r, 2.0, 6.0), type(p).__name__


def test_a_hand_in_the_contact_band_destabilises_the_bare_coupling_and_either_mechanism_settles():
    """The analysis finds the transparent coupling unstable in contact for K_h in (1.40, 3.99)
    N m/rad (``vtc analyze contact-task --coupling transparent``, every hold). A 2.5 N m/rad
    hand pressing the wall and holding: un-passivated, the loop falls into a limit cycle that
    bounces off the wall (the device at > 5 rad/s to the end, contact lost part of the time);
    with either mechanism it comes to rest in contact. By the ledger the tank is passive and
    the PO/PC, in this creeping press, is not (as in the stiff hold above)."""
    def press(passivity):
        s = contact_task("transparent")
        s.duration = 10.0
        s.coupling.passivity = passivity
        s.human = ImpedanceHand(stiffness=[2.5, 2.5], damping=[0.02, 0.02],
                                waypoints=[[0, 0, 0], [0.3, 0, 0], [1.5, 1.75, 0],
                                           [10, 1.75, 0]])
        s = s.validate()
        return s, run(s)

    s, bare = press(NoPassivity())
    assert np.abs(bare.qd_device[-2000:]).max() > 5.0
    assert bare.contact[3000:].mean() < 0.9
    for p in (EnergyTank(), PoPc()):
        s, r = press(p)
        assert np.abs(r.qd_device[-2000:]).max() < 0.1, type(p).__name__
        assert r.contact[3000:].min() == 1, type(p).__name__
        assert (excess(s, r) <= 1e-9) is isinstance(p, EnergyTank)


# ------------------------------------------------------------------ configuration
@pytest.mark.parametrize("text, field", [
    ("!EnergyTank {harvest: 1.5}", "coupling.passivity.harvest"),
    ("!EnergyTank {capacity: -1}", "coupling.passivity.capacity"),
    ("!EnergyTank {initial: 0.5, capacity: 0.1}", "coupling.passivity.initial"),
    ("!EnergyTank {ramp: 0}", "coupling.passivity.ramp"),
    ("!PoPc {max_device_damping: 2.0}", "coupling.passivity.max_device_damping"),
    ("!PoPc {max_damping: -1}", "coupling.passivity.max_damping"),
])
def test_bad_passivity_settings_name_their_field(tmp_path, text, field):
    f = tmp_path / "s.yaml"
    f.write_text(f"coupling: !TransparentCoupling\n  passivity: {text}\n")
    s = load_scenario(f)  # parsed; the values are checked by the plan
    with pytest.raises(ConfigError, match=field.replace(".", r"\.")):
        resolve(s)


def test_the_standard_coupling_has_no_passivity_setting(tmp_path):
    f = tmp_path / "s.yaml"
    f.write_text("coupling: !VirtualCoupling\n  passivity: !EnergyTank {}\n")
    with pytest.raises(ConfigError, match="passivity"):
        load_scenario(f)


# ------------------------------------------------------------------ what the analysis says
@pytest.mark.parametrize("harvest, ok", [(0.9, True), (0.99, False)])
def test_the_analysis_checks_that_the_harvest_leaves_eq2_met(harvest, ok):
    """The guarantee needs the standard coupling to meet eq (2) with the proxy damping the
    harvest leaves: b_v (1 − harvest) ≥ K_vc T/2 (paper's gains: 0.9 leaves 1.5e-4 ≥ 7e-5;
    0.99 leaves 1.5e-5, too little)."""
    from analysis.report import passivity_mechanism

    s = contact_task("transparent")
    s.coupling.passivity = EnergyTank(harvest=harvest)
    sec = passivity_mechanism(s.validate(), s.coupling.passivity)
    assert sec["harvest_keeps_eq2"] is ok
    K, bv = np.asarray(s.coupling.K_vc), np.asarray(s.coupling.b_v)
    np.testing.assert_allclose(sec["eq2_with_harvest"]["proxy_margin"],
                               (1 - harvest) * bv - K * T / 2, rtol=1e-12)
    assert "ledger" in sec["guarantee"] and ("FAILS" in sec["sentence"]) is not ok


def test_the_ledgers_proxy_damping_is_the_mechanisms_own():
    """The ledger recomputes b_v's dissipation from the log's velocities; a mechanism sums it
    tick by tick in the servo: the two agree (at a variable rate too, within the jitter the
    argument allows: eq (2)'s rate term with the harvest's (1 − h) b_v holds up to 7 %), and
    where the energy went adds up: what the harvest and the PC took is in the level, what the
    capacity let go is a loss ≥ 0, and the rest, the coupling's and the contacts', is a
    dissipation ≥ 0 (eq (2) met), for either mechanism."""
    for p, jitter in ((EnergyTank(), 0.0), (EnergyTank(), 0.05), (PoPc(), 0.0)):
        s = contact_task("transparent")
        s.duration = 5.0
        s.coupling.passivity = p
        s.faults.period_jitter = jitter
        r = simulate(s.validate())
        L = energy_ledger(s, log_columns(r))
        np.testing.assert_allclose(L["proxy_damping"] + L["harvested"],
                                   r.passivity["proxy_damping_dissipated"], atol=1e-15)
        scale = float(np.abs(L["stored"]).max())
        assert L["capacity_spill"].min() >= -1e-12 * scale
        assert L["coupling_and_contacts"].min() >= -1e-12 * scale, (type(p).__name__, jitter)
        assert L["coupling_and_contacts"][-1] > 1e-3  # a real dissipation, not a zero
        assert excess(s, r) <= 1e-9
    vc = contact_task("vc")
    vc.duration = 5.0
    rv = simulate(vc.validate())
    Lv = energy_ledger(vc, log_columns(rv))
    assert Lv["coupling_and_contacts"][-1] > 0 and Lv["dissipated"].min() > -1e-12


def test_an_unbounded_pc_damper_stays_finite_while_the_proxy_is_still():
    """``max_damping: .inf`` (the docs allow it): a deficit carried while the proxy stands
    still must not make the damping ∞ · 0 = NaN; nothing moving, nothing to damp."""
    r = run(free_space(2.0, PoPc(max_damping=float("inf")), duration=3.0))
    assert r.status == "complete"
    assert np.isfinite(r.passivity["tank_level"]).all()
    assert np.isfinite(r.passivity["pc_damping"]).all() and r.passivity["pc_damping"].max() > 0


def test_the_pcs_device_damper_is_checked_against_the_inertia_estimate(tmp_path):
    """With an inertia estimate ×c the device damper removes γ·c of the momentum a tick: γ·c
    ≥ 2 is unstable (a reviewer's run diverged at γ = 1.5, c = 1.6), and refused."""
    f = tmp_path / "s.yaml"
    f.write_text("device: {inertia_estimate_scale: 1.6}\ncoupling: !TransparentCoupling\n"
                 "  passivity: !PoPc {max_device_damping: 1.5}\n")
    with pytest.raises(ConfigError, match="max_device_damping.*inertia_estimate_scale"):
        resolve(load_scenario(f))
    f.write_text("device: {inertia_estimate_scale: 1.6}\ncoupling: !TransparentCoupling\n"
                 "  passivity: !PoPc {max_device_damping: 0.5}\n")
    resolve(load_scenario(f))
