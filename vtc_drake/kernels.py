"""Compiled (numba) float kernels of one servo tick: the code a 1 kHz haptic servo would run.

These are the float twins of the reference, scalar-type-generic code of the LeafSystems
(:func:`~vtc_drake.systems.virtual_proxy.npmi_step`, ``Coupling._calc_work``,
``VirtualWalls``, :func:`~vtc_drake.systems.force_observer.sampled_observer_estimate`,
:class:`~vtc_drake.dynamics.ClosedFormPlanarChain`), written as loops over small arrays so
that numba compiles them to machine code (a numpy call on a 2×2 matrix costs about a
microsecond; these cost tens of nanoseconds). :func:`servo_tick` chains them in the order and
with the timing of the modular diagram (every update reads the pre-tick state), and
:class:`~vtc_drake.systems.haptic_servo.HapticServo` wraps it as one Drake system.
``tests/test_kernels.py`` checks every kernel against its reference to rounding, and a whole
fused run against the modular diagram.

Compiled code is cached on disk (``cache=True``, in ``vtc_drake/__pycache__``): the first
simulation in a fresh checkout spends about 20 s compiling, later processes load the cache.
Unless numba is already imported or ``NUMBA_OPT`` is set, this module sets ``NUMBA_OPT=2``:
it halves that compile time (LLVM's -O3 took 35 s here) and the kernels run as fast
(5.8 µs for the PD tick either way).
"""

from __future__ import annotations

import os
import sys

if "numba" not in sys.modules:
    os.environ.setdefault("NUMBA_OPT", "2")

import numpy as np
from numba import njit

__all__ = [
    "FLAGS",
    "TREE_COLUMNS",
    "WALL_COLUMNS",
    "chain_forward_dynamics",
    "chain_tables_terms",
    "chain_terms",
    "coupling_work",
    "expm",
    "mm",
    "mv",
    "npmi",
    "observer_sample",
    "rate_and_coriolis",
    "servo_tick",
    "servo_tick_chains",
    "solve",
    "sqrt_rate",
    "sqrtm",
    "tree_terms",
]

_jit = njit(cache=True)


# ---- small dense linear algebra as plain loops: for n <= 7 these beat a BLAS/LAPACK call,
# whose fixed cost (~0.5 µs) dominates on 2x2 matrices
@_jit
def mm(A, B):
    """``A @ B`` for 2-D ``A, B``."""
    n, k = A.shape
    m = B.shape[1]
    out = np.zeros((n, m))
    for i in range(n):
        for r in range(k):
            a = A[i, r]
            for j in range(m):
                out[i, j] += a * B[r, j]
    return out


@_jit
def mv(A, x):
    """``A @ x`` for 2-D ``A``, 1-D ``x``."""
    n, k = A.shape
    out = np.zeros(n)
    for i in range(n):
        acc = 0.0
        for r in range(k):
            acc += A[i, r] * x[r]
        out[i] = acc
    return out


@_jit
def mtv(A, x):
    """``Aᵀ @ x``."""
    k, n = A.shape
    out = np.zeros(n)
    for r in range(k):
        xr = x[r]
        for i in range(n):
            out[i] += A[r, i] * xr
    return out


@_jit
def solve(A, B):
    """``A⁻¹ B`` (``B`` 2-D) by Gaussian elimination with partial pivoting."""
    n = A.shape[0]
    m = B.shape[1]
    a = A.copy()
    b = B.copy()
    for c in range(n):
        p = c
        big = abs(a[c, c])
        for r in range(c + 1, n):
            if abs(a[r, c]) > big:
                big = abs(a[r, c])
                p = r
        if big == 0.0:
            raise ValueError("singular matrix")
        if p != c:
            for j in range(n):
                a[c, j], a[p, j] = a[p, j], a[c, j]
            for j in range(m):
                b[c, j], b[p, j] = b[p, j], b[c, j]
        inv = 1.0 / a[c, c]
        for r in range(c + 1, n):
            f = a[r, c] * inv
            if f != 0.0:
                for j in range(c, n):
                    a[r, j] -= f * a[c, j]
                for j in range(m):
                    b[r, j] -= f * b[c, j]
    x = np.zeros((n, m))
    for j in range(m):
        for r in range(n - 1, -1, -1):
            acc = b[r, j]
            for k in range(r + 1, n):
                acc -= a[r, k] * x[k, j]
            x[r, j] = acc / a[r, r]
    return x


