"""The README's Python blocks run as written, in order, in one fresh namespace (what a user
pasting them into a session gets)."""

from __future__ import annotations

import re
from pathlib import Path

README = Path(__file__).resolve().parents[2] / "README.md"


def test_the_readmes_python_blocks_run_as_written(tmp_path, monkeypatch):
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)
    assert len(blocks) >= 2
    monkeypatch.chdir(tmp_path)
    namespace: dict = {"__name__": "__readme__"}
    for i, code in enumerate(blocks):
        exec(compile(code, f"README.md python block {i}", "exec"), namespace)  # noqa: S102
    assert namespace["r"].status == "complete"
    assert namespace["tau"].shape == (2,) and (namespace["tau"] == namespace["tau"]).all()


def test_the_readmes_claims_table_is_the_one_run_in_docs_claims_json():
    """The README's results table is ``claims_markdown`` of ``docs/claims.json`` (one full
    ``vtc reproduce``, every row holding), so its numbers come from one run."""
    import json

    from vtc_drake.reproduce import EXPERIMENTS, claims_markdown

    claims = json.loads((README.parent / "docs" / "claims.json").read_text())
    assert claims["quick"] is False and claims["provenance"]["commit"]
    assert set(claims["experiments"]) == set(EXPERIMENTS)
    assert claims_markdown(claims) in README.read_text()
    assert all(r["holds"] for r in claims["claims"])
