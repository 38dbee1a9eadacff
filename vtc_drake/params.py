"""Configuration dataclasses: every parameter of a haptic scenario, with the paper's defaults.

Each dataclass validates itself on construction (``__post_init__``) and raises
:class:`ConfigError` (a ``ValueError``) whose message names the field path and the value, e.g.
``device.arm.masses[1]=-0.1 must be > 0``. Scenarios load from YAML with Drake's
``yaml_load_typed``; unknown keys are rejected.

Units: SI throughout (kg, m, kg m^2, rad, N m, N m s, s). Per-joint quantities are lists with one
entry per joint. The paper's values are in :func:`paper_device_arm`, :func:`paper_proxy_arm` and
the defaults of :class:`CouplingConfig` / :class:`WallConfig` / :class:`ObserverConfig`.
"""

import dataclasses as dc
import math
import os
from pathlib import Path
from typing import Optional

import numpy as np

__all__ = [
    "ConfigError",
    "ArmConfig",
    "DeviceConfig",
    "ProxyConfig",
    "CouplingConfig",
    "ObserverConfig",
    "OnsetConfig",
    "WallConfig",
    "SineConfig",
    "HumanConfig",
    "IntegratorConfig",
    "Scenario",
    "paper_device_arm",
    "paper_proxy_arm",
    "load_scenario",
    "save_scenario",
]


class ConfigError(ValueError):
    """A configuration value is invalid; the message names the field and the value."""


# ---------------------------------------------------------------------------------------------
# validation helpers


def _finite(path: str, x) -> float:
    try:
        v = float(x)
    except (TypeError, ValueError):
        raise ConfigError(f"{path}={x!r} must be a number") from None
    if not math.isfinite(v):
        raise ConfigError(f"{path}={x!r} must be finite")
    return v


def _positive(path: str, x) -> float:
    v = _finite(path, x)
    if v <= 0.0:
        raise ConfigError(f"{path}={x!r} must be > 0")
    return v


def _nonneg(path: str, x) -> float:
    v = _finite(path, x)
    if v < 0.0:
        raise ConfigError(f"{path}={x!r} must be >= 0")
    return v


def _vector(path: str, xs, n: int | None = None, check=_finite) -> list[float]:
    if isinstance(xs, (str, bytes)) or not hasattr(xs, "__len__"):
        raise ConfigError(f"{path}={xs!r} must be a list of numbers")
    if n is not None and len(xs) != n:
        raise ConfigError(f"{path}={list(xs)!r} must have {n} entries (one per joint), has {len(xs)}")
    return [check(f"{path}[{i}]", x) for i, x in enumerate(xs)]


def _matrix_or_diag(path: str, xs, n: int, *, psd: bool) -> np.ndarray:
    """A gain given as a per-joint list (diagonal) or as an n x n nested list."""
    if len(xs) == n and all(not hasattr(x, "__len__") for x in xs):
        d = _vector(path, xs, n, _nonneg if psd else _finite)
        return np.diag(d)
    if len(xs) != n or any(not hasattr(r, "__len__") or len(r) != n for r in xs):
        raise ConfigError(f"{path}={xs!r} must be {n} numbers (diagonal) or a {n}x{n} matrix")
    K = np.array([[_finite(f"{path}[{i}][{j}]", x) for j, x in enumerate(r)] for i, r in enumerate(xs)])
    if psd:
        if not np.allclose(K, K.T, rtol=1e-12, atol=1e-15):
            raise ConfigError(f"{path}={xs!r} must be symmetric")
        lam = np.linalg.eigvalsh(K)
        if lam[0] < -1e-12 * max(1.0, abs(lam[-1])):
            raise ConfigError(f"{path}={xs!r} must be positive semidefinite (eigenvalues {lam})")
    return K


# ---------------------------------------------------------------------------------------------
# arms