@_jit
def solve_vec(A, b):
    """``A⁻¹ b`` for a vector ``b``."""
    return solve(A, b.reshape(b.shape[0], 1))[:, 0]


@_jit
def chain_terms(W, Tm, Tt, M_I, WD, q):
    """``(M(q), ∂M/∂q)`` of a planar chain from its constant tables
    (:class:`~vtc_drake.dynamics.ClosedFormPlanarChain`: ``_W, _T, _Tt, _M_I, _WD``)."""
    n = q.shape[0]
    if n == 2:
        # the paper's closed form: M = [[Y1 + 2X c2, Y2 + X c2], [Y2 + X c2, Y3]]
        X = W[0, 1]
        Y3 = W[1, 1] + M_I[1, 1]
        Y1 = W[0, 0] + W[1, 1] + M_I[0, 0]
        c2 = np.cos(q[1])
        a = -X * np.sin(q[1])
        M = np.empty((2, 2))
        M[0, 0] = Y1 + 2.0 * X * c2
        M[0, 1] = M[1, 0] = Y3 + X * c2
        M[1, 1] = Y3
        dM = np.zeros((2, 2, 2))
        dM[1, 0, 0] = 2.0 * a
        dM[1, 0, 1] = dM[1, 1, 0] = a
        return M, dM
    c = np.empty(n)
    s = np.empty(n)
    th = 0.0
    for i in range(n):
        th += q[i]
        c[i] = np.cos(th)
        s[i] = np.sin(th)
    G = np.empty((n, n))
    S = np.empty((n, n))
    for j in range(n):
        for k in range(n):
            G[j, k] = W[j, k] * (c[j] * c[k] + s[j] * s[k])
            S[j, k] = s[j] * c[k] - c[j] * s[k]
    M = mm(mm(Tt, G), Tm) + M_I
    dM = np.empty((n, n, n))
    for k in range(n):
        dM[k] = mm(mm(Tt, WD[k] * S), Tm)
    return M, dM


@_jit
def rate_and_coriolis(dM, v):
    """``(Ṁ, C)`` from the partials ``dM[k] = ∂M/∂q_k`` (Christoffel form, ``Ṁ = C + Cᵀ``)."""
    n = v.shape[0]
    Md = np.zeros((n, n))
    P = np.zeros((n, n))
    for a in range(n):
        for b in range(n):
            acc = 0.0
            acc2 = 0.0
            for k in range(n):
                acc += dM[k, a, b] * v[k]
                acc2 += dM[a, b, k] * v[k]
            Md[a, b] = acc
            P[a, b] = acc2
    C = np.empty((n, n))
    for a in range(n):
        for b in range(n):
            C[a, b] = 0.5 * (Md[a, b] + P[b, a] - P[a, b])
    return Md, C


@_jit
def sqrtm(M):
    """``(R, R⁻¹, U, s)``: ``R = M^{1/2}`` of a symmetric positive definite ``M`` and its
    eigenvectors and singular values (closed form for 2×2, as ``SpdSqrt``; ``U, s`` unused)."""
    n = M.shape[0]
    if n == 2:
        a = M[0, 0]
        b = 0.5 * (M[0, 1] + M[1, 0])
        d = M[1, 1]
        det = a * d - b * b
        if not (a > 0.0 and det > 0.0):
            raise ValueError("mass matrix is not positive definite")
        sd = np.sqrt(det)
        t = np.sqrt(a + d + 2.0 * sd)
        r11 = (a + sd) / t
        r12 = b / t
        r22 = (d + sd) / t
        R = np.array([[r11, r12], [r12, r22]])
        Rinv = np.array([[r22 / sd, -r12 / sd], [-r12 / sd, r11 / sd]])
        return R, Rinv, np.zeros((2, 2)), np.zeros(2)
    lam, U = np.linalg.eigh(M)
    if not lam[0] > 0.0:
        raise ValueError("mass matrix is not positive definite")
    sq = np.sqrt(lam)
    return mm(U * sq, U.T), mm(U / sq, U.T), U, sq


