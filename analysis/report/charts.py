"""The report's figures: Altair charts rendered offline to inline SVG (``vl_convert``)."""

from __future__ import annotations

import altair as alt
import numpy as np
import vl_convert

__all__ = ["svg", "line_chart", "eig_chart", "loop_charts", "zwidth_chart", "map_chart"]

#: one palette for the verdict colours on every chart
GREEN, ORANGE, GREY, YELLOW = "#bfe3d5", "#f4c7b8", "#dddddd", "#f3e3a0"
STATUS_COLOUR = {"yes": "#009E73", "no": "#D55E00", "not applicable": "#777777",
                 "not verified": "#777777"}


def svg(chart) -> str:
    return vl_convert.vegalite_to_svg(chart.to_dict())


def line_chart(rows, x, y, color, title, *, xlog=False, ylog=False, rules=None,
               x_title=None, y_title=None) -> str:
    base = alt.Chart(alt.Data(values=rows)).mark_line().encode(
        x=alt.X(f"{x}:Q", scale=alt.Scale(type="log" if xlog else "linear"),
                title=x_title or x),
        y=alt.Y(f"{y}:Q", scale=alt.Scale(type="log" if ylog else "linear", zero=False),
                title=y_title or y),
        color=alt.Color(f"{color}:N", title=None),
    )
    layers = [base]
    if rules:
        layers.append(alt.Chart(alt.Data(values=rules)).mark_rule(strokeDash=[6, 3]).encode(
            y="value:Q", color="label:N"))
    return svg(alt.layer(*layers).properties(width=460, height=260, title=title))


def eig_chart(eigs, title) -> str:
    """The z-plane zoomed on the eigenvalues (with the unit circle's arc through the view)."""
    z = np.asarray(eigs, complex)
    re, im = z.real, z.imag
    pad = 0.1 * max(re.max() - re.min(), im.max() - im.min(), 1e-3)
    x0, x1 = float(re.min() - pad), float(min(re.max() + pad, 1.05))
    y0, y1 = float(im.min() - pad), float(im.max() + pad)
    x1 = max(x1, 1.0 + pad / 4)
    th = np.linspace(0, 2 * np.pi, 20001)
    circle = [{"re": float(np.cos(t)), "im": float(np.sin(t)), "k": i}
              for i, t in enumerate(th) if x0 <= np.cos(t) <= x1 and y0 <= np.sin(t) <= y1]
    pts = [{"re": float(v.real), "im": float(v.imag), "modulus": float(abs(v))} for v in z]
    xs = alt.Scale(domain=[x0, x1], zero=False, nice=False)
    ys = alt.Scale(domain=[y0, y1], zero=False, nice=False)
    c = alt.Chart(alt.Data(values=circle)).mark_line(color="#999", clip=True).encode(
        x=alt.X("re:Q", scale=xs, title="Re z"), y=alt.Y("im:Q", scale=ys, title="Im z"),
        order="k:Q")
    p = alt.Chart(alt.Data(values=pts)).mark_point(color="#D55E00", shape="cross", size=60,
                                                    clip=True).encode(
        x=alt.X("re:Q", scale=xs), y=alt.Y("im:Q", scale=ys), tooltip=["modulus:Q"])
    return svg(alt.layer(c, p).properties(width=420, height=320, title=title))


