"""Gravity on the device (docs/model.md, Gravity): ``gravity_torque`` of the closed-form planar
chain against the MultibodyPlant model of the same arm (Drake's CalcGravityGeneralizedForces)
and against −∂V/∂q, in every scalar type; a free device under gravity swings at the pendulum's
frequency and keeps its energy (kinetic + potential, booked by the ledger) on every backend;
gravity off is today's device."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydrake.autodiffutils import AutoDiffXd, ExtractGradient, ExtractValue, InitializeAutoDiff
from pydrake.symbolic import Variable

from vtc_drake.config import (
    ArmConfig,
    DeviceConfig,
    ForceProfile,
    ProxyConfig,
    Scenario,
    VirtualCoupling,
)
from vtc_drake.errors import ConfigError
from vtc_drake.loop.simulate import simulate
from vtc_drake.measure.ledger import energy_ledger, log_columns
from vtc_drake.models import (
    MODELS_DIR,
    PLANAR7_PARAMETERS,
    ClosedFormPlanarChain,
    MultibodyManipulator,
)
from vtc_drake.scenarios import contact_task, n_joint_contact_task
from vtc_drake.systems.haptic_device import HapticDevice, device_derivatives, device_gravity

G = np.array([0.0, -9.81, 0.0])  # the chains' plane is vertical: gravity along −y
PAPER = {"masses": [0.05352, 0.03277], "inertias": [8.2e-5, 2.1e-5],
         "lengths": [0.1356, 0.0877]}


def chain_params(n: int, seed: int) -> dict:
    rng = np.random.default_rng(seed)
    lengths = rng.uniform(0.1, 0.4, n)
    return {"masses": rng.uniform(0.1, 1.0, n), "inertias": rng.uniform(1e-4, 1e-2, n),
            "lengths": lengths, "coms": lengths * rng.uniform(0.1, 0.9, n)}


# ---------------------------------------------------------------- the two models agree


@pytest.mark.parametrize("n", [1, 2, 3, 7])
def test_planar_chain_gravity_equals_the_multibody_plants(n):
    """The closed form (mass moments μ = Aᵀm) against Drake's CalcGravityGeneralizedForces
    and CalcPotentialEnergy on the URDF of the same chain, for any gravity vector (its z part
    lies along the joints: no torque)."""
    p = chain_params(n, seed=n)
    chain, plant = ClosedFormPlanarChain(**p), MultibodyManipulator.from_planar_chain(**p)
    rng = np.random.default_rng(10 + n)
    for _ in range(5):
        q, g = rng.uniform(-math.pi, math.pi, n), rng.normal(scale=5.0, size=3)
        tg = chain.gravity_torque(q, g)
        scale = np.abs(tg).max()
        np.testing.assert_allclose(tg, plant.gravity_torque(q, g), rtol=0, atol=1e-12 * scale)
        assert chain.potential_energy(q, g) == pytest.approx(plant.potential_energy(q, g),
                                                             rel=1e-12, abs=1e-12 * scale)
        # the z part does nothing to a chain in the x-y plane
        gz = g * [0.0, 0.0, 1.0]
        assert np.abs(chain.gravity_torque(q, gz)).max() == 0.0
        assert np.abs(plant.gravity_torque(q, gz)).max() <= 1e-13 * scale


def test_the_planar7_file_has_the_gravity_of_the_planar7_chain():
    """The project's URDF/closed-form pairing (models/planar7.urdf, mid-link centres of mass:
    the chain's default when ``coms`` is empty)."""
    chain = ClosedFormPlanarChain(**PLANAR7_PARAMETERS)
    plant = MultibodyManipulator.from_file(MODELS_DIR / "planar7.urdf")
    q = np.random.default_rng(77).uniform(-1, 1, 7)
    np.testing.assert_allclose(chain.gravity_torque(q, G), plant.gravity_torque(q, G),
                               rtol=1e-12, atol=1e-12)


def test_scaled_models_scale_gravity():
    q = np.array([0.3, -0.4])
    for model in (ClosedFormPlanarChain(**PAPER), MultibodyManipulator.from_planar_chain(**PAPER)):
        np.testing.assert_allclose(model.scaled(2.5).gravity_torque(q, G),
                                   2.5 * model.gravity_torque(q, G), rtol=1e-13)
        assert model.scaled(2.5).potential_energy(q, G) == pytest.approx(
            2.5 * model.potential_energy(q, G), rel=1e-13)


# ---------------------------------------------------------------- τ_g = −∂V/∂q


def central_gradient(f, q, h=1e-6):
    return np.array([(f(q + h * e) - f(q - h * e)) / (2 * h) for e in np.eye(len(q))]).T


