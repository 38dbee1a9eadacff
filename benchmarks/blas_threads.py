"""The cost of BLAS threads on this project's small matrices: the time of an 8x8 matrix
exponential and of a 40x40 eigenvalue problem (the sizes of one hand-stiffness evaluation)
with 1 and with 2 OpenBLAS threads, each in a fresh process (the variable must be set before
numpy loads). ``vtc_drake`` sets one thread unless the user has chosen.

    python benchmarks/blas_threads.py [--repeat 500]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

CHILD = r"""
import time, numpy as np
from scipy.linalg import expm
rng = np.random.default_rng(0)
A, E = rng.random((8, 8)) * 1e-3, rng.random((40, 40))
def t(f, n):
    f(); t0 = time.perf_counter()
    for _ in range(n): f()
    return (time.perf_counter() - t0) / n * 1e6
n = int(__import__("sys").argv[1])
print(t(lambda: expm(A), n), t(lambda: np.linalg.eigvals(E), n))
"""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=500)
    a = ap.parse_args()
    out = {}
    for threads in ("1", "2"):
        env = {**os.environ, "OPENBLAS_NUM_THREADS": threads, "OMP_NUM_THREADS": threads}
        r = subprocess.run([sys.executable, "-c", CHILD, str(a.repeat)], env=env,
                           capture_output=True, text=True, check=True)
        e, g = map(float, r.stdout.split())
        out[threads] = {"expm_8x8_us": e, "eigvals_40x40_us": g}
        print(f"{threads} BLAS thread(s): expm 8x8 {e:.1f} µs, eigvals 40x40 {g:.1f} µs")
    print(json.dumps(out))


if __name__ == "__main__":
    main()
