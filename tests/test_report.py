"""analyze(): report files, verdicts, and the time budget."""

import json
import time

import pytest

from analysis.report import analyze
from vtc_drake.scenarios import contact_task


@pytest.mark.slow
def test_analyze_contact_task_writes_html_and_json_within_30_s(tmp_path):
    t0 = time.perf_counter()
    d = analyze(contact_task("vc"), tmp_path)
    wall = time.perf_counter() - t0
    assert wall < 30.0
    html = (tmp_path / "report.html").read_text()
    data = json.loads((tmp_path / "report.json").read_text())
    assert data["verdicts"] == d["verdicts"]
    assert html.index("Verdicts") < html.index("Stability") < html.index("Passivity")
    assert html.count("<svg") >= 3
    assert d["verdicts"]["loop stable (spectral radius < 1)"]
    assert d["verdicts"]["human port passive (lifted, N=16)"]
    assert d["equilibrium"]["residual_discrete"] < 1e-10
    assert not list(tmp_path.glob("*.tmp"))


@pytest.mark.slow
def test_analyze_pd_reports_non_passive_and_the_stiffness_boundary(tmp_path):
    d = analyze(contact_task("vc"), tmp_path, coupling="pd", robust=False)
    assert d["coupling"] == "pd"
    assert not d["verdicts"]["human port passive (lifted, N=16)"]
    assert 0.15 < d["human_stiffness_boundary"]["K_critical"] < 0.4