@pytest.mark.parametrize("which", ["chain3", "arm7"])
def test_gravity_torque_is_minus_the_gradient_of_the_potential(which):
    """AutoDiff of V and central differences of V both give −τ_g (the arm7 file is not planar:
    its joints alternate z and y, gravity along −z); and τ_g's own Jacobian, the gravity
    stiffness the linearisation sees, equals its differences and is symmetric (−∂²V/∂q²)."""
    if which == "arm7":
        model, g = MultibodyManipulator.from_file(MODELS_DIR / "arm7.urdf"), [0.0, 0.0, -9.81]
    else:
        model, g = ClosedFormPlanarChain(**chain_params(3, seed=5)), [1.0, -9.81, 0.5]
    rng = np.random.default_rng(3)
    for _ in range(3):
        q = rng.uniform(-1.5, 1.5, model.n)
        tg = model.gravity_torque(q, g)
        V = model.potential_energy(InitializeAutoDiff(q).reshape(-1), g)
        np.testing.assert_allclose(-V.derivatives(), tg, rtol=1e-12, atol=1e-14)
        fd = central_gradient(lambda x: model.potential_energy(x, g), q)
        np.testing.assert_allclose(-fd, tg, rtol=1e-7, atol=1e-8 * np.abs(tg).max())
        ta = model.gravity_torque(InitializeAutoDiff(q).reshape(-1), g)
        np.testing.assert_allclose(ExtractValue(ta).reshape(-1), tg, rtol=1e-14, atol=1e-15)
        K = ExtractGradient(ta)
        np.testing.assert_allclose(K, central_gradient(lambda x: model.gravity_torque(x, g), q),
                                   rtol=1e-6, atol=1e-8)
        np.testing.assert_allclose(K, K.T, rtol=0, atol=1e-12 * np.abs(K).max())


def test_the_chains_gravity_is_symbolic_and_the_plants_says_it_is_not():
    chain = ClosedFormPlanarChain(**PAPER)
    x = [Variable("q0"), Variable("q1")]
    with np.errstate(all="ignore"):
        te = chain.gravity_torque(np.array([1.0 * xi for xi in x], dtype=object), G)
        Ve = chain.potential_energy(np.array([1.0 * xi for xi in x], dtype=object), G)
    q = np.array([0.7, -1.1])
    env = dict(zip(x, q))
    assert [t.Evaluate(env) for t in te] == pytest.approx(list(chain.gravity_torque(q, G)),
                                                          rel=1e-14)
    assert Ve.Evaluate(env) == pytest.approx(chain.potential_energy(q, G), rel=1e-14)
    plant = MultibodyManipulator.from_planar_chain(**PAPER)
    with pytest.raises(TypeError, match="AutoDiffXd"):
        plant.gravity_torque(np.array([1.0 * xi for xi in x], dtype=object), G)


@pytest.mark.parametrize("model", ["chain", "plant"])
def test_the_device_equation_takes_gravity_in_autodiff(model):
    """The device's rate (the analysis linearises it on AutoDiffXd) carries the gravity
    stiffness: its q-gradient equals central differences of the float rate."""
    m = (ClosedFormPlanarChain(**PAPER) if model == "chain"
         else MultibodyManipulator.from_planar_chain(**PAPER))
    q, v = np.array([0.4, -0.6]), np.array([0.5, -0.2])
    z = np.zeros(2)
    b = np.array([0.0025, 0.002])
    qa = InitializeAutoDiff(q).reshape(-1)
    va = np.array([AutoDiffXd(x, np.zeros(2)) for x in v], dtype=object)
    out = device_derivatives(m, qa, va, z * qa, z * qa, b, None, G)
    grad = ExtractGradient(np.array(out, dtype=object))[2:]
    fd = central_gradient(lambda x: np.array(device_derivatives(m, x, v, z, z, b, None, G)[2:]),
                          q)
    np.testing.assert_allclose(grad, fd, rtol=1e-6, atol=1e-6)
    assert np.abs(grad).max() > 10.0  # gravity's stiffness dominates here


# ---------------------------------------------------------------- a free device swings


def free_device(arm: dict, q0, *, gravity=G, duration=1.0, accuracy=1e-10) -> Scenario:
    """No motor torque (a virtual coupling of zero gains, no gravity compensation), no hand,
    no damping: only gravity acts."""
    n = len(q0)
    s = Scenario(
        name="free-swing", duration=duration,
        device=DeviceConfig(arm=ArmConfig(**arm), damping=[0.0] * n,
                            torque_limit=[math.inf] * n, q0=list(q0), v0=[0.0] * n,
                            gravity=list(gravity), gravity_compensation=False),
        proxy=ProxyConfig(arm=ArmConfig(**arm), q0=list(q0), v0=[0.0] * n),
        coupling=VirtualCoupling(K_vc=[0.0] * n, B_vc=[0.0] * n, b_v=[0.0013] * n),
        human=ForceProfile(waypoints=[[0.0] * (n + 1)]), walls=[])
    s.simulator.integration_scheme = "runge_kutta5"
    s.simulator.accuracy = accuracy
    return s.validate()


