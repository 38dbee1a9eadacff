"""The repository's own references resolve: no file names a document the repository lacks
(a user who clones it has only what is in it), and every ``docs/...md`` named exists."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SOURCES = [p for d in ("vtc_drake", "analysis", "diagrams", "benchmarks", "tests", "docs")
           for p in (ROOT / d).rglob("*") if p.suffix in (".py", ".md", ".ipynb", ".j2")]
SOURCES.append(ROOT / "README.md")


def test_no_reference_to_a_document_the_repository_lacks():
    bad = []
    for p in SOURCES:
        if p == Path(__file__):
            continue
        text = p.read_text(errors="replace")
        if "MATH" + ".md" in text:
            bad.append(f"{p.relative_to(ROOT)}: names the shared MATH" ".md")
        for doc in set(re.findall(r"\bdocs/[\w./-]+\.(?:md|ipynb|json)", text)):
            if not (ROOT / doc).exists():
                bad.append(f"{p.relative_to(ROOT)}: {doc} does not exist")
    assert not bad, bad


def test_every_test_file_and_test_named_exists():
    """A ``tests/....py`` path (and a ``::test_name`` after it) named in the code, the docs or
    the README is there: a moved or renamed test leaves no dangling pointer."""
    bad = []
    for p in SOURCES:
        text = p.read_text(errors="replace")
        for path, name in set(re.findall(r"\b(tests/[\w/]+\.py)(?:::(\w+))?", text)):
            f = ROOT / path
            if not f.is_file():
                bad.append(f"{p.relative_to(ROOT)}: {path} does not exist")
            elif name and not re.search(rf"^\s*def {name}\b", f.read_text(), flags=re.M):
                bad.append(f"{p.relative_to(ROOT)}: {path}::{name} does not exist")
    assert not bad, bad
