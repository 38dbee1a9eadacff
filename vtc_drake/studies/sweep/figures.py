"""A sweep's figures and page: maps over two swept fields, lines over one, histograms of a
Monte Carlo study's metrics, and ``index.html``.

* **Maps** (two numeric grid axes): the simulated runs' verdict (``stable``) and each metric,
  one panel per value of the other axes (a coupling, say). Each axis is the grid's values and
  nothing else: a cell per value, labelled with it (no value outside the grid on an axis).
  Where the linear analysis ran (the ``linear`` metric), its verdict's boundary is drawn
  between the cells where
  ``spectral radius < 1`` changes, so the nonlinear map and the linear prediction are read in
  one picture, and the page counts the cases where they agree. The boundary is at the grid's
  resolution: it lies somewhere inside the pair of cells it separates, no finer.
* **Lines** (one numeric axis): each metric against it (with draws, its mean over the draws at
  each value; a verdict, the fraction of the draws), the axis spanning the grid, ticked at
  its values.
* **Histograms** (random draws): each metric's distribution over the draws, a colour per
  value of a non-numeric grid axis; a verdict (a boolean column: ``stable``, ``bounded``,
  ``linear_stable``, ...) is a bar chart of how many draws it is true, false or empty for.

``index.html`` is rendered from ``templates/index.html.j2`` (Jinja2, autoescaped): the sweep's
definition and counts, its metrics' docs, the failed cases and the figures.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from vtc_drake.output.pages import render

from .metrics import GROWTH_TOLERANCE

__all__ = ["write_figures", "write_index", "index_rows", "agreement", "is_bool_column", "UNITS",
           "TITLES", "BOOL_LABELS"]

#: axis titles' units by a field's last name
UNITS = {
    "stiffness": "N m/rad", "damping": "N m s/rad", "K_vc": "N m/rad", "B_vc": "N m s/rad",
    "b_v": "N m s/rad", "eta": "-", "masses": "kg", "inertias": "kg m²", "lengths": "m",
    "period": "s", "position": "rad", "c": "-", "torque_limit": "N m", "pulse_gain": "-",
    "pulse_duration": "s", "max_damping": "N m s/rad", "inertia_estimate_scale": "-",
    "frequency": "Hz", "amplitude": "rad", "q0": "rad", "coms": "m",
}
#: metric columns' titles
TITLES = {
    "stable": "simulated: stable", "growth_rate": "growth rate [1/s]",
    "max_error": "largest coordination error [rad]",
    "hold_error": "coordination error in the contact hold [rad]",
    "final_error": "coordination error over the run's last tenth [rad]",
    "error_per_torque": "error per contact torque [rad/(N m)]",
    "created_energy": "energy created at the hand [J]", "peak_torque": "peak motor torque [N m]",
    "saturation_time": "time in saturation [s]", "spectral_radius": "spectral radius (linear)",
    "passivity_margin": "passivity margin [N m s/rad]",
}
#: columns that are not plotted (flags shown through others, text)
_SKIP = {"bounded", "settled", "linear_stable", "passive", "analysis_note", "decay_ratio"}
#: columns not plotted over the draws (text, a ratio read with growth_rate); the flags are
#: counted there
_SKIP_DRAWS = {"analysis_note", "decay_ratio"}
#: a boolean column's labels for true, false and empty, where counted
BOOL_LABELS = {
    "stable": ("stable", "not stable", "not judged"),
    "bounded": ("bounded", "diverged", "no value"),
    "settled": ("settled", "not settled", "no value"),
    "linear_stable": ("stable", "unstable", "not verified"),
    "passive": ("passive", "not passive", "not verified"),
}
BOOL_TITLES = {"stable": "simulated verdict", "bounded": "bounded (not diverged)",
               "settled": "settled", "linear_stable": "linear verdict (spectral radius < 1)",
               "passive": "passive at the hand port (linear)"}
BOUNDARY = "linear analysis: spectral radius 1 between cells"
VERDICT_COLOURS = {"stable": "#b9dcc9", "not stable": "#f4a582",
                   "not judged": "#fee090", "failed": "#bdbdbd"}


def _axis_title(path: str) -> str:
    last = path.split(".")[-1].split("[")[0]
    unit = UNITS.get(last)
    return f"{path} [{unit}]" if unit else path


def _is_log(v: np.ndarray) -> bool:
    if len(v) < 3 or np.any(v <= 0):
        return False
    r = v[1:] / v[:-1]
    d = np.diff(v)
    return bool(np.allclose(r, r[0], rtol=1e-6) and not np.allclose(d, d[0], rtol=1e-6))


def _empty(v) -> bool:
    """None, NaN or pandas' NA (a verdict not reached, a failed case's cell)."""
    import pandas as pd

    return v is None or v is pd.NA or (isinstance(v, (float, np.floating)) and math.isnan(v))


def is_bool_column(values) -> bool:
    """Whether a column's values are booleans (and empties): a verdict, counted, not binned."""
    vals = [v for v in values if not _empty(v)]
    return bool(vals) and all(isinstance(v, (bool, np.bool_)) for v in vals)


