"""Shared fixtures: simulations are expensive, so each distinct run happens once per session."""

from __future__ import annotations

import functools

import pytest

from vtc_drake.scenarios import contact_task, saturation
from vtc_drake.simulate import simulate


@functools.lru_cache(maxsize=None)
def contact_run(kind: str, estimate_scale: float = 1.0, human_force: str = "estimated"):
    s = contact_task(kind)
    s.device.inertia_estimate_scale = estimate_scale
    s.coupling.human_force = human_force
    return simulate(s)


@functools.lru_cache(maxsize=None)
def saturation_run(antiwindup: bool):
    return simulate(saturation(antiwindup))


@pytest.fixture(scope="session")
def vc_contact():
    return contact_run("vc")


@pytest.fixture(scope="session")
def pd_contact():
    return contact_run("pd")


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
    ``analysis.stability.loop_crossovers``. Phase crossovers: interior sign changes of
    ``Im L`` with ``Re L < 0``, and θ = π when ``L(−1) < 0``."""
    import numpy as np

    from analysis.lmi import ss_freqresp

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