@_jit
def sqrt_rate(R, U, sq, Mdot):
    """``X`` with ``R X + X R = Ṁ`` (``U, sq`` from :func:`sqrtm`)."""
    n = R.shape[0]
    if n == 2:
        r11 = R[0, 0]
        r12 = R[0, 1]
        r22 = R[1, 1]
        m11 = Mdot[0, 0]
        m12 = 0.5 * (Mdot[0, 1] + Mdot[1, 0])
        m22 = Mdot[1, 1]
        tr = r11 + r22
        y = (m12 - 0.5 * r12 * (m11 / r11 + m22 / r22)) / (
            tr - r12 * r12 * (1.0 / r11 + 1.0 / r22))
        x = (0.5 * m11 - r12 * y) / r11
        w = (0.5 * m22 - r12 * y) / r22
        return np.array([[x, y], [y, w]])
    B = mm(mm(U.T, Mdot), U)
    for i in range(n):
        for j in range(n):
            B[i, j] = B[i, j] / (sq[i] + sq[j])
    return mm(mm(U, B), U.T)


@_jit
def expm(A):
    """``exp(A)``: for 2×2 the closed form ``e^μ (ch(δ) I + sh(δ)/δ (A − μI))`` (μ = tr/2,
    δ² = μ² − det; ch/sh become cos/sin for δ² < 0), else the twin of
    :func:`vtc_drake._linalg.expm` (same scaling, degree and squarings)."""
    n = A.shape[0]
    if n == 2:
        mu = 0.5 * (A[0, 0] + A[1, 1])
        d2 = mu * mu - (A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0])
        if d2 > 1e-12:
            dl = np.sqrt(d2)
            ch = np.cosh(dl)
            sh = np.sinh(dl) / dl
        elif d2 < -1e-12:
            dl = np.sqrt(-d2)
            ch = np.cos(dl)
            sh = np.sin(dl) / dl
        else:  # δ → 0: series to O(δ⁴), below rounding here
            ch = 1.0 + 0.5 * d2
            sh = 1.0 + d2 / 6.0
        e = np.exp(mu)
        out = np.empty((2, 2))
        out[0, 0] = e * (ch + sh * (A[0, 0] - mu))
        out[0, 1] = e * sh * A[0, 1]
        out[1, 0] = e * sh * A[1, 0]
        out[1, 1] = e * (ch + sh * (A[1, 1] - mu))
        return out
    nrm = 0.0
    for j in range(n):
        col = 0.0
        for i in range(n):
            col += abs(A[i, j])
        nrm = max(nrm, col)
    s = 0
    while nrm > 0.5:
        nrm *= 0.5
        s += 1
    As = A * (0.5**s)
    # the degree-12 Taylor polynomial by Paterson-Stockmeyer: with X = As⁴,
    # p = B0 + X (B1 + X B2), B_i = Σ_{j<4} As^j / (4i + j)!: five products instead of eleven
    A2 = mm(As, As)
    A3 = mm(A2, As)
    X = mm(A2, A2)
    f = np.empty(13)
    f[0] = 1.0
    for k in range(1, 13):
        f[k] = f[k - 1] / k
    B0 = np.empty((n, n))
    B1 = np.empty((n, n))
    B2 = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            d = 1.0 if i == j else 0.0
            a1, a2, a3 = As[i, j], A2[i, j], A3[i, j]
            B0[i, j] = f[0] * d + f[1] * a1 + f[2] * a2 + f[3] * a3
            B1[i, j] = f[4] * d + f[5] * a1 + f[6] * a2 + f[7] * a3
            B2[i, j] = f[8] * d + f[9] * a1 + f[10] * a2 + f[11] * a3 + f[12] * X[i, j]
    E = B0 + mm(X, B1 + mm(X, B2))
    for _ in range(s):
        E = mm(E, E)
    return E


