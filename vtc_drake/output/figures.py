"""Publication figures (SVG and PNG) through Vega-Altair and vl-convert, without a browser.

The figures of the paper (Kim & Lee, WHC 2013, figs. 3-7) are time series of joint angles,
coordination errors and torques, scatter plots such as "coordination error vs. contact torque"
(slope 1/K_vc for virtual coupling) and maps such as the Z-width of a coupling. This module builds
them as `altair.Chart` objects and writes them with `save_figure`, which renders offline with
``vl_convert`` and writes every file atomically.

Long series are decimated before plotting with a min/max-preserving rule
(`decimate_minmax`), so an 8 s log sampled at 1 kHz renders quickly and gives a small SVG without
hiding peaks.

Rendering needs no browser and no plotting library beyond Altair and vl-convert.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import altair as alt
import numpy as np
import vl_convert

from vtc_drake.files import atomic_write_bytes

__all__ = [
    "DEFAULT_MAX_POINTS",
    "FIGURE_WIDTH",
    "PALETTE",
    "Panel",
    "RefLine",
    "Series",
    "decimate_minmax",
    "grid_labels",
    "heatmap_figure",
    "heatmap_panels",
    "histogram_figure",
    "save_figure",
    "scatter_figure",
    "time_series_figure",
]

#: Series longer than this are decimated (min/max preserving) before plotting.
DEFAULT_MAX_POINTS = 4000

#: Width in px of one plot area; with the legend the whole figure is about 640 px wide.
FIGURE_WIDTH = 470

#: Colour-blind friendly categorical palette (Okabe-Ito), assigned to series names in order
#: of first appearance so that a name keeps its colour across the panels of one figure.
PALETTE = (
    "#0072B2",  # blue
    "#D55E00",  # vermillion
    "#009E73",  # bluish green
    "#CC79A7",  # reddish purple
    "#E69F00",  # orange
    "#56B4E9",  # sky blue
    "#000000",  # black
    "#F0E442",  # yellow
)

_DASH = [6, 3]
_SOLID = [1, 0]
_FONT = "Liberation Sans, Arial, Helvetica, sans-serif"
_SUPPORTED_FORMATS = ("svg", "png")


# --------------------------------------------------------------------------------------------
# Data containers
# --------------------------------------------------------------------------------------------


def _as_finite_1d(value, name: str) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.ndim != 1:
        raise ValueError(f"{name} must be 1-D, got shape {arr.shape}")
    if arr.size == 0:
        raise ValueError(f"{name} must not be empty")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite (found NaN or inf)")
    return arr


@dataclass(frozen=True)
class Series:
    """One named curve.

    Parameters
    ----------
    name : str
        Legend entry. Series with the same name get the same colour in every panel of a figure.
    t : numpy.ndarray
        Abscissa, 1-D and finite: time for `time_series_figure`, x for `scatter_figure`.
    y : numpy.ndarray
        Ordinate, same shape as `t`, finite.
    dash : bool, optional
        Draw the line dashed (e.g. a reference or a desired trajectory). Default False.
    """

    name: str
    t: np.ndarray
    y: np.ndarray
    dash: bool = False

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"Series name={self.name!r} must be a non-empty string")
        t = _as_finite_1d(self.t, f"Series {self.name!r}: t")
        y = _as_finite_1d(self.y, f"Series {self.name!r}: y")
        if t.shape != y.shape:
            raise ValueError(
                f"Series {self.name!r}: t and y must have the same shape, got {t.shape} and {y.shape}"
            )
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "y", y)
        object.__setattr__(self, "dash", bool(self.dash))


@dataclass(frozen=True)
class Panel:
    """One panel of a stacked time-series figure.

    Parameters
    ----------
    y_title : str
        Axis title with unit, e.g. ``"angle, joint 0 [rad]"``.
    series : list of Series
        Curves drawn in this panel (at least one, names unique within the panel).
    """

    y_title: str
    series: list[Series] = field(default_factory=list)
    #: horizontal reference lines ``(label, y)`` (a wall's position, a torque limit), drawn
    #: dotted and labelled at the left
    rules: list[tuple[str, float]] = field(default_factory=list)

    def __post_init__(self) -> None:
        if not isinstance(self.y_title, str) or not self.y_title:
            raise ValueError(f"Panel y_title={self.y_title!r} must be a non-empty string")
        rules = []
        for r in self.rules:
            label, y = r
            if not isinstance(label, str) or not math.isfinite(float(y)):
                raise ValueError(f"Panel {self.y_title!r}: rule {r!r} must be (label, finite y)")
            rules.append((label, float(y)))
        object.__setattr__(self, "rules", rules)
        series = list(self.series)
        if not series:
            raise ValueError(f"Panel {self.y_title!r}: series must not be empty")
        for s in series:
            if not isinstance(s, Series):
                raise TypeError(f"Panel {self.y_title!r}: series items must be Series, got {s!r}")
        names = [s.name for s in series]
        if len(set(names)) != len(names):
            raise ValueError(f"Panel {self.y_title!r}: series names must be unique, got {names}")
        object.__setattr__(self, "series", series)


@dataclass(frozen=True)
class RefLine:
    """A straight reference line ``y = slope * x + intercept`` across a scatter plot's x range.

    Parameters
    ----------
    name : str
        Legend entry, e.g. ``"1/K_vc"``.
    slope : float
        Slope in y units per x unit.
    intercept : float, optional
        Value at x = 0. Default 0.
    dash : bool, optional
        Dashed line (the default, as for a prediction).
    """

    name: str
    slope: float
    intercept: float = 0.0
    dash: bool = True

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"RefLine name={self.name!r} must be a non-empty string")
        for attr in ("slope", "intercept"):
            v = float(getattr(self, attr))
            if not math.isfinite(v):
                raise ValueError(f"RefLine {self.name!r}: {attr}={v!r} must be finite")
            object.__setattr__(self, attr, v)


# --------------------------------------------------------------------------------------------
# Decimation
# --------------------------------------------------------------------------------------------


def decimate_minmax(
    t: np.ndarray, y: np.ndarray, max_points: int = DEFAULT_MAX_POINTS
) -> tuple[np.ndarray, np.ndarray]:
    """Reduce a long series to at most about `max_points` samples, keeping its extremes.

    The samples are split into ``max_points // 4`` consecutive buckets; from each bucket the
    first, minimum, maximum and last samples are kept in their original order (the "M4" rule of
    Jugel et al., VLDB 2014). The line drawn through them is visually the same as the full
    line at plotting resolution, and the global minimum and maximum are always kept.

    Parameters
    ----------
    t, y : numpy.ndarray
        1-D arrays of the same shape.
    max_points : int, optional
        Target number of samples (at least 8). Series with at most this many samples are
        returned unchanged.

    Returns
    -------
    t_out, y_out : numpy.ndarray
        Decimated copies (or the inputs themselves if no decimation was needed).
    """
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    if t.ndim != 1 or t.shape != y.shape:
        raise ValueError(f"t and y must be 1-D of the same shape, got {t.shape} and {y.shape}")
    if int(max_points) < 8:
        raise ValueError(f"max_points={max_points!r} must be at least 8")
    n = t.size
    if n <= max_points:
        return t, y
    n_buckets = int(max_points) // 4
    edges = np.linspace(0, n, n_buckets + 1).astype(int)
    starts, stops = edges[:-1], edges[1:]
    keep = np.zeros(n, dtype=bool)
    keep[starts] = True
    keep[stops - 1] = True
    # argmin/argmax per bucket via reduceat on values, then locate them.
    mins = np.minimum.reduceat(y, starts)
    maxs = np.maximum.reduceat(y, starts)
    bucket_of = np.repeat(np.arange(n_buckets), stops - starts)
    is_min = y == mins[bucket_of]
    is_max = y == maxs[bucket_of]
    # first occurrence of min and max in each bucket
    for mask in (is_min, is_max):
        idx = np.flatnonzero(mask)
        first = idx[np.unique(bucket_of[idx], return_index=True)[1]]
        keep[first] = True
    return t[keep], y[keep]


# --------------------------------------------------------------------------------------------
# Chart building helpers
# --------------------------------------------------------------------------------------------


def _colour_map(names: Sequence[str]) -> dict[str, str]:
    out: dict[str, str] = {}
    for name in names:
        if name not in out:
            out[name] = PALETTE[len(out) % len(PALETTE)]
    return out


def _inline_csv(columns: dict[str, np.ndarray], labels: np.ndarray | None = None) -> alt.InlineData:
    """Inline data as one CSV string.

    Altair validates list-of-dict data row by row with jsonschema (about 1 s for 24 000 rows);
    a single CSV string validates instantly and is parsed by Vega inside vl-convert.
    """
    names = list(columns)
    cols = [np.char.mod("%.9g", np.asarray(columns[n], dtype=float)) for n in names]
    if labels is not None:
        names.append("series")
        cols.append(np.asarray(labels, dtype=str))
    body = "\n".join(",".join(row) for row in zip(*cols))
    parse = {n: "number" for n in names if n != "series"}
    return alt.InlineData(
        values=",".join(names) + "\n" + body + "\n", format=alt.DataFormat(type="csv", parse=parse)
    )


def _check_csv_name(name: str) -> None:
    if any(c in name for c in ',"\n\r'):
        raise ValueError(f"Series name={name!r} must not contain commas, quotes or newlines")


def _records(series: Sequence[Series], max_points: int, decimate: bool = True) -> alt.InlineData:
    xs, ys, labels = [], [], []
    for s in series:
        _check_csv_name(s.name)
        t, y = decimate_minmax(s.t, s.y, max_points) if decimate else (s.t, s.y)
        xs.append(t)
        ys.append(y)
        labels.append(np.full(t.size, s.name, dtype=object))
    return _inline_csv({"x": np.concatenate(xs), "y": np.concatenate(ys)}, np.concatenate(labels))


def _series_encodings(series: Sequence[Series], colours: dict[str, str], legend_title: str):
    names = [s.name for s in series]
    color = alt.Color(
        "series:N",
        scale=alt.Scale(domain=names, range=[colours[n] for n in names]),
        legend=alt.Legend(title=legend_title or None, symbolType="stroke", symbolStrokeWidth=2.5),
        sort=names,
    )
    dash = alt.StrokeDash(
        "series:N",
        scale=alt.Scale(domain=names, range=[_DASH if s.dash else _SOLID for s in series]),
        legend=alt.Legend(title=legend_title or None),
        sort=names,
    )
    return color, dash


def _finish(chart, title: str, subtitle: Sequence[str] = ()):
    return _configure(chart.properties(title=alt.TitleParams(
        text=title, fontSize=15, anchor="start", subtitle=list(subtitle) or alt.Undefined,
        subtitleFontSize=12)))


def _configure(chart):
    """The house style: white, the font, light grid, legends on the right."""
    return (
        chart.configure(background="white", font=_FONT, padding=8)
        .configure_axis(
            labelFontSize=12,
            titleFontSize=13,
            titleFontWeight="normal",
            grid=True,
            gridColor="#e6e6e6",
            domainColor="#444444",
            tickColor="#444444",
        )
        .configure_legend(labelFontSize=12, titleFontSize=12, labelLimit=260, orient="right")
        .configure_view(stroke="#888888")
    )


def _extent(values: Sequence[np.ndarray]) -> tuple[float, float]:
    lo = min(float(np.min(v)) for v in values)
    hi = max(float(np.max(v)) for v in values)
    if hi == lo:
        hi, lo = hi + 0.5, lo - 0.5
    return lo, hi


def _check_title(value, name: str) -> str:
    if not isinstance(value, str) or not value:
        raise ValueError(f"{name}={value!r} must be a non-empty string")
    return value


# --------------------------------------------------------------------------------------------
# Figures
# --------------------------------------------------------------------------------------------


def time_series_figure(
    panels: Sequence[Panel],
    *,
    title: str,
    time_unit: str = "s",
    panel_height: int = 150,
    max_points: int = DEFAULT_MAX_POINTS,
    shade: Sequence[tuple[float, float, str]] = (),
) -> alt.VConcatChart:
    """Panels of time series stacked vertically over a shared time axis.

    Parameters
    ----------
    panels : sequence of Panel
        Top to bottom. Each panel has its own y axis and its own legend listing its series; a
        series name has the same colour in every panel.
    title : str
        Figure title.
    time_unit : str, optional
        Unit shown in the x axis title ``"time [<unit>]"``. Default ``"s"``.
    panel_height : int, optional
        Height in px of each panel's plot area. Default 150.
    max_points : int, optional
        Decimation threshold per series (see `decimate_minmax`).
    shade : sequence of (start, stop, label) or (start, stop, label, "strip"), optional
        Time intervals shaded in every panel (phases: contact, holds), each label its own
        tint in the top panel's legend; a ``"strip"`` one is a band along the top of each
        panel instead (for a phase that overlaps the others: the motor saturating).

    Returns
    -------
    altair.VConcatChart
        Render it with `save_figure`.
    """
    panels = list(panels)
    shade = [(float(x[0]), float(x[1]), str(x[2]), len(x) > 3 and x[3] == "strip")
             for x in shade]
    for a, b, lab, _ in shade:
        if not (math.isfinite(a) and math.isfinite(b) and b >= a):
            raise ValueError(f"shade interval ({a}, {b}, {lab!r}) must be finite with stop >= "
                             "start")
    if not panels:
        raise ValueError("panels must not be empty")
    for p in panels:
        if not isinstance(p, Panel):
            raise TypeError(f"panels items must be Panel, got {p!r}")
    _check_title(title, "title")
    _check_title(time_unit, "time_unit")
    all_series = [s for p in panels for s in p.series]
    colours = _colour_map([s.name for s in all_series])
    t_lo, t_hi = _extent([s.t for s in all_series])

    labels = list(dict.fromkeys(lab for _, _, lab, _ in shade))
    greys = {lab: g for lab, g in zip(labels, ("#d9d9d9", "#fde2c0", "#cfe3f7", "#e3d3ee"))}
    charts = []
    for k, panel in enumerate(panels):
        last = k == len(panels) - 1
        color, dash = _series_encodings(panel.series, colours, "")
        xscale = alt.Scale(domain=[t_lo, t_hi], nice=True, zero=False)
        lines = (
            alt.Chart(_records(panel.series, max_points))
            .mark_line(strokeWidth=1.5, clip=True)
            .encode(
                x=alt.X(
                    "x:Q",
                    title=f"time [{time_unit}]" if last else None,
                    scale=xscale,
                    axis=alt.Axis(labelFlush=False),
                ),
                y=alt.Y("y:Q", title=panel.y_title, scale=alt.Scale(zero=False)),
                color=color,
                strokeDash=dash,
                order=alt.Order("x:Q"),
            )
        )
        layers = []
        fill = alt.Fill("phase:N", scale=alt.Scale(domain=labels,
                                                    range=[greys[x] for x in labels]),
                        legend=alt.Legend(title="phase") if k == 0 else None)
        for strip in (False, True):
            spans = [{"x": a, "x2": b, "phase": lab} for a, b, lab, st in shade if st == strip]
            if not spans:
                continue
            enc = dict(x=alt.X("x:Q", scale=xscale), x2="x2:Q", fill=fill)
            if strip:  # a band along the top of the panel, opaque
                enc.update(y=alt.value(0), y2=alt.value(9))
            layers.append(alt.Chart(alt.InlineData(values=spans)).mark_rect(
                opacity=1.0 if strip else 0.55, clip=True).encode(**enc))
        layers.append(lines)
        if panel.rules:
            marks = [{"y": y, "label": lab, "x": t_lo} for lab, y in panel.rules]
            layers.append(alt.Chart(alt.InlineData(values=marks)).mark_rule(
                strokeDash=[2, 3], color="#333333", strokeWidth=1.2).encode(y="y:Q"))
            # labels above a line at y ≥ 0, below one at y < 0 (two limits ±τ do not collide)
            for above in (True, False):
                part = [m for m in marks if (m["y"] >= 0) == above]
                if part:
                    layers.append(alt.Chart(alt.InlineData(values=part)).mark_text(
                        align="left", baseline="bottom" if above else "top", dx=4,
                        dy=-2 if above else 2, fontSize=11, color="#333333").encode(
                        x=alt.X("x:Q", scale=xscale), y="y:Q", text="label:N"))
        chart = alt.layer(*layers).properties(width=FIGURE_WIDTH, height=int(panel_height))
        charts.append(chart)
    combined = alt.vconcat(*charts, spacing=12).resolve_scale(
        color="independent", strokeDash="independent", y="independent",
        fill="shared",
    )
    return _finish(combined, title)


def scatter_figure(
    series: Sequence[Series],
    *,
    x_title: str,
    y_title: str,
    title: str,
    lines: Sequence[Series | RefLine] | None = None,
    mark: str = "point",
    height: int = 360,
    max_points: int = DEFAULT_MAX_POINTS,
    point_size: float = 18.0,
    zero: bool = False,
    markers: bool = False,
) -> alt.LayerChart:
    """Scatter plot of y against x (x in ``Series.t``), with optional reference lines.

    ``point_size`` is the points' area [px²]; ``zero`` puts both axes' origin in view (the
    reference lines then start at x = 0); ``markers`` draws a point at each vertex of a
    ``mark="line"`` series.

    Parameters
    ----------
    series : sequence of Series
        Data sets; x is taken from ``Series.t`` and y from ``Series.y``.
    x_title, y_title : str
        Axis titles with units, e.g. ``"contact torque [N m]"``, ``"coordination error [rad]"``.
    title : str
        Figure title.
    lines : sequence of Series or RefLine, optional
        Reference curves drawn as thin lines over the data: a `RefLine` spans the data's x range
        (e.g. ``RefLine("VC prediction 1/K_vc", slope=1 / K_vc)``), a `Series` is drawn as given.
        Dashed when their ``dash`` is true.
    mark : {"point", "line"}, optional
        Small filled markers (default) or thin lines through the data in order of x.
    height : int, optional
        Plot area height in px.
    max_points : int, optional
        Decimation threshold for ``mark="line"`` series (markers are never decimated).

    Returns
    -------
    altair.LayerChart
    """
    series = list(series)
    if not series:
        raise ValueError("series must not be empty")
    for s in series:
        if not isinstance(s, Series):
            raise TypeError(f"series items must be Series, got {s!r}")
    if mark not in ("point", "line"):
        raise ValueError(f"mark={mark!r} must be 'point' or 'line'")
    _check_title(x_title, "x_title")
    _check_title(y_title, "y_title")
    _check_title(title, "title")
    lines = list(lines or [])
    for ln in lines:
        if not isinstance(ln, (Series, RefLine)):
            raise TypeError(f"lines items must be Series or RefLine, got {ln!r}")
    x_lo, x_hi = _extent([s.t for s in series])
    if zero:
        x_lo, x_hi = min(x_lo, 0.0), max(x_hi, 0.0)
    line_series = [
        Series(
            ln.name,
            np.array([x_lo, x_hi]),
            ln.slope * np.array([x_lo, x_hi]) + ln.intercept,
            dash=ln.dash,
        )
        if isinstance(ln, RefLine)
        else ln
        for ln in lines
    ]
    everything = series + line_series
    names = [s.name for s in everything]
    if len(set(names)) != len(names):
        raise ValueError(f"series and lines names must be unique, got {names}")
    colours = _colour_map(names)
    color, dash = _series_encodings(everything, colours, "")
    x = alt.X("x:Q", title=x_title, scale=alt.Scale(zero=bool(zero)))
    y = alt.Y("y:Q", title=y_title, scale=alt.Scale(zero=bool(zero)))

    if mark == "point":
        base = (
            alt.Chart(_records(series, max_points, decimate=False))
            .mark_circle(size=float(point_size), opacity=0.75)
            .encode(x=x, y=y, color=color)
        )
    else:
        base = (
            alt.Chart(_records(series, max_points))
            .mark_line(strokeWidth=1.2, point=alt.OverlayMarkDef(size=float(point_size))
                       if markers else False)
            .encode(x=x, y=y, color=color, strokeDash=dash, order=alt.Order("x:Q"))
        )
    layers = [base]
    if line_series:
        layers.append(
            alt.Chart(_records(line_series, max_points))
            .mark_line(strokeWidth=1.5, clip=True)
            .encode(x=x, y=y, color=color, strokeDash=dash, order=alt.Order("x:Q"))
        )
    chart = alt.layer(*layers).properties(width=FIGURE_WIDTH, height=int(height))
    return _finish(chart, title)


def _cell_edges(centres: np.ndarray, log: bool) -> np.ndarray:
    c = np.log(centres) if log else centres
    if c.size == 1:
        edges = np.array([c[0] - 0.5, c[0] + 0.5])
    else:
        mid = 0.5 * (c[1:] + c[:-1])
        edges = np.concatenate([[c[0] - (mid[0] - c[0])], mid, [c[-1] + (c[-1] - mid[-1])]])
    return np.exp(edges) if log else edges


def grid_labels(values: Sequence[float]) -> list[str]:
    """The values' shortest labels that tell them apart (3 significant digits, more where two
    would read the same): ``[0.0, 0.1]`` is ``["0", "0.1"]``."""
    v = [float(x) for x in values]
    for digits in range(3, 18):
        labels = [f"{x:.{digits}g}" for x in v]
        if len(set(labels)) == len(labels):
            break
    return [lab.replace("-", "\u2212") for lab in labels]


def _band_axis(labels: Sequence[str], title: str) -> tuple[alt.Scale, alt.Axis]:
    """A quantitative axis whose cells are the bands ``[i - 0.5, i + 0.5]`` of the grid's
    values, ticked at the bands' centres and labelled with the values (no ARIA label: Vega's
    would describe the bands' indices, not the values)."""
    n = len(labels)
    expr = "[" + ",".join(json.dumps(lab) for lab in labels) + "][datum.value]"
    scale = alt.Scale(type="linear", domain=[-0.5, n - 0.5], nice=False, zero=False)
    return scale, alt.Axis(title=title, values=list(range(n)), labelExpr=expr, grid=False,
                           labelOverlap="parity", labelFlush=False, aria=False)


