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


#: the float table of :func:`tree_terms`: one row per body, parents before children, columns
#: ``R_PF (9, row-major), p_PF (3), axis (3), R_MB (9), p_MB (3), mass, com in B (3),
#: rotational inertia about the com in B (9)``; a weld's fixed ``X_FM`` is folded into ``X_PF``
TREE_COLUMNS = 40


@_jit
def _axis_rotation(a, th, R):
    """``R`` ← the rotation by ``th`` about the unit axis ``a`` (Rodrigues)."""
    c, s = np.cos(th), np.sin(th)
    t = 1.0 - c
    R[0, 0] = c + t * a[0] * a[0]
    R[1, 1] = c + t * a[1] * a[1]
    R[2, 2] = c + t * a[2] * a[2]
    R[0, 1] = t * a[0] * a[1] - s * a[2]
    R[1, 0] = t * a[0] * a[1] + s * a[2]
    R[0, 2] = t * a[0] * a[2] + s * a[1]
    R[2, 0] = t * a[0] * a[2] - s * a[1]
    R[1, 2] = t * a[1] * a[2] - s * a[0]
    R[2, 1] = t * a[1] * a[2] + s * a[0]


@_jit
def _rot_mul(A, B, out):
    """``out`` ← ``A @ B`` for 3×3 matrices (``B`` may be a row of 9 in row-major order)."""
    for x in range(3):
        for y in range(3):
            out[x, y] = A[x, 0] * B[0 * 3 + y] + A[x, 1] * B[3 + y] + A[x, 2] * B[6 + y]


@_jit
def _crm(s, m, out):
    """``out`` ← ``s ×ₘ m``: the spatial cross product of motion vectors ``[ω; v]``."""
    out[0] = s[1] * m[2] - s[2] * m[1]
    out[1] = s[2] * m[0] - s[0] * m[2]
    out[2] = s[0] * m[1] - s[1] * m[0]
    out[3] = s[1] * m[5] - s[2] * m[4] + s[4] * m[2] - s[5] * m[1]
    out[4] = s[2] * m[3] - s[0] * m[5] + s[5] * m[0] - s[3] * m[2]
    out[5] = s[0] * m[4] - s[1] * m[3] + s[3] * m[1] - s[4] * m[0]


@_jit
def _crf(s, f, out):
    """``out`` ← ``s ×_f f``: a motion vector ``[ω; v]`` crossing a force ``[n; f]``."""
    out[0] = s[1] * f[2] - s[2] * f[1] + s[4] * f[5] - s[5] * f[4]
    out[1] = s[2] * f[0] - s[0] * f[2] + s[5] * f[3] - s[3] * f[5]
    out[2] = s[0] * f[1] - s[1] * f[0] + s[3] * f[4] - s[4] * f[3]
    out[3] = s[1] * f[5] - s[2] * f[4]
    out[4] = s[2] * f[3] - s[0] * f[5]
    out[5] = s[0] * f[4] - s[1] * f[3]


@_jit
def _dot6(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3] + a[4] * b[4] + a[5] * b[5]


@_jit
def _mv6(A, x, out):
    for r in range(6):
        acc = 0.0
        for c in range(6):
            acc += A[r, c] * x[c]
        out[r] = acc