@_jit
def npmi(M, dM, T, q, nu, f0, D, K, J, g0, Kw, Bw, engaged, onset):
    """One NPMI step (twin of :func:`~vtc_drake.systems.virtual_proxy.npmi_step`) with all
    ``m`` walls given as arrays and a mask of the engaged ones.

    Returns ``(q_next, nu_next, w, tau, f_env, f_wall, lam)``, ``lam`` of length m (zero for
    walls not engaged).
    """
    n = q.shape[0]
    m = g0.shape[0]
    R, Rinv, U, sq = sqrtm(M)
    v = mv(Rinv, nu)
    Mdot, C = rate_and_coriolis(dM, v)
    RX = mm(R, sqrt_rate(R, U, sq, Mdot))
    A0 = np.empty((n, n))
    b0 = np.empty(n)
    for i in range(n):
        acc = f0[i]
        for j in range(n):
            A0[i, j] = (2.0 / T) * M[i, j] + C[i, j] - RX[i, j] + D[i, j] + (0.5 * T) * K[i, j]
            acc += (2.0 / T) * M[i, j] * v[j] - K[i, j] * q[j]
        b0[i] = acc
    penalty = engaged.copy()
    impulse = np.zeros(m, dtype=np.bool_)
    for j in range(m):
        impulse[j] = engaged[j] and onset[j]
    lam = np.zeros(m)
    mu = np.zeros(m)
    w = np.zeros(n)
    for _ in range(2 * m + 1):
        A = A0
        b = b0
        if penalty.any():  # copies only when a wall adds to the system
            A = A0.copy()
            b = b0.copy()
        for j in range(m):
            if penalty[j]:
                gk = Kw[j] * 0.5 * T + Bw[j]
                Jq = 0.0
                for i in range(n):
                    Jq += J[j, i] * q[i]
                for r in range(n):
                    b[r] -= J[j, r] * (Kw[j] * (Jq - g0[j]))
                    for c in range(n):
                        A[r, c] += gk * J[j, r] * J[j, c]
        k = 0
        for j in range(m):
            if impulse[j]:
                k += 1
        if k > 0:
            big = np.zeros((n + k, n + k))
            rhs = np.zeros(n + k)
            big[:n, :n] = A
            rhs[:n] = b
            i = 0
            for j in range(m):
                if impulse[j]:
                    Jv = 0.0
                    for c in range(n):
                        big[c, n + i] = J[j, c]
                        big[n + i, c] = J[j, c]
                        Jv += J[j, c] * v[c]
                    rhs[n + i] = 0.5 * Jv
                    i += 1
            sol = solve_vec(big, rhs)
            w = sol[:n].copy()
            i = 0
            for j in range(m):
                if impulse[j]:
                    mu[j] = sol[n + i]
                    i += 1
        else:
            w = solve_vec(A, b)
        changed = False
        for j in range(m):
            if penalty[j]:
                Jq = 0.0
                Jw = 0.0
                for i in range(n):
                    Jq += J[j, i] * q[i]
                    Jw += J[j, i] * w[i]
                lam[j] = Kw[j] * (Jq - g0[j]) + (Kw[j] * 0.5 * T + Bw[j]) * Jw
                if lam[j] < 0.0:
                    penalty[j] = False
                    changed = True
            if impulse[j] and mu[j] < 0.0:
                impulse[j] = False
                changed = True
        if not changed:
            break
    f_wall = np.zeros(n)
    f_imp = np.zeros(n)
    normal = np.zeros(m)
    for j in range(m):
        lj = lam[j] if penalty[j] else 0.0
        mj = mu[j] if impulse[j] else 0.0
        for i in range(n):
            f_wall[i] -= J[j, i] * lj
            f_imp[i] -= J[j, i] * mj
        normal[j] = lj + mj
    q_next = np.empty(n)
    nu_next = np.empty(n)
    tau = np.empty(n)
    for i in range(n):
        q_next[i] = q[i] + T * w[i]
        acc_r = 0.0
        acc_t = f0[i]
        for j in range(n):
            acc_r += R[i, j] * w[j]
            acc_t -= D[i, j] * w[j] + K[i, j] * (q[j] + (0.5 * T) * w[j])
        nu_next[i] = 2.0 * acc_r - nu[i]
        tau[i] = acc_t
        f_imp[i] += f_wall[i]
    return q_next, nu_next, w, tau, f_imp, f_wall, normal


