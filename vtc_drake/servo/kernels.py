"""The compiled copy of :mod:`vtc_drake.servo.equations` (one source, two scalar types), and the
compiled model terms of the arms: the code a 1 kHz haptic servo runs.

:mod:`vtc_drake.servo.equations` is loaded a second time from its own file under the name
``vtc_drake._equations_compiled`` and ``numba.jit_module`` compiles every function in it (its
flag ``COMPILED`` is then True): the functions of this module with the names of that one
(:func:`npmi`, :func:`coupling_work`, :func:`servo_tick`, :func:`chain_tables_terms`,
:func:`tree_terms`, ...) are those compiled functions, on float arrays. :func:`impl` gives the
copy for a dtype: this one for floats, the plain one for object arrays (AutoDiffXd).

Compiled code is cached on disk (``cache=True``, in ``vtc_drake/__pycache__``): the first
simulation in a fresh checkout spends about 20 s compiling, later processes load the cache.
Unless numba is already imported or ``NUMBA_OPT`` is set, this module sets ``NUMBA_OPT=2``:
it halves that compile time (LLVM's -O3 took 35 s here) and the kernels run as fast.
"""

from __future__ import annotations

import importlib.util
import os
import sys

if "numba" not in sys.modules:
    os.environ.setdefault("NUMBA_OPT", "2")

import numpy as np

from vtc_drake.servo import equations as _plain

__all__ = [
    "compiled",
    "impl",
]


def _load_compiled():
    name = "vtc_drake._equations_compiled"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, _plain.__file__)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)  # its last lines call numba.jit_module
    return mod


#: :mod:`vtc_drake.servo.equations` compiled
compiled = _load_compiled()


def cache_is_warm() -> bool:
    """Whether numba's disk cache holds the servo tick for this Python, newer than the
    equations' source (else the first simulation compiles the kernels, ~30 s)."""
    from pathlib import Path

    src = Path(_plain.__file__)
    tag = f"py{sys.version_info.major}{sys.version_info.minor}"
    caches = list((src.parent / "__pycache__").glob(f"equations.servo_tick-*.{tag}.nbi"))
    return bool(caches) and max(c.stat().st_mtime for c in caches) >= src.stat().st_mtime


def impl(*arrays):
    """The copy of :mod:`vtc_drake.servo.equations` for these arrays: compiled when all are float
    (or int/bool), plain for object arrays (AutoDiffXd)."""
    for a in arrays:
        if np.asarray(a).dtype == object:
            return _plain
    return compiled


# the compiled equations under their own names (kernels.npmi, kernels.servo_tick, ...)
for _name in dir(compiled):
    _obj = getattr(compiled, _name)
    if not _name.startswith("__") and (callable(_obj) or _name.isupper()):
        globals().setdefault(_name, _obj)
        if callable(_obj) and not _name.startswith("_"):
            __all__.append(_name)
del _name, _obj
# nothing is compiled in this file: numba's disk cache is invalidated by the source file of
# the cached function only, so a function here calling into vtc_drake/servo/equations.py would keep
# running a stale copy of it after that file changed. Everything compiled lives there.
