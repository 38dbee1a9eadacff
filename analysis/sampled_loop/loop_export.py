"""The linearised loop, exported: state-space models a user can continue with in python-control.

At one equilibrium :func:`loop_models` gives the models the analysis works on, each a
python-control discrete ``StateSpace`` (``dt = T``) with named inputs, outputs and states:

* ``closed_loop`` — the loop with the hand in it (:func:`analysis.sampled_loop.loop_passivity.closed_loop`,
  the model of :func:`~analysis.sampled_loop.loop_passivity.loop_stability`): input an additive human torque
  per joint, outputs the device position and velocity, the proxy position and the observer's
  human-torque estimate, per joint;
* ``human_port`` — the loop seen at the human's port with the hand's impedance cut out: the
  lifted model of :func:`~analysis.sampled_loop.linearize.lifted_port_model` that
  :func:`~analysis.sampled_loop.loop_passivity.port_passivity_index` reduces and tests (the human torque held
  on each of ``N`` sub-steps in, the mean device velocity over each sub-step out);
* ``broken_joint_<j>`` — the loop broken at joint ``j``'s zero-order hold
  (:func:`~analysis.sampled_loop.loop_passivity.broken_loop`, the other joints closed), the loop the margins
  are computed from, in the negative-feedback convention: ``ct.feedback(L, 1)`` is the loop.

Every model is exported *unreduced*: its states are the diagram's flat state ``x_k`` at the
tick (pre-update), named after :attr:`analysis.sampled_loop.equilibrium.Equilibrium.names` (``.`` written
``_``), so a state keeps its meaning. The analysis computes margins and the Lyapunov
certificate on minimal realisations of these (same transfer); the metadata says so and lists
the *inert* states (read by no output and no other state, :func:`analysis.sampled_loop.linearize.inert_states`).

:func:`save_loop` writes ``loop.npz`` (the matrices) and ``loop.json`` (the index: format
version, per hold and model the period, the names and units of every state, input and output,
the array keys, the hold's set-point and equilibrium, and the caller's metadata);
:func:`load_loop` reads them back into ``StateSpace`` objects. The format is documented in
``docs/analysis.md`` ("The linear model, exported").
"""

from __future__ import annotations

import hashlib
import io
import json
import re
import zipfile
from pathlib import Path
from typing import Any, Mapping
from urllib.parse import quote

import control as ct
import numpy as np

from analysis.sampled_loop.equilibrium import Equilibrium
from analysis.sampled_loop.linearize import LoopJacobians, inert_states, lifted_port_model
from analysis.sampled_loop.loop_passivity import broken_loop, closed_loop
from vtc_drake.files import atomic_write_bytes, atomic_write_text, to_jsonable

__all__ = ["FORMAT", "FORMAT_VERSION", "hold_metadata", "load_loop", "load_loop_metadata",
           "loop_models", "save_loop"]

#: the ``format`` field of ``loop.json`` and its version (a reader refuses another version)
FORMAT = "vtc-drake linear loop"
FORMAT_VERSION = 1
JSON_NAME, NPZ_NAME = "loop.json", "loop.npz"
MATRICES = ("A", "B", "C", "D")


# ---------------------------------------------------------------------------------------------
# the models


def _state_labels(J: LoopJacobians) -> list[str]:
    return [nm.replace(".", "_") for nm in J.smap.names]


def _port_labels(n: int, N: int) -> tuple[list[str], list[str]]:
    if N == 1:
        return ([f"human_torque[{j}]" for j in range(n)],
                [f"mean_device_velocity[{j}]" for j in range(n)])
    return ([f"human_torque_sub{i}[{j}]" for i in range(N) for j in range(n)],
            [f"mean_device_velocity_sub{i}[{j}]" for i in range(N) for j in range(n)])


