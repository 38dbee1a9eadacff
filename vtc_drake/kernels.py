"""The compiled copy of :mod:`vtc_drake.equations` (one source, two scalar types), and the
compiled model terms of the arms: the code a 1 kHz haptic servo runs.

:mod:`vtc_drake.equations` is loaded a second time from its own file under the name
``vtc_drake._equations_compiled`` and ``numba.jit_module`` compiles every function in it (its
flag ``COMPILED`` is then True): the functions of this module with the names of that one
(:func:`npmi`, :func:`coupling_work`, :func:`servo_tick`, ...) are those compiled functions,
on float arrays. :func:`impl` gives the copy for a dtype: this one for floats, the plain one for
object arrays (AutoDiffXd). The model terms below (the planar chain's ``M(q), ∂M/∂q`` and the
kinematic tree's) are float kernels of the models in :mod:`vtc_drake.dynamics`.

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
from numba import njit

from vtc_drake import equations as _plain

__all__ = [
    "TREE_COLUMNS",
    "chain_forward_dynamics",
    "chain_tables_terms",
    "compiled",
    "impl",
    "servo_tick_chains",
    "tree_terms",
]

_jit = njit(cache=True)


def _load_compiled():
    name = "vtc_drake._equations_compiled"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, _plain.__file__)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)  # its last lines call numba.jit_module
    return mod


#: :mod:`vtc_drake.equations` compiled
compiled = _load_compiled()


def impl(*arrays):
    """The copy of :mod:`vtc_drake.equations` for these arrays: compiled when all are float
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
mm, mv, rate_and_coriolis, solve, solve_vec = (compiled.mm, compiled.mv,
                                               compiled.rate_and_coriolis, compiled.solve,
                                               compiled.solve_vec)
servo_tick = compiled.servo_tick


chain_terms = compiled.chain_terms


@_jit
def chain_tables_terms(tables, q):
    """:func:`chain_terms` from the packed tables ``[W, T, Tᵀ, M_I, WD[0..n−1]]``."""
    return chain_terms(tables[0], tables[1], tables[2], tables[3], tables[4:], q)


@_jit
def chain_forward_dynamics(tables, q, v, tau):
    """``M(q)^{-1} (τ − C(q, v) v)`` of a planar chain (the device's forward dynamics)."""
    M, dM = chain_tables_terms(tables, q)
    _, C = rate_and_coriolis(dM, v)
    return solve_vec(M, tau - mv(C, v))


TREE_COLUMNS = compiled.TREE_COLUMNS
tree_terms = compiled.tree_terms


@_jit
def servo_tick_chains(opts, mats, b_obs, walls, at, chain1, chain2, x, q1, v1, F_in,
                      tau_applied):
    """:func:`servo_tick` for a planar-chain device estimate and proxy given by their packed
    tables (:func:`chain_tables_terms`), the model terms computed in the same compiled call."""
    n = q1.shape[0]
    M1, dM1 = chain_tables_terms(chain1, q1)
    M2, dM2 = chain_tables_terms(chain2, x[at[S_Q] : at[S_Q] + n].copy())
    return servo_tick(opts, mats, b_obs, walls, at, x, q1, v1, F_in, tau_applied, M1, dM1, M2,
                      dM2)