def _is_verdict(table, col: str) -> bool:
    """A known verdict (even when every case left it empty) or a boolean column."""
    return col in BOOL_LABELS or is_bool_column(table.loc[table["status"] == "ok", col])


def _numeric(axis) -> bool:
    return len(axis.labels) >= 2 and all(isinstance(x, float) for x in axis.labels)


def _panel_label(axes, key) -> str:
    return ", ".join(f"{a.path} = {k:g}" if isinstance(k, float) else f"{a.path} = {k}"
                     for a, k in zip(axes, key))


def agreement(table) -> dict:
    """Cases with both verdicts (the simulated ``stable`` and the linear ``linear_stable``),
    and how many agree; with the disagreeing cases' numbers."""
    if "stable" not in table or "linear_stable" not in table:
        return {}
    ok = (table["status"] == "ok") & table["stable"].notna() & table["linear_stable"].notna()
    sub = table[ok]
    same = sub["stable"].astype(bool) == sub["linear_stable"].astype(bool)
    return {"cases": int(len(sub)), "agree": int(same.sum()),
            "disagree_cases": [int(c) for c in sub.loc[~same, "case"]]}


def write_figures(table, spec, out: Path, metrics) -> list[str]:
    """Write the sweep's figures into ``out/figures`` and ``out/index.html``; returns the
    figures' paths relative to ``out``."""
    from vtc_drake.output.figures import save_figure

    out = Path(out)
    cols = [c for m in metrics for c in m.columns if c in table and c not in _SKIP]
    draw_cols = [c for m in metrics for c in m.columns if c in table and c not in _SKIP_DRAWS]
    figs: list[tuple[str, str]] = []  # (relative path of the SVG, caption)
    numeric = [a for a in spec.grid if _numeric(a)]
    others = [a for a in spec.grid if a not in numeric]
    charts = []
    if len(numeric) >= 2:
        charts = _maps(table, numeric[0], numeric[1], others + numeric[2:], cols)
    elif len(numeric) == 1:
        charts = _lines(table, numeric[0], others, cols)
    if spec.random:
        charts += _histograms(table, [a for a in spec.grid if not _numeric(a)], draw_cols)
    for name, chart, caption in charts:
        paths = save_figure(chart, out / "figures" / name)
        figs.append((str(paths[0].relative_to(out)), caption))
    write_index(table, spec, out, metrics, figs)
    return [f for f, _ in figs]


def _groups(table, axes) -> list[tuple[tuple, Any]]:
    if not axes:
        return [((), table)]
    keys = [a.path for a in axes]
    out = []
    for key, sub in table.groupby(keys, sort=False):
        out.append((key if isinstance(key, tuple) else (key,), sub))
    order = {tuple(k): i for i, k in enumerate(_product_labels(axes))}
    return sorted(out, key=lambda kv: order.get(tuple(kv[0]), 1e9))


def _product_labels(axes):
    import itertools

    return list(itertools.product(*[a.labels for a in axes]))


def _cell_values(sub, xa, ya, col):
    """Per (y, x) cell: the list of the column's values over the cell's rows (draws)."""
    xs, ys = np.array(xa.labels, float), np.array(ya.labels, float)
    xi = {v: j for j, v in enumerate(xs)}
    yi = {v: i for i, v in enumerate(ys)}
    cells = [[[] for _ in xs] for _ in ys]
    for xv, yv, z, st in zip(sub[xa.path], sub[ya.path], sub[col], sub["status"]):
        cells[yi[float(yv)]][xi[float(xv)]].append((z, st))
    return xs, ys, cells


