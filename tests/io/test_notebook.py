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
            charts += "image/png" in data
    printed = "".join(text)
    assert "steady error per unit contact torque" in printed
    assert "transparent + tank" in printed and "beyond the start" in printed
    assert "N m s/rad" in printed  # eq (2)'s margins, with their unit
    assert charts == 2  # the two figures render (as images: Altair's png renderer)
    assert (tmp_path / "out" / "walkthrough" / "vc" / "report.html").is_file()


def test_the_walkthrough_is_stored_with_its_outputs_and_stays_small():
    """The notebook in docs/ is stored executed (a reader sees what it prints and draws
    without running it): every code cell has its outputs, the figures are images (no
    megabytes of inline HTML), the file well under a megabyte."""
    nb = nbformat.read(NOTEBOOK, as_version=4)
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert code and all(c.get("outputs") for c in code)
    assert all(c.get("execution_count") for c in code)
    kinds = {k for c in code for o in c.outputs for k in o.get("data", {})}
    assert "image/png" in kinds and "text/html" not in kinds
    assert not [o for c in code for o in c.outputs if o.get("output_type") == "error"]
    printed = "".join(o.get("text", "") for c in code for o in c.outputs)
    assert "steady error per unit contact torque" in printed
    assert NOTEBOOK.stat().st_size < 1_000_000