def test_a_one_joint_pendulum_swings_at_its_frequency():
    """Released 0.02 rad from hanging (θ = −π/2 with gravity along −y), the link swings with
    ω² = m g r / (I + m r²) and the period T₀ (1 + θ₀²/16 + 11 θ₀⁴/3072): measured from the
    log's zero crossings to 1e-7 (8e-10 measured)."""
    arm = {"masses": [0.05352], "inertias": [8.2e-5], "lengths": [0.1356]}
    theta0 = 0.02
    s = free_device(arm, [-math.pi / 2 + theta0], duration=3.0)
    r = simulate(s, backend="fast")
    x = r.q_device[:, 0] + math.pi / 2
    k = np.nonzero(np.sign(x[1:]) != np.sign(x[:-1]))[0]
    crossings = r.t[k] - x[k] * (r.t[k + 1] - r.t[k]) / (x[k + 1] - x[k])
    period = 2 * np.diff(crossings).mean()
    m, inertia, r_c = 0.05352, 8.2e-5, 0.1356 / 2
    T0 = 2 * math.pi / math.sqrt(m * 9.81 * r_c / (inertia + m * r_c**2))
    assert len(crossings) >= 9
    assert period == pytest.approx(T0 * (1 + theta0**2 / 16 + 11 * theta0**4 / 3072), rel=1e-7)


@pytest.mark.parametrize("continuous,accuracy,tol", [
    ("reference", 1e-10, 1e-8), ("compiled", 1e-10, 1e-8), ("plant", 1e-8, 1e-6)])
def test_a_free_device_under_gravity_keeps_its_energy(continuous, accuracy, tol):
    """The paper's device in a vertical plane, released from horizontal: it swings (through
    more than a radian) and, with no damping, friction, hand or motor, kinetic + potential
    energy is constant to the integrator's accuracy (relative to the largest kinetic energy;
    measured 1.7e-12 at RK5 1e-10, 8.5e-9 on the plant at 1e-8, 7.7e-7 at the default RK3
    1e-4). The ledger books the potential (``device_potential``) and closes the device's
    balance from the log."""
    s = free_device(PAPER, [0.0, 0.0], duration=1.0, accuracy=accuracy)
    r = simulate(s, continuous=continuous, servo="modular")
    L = energy_ledger(s, log_columns(r))
    kin, pot = L["device_kinetic"], L["device_potential"]
    assert np.ptp(r.q_device[:, 0]) > 1.0 and kin.max() > 1e-3  # it swings
    total = kin + pot
    assert np.abs(total - total[0]).max() <= tol * kin.max()
    assert np.abs(L["device_balance"]).max() <= tol * kin.max()
    for k in ("device_human_work", "device_motor_work", "device_dissipated"):
        assert np.abs(log_columns(r)[k]).max() == 0.0, k  # nothing else did work


@pytest.mark.parametrize("continuous", ["plant", "reference"])
def test_the_arm7_file_swings_under_gravity_keeping_its_energy(continuous):
    """A non-planar URDF arm (the plant backend's case) with gravity along −z: its y joints
    swing; the ledger's potential is Drake's CalcPotentialEnergy of the same arm."""
    s = n_joint_contact_task(model_file="arm7.urdf", duration=0.3)
    n = s.num_joints
    s.device.damping, s.device.v0 = [0.0] * n, [0.0] * n
    s.device.q0 = [0.0, 0.6, 0.0, -0.5, 0.0, 0.4, 0.0]
    s.device.gravity, s.device.gravity_compensation = [0.0, 0.0, -9.81], False
    s.coupling = VirtualCoupling(K_vc=[0.0] * n, B_vc=[0.0] * n, b_v=[0.05] * n)
    s.human = ForceProfile(waypoints=[[0.0] * (n + 1)])
    s.walls = []
    s.simulator.integration_scheme, s.simulator.accuracy = "runge_kutta5", 1e-8
    s.validate()
    r = simulate(s, continuous=continuous, servo="modular")
    L = energy_ledger(s, log_columns(r))
    assert np.ptp(r.q_device[:, 1]) > 0.1
    assert np.abs(L["device_balance"]).max() <= 1e-6 * L["device_kinetic"].max()


# ---------------------------------------------------------------- gravity off


def test_gravity_off_is_todays_device():
    """No gravity (None, an empty list, zeros) is the device of before, bit for bit."""
    from vtc_drake.loop.diagram import build_diagram

    for g in (None, [], [0.0, 0.0, 0.0], np.zeros(3)):
        assert device_gravity(g) is None
    with pytest.raises(ConfigError, match="3-vector"):
        device_gravity([0.0, -9.81])
    base = contact_task("vc")
    base.duration = 0.3
    zero = base.replace()
    zero.device.gravity = [0.0, 0.0, 0.0]
    zero.validate()
    for backend in ("python", "fast"):
        names = [sorted(x.get_name() for x in build_diagram(sc, backend=backend).GetSystems())
                 for sc in (base, zero)]
        assert names[0] == names[1]
        a, b = log_columns(simulate(base, backend=backend)), \
            log_columns(simulate(zero, backend=backend))
        assert a.keys() == b.keys()
        for k in a:
            assert np.array_equal(a[k], b[k]), k
    d = HapticDevice(ClosedFormPlanarChain(**PAPER), [0.0025, 0.002], gravity=[0.0, 0.0, 0.0])
    assert d.gravity is None
    assert HapticDevice(ClosedFormPlanarChain(**PAPER), [0.0, 0.0], gravity=G).gravity.tolist() \
        == G.tolist()
