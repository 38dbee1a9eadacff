"""``vtc compare A B [...]``: reports of ``vtc analyze`` side by side, to choose between gain
sets. What differs in the inputs comes first (the scenario files field by field, and the
report's own table of what was analysed), then every verdict, then the numbers, each row's
better value marked."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from analysis.report.page import fmt, render_template

__all__ = ["load_report", "compare_reports", "compare_html", "compare_text", "METRICS"]


class _Loader(yaml.SafeLoader):
    """YAML with Drake's tags (``!ImpedanceHand``) read as a ``_tag`` entry."""


def _tagged(loader, suffix, node):
    if isinstance(node, yaml.MappingNode):
        d = loader.construct_mapping(node, deep=True)
        return {"_tag": "!" + suffix, **d}
    if isinstance(node, yaml.SequenceNode):
        return {"_tag": "!" + suffix, "items": loader.construct_sequence(node, deep=True)}
    return {"_tag": "!" + suffix, "value": loader.construct_scalar(node)}


_Loader.add_multi_constructor("!", _tagged)


def _flatten(x, path="") -> dict[str, Any]:
    if isinstance(x, dict):
        out = {}
        for k, v in x.items():
            out.update(_flatten(v, f"{path}.{k}" if path else str(k)))
        return out
    if isinstance(x, list) and any(isinstance(v, (dict, list)) for v in x):
        out = {}
        for i, v in enumerate(x):
            out.update(_flatten(v, f"{path}[{i}]"))
        return out
    return {path: x}