def _gradient_legend() -> alt.Legend:
    """A continuous colour's legend: a colour bar."""
    return alt.Legend(type="gradient", titleLimit=300, gradientLength=200)


def heatmap_figure(
    x: np.ndarray,
    y: np.ndarray,
    z: np.ndarray,
    *,
    x_title: str,
    y_title: str,
    title: str,
    overlay_lines: Sequence[Series] | None = None,
    z_title: str = "",
    bool_labels: tuple[str, str] = ("no", "yes"),
    x_scale: str = "linear",
    y_scale: str = "linear",
    height: int = 360,
    boundary: np.ndarray | None = None,
    boundary_name: str = "boundary",
    categories: dict[str, str] | None = None,
    z_domain: tuple[float, float] | None = None,
    z_mid: float | None = None,
    z_symlog: float | None = None,
    panel_title: str = "",
    legend: bool = True,
    subtitle: Sequence[str] = (),
    grid_axes: bool = False,
) -> alt.LayerChart:
    """A map of z over a rectangular (x, y) grid, with optional curves drawn over it.

    Made for Z-width maps (e.g. passive / not passive over damping B and stiffness K) with the
    closed-form boundary (e.g. ``B = K T / 2 + b``) overlaid, and for sweeps' maps (a
    nonlinear verdict with the linear analysis's boundary between cells).

    Parameters
    ----------
    x : numpy.ndarray
        Grid coordinates along the horizontal axis, shape ``(nx,)``, strictly increasing.
    y : numpy.ndarray
        Grid coordinates along the vertical axis, shape ``(ny,)``, strictly increasing.
    z : numpy.ndarray
        Values, shape ``(ny, nx)``: ``z[i, j]`` is the value at ``(x[j], y[i])``. A boolean array
        is drawn with two colours (legend labels from `bool_labels`), an array of strings with
        the colours of `categories`, a float array with a sequential colour scale (a NaN cell
        is drawn grey: no value).
    x_title, y_title : str
        Axis titles with units.
    title : str
        Figure title.
    overlay_lines : sequence of Series, optional
        Curves (x in ``Series.t``) drawn over the map, e.g. the analytical boundary.
    z_title : str, optional
        Legend title for z.
    bool_labels : tuple of str, optional
        Legend labels for False and True of a boolean `z`.
    x_scale, y_scale : {"linear", "log"}, optional
        Axis scale types. Log axes need positive coordinates.
    height : int, optional
        Plot area height in px.
    boundary : numpy.ndarray, optional
        A boolean grid of `z`'s shape: the cell edges between cells of different value are
        drawn (black, named `boundary_name` in the legend); e.g. where a linear analysis's
        verdict changes.
    categories : dict, optional
        For a string `z`: label -> colour, in legend order.
    z_domain, z_mid, z_symlog : optional
        A float `z`'s colour domain (values outside are clipped to its ends), with `z_mid` a
        diverging scale centred there, with `z_symlog` a scale linear within ±`z_symlog` and
        logarithmic beyond (rates spanning decades).
    panel_title : str, optional
        With `title` empty, the chart is one panel of :func:`heatmap_panels` (no
        configuration), titled `panel_title`.
    legend : bool, optional
        Draw the legends (panels side by side show them once, on the last).
    subtitle : sequence of str, optional
        Lines under the title.
    grid_axes : bool, optional
        The axes are the grid's values and nothing else (a sweep's grid): a cell of equal size
        per value, ticked at its centre and labelled with the value (:func:`grid_labels`),
        the axis spanning the cells only, so that no value outside the grid is on it (a grid
        of damping 0 and 0.1 shows 0 and 0.1, never a negative damping). The spacing of the
        values is not drawn (a log-spaced grid is evenly spaced); `x_scale` and `y_scale` are
        unused and `overlay_lines` (curves in the axes' units) cannot be drawn. Default: the
        axes are continuous, each cell spanning half-way to its neighbours.

    Returns
    -------
    altair.LayerChart
    """
    x, y, z_arr, is_bool, is_cat, overlay, boundary = _heatmap_inputs(
        x, y, z, x_title, y_title, title, overlay_lines, bool_labels, x_scale, y_scale,
        boundary, categories, panel_title, grid_axes)
    xe, ye, xs, ys, x_axis, y_axis = _heatmap_axes(x, y, x_title, y_title, x_scale, y_scale,
                                                   grid_axes)
    cells_data, missing = _heatmap_cells(xe, ye, z_arr, is_bool, is_cat, bool_labels, categories)
    z_field, z_scale, zc = _heatmap_colour(is_bool, is_cat, bool_labels, categories, z_title,
                                           z_domain, z_mid, z_symlog, legend)
    aria = {"aria": False} if grid_axes else {}  # a cell's would be its band's indices
    layers = _heatmap_cell_layers(cells_data, missing, is_bool or is_cat, z_field, z_scale, zc,
                                  z_title, x_title, y_title, xs, ys, x_axis, y_axis, aria)
    layers += _heatmap_line_layers(overlay, boundary, boundary_name, xe, ye, xs, ys, legend,
                                   aria)
    chart = (
        alt.layer(*layers)
        .resolve_scale(color="independent", stroke="independent", strokeDash="independent")
        .properties(width=FIGURE_WIDTH if title else 330, height=int(height))
    )
    if not title and panel_title:
        return chart.properties(title=alt.TitleParams(text=panel_title, fontSize=13,
                                                      anchor="start"))
    return _finish(chart, title, subtitle)


