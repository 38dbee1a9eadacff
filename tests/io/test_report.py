"""analyze(): report files, verdicts, and the time budget."""

import json

import pytest

from analysis.report import analyze
from vtc_drake.scenarios import contact_task


@pytest.mark.slow
def test_analyze_contact_task_writes_html_and_json(tmp_path):
    d = analyze(contact_task("vc"), tmp_path)
    html = (tmp_path / "report.html").read_text()
    data = json.loads((tmp_path / "report.json").read_text())
    assert data["verdicts"] == d["verdicts"]
    assert html.index("Verdicts") < html.index("Stability") < html.index("Passivity")
    assert html.count("<svg") >= 3
    assert d["verdicts"]["loop stable (spectral radius < 1)"]
    assert d["verdicts"]["human port passive (whole band, converged in N)"]
    assert d["verdict_sentences"][0].startswith("VC: stable")
    assert d["equilibrium"]["residual_discrete"] < 1e-10
    assert not list(tmp_path.glob("*.tmp"))


@pytest.mark.slow
def test_analyze_pd_reports_non_passive_and_every_stable_interval(tmp_path):
    d = analyze(contact_task("vc"), tmp_path, coupling="transparent", robust=False)
    assert d["coupling"] == "transparent"
    assert d["verdicts"]["human port passive (whole band, converged in N)"] is False
    holds = d["hand_stiffness"]["holds"]
    free = [h for h in holds if not h["in_contact"]]
    contact = [h for h in holds if h["in_contact"]]
    assert len(free) == 1 and len(contact) == 3
    assert len(free[0]["stable"]) == 1 and 0.15 < free[0]["stable"][0][1] < 0.4
    assert all(len(h["stable"]) == 2 for h in contact)  # stable again above a band
    assert "below the design thresholds" in " ".join(d["verdict_sentences"])