def _verdict_grid(cells, draws: bool):
    ny, nx = len(cells), len(cells[0])
    if not draws:
        z = np.full((ny, nx), "failed", dtype=object)
        for i in range(ny):
            for j in range(nx):
                ran = [v for v, st in cells[i][j] if st == "ok"]
                vals = [v for v in ran if v is not None
                        and not (isinstance(v, float) and math.isnan(v))]
                if vals:
                    z[i, j] = "stable" if bool(vals[0]) else "not stable"
                elif ran:
                    z[i, j] = "not judged"
        return z
    z = np.full((ny, nx), math.nan)
    for i in range(ny):
        for j in range(nx):
            vals = [bool(v) for v, st in cells[i][j] if st == "ok" and v is not None
                    and not (isinstance(v, float) and math.isnan(v))]
            if vals:
                z[i, j] = float(np.mean(vals))
    return z


def _mean_grid(cells):
    ny, nx = len(cells), len(cells[0])
    z = np.full((ny, nx), math.nan)
    for i in range(ny):
        for j in range(nx):
            vals = np.array([float(v) for v, st in cells[i][j] if st == "ok" and v is not None],
                            float)
            vals = vals[np.isfinite(vals)]
            if vals.size:
                z[i, j] = float(vals.mean())
    return z


def _maps(table, xa, ya, rest, cols) -> list[tuple[str, Any, str]]:
    from vtc_drake.output.figures import heatmap_figure, heatmap_panels

    draws = bool(len(table)) and (table["sample"] >= 0).any()
    groups = _groups(table, rest)
    if len(groups) > 6:  # too many panels: pool them
        groups = [((), table)]
        rest = []
    agree = agreement(table)
    subtitle = []
    if agree:
        subtitle.append(f"black: where the linear analysis's verdict (spectral radius < 1) "
                        f"changes; simulated and linear verdicts agree on {agree['agree']} of "
                        f"{agree['cases']} cases")
    if "linear_stable" in table:
        nv = int(((table["status"] == "ok") & table["linear_stable"].isna()).sum())
        if nv:
            subtitle.append(f"{nv} case{'s' if nv > 1 else ''} without a linear verdict (the "
                            "equilibrium not verified; sweep.json and the table say why): no "
                            "line next to them")
    if draws:
        subtitle.append(f"each cell: the mean over {int(table['sample'].max()) + 1} random "
                        "draws")
    charts = []
    plot_cols = (["stable"] if "stable" in cols else []) + [c for c in cols if c != "stable"]
    for col in plot_cols:
        grids = []
        for key, sub in groups:
            xs, ys, cells = _cell_values(sub, xa, ya, col)
            if col == "stable":
                z = _verdict_grid(cells, draws)
            else:
                z = _mean_grid(cells)
            bnd = None
            if "linear_stable" in sub:  # the linear verdict (the majority over draws)
                _, _, lc = _cell_values(sub, xa, ya, "linear_stable")
                lz = _verdict_grid(lc, draws=True)
                bnd = np.where(np.isfinite(lz), (lz > 0.5).astype(float), np.nan)
            grids.append((key, xs, ys, z, bnd))
        if col != "stable" or draws:
            finite = np.concatenate([g[3][np.isfinite(g[3])] for g in grids])
            if finite.size == 0:
                continue
        kw: dict[str, Any] = {}
        if col == "stable" and not draws:
            kw["categories"] = {k: c for k, c in VERDICT_COLOURS.items()
                                if any((g[3] == k).any() for g in grids)}
            ztitle = "simulated"
        else:
            ztitle = "fraction stable" if col == "stable" else TITLES.get(col, col)
            if col == "growth_rate":  # centred on 0, symmetric-log: 0.1/s and 300/s both
                lim = max(float(np.abs(finite).max()), 2 * GROWTH_TOLERANCE)
                kw.update(z_mid=0.0, z_domain=(-lim, lim), z_symlog=GROWTH_TOLERANCE)
            elif col == "spectral_radius":
                lim = float(np.nanmax(np.abs(finite - 1.0))) or 1e-3
                kw.update(z_mid=1.0, z_domain=(1.0 - lim, 1.0 + lim))
            elif col == "passivity_margin":
                lim = float(np.nanmax(np.abs(finite))) or 1.0
                kw.update(z_mid=0.0, z_domain=(-lim, lim))
            else:
                kw.update(z_domain=(float(finite.min()), float(finite.max())))
        title = (f"{TITLES.get(col, col)} over {xa.path} and {ya.path}")
        panels = []
        for k, (key, xs, ys, z, bnd) in enumerate(grids):
            one = dict(x_title=_axis_title(xa.path), y_title=_axis_title(ya.path),
                       z_title=ztitle, grid_axes=True, boundary=bnd, boundary_name=BOUNDARY,
                       **kw)
            if len(grids) == 1:
                panels = [heatmap_figure(xs, ys, z, title=title, subtitle=subtitle, **one)]
            else:
                panels.append(heatmap_figure(xs, ys, z, title="", height=300,
                                             panel_title=_panel_label(rest, key),
                                             legend=k == len(grids) - 1, **one))
        chart = panels[0] if len(grids) == 1 else heatmap_panels(panels, title,
                                                                 subtitle=subtitle)
        cap = f"{TITLES.get(col, col)}" + (" (grey: failed or no value)" if col != "stable"
                                           else "")
        charts.append((f"map_{col}", chart, cap))
    return charts


