"""The state layout of every system, in one place: what the systems declare, what the compiled
servo tick indexes, what the loggers slice and what the analysis names.

A :class:`Layout` is an ordered list of named fields, each of some entries. Vector fields are
named per entry ``<field><i>`` (``q0, q1``; ``<field>_<i>`` when the field name ends in a
digit), scalar fields by their name. :meth:`Layout.view` wraps a vector in Drake's
``namedview`` with those names.
"""

from __future__ import annotations

import numpy as np
from pydrake.common.containers import namedview

from vtc_drake.servo import equations as _eq

__all__ = [
    "Layout",
    "coupling_layout",
    "device_layout",
    "observer_layout",
    "proxy_layout",
    "servo_layout",
    "walls_layout",
    "PASSIVITY_COLUMNS",
    "SERVO_FIELDS",
    "SERVO_OPTIONS",
    "servo_options",
]


class Layout:
    """Named fields ``[(name, size, is_vector), ...]`` of a state vector.

    ``layout.<field>`` is the field's slice (offset by ``offset``), ``layout.size`` the number
    of entries, :meth:`names` one name per entry.
    """

    def __init__(self, name: str, fields, offset: int = 0, vector_size: int | None = None):
        self.name = name
        self.fields = tuple((f, int(k), bool(vec)) for f, k, vec in fields)
        self.offset = int(offset)
        o = self.offset
        self._slices = {}
        for f, k, _ in self.fields:
            self._slices[f] = slice(o, o + k)
            o += k
        self.size = o - self.offset
        #: the length of the vector the fields are in (``offset + size`` unless in a longer one)
        self.vector_size = o if vector_size is None else int(vector_size)

    def __getattr__(self, field: str) -> slice:
        try:
            return self.__dict__["_slices"][field]
        except KeyError:
            raise AttributeError(f"{self.__dict__.get('name', 'layout')} has no field "
                                 f"{field!r}") from None

    def start(self, field: str) -> int:
        return self._slices[field].start

    def index(self, field: str) -> int:
        """The entry of a scalar field."""
        return self._slices[field].start

    def names(self) -> list[str]:
        out = []
        for f, k, vec in self.fields:
            if not vec:
                out.append(f)
            else:
                sep = "_" if f[-1].isdigit() else ""
                out += [f"{f}{sep}{i}" for i in range(k)]
        return out

    def shifted(self, offset: int, vector_size: int | None = None) -> "Layout":
        """The same fields at ``offset`` in a vector of ``vector_size`` entries."""
        return Layout(self.name, self.fields, offset, vector_size)

    def view(self, x):
        """``x`` (this layout's entries only) as a Drake ``namedview`` (``view.q0`` ...)."""
        return namedview(self.name, self.names())(np.asarray(x))

    def __repr__(self) -> str:
        inner = ", ".join(f"{f}[{k}]" for f, k, _ in self.fields)
        return f"Layout({self.name}: {inner})"


def device_layout(n: int, energies=()) -> Layout:
    """``[q, v, energy integrals...]`` of the device."""
    return Layout("DeviceState", [("q", n, True), ("v", n, True)]
                  + [(e, 1, False) for e in energies])


def coupling_layout(n: int, passivity: int = 0) -> Layout:
    """The coupling's discrete state ``[q1,k, q1,k−1, a_k, passivity]``: the device position at
    the last two ticks, the part of the device torque fixed at t_k, and with a passivity
    mechanism (``passivity``: :data:`~vtc_drake.servo.equations.PASSIVITY_TANK` or
    :data:`~vtc_drake.servo.equations.PASSIVITY_PO_PC`) its state (the ``P_*`` entries of
    :mod:`vtc_drake.servo.equations`; empty without one)."""
    return Layout("CouplingState", [("q1", n, True), ("q1_prev", n, True), ("a", n, True),
                                    ("passivity", _eq.passivity_size(n, passivity), True)])


#: the logged entries of the passivity state, log column -> ``P_*`` index: per tick k the
#: level and the ledger at t_k, the scale and the PC's dampers of tick k
PASSIVITY_COLUMNS = {"tank_level": _eq.P_LEVEL, "ff_scale": _eq.P_SCALE,
                     "pc_damping": _eq.P_ALPHA, "ff_device_work": _eq.P_FF_DEVICE,
                     "ff_proxy_work": _eq.P_FF_PROXY,
                     "proxy_damping_dissipated": _eq.P_PROXY_DAMPING,
                     "pc_dissipated": _eq.P_PC_DISSIPATED, "pc_device_damping": _eq.P_GAMMA}


def proxy_layout(n: int, m: int) -> Layout:
    """The proxy's discrete state after the update at tick k: ``q`` = q_{k+1}; ``nu`` = ν_{k+1}
    (the NPMI's transformed velocity ``M^{1/2} v``); ``q_prev`` = q_k; ``v_rep`` = v_{2,k} =
    (q_{k+1} − q_k)/T; ``tau`` the coupling force over the step; ``f_env`` every environment
    force over the step (onset impulse as its equivalent force); ``f_wall`` its penalty part
    (what a force sensor on the proxy reads, fed forward as F_{2,k+1}); ``lam`` the normal force
    of each of the ``m`` walls."""
    return Layout("ProxyState", [(f, n, True) for f in (
        "q", "nu", "q_prev", "v_rep", "tau", "f_env", "f_wall")] + [("lam", m, True)])


