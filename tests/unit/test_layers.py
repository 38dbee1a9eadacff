"""The architecture as checks: the layers contract (import-linter, function-level imports
included), no private name crossing a module, and functions short enough to read."""

import ast
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.unit

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("vtc_drake", "analysis")


def _modules():
    for pkg in PACKAGES:
        yield from sorted((ROOT / pkg).rglob("*.py"))


def _lint_imports() -> str:
    exe = Path(sys.executable).with_name("lint-imports")
    return str(exe) if exe.exists() else shutil.which("lint-imports")


def test_the_layers_contract_is_kept():
    """pyproject.toml's [tool.importlinter]: each layer imports only the layers below it, and
    no two modules of a layer import each other in a cycle."""
    exe = _lint_imports()
    assert exe, "import-linter is a test dependency (pip install -e '.[test]')"
    r = subprocess.run([exe, "--no-cache"], cwd=ROOT, capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-2000:]
    assert "broken" not in r.stdout.lower().replace("0 broken", "")


def test_the_contract_names_every_package_of_the_tree():
    """A new module or folder of either package is placed in a layer, not left outside the
    contract (a folder of data, without ``__init__.py``, is not a package)."""
    import tomllib

    conf = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["importlinter"]
    named = {m.strip() for line in conf["contracts"][0]["layers"] for m in line.split("|")}
    outside = []
    for pkg in PACKAGES:
        for child in sorted((ROOT / pkg).iterdir()):
            is_pkg = child.is_dir() and (child / "__init__.py").exists()
            is_mod = child.suffix == ".py" and child.name != "__init__.py"
            if (is_pkg or is_mod) and f"{pkg}.{child.stem}" not in named:
                outside.append(f"{pkg}.{child.stem}")
    assert not outside, f"in no layer of the contract: {outside}"


def test_no_private_name_is_imported_across_modules():
    bad = []
    for path in _modules():
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module and \
                    node.module.split(".")[0] in PACKAGES:
                bad += [f"{path.relative_to(ROOT)}:{node.lineno} from {node.module} import "
                        f"{a.name}" for a in node.names
                        if a.name.startswith("_") and not a.name.startswith("__")]
                if any(part.startswith("_") and not part.startswith("__")
                       for part in node.module.split(".")):
                    bad.append(f"{path.relative_to(ROOT)}:{node.lineno} from {node.module}")
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize("folder,limit", [("vtc_drake", 120), ("analysis", 120),
                                          ("analysis/report", 80)])
def test_no_function_is_too_long_to_read(folder, limit):
    """Every function (a TemplateSystem definition's class body counts in its function) at
    most ``limit`` lines."""
    long = []
    for path in sorted((ROOT / folder).rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = node.end_lineno - node.lineno + 1
                if n > limit:
                    long.append(f"{path.relative_to(ROOT)}:{node.lineno} {node.name} ({n} lines)")
    assert not long, "\n".join(long)