def _heatmap_inputs(x, y, z, x_title, y_title, title, overlay_lines, bool_labels, x_scale,
                    y_scale, boundary, categories, panel_title, grid_axes):
    """:func:`heatmap_figure`'s arguments checked: ``(x, y, z, is_bool, is_cat, overlay,
    boundary)``, ``z`` as bool, str (``is_cat``) or float."""
    x = _as_finite_1d(x, "x")
    y = _as_finite_1d(y, "y")
    z_arr = np.asarray(z)
    if z_arr.shape != (y.size, x.size):
        raise ValueError(
            f"z must have shape (len(y), len(x)) = {(y.size, x.size)}, got {z_arr.shape}"
        )
    is_bool = z_arr.dtype == bool
    is_cat = z_arr.dtype.kind in "US" or z_arr.dtype == object
    if is_cat:
        if not categories:
            raise ValueError("a string z needs categories (label -> colour)")
        z_arr = z_arr.astype(str)
        bad = set(np.unique(z_arr)) - set(categories)
        if bad:
            raise ValueError(f"z has labels {sorted(bad)} that categories do not name")
    elif not is_bool:
        z_arr = np.asarray(z_arr, dtype=float)
        if np.any(np.isinf(z_arr)):
            raise ValueError("z must be finite or NaN (found inf)")
    for name, arr in (("x", x), ("y", y)):
        if arr.size > 1 and not np.all(np.diff(arr) > 0):
            raise ValueError(f"{name} must be strictly increasing")
    for name, kind, arr in (("x_scale", x_scale, x), ("y_scale", y_scale, y)):
        if kind not in ("linear", "log"):
            raise ValueError(f"{name}={kind!r} must be 'linear' or 'log'")
        if kind == "log" and np.any(arr <= 0) and not grid_axes:
            raise ValueError(f"{name}='log' needs positive {name[0]} coordinates")
    if grid_axes and overlay_lines:
        raise ValueError("overlay_lines cannot be drawn with grid_axes (the axes are the grid's "
                         "cells, not the values' units)")
    _check_title(x_title, "x_title")
    _check_title(y_title, "y_title")
    if title or not panel_title:
        _check_title(title, "title")
    if len(bool_labels) != 2:
        raise ValueError(f"bool_labels={bool_labels!r} must have two entries")
    overlay = list(overlay_lines or [])
    for s in overlay:
        if not isinstance(s, Series):
            raise TypeError(f"overlay_lines items must be Series, got {s!r}")
    if boundary is not None:
        boundary = np.asarray(boundary)
        if boundary.shape != z_arr.shape or boundary.dtype.kind not in "bf":
            raise ValueError(f"boundary must be a boolean array (or 0/1 with NaN where "
                             f"unknown) of shape {z_arr.shape}")
    return x, y, z_arr, is_bool, is_cat, overlay, boundary


