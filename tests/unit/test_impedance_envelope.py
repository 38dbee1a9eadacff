"""The Z-width as a frequency envelope (analysis/sampled_loop/impedance_envelope.py): the
rendered impedance against closed forms of the scenario's own numbers, against python-control
and a second linearisation, and the envelope against its walls."""

from __future__ import annotations

import copy

import control as ct
import numpy as np
import pytest

from analysis.report.compute import zwidth_grid
from analysis.sampled_loop.equilibrium import find_equilibrium
from analysis.sampled_loop.impedance_envelope import (
    FREE_SPACE,
    free_space_equilibrium,
    impedance_envelope,
    port_average_model,
    rendered_impedance,
    wall_equilibrium,
)
from analysis.sampled_loop.linearize import linearize_loop
from analysis.sampled_loop.loop_passivity import environment_tf
from vtc_drake.plan import arm_models
from vtc_drake.scenarios import contact_task, n_joint_contact_task

HOLD_1DOF = [1.2]  # the 1-joint task's hold: the hand 0.45 rad past the wall at 0.75
HOLD_VC = [1.75, 0.0]  # the contact task's first hold


@pytest.fixture(scope="module")
def one_dof():
    e = find_equilibrium(n_joint_contact_task(1), hand_setpoint=HOLD_1DOF)
    assert e.converged
    return e


@pytest.fixture(scope="module")
def vc():
    e = find_equilibrium(contact_task("vc"), hand_setpoint=HOLD_VC)
    assert e.converged
    return e


def numbers(e):
    """The 1-joint scenario's own numbers: T, M (device), K_c, B_c, b_v, b_d."""
    s = e.scenario
    Bc, Kc, bv = (float(m[0, 0]) for m in s.coupling.matrices(1))
    M = float(arm_models(s).device.mass_matrix(e.q_device)[0, 0])
    return s.period, M, Kc, Bc, bv, float(s.device.damping[0])


@pytest.mark.parametrize("K,B", [(50.0, 0.5), (5.0, 0.5)])  # the scenario's wall, a softer one
def test_low_frequency_is_the_springs_in_series_with_the_sampler_damping(one_dof, K, B):
    """As ω → 0 the wall is a spring, but in series with the coupling's: Z → K_eff/(jω) + R
    with K_eff = K K_c/(K + K_c) (not K: the device feels the wall through the coupling) and
    R = b_d + (K_c² (b_v + B) + K² B_c)/(K + K_c)² − K_eff T/2, the dampers of the two branches
    combined as impedances in series, less Colgate's K T/2 of the sampled spring."""
    T, M, Kc, Bc, bv, bd = numbers(one_dof)
    e = wall_equilibrium(one_dof, 0, K, B)
    w = np.array([0.01, 0.05])
    Z = rendered_impedance(e, w).Z[:, 0, 0]
    K_eff = K * Kc / (K + Kc)
    R = bd + (Kc**2 * (bv + B) + K**2 * Bc) / (K + Kc) ** 2 - K_eff * T / 2
    # |Z| ω/K_eff − 1 is second order: ω²(M + M_p)/K_eff + (ω R/K_eff)²/2 <= 1e-4 at 0.05
    np.testing.assert_allclose(np.abs(Z) * w / K_eff, 1.0, atol=1e-4)
    assert np.abs(Z[0]) * w[0] / K < 0.3  # K/ω itself is 3.5 (K=5) to 26 (K=50) times too high
    np.testing.assert_allclose(np.degrees(np.angle(Z)), -90.0, atol=0.5)  # a spring's phase
    # the real part's first correction is O(ω²): 1e-6 relative at 0.01 rad/s
    assert abs(Z[0].real / R - 1.0) < 1e-6


