"""The device as it is built: how the servo senses it (encoder-only, with a velocity
estimator), its friction, gravity and its actuator (compute delay, DAC, amplifier).

Every part is off by default: a scenario that does not name them runs the ideal device of
the paper (the servo reads the exact sampled state, the command is applied at the tick, no
friction, no gravity).

No ``from __future__ import annotations`` here: Drake's YAML loader reads the dataclasses'
field types as objects, not strings.
"""

import dataclasses as dc
import math
from typing import ClassVar, Union

import numpy as np

from vtc_drake.config.checks import collect_errors, finite, nonneg, positive, vector
from vtc_drake.errors import ConfigError

__all__ = [
    "ActuatorConfig",
    "BackwardDifference",
    "DiscreteEstimator",
    "ENCODER_ESTIMATOR_KINDS",
    "EncoderSensing",
    "FilteredDifference",
    "FrictionConfig",
    "IdealSensing",
    "SENSING_KINDS",
    "SensingConfig",
    "VelocityEstimator",
]


def _whole(path: str, v, lo: int = 0, hi: int | None = None) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo or (
            hi is not None and v > hi):
        rng = f">= {lo}" if hi is None else f"in [{lo}, {hi}]"
        raise ConfigError(f"{path}={v!r} must be a whole number {rng}")
    return int(v)


# ---------------------------------------------------------------------------------------------
# velocity estimators (the servo's device velocity from the encoder's positions)


@dc.dataclass
class BackwardDifference:
    """``v̂_k = (q_k − q_{k−1})/T``: the paper's device velocity (eq 1)."""

    kind: ClassVar[str] = "backward_difference"

    def validate(self, path: str) -> None:
        pass


@dc.dataclass
class FilteredDifference:
    """The backward difference through a digital Butterworth low-pass of ``order`` 1 or 2 and
    cut-off ``cutoff`` Hz (the bilinear transform with the cut-off prewarped, unit DC gain;
    :func:`analysis.lti.estimators.lowpass`). The cut-off must be below the Nyquist rate
    ``1/(2T)``."""

    kind: ClassVar[str] = "filtered_difference"
    cutoff: float = 100.0
    order: int = 1

    def validate(self, path: str) -> None:
        collect_errors(lambda: positive(f"{path}.cutoff", self.cutoff),
                       lambda: _whole(f"{path}.order", self.order, 1, 2))
        self.cutoff = float(self.cutoff)


@dc.dataclass
class DiscreteEstimator:
    """Any causal linear estimator, as its discrete transfer function from position to
    velocity in powers of ``z⁻¹``: ``v̂(z) = (Σ b_i z⁻ⁱ)/(Σ a_i z⁻ⁱ) q(z)`` (``a_0 ≠ 0``). It
    must be a differentiator with unit gain: ``Σ b_i = 0`` (no velocity at rest) and
    ``−Σ i b_i / (T Σ a_i) = 1`` (a ramp of slope 1 reads 1), checked to 1e-9 relative."""

    kind: ClassVar[str] = "discrete_tf"
    numerator: list[float] = dc.field(default_factory=list)
    denominator: list[float] = dc.field(default_factory=lambda: [1.0])

    def validate(self, path: str, period: float | None = None) -> None:
        b = vector(f"{path}.numerator", self.numerator)
        a = vector(f"{path}.denominator", self.denominator)
        if not b:
            raise ConfigError(f"{path}.numerator={self.numerator!r} must have an entry")
        if not a or a[0] == 0.0:
            raise ConfigError(f"{path}.denominator={self.denominator!r} must start with a "
                              "nonzero a_0")
        if abs(sum(a)) < 1e-12 * max(abs(x) for x in a):
            raise ConfigError(f"{path}.denominator={self.denominator!r} has a pole at z = 1 "
                              "(an integrator): the estimate would drift")
        scale = max(abs(x) for x in b)
        if abs(sum(b)) > 1e-9 * scale:
            raise ConfigError(f"{path}.numerator={self.numerator!r} must sum to 0 (a "
                              f"differentiator reads no velocity at rest; the sum is {sum(b)!r})")
        if period is not None:
            gain = -sum(i * x for i, x in enumerate(b)) / (period * sum(a))
            if not math.isfinite(gain) or abs(gain - 1.0) > 1e-9:
                raise ConfigError(f"{path}: a ramp of slope 1 reads {gain!r}, not 1 (the "
                                  "velocity gain −Σ i b_i / (T Σ a_i) must be 1 at period "
                                  f"T={period!r})")
        self.numerator, self.denominator = b, a


