"""Tests of vtc_drake.output.figures: offline SVG/PNG rendering, atomic writes, decimation."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np
import pytest

from vtc_drake.output import figures
from vtc_drake.output.figures import (
    Panel,
    RefLine,
    Series,
    decimate_minmax,
    heatmap_figure,
    save_figure,
    scatter_figure,
    time_series_figure,
)

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _svg_text(path) -> str:
    """All text content of an SVG file (parses it, so it also checks that it is valid XML)."""
    root = ET.parse(path).getroot()
    assert root.tag.endswith("svg")
    return " ".join(t.strip() for t in root.itertext() if t.strip())


def _contact_panels(n: int = 2000) -> list[Panel]:
    t = np.linspace(0.0, 2.0, n)
    return [
        Panel(
            "angle, joint 1 [rad]",
            [Series("device", t, np.sin(t)), Series("proxy", t, np.sin(t) - 0.05, dash=True)],
        ),
        Panel(
            "contact torque [N m]",
            [Series("proxy", t, np.maximum(0.0, np.cos(3 * t))), Series("wall", t, 0 * t + 0.2)],
        ),
    ]


@pytest.fixture(scope="module")
def time_series_files(tmp_path_factory):
    out = tmp_path_factory.mktemp("fig") / "contact"
    chart = time_series_figure(_contact_panels(), title="Contact task")
    return save_figure(chart, out)


def test_time_series_svg_is_valid_xml_with_axis_titles_and_legend_names(time_series_files):
    svg, _png = time_series_files
    assert svg.suffix == ".svg"
    text = _svg_text(svg)
    for expected in (
        "time [s]",
        "angle, joint 1 [rad]",
        "contact torque [N m]",
        "device",
        "proxy",
        "wall",
        "Contact task",
    ):
        assert expected in text


def test_time_series_png_has_png_signature_and_nontrivial_size(time_series_files):
    _svg, png = time_series_files
    data = png.read_bytes()
    assert data.startswith(PNG_SIGNATURE)
    assert len(data) > 20_000
    width = int.from_bytes(data[16:20], "big")
    # 2x scale of a figure about 640 px wide.
    assert 1100 <= width <= 1500


def test_series_name_keeps_its_colour_across_panels():
    spec = time_series_figure(_contact_panels(100), title="x").to_dict()
    colour_of = {}
    for panel in spec["vconcat"]:
        lines = next(lay for lay in panel.get("layer", [panel])
                     if "color" in lay.get("encoding", {}))  # the series' layer
        scale = lines["encoding"]["color"]["scale"]
        for name, colour in zip(scale["domain"], scale["range"]):
            assert colour_of.setdefault(name, colour) == colour
    assert set(colour_of) == {"device", "proxy", "wall"}
    assert len(set(colour_of.values())) == 3


def test_scatter_svg_shows_titles_data_names_and_reference_line(tmp_path):
    tau = np.linspace(0.0, 1.0, 50)
    k_vc = 40.0
    chart = scatter_figure(
        [Series("VC", tau, tau / k_vc), Series("transparent", tau, 0 * tau)],
        x_title="contact torque [N m]",
        y_title="coordination error [rad]",
        title="Error vs torque",
        lines=[RefLine("slope 1/K_vc", slope=1 / k_vc)],
    )
    (svg,) = save_figure(chart, tmp_path / "scatter", formats=("svg",))
    text = _svg_text(svg)
    for expected in (
        "contact torque [N m]",
        "coordination error [rad]",
        "VC",
        "transparent",
        "slope 1/K_vc",
    ):
        assert expected in text


def test_heatmap_svg_shows_titles_boolean_legend_and_overlay(tmp_path):
    b = np.linspace(0.0, 2.0, 20)
    k = np.linspace(0.0, 3000.0, 15)
    passive = b[None, :] >= k[:, None] * 1e-3 / 2
    chart = heatmap_figure(
        b,
        k,
        passive,
        x_title="damping B [N m s/rad]",
        y_title="stiffness K [N m/rad]",
        title="Z-width",
        overlay_lines=[Series("B = K T / 2", k * 1e-3 / 2, k, dash=True)],
        bool_labels=("not passive", "passive"),
    )
    svg, png = save_figure(chart, tmp_path / "zwidth")
    text = _svg_text(svg)
    for expected in ("damping B [N m s/rad]", "stiffness K [N m/rad]", "passive", "B = K T / 2"):
        assert expected in text
    assert png.read_bytes().startswith(PNG_SIGNATURE)


def test_heatmap_rejects_z_of_wrong_shape():
    with pytest.raises(ValueError, match="z must have shape"):
        heatmap_figure(
            np.arange(3.0), np.arange(4.0), np.zeros((3, 4)), x_title="a", y_title="b", title="c"
        )


def test_save_creates_parent_directories_and_leaves_no_temp_files(tmp_path):
    chart = time_series_figure(_contact_panels(50), title="x")
    target = tmp_path / "a" / "b" / "fig"
    paths = save_figure(chart, target)
    assert [p.name for p in paths] == ["fig.svg", "fig.png"]
    assert sorted(p.name for p in target.parent.iterdir()) == ["fig.png", "fig.svg"]


@pytest.mark.parametrize("failing", ["vegalite_to_svg", "vegalite_to_png"])
def test_failed_conversion_leaves_no_partial_and_no_temp_file(tmp_path, monkeypatch, failing):
    chart = time_series_figure(_contact_panels(50), title="x")

    def boom(*args, **kwargs):
        raise RuntimeError("conversion failed")

    monkeypatch.setattr(figures.vl_convert, failing, boom)
    with pytest.raises(RuntimeError, match="conversion failed"):
        save_figure(chart, tmp_path / "fig")
    assert list(tmp_path.iterdir()) == []


def test_failed_conversion_keeps_previous_figure_untouched(tmp_path, monkeypatch):
    chart = time_series_figure(_contact_panels(50), title="x")
    svg, png = save_figure(chart, tmp_path / "fig")
    before = (svg.read_bytes(), png.read_bytes())

    def boom(*args, **kwargs):
        raise RuntimeError("conversion failed")

    monkeypatch.setattr(figures.vl_convert, "vegalite_to_png", boom)
    with pytest.raises(RuntimeError):
        save_figure(chart, tmp_path / "fig")
    assert (svg.read_bytes(), png.read_bytes()) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fig.png", "fig.svg"]


def test_failed_write_removes_its_temp_file(tmp_path, monkeypatch):
    chart = time_series_figure(_contact_panels(50), title="x")

    def failing_replace(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(figures.os, "replace", failing_replace)
    with pytest.raises(OSError, match="disk full"):
        save_figure(chart, tmp_path / "fig", formats=("svg",))
    assert list(tmp_path.iterdir()) == []


def _series_cases():
    rng = np.random.default_rng(1)
    t = np.arange(8000) * 1e-3
    spiky = rng.standard_normal(t.size)
    spiky[1234] = 50.0
    spiky[6789] = -40.0
    yield "noise with spikes", t, spiky
    yield "sine", t, np.sin(2 * np.pi * 3 * t)
    yield "step", t, (t > 4.0).astype(float)
    t_odd = np.sort(rng.uniform(0, 8, 12_345))
    yield "uneven", t_odd, np.cumsum(rng.standard_normal(t_odd.size))


@pytest.mark.parametrize(("label", "t", "y"), list(_series_cases()), ids=lambda v: str(v)[:12])
def test_decimation_keeps_global_min_and_max_and_time_order(label, t, y):
    td, yd = decimate_minmax(t, y, max_points=4000)
    assert td.size <= 4000
    assert yd.max() == y.max()
    assert yd.min() == y.min()
    assert td[0] == t[0] and td[-1] == t[-1]
    assert np.all(np.diff(td) >= 0)
    # every kept sample is an original sample
    idx = np.searchsorted(t, td)
    np.testing.assert_array_equal(y[idx], yd)


def test_decimation_leaves_short_series_unchanged():
    t = np.linspace(0, 1, 100)
    td, yd = decimate_minmax(t, t**2, max_points=4000)
    np.testing.assert_array_equal(td, t)
    np.testing.assert_array_equal(yd, t**2)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"name": "a", "t": np.arange(3.0), "y": np.arange(4.0)}, "same shape"),
        ({"name": "a", "t": np.arange(3.0), "y": np.array([0.0, np.nan, 1.0])}, "finite"),
        ({"name": "", "t": np.arange(3.0), "y": np.arange(3.0)}, "name"),
        ({"name": "a", "t": np.zeros((2, 2)), "y": np.zeros((2, 2))}, "1-D"),
    ],
)
def test_series_rejects_bad_input_naming_the_argument(kwargs, match):
    with pytest.raises(ValueError, match=match):
        Series(**kwargs)


def test_save_rejects_unknown_format(tmp_path):
    chart = time_series_figure(_contact_panels(20), title="x")
    with pytest.raises(ValueError, match="formats"):
        save_figure(chart, tmp_path / "fig", formats=("pdf",))


def test_long_three_panel_figure_renders_fast_and_small(tmp_path):
    """3 panels x 2 series x 8000 points (an 8 s log at 1 kHz) after decimation."""
    t = np.arange(8000) * 1e-3
    rng = np.random.default_rng(0)
    panels = [
        Panel(
            f"angle, joint {k + 1} [rad]",
            [
                Series("device", t, np.sin(t * (k + 1)) + 0.01 * rng.standard_normal(t.size)),
                Series("proxy", t, np.cos(t * (k + 1)), dash=True),
            ],
        )
        for k in range(3)
    ]
    save_figure(time_series_figure(panels, title="warm-up"), tmp_path / "warm", formats=("svg",))
    svg, png = save_figure(time_series_figure(panels, title="long log"), tmp_path / "long")
    assert svg.stat().st_size < 1_500_000
    assert png.read_bytes().startswith(PNG_SIGNATURE)


def test_time_series_draws_reference_lines_and_shaded_phases(tmp_path):
    """A panel's rules are labelled lines at their value, the shaded phases a legend of their
    own, a strip phase a band along the top; the rendered SVG shows every label, and the spec
    holds the rules' values and the phases' intervals (what the figure claims to draw)."""
    t = np.linspace(0.0, 4.0, 400)
    panels = [Panel("angle q0 [rad]", [Series("device", t, np.sin(t))],
                    rules=[("wall at 0.75 rad", 0.75)]),
              Panel("device torque 0 [N m]", [Series("applied", t, 0.1 * np.cos(t))],
                    rules=[("torque limit +0.12 N m", 0.12), ("−0.12 N m", -0.12)])]
    shade = [(1.0, 2.0, "in contact"), (1.2, 1.8, "steady window (measured)"),
             (1.1, 1.5, "motor saturated", "strip")]
    chart = time_series_figure(panels, title="phases", shade=shade)
    spec = chart.to_dict()
    text = str(spec)
    for v in ("0.75", "0.12", "-0.12"):
        assert f"'y': {v}" in text
    assert "'x': 1.2, 'x2': 1.8, 'phase': 'steady window (measured)'" in text
    assert "'y2': {'value': 9}" in text  # the strip
    svg, _ = save_figure(chart, tmp_path / "phases")
    words = _svg_text(svg)
    for label in ("wall at 0.75 rad", "torque limit +0.12 N m", "−0.12 N m", "in contact",
                  "steady window (measured)", "motor saturated", "phase"):
        assert label in words, label
    with pytest.raises(ValueError, match="rule"):
        Panel("x [m]", [Series("a", t, t)], rules=[("bad", float("nan"))])
    with pytest.raises(ValueError, match="shade"):
        time_series_figure(panels, title="x", shade=[(2.0, 1.0, "backwards")])