@_jit
def coupling_work(kind_pd, coupling_terms, T, B, K, bv, eta, q1, q1_prev, q2, v2_prev, F1, F2,
                  M1, dM1, M2, dM2):
    """Twin of ``Coupling._calc_work``: ``(f0, D, a)``, the proxy impedance and the part of
    the device torque fixed at t_k."""
    n = q1.shape[0]
    y_dot = (q1 - q1_prev) / T
    f0 = mv(B, y_dot) + mv(K, q1)
    D = bv + B
    a = -mv(B, y_dot - v2_prev) - mv(K, q1)
    if kind_pd:
        ML = M1 + M2
        phi = solve(ML, M2)
        FL = F1 + F2
        phiT_FL = mtv(phi, FL)
        a = a + ((1.0 - eta) / eta) * FL - phiT_FL / eta + F2
        f0 = f0 + phiT_FL / eta - F2
        if coupling_terms:
            eye = np.eye(n)
            M1d, C1 = rate_and_coriolis(dM1, y_dot)
            M2d, C2 = rate_and_coriolis(dM2, v2_prev)
            phiT = np.ascontiguousarray(phi.T)
            phid = solve(ML, M2d - mm(M1d + M2d, phi))
            C_LE = mm(C1, phi) - mm(C2, eye - phi) + mm(ML, phid)
            C_EL = mm(phiT, C1) - mm(eye - phiT, C2)
            a = a + mv(mm(eye - phiT, C_LE) + mm(C_EL, eye - phi), y_dot)
            a = a + mv(-mm(eye - phiT, C_LE) + mm(C_EL, phi), v2_prev)
            f0 = f0 + mv(mm(phiT, C_LE) - mm(C_EL, eye - phi), y_dot)
            D = D + mm(phiT, C_LE) + mm(C_EL, phi)
    return f0, D, a


@_jit
def observer_sample(Y, b, T, x, q, v, tau, M, dM):
    """Twin of :func:`~vtc_drake.systems.force_observer.sampled_observer_estimate` given the
    estimated model's ``M(q)`` and partials: ``(d̂_k, p_k, c_k)``."""
    n = q.shape[0]
    p = mv(M, v)
    _, C = rate_and_coriolis(dM, v)
    c = mtv(C, v)
    d_prev = x[:n].copy()
    if not x[4 * n] > 0.5:
        return d_prev, p, c
    d_bar = ((p - x[2 * n : 3 * n]) + b * (q - x[n : 2 * n])) * (1.0 / T)
    d_bar = d_bar - 0.5 * (c + x[3 * n : 4 * n]) - tau
    L = mm(Y, solve(M, np.eye(n)))
    E = expm(-T * L)
    return mv(E, d_prev) + d_bar - mv(E, d_bar), p, c


#: columns of the per-wall parameter table of :func:`servo_tick`
WALL_COLUMNS = ("joint", "side", "g0", "stiffness", "damping", "onset", "pulse_gain",
                "pulse_ticks", "refractory")
#: entries of the flag/scalar vector of :func:`servo_tick`
FLAGS = ("kind_pd", "coupling_terms", "period", "eta", "own_observer", "use_input_force")