def _bool_labels(col: str) -> tuple[str, str, str]:
    return BOOL_LABELS.get(col, ("true", "false", "empty"))


def _lines(table, xa, rest, cols) -> list[tuple[str, Any, str]]:
    import altair as alt

    from vtc_drake.output.figures import Series, scatter_figure

    draws = bool(len(table)) and (table["sample"] >= 0).any()
    grid = np.array(xa.labels, float)
    charts = []
    groups = _groups(table, rest)[:6]
    for col in cols:
        flag = _is_verdict(table, col)
        series = []
        for key, sub in groups:
            ok = sub[sub["status"] == "ok"]
            x = ok[xa.path].to_numpy(float)
            y = np.array([math.nan if _empty(v) else float(v) for v in ok[col]], float)
            m = np.isfinite(x) & np.isfinite(y)
            if not m.any():
                continue
            # with draws, the mean over the draws at each grid value (a verdict's: the
            # fraction of the draws it is true for)
            xs = np.array(sorted(set(x[m])), float)
            ys = np.array([y[m][x[m] == v].mean() for v in xs], float)
            name = _panel_label(rest, key) or col
            series.append(Series(name, xs, ys))
        if not series:
            continue
        yes, no, _ = _bool_labels(col)
        y_title = (f"fraction of the draws: {yes}" if flag and draws
                   else BOOL_TITLES.get(col, col) if flag else TITLES.get(col, col))
        title = f"{TITLES.get(col, col)} against {xa.path}"
        if draws:
            title += " (each point: the mean over the draws)"
        chart = scatter_figure(series, x_title=_axis_title(xa.path), y_title=y_title,
                               title=title, mark="line", markers=True)
        _grid_x(chart, grid, _axis_title(xa.path))
        if flag:  # a verdict: its two values (or the fraction from 0 to 1)
            y_axis = (alt.Axis(values=[0, 0.25, 0.5, 0.75, 1], format=".2~f") if draws else
                      alt.Axis(values=[0, 1], labelExpr=f"datum.value == 1 ? {json.dumps(yes)}"
                               f" : {json.dumps(no)}"))
            _set_y(chart, y_title, y_axis, [-0.05, 1.05])
        charts.append((f"line_{col}", chart, y_title))
    return charts


def _grid_x(chart, grid: np.ndarray, title: str) -> None:
    """The x axis of a lines chart spans the grid's values, ticked at them (at most 12 ticks:
    then every k-th value)."""
    import altair as alt

    from vtc_drake.output.figures import grid_labels

    log = _is_log(grid)
    k = max(1, math.ceil(len(grid) / 12))
    ticks = list(grid[::k]) if (len(grid) - 1) % k == 0 else list(grid[::k]) + [grid[-1]]
    inv = dict(zip((float(v) for v in grid), grid_labels(grid)))
    expr = " : ".join(f"datum.value == {float(v)!r} ? {json.dumps(inv[float(v)])}"
                      for v in ticks)
    x = alt.X("x:Q", title=title,
              scale=alt.Scale(type="log" if log else "linear",
                              domain=[float(grid[0]), float(grid[-1])], nice=False, zero=False),
              axis=alt.Axis(values=[float(v) for v in ticks], labelExpr=expr + " : ''",
                            labelFlush=False, labelOverlap=True))
    for layer in chart.layer:
        layer.encoding.x = x


def _set_y(chart, title, axis, domain) -> None:
    import altair as alt

    for layer in chart.layer:
        layer.encoding.y = alt.Y("y:Q", title=title, axis=axis,
                                 scale=alt.Scale(domain=domain, nice=False, zero=False))