VelocityEstimator = Union[BackwardDifference, FilteredDifference, DiscreteEstimator]
ENCODER_ESTIMATOR_KINDS = {c.kind: c for c in (BackwardDifference, FilteredDifference,
                                              DiscreteEstimator)}


# ---------------------------------------------------------------------------------------------
# sensing


@dc.dataclass
class IdealSensing:
    """The servo reads the exact sampled device state ``[q_k, v_k]`` (the paper's device; the
    ``faults`` may still quantise it or add noise)."""

    kind: ClassVar[str] = "ideal"

    def validate(self, path: str, period: float | None = None) -> None:
        pass


@dc.dataclass
class EncoderSensing:
    """The servo reads positions only: ``q`` rounded to ``2π/counts`` (``counts = 0``: exact
    positions), and every velocity it uses (the coupling's, the transparent coupling's locked
    velocity, the observer's) is the ``estimator``'s, run at the servo rate."""

    kind: ClassVar[str] = "encoder"
    counts: int = 0
    estimator: VelocityEstimator = dc.field(default_factory=BackwardDifference)

    def validate(self, path: str, period: float | None = None) -> None:
        _whole(f"{path}.counts", self.counts)
        e = self.estimator
        if not isinstance(e, tuple(ENCODER_ESTIMATOR_KINDS.values())):
            raise ConfigError(f"{path}.estimator={e!r} must be one of "
                              f"{[c.__name__ for c in ENCODER_ESTIMATOR_KINDS.values()]}")
        if isinstance(e, DiscreteEstimator):
            e.validate(f"{path}.estimator", period)
        else:
            e.validate(f"{path}.estimator")
        if isinstance(e, FilteredDifference) and period is not None and \
                e.cutoff >= 0.5 / period:
            raise ConfigError(f"{path}.estimator.cutoff={e.cutoff!r} must be below the "
                              f"Nyquist rate 1/(2T) = {0.5 / period!r} Hz")

    @property
    def step(self) -> float:
        """The encoder's resolution (rad); 0: exact."""
        return 2.0 * math.pi / self.counts if self.counts else 0.0


SensingConfig = Union[IdealSensing, EncoderSensing]
SENSING_KINDS = {c.kind: c for c in (IdealSensing, EncoderSensing)}


# ---------------------------------------------------------------------------------------------
# friction


@dc.dataclass
class FrictionConfig:
    """Joint friction beyond the viscous ``device.damping``: per joint a Coulomb torque
    ``coulomb`` (N m) and optionally a breakaway (Stribeck) torque ``stribeck`` ≥ ``coulomb``
    reached at rest and decaying to ``coulomb`` over ``stribeck_velocity`` (rad/s)::

        τ_f = −(F_c + (F_s − F_c) exp(−(v/v_s)²)) tanh(v/v_r)

    regularised over ``regularization`` v_r (rad/s): below v_r the friction is a steep
    viscous slope ``F_s/v_r``, so a torque below the breakaway lets the joint creep at
    ``v_r atanh(τ/F_s)`` instead of sticking (docs/model.md, Friction). Empty lists: none."""

    coulomb: list[float] = dc.field(default_factory=list)
    stribeck: list[float] = dc.field(default_factory=list)
    stribeck_velocity: float = 0.01
    regularization: float = 1e-3

    def validate(self, path: str, n: int) -> None:
        checks = [lambda: positive(f"{path}.stribeck_velocity", self.stribeck_velocity),
                  lambda: positive(f"{path}.regularization", self.regularization)]
        if self.coulomb:
            checks.append(lambda: vector(f"{path}.coulomb", self.coulomb, n, nonneg))
        elif self.stribeck:
            def missing():
                raise ConfigError(f"{path}.stribeck={self.stribeck!r} needs {path}.coulomb "
                                  "(the torque it decays to)")
            checks.append(missing)
        if self.stribeck:
            checks.append(lambda: vector(f"{path}.stribeck", self.stribeck, n, nonneg))
        collect_errors(*checks)
        if self.stribeck:
            for i, (fc, fs) in enumerate(zip(self.coulomb, self.stribeck)):
                if fs < fc:
                    raise ConfigError(f"{path}.stribeck[{i}]={fs!r} must be >= "
                                      f"{path}.coulomb[{i}]={fc!r} (the breakaway torque)")
        if float(self.regularization) > 0.1:
            raise ConfigError(f"{path}.regularization={self.regularization!r} rad/s must be "
                              "<= 0.1: above it the 'friction' is a viscous damper")
        self.coulomb = [float(x) for x in self.coulomb]
        self.stribeck = [float(x) for x in self.stribeck]
        self.stribeck_velocity = float(self.stribeck_velocity)
        self.regularization = float(self.regularization)

    @property
    def any(self) -> bool:
        return any(c > 0 for c in self.coulomb) or any(s > 0 for s in self.stribeck)

    def breakaway(self, n: int) -> np.ndarray:
        """The per-joint torque the joint sticks below (F_s, or F_c without a Stribeck term)."""
        fc = np.asarray(self.coulomb or [0.0] * n, float)
        return np.asarray(self.stribeck, float) if self.stribeck else fc