@_jit
def servo_tick(fp, mats, b_obs, walls, x, q1, v1, F_in, tau_applied, M1, dM1, M2, dM2):
    """One tick of the whole discrete half: observer sample, coupling, wall engagement, NPMI
    step, wall and coupling state, and the device torque held over ``[t_k, t_k+1)``.

    ``fp``: the entries of :data:`FLAGS`; ``mats = [B_vc, K_vc, b_v, Y]``; ``b_obs`` the
    observer's damping; ``walls`` one row per wall (:data:`WALL_COLUMNS`). ``x`` is the
    pre-tick state ``[coupling (3n), proxy (7n+m), walls (m+n+1), observer (4n+1)]`` (the
    layouts of the modular systems); ``F_in`` the human force the coupling uses when
    ``use_input_force`` (the true force, or a continuous observer's estimate), else it uses
    the servo's own observer; ``tau_applied`` the torque applied over the last period;
    ``M1, dM1`` the estimated device model at ``q1``, ``M2, dM2`` the proxy model at the
    proxy's ``q``. Returns ``(x_new, device_torque)``.
    """
    n = q1.shape[0]
    m = walls.shape[0]
    kind_pd = fp[0] > 0.5
    coupling_terms = fp[1] > 0.5
    T = fp[2]
    eta = fp[3]
    own_observer = fp[4] > 0.5
    use_input_force = fp[5] > 0.5
    B = mats[0]
    K = mats[1]
    bv = mats[2]
    Y = mats[3]
    oc = 0
    op = 3 * n
    ow = op + 7 * n + m
    oo = ow + m + n + 1
    x_new = x.copy()
    xc = x[oc:op]
    xp = x[op:ow]
    xw = x[ow:oo]
    xo = x[oo:]
    # observer sample d̂_k
    if own_observer:
        est, p, c = observer_sample(Y, b_obs, T, xo, q1, v1, tau_applied, M1, dM1)
        x_new[oo : oo + n] = est
        x_new[oo + n : oo + 2 * n] = q1
        x_new[oo + 2 * n : oo + 3 * n] = p
        x_new[oo + 3 * n : oo + 4 * n] = c
        x_new[oo + 4 * n] = 1.0
    else:
        est = np.zeros(n)
    F1 = F_in.copy() if use_input_force else est
    # proxy layout: q, nu, q_prev, v_rep, tau, f_env, f_wall, lam
    q2 = xp[:n].copy()
    nu2 = xp[n : 2 * n].copy()
    v2_prev = xp[3 * n : 4 * n].copy()
    F2 = xp[6 * n : 7 * n].copy()
    f0, D, a = coupling_work(kind_pd, coupling_terms, T, B, K, bv, eta, q1, xc[:n].copy(), q2,
                             v2_prev, F1, F2, M1, dM1, M2, dM2)
    # wall engagement at t_k
    J = np.zeros((m, n))
    engaged = np.zeros(m, dtype=np.bool_)
    onset = np.zeros(m, dtype=np.bool_)
    vin = np.zeros(m)
    for j in range(m):
        joint = int(walls[j, 0])
        J[j, joint] = walls[j, 1]
        g = walls[j, 1] * q2[joint] - walls[j, 2]
        Jv = walls[j, 1] * v2_prev[joint]
        engaged[j] = g >= 0.0 or g + T * Jv > 0.0
        onset[j] = engaged[j] and walls[j, 5] > 0.5 and xw[j] >= walls[j, 8]
        vin[j] = Jv
    q_next, nu_next, w, tau2, f_env, f_wall, lam = npmi(
        M2, dM2, T, q2, nu2, f0, D, K, J, walls[:, 2].copy(), walls[:, 3].copy(),
        walls[:, 4].copy(), engaged, onset)
    x_new[op : op + n] = q_next
    x_new[op + n : op + 2 * n] = nu_next
    x_new[op + 2 * n : op + 3 * n] = q2
    x_new[op + 3 * n : op + 4 * n] = w
    x_new[op + 4 * n : op + 5 * n] = tau2
    x_new[op + 5 * n : op + 6 * n] = f_env
    x_new[op + 6 * n : op + 7 * n] = f_wall
    x_new[op + 7 * n : ow] = lam
    # walls: [ticks since engaged (m), pulse (n), pulse ticks left]
    any_engaged = False
    fired_any = False
    max_ticks = 0.0
    pulse = xw[m : m + n].copy()
    for j in range(m):
        if engaged[j]:
            x_new[ow + j] = 0.0
            any_engaged = True
        else:  # up to the refractory period, as VirtualWalls
            x_new[ow + j] = min(xw[j] + 1.0, walls[j, 8])
        if onset[j] and walls[j, 7] > 0 and walls[j, 6] > 0.0 and vin[j] > 0.0:
            if not fired_any:
                pulse[:] = 0.0
                fired_any = True
            pulse[int(walls[j, 0])] -= walls[j, 1] * walls[j, 6] * vin[j]
            max_ticks = max(max_ticks, walls[j, 7])
    ticks = xw[m + n]
    if fired_any:
        ticks = max_ticks
    else:
        ticks = ticks - 1.0 if ticks > 0.5 else 0.0
    if not ticks > 0.5 or not any_engaged:
        pulse[:] = 0.0
        ticks = 0.0
    x_new[ow + m : ow + m + n] = pulse
    x_new[ow + m + n] = ticks
    # coupling state [q1_k, q1_k-1, a_k] and the torque held over the tick
    x_new[oc : oc + n] = q1
    x_new[oc + n : oc + 2 * n] = xc[:n]
    x_new[oc + 2 * n : op] = a
    tau1 = a + mv(K, 0.5 * (q_next + q2)) + pulse
    return x_new, tau1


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
def servo_tick_chains(fp, mats, b_obs, walls, chain1, chain2, x, q1, v1, F_in, tau_applied):
    """:func:`servo_tick` for planar-chain device estimate and proxy given by their packed
    tables (:func:`chain_tables_terms`), the model terms computed in the same compiled call."""
    n = q1.shape[0]
    M1, dM1 = chain_tables_terms(chain1, q1)
    M2, dM2 = chain_tables_terms(chain2, x[3 * n : 4 * n].copy())
    return servo_tick(fp, mats, b_obs, walls, x, q1, v1, F_in, tau_applied, M1, dM1, M2, dM2)