@dc.dataclass
class ArmConfig:
    """A fixed-base serial arm: a closed-form planar chain or a URDF/SDFormat file.

    Planar chain: ``masses``, ``inertias`` (about each link's centre of mass), ``lengths`` and
    optionally ``coms`` (distance of the centre of mass from the proximal joint; empty: mid-link).
    File: ``model_file`` (relative paths resolve against the YAML file's folder, or the packaged
    ``vtc_drake/models`` folder); the link lists are then ignored except ``lengths`` for drawing.
    """

    masses: list[float] = dc.field(default_factory=list)
    inertias: list[float] = dc.field(default_factory=list)
    lengths: list[float] = dc.field(default_factory=list)
    coms: list[float] = dc.field(default_factory=list)
    model_file: str = ""

    def validate(self, path: str) -> None:
        if self.model_file:
            return
        n = len(self.masses)
        if n < 1:
            raise ConfigError(f"{path}.masses={self.masses!r} must list at least one link")
        _vector(f"{path}.masses", self.masses, n, _positive)
        _vector(f"{path}.inertias", self.inertias, n, _nonneg)
        _vector(f"{path}.lengths", self.lengths, n, _positive)
        if self.coms:
            _vector(f"{path}.coms", self.coms, n, _nonneg)
            for i, (c, l) in enumerate(zip(self.coms, self.lengths)):
                if c > l:
                    raise ConfigError(f"{path}.coms[{i}]={c!r} must be <= lengths[{i}]={l!r}")

    @property
    def num_joints(self) -> int:
        if self.model_file:
            return self.build().n
        return len(self.masses)

    def resolved_model_file(self) -> Path:
        p = Path(os.path.expandvars(os.path.expanduser(self.model_file)))
        if not p.is_absolute() and not p.exists():
            packaged = Path(__file__).parent / "models" / p
            if packaged.exists():
                p = packaged
        if not p.exists():
            raise ConfigError(f"model_file={self.model_file!r}: no such file")
        return p

    def build(self, scale: float = 1.0):
        """The :class:`~vtc_drake.dynamics.ManipulatorModel` of this arm (inertias x ``scale``)."""
        from vtc_drake.dynamics import ClosedFormPlanarChain, MultibodyManipulator

        if self.model_file:
            model = MultibodyManipulator.from_file(str(self.resolved_model_file()))
        else:
            model = ClosedFormPlanarChain(
                masses=self.masses,
                inertias=self.inertias,
                lengths=self.lengths,
                coms=self.coms or None,
            )
        return model if scale == 1.0 else model.scaled(scale)

    def draw_lengths(self) -> list[float]:
        if self.lengths:
            return list(self.lengths)
        return [0.1] * self.num_joints


def paper_device_arm() -> ArmConfig:
    """Phantom Omni, 2 of its 3 joints (paper sec. 4, least-squares estimate); mid-link COM."""
    return ArmConfig(
        masses=[0.05352, 0.03277], inertias=[8.2e-5, 2.1e-5], lengths=[0.1356, 0.0877]
    )


def paper_proxy_arm() -> ArmConfig:
    """The paper's 2-link virtual proxy (sec. 4); mid-link COM."""
    return ArmConfig(
        masses=[0.00167, 0.001], inertias=[2.5589e-4, 6.4094e-5], lengths=[1.356, 0.877]
    )


# ---------------------------------------------------------------------------------------------
# subsystems


@dc.dataclass
class DeviceConfig:
    """The continuous-time haptic device.

    ``damping`` is the physical joint damping b_d (never commanded, never saturated);
    ``torque_limit`` the per-joint motor limit (``.inf`` for none). The couplings and the
    observer use an *estimated* model: ``estimate_arm`` if given, else ``arm`` with every
    inertia multiplied by ``inertia_estimate_scale`` (1.0 = perfect knowledge).
    """

    arm: ArmConfig = dc.field(default_factory=paper_device_arm)
    damping: list[float] = dc.field(default_factory=lambda: [0.0025, 0.002])
    torque_limit: list[float] = dc.field(default_factory=lambda: [math.inf, math.inf])
    q0: list[float] = dc.field(default_factory=lambda: [0.0, 0.0])
    v0: list[float] = dc.field(default_factory=lambda: [0.0, 0.0])
    inertia_estimate_scale: float = 1.0
    estimate_arm: Optional[ArmConfig] = None

    def validate(self, path: str, n: int) -> None:
        self.arm.validate(f"{path}.arm")
        _vector(f"{path}.damping", self.damping, n, _nonneg)
        _vector(f"{path}.torque_limit", self.torque_limit, n, _lim)
        _vector(f"{path}.q0", self.q0, n)
        _vector(f"{path}.v0", self.v0, n)
        _positive(f"{path}.inertia_estimate_scale", self.inertia_estimate_scale)
        if self.estimate_arm is not None:
            self.estimate_arm.validate(f"{path}.estimate_arm")


def _lim(path, x):
    try:
        v = float(x)
    except (TypeError, ValueError):
        raise ConfigError(f"{path}={x!r} must be a number") from None
    if math.isnan(v) or v <= 0.0:
        raise ConfigError(f"{path}={x!r} must be > 0 (use .inf for no limit)")
    return v