def _histograms(table, rest, cols) -> list[tuple[str, Any, str]]:
    from vtc_drake.output.figures import histogram_figure

    charts = []
    groups = _groups(table, rest)[:6]
    for col in cols:
        flag = _is_verdict(table, col)
        values = {}
        left_out = 0
        if flag:  # a verdict: how many draws it is true, false, empty for
            yes, no, empty = _bool_labels(col)
            for key, sub in groups:
                ok = sub[sub["status"] == "ok"]
                left_out += int((sub["status"] != "ok").sum())
                values[_panel_label(rest, key) or "all draws"] = np.array(
                    [empty if _empty(v) else yes if bool(v) else no for v in ok[col]],
                    dtype=object)
            if not any(len(v) for v in values.values()):
                continue
            cats = [yes, no] + ([empty] if any((v == empty).any() for v in values.values())
                                else [])
            n = sum(len(v) for v in values.values())
            sub_t = [f"{n} draws" + (f"; {left_out} failed, left out" if left_out else "")]
            name = BOOL_TITLES.get(col, TITLES.get(col, col))
            chart = histogram_figure(values, x_title=name, title=f"{name} over the random draws",
                                     subtitle=sub_t, categories=cats)
            charts.append((f"hist_{col}", chart, f"{name}: counts of the draws"))
            continue
        for key, sub in groups:
            ok = sub[sub["status"] == "ok"]
            v = np.array([math.nan if _empty(x) else float(x) for x in ok[col]], float)
            left_out += int((~np.isfinite(v)).sum()) + int((sub["status"] != "ok").sum())
            if np.isfinite(v).any():
                values[_panel_label(rest, key) or "all draws"] = v
        if not values:
            continue
        sub_t = [f"{sum(np.isfinite(v).sum() for v in values.values())} draws"
                 + (f"; {left_out} failed or without a value, left out" if left_out else "")]
        chart = histogram_figure(values, x_title=TITLES.get(col, col),
                                 title=f"{TITLES.get(col, col)} over the random draws",
                                 subtitle=sub_t)
        charts.append((f"hist_{col}", chart, TITLES.get(col, col)))
    return charts


def index_rows(table, spec) -> list[tuple[str, str]]:
    """The page's summary table: (what, its value) as text, every number formatted here."""
    n = len(table)
    nfail = int((table["status"] != "ok").sum()) if n else 0
    rows = [("scenario", spec.name), ("cases", f"{spec.num_cases} ({n} in the table)"),
            ("failed", str(nfail)), ("seed", str(spec.seed))]
    for a in spec.grid:
        lab = ", ".join(f"{x:g}" if isinstance(x, float) else str(x) for x in a.labels[:8])
        rows.append((f"grid: {a.path}", f"{len(a.labels)} values: {lab}"
                     + (" ..." if len(a.labels) > 8 else "")))
    for d in spec.random:
        rows.append((f"random: {d.path}", f"{'factor ' if d.relative else ''}{d.dist}"
                     f"({', '.join(f'{x:g}' for x in d.args)})"
                     + (f" × {d.base:g}" if d.relative else "")))
    if spec.random:
        rows.append(("draws per grid point", str(spec.samples)))
    if n:
        rows.append(("wall time per case", f"median {np.nanmedian(table['wall_time']):.3g} s"))
    ag = agreement(table)
    if ag:
        dis = ", ".join(map(str, ag["disagree_cases"][:20]))
        rows.append(("simulated vs linear verdict", f"agree on {ag['agree']} of {ag['cases']} "
                     "cases" + (f" (disagree: cases {dis})" if ag["disagree_cases"] else "")))
    return rows


def write_index(table, spec, out: Path, metrics, figs) -> Path:
    """``out/index.html`` from its template (autoescaped): the summary, the metrics and their
    docs, the failed cases (the first 50), the figures ``figs`` ((path, caption) pairs)."""
    from vtc_drake.files import atomic_write_text

    failed = []
    if len(table):
        bad = table[table["status"] != "ok"].head(50)
        failed = [(int(c), str(err)) for c, err in zip(bad["case"], bad["error"])]
    page = render(Path(__file__).parent / "templates", "index.html.j2",
        name=spec.name, rows=index_rows(table, spec), metrics=list(metrics), failed=failed,
        figures=list(figs))
    return atomic_write_text(Path(out) / "index.html", page)
