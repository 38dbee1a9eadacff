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


ROLE = re.compile(r":(func|class|meth|mod|attr|data|obj|exc):`~?([\w.]+)`")


def _has_instance_attr(cls, name: str) -> bool:
    import dataclasses
    import inspect

    if dataclasses.is_dataclass(cls) and name in {f.name for f in dataclasses.fields(cls)}:
        return True
    try:
        src = inspect.getsource(cls)
    except (OSError, TypeError):
        return False
    return bool(re.search(rf"self\.{name}\s*(:[^=]*)?=", src))


def _resolve(name: str, modname: str) -> bool:
    """Whether a docstring's cross-reference names something that exists: a dotted path, a
    name of its own module, a method of one of its classes, a builtin, or an instance
    attribute (``self.x = ...`` or a dataclass field) of the named class (or, unqualified,
    of one of the module's classes)."""
    import builtins
    import importlib
    import inspect

    parts = name.split(".")
    if len(parts) == 1 and hasattr(builtins, name):
        return True
    here = importlib.import_module(modname)
    starts = [(importlib.import_module(".".join(parts[:i])), parts[i:])
              for i in range(len(parts), 0, -1)
              if _importable(".".join(parts[:i]))] + [(here, parts)]
    for obj, rest in starts:
        for k, p in enumerate(rest):
            if hasattr(obj, p):
                obj = getattr(obj, p)
                continue
            if k == len(rest) - 1 and inspect.isclass(obj) and _has_instance_attr(obj, p):
                return True
            break
        else:
            return True
    classes = [v for v in vars(here).values() if inspect.isclass(v)]
    return len(parts) == 1 and any(hasattr(c, name) or _has_instance_attr(c, name)
                                   for c in classes)


def _importable(mod: str) -> bool:
    import importlib

    try:
        importlib.import_module(mod)
        return True
    except ImportError:
        return False


def test_every_docstring_cross_reference_resolves():
    """``:func:`…```, ``:class:`…``` and the like in the packages' docstrings name objects
    that exist (what Sphinx's nitpicky mode would check), so a rename cannot leave one
    behind."""
    bad = []
    for pkg in ("vtc_drake", "analysis"):
        for f in sorted((ROOT / pkg).rglob("*.py")):
            mod = ".".join(f.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__")
            for role, name in set(ROLE.findall(f.read_text())):
                if not _resolve(name, mod):
                    bad.append(f"{f.relative_to(ROOT)}: :{role}:`{name}`")
    assert not bad, bad