# ---------------------------------------------------------------------------------------------
# actuator


@dc.dataclass
class ActuatorConfig:
    """Between the servo's command and the motor's torque:

    * ``compute_delay``: the tick's computation as a fraction δ of the period: the command of
      tick k is applied at ``t_k + δT`` (``0 <= δ < 1``; the integer ``faults.torque_delay``
      adds whole ticks);
    * ``dac_bits``: the torque DAC's resolution over ``[−torque_limit, torque_limit]``
      (0: exact; needs a finite ``device.torque_limit``);
    * ``bandwidth``: the amplifier's current loop as a first-order lag of that bandwidth (Hz)
      between the command and the torque (``.inf``: none).
    """

    compute_delay: float = 0.0
    dac_bits: int = 0
    bandwidth: float = math.inf

    def validate(self, path: str, torque_limit=()) -> None:
        def delay():
            d = finite(f"{path}.compute_delay", self.compute_delay)
            if not 0.0 <= d < 1.0:
                raise ConfigError(f"{path}.compute_delay={self.compute_delay!r} must be in "
                                  "[0, 1) (a fraction of the period)")
            self.compute_delay = d

        def bits():
            b = _whole(f"{path}.dac_bits", self.dac_bits, 0, 32)
            if b and not all(math.isfinite(float(x)) for x in torque_limit):
                raise ConfigError(f"{path}.dac_bits={b!r} needs a finite device.torque_limit "
                                  f"(the DAC's range), not {list(torque_limit)!r}")
            if b == 1:
                raise ConfigError(f"{path}.dac_bits=1 has no zero level: use >= 2 bits")

        def bandwidth():
            try:
                w = float(self.bandwidth)
            except (TypeError, ValueError):
                raise ConfigError(f"{path}.bandwidth={self.bandwidth!r} must be a number "
                                  "(Hz; .inf for none)") from None
            if math.isnan(w) or w <= 0.0:
                raise ConfigError(f"{path}.bandwidth={self.bandwidth!r} must be > 0 Hz "
                                  "(.inf for no amplifier lag)")
            self.bandwidth = w

        collect_errors(delay, bits, bandwidth)

    @property
    def lag(self) -> bool:
        return math.isfinite(self.bandwidth)

    @property
    def any(self) -> bool:
        return self.compute_delay > 0 or self.dac_bits > 0 or self.lag

    def dac_step(self, torque_limit) -> np.ndarray:
        """The DAC's torque step per joint (N m; zeros: exact): the range ``2 τ_max`` over
        ``2^bits − 1`` steps (a level at zero needs an odd count: ``2^{bits−1} − 1`` steps
        each side)."""
        lim = np.asarray(torque_limit, float)
        if not self.dac_bits:
            return np.zeros(lim.shape)
        return lim / float(2 ** (self.dac_bits - 1) - 1)