def _heatmap_axes(x, y, x_title, y_title, x_scale, y_scale, grid_axes):
    """A heat map's cell edges and its axes' scales: ``(xe, ye, xs, ys, x_axis, y_axis)``."""
    if grid_axes:  # a band per value: the cells' edges are half-way between the indices
        xe, ye = np.arange(x.size + 1) - 0.5, np.arange(y.size + 1) - 0.5
    else:
        xe = _cell_edges(x, x_scale == "log")
        ye = _cell_edges(y, y_scale == "log")
    if grid_axes:
        xs, x_axis = _band_axis(grid_labels(x), x_title)
        ys, y_axis = _band_axis(grid_labels(y), y_title)
    else:
        xs = alt.Scale(type=x_scale, domain=[float(xe[0]), float(xe[-1])], nice=False,
                       zero=False)
        ys = alt.Scale(type=y_scale, domain=[float(ye[0]), float(ye[-1])], nice=False,
                       zero=False)
        x_axis = y_axis = alt.Undefined
    return xe, ye, xs, ys, x_axis, y_axis


def _heatmap_cells(xe, ye, z_arr, is_bool, is_cat, bool_labels, categories):
    """A heat map's cells as inline data, ``(cells, missing)``: ``missing`` the NaN cells of a
    float ``z`` (None when there is none)."""
    jj, ii = np.meshgrid(np.arange(xe.size - 1), np.arange(ye.size - 1))
    jj, ii = jj.ravel(), ii.ravel()
    columns = {"x0": xe[jj], "x1": xe[jj + 1], "y0": ye[ii], "y1": ye[ii + 1]}
    missing = None
    if is_bool:
        for lab in bool_labels:
            _check_csv_name(str(lab))
        cells_data = _inline_csv(
            columns, np.where(z_arr.ravel(), str(bool_labels[1]), str(bool_labels[0]))
        )
    elif is_cat:
        for lab in categories:
            _check_csv_name(str(lab))
        cells_data = _inline_csv(columns, z_arr.ravel())
    else:
        ok = np.isfinite(z_arr.ravel())
        cells_data = _inline_csv({k: v[ok] for k, v in {**columns, "z": z_arr.ravel()}.items()})
        if not ok.all():
            missing = _inline_csv({k: v[~ok] for k, v in columns.items()})
    return cells_data, missing


