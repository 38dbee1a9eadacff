"""The report's verdicts: each a question, a status, the evidence and the conditions it holds
under, built so that two verdicts cannot contradict each other.

Statuses: ``yes``, ``no``, ``not applicable`` (the test certifies nothing for this loop, and
``because`` says why: a frequency-domain passivity test or a classical margin of an unstable
system), ``not verified`` (it could have, but the evidence does not stand: a solver that did
not converge, two methods that disagree, a contradiction with a theorem).

The order is the logic's: stability first; the margins only of a stable loop; passivity at
the human's port only of a stable port system, and a passive port with a passive hand must
give a stable loop (the passivity theorem) unless the unstable mode is hidden from the port;
Colgate's condition only for a stable environment, and for the standard coupling (whose
Colgate model is the loop itself) a passive display with a passive hand must be stable too.

:func:`build_verdicts` makes them from the report's numbers; :func:`consistency` lists every
implication between them that fails (empty for a report that can be printed).
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["STATUSES", "build_verdicts", "consistency", "verdict_sentences"]

STATUSES = ("yes", "no", "not applicable", "not verified")


def _v(question: str, status: str, because: str, conditions: str) -> dict:
    assert status in STATUSES, status
    return {"question": question, "status": status,
            "holds": {"yes": True, "no": False}.get(status), "because": because,
            "conditions": conditions}


def _modes(unstable: list[dict]) -> str:
    return ", ".join(f"|z| = {u['modulus']:.6f} at {u['frequency_rad_s']:.4g} rad/s (growing "
                     f"at {u['rate_per_s']:.3g}/s)" for u in unstable)


def _stability(rep: dict, cond: str) -> dict:
    st = rep["stability"]
    crit = st["critical"]
    because = (f"spectral radius {st['spectral_radius']:.6f} of the exact sampled-data loop "
               f"(critical mode {crit['frequency_rad_s']:.4g} rad/s, rate "
               f"{crit['rate_per_s']:.3g}/s)")
    return _v("loop stable (spectral radius < 1)", "yes" if st["stable"] else "no",
              because, cond)


def _lyapunov(rep: dict, cond: str) -> dict:
    st = rep["stability"]
    ly = st["lyapunov"]
    q = "Lyapunov certificate of stability (verified)"
    if not st["stable"]:
        return _v(q, "not applicable", "the loop is unstable: no Lyapunov certificate exists",
                  cond)
    if ly["verified"]:
        return _v(q, "yes", f"a Lyapunov matrix checked on the inequality ({ly['method']})",
                  cond)
    return _v(q, "not verified", f"the solver returned '{ly['status']}' and no matrix it gave "
              "passes the inequality", cond)


def _margins(rep: dict, cond: str) -> dict:
    st = rep["stability"]
    q = "margins above the design thresholds (6 dB, 30°, 5 periods, disk α 0.5)"
    if not st["stable"]:
        return _v(q, "not applicable", "the loop is unstable: the classical margins of an "
                  "unstable loop certify nothing", cond)
    words = {"gain_margin_db": "gain margin", "phase_margin_deg": "phase margin",
             "delay_margin_periods": "delay margin", "disk_alpha": "disk margin"}
    low = [f"joint {m['joint']}: " + ", ".join(words[k] for k, v in m["below_threshold"].items()
                                               if v)
           for m in st["margins"] if any(m["below_threshold"].values())]
    errs = [f"joint {m['joint']}" for m in st["margins"]
            if "error" in m["loop"] or "error" in m["disk"]]
    if errs:
        return _v(q, "not verified", "the margins could not be computed for " + ", ".join(errs),
                  cond)
    if low:
        return _v(q, "no", "below the thresholds at " + "; ".join(low), cond)
    return _v(q, "yes", "every joint's gain, phase, delay and disk margin is above its "
              "threshold", cond)


def _port(rep: dict, cond: str, stable: bool) -> dict:
    q = "human port passive (whole band, converged in N)"
    ps = rep["port_system"]
    pp = rep.get("port_passivity", {})
    if not ps["stable"]:
        seen = [u for u in ps["unstable"] if not u["hidden"]]
        hidden = [u for u in ps["unstable"] if u["hidden"]]
        if seen:
            return _v(q, "not applicable", "the loop seen from the hand (the hand cut out) is "
                      f"unstable, {_modes(seen)}: a frequency-domain passivity index of an "
                      "unstable system certifies nothing", cond)
        return _v(q, "not applicable", f"the loop seen from the hand has the unstable "
                  f"mode(s) {_modes(hidden)}, which the port cannot see (not controllable from "
                  "the hand's force or not observable in the device's velocity): whatever the "
                  "port's index, the loop is unstable with any hand", cond)
    if "index" not in pp:
        return _v(q, "not verified", pp.get("error", "the index was not computed"), cond)
    if not pp["verified"]:
        return _v(q, "not verified", f"the lifted index did not settle: {pp['sentence']}", cond)
    passive = bool(pp["passive"])
    because = f"index (the extra device damping needed on every joint; ≤ 0: passive) {pp['sentence']}"
    if passive and not stable:
        return _v(q, "not verified", "contradiction: a passive port closed by a passive hand "
                  "(K_h, B_h ≥ 0) gives a stable loop, yet the loop is unstable; the lifted "
                  f"index ({because}) is not to be trusted here", cond)
    return _v(q, "yes" if passive else "no", because, cond)


def _colgate(rep: dict, cond: str, stable: bool, kind: str) -> dict:
    q = "Colgate: b_d ≥ b_min through the coupling"
    c = rep.get("colgate", {})
    es = rep.get("environment_system")
    frozen = kind == "transparent"
    cond_c = cond + ("; the human-force estimate frozen (the observer cut out): Colgate's "
                     "model is not the loop that runs, so it says nothing of its stability"
                     if frozen else "")
    why = _not_ideal(rep)
    if why:  # the environment model is the coupling's law, fed by the exact sampled state
        return _v(q, "not applicable", why, cond_c + "; Colgate's model is the ideal "
                  "device's (its velocity the backward difference, its torque held at the "
                  "tick)")
    if es is not None and not es["stable"]:
        return _v(q, "not applicable", "the environment seen through the coupling is "
                  f"unstable, {_modes(es['unstable'])}: Colgate's condition certifies nothing",
                  cond_c)
    if "b_min" not in c:
        return _v(q, "not verified", c.get("error", "not computed"), cond_c)
    from analysis.sampled_loop.loop_passivity import negative_stiffness

    k = np.asarray(c.get("static_stiffness_eigenvalues", [0.0]), float)
    if negative_stiffness(k):
        return _v(q, "no", f"the environment's static stiffness has the eigenvalue "
                  f"{k.min():.4g} N m/rad < 0: it pushes away from the rest, an energy source "
                  "that Colgate's frequency condition (b_min = "
                  f"{c['b_min']:.4g} N m s/rad) does not see", cond_c)
    if not c["verified"]:
        return _v(q, "not verified", f"the KYP certificate and the frequency sweep do not "
                  f"agree (b_min {c['b_min']:.4g}, sweep {c['b_sweep']:.4g} N m s/rad)", cond_c)
    ok = bool(c["device_damping_ok"])
    because = (f"b_min = {c['b_min']:.4g} N m s/rad (KYP certificate and sweep), worst at "
               f"{c['omega_worst']:.4g} rad/s; extra device damping needed "
               f"{c['extra_damping_needed']:.4g} N m s/rad (≤ 0: enough)")
    if ok and not stable and not frozen:
        return _v(q, "not verified", "contradiction: the display passes Colgate's condition "
                  f"({because}) yet the loop with a passive hand is unstable", cond_c)
    return _v(q, "yes" if ok else "no", because, cond_c)


def _not_ideal(rep: dict) -> str:
    """Why a closed form of the ideal device does not speak for this one ("" when it does)."""
    d = rep.get("device_as_analysed", {})
    if d.get("ideal", True):
        return ""
    return ("this device has " + "; ".join(d["parts"]) + ", which the condition does not "
            "model: the stiffness budget and the port's index are its verdicts")


def _eq2(rep: dict, cond: str) -> dict:
    e = rep["eq2"]
    q = "paper eq (2): the coupling's spring and damper passive (constant rate)"
    why = _not_ideal(rep)
    if why:
        return _v(q, "not applicable", why, cond + "; eq (2) is of the ideal device")
    return _v(q,
              "yes" if e["holds"] else "no",
              "device side b_d − (2 B_vc + K_vc T) = "
              + ", ".join(f"{x:.3g}" for x in e["device_margin"]) + "; proxy side b_v − "
              "K_vc T/2 = " + ", ".join(f"{x:.3g}" for x in e["proxy_margin"]) + " N m s/rad",
              cond + "; a sufficient condition, joint by joint, on the standard coupling's spring and damper alone (the transparent "
              "coupling's feedforward is not in eq (2))")


def _robust(rep: dict) -> dict | None:
    rb = rep.get("robust")
    if rb is None:
        return None
    bad = [v for v in rb["vertices"] if v["stable"] is False]
    unv = [v for v in rb["vertices"] if v["stable"] is None]
    grid = rb["grid"]
    cond = (f"at the {rep['conditions']['hold']}; {rep['conditions']['gains']}; the sampled "
            f"grid only: inertia estimate × {grid['inertia_scales']}, K_h in {grid['K_h']} "
            f"N m/rad, B_h in {grid['B_h']} N m s/rad (every vertex; not a proof for the "
            "continuum between them)")
    q = "sampled robust grid all stable"
    if bad:
        return _v(q, "no", f"unstable at {len(bad)} of {len(rb['vertices'])} vertices: "
                  + "; ".join(f"estimate ×{v['inertia_estimate_scale']:g}, K_h = {v['K_h']:g}, "
                              f"B_h = {v['B_h']:g}: ρ = {v['spectral_radius']:.6f}" for v in bad),
                  cond)
    if unv:
        return _v(q, "not verified", f"{len(unv)} vertices had no converged equilibrium", cond)
    return _v(q, "yes", f"every one of {len(rb['vertices'])} vertices has ρ < 1 (worst "
              f"{rb['worst_spectral_radius']:.6f})", cond)


def _hand(rep: dict) -> dict | None:
    hs = rep.get("hand_stiffness")
    if hs is None:
        return None
    q = "the scenario's hand inside the stable (K_h, B_h) region at every hold"
    holds = hs["holds"]
    unv = [h["hold"] for h in holds if not h.get("converged", True)]
    out = [h["hold"] for h in holds if h.get("converged", True) and not h["nominal_stable"]]
    cond = (f"{rep['conditions']['gains']}; each hold's hand force kept, K_h and B_h the "
            "same on every joint; " + "; ".join(h["sentence"] for h in holds))
    if out:
        return _v(q, "no", "outside it at " + "; ".join(out), cond)
    if unv:
        return _v(q, "not verified", "no converged equilibrium at " + "; ".join(unv), cond)
    return _v(q, "yes", f"inside it at all {len(holds)} holds", cond)


def build_verdicts(rep: dict[str, Any]) -> dict[str, dict]:
    """The verdicts of a report, in order; ``rep`` holds the computed sections."""
    out: dict[str, dict] = {}
    cond = rep["conditions"]["loop"]
    if "linear_vs_nonlinear" in rep:
        chk = rep["linear_vs_nonlinear"]
        out["linear_model"] = _v(
            "linear model matches the nonlinear loop at the contact",
            "yes" if chk["agrees"] else "no",
            f"largest relative deviation {chk['worst_relative']:.3g} ({chk['worst_variable']}) "
            f"over {chk['ticks']} ticks from a {chk['kick_rad_s']:g} rad/s kick; tolerance "
            f"{chk['tolerance']:g}", cond)
    stable = bool(rep["stability"]["stable"])
    out["stable"] = _stability(rep, cond)
    out["lyapunov"] = _lyapunov(rep, cond)
    out["margins"] = _margins(rep, cond)
    out["port_passive"] = _port(rep, cond, stable)
    out["colgate"] = _colgate(rep, cond, stable, rep["coupling"])
    out["eq2"] = _eq2(rep, rep["conditions"]["gains"])
    for key, v in (("robust", _robust(rep)), ("hand_region", _hand(rep))):
        if v is not None:
            out[key] = v
    if "passivity_mechanism" in rep:
        pm = rep["passivity_mechanism"]
        out["mechanism"] = _v(
            "the harvest leaves eq (2) met (the mechanism's guarantee needs it)",
            "yes" if pm["harvest_keeps_eq2"] else "no", pm["sentence"],
            rep["conditions"]["gains"] + "; the guarantee is the energy ledger's, checked "
            "from a run's log, not this linearisation's")
    return out


def verdict_sentences(verdicts: dict[str, dict], loop_conditions: str | None = None
                      ) -> list[str]:
    """One line per verdict: the question, the status in capitals when it is a yes/no and
    the evidence; then its conditions, or only what it adds to ``loop_conditions`` (which
    the caller prints once)."""
    lines = []
    for v in verdicts.values():
        st = v["status"].upper() if v["status"] in ("yes", "no") else v["status"]
        c = v["conditions"]
        if loop_conditions and c.startswith(loop_conditions):
            c = c[len(loop_conditions):].lstrip("; ")
        lines.append(f"{v['question']}: {st} — {v['because']}" + (f" [{c}]" if c else ""))
    return lines


def consistency(rep: dict[str, Any]) -> list[str]:
    """Every implication between the report's verdicts and numbers that fails (a list of
    sentences; empty when the report is consistent):

    * the loop unstable ⇒ margins and Lyapunov not applicable;
    * port passive ⇒ port system stable and loop stable; a port index that is not finite, or
      whose sign disagrees with the status, fails;
    * Colgate yes for the standard coupling ⇒ the loop stable; Colgate's status = the Z-width
      chart's coupling marks; the loop Z-width at the scenario's own wall = the stability
      verdict;
    * for the standard coupling, the port index (N → ∞) and Colgate's extra damping agree in
      sign when both are verified and away from 0;
    * the scenario's hand inside the stable region at the analysed hold ⇔ loop stable;
    * every verdict names its conditions; no status outside :data:`STATUSES`.
    """
    v = rep["verdicts"]
    bad: list[str] = []
    stable = v["stable"]["status"] == "yes"
    for k, d in v.items():
        if d["status"] not in STATUSES:
            bad.append(f"{k}: status {d['status']!r}")
        if not d["conditions"]:
            bad.append(f"{k}: no conditions")
    if not stable:
        for k in ("margins", "lyapunov"):
            if v[k]["status"] != "not applicable":
                bad.append(f"unstable loop, yet {k} is {v[k]['status']}")
    if v["port_passive"]["status"] == "yes":
        if not rep["port_system"]["stable"]:
            bad.append("port passive, yet the port system is unstable")
        if not stable:
            bad.append("port passive with a passive hand, yet the loop is unstable")
    pp = rep.get("port_passivity", {})
    if v["port_passive"]["status"] in ("yes", "no") and "index" in pp:
        idx = pp["index"]
        if not np.isfinite(idx) or (idx <= 0.0) != (v["port_passive"]["status"] == "yes"):
            bad.append(f"port index {idx} disagrees with status {v['port_passive']['status']}")
    if rep["coupling"] == "vc" and v["colgate"]["status"] == "yes" and not stable:
        bad.append("VC passes Colgate with a passive hand, yet the loop is unstable")
    zw = rep.get("zwidth", {})
    for m in zw.get("marks", []):
        if m["kind"] == "coupling" and m["status"] != v["colgate"]["status"]:
            bad.append(f"Z-width coupling mark {m['label']} is {m['status']}, Colgate is "
                       f"{v['colgate']['status']}")
        if m["kind"] == "wall (this scenario's)" and m.get("stable") is not None:
            if m["stable"] != stable:
                bad.append(f"Z-width: the scenario's wall is {'stable' if m['stable'] else 'unstable'} "
                           f"on the loop map, but the loop is {'stable' if stable else 'unstable'}")
    c = rep.get("colgate", {})
    if (rep["coupling"] == "vc" and v["colgate"]["status"] in ("yes", "no")
            and v["port_passive"]["status"] in ("yes", "no") and "extra_damping_needed" in c):
        a, b = float(pp["index"]), float(c["extra_damping_needed"])
        if abs(a) > 1e-4 and abs(b) > 1e-4 and (a > 0) != (b > 0):
            bad.append(f"VC: the port index {a:.4g} and Colgate's extra damping {b:.4g} "
                       "disagree in sign")
    hs = rep.get("hand_stiffness")
    if hs:
        for h in hs["holds"]:
            if h.get("analysed") and h.get("converged", True) and h["nominal_stable"] != stable:
                bad.append(f"{h['hold']}: the scenario's hand is "
                           f"{'inside' if h['nominal_stable'] else 'outside'} the stable region, "
                           f"but the loop is {'stable' if stable else 'unstable'}")
    return bad