def loop_charts(Ls, T, margins=None, n: int = 400) -> tuple[str, str]:
    """Bode (magnitude in dB, phase in degrees) and Nyquist charts of the broken loops, the
    gain and phase crossovers of each (``margins``: per loop ``omega_gc``, ``omega_pc``)
    and the Nyquist frequency π/T marked."""
    from analysis.lti.lmi import ss_freqresp

    om = np.logspace(np.log10(0.1), np.log10(np.pi / T), n)  # rad/s
    bode, nyq = [], []
    for name, L in Ls:
        A, B, C, D = (np.asarray(m, float) for m in (L.A, L.B, L.C, L.D))
        h = ss_freqresp(A, B, C, D, np.exp(1j * om * T))[:, 0, 0]
        ph = np.rad2deg(np.unwrap(np.angle(h)))
        for w, v, p in zip(om, h, ph):
            if np.isfinite(v) and abs(v) > 0:
                bode.append({"omega": float(w), "dB": float(20 * np.log10(abs(v))),
                             "phase": float(p), "loop": name})
                if abs(v) < 20:
                    nyq.append({"re": float(v.real), "im": float(v.imag), "loop": name,
                                "k": len(nyq)})
    marks = [{"omega": float(np.pi / T), "what": f"Nyquist π/T = {np.pi / T:.4g} rad/s"}]
    for (name, _), m in zip(Ls, margins or []):
        for key, what in (("omega_gc", "gain crossover"), ("omega_pc", "phase crossover")):
            w = m.get(key)
            if w is not None and np.isfinite(w) and 0 < w <= np.pi / T:
                marks.append({"omega": float(w), "what": f"{name}: {what} {w:.4g} rad/s"})
    xscale = alt.Scale(type="log", domain=[0.1, float(np.pi / T)], nice=False)
    base = alt.Chart(alt.Data(values=bode)).encode(
        x=alt.X("omega:Q", scale=xscale, title="ω (rad/s)"),
        color=alt.Color("loop:N", title="loop broken at"))
    rules = alt.Chart(alt.Data(values=marks)).mark_rule(strokeDash=[2, 2]).encode(
        x=alt.X("omega:Q", scale=xscale),
        strokeDash=alt.StrokeDash("what:N", title="marked"), color=alt.value("#444"))
    mag = base.mark_line().encode(y=alt.Y("dB:Q", title="|L| (dB)"))
    zero = alt.Chart(alt.Data(values=[{"y": 0.0}])).mark_rule(color="#999").encode(y="y:Q")
    phs = base.mark_line().encode(y=alt.Y("phase:Q", title="∠L (deg)"))
    m180 = alt.Chart(alt.Data(values=[{"y": -180.0}])).mark_rule(color="#999").encode(y="y:Q")
    b = alt.vconcat(alt.layer(mag, zero, rules).properties(width=460, height=180),
                    alt.layer(phs, m180, rules).properties(width=460, height=160)).properties(
        title="Bode diagram of each broken loop (crossovers and π/T marked)")
    th = np.linspace(0, 2 * np.pi, 361)
    circ = [{"re": float(np.cos(t)) - 1.0, "im": float(np.sin(t)), "k": i}
            for i, t in enumerate(th)]
    cp = alt.Chart(alt.Data(values=circ)).mark_line(color="#bbb").encode(
        x="re:Q", y="im:Q", order="k:Q")
    crit = alt.Chart(alt.Data(values=[{"re": -1.0, "im": 0.0}])).mark_point(
        color="black", shape="cross", size=120).encode(x="re:Q", y="im:Q")
    lines = alt.Chart(alt.Data(values=nyq)).mark_line().encode(
        x=alt.X("re:Q", title="Re L"), y=alt.Y("im:Q", title="Im L"),
        color=alt.Color("loop:N", title="loop broken at"), order="k:Q")
    ny = alt.layer(cp, lines, crit).properties(
        width=420, height=320,
        title="Nyquist diagram (|L| < 20 shown; the grey circle is |1 + L| = 1 about −1)")
    return svg(b), svg(ny)


def _edges(v, log=True):
    v = np.asarray(v, float)
    if v.size == 1:
        return np.array([v[0] / 1.5, v[0] * 1.5]) if log else np.array([v[0] - 0.5, v[0] + 0.5])
    mid = np.sqrt(v[1:] * v[:-1]) if log else 0.5 * (v[1:] + v[:-1])
    first = v[0] ** 2 / mid[0] if log else 2 * v[0] - mid[0]
    last = v[-1] ** 2 / mid[-1] if log else 2 * v[-1] - mid[-1]
    return np.concatenate([[first], mid, [last]])


ZW_DOMAIN = ["stable and passive", "stable, not passive", "passive (Colgate), loop unstable",
             "unstable"]
ZW_RANGE = [GREEN, YELLOW, GREY, ORANGE]