def _heatmap_colour(is_bool, is_cat, bool_labels, categories, z_title, z_domain, z_mid,
                    z_symlog, legend):
    """A heat map's colour: ``(z_field, z_scale, colour encoding)``."""
    if is_bool or is_cat:
        z_field = "series:N"  # the labels (column "series" of the inline CSV)
        if is_bool:
            z_scale = alt.Scale(domain=list(bool_labels), range=["#f4c7b8", "#b9dcc9"])
        else:
            z_scale = alt.Scale(domain=list(categories), range=list(categories.values()))
        zc = alt.Color(
            z_field, title=z_title or None, scale=z_scale,
            legend=alt.Legend(symbolType="square") if legend else None,
        )
    else:
        z_field = "z:Q"
        kw = {}
        if z_domain is not None:
            kw["domain"] = [float(z_domain[0]), float(z_domain[1])]
            kw["clamp"] = True
        if z_symlog is not None:  # linear within ±z_symlog of 0, logarithmic beyond
            kw["type"] = "symlog"
            kw["constant"] = float(z_symlog)
        if z_mid is not None:
            z_scale = alt.Scale(scheme="redblue", reverse=True, domainMid=float(z_mid), **kw)
        else:
            z_scale = alt.Scale(scheme="viridis", **kw)
        zc = alt.Color(z_field, title=z_title or None, scale=z_scale,
                       legend=_gradient_legend() if legend else None)
    return z_field, z_scale, zc


