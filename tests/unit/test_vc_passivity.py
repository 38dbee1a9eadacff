"""VC with gains meeting the paper's eq (2) never creates energy (docs/model.md, Couplings), checked on
the nonlinear sampled-data loop with a random passive human and two walls."""

from __future__ import annotations

import numpy as np

from vtc_drake.config import DeviceConfig, ImpedanceHand, Scenario, VirtualCoupling, WallConfig
from vtc_drake.loop.simulate import simulate
from vtc_drake.plan import arm_models as device_models


def random_human_run(seed, *, damping, b_v, B_vc, K_vc, duration, faults=None):
    rng = np.random.default_rng(seed)
    # start at rest; a new random hand set-point every 0.4 s (smooth minimum-jerk moves)
    times = np.arange(0.4, duration, 0.4)
    waypoints = [[0.0, 0.0, 0.0]] + [[float(t), *rng.uniform(-1.2, 1.2, 2).tolist()]
                                     for t in times]
    walls = [
        WallConfig(damping=0.0),
        WallConfig(joint=0, position=-0.75, side=-1, damping=0.0),
        WallConfig(joint=1, position=0.6, side=1, damping=0.0),
    ]
    s = Scenario(
        name=f"random-human-{seed}",
        duration=duration,
        device=DeviceConfig(damping=damping),
        coupling=VirtualCoupling(b_v=b_v, B_vc=B_vc, K_vc=K_vc),
        walls=walls,
        # a passive human: an impedance (random stiffness) about random set-points; the
        # energy it puts in is measured exactly as ∫ F_humanᵀ q̇ dt by the device
        human=ImpedanceHand(
            stiffness=rng.uniform(0.02, 0.3, 2).tolist(),
            damping=[0.0, 0.0],
            waypoints=waypoints,
        ),
    )
    if faults is not None:
        s.faults = faults
    r = simulate(s.validate())
    dev, _, _ = device_models(s)
    kin = np.array([0.5 * v @ dev.mass_matrix(q) @ v for q, v in zip(r.q_device, r.qd_device)])
    e = r.error
    spring = 0.5 * np.einsum("ki,ij,kj->k", e, np.diag(K_vc), e)
    wall = np.zeros(len(r.t))
    for w in walls:
        depth = np.maximum(w.side * (r.q_proxy[:, w.joint] - w.position), 0.0)
        wall += 0.5 * w.stiffness * depth**2
    stored = kin + r.proxy_energy + spring + wall
    # energy the loop has dissipated so far = what the human put in − what is stored
    return r, r.energy["human_work"] - stored, stored


def test_vc_meeting_eq2_never_creates_energy_with_a_random_passive_human():
    from analysis.lti.passivity import vc_passivity_margins

    gains = dict(damping=[0.0025, 0.002], b_v=[0.0015, 0.0013], B_vc=[0.001, 0.0008],
                 K_vc=[0.14, 0.12])
    assert vc_passivity_margins(gains["damping"], gains["B_vc"], gains["K_vc"], gains["b_v"],
                                1e-3).passive
    r, dissipated, stored = random_human_run(1, duration=12.0, **gains)
    assert r.contact.mean() > 0.02  # the walls were really hit
    # the sampled-data storage is evaluated at the ticks: allow rounding-level slack only
    assert dissipated.min() > -1e-6 * stored.max()
    assert r.energy["human_work"].min() >= -1e-12


def test_the_same_check_catches_vc_violating_eq2():
    """The paper's stiffness with no damping anywhere violates eq (2): the sampled coupling
    then creates energy, and the check above sees it."""
    from analysis.lti.passivity import vc_passivity_margins

    gains = dict(damping=[0.0, 0.0], b_v=[0.0, 0.0], B_vc=[0.0, 0.0], K_vc=[0.14, 0.12])
    assert not vc_passivity_margins(gains["damping"], gains["B_vc"], gains["K_vc"],
                                    gains["b_v"], 1e-3).passive
    r, dissipated, stored = random_human_run(1, duration=1.2, **gains)
    assert dissipated.min() < -1e-3 * stored.max()