@_jit
def tree_terms(ti, anc, tf, q):
    """``(M(q), ∂M/∂q)`` of a fixed-base tree of revolute, prismatic and weld joints (a
    ``MultibodyPlant`` arm; tables from
    :meth:`~vtc_drake.dynamics.MultibodyManipulator.kernel_tables`).

    ``ti[i] = [parent row (−1: world), joint type (0 weld, 1 revolute, 2 prismatic), velocity
    index]``, ``anc[i, j] = 1`` when joint ``j`` moves body ``i``, ``tf``: :data:`TREE_COLUMNS`.
    In spatial vectors at the world origin (Featherstone's algebra), with ``S_j`` joint ``j``'s
    twist and ``I^C_j`` the composite inertia of what it moves, the composite-rigid-body form
    ``M_ab = S_aᵀ I^C_b S_b`` (``a`` an ancestor of ``b`` or ``b`` itself) differentiates in
    closed form: motion ``q_k`` carries the twists, forces and inertias it moves by
    ``S_k ×ₘ``, ``S_k ×_f`` and ``S_k ×_f I − I S_k ×ₘ``, so

    * ``∂M_ab/∂q_k = S_aᵀ (S_k ×_f I^C_b S_b)`` when ``a ⪯ k ≺ b``,
    * ``∂M_ab/∂q_k = S_aᵀ (S_k ×_f I^C_k S_b − I^C_k (S_k ×ₘ S_b))`` when ``a ⪯ b ⪯ k``,
    * and zero otherwise (``q_k`` moves all of the term rigidly, or none of it).
    """
    nb = ti.shape[0]
    n = q.shape[0]
    RW = np.empty((nb, 3, 3))
    pW = np.empty((nb, 3))
    S = np.zeros((n, 6))  # joint twists [ω; v at the world origin]
    row_of = np.empty(n, np.int64)
    RF = np.empty((3, 3))
    RM = np.empty((3, 3))
    Rq = np.empty((3, 3))
    RI = np.empty((3, 3))
    Iw = np.empty((3, 3))
    mcx = np.zeros((3, 3))  # m [c]×
    IC = np.zeros((n, 6, 6))
    for i in range(nb):
        par, typ, vi = ti[i, 0], ti[i, 1], ti[i, 2]
        row = tf[i]
        pF = np.empty(3)
        if par < 0:
            for x in range(3):
                for y in range(3):
                    RF[x, y] = row[3 * x + y]
                pF[x] = row[9 + x]
        else:
            _rot_mul(RW[par], row[0:9], RF)
            for x in range(3):
                pF[x] = pW[par, x] + (RW[par, x, 0] * row[9] + RW[par, x, 1] * row[10]
                                      + RW[par, x, 2] * row[11])
        a0 = RF[0, 0] * row[12] + RF[0, 1] * row[13] + RF[0, 2] * row[14]  # world axis
        a1 = RF[1, 0] * row[12] + RF[1, 1] * row[13] + RF[1, 2] * row[14]
        a2 = RF[2, 0] * row[12] + RF[2, 1] * row[13] + RF[2, 2] * row[14]
        if typ == 1:
            _axis_rotation(row[12:15], q[vi], Rq)
            _rot_mul(RF, Rq.ravel(), RM)
        else:
            RM[:, :] = RF
            if typ == 2:
                pF[0] += a0 * q[vi]
                pF[1] += a1 * q[vi]
                pF[2] += a2 * q[vi]
        if typ == 1:  # S = [w; p × w]
            S[vi, 0], S[vi, 1], S[vi, 2] = a0, a1, a2
            S[vi, 3] = pF[1] * a2 - pF[2] * a1
            S[vi, 4] = pF[2] * a0 - pF[0] * a2
            S[vi, 5] = pF[0] * a1 - pF[1] * a0
        elif typ == 2:  # S = [0; u]
            S[vi, 3], S[vi, 4], S[vi, 5] = a0, a1, a2
        if typ > 0:
            row_of[vi] = i
        _rot_mul(RM, row[15:24], RW[i])
        for x in range(3):
            pW[i, x] = pF[x] + RM[x, 0] * row[24] + RM[x, 1] * row[25] + RM[x, 2] * row[26]
        m = row[27]
        if m == 0.0:
            continue
        # the body's spatial inertia at the world origin, added to every joint that moves it
        c = np.empty(3)
        for x in range(3):
            c[x] = pW[i, x] + RW[i, x, 0] * row[28] + RW[i, x, 1] * row[29] \
                + RW[i, x, 2] * row[30]
        _rot_mul(RW[i], row[31:40], RI)
        for x in range(3):
            for y in range(3):
                Iw[x, y] = RI[x, 0] * RW[i, y, 0] + RI[x, 1] * RW[i, y, 1] \
                    + RI[x, 2] * RW[i, y, 2]
        cc = c[0] * c[0] + c[1] * c[1] + c[2] * c[2]
        mcx[0, 1], mcx[0, 2], mcx[1, 2] = -m * c[2], m * c[1], -m * c[0]
        mcx[1, 0], mcx[2, 0], mcx[2, 1] = m * c[2], -m * c[1], m * c[0]
        for j in range(n):
            if anc[i, j] == 0:
                continue
            G = IC[j]
            for x in range(3):  # [[I_c + m [c]×[c]×ᵀ, m [c]×], [m [c]×ᵀ, m 1]]
                for y in range(3):
                    G[x, y] += Iw[x, y] - m * c[x] * c[y]
                    G[x, 3 + y] += mcx[x, y]
                    G[3 + y, x] += mcx[x, y]
                G[x, x] += m * cc
                G[3 + x, 3 + x] += m
    # M_ab = S_aᵀ I^C_b S_b for a ⪯ b (joint a moves joint b's body: anc[row of b, a])
    M = np.zeros((n, n))
    F = np.empty((n, 6))
    for b in range(n):
        _mv6(IC[b], S[b], F[b])
        for a in range(n):
            if anc[row_of[b], a] == 1:
                M[a, b] = M[b, a] = _dot6(S[a], F[b])
    dM = np.zeros((n, n, n))
    g = np.empty(6)
    h = np.empty(6)
    t = np.empty(6)
    for k in range(n):
        rk = row_of[k]
        D = dM[k]
        for b in range(n):
            rb = row_of[b]
            if b != k and anc[rb, k] == 1:  # k ≺ b: S_b and I^C_b ride on q_k
                _crf(S[k], F[b], g)
                for a in range(n):
                    if anc[rk, a] == 1:  # a ⪯ k
                        D[a, b] = D[b, a] = _dot6(S[a], g)
            elif anc[rk, b] == 1:  # b ⪯ k: only the part of I^C_b that q_k moves
                _mv6(IC[k], S[b], t)
                _crf(S[k], t, g)
                _crm(S[k], S[b], t)
                _mv6(IC[k], t, h)
                for x in range(6):
                    g[x] -= h[x]
                for a in range(n):
                    if anc[rb, a] == 1:  # a ⪯ b
                        D[a, b] = D[b, a] = _dot6(S[a], g)
    return M, dM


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