def _heatmap_cell_layers(cells_data, missing, labelled, z_field, z_scale, zc, z_title, x_title,
                         y_title, xs, ys, x_axis, y_axis, aria):
    """A heat map's layers of cells (``labelled``: a bool or string ``z``), the NaN cells'
    grey last."""
    # The cells are stroked in their own fill colour: without it, anti-aliasing leaves white
    # seams between neighbouring rectangles. A quantitative z's outlines are a layer of their
    # own: a stroke on the cells' mark, of the same scale, would merge its legend with the
    # colour's (a few dots, not a colour bar), and hiding it would hide the colour bar too.
    enc = dict(x=alt.X("x0:Q", title=x_title, scale=xs, axis=x_axis), x2="x1:Q",
               y=alt.Y("y0:Q", title=y_title, scale=ys, axis=y_axis), y2="y1:Q")
    zs = alt.Stroke(z_field, scale=z_scale, title=z_title or None, legend=None)
    if labelled:
        layers = [alt.Chart(cells_data).mark_rect(strokeWidth=0.6, **aria).encode(
            stroke=zs, color=zc, **enc)]
    else:
        layers = [alt.Chart(cells_data).mark_rect(**aria).encode(color=zc, **enc),
                  alt.Chart(cells_data).mark_rect(filled=False, strokeWidth=0.6, aria=False)
                  .encode(stroke=zs, **enc)]
    if missing is not None:
        layers.append(
            alt.Chart(missing).mark_rect(color="#bdbdbd", stroke="#bdbdbd", strokeWidth=0.6,
                                         **aria)
            .encode(x=alt.X("x0:Q", scale=xs), x2="x1:Q", y=alt.Y("y0:Q", scale=ys), y2="y1:Q")
        )
    return layers