def loop_models(eq: Equilibrium, jacobians: LoopJacobians | None = None, *,
                port_N: int = 16) -> dict[str, ct.StateSpace]:
    """The models worth exporting at the equilibrium ``eq``, by name (see the module's doc).

    ``port_N``: the lifting of ``human_port`` (16, :func:`~analysis.sampled_loop.loop_passivity.port_passivity_index`'s default and
    the finest lifting the report's study uses; 1 gives the per-period model: the torque held
    over the period in, the mean velocity over it out). ``jacobians``: the
    :class:`~analysis.sampled_loop.linearize.LoopJacobians` of ``eq`` if already built.
    """
    J = jacobians or LoopJacobians(eq)
    states = _state_labels(J)
    out: dict[str, ct.StateSpace] = {}
    cl = closed_loop(eq, J)
    out["closed_loop"] = ct.ss(cl.A, cl.B, cl.C, cl.D, cl.dt, inputs=list(cl.input_labels),
                               outputs=list(cl.output_labels),
                               states=list(cl.state_labels), name="closed_loop")
    P = lifted_port_model(eq, port_N, jacobians=J)  # its states are x_k, as the loop's
    ins, outs = _port_labels(J.n, int(port_N))
    out["human_port"] = ct.ss(P.A, P.B, P.C, P.D, P.dt, inputs=ins, outputs=outs,
                              states=states, name="human_port")
    for j in range(J.n):
        L = broken_loop(J, [j])
        out[f"broken_joint_{j}"] = ct.ss(L.A, L.B, L.C, L.D, L.dt,
                                         inputs=list(L.input_labels),
                                         outputs=list(L.output_labels),
                                         states=list(L.state_labels), name=f"broken_joint_{j}")
    return out


def hold_metadata(eq: Equilibrium, label: str | None = None, *,
                  in_contact: bool | None = None) -> dict:
    """A hold's entry for ``save_loop(..., metadata={"holds": {hold: ...}})``: its label,
    set-point (or push), whether it is in contact, and the equilibrium (state names, values,
    residuals, convergence)."""
    return to_jsonable({
        "label": label,
        "in_contact": in_contact,
        "hand_setpoint": None if eq.hand_setpoint is None else eq.hand_setpoint,
        "push": None if eq.push is None else eq.push,
        "equilibrium": {"state_names": list(eq.names), "x": np.asarray(eq.x, float),
                        "converged": bool(eq.converged),
                        "residual_continuous": eq.residual_continuous,
                        "residual_discrete": eq.residual_discrete},
    })


# ---------------------------------------------------------------------------------------------
# units and conventions

_TORQUE = "N m"
#: state-name prefixes (``system_field``) -> unit; longest first. Joint space: revolute joints
_STATE_UNITS = sorted({
    "device_q": "rad", "device_v": "rad/s",
    "observer_d_hat": _TORQUE, "observer_q": "rad", "observer_p": "N m s",
    "observer_c": _TORQUE, "observer_primed": "1 (flag)", "observer_z": _TORQUE,
    "coupling_q1_prev": "rad", "coupling_q1": "rad", "coupling_a": _TORQUE,
    "proxy_q_prev": "rad", "proxy_q": "rad", "proxy_nu": "kg^(1/2) m rad/s",
    "proxy_v_rep": "rad/s", "proxy_tau": _TORQUE, "proxy_f_env": _TORQUE,
    "proxy_f_wall": _TORQUE, "proxy_lam": "N m (a joint wall's row) or N (an object contact's)",
    "walls_since": "ticks", "walls_pulse_left": "ticks", "walls_pulse": _TORQUE,
    "hold_tau": _TORQUE,
}.items(), key=lambda kv: -len(kv[0]))
_SIGNAL_UNITS = {
    "human_torque": _TORQUE, "device_torque": _TORQUE, "applied_torque": _TORQUE,
    "human_torque_estimate": _TORQUE, "held_torque": _TORQUE, "torque_command": _TORQUE,
    "device_position": "rad", "proxy_position": "rad", "coordination_error": "rad",
    "device_velocity": "rad/s", "mean_device_velocity": "rad/s",
}
_STATE_NOTES = {
    "hold_tau": "the torque the broken hold applied over the last period (m_k = u_k-1)",
}


def _state_unit(name: str) -> str | None:
    for pre, unit in _STATE_UNITS:
        if re.fullmatch(re.escape(pre) + r"(_?\d+)?", name):
            return unit
    return None


def _signal_unit(name: str) -> str | None:
    base = re.sub(r"(_sub\d+)?\[\d+\]$", "", name)
    return _SIGNAL_UNITS.get(base)