def load_report(folder) -> dict:
    """A ``vtc analyze`` folder: its report.json, scenario (flattened YAML paths) and
    provenance. A clear ``ValueError`` when it is not one."""
    p = Path(folder)
    rj = p / "report.json"
    if not rj.is_file():
        raise ValueError(f"{str(p)!r} is not a vtc analyze folder (no report.json)")
    try:
        rep = json.loads(rj.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise ValueError(f"{str(rj)!r} cannot be read: {e}") from None
    if "verdicts" not in rep:
        raise ValueError(f"{str(rj)!r} has no verdicts (not a vtc analyze report)")
    sc = p / "scenario.yaml"
    fields = {}
    if sc.is_file():
        try:
            fields = _flatten(yaml.load(sc.read_text(), Loader=_Loader) or {})
        except yaml.YAMLError as e:
            raise ValueError(f"{str(sc)!r} is not YAML: {e}") from None
    return {"folder": str(p), "report": rep, "fields": fields}


def _first_free_limit(r):
    for h in r.get("hand_stiffness", {}).get("holds", []):
        if not h.get("in_contact") and h.get("stable"):
            return float(h["stable"][0][1])
    return None


def _b_star(r):
    for h in r.get("hand_stiffness", {}).get("holds", []):
        reg = h.get("region")
        if reg and not h.get("in_contact"):
            up = [c["B"] for c in reg["crossings_some_K"] if c["becomes"] == "unstable"]
            return float(up[0]) if up else None
    return None


def _margin(r, j, key, sub="loop"):
    ms = r.get("stability", {}).get("margins", [])
    if j >= len(ms):
        return None
    v = ms[j][sub].get(key)
    return None if v is None or (isinstance(v, str)) else float(v)


def _num(v):
    if v is None or isinstance(v, bool):
        return None
    try:
        x = float(v)
    except (TypeError, ValueError):
        return None
    return x if np.isfinite(x) else None


#: (row, how to read it from a report, "lower" or "higher" is better)
METRICS = [
    ("spectral radius at the analysed hold", lambda r: r["stability"]["spectral_radius"], "lower"),
    ("critical mode rate (1/s)", lambda r: r["stability"]["critical"]["rate_per_s"], "lower"),
    ("human port index (N m s/rad; ≤ 0 passive)",
     lambda r: r.get("port_passivity", {}).get("index"), "lower"),
    ("Colgate b_min (N m s/rad)", lambda r: r.get("colgate", {}).get("b_min"), "lower"),
    ("Colgate extra device damping needed (N m s/rad)",
     lambda r: r.get("colgate", {}).get("extra_damping_needed"), "lower"),
    *[(f"joint {j}: {name}", (lambda j, k, s: lambda r: _margin(r, j, k, s))(j, key, sub), "higher")
      for j in range(7) for name, key, sub in (
          ("gain margin (dB)", "gain_margin_db", "loop"),
          ("phase margin (deg)", "phase_margin_deg", "loop"),
          ("delay margin (s)", "delay_margin_s", "loop"),
          ("disk margin α", "alpha", "disk"))],
    ("multi-loop disk margin α", lambda r: r["stability"].get("multiloop_disk", {}).get("alpha"),
     "higher"),
    ("eq (2): smallest device-side margin (N m s/rad)",
     lambda r: min(r["eq2"]["device_margin"]), "higher"),
    ("eq (2): largest rate jitter it holds for", lambda r: r["eq2"]["max_rate_jitter"], "higher"),
    ("free space: K_h stable up to (N m/rad)", _first_free_limit, "higher"),
    ("free space: b*, no K_h stable past it (N m s/rad)", _b_star, "higher"),
    ("robust grid: worst spectral radius",
     lambda r: r.get("robust", {}).get("worst_spectral_radius"), "lower"),
    ("coordination error at the hold, largest |q_d − q_p| (rad)",
     lambda r: max(abs(x) for x in r["equilibrium"]["error"]), "lower"),
]


def compare_reports(folders) -> dict:
    """The comparison of two or more report folders: ``inputs`` (each differing row of the
    reports' tables and each differing scenario field, with every report's value),
    ``verdicts`` (question -> statuses), ``numbers`` (row -> values, ``better``: the index of
    the best, None when equal or not comparable)."""
    if len(folders) < 2:
        raise ValueError("vtc compare needs two or more report folders")
    reps = [load_report(f) for f in folders]
    names = [r["folder"] for r in reps]
    tables = [dict((k, v) for k, v in r["report"].get("inputs", [])) for r in reps]
    rows = [k for t in tables for k in t]
    seen: list[str] = []
    for k in rows:
        if k not in seen:
            seen.append(k)
    inputs = [{"what": k, "values": [t.get(k, "absent") for t in tables]}
              for k in seen if len({t.get(k, "absent") for t in tables}) > 1]
    paths = sorted({p for r in reps for p in r["fields"]})
    fields = [{"path": p, "values": [r["fields"].get(p, "absent") for r in reps]}
              for p in paths if len({json.dumps(r["fields"].get(p, "absent"), default=str)
                                      for r in reps}) > 1]
    qs: list[tuple[str, str]] = []
    for r in reps:
        for k, v in r["report"]["verdicts"].items():
            if (k, v["question"]) not in qs:
                qs.append((k, v["question"]))
    verdicts = [{"question": q, "statuses": [r["report"]["verdicts"].get(k, {}).get(
        "status", "absent") for r in reps]} for k, q in qs]
    numbers = []
    for name, get, better in METRICS:
        vals = []
        for r in reps:
            try:
                vals.append(_num(get(r["report"])))
            except (KeyError, TypeError, ValueError, IndexError):
                vals.append(None)
        if all(v is None for v in vals):
            continue
        ok = [v for v in vals if v is not None]
        best = None
        if len(ok) == len(vals) and max(ok) - min(ok) > 1e-12 * max(1.0, max(abs(x) for x in ok)):
            pick = min if better == "lower" else max
            best = vals.index(pick(vals))
        numbers.append({"row": name, "values": vals, "better": better, "best": best})
    return {"reports": names, "inputs": inputs, "fields": fields, "verdicts": verdicts,
            "numbers": numbers,
            "errors": [r["report"].get("error") for r in reps]}


def compare_text(c: dict) -> str:
    """The comparison as a plain-text table for the terminal."""
    names = [f"[{i}] {n}" for i, n in enumerate(c["reports"])]
    out = ["reports: " + "; ".join(names)]

    def line(label, vals, mark=None):
        cells = [f"{v}{' *' if mark == i else ''}" for i, v in enumerate(vals)]
        return f"  {label}: " + " | ".join(cells)

    out.append("inputs that differ:" if c["fields"] or c["inputs"] else "inputs: identical")
    for f in c["fields"]:
        out.append(line(f["path"], [fmt(v) for v in f["values"]]))
    out.append("verdicts:")
    for v in c["verdicts"]:
        out.append(line(v["question"], v["statuses"]))
    out.append("numbers (* the better value):")
    for n in c["numbers"]:
        out.append(line(f"{n['row']} ({n['better']} is better)",
                        [fmt(v, 6, "n/a") for v in n["values"]], n["best"]))
    return "\n".join(out)


def compare_html(c: dict) -> str:
    """The comparison as one page (``templates/compare.html.j2``, autoescaped; every value
    formatted here)."""
    css = {"yes": "yes", "no": "no"}
    ctx = {
        "reports": [{"name": n, "href": f"{Path(n).resolve().as_uri()}/report.html"}
                    for n in c["reports"]],
        "inputs": [{"what": r["what"], "code": False, "cells": [str(v) for v in r["values"]]}
                   for r in c["inputs"]]
        + [{"what": r["path"], "code": True, "cells": [fmt(v) for v in r["values"]]}
           for r in c["fields"]],
        "verdicts": [{"question": v["question"],
                      "statuses": [{"css": css.get(s, "na"), "text": s} for s in v["statuses"]]}
                     for v in c["verdicts"]],
        "numbers": [{"row": n["row"], "better": n["better"],
                     "cells": [{"text": fmt(v, 6, "n/a"), "best": n["best"] == i}
                                for i, v in enumerate(n["values"])]}
                    for n in c["numbers"]],
    }
    return render_template("compare.html.j2", **ctx)