def walls_layout(n: int, m: int) -> Layout:
    """The walls' state: ticks since each wall was last engaged (up to its refractory time),
    the device pulse torque and the pulse ticks left."""
    return Layout("WallsState", [("since", m, True), ("pulse", n, True),
                                 ("pulse_left", 1, False)])


def observer_layout(n: int) -> Layout:
    """The sampled observer's state: the last estimate ``d_hat``, the last sample's position
    ``q``, momentum ``p = M̂ q̇`` and ``c = Ĉᵀ q̇``, and ``primed`` (1 after the first sample)."""
    return Layout("ObserverState", [("d_hat", n, True), ("q", n, True), ("p", n, True),
                                    ("c", n, True), ("primed", 1, False)])


#: the fused servo's options, a typed record the compiled tick reads by name
#: (``opts[0]["period"]``; a one-element record array costs ~0.2 µs a call to pass where a
#: namedtuple costs ~1.3 µs)
#: ``period`` is the step about to be taken (T_k), ``period_prev`` the last one (T_{k−1}, what
#: the device velocity and the observer's sample span); equal at a constant rate
#: ``passivity`` the mechanism (``PASSIVITY_*``) and ``p_*`` its parameters
#: (:func:`vtc_drake.servo.equations.passivity_step`)
SERVO_OPTIONS = np.dtype([("transparent", np.bool_), ("coupling_terms", np.bool_),
                          ("period", np.float64), ("period_prev", np.float64),
                          ("eta", np.float64),
                          ("own_observer", np.bool_), ("input_force", np.bool_),
                          ("passivity", np.int64), ("p_harvest", np.float64),
                          ("p_capacity", np.float64), ("p_reserve", np.float64),
                          ("p_ramp", np.float64), ("p_max_damping", np.float64),
                          ("p_max_device_damping", np.float64),
                          ("velocity_input", np.bool_)])

#: the options of no passivity mechanism
NO_PASSIVITY = dict(passivity=0, p_harvest=0.0, p_capacity=np.inf, p_reserve=0.0,
                    p_ramp=1.0, p_max_damping=0.0, p_max_device_damping=0.0)


def servo_options(**fields) -> np.ndarray:
    """A one-element record array of :data:`SERVO_OPTIONS` (every field given;
    ``period_prev`` defaults to ``period``)."""
    if "period" in fields:
        fields.setdefault("period_prev", fields["period"])
    for k, v in NO_PASSIVITY.items():
        fields.setdefault(k, v)
    fields.setdefault("velocity_input", False)
    missing = set(SERVO_OPTIONS.names) - set(fields)
    extra = set(fields) - set(SERVO_OPTIONS.names)
    if missing or extra:
        raise ValueError(f"servo options: missing {sorted(missing)}, unknown {sorted(extra)}")
    rec = np.zeros(1, dtype=SERVO_OPTIONS)
    for k, v in fields.items():
        rec[0][k] = v
    return rec


#: the servo's fields in the order of the ``S_*`` constants of :mod:`vtc_drake.servo.equations`
SERVO_FIELDS = (
    ("coupling", "q1"), ("coupling", "q1_prev"), ("coupling", "a"),
    ("proxy", "q"), ("proxy", "nu"), ("proxy", "q_prev"), ("proxy", "v_rep"), ("proxy", "tau"),
    ("proxy", "f_env"), ("proxy", "f_wall"), ("proxy", "lam"),
    ("walls", "since"), ("walls", "pulse"), ("walls", "pulse_left"),
    ("observer", "d_hat"), ("observer", "q"), ("observer", "p"), ("observer", "c"),
    ("observer", "primed"), ("coupling", "passivity"),
)
assert [_eq.S_Q1, _eq.S_LAM, _eq.S_PRIMED, _eq.S_PASSIVITY, _eq.S_SIZE] == [
    0, 10, 18, 19, len(SERVO_FIELDS)]


class ServoLayout:
    """The fused servo's state: the coupling's, proxy's, walls' and sampled observer's layouts
    side by side (``coupling``, ``proxy``, ``walls``, ``observer``, each a :class:`Layout` with
    its offset); ``at`` the field starts the compiled tick reads (:data:`SERVO_FIELDS`)."""

    def __init__(self, n: int, m: int, passivity: int = 0):
        self.n, self.m = n, m
        own = (("coupling", coupling_layout(n, passivity)), ("proxy", proxy_layout(n, m)),
               ("walls", walls_layout(n, m)), ("observer", observer_layout(n)))
        total = sum(lay.size for _, lay in own)
        parts = {}
        off = 0
        for key, lay in own:
            parts[key] = lay.shifted(off, total)
            off += lay.size
        self.coupling, self.proxy = parts["coupling"], parts["proxy"]
        self.walls, self.observer = parts["walls"], parts["observer"]
        self.size = off
        self.parts = parts
        at = [parts[p].start(f) for p, f in SERVO_FIELDS] + [off]
        self.at = np.array(at, dtype=np.int64)

    def names(self) -> list[str]:
        out = []
        for key, lay in self.parts.items():
            out += [f"{key}.{nm}" for nm in lay.names()]
        return out


def servo_layout(n: int, m: int, passivity: int = 0) -> ServoLayout:
    return ServoLayout(n, m, passivity)