_REALISATION = (
    "unreduced: every state of the diagram's flat state x_k at the tick (before the update), "
    "named after the equilibrium's state names ('.' written '_'); the analysis computes "
    "margins and certificates on minimal realisations of this model "
    "(analysis.sampled_loop.loop_passivity.minimal_realization: same transfer, fewer states, no state "
    "names)")


def _describe(model: str, sys: ct.StateSpace) -> dict:
    """What a model of :func:`loop_models` is, its sign convention and its realisation."""
    if model == "closed_loop":
        return {
            "description": "the closed loop with the hand (impedance human at the hold's "
                           "set-point), as analysis.sampled_loop.loop_passivity.loop_stability analyses it",
            "sign_convention": "input: a torque added to the human's torque on the device "
                               "(positive along the joint's positive direction), held over "
                               "the period; outputs sampled just after the tick",
            "realisation": _REALISATION}
    if model == "human_port":
        m = re.fullmatch(r"human_torque_sub(\d+)\[\d+\]", str(sys.input_labels[-1]))
        N = int(m.group(1)) + 1 if m else 1
        return {
            "description": "the loop at the human's port with the hand's impedance cut out "
                           "(analysis.sampled_loop.linearize.lifted_port_model, the model "
                           "port_passivity_index reduces and tests)",
            "lifting_N": N,
            "sub_step_s": float(sys.dt) / N,
            "sign_convention": "inputs: the human torque on the device held on each of N "
                               "sub-steps of the period (sub0 first); outputs: the mean device "
                               "velocity over each sub-step, (q(t_k+(i+1)h) - q(t_k+ih))/h, "
                               "so that h * sum_i w_i^T y_i is the work the hand puts in "
                               "(positive into the device)",
            "realisation": _REALISATION}
    m = re.fullmatch(r"broken_joint_(\d+)", model)
    if m:
        return {
            "description": f"the loop broken at joint {m.group(1)}'s zero-order hold, the "
                           "other joints closed (analysis.sampled_loop.loop_passivity.broken_loop, the "
                           "loop the margins are computed from, before its minimal "
                           "realisation)",
            "joint": int(m.group(1)),
            "sign_convention": "negative feedback: input held_torque = the torque the hold "
                               "applies over [t_k, t_k+1); output = MINUS the coupling's "
                               "torque command computed at t_k (L = -dy/du), so "
                               "control.feedback(L, 1) is the closed loop (its eigenvalues "
                               "are the closed loop's plus one zero, the hold's state)",
            "realisation": _REALISATION + "; plus the hold's state hold_tau<j>"}
    return {"description": None, "sign_convention": None, "realisation": None}


# ---------------------------------------------------------------------------------------------
# writing


def _enc(s: str) -> str:
    """A safe, reversible array-key part: percent-encoding of everything but [A-Za-z0-9_.-~]
    (so ``/`` separates the parts)."""
    return quote(s, safe="")


def _paths(path) -> tuple[Path, Path]:
    """``(json, npz)``: a path ending in ``.json`` or ``.npz`` names the pair by its stem; any
    other path is a folder holding ``loop.json`` and ``loop.npz``."""
    p = Path(path)
    if p.suffix in (".json", ".npz") and not p.is_dir():
        return p.with_suffix(".json"), p.with_suffix(".npz")
    return p / JSON_NAME, p / NPZ_NAME


def _check_name(what: str, s: Any) -> str:
    if not isinstance(s, str) or not s:
        raise ValueError(f"{what} {s!r} must be a non-empty string")
    return s


