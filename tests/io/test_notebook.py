"""The walkthrough notebook (docs/walkthrough.ipynb) runs as written: executed headless with
nbclient in a fresh kernel, in a temporary folder; no cell may raise, and what it prints is
what the package says (the same numbers recomputed here would be the code under test, so the
checks are on the cells' own outputs)."""

from __future__ import annotations

from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")

NOTEBOOK = Path(__file__).resolve().parents[2] / "docs" / "walkthrough.ipynb"


@pytest.mark.slow
def test_the_walkthrough_notebook_runs_as_written(tmp_path):
    nb = nbformat.read(NOTEBOOK, as_version=4)
    client = nbclient.NotebookClient(nb, timeout=600, kernel_name="python3",
                                     resources={"metadata": {"path": str(tmp_path)}})
    client.execute()  # raises CellExecutionError on any failing cell
    text = []
    charts = 0
    for cell in nb.cells:
        for out in cell.get("outputs", []):
            text.append(out.get("text", ""))
            data = out.get("data", {})
            charts += "vega" in data.get("text/html", "") or any("vegalite" in k for k in data)
    printed = "".join(text)
    assert "steady error per unit contact torque" in printed
    assert "transparent + tank" in printed and "beyond the start" in printed
    assert charts == 2  # the two figures render (Altair's Vega-Lite in HTML)
    assert (tmp_path / "out" / "walkthrough" / "vc" / "report.html").is_file()
