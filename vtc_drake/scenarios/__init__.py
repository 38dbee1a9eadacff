"""Built-in scenarios: YAML files in this folder (``contact-task.yaml``,
``inertia-scaling.yaml``, ``saturation.yaml``), each starting and ending at rest with the
paper's parameters, and a generator of n-joint contact tasks for bigger devices."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from vtc_drake.config import (
    ConfigError,
    DeviceConfig,
    Scenario,
    WallConfig,
    coupling_kind,
    default_simulator_config,
    load_scenario,
    make_coupling,
    make_human,
    with_coupling,
)

__all__ = [
    "BUILTIN",
    "builtin_scenario",
    "contact_task",
    "get_scenario",
    "inertia_scaling",
    "n_joint_contact_task",
    "saturation",
]

#: the folder of the built-in scenarios' YAML files
BUILTIN_DIR = Path(__file__).parent
BUILTIN = {"contact-task": "contact-task.yaml", "inertia-scaling": "inertia-scaling.yaml",
           "saturation": "saturation.yaml", "tip-wall": "tip-wall.yaml",
           "elbow-contact": "elbow-contact.yaml", "cluttered-7dof": "cluttered-7dof.yaml",
           "contact-hold": "contact-hold.yaml"}


def _radau3():
    c = default_simulator_config()
    c.integration_scheme = "radau3"
    return c


def _builtin(name: str) -> Scenario:
    return load_scenario(BUILTIN_DIR / BUILTIN[name])


def contact_task(coupling: str = "vc") -> Scenario:
    """The built-in ``contact-task`` (``contact-task.yaml``): approach the paper's wall (proxy
    joint 0 > 0.75 rad), press and hold at three force levels long enough for quasi-static
    contact, release, come to rest (paper figs 3-4); with ``coupling`` 'vc' or 'transparent'."""
    s = _builtin("contact-task")
    if coupling != s.coupling.kind:
        s.coupling = with_coupling(s.coupling, coupling_kind(coupling, "coupling"))
    return s.validate()


def inertia_scaling(eta: float = 0.65) -> Scenario:
    """The built-in ``inertia-scaling`` (``inertia-scaling.yaml``): free-space "shaking" of
    joint 0, transparent coupling with inertia scaling ``eta`` (paper fig 5)."""
    s = _builtin("inertia-scaling")
    s.coupling.eta = eta  # validate() checks it and names it
    return s.validate()


def saturation(antiwindup: bool = True) -> Scenario:
    """The built-in ``saturation`` (``saturation.yaml``): a press whose torque exceeds the
    device's 0.12 N m limit, held, released; transparent coupling, the observer fed the
    applied torque (``antiwindup``, fig 7) or the commanded one (fig 6)."""
    s = _builtin("saturation")
    s.observer.antiwindup = bool(antiwindup)
    return s.validate()


def builtin_scenario(name: str) -> Scenario:
    try:
        return _builtin(name)
    except KeyError:
        raise ConfigError(
            f"scenario={name!r} is not a built-in scenario ({', '.join(BUILTIN)}) "
            "nor a YAML file"
        ) from None


def get_scenario(name_or_path: str) -> Scenario:
    """A built-in scenario by name, or a scenario loaded from a YAML file."""
    if name_or_path in BUILTIN:
        return builtin_scenario(name_or_path)
    p = Path(name_or_path)
    if p.suffix.lower() in (".yaml", ".yml") or p.exists():
        return load_scenario(p)
    return builtin_scenario(name_or_path)




def n_joint_contact_task(n: int = 7, *, model_file: str = "", coupling: str = "vc",
                         duration: float = 8.0, impedances: str = "uniform") -> Scenario:
    """A contact task for an n-joint arm (benchmarks, and a template for bigger devices).

    Device: the first n links of :data:`~vtc_drake.models.PLANAR7_PARAMETERS` (or the arm in
    ``model_file``); proxy: the same kinematics with half the inertia (a URDF arm: the same).
    Gains are chosen for these heavier links and meet the paper's eq (2) at 1 kHz: K_vc = 2,
    B_vc = 0.05, b_v = 0.05, b_d = 0.15 N m s per joint; the hand's impedance is K = 1,
    B = 0.3. The hand moves joint 0 into a wall at 0.75 rad and back; the other joints are
    held at 0.

    ``impedances="uniform"`` gives every joint those values. ``"inertia"`` scales joint j's
    (b_d, B_vc, K_vc, b_v and the hand's K and B) by ``M_jj(q0) / M_00(q0)`` of the device:
    every joint then has joint 0's time constants, and eq (2) holds joint by joint because
    both of its sides scale alike. A light wrist needs it: on the URDF arm's wrist
    (M_66 ≈ 1.2e-5 kg m²) the uniform damping makes poles near (0.15 + 0.3) / 1.2e-5 ≈
    4e4 rad/s, which only an implicit integrator (radau3) takes in about one step a period.
    """
    from vtc_drake.config import ArmConfig, ProxyConfig
    from vtc_drake.models import PLANAR7_PARAMETERS
    from vtc_drake.plan import arm_model

    if impedances not in ("uniform", "inertia"):
        raise ConfigError(f"impedances={impedances!r} must be 'uniform' or 'inertia'")
    if not 1 <= n <= 7 and not model_file:
        raise ConfigError(f"n={n!r} must be in [1, 7] for the built-in chain")
    if model_file:
        dev_arm = ArmConfig(model_file=model_file)
        n = dev_arm.num_joints
        prox_arm = ArmConfig(model_file=model_file)
    else:
        p = PLANAR7_PARAMETERS
        dev_arm = ArmConfig(masses=p["masses"][:n], inertias=p["inertias"][:n],
                            lengths=p["lengths"][:n])
        prox_arm = ArmConfig(masses=[0.5 * m for m in p["masses"][:n]],
                             inertias=[0.5 * i for i in p["inertias"][:n]],
                             lengths=p["lengths"][:n])
    zeros = [0.0] * n
    scale = np.ones(n)
    if impedances == "inertia":
        d = np.diag(arm_model(dev_arm, "device.arm").mass_matrix(np.zeros(n)))
        scale = d / d[0]
    sc = [float(x) for x in scale]
    wp = [[t, q] + [0.0] * (n - 1) for t, q in
          [(0.0, 0.0), (0.3, 0.0), (1.5, 1.2), (4.0, 1.2), (5.5, 0.0)]]
    return Scenario(
        name=(f"contact-task-{n}dof" + ("-urdf" if model_file else "")
              + ("-scaled" if impedances == "inertia" else "")),
        duration=duration,
        device=DeviceConfig(arm=dev_arm, damping=[0.15 * x for x in sc],
                            torque_limit=[float("inf")] * n, q0=list(zeros), v0=list(zeros)),
        proxy=ProxyConfig(arm=prox_arm, q0=list(zeros), v0=list(zeros)),
        coupling=make_coupling(coupling, B_vc=[0.05 * x for x in sc],
                                K_vc=[2.0 * x for x in sc], b_v=[0.05 * x for x in sc]),
        walls=[WallConfig(stiffness=50.0, damping=0.5)],
        human=make_human(stiffness=[1.0 * x for x in sc], damping=[0.3 * x for x in sc],
                         waypoints=wp),
        # uniform impedances on the URDF arm's light wrist are poles near 4e4 rad/s:
        # explicit RK3 needs ~16 steps a period there, implicit Radau3 about one
        simulator=_radau3() if model_file and impedances == "uniform" else
        default_simulator_config(),
    )