def test_high_frequency_is_the_sampled_device_mass(one_dof):
    """Near Nyquist the device's mass dominates, as the period-averaged port renders a mass:
    (2M/T) tan(ωT/2) (jωM warped by Tustin's map), not jωM."""
    T, M, Kc, Bc, bv, bd = numbers(one_dof)
    w = np.array([1000.0, 2000.0, 3000.0])
    mag = rendered_impedance(one_dof, w).magnitude[:, 0]
    tustin = (2 * M / T) * np.tan(w * T / 2)
    # the rest (device and proxy damping, the coupling's damper and spring) is at most
    # b_d + B_c + b_v + K_c/ω next to the mass's reactance: 0.85 % at 1000 rad/s, 0.03 % at 3000
    bound = (bd + Bc + bv + Kc / w) / tustin
    assert np.all(np.abs(mag / tustin - 1.0) < bound), (mag / tustin - 1.0, bound)
    assert mag[1] / (w[1] * M) > 1.5  # jωM is 36 % low at 2000 rad/s: the warping is real


def test_vc_port_is_the_device_plus_the_environment_through_the_sampler(one_dof):
    """For VC (positions only read) the port decomposes exactly: Z = Z_dev(z) + T H(z)/(z − 1),
    Z_dev the device (M, b_d) under a held force with its mean velocity out, in closed form,
    and H the environment Colgate's condition tests (environment_tf, another cut of the
    linearisation)."""
    T, M, Kc, Bc, bv, bd = numbers(one_dof)
    w = np.geomspace(0.01, 0.99 * np.pi / T, 40)
    z = np.exp(1j * w * T)
    a = np.exp(-bd * T / M)
    Y_dev = ((M / bd) * (1 - a) ** 2 / (bd * (z - a)) + (T - (M / bd) * (1 - a)) / bd) / T
    H = environment_tf(one_dof)
    Hz = np.array([complex(np.squeeze(H(zz))) for zz in z])
    Z = rendered_impedance(one_dof, w).Z[:, 0, 0]
    np.testing.assert_allclose(Z, 1.0 / Y_dev + T * Hz / (z - 1.0), rtol=1e-7)


def test_free_space_is_the_two_masses_on_their_dampers(one_dof):
    """Free space, the softest rendering: at low frequency device and proxy move together on
    the coupling's spring, Z = Z_d + Z_c Z_p/(Z_c + Z_p) with Z_d = jωM + b_d, Z_p = jωM_p + b_v,
    Z_c = B_c + K_c/(jω): Re Z → b_d + b_v (the dampers to ground) and
    Im Z/ω → M + M_p − b_v²/K_c (the proxy's damper seen through the spring)."""
    T, M, Kc, Bc, bv, bd = numbers(one_dof)
    e = free_space_equilibrium(one_dof)
    Mp = float(arm_models(e.scenario).proxy.mass_matrix(e.q_proxy)[0, 0])
    Z = rendered_impedance(e, [1e-3, 1e-2]).Z[:, 0, 0]
    assert abs(Z[0].real / (bd + bv) - 1.0) < 1e-6
    # sampled-data terms of the order b_v T/2 = 2.5e-5 kg m² (0.06 %) are left out
    assert abs(Z[1].imag / (1e-2 * (M + Mp - bv**2 / Kc)) - 1.0) < 1e-3


def test_the_response_is_control_s_and_the_position_model_s(vc):
    """(c) The n × n Z from the linear solve equals python-control's frequency_response of the
    same model, and the admittance equals (z − 1)/T times the position output of the plain
    one-period linearisation (a different assembly: the lifted model is not used)."""
    w = np.geomspace(0.01, 3000.0, 25)
    r = rendered_impedance(vc, w)
    P = port_average_model(vc)
    fr = np.moveaxis(np.asarray(ct.frequency_response(P, w).complex), -1, 0)  # (ω, out, in)
    Q = linearize_loop(vc.scenario, vc, inputs=("human_torque",), outputs=("device_position",),
                       include_human=False)
    z = np.exp(1j * w * vc.scenario.period)
    Yq = np.moveaxis(np.asarray(ct.frequency_response(Q, w).complex), -1, 0)
    Yq = Yq * ((z - 1.0) / vc.scenario.period)[:, None, None]

    def normwise(X, ref):  # per frequency, relative to the matrix's norm: the free joint 1's
        # pole at z = 1 makes Y_11 ~ 300 next to an off-diagonal 6e-5 at 0.01 rad/s
        return (np.linalg.norm(X - ref, 2, axis=(1, 2)) / np.linalg.norm(ref, 2, axis=(1, 2)))

    assert normwise(r.Y, fr).max() < 1e-9
    assert normwise(r.Z, np.linalg.inv(fr)).max() < 1e-9
    assert normwise(r.Y, Yq).max() < 1e-7
    # the contact joint's entry, the one the envelope uses, entrywise
    np.testing.assert_allclose(r.Z[:, 0, 0], np.linalg.inv(fr)[:, 0, 0], rtol=1e-9)
    np.testing.assert_allclose(r.Z[:, 0, 0], np.linalg.inv(Yq)[:, 0, 0], rtol=1e-7)