def zwidth_chart(zw: dict, T: float, b_d, marks: list[dict], title: str) -> str:
    """The loop's Z-width: each wall ``(K, B)`` of the grid coloured by what the loop does
    with it (:mod:`analysis.sampled_loop.loop_zwidth`); the textbook boundary ``K = 2(b − B)/T`` of each
    joint's damping drawn as a labelled reference line; ``marks`` (``K``, ``B``, ``label``,
    ``status``: the report's verdict for that point) as points coloured by their status."""
    K, B = zw["K"], zw["B"]
    ke, be = _edges(K), _edges(B)
    rows = [{"K": float(ke[i]), "K2": float(ke[i + 1]), "B": float(be[j]), "B2": float(be[j + 1]),
             "region": zw["regions"][i][j]} for i in range(len(K)) for j in range(len(B))]
    xs = alt.Scale(type="log", domain=[float(be[0]), float(be[-1])], nice=False)
    ys = alt.Scale(type="log", domain=[float(ke[0]), float(ke[-1])], nice=False)
    heat = alt.Chart(alt.Data(values=rows)).mark_rect(opacity=0.85).encode(
        x=alt.X("B:Q", title="wall damping B (N m s/rad)", scale=xs), x2="B2:Q",
        y=alt.Y("K:Q", title="wall stiffness K (N m/rad)", scale=ys), y2="K2:Q",
        color=alt.Color("region:N", title="rendered through the loop",
                        scale=alt.Scale(domain=ZW_DOMAIN, range=ZW_RANGE)))
    ref = []
    for j, b in enumerate(b_d):
        bb = np.geomspace(be[0], b * (1 - 1e-6), 120) if b > be[0] else []
        ref += [{"B": float(x), "K": float(2.0 * (b - x) / T), "k": i,
                 "line": f"textbook, b_d[{j}] = {b:g}"}
                for i, x in enumerate(bb) if ke[0] <= 2.0 * (b - x) / T <= ke[-1]]
    layers = [heat]
    if ref:
        layers.append(alt.Chart(alt.Data(values=ref)).mark_line(color="black").encode(
            x=alt.X("B:Q", scale=xs), y=alt.Y("K:Q", scale=ys), order="k:Q",
            strokeDash=alt.StrokeDash("line:N", title="reference: K = 2(b_d − B)/T",
                                      legend=alt.Legend(labelLimit=300))))
    pts = [m for m in marks if m["K"] > 0 and m["B"] > 0]
    if pts:
        p = alt.Chart(alt.Data(values=pts))
        layers.append(p.mark_point(size=110, filled=True, stroke="black", strokeWidth=1).encode(
            x=alt.X("B:Q", scale=xs), y=alt.Y("K:Q", scale=ys),
            fill=alt.Fill("status:N", title=["mark colour: coupling = Colgate verdict,",
                                             "wall = loop stable"],
                          legend=alt.Legend(titleLimit=320),
                          scale=alt.Scale(domain=list(STATUS_COLOUR),
                                          range=list(STATUS_COLOUR.values()))),
            shape=alt.Shape("kind:N", title="mark")))
        mid = float(np.sqrt(be[0] * be[-1]))
        for k, p_ in enumerate(pts):  # labels alternate above and below, inward of the mark
            p_["dy"] = -10 if k % 2 == 0 else 14
            p_["side"] = "right" if p_["B"] > mid else "left"
        for dy in (-10, 14):
            for side, dx in (("left", 9), ("right", -9)):
                sub = [p_ for p_ in pts if p_["dy"] == dy and p_["side"] == side]
                if sub:
                    layers.append(alt.Chart(alt.Data(values=sub)).mark_text(
                        align=side, dx=dx, dy=dy, fontSize=11).encode(
                        x=alt.X("B:Q", scale=xs), y=alt.Y("K:Q", scale=ys), text="label:N"))
    return svg(alt.layer(*layers).resolve_scale(color="independent").properties(
        width=440, height=330, title=title))


def map_chart(m: dict) -> str:
    """Stable / unstable cells of the (K_h, B_h) grid, log axes (cells between geometric
    midpoints of the grid points), the scenario's hand marked."""
    ke, be = _edges(m["K"]), _edges(m["B"])
    rho = np.asarray(m["rho"], float)
    rows = [{"K": float(ke[i]), "K2": float(ke[i + 1]), "B": float(be[j]), "B2": float(be[j + 1]),
             "stable": "stable" if rho[i, j] < 1.0 else "unstable"}
            for i in range(len(m["K"])) for j in range(len(m["B"]))]
    xs = alt.Scale(type="log", domain=[float(ke[0]), float(ke[-1])], nice=False)
    ys = alt.Scale(type="log", domain=[float(be[0]), float(be[-1])], nice=False)
    c = alt.Chart(alt.Data(values=rows)).mark_rect().encode(
        x=alt.X("K:Q", title="hand stiffness K_h (N m/rad)", scale=xs), x2="K2:Q",
        y=alt.Y("B:Q", title="hand damping B_h (N m s/rad)", scale=ys), y2="B2:Q",
        color=alt.Color("stable:N", title=None, scale=alt.Scale(domain=["stable", "unstable"],
                                                                range=[GREEN, ORANGE])))
    layers = [c]
    nom = m.get("nominal")
    if nom and nom["K"] > 0 and nom["B"] > 0:
        pt = alt.Chart(alt.Data(values=[{**nom, "label": "the scenario's hand"}]))
        layers.append(pt.mark_point(shape="diamond", size=140, filled=True, color="black").encode(
            x=alt.X("K:Q", scale=xs), y=alt.Y("B:Q", scale=ys)))
        layers.append(pt.mark_text(align="left", dx=9, dy=-9, fontSize=11).encode(
            x=alt.X("K:Q", scale=xs), y=alt.Y("B:Q", scale=ys), text="label:N"))
    bstar = [b for b in m.get("b_star", []) if be[0] <= b <= be[-1]]
    if bstar:
        layers.append(alt.Chart(alt.Data(values=[{"B": b, "what": f"b* = {b:.4g}"}
                                                 for b in bstar])).mark_rule(
            strokeDash=[5, 3], color="black").encode(y=alt.Y("B:Q", scale=ys)))
    return svg(alt.layer(*layers).properties(
        width=420, height=240, title=f"Stability map, {m['hold']}"))
