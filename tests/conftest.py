"""Shared fixtures: simulations are expensive, so each distinct run happens once per session.

The tests are in tiers, one folder each, and every test carries its folder's marker
(``pytest -m unit`` ...): ``unit`` (oracles: physics identities, closed forms, independent
methods), ``equivalence`` (every way of building the loop against the reference), ``claims``
(the paper's claims, each once), ``io`` (files, the command line, reports, figures, browser).
"""

from __future__ import annotations

import functools

import pytest

from vtc_drake.scenarios import contact_task, saturation
from vtc_drake.loop.simulate import simulate

TIERS = ("unit", "equivalence", "claims", "io")


def pytest_collection_modifyitems(config, items):
    from pathlib import Path

    here = Path(__file__).parent
    for item in items:
        try:
            tier = Path(item.fspath).relative_to(here).parts[0]
        except ValueError:
            continue
        if tier in TIERS:
            item.add_marker(getattr(pytest.mark, tier))


@functools.lru_cache(maxsize=None)
def contact_run(kind: str, estimate_scale: float = 1.0, human_force: str = "estimated"):
    s = contact_task(kind)
    s.device.inertia_estimate_scale = estimate_scale
    if human_force != "estimated":
        s.coupling.human_force = human_force
    return simulate(s)


@functools.lru_cache(maxsize=None)
def saturation_run(antiwindup: bool):
    return simulate(saturation(antiwindup))


@pytest.fixture(scope="session")
def outputs(tmp_path_factory):
    """Each ``diagrams/`` script's ``run(out, quick=True)``, once per session (the claims tier
    checks their numbers, the io tier their files)."""
    from vtc_drake.studies.reproduce import EXPERIMENTS, load_experiment

    root = tmp_path_factory.mktemp("diagrams")
    return {name: (root / name, load_experiment(name).run(root / name, quick=True))
            for name in EXPERIMENTS}


def measured(outputs, name):
    """The JSON a script wrote (its measured numbers)."""
    import json

    out, _ = outputs[name]
    return json.loads((out / f"{name}.json").read_text())


@pytest.fixture(scope="session")
def vc_contact():
    return contact_run("vc")


@pytest.fixture(scope="session")
def tc_contact():
    return contact_run("transparent")


# ---------------------------------------------------------------- browser tests

CHROMIUM = "/usr/bin/chromium"

#: JavaScript: walk meshcat's scene tree by path without creating nodes
#: (``viewer.scene_tree.find()`` creates missing ones); null if a name is missing.
FIND_NODE_JS = """
(path) => {
  let node = viewer.scene_tree;
  for (const name of path) {
    if (!node.children || !(name in node.children)) return null;
    node = node.children[name];
  }
  return node;
}
"""

#: JavaScript statements for a ``(findSrc) => {...}`` page function: ``find`` (FIND_NODE_JS,
#: passed as source), ``meshes(node)`` (meshes below a node) and ``worldX(path)`` (a node's
#: world position).
SCENE_HELPERS_JS = """
  const find = eval(findSrc);
  const meshes = (node) => {
    let n = 0;
    if (node) node.object.traverse((o) => { if (o.isMesh) n += 1; });
    return n;
  };
  const worldX = (path) => {
    const node = find(path);
    node.object.updateMatrixWorld(true);
    return node.object.matrixWorld.elements.slice(12, 15);
  };
"""


def launch_chromium(pw):
    """Headless Debian Chromium through Playwright (never a downloaded browser); skips the
    test when Chromium is not installed (``apt-get install -y chromium``)."""
    import shutil
    from pathlib import Path

    executable = CHROMIUM if Path(CHROMIUM).exists() else shutil.which("chromium")
    if executable is None:
        pytest.skip(f"Chromium not found at {CHROMIUM} (apt-get install -y chromium)")
    return pw.chromium.launch(
        executable_path=executable, headless=True,
        args=["--no-sandbox", "--disable-gpu", "--disable-background-networking",
              "--disable-component-update"])


def brute_force_crossover_counts(L, n: int = 100_001) -> tuple[int, int]:
    """Phase and gain crossovers of a discrete SISO state-space loop counted on a plain
    ``n``-point grid of θ ∈ [1e-6, π] (no refinement): the oracle for
    ``analysis.lti.stability.loop_crossovers``. Phase crossovers: interior sign changes of
    ``Im L`` with ``Re L < 0``, and θ = π when ``L(−1) < 0``."""
    import numpy as np

    from analysis.lti.lmi import ss_freqresp

    A, B, C, D = (np.asarray(x, float) for x in (L.A, L.B, L.C, L.D))
    theta = np.linspace(1e-6, np.pi, n)
    h = ss_freqresp(A, B, C, D, np.exp(1j * theta))[:, 0, 0]
    flips = np.flatnonzero(np.sign(h.imag[:-2]) != np.sign(h.imag[1:-1]))
    n_pc = int(np.sum(h.real[flips] < 0)) + int(h.real[-1] < 0)
    n_gc = int(np.sum(np.sign(np.abs(h[:-1]) - 1) != np.sign(np.abs(h[1:]) - 1)))
    return n_pc, n_gc


def dominant_mode(y, T, skip, dec):
    """AR(2) fit of decimated samples of a simulated signal: (rate 1/s, frequency rad/s) of its
    dominant mode, to compare with a linear model's prediction."""
    import numpy as np

    z = y[skip::dec]
    Y = np.column_stack([z[1:-1], z[:-2]])
    a = np.linalg.lstsq(Y, z[2:], rcond=None)[0]
    r = np.roots([1.0, -a[0], -a[1]])
    r = r[np.argmax(np.abs(r))]
    return np.log(abs(r)) / (dec * T), abs(np.angle(r)) / (dec * T)