@pytest.fixture(scope="module")
def envelope(vc):
    Kg, Bg = zwidth_grid(vc.scenario, 4)  # the report's grid: the scenario's wall is not on it
    w = np.geomspace(0.01, 0.999 * np.pi / vc.scenario.period, 60)
    return impedance_envelope(vc, Kg, Bg, w)


def test_the_envelope_bounds_the_scenario_s_wall(vc, envelope):
    """(b) The scenario's wall (K = 20, B = 0.03 on the contact task) is passive, so the
    envelope's max is at least its curve, and its min at most; every wall in the envelope is a
    passive cell of the map, and every passive cell is in it."""
    env = envelope
    assert env.own_cell.passive
    assert np.all(env.z_max >= env.own) and np.all(env.z_min <= env.own)
    assert np.all(env.z_min <= env.free) and env.walls[0] == FREE_SPACE
    passive = [(c.K, c.B) for row in env.zwidth.cells for c in row if c.passive]
    assert env.walls[1:-1] == passive and env.walls[-1][0] == "own"
    np.testing.assert_array_equal(env.z_max, env.curves[env.arg_max, np.arange(env.omega.size)])


def test_the_envelope_s_ends_have_their_physics(vc, envelope):
    """At low frequency the stiffest passive wall sets the max, at K_eff/ω of the springs in
    series; at high frequency every rendering is the device's mass and the width closes."""
    env = envelope
    Kc = float(vc.scenario.coupling.matrices(2)[1][0, 0])
    Kmax = max(wl[0] for wl in env.walls[1:] if wl != FREE_SPACE and wl[0] != "own")
    assert env.max_wall(0)[0] == Kmax
    K_eff = Kmax * Kc / (Kmax + Kc)
    assert abs(env.z_max[0] * env.omega[0] / K_eff - 1.0) < 1e-3
    assert env.width_db[0] > 60.0  # 14 N m s/rad against free space's b_d + b_v = 0.004
    hi = env.omega > 400.0
    assert np.all(env.width_db[hi] < 1e-3)


def test_a_wall_s_curve_is_that_of_the_hold_found_afresh(vc, envelope):
    """A wall's curve (the hold with the wall moved, Newton from the hold's state) equals the
    curve at the hold found from scratch (a settling simulation and Newton) for a scenario
    with that wall, where the same force holds the same rest."""
    env = envelope
    K, B = env.walls[len(env.walls) // 2]
    s = copy.deepcopy(contact_task("vc"))
    lam = float(vc.x[vc.names.index("proxy.lam0")])
    s.walls[0].stiffness, s.walls[0].damping = K, B
    s.walls[0].position = float(vc.q_proxy[0] - lam / K)
    e = find_equilibrium(s, hand_setpoint=HOLD_VC)
    assert e.converged and np.allclose(e.x, vc.x, atol=1e-8)
    mag = rendered_impedance(e, env.omega).magnitude[:, 0]
    np.testing.assert_allclose(mag, env.curves[env.walls.index((K, B))], rtol=1e-6)


def test_frequencies_above_nyquist_are_refused(vc):
    with pytest.raises(ValueError, match="Nyquist"):
        rendered_impedance(vc, [1.0, 1.01 * np.pi / vc.scenario.period])
    with pytest.raises(ValueError, match="no force"):
        wall_equilibrium(vc, 0, 0.0, 0.01)