@dc.dataclass
class ProxyConfig:
    """The discrete-time virtual proxy (NPMI)."""

    arm: ArmConfig = dc.field(default_factory=paper_proxy_arm)
    q0: list[float] = dc.field(default_factory=lambda: [0.0, 0.0])
    v0: list[float] = dc.field(default_factory=lambda: [0.0, 0.0])

    def validate(self, path: str, n: int) -> None:
        self.arm.validate(f"{path}.arm")
        _vector(f"{path}.q0", self.q0, n)
        _vector(f"{path}.v0", self.v0, n)


@dc.dataclass
class CouplingConfig:
    """Device-proxy coupling.

    ``kind``: ``"vc"`` standard virtual coupling (paper eq 1) or ``"pd"`` the transparent
    passive-decomposition coupling (eqs 18-19). Gains are per-joint lists (diagonal) or n x n
    matrices. ``eta`` scales the apparent inertia of the coordinated device+proxy (pd only).
    ``coupling_terms`` adds the C_LE/C_EL terms (the paper omits them). ``human_force``: the F1
    fed to the pd feedforward, ``"estimated"`` (observer) or ``"true"`` (an ideal force sensor).
    """

    kind: str = "vc"
    B_vc: list[float] = dc.field(default_factory=lambda: [0.001, 0.0008])
    K_vc: list[float] = dc.field(default_factory=lambda: [0.14, 0.12])
    b_v: list[float] = dc.field(default_factory=lambda: [0.0015, 0.0013])
    eta: float = 1.0
    coupling_terms: bool = False
    human_force: str = "estimated"

    def validate(self, path: str, n: int) -> None:
        if self.kind not in ("vc", "pd"):
            raise ConfigError(f"{path}.kind={self.kind!r} must be 'vc' or 'pd'")
        for name in ("B_vc", "K_vc", "b_v"):
            _matrix_or_diag(f"{path}.{name}", getattr(self, name), n, psd=True)
        _positive(f"{path}.eta", self.eta)
        if self.human_force not in ("estimated", "true"):
            raise ConfigError(
                f"{path}.human_force={self.human_force!r} must be 'estimated' or 'true'"
            )

    def matrices(self, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return tuple(
            _matrix_or_diag(f"coupling.{k}", getattr(self, k), n, psd=True)
            for k in ("B_vc", "K_vc", "b_v")
        )


@dc.dataclass
class ObserverConfig:
    """Human-force disturbance observer (Chen et al. 2000; paper eqs 23-26).

    ``p = Y q̇``, ``L = Y M^{-1}``. ``gain`` empty: Chen's two-link choice
    ``Y = c [[1, 0], [1, 1]]`` for n = 2 and ``Y = c I`` otherwise; or an explicit n x n ``Y``
    (e.g. from :func:`analysis.observer_design.design_observer`). ``antiwindup``: feed the
    observer the applied (saturated) torque (True, the paper's fix) or the commanded one.
    ``sampling``: ``"discrete"`` (default: run at the servo period from the device samples,
    as a haptic servo runs it; the exact zero-order-hold discretisation of the error dynamics,
    :class:`~vtc_drake.systems.force_observer.DiscreteForceObserver`) or ``"continuous"`` (the
    paper's continuous-time observer, integrated with the device; its fast pole on the light
    distal joint makes the integrator take about twice the steps).
    """

    c: float = 0.035
    gain: list[list[float]] = dc.field(default_factory=list)
    antiwindup: bool = True
    sampling: str = "discrete"

    def validate(self, path: str, n: int) -> None:
        _positive(f"{path}.c", self.c)
        if self.sampling not in ("continuous", "discrete"):
            raise ConfigError(
                f"{path}.sampling={self.sampling!r} must be 'continuous' or 'discrete'")
        if self.gain:
            _matrix_or_diag(f"{path}.gain", self.gain, n, psd=False)

    def gain_matrix(self, n: int) -> np.ndarray:
        if self.gain:
            return _matrix_or_diag("observer.gain", self.gain, n, psd=False)
        if n == 2:
            return self.c * np.array([[1.0, 0.0], [1.0, 1.0]])
        return self.c * np.eye(n)


@dc.dataclass
class OnsetConfig:
    """Impulsive contact onset (Constantinescu et al. 2005).

    At the tick where contact begins, an inelastic impulse removes the proxy's approach
    velocity, and the device receives a torque pulse ``-side * pulse_gain * v_approach`` for
    ``pulse_duration`` seconds (rounded to whole ticks). ``enabled: false`` turns both off.
    """

    enabled: bool = True
    pulse_gain: float = 0.02
    pulse_duration: float = 0.01

    def validate(self, path: str) -> None:
        _nonneg(f"{path}.pulse_gain", self.pulse_gain)
        _nonneg(f"{path}.pulse_duration", self.pulse_duration)


@dc.dataclass
class WallConfig:
    """A unilateral joint-space wall on the proxy: inside when ``side * (q[joint] - position) > 0``.

    ``side`` is ``+1`` (the wall occupies q > position, the paper's wall) or ``-1``. The penalty
    ``stiffness * depth + damping * depth_rate`` only pushes out, never pulls.
    """

    joint: int = 0
    position: float = 0.75
    side: int = 1
    stiffness: float = 20.0
    damping: float = 0.03
    onset: OnsetConfig = dc.field(default_factory=OnsetConfig)

    def validate(self, path: str, n: int) -> None:
        if not isinstance(self.joint, int) or not 0 <= self.joint < n:
            raise ConfigError(f"{path}.joint={self.joint!r} must be a joint index in [0, {n})")
        _finite(f"{path}.position", self.position)
        if self.side not in (1, -1):
            raise ConfigError(f"{path}.side={self.side!r} must be +1 or -1")
        _nonneg(f"{path}.stiffness", self.stiffness)
        _nonneg(f"{path}.damping", self.damping)
        self.onset.validate(f"{path}.onset")


@dc.dataclass
class SineConfig:
    """A sinusoid added to the hand's intended trajectory (``kind: impedance``) or force profile:
    ``amplitude[i] * sin(2 pi frequency (t - start))`` between ``start`` and ``stop``, faded in
    and out over ``ramp`` seconds (smooth, so the motion starts and ends at rest)."""

    amplitude: list[float] = dc.field(default_factory=list)
    frequency: float = 1.5
    start: float = 0.5
    stop: float = 7.0
    ramp: float = 0.5

    def validate(self, path: str, n: int) -> None:
        _vector(f"{path}.amplitude", self.amplitude, n)
        _positive(f"{path}.frequency", self.frequency)
        _nonneg(f"{path}.start", self.start)
        _finite(f"{path}.stop", self.stop)
        _nonneg(f"{path}.ramp", self.ramp)
        if self.stop < self.start + 2 * self.ramp:
            raise ConfigError(
                f"{path}.stop={self.stop!r} must be >= start + 2 * ramp = "
                f"{self.start + 2 * self.ramp!r}"
            )


@dc.dataclass
class HumanConfig:
    """The human operator (the paper used a person; we model one).

    ``kind: impedance``: ``F1 = K_h (q_h(t) - q1) - B_h q̇1`` with the intended hand trajectory
    ``q_h`` through ``waypoints`` (each ``[t, q_0, ..., q_{n-1}]``), joined by minimum-jerk
    segments (held between equal waypoints), plus an optional ``sine``. ``kind: force``: the
    waypoints are torques ``[t, F_0, ...]``, i.e. a pure force-profile human.
    """

    kind: str = "impedance"
    stiffness: list[float] = dc.field(default_factory=lambda: [0.1, 0.1])
    damping: list[float] = dc.field(default_factory=lambda: [0.02, 0.02])
    waypoints: list[list[float]] = dc.field(default_factory=lambda: [[0.0, 0.0, 0.0]])
    sine: Optional[SineConfig] = None

    def validate(self, path: str, n: int) -> None:
        if self.kind not in ("impedance", "force"):
            raise ConfigError(f"{path}.kind={self.kind!r} must be 'impedance' or 'force'")
        _vector(f"{path}.stiffness", self.stiffness, n, _nonneg)
        _vector(f"{path}.damping", self.damping, n, _nonneg)
        if not self.waypoints:
            raise ConfigError(f"{path}.waypoints=[] must have at least one waypoint")
        t_prev = -math.inf
        for i, w in enumerate(self.waypoints):
            _vector(f"{path}.waypoints[{i}]", w, n + 1)
            if w[0] < t_prev:
                raise ConfigError(
                    f"{path}.waypoints[{i}][0]={w[0]!r} must not be before the previous "
                    f"waypoint's time {t_prev!r}"
                )
            t_prev = w[0]
        if self.sine is not None:
            self.sine.validate(f"{path}.sine", n)


@dc.dataclass
class IntegratorConfig:
    """Continuous-time integration of the device and observer (Drake ``IntegratorBase``).

    ``scheme``: a name accepted by ``pydrake.systems.analysis.ResetIntegratorFromFlags``
    (``runge_kutta3``, ``runge_kutta5``, ``radau3``, ``runge_kutta2`` ...). ``max_step``: 0 means
    one sampling period. ``accuracy`` is the target accuracy of error-controlled schemes.
    The default (error-controlled RK3, 1e-4) keeps the device within 1e-6 rad of a
    tight-tolerance (RK5, 1e-12) run of the contact task (``benchmarks/run.py`` measures it)
    with about 1.5 steps per period: the human's damping on the light distal joint is a fast
    pole (≈ 260 rad/s). Fixed-step RK3 at one period is 1e-5 rad (VC) to 3e-3 rad (PD) off.
    With a continuous observer (``observer.sampling``), use 1e-5.
    """

    scheme: str = "runge_kutta3"
    max_step: float = 0.0
    accuracy: float = 1e-4
    fixed_step: bool = False

    def validate(self, path: str) -> None:
        _nonneg(f"{path}.max_step", self.max_step)
        _positive(f"{path}.accuracy", self.accuracy)


# ---------------------------------------------------------------------------------------------
# the scenario


@dc.dataclass
class Scenario:
    """Everything needed to build and simulate one haptic interaction."""

    name: str = "custom"
    period: float = 1e-3
    duration: float = 8.0
    device: DeviceConfig = dc.field(default_factory=DeviceConfig)
    proxy: ProxyConfig = dc.field(default_factory=ProxyConfig)
    coupling: CouplingConfig = dc.field(default_factory=CouplingConfig)
    observer: ObserverConfig = dc.field(default_factory=ObserverConfig)
    walls: list[WallConfig] = dc.field(default_factory=list)
    human: HumanConfig = dc.field(default_factory=HumanConfig)
    integrator: IntegratorConfig = dc.field(default_factory=IntegratorConfig)

    def __post_init__(self):
        self.validate()

    @property
    def num_joints(self) -> int:
        return self.device.arm.num_joints

    @property
    def num_ticks(self) -> int:
        return int(round(self.duration / self.period))

    def validate(self) -> "Scenario":
        """Check every field; raise :class:`ConfigError` naming the first bad one."""
        _positive("period", self.period)
        _positive("duration", self.duration)
        if self.duration < self.period:
            raise ConfigError(f"duration={self.duration!r} must be >= period={self.period!r}")
        self.device.arm.validate("device.arm")
        self.proxy.arm.validate("proxy.arm")
        n = self.device.arm.num_joints
        n2 = self.proxy.arm.num_joints
        if n2 != n:
            raise ConfigError(
                f"proxy.arm has {n2} joints but device.arm has {n}: the coupling needs "
                "kinematically similar device and proxy (same joint count)"
            )
        self.device.validate("device", n)
        if self.device.estimate_arm is not None and self.device.estimate_arm.num_joints != n:
            raise ConfigError(
                f"device.estimate_arm has {self.device.estimate_arm.num_joints} joints, "
                f"device.arm has {n}"
            )
        self.proxy.validate("proxy", n)
        self.coupling.validate("coupling", n)
        self.observer.validate("observer", n)
        for i, w in enumerate(self.walls):
            w.validate(f"walls[{i}]", n)
        self.human.validate("human", n)
        self.integrator.validate("integrator")
        return self

    def replace(self, **changes) -> "Scenario":
        """A validated copy with top-level fields replaced (nested: pass a new dataclass)."""
        return dc.replace(self, **changes)


def load_scenario(path: str | os.PathLike) -> Scenario:
    """Load a :class:`Scenario` from a YAML file (unknown keys are an error).

    Missing keys take the dataclass defaults (the paper's parameters). A relative
    ``model_file`` resolves against the YAML file's folder.
    """
    from pydrake.common.yaml import yaml_load_typed

    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"scenario file {str(path)!r}: no such file")
    try:
        s = yaml_load_typed(schema=Scenario, filename=str(p))
    except ConfigError:
        raise
    except RuntimeError as e:  # Drake reports unknown keys and type errors as RuntimeError
        raise ConfigError(f"{p}: {e}") from None
    except ValueError as e:
        raise ConfigError(f"{p}: {e}") from None
    for arm in (s.device.arm, s.proxy.arm, s.device.estimate_arm):
        if arm is not None and arm.model_file and not Path(arm.model_file).is_absolute():
            cand = p.parent / arm.model_file
            if cand.exists():
                arm.model_file = str(cand)
    return s.validate()


def save_scenario(s: Scenario, path: str | os.PathLike) -> Path:
    """Write a scenario as YAML (atomically)."""
    from pydrake.common.yaml import yaml_dump_typed

    from vtc_drake._io import atomic_write_text

    return atomic_write_text(Path(path), yaml_dump_typed(s))
