"""Configuration dataclasses: every parameter of a haptic scenario, with the paper's defaults.

The dataclasses are plain data, as Drake's YAML loader fills them (``yaml_load_typed``; the
files are read by :mod:`vtc_drake.config.yaml_io`). :meth:`Scenario.validate` checks every
value and raises :class:`ConfigError` (a ``ValueError``) whose message names the field path
and the value, e.g. ``device.arm.masses[1]=-0.1 must be > 0``; :func:`vtc_drake.plan.resolve`
calls it once, on its own copy, and adds the checks that need a model.

Units: SI throughout (kg, m, kg m^2, rad, N m, N m s, s). Per-joint quantities are lists with one
entry per joint. The paper's values are in :func:`paper_device_arm`, :func:`paper_proxy_arm` and
the defaults of :class:`CouplingConfig` / :class:`WallConfig` / :class:`ObserverConfig`.
"""

import copy
import dataclasses as dc
import functools
import math
import os
from pathlib import Path
from typing import ClassVar, Optional, Union

import numpy as np
from pydrake.common.schema import Transform
from pydrake.systems.analysis import SimulatorConfig

from vtc_drake.config.checks import (
    Gain,
    as_gain,
    collect_errors,
    finite,
    matrix_or_diag,
    nonneg,
    positive,
    vector,
)
from vtc_drake.config.device import (
    ActuatorConfig,
    EncoderSensing,
    FrictionConfig,
    IdealSensing,
    SENSING_KINDS,
    SensingConfig,
)
from vtc_drake.errors import ConfigError

__all__ = [
    "ConfigError",
    "ArmConfig",
    "DeviceConfig",
    "ProxyConfig",
    "COUPLING_KINDS",
    "EnergyTank",
    "NoPassivity",
    "PASSIVITY_KINDS",
    "PassivityConfig",
    "PoPc",
    "CouplingConfig",
    "CustomCoupling",
    "TransparentCoupling",
    "VirtualCoupling",
    "coupling_kind",
    "make_coupling",
    "with_coupling",
    "ObserverConfig",
    "OnsetConfig",
    "WallConfig",
    "OBJECT_KINDS",
    "ObjectConfig",
    "HalfSpace",
    "Box",
    "Sphere",
    "Cylinder",
    "Capsule",
    "Mesh",
    "SineConfig",
    "HUMAN_KINDS",
    "ForceProfile",
    "HumanConfig",
    "ImpedanceHand",
    "TaskSpaceHand",
    "make_human",
    "default_simulator_config",
    "Scenario",
    "paper_device_arm",
    "paper_proxy_arm",
    "DeviceFaults",
    "ActuatorConfig",
    "EncoderSensing",
    "FrictionConfig",
    "IdealSensing",
    "SensingConfig",
]


# ---------------------------------------------------------------------------------------------
# arms


#: the degrees of freedom of each joint type of URDF and SDFormat (Drake's parsers)
_JOINT_DOFS = {"revolute": 1, "continuous": 1, "prismatic": 1, "screw": 1, "universal": 2,
               "revolute2": 2, "planar": 3, "ball": 3, "floating": 6, "fixed": 0}