def _heatmap_line_layers(overlay, boundary, boundary_name, xe, ye, xs, ys, legend, aria):
    """A heat map's layers of curves: the ``overlay`` lines, then the ``boundary`` between
    cells (none without either)."""
    layers = []
    names = [s.name for s in overlay]
    colours = {s.name: ["#000000", "#0072B2", "#D55E00", "#CC79A7"][k % 4]
               for k, s in enumerate(overlay)}
    if boundary is not None:
        _check_csv_name(boundary_name)
        seg = _boundary_segments(boundary, xe, ye)
        names.append(boundary_name)
        colours[boundary_name] = "#000000"
    if overlay or boundary is not None:
        stroke = alt.Stroke(
            "series:N",
            title=None,
            scale=alt.Scale(domain=names, range=[colours[n] for n in names]),
            legend=alt.Legend(symbolType="stroke") if legend else None,
        )
    if overlay:
        dash = alt.StrokeDash(
            "series:N",
            title=None,
            scale=alt.Scale(domain=[s.name for s in overlay],
                            range=[_DASH if s.dash else _SOLID for s in overlay]),
        )
        layers.append(
            alt.Chart(_records(overlay, DEFAULT_MAX_POINTS))
            .mark_line(strokeWidth=2, clip=True)
            .encode(
                x=alt.X("x:Q", scale=xs),
                y=alt.Y("y:Q", scale=ys),
                stroke=stroke,
                strokeDash=dash,
                order=alt.Order("x:Q"),
            )
        )
    if boundary is not None:
        data = _inline_csv(seg, np.full(len(seg["x0"]), boundary_name, dtype=object))
        layers.append(
            alt.Chart(data).mark_rule(strokeWidth=2.2, **aria).encode(
                x=alt.X("x0:Q", scale=xs), x2="x1:Q", y=alt.Y("y0:Q", scale=ys), y2="y1:Q",
                stroke=stroke)
        )
    return layers


def _boundary_segments(b: np.ndarray, xe: np.ndarray, ye: np.ndarray) -> dict:
    """The cell edges between cells of different value of ``b`` (``b[i, j]`` at x_j, y_i); a
    NaN cell (unknown) has no edge."""
    x0, x1, y0, y1 = [], [], [], []
    b = np.asarray(b, float)
    ny, nx = b.shape

    def differ(a, c):
        return np.isfinite(a) and np.isfinite(c) and a != c

    for i in range(ny):
        for j in range(nx - 1):
            if differ(b[i, j], b[i, j + 1]):  # a vertical edge at xe[j + 1]
                x0.append(xe[j + 1]); x1.append(xe[j + 1]); y0.append(ye[i]); y1.append(ye[i + 1])  # noqa: E702
    for i in range(ny - 1):
        for j in range(nx):
            if differ(b[i, j], b[i + 1, j]):  # a horizontal edge at ye[i + 1]
                x0.append(xe[j]); x1.append(xe[j + 1]); y0.append(ye[i + 1]); y1.append(ye[i + 1])  # noqa: E702
    return {"x0": np.array(x0, float), "x1": np.array(x1, float),
            "y0": np.array(y0, float), "y1": np.array(y1, float)}


def heatmap_panels(panels: Sequence[alt.LayerChart], title: str, *,
                   subtitle: Sequence[str] = ()) -> alt.HConcatChart:
    """Heatmap panels (:func:`heatmap_figure` with ``title=""`` and a ``panel_title``) side
    by side under one title, colour scales shared."""
    _check_title(title, "title")
    chart = alt.hconcat(*panels).resolve_scale(color="shared", stroke="shared")
    return _finish(chart, title, subtitle)


def _count_axis(top: int) -> alt.Axis:
    """A count axis ticked at integers only, at most about 8 of them."""
    step = max(1, math.ceil(top / 8))
    return alt.Axis(values=list(range(0, int(top) + 1, step)), format="d")


def histogram_figure(values: dict[str, np.ndarray], *, x_title: str, title: str,
                     bins: int | None = None, subtitle: Sequence[str] = (),
                     categories: Sequence[str] | None = None) -> alt.TopLevelMixin:
    """Histograms of one quantity (``values``: group -> samples; the non-finite samples are
    left out, and counted in the subtitle by the caller). Several groups are stacked panels,
    a colour each, each binned over its own range (groups far apart would otherwise each
    fill one bin) into `bins` bins (default: ``2 n^(1/3)`` of its n samples, 5 to 30), the
    value axis about 5 ticks at round numbers. A group whose samples are all one value is a
    single bar ticked at that value alone.

    With `categories` (labels, in order) the samples are those labels (e.g. a verdict:
    "stable", "not stable") and the figure is a bar chart of their counts, a bar per group
    side by side in each category, each bar's count written on it (not a histogram of 0 and
    1)."""
    _check_title(x_title, "x_title")
    _check_title(title, "title")
    names = list(values)
    for name in names:
        _check_csv_name(name)
    colours = _colour_map(names)
    color = alt.Color("series:N", title=None,
                      scale=alt.Scale(domain=names, range=[colours[n] for n in names]),
                      legend=alt.Legend(symbolType="square") if len(names) > 1 else None)
    if categories is not None:
        return _count_bars(values, list(categories), names, color, x_title, title, subtitle)
    panels = []
    for name in names:
        v = np.asarray(values[name], float)
        v = v[np.isfinite(v)]
        if v.size == 0:
            continue
        lo, hi = float(v.min()), float(v.max())
        if hi - lo <= 1e-9 * max(abs(lo), abs(hi)):  # one value (to rounding): one bar
            mid = 0.5 * (lo + hi)
            half = 0.05 * abs(mid) or 0.5  # the axis's half-width; the bar a tenth of it
            edges = np.array([mid - 0.1 * half, mid + 0.1 * half])
            c = np.array([v.size])
            x_scale = alt.Scale(domain=[mid - half, mid + half], nice=False, zero=False)
            x_axis = alt.Axis(values=[mid], labelExpr=json.dumps(grid_labels([mid])[0]))
        else:
            n_bins = int(bins) if bins else int(np.clip(math.ceil(2 * v.size ** (1 / 3)), 5, 30))
            edges = np.linspace(lo, hi, n_bins + 1)
            c, _ = np.histogram(v, bins=edges)
            x_scale = alt.Scale(zero=False, nice=True)
            x_axis = alt.Axis(tickCount=5, labelOverlap=True, labelFlush=False)
        data = _inline_csv({"x0": edges[:-1], "x1": edges[1:], "count": c.astype(float)},
                           np.full(len(c), name, dtype=object))
        panel = alt.Chart(data).mark_rect(opacity=0.9, stroke="white", strokeWidth=0.5).encode(
            x=alt.X("x0:Q", title=x_title, scale=x_scale, axis=x_axis), x2="x1:Q",
            y=alt.Y("count:Q", title="cases", axis=_count_axis(int(c.max()))),
            y2=alt.Y2(datum=0),
            color=color,
        ).properties(width=FIGURE_WIDTH, height=220 if len(names) > 1 else 260)
        panels.append(panel)
    if not panels:
        raise ValueError(f"{title}: no finite values to plot")
    chart = panels[0] if len(panels) == 1 else alt.vconcat(*panels).resolve_scale(
        x="independent", y="independent", color="shared")
    return _finish(chart, title, subtitle)