def save_loop(path, holds: Mapping[str, Mapping[str, ct.StateSpace]],
              metadata: Mapping[str, Any] | None = None) -> tuple[Path, Path]:
    """Write ``holds`` (hold -> model name -> ``StateSpace``) as ``loop.npz`` + ``loop.json``.

    ``path``: a folder (``<folder>/loop.json`` and ``<folder>/loop.npz``; made if missing), or a
    path ending in ``.json`` or ``.npz`` (``out/x.json`` -> ``out/x.json`` and ``out/x.npz``).
    ``metadata``: the caller's (scenario, coupling, gains, ...), stored as
    given; its optional ``"holds"`` entry maps a hold to its :func:`hold_metadata`, stored with
    that hold. Each file is written atomically, the arrays first; the index records the arrays
    file's SHA-256 so a reader can tell a pair that does not belong together. Returns
    ``(json_path, npz_path)``.
    """
    meta = dict(metadata or {})
    hold_meta = dict(meta.pop("holds", None) or {})
    if not holds:
        raise ValueError("save_loop: no holds to write")
    unknown = sorted(set(hold_meta) - set(holds))
    if unknown:
        raise ValueError(f"save_loop: metadata['holds'] names holds with no models: {unknown}")
    jpath, npath = _paths(path)
    arrays: dict[str, np.ndarray] = {}
    index: dict[str, Any] = {}
    for hold, models in holds.items():
        _check_name("hold", hold)
        if not models:
            raise ValueError(f"save_loop: hold {hold!r} has no models")
        hm = to_jsonable(dict(hold_meta.get(hold, {})))
        diag = {nm.replace(".", "_"): nm
                for nm in (hm.get("equilibrium") or {}).get("state_names", [])}
        entry = {"key": _enc(hold), **hm, "models": {}}
        for model, sys in models.items():
            _check_name(f"model of hold {hold!r}", model)
            if not isinstance(sys, ct.StateSpace):
                raise ValueError(f"save_loop: {hold!r}/{model!r} is a {type(sys).__name__}, "
                                 "not a control.StateSpace")
            if isinstance(sys.dt, bool) or sys.dt is None:
                raise ValueError(f"save_loop: {hold!r}/{model!r} has dt={sys.dt!r}; a number "
                                 "(the period, or 0 for continuous time) is needed")
            base = f"{_enc(hold)}/{_enc(model)}/"
            keys = {}
            for M in MATRICES:
                arrays[base + M] = np.array(getattr(sys, M), dtype=np.float64)
                keys[M] = base + M
            arrays[base + "dt"] = np.array(float(sys.dt), dtype=np.float64)
            keys["dt"] = base + "dt"
            st = [{"name": s, "diagram_name": diag.get(s), "unit": _state_unit(s),
                   **({"note": _STATE_NOTES[re.sub(r"\d+$", "", s)]}
                      if re.sub(r"\d+$", "", s) in _STATE_NOTES else {})}
                  for s in sys.state_labels]
            entry["models"][model] = {
                "dt": float(sys.dt), "dt_unit": "s",
                "nstates": int(sys.nstates), "ninputs": int(sys.ninputs),
                "noutputs": int(sys.noutputs),
                "states": st,
                "inputs": [{"name": s, "unit": _signal_unit(s)} for s in sys.input_labels],
                "outputs": [{"name": s, "unit": _signal_unit(s)} for s in sys.output_labels],
                "arrays": keys,
                "inert_states": [sys.state_labels[i] for i in inert_states(sys)]
                if sys.nstates else [],
                **_describe(model, sys),
            }
        index[hold] = entry
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    data = buf.getvalue()
    doc = {
        "format": FORMAT, "format_version": FORMAT_VERSION,
        "arrays_file": npath.name, "arrays_sha256": hashlib.sha256(data).hexdigest(),
        "time": "discrete time, dt = the servo period T in seconds; x_k+1 = A x_k + B u_k, "
                "y_k = C x_k + D u_k",
        "metadata": to_jsonable(meta),
        "holds": index,
    }
    text = json.dumps(doc, indent=1, allow_nan=False) + "\n"
    atomic_write_bytes(npath, data)
    atomic_write_text(jpath, text)
    return jpath, npath


# ---------------------------------------------------------------------------------------------
# reading


def _need(d: Any, field: str, typ, where: str, path: Path):
    if not isinstance(d, dict) or field not in d:
        raise ValueError(f"{path}: field {where}{field} is missing")
    v = d[field]
    if not isinstance(v, typ) or isinstance(v, bool) and typ is not bool:
        raise ValueError(f"{path}: field {where}{field} is {v!r}, not a "
                         f"{getattr(typ, '__name__', typ)}")
    return v