@functools.lru_cache(maxsize=32)
def _file_joint_count(path: str, mtime_ns: int) -> int:
    """The movable joints of a URDF/SDFormat file, from its XML (once per version of the
    file): the config layer sizes its per-joint lists without building the model."""
    import xml.etree.ElementTree as ET

    try:
        root = ET.parse(path).getroot()
    except (ET.ParseError, OSError) as e:
        raise ConfigError(f"model_file={path!r}: not readable XML ({e})") from None
    joints = root.iter("joint")
    return sum(_JOINT_DOFS.get(j.get("type", ""), 0) for j in joints
               if j.get("type") is not None)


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
        if not isinstance(self.model_file, str):
            raise ConfigError(f"{path}.model_file={self.model_file!r} must be a path (a string)")
        for name in ("masses", "inertias", "lengths", "coms"):  # arrays are lists
            v = getattr(self, name)
            if isinstance(v, np.ndarray):
                setattr(self, name, v.tolist())
            elif not isinstance(v, (list, tuple)):
                raise ConfigError(f"{path}.{name}={v!r} must be a list of numbers (one per "
                                  "link)")
        if self.model_file:
            if self.num_joints < 1:  # resolves the file (an error names it) and reads it
                raise ConfigError(f"{path}.model_file={self.model_file!r}: no movable joint "
                                  "in the file (a URDF/SDFormat arm has revolute or "
                                  "prismatic joints)")
            return
        n = len(self.masses)
        if n < 1:
            raise ConfigError(f"{path}.masses={self.masses!r} must list at least one link")
        collect_errors(
            lambda: vector(f"{path}.masses", self.masses, n, positive),
            lambda: vector(f"{path}.inertias", self.inertias, n, nonneg),
            lambda: vector(f"{path}.lengths", self.lengths, n, positive))
        if self.coms:
            vector(f"{path}.coms", self.coms, n, nonneg)
            for i, (c, l) in enumerate(zip(self.coms, self.lengths)):
                if c > l:
                    raise ConfigError(f"{path}.coms[{i}]={c!r} must be <= lengths[{i}]={l!r}")

    @property
    def num_joints(self) -> int:
        """The joint count: a planar chain's links, a model file's movable joints (counted in
        its XML; :func:`vtc_drake.plan.resolve` checks the count against the built model)."""
        if self.model_file:
            path = self.resolved_model_file()
            return _file_joint_count(str(path), path.stat().st_mtime_ns)
        return len(self.masses)

    def resolved_model_file(self) -> Path:
        p = Path(os.path.expandvars(os.path.expanduser(self.model_file)))
        if not p.is_absolute() and not p.exists():
            packaged = Path(__file__).resolve().parents[1] / "models" / p
            if packaged.exists():
                p = packaged
        if not p.exists():
            raise ConfigError(f"model_file={self.model_file!r}: no such file")
        return p

    def draw_lengths(self) -> list[float]:
        """The link lengths a planar drawing uses: ``lengths`` when it has one per joint (a
        model file's arm inherits the default list, which is then not its own), else 0.1 m."""
        n = self.num_joints
        if len(self.lengths) == n:
            return list(self.lengths)
        return [0.1] * n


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
    sensing: SensingConfig = dc.field(default_factory=IdealSensing)
    friction: FrictionConfig = dc.field(default_factory=FrictionConfig)
    gravity: list[float] = dc.field(default_factory=list)
    gravity_compensation: bool = True
    actuator: ActuatorConfig = dc.field(default_factory=ActuatorConfig)

    def validate(self, path: str, n: int, period: float | None = None) -> None:
        if not isinstance(self.arm, ArmConfig):
            raise ConfigError(f"{path}.arm={self.arm!r} must be an ArmConfig")
        self.arm.validate(f"{path}.arm")
        collect_errors(
            lambda: vector(f"{path}.damping", self.damping, n, nonneg),
            lambda: vector(f"{path}.torque_limit", self.torque_limit, n, _lim),
            lambda: vector(f"{path}.q0", self.q0, n),
            lambda: vector(f"{path}.v0", self.v0, n),
            lambda: positive(f"{path}.inertia_estimate_scale", self.inertia_estimate_scale))
        self.inertia_estimate_scale = float(self.inertia_estimate_scale)
        if self.estimate_arm is not None:
            self.estimate_arm.validate(f"{path}.estimate_arm")
        self.validate_as_built(path, n, period)

    def validate_as_built(self, path: str, n: int, period: float | None) -> None:
        """The device as built: sensing, friction, gravity, actuator."""
        checks = []
        if not isinstance(self.sensing, tuple(SENSING_KINDS.values())):
            checks.append(lambda: _raise(f"{path}.sensing={self.sensing!r} must be one of "
                                         f"{[c.__name__ for c in SENSING_KINDS.values()]}"))
        else:
            checks.append(lambda: self.sensing.validate(f"{path}.sensing", period))
        for name, cls in (("friction", FrictionConfig), ("actuator", ActuatorConfig)):
            if not isinstance(getattr(self, name), cls):
                checks.append(lambda name=name, cls=cls: _raise(
                    f"{path}.{name}={getattr(self, name)!r} must be a {cls.__name__} (YAML: "
                    "a mapping of its fields)"))
        if isinstance(self.friction, FrictionConfig):
            checks.append(lambda: self.friction.validate(f"{path}.friction", n))
        if isinstance(self.actuator, ActuatorConfig):
            checks.append(lambda: self.actuator.validate(f"{path}.actuator",
                                                         self.torque_limit))
        checks.append(self._validate_gravity(path))
        collect_errors(*checks)

    def _validate_gravity(self, path: str):
        def check():
            if self.gravity:
                g = vector(f"{path}.gravity", self.gravity)
                if len(g) != 3:
                    raise ConfigError(f"{path}.gravity={list(self.gravity)!r} must be a 3-vector "
                                      "(m/s², in the device's base frame), has "
                                      f"{len(g)} entries")
                self.gravity = g
            if not isinstance(self.gravity_compensation, (bool, np.bool_)):
                raise ConfigError(f"{path}.gravity_compensation={self.gravity_compensation!r}"
                                  " must be true or false")
        return check

    @property
    def has_gravity(self) -> bool:
        return bool(self.gravity) and any(g != 0.0 for g in self.gravity)


def _raise(message: str):
    raise ConfigError(message)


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
    #: the radius [m] of the capsule along each link of a planar chain, its collision geometry
    #: with ``objects`` (a URDF/SDFormat proxy uses its own collision elements)
    link_radius: float = 0.03
    #: how far [m] from an object a link's contact is looked for at each tick (it must cover
    #: what a link moves in one period, so that a contact is caught in the step it begins)
    contact_margin: float = 0.05

    def validate(self, path: str, n: int) -> None:
        self.arm.validate(f"{path}.arm")
        collect_errors(
            lambda: vector(f"{path}.q0", self.q0, n),
            lambda: vector(f"{path}.v0", self.v0, n),
            lambda: positive(f"{path}.link_radius", self.link_radius),
            lambda: positive(f"{path}.contact_margin", self.contact_margin))
        self.link_radius = float(self.link_radius)
        self.contact_margin = float(self.contact_margin)


