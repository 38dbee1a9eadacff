"""``report.html`` from the report's data: a Jinja2 template (autoescaped), every number
formatted here, so nothing unformatted (``None``, ``nan``, a raw repr) reaches the page."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from vtc_drake.output.pages import render

__all__ = ["fmt", "render_report", "render_not_verified", "render_template"]



def render_template(name: str, **ctx) -> str:
    """One of ``templates/`` rendered (autoescaped, an undefined name an error)."""
    return render(Path(__file__).parent / "templates", name, **ctx)


def fmt(v, p: int = 4, none: str = "not defined") -> str:
    """A value as the page shows it: numbers to ``p`` significant digits, ±∞ as ∞, a missing
    or undefined number as ``none`` (the row says why), lists joined."""
    if v is None:
        return none
    if isinstance(v, str) and v in ("inf", "-inf", "nan"):  # report.json's non-finite values
        v = float(v)
    if isinstance(v, (bool, np.bool_)):
        return "yes" if v else "no"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        x = float(v)
        if np.isnan(x):
            return none
        if np.isinf(x):
            return "∞" if x > 0 else "−∞"
        return f"{x:.{p}g}"
    if isinstance(v, (list, tuple, np.ndarray)):
        return "[" + ", ".join(fmt(x, p, none) for x in v) + "]"
    return str(v)


def _fin(x) -> bool:
    """Whether ``x`` is a finite number (report.json stores ±∞ and NaN as strings)."""
    try:
        return x is not None and bool(np.isfinite(float(x)))
    except (TypeError, ValueError):
        return False


def _badge(status: str) -> tuple[str, str]:
    return {"yes": ("yes", "YES"), "no": ("no", "NO")}.get(status, ("na", status))


def _margin_rows(st: dict, T: float) -> list[list[str]]:
    from html import escape

    def flag(bad):
        return " <span class='bad'>below threshold</span>" if bad else ""

    rows = []
    for m in st["margins"]:
        lp, dk, b = m["loop"], m["disk"], m["below_threshold"]
        if "error" in lp:
            rows.append([str(m["joint"]), escape(f"not computed: {lp['error']}"), "", "", ""])
            continue
        gm, pm, dm = lp.get("gain_margin_db"), lp.get("phase_margin_deg"), lp.get("delay_margin_s")
        gm_s = ("none (no phase crossover)" if not _fin(gm) else
                f"{fmt(gm)} dB at {fmt(lp.get('omega_pc'))} rad/s")
        pm_s = ("none (no gain crossover)" if not _fin(pm) else
                f"{fmt(pm)}° at {fmt(lp.get('omega_gc'))} rad/s")
        dm_s = ("none (no gain crossover)" if not _fin(dm) else
                f"{fmt(dm)} s = {fmt(float(dm) / T)} periods")
        how = [f"{name} {fmt(dk.get(key))}" for key, name in
               (("alpha_exact", "SLICOT H∞"), ("alpha_lmi", "LMI"), ("alpha_sweep", "sweep"))
               if _fin(dk.get(key))]
        ds = ("not computed: " + escape(str(dk["error"])) if "error" in dk else
              f"{fmt(dk.get('alpha'))}" + (f" ({', '.join(how)})" if how else ""))
        rows.append([str(m["joint"]), gm_s + flag(b["gain_margin_db"]),
                     pm_s + flag(b["phase_margin_deg"]), dm_s + flag(b["delay_margin_periods"]),
                     ds + flag(b["disk_alpha"])])
    ml = st.get("multiloop_disk", {})
    if "alpha" in ml:
        lower = "" if ml["exact"] else f" (a guaranteed lower bound; at most {fmt(ml['alpha_upper'])})"
        rows.append(["all at once", "multi-loop disk margin: gains "
                     f"{fmt(ml['gain_range'][0])}–{fmt(ml['gain_range'][1])}", "phases ±"
                     f"{fmt(ml['phase_margin_deg'])}° on every joint simultaneously",
                     f"worst at {fmt(ml['omega_worst'])} rad/s",
                     fmt(ml["alpha"]) + lower + flag(ml["alpha"] < 0.5)])
    return rows


def _modes(eigs, T, k: int = 10) -> list[list[str]]:
    z = np.array([complex(a, b) for a, b in eigs])
    z = z[np.abs(z) > 1e-12]
    z = z[np.argsort(-np.abs(z))]
    rows, seen = [], []
    for v in z:
        if v.imag < -1e-12 or any(abs(v - w) < 1e-12 for w in seen):
            continue  # one of each conjugate pair
        seen.append(v)
        sv = np.log(v) / T
        wn = abs(sv)
        zeta = -sv.real / wn if wn > 0 else None
        tc = -1.0 / sv.real if sv.real else float("inf")
        rows.append([f"{abs(v):.6f}", fmt(abs(sv.imag)), fmt(zeta, 3, "not defined (z = 1)"),
                     fmt(tc, 3) + (" (growing)" if tc < 0 else "")])
        if len(rows) >= k:
            break
    return rows


def _colgate_rows(rep: dict, v: dict) -> list[tuple[str, str]]:
    c = rep.get("colgate", {})
    if "b_min" not in c:
        return [("verdict", f"{v['status']}: {v['because']}")]
    return [("b_min (N m s/rad)", fmt(c["b_min"])), ("frequency sweep (N m s/rad)", fmt(c["b_sweep"])),
            ("worst frequency (rad/s)", fmt(c["omega_worst"])),
            ("certificate", f"{'verified' if c['verified'] else 'not verified'}: {c['certificate']}"),
            ("extra device damping needed beyond b_d, one scalar added to every joint "
             "(N m s/rad; ≤ 0: enough)", fmt(c["extra_damping_needed"])),
            ("human-force estimate", "frozen (the observer cut out)" if c["observer_frozen"]
             else "not used by this coupling"),
            ("verdict", f"{v['status']}: {v['because']}")]


def _port(rep: dict, v: dict) -> dict:
    pp = rep.get("port_passivity", {})
    if "lifted" not in pp:
        return {"sentence": f"{v['status']}: {v['because']}.", "rows": [], "kyp": ""}
    rows = [[str(p["N"]), f"{fmt(p['index'])} N m s/rad",
             "DC (z → 1 limit)" if p["omega_worst"] == 0 else f"{fmt(p['omega_worst'])} rad/s",
             f"{fmt(p['dc_limit'].get('value'))} N m s/rad"] for p in pp["lifted"]]
    lm = pp["lmi_N2"]
    if lm["status"] == "skipped":
        kyp = f"KYP certificate at N = 2: none sought: {lm['reason']}."
    elif lm["verified"]:
        kyp = (f"KYP certificate at N = 2: a storage function verified on the KYP inequality "
               f"({lm['method']}) bounds the index by {fmt(lm['index'])} N m s/rad; the sweep "
               f"at N = 2 gives {fmt(lm['index_sweep'])}.")
    else:
        kyp = (f"KYP certificate at N = 2: none: the solver returned '{lm['status']}'; the "
               f"sweep's {fmt(lm['index_sweep'])} N m s/rad is not backed by a certificate.")
    return {"sentence": f"{v['status']}: {v['because']}. Converged in N: "
                        f"{'yes' if pp['converged'] else 'no'}. The sweep runs down to θ = ωT = "
                        "1e-6 and the DC (z → 1) limit is computed analytically.",
            "rows": rows, "kyp": kyp}


def _zwidth(rep: dict, figs: dict) -> dict:
    zw = rep.get("zwidth", {})
    if "not_drawn" in zw:
        return {"chart": "", "text": f"Not drawn: {zw['not_drawn']}."}
    counts: dict[str, int] = {}
    for row in zw["regions"]:
        for r in row:
            counts[r] = counts.get(r, 0) + 1
    n = sum(counts.values())
    K, B = zw["K"], zw["B"]
    summary = (f"On the grid (K {fmt(K[0], 3)}–{fmt(K[-1], 3)} N m/rad × B {fmt(B[0], 3)}–"
               f"{fmt(B[-1], 3)} N m s/rad, {len(K)} × {len(B)} walls): "
               + ", ".join(f"{c} of {n} {r}" for r, c in counts.items()) + ". "
               + ("Every wall on it is rendered alike: through this coupling the wall's "
                  "impedance is not what limits the loop (the coupling is, in series with "
                  "it). " if len(counts) == 1 else ""))
    return {"chart": figs.get("zwidth", ""), "text": summary + (
        "Each cell is a wall (K, B) rendered through this coupling on this device, at the "
        f"analysed hold: {zw['note']}. The black lines are the {zw['reference']}; the loop's "
        "own region is what the colours show. The coupling's gains (one mark per joint) are "
        "coloured by the report's Colgate verdict, the scenario's wall by its own cell. "
        "docs/analysis.md explains how to read it.")}


def _hands(rep: dict, figs: dict) -> dict | None:
    hs = rep.get("hand_stiffness")
    if not hs:
        return None
    rows = [[h["hold"], h["sentence"], "; ".join(
        f"K = {c['K']:.4g} becomes {c['becomes']} ({c['frequency_rad_s']:.3g} rad/s)"
        for c in h.get("crossings", [])) or "none in the range"] for h in hs["holds"]]
    regions = []
    for h in hs["holds"]:
        r = h.get("region")
        if r:
            top = float(r["K_range"][1])
            regions.append({"hold": h["hold"], "sentence": r["sentence"], "slices": [
                (fmt(sl["B"]), " and ".join(f"({a:.4g}, {b:.4g}{']' if b == top else ')'}"
                                            for a, b in sl["stable"]) or "none")
                for sl in r["slices"]]})
    return {"note": hs["parametrisation"] + f"; K_h searched over {fmt(list(hs['K_range']))} "
                    "N m/rad.", "rows": rows, "regions": regions,
            "maps": [figs[k] for k in sorted(figs) if k.startswith("map")]}


def _extra(c: str, loop: str) -> str:
    """A verdict's conditions as the table shows them: what it adds to the loop's."""
    if c == loop:
        return "the loop's conditions (above)"
    if c.startswith(loop):
        return "the loop's conditions (above); " + c[len(loop):].lstrip("; ")
    return c


def _budget(rep: dict, figs: dict) -> dict | None:
    b = rep.get("stiffness_budget")
    if b is None:
        return None
    if "rows" not in b:
        return {"sentence": b["not_computed"], "rows": [], "note": "", "closed": [],
                "fig": None, "truth": []}
    rows = []
    for r in b["rows"]:
        cert = r.get("certificate")
        rows.append([r["gain"], r["criterion"], r["route"],
                     " and ".join(f"[{a:.4g}, {c:.4g}]" for a, c in r["intervals"]) or "none",
                     fmt(r["largest"], none="none in range" if r["nominal_holds"] else "—"),
                     fmt(r["per_joint"], none="—"),
                     "—" if cert is None else
                     f"{'verified' if cert['verified'] else 'NOT verified'} at x{cert['scale']:.4g}"
                     f" (index {cert.get('index', float('nan')):.3g})",
                     str(r["evaluations"])])
    truth = [[f"{r['gain']} x{t['at']:g} of the limit", t["loop"], fmt(t["rate"]),
              fmt(t["amplitude"]), fmt(t["frequency"]), fmt(t["diverged"])]
             for r in b["rows"] for t in r.get("ground_truth", [])]
    return {"sentence": b["sentence"], "rows": rows, "note": b["parametrisation"],
            "closed": b.get("closed_forms", []), "fig": figs.get("stiffness_budget"),
            "truth": truth}


def render_report(rep: dict, figs: dict, *, title: str) -> str:
    T = rep["period_s"]
    V = rep["verdicts"]
    st = rep["stability"]
    eqd = rep["equilibrium"]
    mech = None
    if "passivity_mechanism" in rep:
        pm = rep["passivity_mechanism"]
        mech = {"sentence": pm["sentence"], "rows": [
            ("mechanism", pm["mechanism"]),
            *[(f"  {k}", fmt(x)) for k, x in pm["settings"].items()],
            ("the linear analysis below is of", pm["linear_analysis_of"]),
            ("the guarantee", pm["guarantee"]),
            ("eq (2) with (1 − harvest) b_v: device margin (N m s/rad)",
             fmt(pm["eq2_with_harvest"]["device_margin"])),
            ("eq (2) with (1 − harvest) b_v: proxy margin (N m s/rad)",
             fmt(pm["eq2_with_harvest"]["proxy_margin"])),
            ("the harvest leaves eq (2) met", fmt(pm["harvest_keeps_eq2"]))]}
    cons = rep["consistency"]
    ctx = {
        "title": title, "inputs": rep["inputs"], "provenance": rep.get("provenance_page"),
        "verdicts": [{**v, "css": _badge(v["status"])[0], "status_text": _badge(v["status"])[1],
                      "conditions": _extra(v["conditions"], rep["conditions"]["loop"])}
                     for v in V.values()],
        "loop_conditions": rep["conditions"]["loop"],
        "consistency": ("Every implication between these verdicts was checked (stability "
                        "first; passivity and margins only where they certify something; the "
                        "passivity theorem; Colgate against the Z-width marks): none fails."
                        if not cons else "INCONSISTENT (a defect: please report it): "
                        + "; ".join(cons)),
        "mechanism": mech,
        "equilibrium": [("hold", rep["hold"]["label"]),
                        ("hand set-point (rad)", fmt(rep["hold"]["hand_setpoint"])),
                        ("q device (rad)", fmt(eqd["q_device"], 6)),
                        ("q proxy (rad)", fmt(eqd["q_proxy"], 6)),
                        ("coordination error (rad)", fmt(eqd["error"])),
                        ("contact torque on the proxy, joint space (N m)", fmt(eqd["wall_force"])),
                        ("residual max|ẋ_c|", fmt(eqd["residual_continuous"], 3)),
                        ("residual max|x_d⁺−x_d|", fmt(eqd["residual_discrete"], 3)),
                        ("converged", fmt(eqd["converged"]))]
        + ([("linear model vs. the nonlinear loop (a 1e-3 rad/s kick, "
             f"{rep['linear_vs_nonlinear']['ticks']} ticks): largest relative deviation",
             fmt(rep["linear_vs_nonlinear"]["worst_relative"]))]
           if "linear_vs_nonlinear" in rep else []),
        "contacts": [{"label": c["label"], "depth": f"{fmt(c['depth'])} "
                      + ("rad" if c["kind"] == "wall" else "m"),
                      "force": f"{fmt(c['force'])} " + ("N m" if c["kind"] == "wall" else "N")}
                     for c in rep["hold"]["contacts"]],
        "stability": [("spectral radius", f"{st['spectral_radius']:.6f}"),
                      ("critical mode frequency (rad/s)", fmt(st["critical"]["frequency_rad_s"])),
                      ("critical mode rate (1/s; < 0 decays)", fmt(st["critical"]["rate_per_s"])),
                      ("model order", str(st["order"])),
                      ("Lyapunov certificate", f"{V['lyapunov']['status']}: "
                                               f"{V['lyapunov']['because']}")],
        "margins_note": st["margins_note"], "margins": _margin_rows(st, T),
        "modes": _modes(st["eigenvalues"], T),
        "eq2": [("device side b_d − (2 B_vc + K_vc T), per joint (N m s/rad)",
                 fmt(rep["eq2"]["device_margin"])),
                ("proxy side b_v − K_vc T/2, per joint (N m s/rad)", fmt(rep["eq2"]["proxy_margin"])),
                ("holds at the constant rate", fmt(rep["eq2"]["holds"])),
                ("holds for every period in [T(1−j), T(1+j)] up to j (Lee's condition)",
                 fmt(rep["eq2"]["max_rate_jitter"]))],
        "colgate": _colgate_rows(rep, V["colgate"]),
        "port": _port(rep, V["port_passive"]),
        "zwidth": _zwidth(rep, figs),
        "robust": None if "robust" not in rep else {
            "note": rep["robust"]["note"] + ". A spectral radius above 1 at a vertex means the "
                    "loop is unstable with that device estimate and hand impedance.",
            "rows": [[fmt(v["inertia_estimate_scale"]), fmt(v["K_h"]), fmt(v["B_h"]),
                      fmt(v["spectral_radius"], 8), fmt(v["stable"], none="not verified"),
                      fmt(v["equilibrium_converged"])] for v in rep["robust"]["vertices"]]},
        "hands": _hands(rep, figs),
        "headline": rep.get("headline"),
        "budget": _budget(rep, figs),
        "model_text": rep["loop_model"]["text"],
        "times": [(k, f"{v:.3g}") for k, v in rep["times_s"].items()],
        "figs": figs,
    }
    return render_template("report.html.j2", **ctx)


def render_not_verified(error: str) -> str:
    from html import escape

    return ("<!doctype html><html><head><meta charset='utf-8'><title>Analysis: not verified"
            f"</title></head><body><h1>Not verified</h1><p>{escape(error)}</p></body></html>")