def load_loop_metadata(path) -> dict:
    """``loop.json`` of ``path`` (a folder, the json or the npz), its format checked."""
    jpath, _ = _paths(path)
    if not jpath.is_file():
        raise ValueError(f"{jpath}: the loop index file does not exist (written by "
                         "analysis.save_loop as loop.json beside loop.npz)")
    try:
        doc = json.loads(jpath.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f"{jpath}: not a readable JSON file ({e})") from None
    if not isinstance(doc, dict):
        raise ValueError(f"{jpath}: the top level is not a JSON object")
    fmt = doc.get("format")
    if fmt != FORMAT:
        raise ValueError(f"{jpath}: field 'format' is {fmt!r}, not {FORMAT!r}")
    ver = doc.get("format_version")
    if ver != FORMAT_VERSION:
        raise ValueError(f"{jpath}: field 'format_version' is {ver!r}; this reader reads "
                         f"version {FORMAT_VERSION}")
    _need(doc, "holds", dict, "", jpath)
    _need(doc, "arrays_file", str, "", jpath)
    _need(doc, "arrays_sha256", str, "", jpath)
    return doc


def load_loop(path) -> dict[str, dict[str, ct.StateSpace]]:
    """The models :func:`save_loop` wrote, as ``{hold: {model: control.StateSpace}}`` with
    their ``dt`` and input, output and state names (matrices exactly as written).

    ``path``: the folder, or the ``.json`` or the ``.npz`` of the pair.
    A missing, corrupt or mismatched file, or another format version, raises ``ValueError``
    naming the file and the field.
    """
    doc = load_loop_metadata(path)
    jpath, _ = _paths(path)
    npath = jpath.parent / doc["arrays_file"]
    if not npath.is_file():
        raise ValueError(f"{npath}: the arrays file named by {jpath.name}'s field "
                         "'arrays_file' does not exist")
    data = npath.read_bytes()
    if hashlib.sha256(data).hexdigest() != doc["arrays_sha256"]:
        raise ValueError(f"{npath}: its SHA-256 does not match {jpath.name}'s field "
                         "'arrays_sha256' (the two files were not written together, or one "
                         "was altered)")
    if not zipfile.is_zipfile(io.BytesIO(data)):
        raise ValueError(f"{npath}: not a readable .npz file (not a zip archive)")
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as e:
        raise ValueError(f"{npath}: not a readable .npz file ({e})") from None
    out: dict[str, dict[str, ct.StateSpace]] = {}
    for hold, entry in doc["holds"].items():
        models = _need(entry, "models", dict, f"holds[{hold!r}].", jpath)
        out[hold] = {}
        for model, m in models.items():
            where = f"holds[{hold!r}].models[{model!r}]."
            keys = _need(m, "arrays", dict, where, jpath)
            mats = {}
            for M in (*MATRICES, "dt"):
                k = _need(keys, M, str, where + "arrays.", jpath)
                if k not in arrays:
                    raise ValueError(f"{npath}: array {k!r} (field {where}arrays.{M}) is "
                                     "missing")
                a = arrays[k]
                if a.dtype != np.float64:
                    raise ValueError(f"{npath}: array {k!r} is {a.dtype}, not float64")
                mats[M] = a
            names = {}
            for f in ("states", "inputs", "outputs"):
                lst = _need(m, f, list, where, jpath)
                try:
                    names[f] = [_check_name(f"{f} entry", e["name"]) for e in lst]
                except (TypeError, KeyError, ValueError):
                    raise ValueError(f"{jpath}: field {where}{f} must be a list of "
                                     "{'name': ...} entries") from None
            A, B, C, D = (mats[M] for M in MATRICES)
            ns, ni, no = len(names["states"]), len(names["inputs"]), len(names["outputs"])
            want = {"A": (ns, ns), "B": (ns, ni), "C": (no, ns), "D": (no, ni)}
            for M, shape in want.items():
                if mats[M].shape != shape:
                    raise ValueError(f"{npath}: array {keys[M]!r} has shape {mats[M].shape}, "
                                     f"but {jpath.name}'s field {where}states/inputs/outputs "
                                     f"names give {shape}")
            dt = float(mats["dt"])
            if mats["dt"].shape != () or _need(m, "dt", (int, float), where, jpath) != dt:
                raise ValueError(f"{jpath}: field {where}dt ({m['dt']!r}) does not match "
                                 f"array {keys['dt']!r} in {npath.name} ({mats['dt']!r})")
            out[hold][model] = ct.ss(A, B, C, D, dt, inputs=names["inputs"],
                                     outputs=names["outputs"], states=names["states"],
                                     name=model)
    return out