@dc.dataclass
class CouplingGains:
    """The spring-damper of paper eq (1): per-joint lists (diagonal) or n x n matrices,
    symmetric positive semidefinite. ``B_vc`` and ``K_vc`` couple device and proxy, ``b_v`` is
    the proxy's own damping."""

    B_vc: Gain = dc.field(default_factory=lambda: [0.001, 0.0008])
    K_vc: Gain = dc.field(default_factory=lambda: [0.14, 0.12])
    b_v: Gain = dc.field(default_factory=lambda: [0.0015, 0.0013])

    def _validate_gains(self, path: str, n: int) -> None:
        for name in ("B_vc", "K_vc", "b_v"):
            setattr(self, name, as_gain(getattr(self, name)))
            matrix_or_diag(f"{path}.{name}", getattr(self, name), n, psd=True)

    def matrices(self, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return tuple(
            matrix_or_diag(f"coupling.{k}", getattr(self, k), n, psd=True)
            for k in ("B_vc", "K_vc", "b_v")
        )


class _NotTransparent:
    """What the transparent coupling has and the others do not: fixed, not configurable."""

    @property
    def eta(self) -> float:
        return 1.0

    @property
    def coupling_terms(self) -> bool:
        return False

    @property
    def human_force(self) -> str:
        return "estimated"

    @property
    def passivity(self) -> "NoPassivity":
        return NoPassivity()


@dc.dataclass
class VirtualCoupling(_NotTransparent, CouplingGains):
    """The standard virtual coupling (paper eq 1): a spring-damper between device and proxy.
    YAML: ``coupling: !VirtualCoupling {K_vc: [...], ...}`` (the default)."""

    kind: ClassVar[str] = "vc"

    def validate(self, path: str, n: int) -> None:
        self._validate_gains(path, n)


@dc.dataclass
class NoPassivity:
    """The feedforward as the paper has it: not passivated. YAML: ``passivity:
    !NoPassivity {}`` (the default). ``ledger: true`` keeps the feedforward as it is but logs
    its energy ledger (the same columns as a mechanism's, the scale always 1)."""

    kind: ClassVar[str] = "none"
    ledger: bool = False

    @property
    def mode(self) -> int:
        return 3 if self.ledger else 0  # equations.PASSIVITY_LEDGER / PASSIVITY_NONE

    def validate(self, path: str) -> None:
        if not isinstance(self.ledger, (bool, np.bool_)):
            raise ConfigError(f"{path}.ledger={self.ledger!r} must be true or false")
        self.ledger = bool(self.ledger)

    @property
    def harvest(self) -> float:
        return 0.0

    @property
    def capacity(self) -> float:
        return float("inf")

    @property
    def initial(self) -> float:
        return 0.0

    reserve = max_damping = max_device_damping = harvest
    ramp = property(lambda self: 1.0)


def _passivity_level(path: str, x) -> float:
    v = float(x) if isinstance(x, (int, float)) and not isinstance(x, bool) else x
    if isinstance(v, float) and math.isinf(v) and v > 0:
        return v
    return nonneg(path, x)


@dc.dataclass
class _PassivityCommon:
    #: the level [J] at t = 0 (the tank's charge, or the observer's initial credit)
    initial: float = 0.005
    #: the most [J] the level can hold (beyond it, harvested energy is let go: dissipated)
    capacity: float = 0.02
    #: the fraction of the proxy damping b_v's dissipation fed to the level; the guarantee
    #: needs the standard coupling with ``(1 − harvest) b_v`` to meet eq (2) (``vtc analyze``
    #: checks it)
    harvest: float = 0.9

    def _validate_common(self, path: str) -> None:
        collect_errors(
            lambda: nonneg(f"{path}.initial", self.initial),
            lambda: _passivity_level(f"{path}.capacity", self.capacity),
            lambda: nonneg(f"{path}.harvest", self.harvest))
        self.initial, self.capacity, self.harvest = (
            float(self.initial), float(self.capacity), float(self.harvest))
        if self.harvest > 1.0:
            raise ConfigError(f"{path}.harvest={self.harvest!r} must be in [0, 1] (a fraction "
                              "of the proxy damping's dissipation)")
        if self.initial > self.capacity:
            raise ConfigError(f"{path}.initial={self.initial!r} must be <= {path}.capacity="
                              f"{self.capacity!r}")


@dc.dataclass
class EnergyTank(_PassivityCommon):
    """An energy tank (a fictitious flywheel) pays for the feedforward's work: filled by a
    fraction of the proxy damping's dissipation, drained by the feedforward's positive work;
    when it cannot pay, the feedforward is scaled down (to zero when empty), so it never
    spends what the tank does not hold (:func:`vtc_drake.servo.equations.passivity_step`). YAML:
    ``passivity: !EnergyTank {initial: 0.005, capacity: 0.02, harvest: 0.9}``."""

    kind: ClassVar[str] = "tank"
    mode: ClassVar[int] = 1
    #: the level [J] the scaling keeps in the tank: it covers the error of predicting the
    #: coming tick's work from the last velocities
    reserve: float = 1e-4
    #: the feedforward fades out linearly as the level falls over this band [J] above the
    #: reserve (> 0: a continuous scale, no chattering)
    ramp: float = 1e-3

    def validate(self, path: str) -> None:
        self._validate_common(path)
        collect_errors(lambda: nonneg(f"{path}.reserve", self.reserve),
                        lambda: positive(f"{path}.ramp", self.ramp))
        self.reserve, self.ramp = float(self.reserve), float(self.ramp)

    @property
    def max_damping(self) -> float:
        return 0.0

    @property
    def max_device_damping(self) -> float:
        return 0.0


@dc.dataclass
class PoPc(_PassivityCommon):
    """Hannaford and Ryu's time-domain passivity observer and controller at the feedforward's
    port: the observer sums the feedforward's net work (and the harvest, and what the PC has
    dissipated); while the sum is negative, variable dampers dissipate the deficit: on the
    device (a fraction of its momentum per tick, at most ``max_device_damping``), then on the
    proxy (at most ``max_damping`` [N m s/rad]); at the bounds the deficit is paid over more
    ticks, and the loop is not passive until it is. YAML: ``passivity: !PoPc {max_damping:
    1.0}``."""

    kind: ClassVar[str] = "po_pc"
    mode: ClassVar[int] = 2
    initial: float = 0.0
    #: the most damping [N m s/rad] the PC puts on the proxy (``.inf``: no bound; the NPMI
    #: takes it implicitly, stable at any value)
    max_damping: float = 1.0
    #: the most momentum fraction per tick the PC's device damper removes, ``γ`` in
    #: ``−γ (M̂1/T) v1`` (< 2 for a stable sampled damper; ≤ 1 does not overshoot; with an
    #: inertia estimate ×c the fraction is γ·c, and γ·c < 2 is checked)
    max_device_damping: float = 0.5

    def validate(self, path: str) -> None:
        self._validate_common(path)
        self.max_damping = _passivity_level(f"{path}.max_damping", self.max_damping)
        self.max_device_damping = nonneg(f"{path}.max_device_damping",
                                          self.max_device_damping)
        if self.max_device_damping >= 2.0:
            raise ConfigError(f"{path}.max_device_damping={self.max_device_damping!r} must be "
                              "< 2 (a sampled damper removing twice the momentum per tick is "
                              "unstable; with an inertia estimate ×c, γ·c < 2)")

    @property
    def reserve(self) -> float:
        return 0.0

    @property
    def ramp(self) -> float:
        return 1.0


#: a passivity mechanism of the transparent coupling: one of the tagged variants
PassivityConfig = Union[NoPassivity, EnergyTank, PoPc]
#: the mechanisms by ``kind`` (the CLI's ``--passivity``)
PASSIVITY_KINDS = {"none": NoPassivity, "tank": EnergyTank, "po_pc": PoPc}


@dc.dataclass
class TransparentCoupling(CouplingGains):
    """The transparent coupling: the passive decomposition of the device-proxy pair (paper
    eqs 16-19) with the spring-damper of eq (1) on the shape system. YAML:
    ``coupling: !TransparentCoupling {eta: 0.65, ...}``.

    ``eta`` scales the apparent inertia of the coordinated device+proxy; ``coupling_terms``
    adds the C_LE/C_EL terms (the paper omits them); ``human_force`` is the F1 fed to the
    feedforward: ``"estimated"`` (the observer) or ``"true"`` (an ideal force sensor).
    """

    kind: ClassVar[str] = "transparent"
    eta: float = 1.0
    coupling_terms: bool = False
    human_force: str = "estimated"
    #: the feedforward's passivation: ``!NoPassivity {}``, ``!EnergyTank {...}`` or
    #: ``!PoPc {...}``
    passivity: PassivityConfig = dc.field(default_factory=NoPassivity)

    def validate(self, path: str, n: int) -> None:
        self._validate_gains(path, n)
        if not isinstance(self.passivity, tuple(PASSIVITY_KINDS.values())):
            raise ConfigError(f"{path}.passivity={self.passivity!r} must be one of "
                              f"{', '.join('!' + c.__name__ for c in PASSIVITY_KINDS.values())}")
        self.passivity.validate(f"{path}.passivity")
        self.eta = positive(f"{path}.eta", self.eta)
        if not isinstance(self.coupling_terms, (bool, np.bool_)):
            raise ConfigError(f"{path}.coupling_terms={self.coupling_terms!r} must be true or "
                              "false")
        if self.human_force not in ("estimated", "true"):
            raise ConfigError(
                f"{path}.human_force={self.human_force!r} must be 'estimated' or 'true'"
            )


@dc.dataclass
class CustomCoupling(_NotTransparent, CouplingGains):
    """A coupling of your own: ``system`` names a function ``"package.module:function"``
    called as ``function(config, device_model, proxy_model, period, num_walls,
    device_state_size)`` that returns a Drake ``LeafSystem`` with the ports of
    :class:`~vtc_drake.systems.coupling.Coupling` (see ``docs/architecture.md``). The gains
    and ``parameters`` are passed through in ``config``; the analysis linearises the system
    by scalar conversion, so make it scalar-convertible (``TemplateSystem``). YAML:
    ``coupling: !CustomCoupling {system: mypkg.mod:make, parameters: {gain: 2.0}}``."""

    kind: ClassVar[str] = "custom"
    system: str = ""
    parameters: dict[str, float] = dc.field(default_factory=dict)

    def validate(self, path: str, n: int) -> None:
        self._validate_gains(path, n)
        if ":" not in self.system:
            raise ConfigError(f"{path}.system={self.system!r} must be 'package.module:function'")
        for k, v in self.parameters.items():
            finite(f"{path}.parameters.{k}", v)

    def factory(self):
        """The function ``system`` names (imported)."""
        import importlib

        mod, _, fn = self.system.partition(":")
        try:
            f = getattr(importlib.import_module(mod), fn)
        except (ImportError, AttributeError) as e:
            raise ConfigError(f"coupling.system={self.system!r}: {e}") from None
        if not callable(f):
            raise ConfigError(f"coupling.system={self.system!r} is not callable")
        return f


#: a coupling config: one of the tagged variants
CouplingConfig = Union[VirtualCoupling, TransparentCoupling, CustomCoupling]
#: coupling kinds (``coupling.kind``, the CLI's ``--coupling``) and their configs
COUPLING_KINDS = {"vc": VirtualCoupling, "transparent": TransparentCoupling,
                  "custom": CustomCoupling}
OLD_KINDS = {"pd": "transparent"}


def coupling_kind(kind: str, path: str = "coupling.kind") -> str:
    """``kind`` checked, with the old spelling named: 'pd' (passive decomposition, which reads
    as proportional-derivative) is now 'transparent'."""
    if kind in OLD_KINDS:
        raise ConfigError(f"{path}={kind!r} is now {OLD_KINDS[kind]!r} (the transparent, "
                          "passive-decomposition coupling; 'pd' reads as proportional-derivative)")
    if kind not in COUPLING_KINDS:
        raise ConfigError(f"{path}={kind!r} must be one of {tuple(COUPLING_KINDS)}")
    return kind


def make_coupling(kind: str = "vc", **fields) -> CouplingConfig:
    """The coupling config of ``kind`` ('vc', 'transparent', 'custom') with ``fields``."""
    cls = COUPLING_KINDS[coupling_kind(kind)]
    names = {f.name for f in dc.fields(cls)}
    bad = sorted(set(fields) - names)
    if bad:
        raise ConfigError(f"coupling {kind!r} has no field(s) {bad}")
    return cls(**fields)


def with_coupling(c: CouplingConfig, kind: str, **fields) -> CouplingConfig:
    """A coupling of ``kind`` with the gains (and, between transparent configs, the other
    fields) of ``c``, updated by ``fields``."""
    base = {k: copy.deepcopy(getattr(c, k)) for k in ("B_vc", "K_vc", "b_v")}
    if kind == c.kind:
        base = {f.name: copy.deepcopy(getattr(c, f.name)) for f in dc.fields(c)}
    base.update(fields)
    return make_coupling(kind, **base)


@dc.dataclass
class ObserverConfig:
    """Human-force disturbance observer (Chen et al. 2000; paper eqs 23-26).

    ``p = Y q̇``, ``L = Y M^{-1}``. ``gain`` empty: Chen's two-link choice
    ``Y = c [[1, 0], [1, 1]]`` for n = 2 and ``Y = c I`` otherwise; or an explicit n x n ``Y``
    (e.g. from :func:`analysis.lti.observer_design.design_observer`). ``antiwindup``: feed the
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
        if isinstance(self.gain, np.ndarray):  # an array is its rows
            self.gain = self.gain.tolist()
        self.c = positive(f"{path}.c", self.c)
        if self.sampling not in ("continuous", "discrete"):
            raise ConfigError(
                f"{path}.sampling={self.sampling!r} must be 'continuous' or 'discrete'")
        if self.gain:
            matrix_or_diag(f"{path}.gain", self.gain, n, psd=False)

    def gain_matrix(self, n: int) -> np.ndarray:
        if len(self.gain):
            return matrix_or_diag("observer.gain", self.gain, n, psd=False)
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
        nonneg(f"{path}.pulse_gain", self.pulse_gain)
        nonneg(f"{path}.pulse_duration", self.pulse_duration)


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
        if isinstance(self.joint, np.integer):  # a numpy index is an index
            self.joint = int(self.joint)
        if isinstance(self.joint, bool) or not isinstance(self.joint, int) or \
                not 0 <= self.joint < n:
            raise ConfigError(f"{path}.joint={self.joint!r} must be a joint index in [0, {n})")
        finite(f"{path}.position", self.position)
        if self.side not in (1, -1):
            raise ConfigError(f"{path}.side={self.side!r} must be +1 or -1")
        nonneg(f"{path}.stiffness", self.stiffness)
        nonneg(f"{path}.damping", self.damping)
        if not isinstance(self.onset, OnsetConfig):
            raise ConfigError(f"{path}.onset={self.onset!r} must be an OnsetConfig (YAML: a "
                              "mapping {enabled: ..., ...})")
        self.onset.validate(f"{path}.onset")


# ---------------------------------------------------------------------------------------------
# the environment's objects (geometry in the proxy's world; vtc_drake.models.geometry builds them in
# Drake's SceneGraph)
#: the object classes by YAML tag (``objects: [!Box {...}, ...]``)
OBJECT_KINDS: dict = {}


def _pose_rigid(path: str, pose):
    """The pose as a ``RigidTransform`` (a random pose is refused: a scenario is one run)."""
    if not isinstance(pose, Transform):
        raise ConfigError(f"{path}={pose!r} must be a pose (YAML: {{translation: [x, y, z], "
                          "rotation: !Rpy {deg: [r, p, y]}}})")
    if pose.base_frame not in (None, "", "world"):
        raise ConfigError(f"{path}.base_frame={pose.base_frame!r}: objects are posed in the "
                          "world frame (leave base_frame out)")
    try:
        X = pose.GetDeterministicValue()
    except Exception as e:  # a Gaussian/uniform pose, or a bad rotation
        raise ConfigError(f"{path}: {' '.join(str(e).split())} (an object's pose must be "
                          "one fixed value)") from None
    if not np.all(np.isfinite(X.GetAsMatrix4())):
        raise ConfigError(f"{path}={pose!r} must be finite")
    return X


@dc.dataclass
class _EnvObject:
    """An object fixed in the proxy's world, touched by any part of the proxy's links.

    ``pose`` is the object's frame in the world (Drake's ``Transform`` schema:
    ``{translation: [x, y, z], rotation: !Rpy {deg: [r, p, y]}}``). The contact law is a
    penalty at the deepest point of each (object, link) pair, with the parameters named as in
    Drake's ``ProximityProperties`` (group ``material``): the normal force is
    ``k d (1 + c ḋ)`` with ``k = point_contact_stiffness`` [N/m], ``c =
    hunt_crossley_dissipation`` [s/m] and ``d`` the penetration depth, and it only pushes.
    ``onset``: the inelastic impulse along the normal when contact begins, and the device pulse
    ``−pulse_gain · ḋ · Jᵀ`` (``pulse_gain`` in N s/m here, the gap rate ``ḋ`` in m/s).
    """

    name: str = ""
    pose: Transform = dc.field(default_factory=Transform)
    point_contact_stiffness: float = 20.0
    hunt_crossley_dissipation: float = 0.0
    onset: OnsetConfig = dc.field(default_factory=OnsetConfig)

    def validate(self, path: str) -> None:
        if not isinstance(self.name, str):
            raise ConfigError(f"{path}.name={self.name!r} must be a string")
        collect_errors(
            lambda: _pose_rigid(f"{path}.pose", self.pose),
            lambda: nonneg(f"{path}.point_contact_stiffness", self.point_contact_stiffness),
            lambda: nonneg(f"{path}.hunt_crossley_dissipation",
                            self.hunt_crossley_dissipation),
            lambda: self._check_shape(path),
            lambda: (self.onset.validate(f"{path}.onset") if isinstance(self.onset, OnsetConfig)
                     else _raise(f"{path}.onset={self.onset!r} must be an OnsetConfig (YAML: a "
                                 "mapping {enabled: ..., ...})")))
        self.point_contact_stiffness = float(self.point_contact_stiffness)
        self.hunt_crossley_dissipation = float(self.hunt_crossley_dissipation)

    def _check_shape(self, path: str) -> None:
        pass

    @property
    def rigid_pose(self):
        return _pose_rigid("pose", self.pose)


def _raise(msg):
    raise ConfigError(msg)


@dc.dataclass
class HalfSpace(_EnvObject):
    """A Cartesian wall: the half-space ``z ≤ 0`` of its pose (Drake's convention), so its
    outward normal is the pose's z axis."""

    kind: ClassVar[str] = "half_space"


@dc.dataclass
class Box(_EnvObject):
    """A box of edge lengths ``size`` [m] centred on its pose."""

    kind: ClassVar[str] = "box"
    size: list[float] = dc.field(default_factory=lambda: [0.2, 0.2, 0.2])

    def _check_shape(self, path):
        self.size = vector(f"{path}.size", self.size, 3, positive)


@dc.dataclass
class Sphere(_EnvObject):
    kind: ClassVar[str] = "sphere"
    radius: float = 0.1

    def _check_shape(self, path):
        self.radius = positive(f"{path}.radius", self.radius)


@dc.dataclass
class _AlongZ(_EnvObject):
    """A round shape along its pose's z axis: ``radius`` and ``length`` [m]."""

    radius: float = 0.1
    length: float = 0.2

    def _check_shape(self, path):
        self.radius = positive(f"{path}.radius", self.radius)
        self.length = positive(f"{path}.length", self.length)


@dc.dataclass
class Cylinder(_AlongZ):
    """A cylinder along its pose's z axis."""

    kind: ClassVar[str] = "cylinder"


@dc.dataclass
class Capsule(_AlongZ):
    """A capsule along its pose's z axis (``length`` between the centres of its end caps)."""

    kind: ClassVar[str] = "capsule"


@dc.dataclass
class Mesh(_EnvObject):
    """The convex hull of an OBJ mesh (``file``, relative paths resolve against the YAML
    file's folder), scaled by ``scale``."""

    kind: ClassVar[str] = "mesh"
    file: str = ""
    scale: float = 1.0

    def _check_shape(self, path):
        if not isinstance(self.file, str) or not self.file:
            raise ConfigError(f"{path}.file={self.file!r} must name an OBJ file")
        p = Path(os.path.expandvars(os.path.expanduser(self.file)))
        if not p.is_file():
            raise ConfigError(f"{path}.file={self.file!r}: no such file")
        if p.suffix.lower() != ".obj":
            raise ConfigError(f"{path}.file={self.file!r} must be an OBJ file (.obj)")
        self.scale = positive(f"{path}.scale", self.scale)


ObjectConfig = Union[HalfSpace, Box, Sphere, Cylinder, Capsule, Mesh]
OBJECT_KINDS.update({c.kind: c for c in (HalfSpace, Box, Sphere, Cylinder, Capsule, Mesh)})


@dc.dataclass
class SineConfig:
    """A sinusoid added to the intended trajectory of an impedance hand (``human:
    !ImpedanceHand {sine: {...}}``) or to a force profile (``!ForceProfile``):
    ``amplitude[i] * sin(2 pi frequency (t - start))`` between ``start`` and ``stop``, faded in
    and out over ``ramp`` seconds (smooth, so the motion starts and ends at rest)."""

    amplitude: list[float] = dc.field(default_factory=list)
    frequency: float = 1.5
    start: float = 0.5
    stop: float = 7.0
    ramp: float = 0.5

    def validate(self, path: str, n: int) -> None:
        vector(f"{path}.amplitude", self.amplitude, n)
        positive(f"{path}.frequency", self.frequency)
        nonneg(f"{path}.start", self.start)
        finite(f"{path}.stop", self.stop)
        nonneg(f"{path}.ramp", self.ramp)
        if self.stop < self.start + 2 * self.ramp:
            raise ConfigError(
                f"{path}.stop={self.stop!r} must be >= start + 2 * ramp = "
                f"{self.start + 2 * self.ramp!r}"
            )


@dc.dataclass
class _HandPath:
    """What the human does over time: ``waypoints`` (each ``[t, x_0, ..., x_{n-1}]``) joined by
    minimum-jerk segments (held between equal waypoints), plus an optional ``sine``."""

    waypoints: list[list[float]] = dc.field(default_factory=lambda: [[0.0, 0.0, 0.0]])
    sine: Optional[SineConfig] = None

    def _validate_path(self, path: str, n: int) -> None:
        if isinstance(self.waypoints, np.ndarray):  # an array of rows is a list of rows
            self.waypoints = self.waypoints.tolist()
        if not isinstance(self.waypoints, (list, tuple)):
            raise ConfigError(f"{path}.waypoints={self.waypoints!r} must be a list of "
                              f"[t, q_0, ..., q_{n - 1}] rows")
        if not self.waypoints:
            raise ConfigError(f"{path}.waypoints=[] must have at least one waypoint")
        t_prev = -math.inf
        for i, w in enumerate(self.waypoints):
            vector(f"{path}.waypoints[{i}]", w, n + 1)
            if w[0] < t_prev:
                raise ConfigError(
                    f"{path}.waypoints[{i}][0]={w[0]!r} must not be before the previous "
                    f"waypoint's time {t_prev!r}"
                )
            t_prev = w[0]
        if self.sine is not None:
            self.sine.validate(f"{path}.sine", n)


@dc.dataclass
class ImpedanceHand(_HandPath):
    """A hand with joint-space impedance (the default human; the paper used a person):
    ``F1 = K_h (q_h(t) − q1) − B_h q̇1`` with ``stiffness`` K_h and ``damping`` B_h (per
    joint), the intended hand trajectory ``q_h`` through the waypoints ``[t, q_0, ...]``.
    YAML: ``human: !ImpedanceHand {...}`` (or untagged)."""

    kind: ClassVar[str] = "impedance"
    stiffness: list[float] = dc.field(default_factory=lambda: [0.1, 0.1])
    damping: list[float] = dc.field(default_factory=lambda: [0.02, 0.02])

    def validate(self, path: str, n: int) -> None:
        vector(f"{path}.stiffness", self.stiffness, n, nonneg)
        vector(f"{path}.damping", self.damping, n, nonneg)
        self._validate_path(path, n)


@dc.dataclass
class ForceProfile(_HandPath):
    """A pure force-profile human: the waypoints are torques ``[t, F_0, ...]``.
    YAML: ``human: !ForceProfile {waypoints: [...]}``."""

    kind: ClassVar[str] = "force"

    def validate(self, path: str, n: int) -> None:
        self._validate_path(path, n)


@dc.dataclass
class TaskSpaceHand(_HandPath):
    """A hand holding the device's end effector with a Cartesian impedance:
    ``F_h = Jᵀ (K_h (x_h(t) − x) − B_h ẋ)``, ``x`` the world position of a point of the
    device's last link, ``J`` its translational Jacobian (``ẋ = J q̇``), ``stiffness`` K_h
    [N/m] and ``damping`` B_h [N s/m] per world axis (x, y, z), the hand's path ``x_h`` through
    the waypoints ``[t, x, y, z]`` (metres, the device's world frame). ``point`` is the
    handle in the last link's frame (empty: a planar chain's tip, ``[length, 0, 0]``; a model
    file's last body's origin). YAML: ``human: !TaskSpaceHand {...}``."""

    kind: ClassVar[str] = "task_space"
    stiffness: list[float] = dc.field(default_factory=lambda: [20.0, 20.0, 20.0])
    damping: list[float] = dc.field(default_factory=lambda: [2.0, 2.0, 2.0])
    point: list[float] = dc.field(default_factory=list)
    waypoints: list[list[float]] = dc.field(default_factory=lambda: [[0.0, 0.2, 0.0, 0.0]])

    def validate(self, path: str, n: int) -> None:
        collect_errors(
            lambda: vector(f"{path}.stiffness", self.stiffness, 3, nonneg),
            lambda: vector(f"{path}.damping", self.damping, 3, nonneg),
            lambda: self.point and vector(f"{path}.point", self.point, 3))
        if self.sine is not None:
            raise ConfigError(f"{path}.sine: a task-space hand has no sine (give waypoints)")
        self._validate_path(path, 3)


#: a human config: one of the tagged variants
HumanConfig = Union[ImpedanceHand, ForceProfile, TaskSpaceHand]
HUMAN_KINDS = {"impedance": ImpedanceHand, "force": ForceProfile, "task_space": TaskSpaceHand}


def make_human(kind: str = "impedance", **fields) -> HumanConfig:
    """The human config of ``kind`` ('impedance', 'force') with ``fields``."""
    if kind not in HUMAN_KINDS:
        raise ConfigError(f"human.kind={kind!r} must be one of {tuple(HUMAN_KINDS)}")
    cls = HUMAN_KINDS[kind]
    bad = sorted(set(fields) - {f.name for f in dc.fields(cls)})
    if bad:
        raise ConfigError(f"human {kind!r} has no field(s) {bad}")
    return cls(**fields)


def default_simulator_config() -> "SimulatorConfig":
    """Drake's ``SimulatorConfig`` with our defaults: error-controlled RK3 at accuracy 1e-4,
    steps of at most one period (1 ms).

    It keeps the device within 1e-6 rad of a tight-tolerance (RK5, 1e-12) run of the contact
    task (``benchmarks/run.py`` measures it) with about 1.5 steps per period: the human's
    damping on the light distal joint is a fast pole (≈ 260 rad/s). Fixed-step RK3 at one
    period (``use_error_control: false``) is 1e-5 rad (VC) to 3e-3 rad (transparent) off.
    With a continuous observer (``observer.sampling``), use accuracy 1e-5.
    """
    from pydrake.systems.analysis import SimulatorConfig

    return SimulatorConfig(integration_scheme="runge_kutta3", max_step_size=1e-3,
                           accuracy=1e-4, use_error_control=True)


def _validate_simulator(path: str, c, period: float) -> None:
    from pydrake.systems.analysis import GetIntegrationSchemes

    if c.integration_scheme not in GetIntegrationSchemes():
        raise ConfigError(f"{path}.integration_scheme={c.integration_scheme!r} must be one of "
                          f"{sorted(GetIntegrationSchemes())}")
    positive(f"{path}.max_step_size", c.max_step_size)
    positive(f"{path}.accuracy", c.accuracy)
    nonneg(f"{path}.target_realtime_rate", c.target_realtime_rate)
    if c.start_time != 0.0:
        raise ConfigError(f"{path}.start_time={c.start_time!r} must be 0 (runs start at rest "
                          "at t = 0)")


# ---------------------------------------------------------------------------------------------
# faults a real device has


@dc.dataclass
class DeviceFaults:
    """What a real device does to the servo's samples and commands (every fault off by
    default).

    ``encoder_counts``: counts per revolution of each joint's encoder (0: exact positions);
    the servo samples ``q`` rounded to ``2π/encoder_counts``. ``velocity_noise``: the standard
    deviation (rad/s) of white noise on each sampled velocity (the observer reads it).
    ``torque_delay``: ticks between computing a torque command and the motor applying it.
    ``dropped_ticks``: the probability that a tick is missed (the servo does not run; its
    torque and the proxy are held until the next tick); the fused servo runs it.
    ``period_jitter``: a variable servo rate, each period ``T_k = T (1 + u_k)`` with ``u_k``
    uniform in ``[−j, j]`` (the servo knows its clock: the proxy steps ``T_k``, the device
    velocity and the observer span ``T_{k−1}``; paper eq 1 at a variable rate, checked by
    Lee's condition, :func:`analysis.lti.passivity.max_rate_jitter`); the fused servo runs it.
    ``seed`` draws the noise, the dropped ticks and the periods. The devices' continuous physics, the human and the
    log see the true state.
    """

    encoder_counts: int = 0
    velocity_noise: float = 0.0
    torque_delay: int = 0
    dropped_ticks: float = 0.0
    period_jitter: float = 0.0
    seed: int = 0

    def validate(self, path: str) -> None:
        for name in ("encoder_counts", "torque_delay", "seed"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
                raise ConfigError(f"{path}.{name}={v!r} must be a whole number >= 0")
        if self.torque_delay > 1000:
            raise ConfigError(f"{path}.torque_delay={self.torque_delay!r} must be <= 1000 ticks")
        nonneg(f"{path}.velocity_noise", self.velocity_noise)
        d = finite(f"{path}.dropped_ticks", self.dropped_ticks)
        if not 0.0 <= d < 1.0:
            raise ConfigError(f"{path}.dropped_ticks={self.dropped_ticks!r} must be in [0, 1)")
        j = finite(f"{path}.period_jitter", self.period_jitter)
        if not 0.0 <= j < 1.0:
            raise ConfigError(f"{path}.period_jitter={self.period_jitter!r} must be in [0, 1)")

    @property
    def sensing(self) -> bool:
        return self.encoder_counts > 0 or self.velocity_noise > 0

    @property
    def any(self) -> bool:
        return (self.sensing or self.torque_delay > 0 or self.dropped_ticks > 0
                or self.period_jitter > 0)


def _check_sensing_faults(device: DeviceConfig, faults: DeviceFaults) -> None:
    """Encoder-only sensing and the sensing faults say the same thing twice, or contradict."""
    if not isinstance(device.sensing, EncoderSensing):
        return
    bad = []
    if faults.encoder_counts:
        bad.append(f"faults.encoder_counts={faults.encoder_counts!r} with device.sensing: "
                   "!EncoderSensing: set the counts once, as device.sensing.counts")
    if faults.velocity_noise:
        bad.append(f"faults.velocity_noise={faults.velocity_noise!r} with device.sensing: "
                   "!EncoderSensing: the servo reads no velocity to add noise to")
    if faults.period_jitter:
        bad.append(f"faults.period_jitter={faults.period_jitter!r} with device.sensing: "
                   "!EncoderSensing: the velocity estimator runs at a constant rate")
    if faults.dropped_ticks:
        bad.append(f"faults.dropped_ticks={faults.dropped_ticks!r} with device.sensing: "
                   "!EncoderSensing: not supported (the estimator would run on a missed tick)")
    if bad:
        raise ConfigError("\n".join(bad))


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
    coupling: CouplingConfig = dc.field(default_factory=VirtualCoupling)
    observer: ObserverConfig = dc.field(default_factory=ObserverConfig)
    walls: list[WallConfig] = dc.field(default_factory=list)
    #: objects in the proxy's world (:data:`ObjectConfig`), touched by any part of its links
    objects: list[ObjectConfig] = dc.field(default_factory=list)
    human: HumanConfig = dc.field(default_factory=ImpedanceHand)
    simulator: SimulatorConfig = dc.field(default_factory=default_simulator_config)
    faults: DeviceFaults = dc.field(default_factory=DeviceFaults)

    def __eq__(self, other) -> bool:
        """Equal when they write the same YAML (Drake's ``SimulatorConfig`` has no ``==``)."""
        if not isinstance(other, Scenario):
            return NotImplemented
        from pydrake.common.yaml import yaml_dump_typed

        return yaml_dump_typed(self) == yaml_dump_typed(other)

    @property
    def num_joints(self) -> int:
        return self.device.arm.num_joints

    @property
    def num_ticks(self) -> int:
        return int(round(self.duration / self.period))

    def validate(self) -> "Scenario":
        """Check every field; raise one :class:`ConfigError` that names every bad one (one
        line each; the arms first, since the others are checked against their joint count)."""
        errors: list[str] = []

        def check(fn, *args):
            try:
                fn(*args)
            except ConfigError as e:
                errors.append(str(e))

        for name, cls in (("device", DeviceConfig), ("proxy", ProxyConfig),
                          ("observer", ObserverConfig), ("faults", DeviceFaults)):
            if not isinstance(getattr(self, name), cls):
                errors.append(f"{name}={getattr(self, name)!r} must be a {cls.__name__} "
                              "(YAML: a mapping of its fields)")
        if not isinstance(self.walls, list) or not all(
                isinstance(w, WallConfig) for w in self.walls):
            errors.append(f"walls={self.walls!r} must be a list of WallConfig (YAML: a list of "
                          "mappings)")
        if errors:  # the rest reads these
            raise ConfigError("\n".join(errors))
        for name in ("period", "duration"):  # a number given as a string is that number
            try:
                setattr(self, name, positive(name, getattr(self, name)))
            except ConfigError as e:
                errors.append(str(e))
        if not errors and self.duration < self.period:
            errors.append(f"duration={self.duration!r} must be >= period={self.period!r}")
        arm_errors = len(errors)
        check(self.device.arm.validate, "device.arm")
        check(self.proxy.arm.validate, "proxy.arm")
        if len(errors) > arm_errors:  # the rest is checked against the joint count
            raise ConfigError("\n".join(errors))
        n = self.device.arm.num_joints
        n2 = self.proxy.arm.num_joints
        if n2 != n:
            raise ConfigError(
                f"proxy.arm has {n2} joints but device.arm has {n}: the coupling needs "
                "kinematically similar device and proxy (same joint count)"
            )
        check(self.device.validate, "device", n, self.period if isinstance(
            self.period, float) else None)
        if self.device.estimate_arm is not None and self.device.estimate_arm.num_joints != n:
            errors.append(
                f"device.estimate_arm has {self.device.estimate_arm.num_joints} joints, "
                f"device.arm has {n}"
            )
        check(self.proxy.validate, "proxy", n)
        if not isinstance(self.coupling, tuple(COUPLING_KINDS.values())):
            errors.append(f"coupling={self.coupling!r} must be one of "
                          f"{[c.__name__ for c in COUPLING_KINDS.values()]}")
        else:
            check(self.coupling.validate, "coupling", n)
            pas = getattr(self.coupling, "passivity", None)
            c = self.device.inertia_estimate_scale
            if isinstance(pas, PoPc) and isinstance(c, (int, float)) and \
                    self.device.estimate_arm is None and pas.max_device_damping * c >= 2.0:
                errors.append(
                    f"coupling.passivity.max_device_damping={pas.max_device_damping!r} with "
                    f"device.inertia_estimate_scale={c!r}: the PC's device damper removes "
                    "γ·c of the momentum per tick, and γ·c must be < 2 for a stable sampled "
                    "damper")
        check(self.observer.validate, "observer", n)
        for i, w in enumerate(self.walls):
            check(w.validate, f"walls[{i}]", n)
        if not isinstance(self.objects, list):
            errors.append(f"objects={self.objects!r} must be a list of objects (YAML: a list of "
                          f"tagged mappings, one of {[c.__name__ for c in OBJECT_KINDS.values()]})")
        else:
            labels = {}
            for i, o in enumerate(self.objects):
                if not isinstance(o, tuple(OBJECT_KINDS.values())):
                    errors.append(f"objects[{i}]={o!r} must be one of "
                                  f"{[c.__name__ for c in OBJECT_KINDS.values()]}")
                    continue
                check(o.validate, f"objects[{i}]")
                label = o.name if isinstance(o.name, str) and o.name else f"{o.kind}{i}"
                if any(c in label for c in ",\n\r\"") or label != label.strip():
                    errors.append(f"objects[{i}].name={o.name!r}: a name is a log column "
                                  "prefix, without commas, quotes or line breaks")
                elif label in labels:
                    errors.append(f"objects[{i}].name={o.name!r} is the name of "
                                  f"objects[{labels[label]}] too: each object's log columns "
                                  "need their own name")
                labels.setdefault(label, i)
        if not isinstance(self.human, tuple(HUMAN_KINDS.values())):
            errors.append(f"human={self.human!r} must be one of "
                          f"{[c.__name__ for c in HUMAN_KINDS.values()]}")
        else:
            check(self.human.validate, "human", n)
        check(_validate_simulator, "simulator", self.simulator, self.period)
        check(self.faults.validate, "faults")
        if not errors:
            check(_check_sensing_faults, self.device, self.faults)
        if errors:
            raise ConfigError("\n".join(errors))
        return self

    def replace(self, **changes) -> "Scenario":
        """A validated copy with top-level fields replaced (nested: pass a new dataclass)."""
        return dc.replace(self, **changes)