def _count_bars(values, categories, names, color, x_title, title, subtitle):
    if not categories:
        raise ValueError(f"{title}: categories must name at least one label")
    for cat in categories:
        _check_title(cat, "a category")
    rows = []
    for name in names:
        v = [str(x) for x in np.asarray(values[name], dtype=object).ravel()]
        bad = set(v) - set(categories)
        if bad:
            raise ValueError(f"{title}: {name!r} has labels {sorted(bad)} not in categories")
        rows += [{"category": cat, "series": name, "count": v.count(cat)} for cat in categories]
    if not rows or not any(r["count"] for r in rows):
        raise ValueError(f"{title}: no values to count")
    top = max(r["count"] for r in rows)
    offset = {"xOffset": alt.XOffset("series:N", sort=names,
                                     scale=alt.Scale(domain=names))} if len(names) > 1 else {}
    x = alt.X("category:N", title=x_title, sort=categories,
              scale=alt.Scale(domain=categories, paddingInner=0.25),
              axis=alt.Axis(labelAngle=0, labelLimit=200, grid=False))
    base = alt.Chart(alt.InlineData(values=rows)).encode(x=x, **offset)
    bars = base.mark_bar(opacity=0.9).encode(
        y=alt.Y("count:Q", title="cases", axis=_count_axis(top),
                scale=alt.Scale(domain=[0, top * 1.12], nice=False)),
        color=color)
    text = base.mark_text(baseline="bottom", dy=-3, fontSize=12, color="#333333").encode(
        y="count:Q", text="count:Q")
    # about 45 px a bar, from 0.6 to 1 of a figure's width
    width = min(FIGURE_WIDTH, max(0.6 * FIGURE_WIDTH, 45 * len(categories) * len(names)))
    chart = alt.layer(bars, text).properties(width=int(width), height=260)
    return _finish(chart, title, subtitle)


# --------------------------------------------------------------------------------------------
# Saving
# --------------------------------------------------------------------------------------------


def _render(spec: dict, fmt: str, scale: float) -> bytes:
    if fmt == "svg":
        return vl_convert.vegalite_to_svg(spec).encode("utf-8")
    return bytes(vl_convert.vegalite_to_png(spec, scale=scale))


def _write_atomic(path: Path, data: bytes) -> None:
    atomic_write_bytes(path, data)


def save_figure(
    chart: alt.TopLevelMixin,
    path_without_suffix: str | os.PathLike,
    *,
    formats: Sequence[str] = ("svg", "png"),
    scale: float = 2,
) -> list[Path]:
    """Render a chart offline with vl-convert and write it in each format, atomically.

    All formats are rendered in memory first; only when every conversion succeeded is each file
    written to a temporary file in the target directory and renamed over the target
    (``os.replace``). A failing conversion therefore leaves neither a temporary nor a partial
    file, and leaves existing files untouched.

    Parameters
    ----------
    chart : altair chart
        E.g. from `time_series_figure`.
    path_without_suffix : str or os.PathLike
        Target path without extension; ``.svg`` / ``.png`` are appended (a trailing ``.svg`` or
        ``.png`` is stripped first). Parent directories are created.
    formats : sequence of {"svg", "png"}, optional
        Formats to write. Default both.
    scale : float, optional
        Pixel scale of the PNG (2 gives a ~1300 px wide image for a 640 px figure).

    Returns
    -------
    list of pathlib.Path
        The written files, in the order of `formats`.
    """
    formats = [str(f).lower().lstrip(".") for f in formats]
    if not formats:
        raise ValueError("formats must not be empty")
    for f in formats:
        if f not in _SUPPORTED_FORMATS:
            raise ValueError(f"formats entry {f!r} must be one of {_SUPPORTED_FORMATS}")
    scale = float(scale)
    if not (math.isfinite(scale) and scale > 0):
        raise ValueError(f"scale={scale!r} must be a positive number")
    base = Path(path_without_suffix)
    if base.suffix.lower() in (".svg", ".png"):
        base = base.with_suffix("")
    if not base.name:
        raise ValueError(f"path_without_suffix={str(path_without_suffix)!r} must name a file")
    spec = chart.to_dict()
    rendered = [(base.with_name(f"{base.name}.{f}"), _render(spec, f, scale)) for f in formats]
    base.parent.mkdir(parents=True, exist_ok=True)
    for path, data in rendered:
        _write_atomic(path, data)
    return [p for p, _ in rendered]
