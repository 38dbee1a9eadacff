"""Logs of the built-in runs, to check that a refactoring leaves them unchanged.

``python benchmarks/compare_logs.py dump DIR`` simulates each case below with the reference
(``backend="python"``) and the fast diagram and saves every logged signal to ``DIR`` (one
``.npz`` per case and backend); ``python benchmarks/compare_logs.py compare OLD NEW`` prints,
per file, the largest difference over all signals relative to ``1 + max |old|``. Run ``dump``
in a checkout before the change and in one after it (same machine, same packages).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from vtc_drake.scenarios import (  # noqa: E402
    contact_task,
    inertia_scaling,
    n_joint_contact_task,
    saturation,
)
from vtc_drake.loop.simulate import CSV_COLUMNS, simulate  # noqa: E402

CASES = {
    "contact_vc": lambda: contact_task("vc"),
    "contact_transparent": lambda: contact_task("transparent"),
    "inertia": inertia_scaling,
    "sat_aw": lambda: saturation(True),
    "sat_noaw": lambda: saturation(False),
    "planar7_vc": lambda: n_joint_contact_task(7, coupling="vc", duration=1.0),
    "planar7_transparent": lambda: n_joint_contact_task(7, coupling="transparent", duration=1.0),
}
SIGNALS = CSV_COLUMNS + ("proxy_energy", "contact", "wall_force")


def dump(out: Path, names) -> None:
    out.mkdir(parents=True, exist_ok=True)
    for name in names:
        s = CASES[name]()
        for backend in ("python", "fast"):
            r = simulate(s, backend=backend)
            data = {c: getattr(r, c) for c in SIGNALS}
            data.update({f"E_{k}": v for k, v in r.energy.items()})
            np.savez(out / f"{name}_{backend}.npz", **data)
            print(f"{name} {backend}: {r.wall_time:.2f} s", flush=True)


def compare(old: Path, new: Path) -> None:
    for f in sorted(new.glob("*.npz")):
        a, b = np.load(f), np.load(old / f.name)
        rel = {k: float(np.abs(a[k] - b[k]).max(initial=0.0) / (1.0 + np.abs(b[k]).max(initial=0.0)))
               for k in b.files}
        worst = max(rel, key=rel.get)
        print(f"{f.stem:20s} {rel[worst]:.2e}  ({worst})")


if __name__ == "__main__":
    if len(sys.argv) >= 3 and sys.argv[1] == "dump":
        dump(Path(sys.argv[2]), sys.argv[3:] or list(CASES))
    elif len(sys.argv) == 4 and sys.argv[1] == "compare":
        compare(Path(sys.argv[2]), Path(sys.argv[3]))
    else:
        raise SystemExit(__doc__)
