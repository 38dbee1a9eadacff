"""Shared fixtures: simulations are expensive, so each distinct run happens once per session.

The tests are in tiers, one folder each, and every test carries its folder's marker
(``pytest -m unit`` ...): ``unit`` (oracles: physics identities, closed forms, independent
methods), ``equivalence`` (every way of building the loop against the reference), ``claims``
(the paper's claims, each once), ``io`` (files, the command line, reports, figures, browser).
"""

from __future__ import annotations

import functools
from pathlib import Path

import pytest

from vtc_drake.scenarios import contact_task, saturation
from vtc_drake.loop.simulate import simulate

TIERS = ("unit", "equivalence", "claims", "io")


def pytest_collection_modifyitems(config, items):
    here = Path(__file__).parent
    for item in items:
        try:
            tier = Path(item.fspath).relative_to(here).parts[0]
        except ValueError:
            continue
        if tier in TIERS:
            item.add_marker(getattr(pytest.mark, tier))
    if hasattr(config, "workerinput"):  # a worker of ``pytest -n 2``: every worker alike
        items.sort(key=lambda item: _UNIT_ORDER.get(_unit(item.nodeid), 1))


# ---------------------------------------------------------------- pytest -n 2 (pytest-xdist)
#
# The README's command runs the suite on two workers (``-n 2``). The work is handed out a
# unit at a time (:func:`pytest_xdist_make_scheduler`), a unit being a test file, whose tests
# then run in order on one worker with its module fixtures made once, but for two units:
#
# * SHARED_RUNS, the files that read the session's two most expensive runs (``outputs``, the
#   experiments in this process, and the installed wheel's ``vtc reproduce``,
#   ``tests/io/test_install.py``), one unit, on one worker, handed out first (the longest);
# * TIMED, the tests that measure the wall clock (real-time loops, a browser on a live run),
#   one unit, handed out last, and each runs while the other worker runs no test
#   (:class:`_TestSlots`), as in a serial run.

SHARED_RUNS = ("tests/claims/test_paper_claims.py", "tests/io/test_install.py",
               "tests/io/test_reproduce.py")

#: test ids whole, so that tests/unit/test_references.py finds a renamed one
TIMED = (
    "tests/io/test_device_io.py::test_in_real_time_the_timing_is_measured_and_a_silent_servo_trips_the_watchdog",  # noqa: E501
    "tests/io/test_device_io.py::test_the_serve_and_device_commands_talk_across_processes",
    "tests/io/test_play.py",  # a file: each of its tests
)

_UNIT_ORDER = {"shared runs": 0, "timed": 2}  # every other unit: 1, in the files' order


def _unit(nodeid: str) -> str:
    """The unit of work of a test under ``-n 2``: its file, "shared runs" or "timed"."""
    path = nodeid.split("::", 1)[0]
    if path in SHARED_RUNS:
        return "shared runs"
    if path in TIMED or nodeid.split("[", 1)[0] in TIMED:
        return "timed"
    return path


@pytest.hookimpl(optionalhook=True)
def pytest_xdist_make_scheduler(config, log):
    """``-n 2`` (xdist's default ``--dist load``): the units of :func:`_unit`, in the order of
    the workers' collection (:func:`pytest_collection_modifyitems`), each given whole to the
    next worker with at most two tests left. Another ``--dist`` is xdist's own."""
    if config.getvalue("dist") != "load":
        return None
    from xdist.scheduler import LoadScopeScheduling

    class Units(LoadScopeScheduling):
        def _split_scope(self, nodeid: str) -> str:
            return _unit(nodeid)

    config.option.loadscopereorder = False  # the collection's order, not by size
    return Units(config, log)


class _TestSlots:
    """Which worker of ``pytest -n N`` may run a test, by two ``flock`` files in the folder the
    workers' temporary folders are in: an ordinary test holds the room shared; a timed one
    (:data:`TIMED`) holds it alone, so it starts once the test running on each other worker
    has ended and no other worker starts one before it has ended. It waits at the gate in
    front of the room, which an ordinary test passes only to enter, so none starts while a
    timed one waits. Consecutive timed tests keep the room between them."""

    def __init__(self, folder: Path):
        self.gate = open(folder / "vtc-tests-gate.lock", "a+")  # noqa: SIM115
        self.room = open(folder / "vtc-tests-room.lock", "a+")  # noqa: SIM115
        self.held: str | None = None

    def enter(self, timed: bool) -> None:
        import fcntl

        if self.held == "alone" and timed:
            return
        fcntl.flock(self.gate, fcntl.LOCK_EX)
        if timed:
            fcntl.flock(self.room, fcntl.LOCK_EX)
            self.held = "alone"  # the gate kept until it leaves
            return
        try:
            fcntl.flock(self.room, fcntl.LOCK_SH)
        finally:
            fcntl.flock(self.gate, fcntl.LOCK_UN)
        self.held = "shared"

    def leave(self) -> None:
        import fcntl

        fcntl.flock(self.room, fcntl.LOCK_UN)
        if self.held == "alone":
            fcntl.flock(self.gate, fcntl.LOCK_UN)
        self.held = None

    def close(self) -> None:
        self.gate.close()
        self.room.close()


_SLOTS = pytest.StashKey[_TestSlots]()


def pytest_configure(config):
    basetemp = getattr(config.option, "basetemp", None)
    if hasattr(config, "workerinput") and basetemp:  # xdist gives each worker BASE/popen-gwN
        try:
            import fcntl  # noqa: F401
        except ImportError:  # not POSIX: no slots
            return
        config.stash[_SLOTS] = _TestSlots(Path(basetemp).parent)


def pytest_unconfigure(config):
    slots = config.stash.get(_SLOTS, None)
    if slots is not None:
        slots.close()


@pytest.hookimpl(wrapper=True)
def pytest_runtest_protocol(item, nextitem):
    slots = item.config.stash.get(_SLOTS, None)
    if slots is None:  # not a worker of ``pytest -n N``
        return (yield)
    timed = _unit(item.nodeid) == "timed"
    slots.enter(timed)
    try:
        return (yield)
    finally:
        if not (timed and nextitem is not None and _unit(nextitem.nodeid) == "timed"):
            slots.leave()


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
