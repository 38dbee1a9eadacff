"""The discrete half's equations, written once: coupling, NPMI proxy step with walls, walls'
engagement and onset, sampled human-force observer, and the fused servo tick.

Every function here is written in the subset of Python that numba compiles *and* that runs
unchanged on numpy object arrays of ``AutoDiffXd``:

* arrays are made as ``np.zeros(shape) * z`` with ``z`` a zero of the working scalar type
  (``0.0 * q[0]``), so that they hold AutoDiffXd when the inputs do;
* scalar loops instead of numpy linear algebra; sums as ``acc = acc + ...`` (never ``+=`` on an
  element, which some scalar types do in place on a shared object);
* no Python objects, lists or dicts; flags and tables are float/int/bool arrays.

The module is imported twice. As ``vtc_drake.servo.equations`` it is plain Python: the LeafSystems
(:mod:`vtc_drake.systems`) run it on AutoDiffXd when the analysis differentiates them. As
:mod:`vtc_drake.servo.kernels` the same file is loaded a second time and every function is compiled
by ``numba.jit_module``: the float LeafSystems and the fused
:class:`~vtc_drake.systems.haptic_servo.HapticServo` run that copy. :func:`vtc_drake.servo.kernels.impl` picks the
copy for a dtype. The one place where the two copies take different branches is the square
root of an n > 2 mass matrix (:func:`spd_sqrt`): compiled, a symmetric eigendecomposition
(LAPACK); plain, a Denman-Beavers iteration through which AutoDiff gradients propagate
(``COMPILED`` is a compile-time constant in numba). ``tests/unit/test_equations.py`` runs both
copies on the same floats.

State layouts are not written here: the fused tick takes the field offsets of
:class:`~vtc_drake.servo.layouts.ServoLayout` as an int array (see :data:`vtc_drake.servo.layouts.SERVO_FIELDS`).
"""

from __future__ import annotations

import numpy as np

#: True in the compiled copy (:mod:`vtc_drake.servo.kernels`); a constant to numba
COMPILED = False

# ---- index constants of the packed tables (mirrored in vtc_drake.servo.layouts, which checks them)
#: columns of a contact row (a joint-space wall, or a geometric contact linearised at q_k): the
#: gap offset g0 (the gap is ``g(q) = J q − g0``, > 0 inside), stiffness, damping, onset (0/1),
#: pulse gain, pulse ticks, refractory ticks, then the gap's gradient ``J`` (n columns from
#: ``W_J``). A joint wall has ``J = side · e_joint`` and ``g0 = side · position``.
W_G0, W_K, W_B, W_ONSET, W_PULSE_GAIN, W_PULSE_TICKS, W_REFRACTORY, W_J = range(8)
#: entries of the servo's offset vector (starts of the state fields, see vtc_drake.servo.layouts)
(S_Q1, S_Q1_PREV, S_A, S_Q, S_NU, S_Q_PREV, S_V_REP, S_TAU, S_F_ENV, S_F_WALL, S_LAM,
 S_SINCE, S_PULSE, S_PULSE_LEFT, S_D_HAT, S_OQ, S_OP, S_OC, S_PRIMED, S_PASSIVITY,
 S_SIZE) = range(21)


#: entries of the coupling's passivity state (:func:`passivity_step`; its ``passivity``
#: field, empty without a mechanism), after tick k: the tank's level (or the PO's observed
#: energy) at t_k, the feedforward's scale ``s_k`` and the PC damping ``α_k`` of tick k, the
#: ledger at t_k (cumulative: the feedforward's work on the device and on the proxy, the proxy
#: damping's and the PC damper's dissipation), tick k's proxy-side parts over [t_k, t_k+1]
#: (exact after its step: the feedforward's work, b_v's and the PC's dissipation; settled at
#: t_k+1), the PC's device damping ``γ_k``, then tick k's device torques, the feedforward's and
#: the PC's (n each; their work is settled at t_k+1, when the device's displacement is known)
(P_LEVEL, P_SCALE, P_ALPHA, P_FF_DEVICE, P_FF_PROXY, P_PROXY_DAMPING, P_PC_DISSIPATED,
 P_PEND_FF, P_PEND_DAMPING, P_PEND_PC, P_GAMMA, P_FF1) = range(12)
#: the tank charges the device's predicted work over the coming tick at this many times its
#: size, whatever its sign: the device moves within the tick in a way the last velocity does
#: not tell (a stiff hand turns it around within a few ticks), and the level must cover it
DEVICE_MARGIN = 2.0
#: the most the tank's scale rises in one tick (it falls at once): a scale toggling between 0
#: and 1 from tick to tick makes the device rattle, and a rattling device's next move is what
#: the prediction of its work gets wrong (full feedforward back over 20 ticks)
SCALE_RISE = 0.05
#: the PO/PC acts on a deficit above this [J]: below it the observed energy is rounding (its
#: terms are of order 1e-6 to 1 J a tick, rounding 1e-16 of that), and a damper sized to it,
#: a quotient of two roundings, is noise
PC_DEADBAND = 1e-12
#: the mechanisms (``passivity`` of the transparent coupling)
#: (``PASSIVITY_LEDGER``: none, the feedforward's energy only logged)
PASSIVITY_NONE, PASSIVITY_TANK, PASSIVITY_PO_PC, PASSIVITY_LEDGER = range(4)


def passivity_size(n, mode):
    """Entries of the passivity state (0 without a mechanism)."""
    return 0 if mode == PASSIVITY_NONE else P_FF1 + 2 * n


#: fault codes of the checked servo tick (:func:`servo_tick_chains_checked`)
FAULT_NONE, FAULT_INPUT, FAULT_OUTPUT, FAULT_SHAPE = range(4)


# ---------------------------------------------------------------- arrays of the working type
def zeros1(n, z):
    """``n`` zeros of the scalar type of ``z`` (compiled: floats, without the product)."""
    if COMPILED:
        return np.zeros(n)
    return np.zeros(n) * z


def zeros2(n, m, z):
    if COMPILED:
        return np.zeros((n, m))
    return np.zeros((n, m)) * z


def zeros3(n, m, k, z):
    if COMPILED:
        return np.zeros((n, m, k))
    return np.zeros((n, m, k)) * z


def identity(n, z):
    out = np.zeros((n, n)) * z
    for i in range(n):
        out[i, i] = z + 1.0
    return out


# ---------------------------------------------------------------- small dense linear algebra
# plain loops: for n <= 7 they beat a BLAS/LAPACK call, whose fixed cost (~0.5 µs) dominates
def mm(A, B):
    """``A @ B`` for 2-D ``A, B``."""
    n, k = A.shape
    m = B.shape[1]
    z = 0.0 * A[0, 0] * B[0, 0]
    out = zeros2(n, m, z)
    for i in range(n):
        for r in range(k):
            a = A[i, r]
            for j in range(m):
                out[i, j] = out[i, j] + a * B[r, j]
    return out


def mv(A, x):
    """``A @ x`` for 2-D ``A``, 1-D ``x``."""
    n, k = A.shape
    z = 0.0 * A[0, 0] * x[0]
    out = zeros1(n, z)
    for i in range(n):
        acc = z
        for r in range(k):
            acc = acc + A[i, r] * x[r]
        out[i] = acc
    return out


def mtv(A, x):
    """``Aᵀ @ x``."""
    k, n = A.shape
    z = 0.0 * A[0, 0] * x[0]
    out = zeros1(n, z)
    for r in range(k):
        xr = x[r]
        for i in range(n):
            out[i] = out[i] + A[r, i] * xr
    return out


def solve(A, B, pivot=True):
    """``A⁻¹ B`` (``B`` 2-D) by Gaussian elimination, with partial pivoting unless ``pivot``
    is False (for symbolic ``Expression`` entries, which cannot be compared; our matrices are
    then symmetric positive definite)."""
    n = A.shape[0]
    m = B.shape[1]
    z = 0.0 * A[0, 0] * B[0, 0]
    if COMPILED:
        a = A.copy()
        b = B.copy()
    else:  # copies in the scalar type of both (one may be float, the other AutoDiff)
        a = A + zeros2(n, n, z)
        b = B + zeros2(n, m, z)
    for c in range(n):
        if pivot:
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
                    t = a[c, j]
                    a[c, j] = a[p, j]
                    a[p, j] = t
                for j in range(m):
                    t = b[c, j]
                    b[c, j] = b[p, j]
                    b[p, j] = t
        inv = 1.0 / a[c, c]
        for r in range(c + 1, n):
            f = a[r, c] * inv
            if not pivot or f != 0.0:
                for j in range(c, n):
                    a[r, j] = a[r, j] - f * a[c, j]
                for j in range(m):
                    b[r, j] = b[r, j] - f * b[c, j]
    x = zeros2(n, m, z)
    for j in range(m):
        for r in range(n - 1, -1, -1):
            acc = b[r, j]
            for k in range(r + 1, n):
                acc = acc - a[r, k] * x[k, j]
            x[r, j] = acc / a[r, r]
    return x


def solve_vec(A, b, pivot=True):
    """``A⁻¹ b`` for a vector ``b``."""
    return solve(A, b.reshape(b.shape[0], 1), pivot)[:, 0]


def rate_and_coriolis(dM, v):
    """``(Ṁ, C)`` from the partials ``dM[k] = ∂M/∂q_k`` (Christoffel form, ``Ṁ = C + Cᵀ``):
    ``C_ab = ½ (Σ_k ∂M_ab/∂q_k v_k + Σ_k ∂M_bk/∂q_a v_k − Σ_k ∂M_ak/∂q_b v_k)``."""
    n = v.shape[0]
    z = 0.0 * dM[0, 0, 0] * v[0]
    Md = zeros2(n, n, z)
    P = zeros2(n, n, z)
    for a in range(n):
        for b in range(n):
            acc = z
            acc2 = z
            for k in range(n):
                acc = acc + dM[k, a, b] * v[k]
                acc2 = acc2 + dM[a, b, k] * v[k]
            Md[a, b] = acc
            P[a, b] = acc2
    C = zeros2(n, n, z)
    for a in range(n):
        for b in range(n):
            C[a, b] = 0.5 * (Md[a, b] + P[b, a] - P[a, b])
    return Md, C


def spd_sqrt(M):
    """``(R, R⁻¹, U, s)``: ``R = M^{1/2}`` of a symmetric positive definite ``M`` and, for
    n > 2 in the compiled copy, its eigenvectors ``U`` and ``s = √λ`` (used by
    :func:`sqrt_rate`; zeros otherwise). 2×2 in closed form: ``R = (M + √det I)/t``,
    ``t = √(tr M + 2√det)``."""
    n = M.shape[0]
    z = 0.0 * M[0, 0]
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
        R = zeros2(2, 2, z)
        Rinv = zeros2(2, 2, z)
        R[0, 0] = r11
        R[0, 1] = r12
        R[1, 0] = r12
        R[1, 1] = r22
        Rinv[0, 0] = r22 / sd
        Rinv[0, 1] = -r12 / sd
        Rinv[1, 0] = -r12 / sd
        Rinv[1, 1] = r11 / sd
        return R, Rinv, np.zeros((2, 2)), np.zeros(2)
    if COMPILED:
        lam, U = np.linalg.eigh(M)
        if not lam[0] > 0.0:
            raise ValueError("mass matrix is not positive definite")
        sq = np.sqrt(lam)
        return mm(U * sq, U.T), mm(U / sq, U.T), U, sq
    # Denman-Beavers: Y → M^{1/2}, Z → M^{-1/2}; a fixed count, the same smooth map each call
    if not M[0, 0] > 0.0:
        raise ValueError("mass matrix is not positive definite")
    Y = M.copy()
    Z = identity(n, z)
    eye = identity(n, z)
    for _ in range(40):
        Yi = solve(Y, eye)
        Zi = solve(Z, eye)
        Y = 0.5 * (Y + Zi)
        Z = 0.5 * (Z + Yi)
    return Y, Z, np.zeros((n, n)), np.zeros(n)


def sqrt_rate(R, U, sq, Mdot):
    """``X`` with ``R X + X R = Ṁ`` (the rate of ``R = M^{1/2}``; ``U, sq`` from
    :func:`spd_sqrt`)."""
    n = R.shape[0]
    if n == 2:
        r11 = R[0, 0]
        r12 = R[0, 1]
        r22 = R[1, 1]
        m11 = Mdot[0, 0]
        m12 = 0.5 * (Mdot[0, 1] + Mdot[1, 0])
        m22 = Mdot[1, 1]
        tr = r11 + r22
        # 2 r11 x + 2 r12 y = m11;  r12 x + tr y + r12 w = m12;  2 r12 y + 2 r22 w = m22
        y = (m12 - 0.5 * r12 * (m11 / r11 + m22 / r22)) / (
            tr - r12 * r12 * (1.0 / r11 + 1.0 / r22))
        x = (0.5 * m11 - r12 * y) / r11
        w = (0.5 * m22 - r12 * y) / r22
        X = zeros2(2, 2, 0.0 * y)
        X[0, 0] = x
        X[0, 1] = y
        X[1, 0] = y
        X[1, 1] = w
        return X
    if COMPILED:
        B = mm(mm(U.T, Mdot), U)
        for i in range(n):
            for j in range(n):
                B[i, j] = B[i, j] / (sq[i] + sq[j])
        return mm(mm(U, B), U.T)
    # (I ⊗ R + Rᵀ ⊗ I) vec(X) = vec(Ṁ), column-major vec
    z = 0.0 * R[0, 0] * Mdot[0, 0]
    K = zeros2(n * n, n * n, z)
    rhs = zeros1(n * n, z)
    for j in range(n):
        for i in range(n):
            row = j * n + i
            rhs[row] = Mdot[i, j]
            for k in range(n):
                K[row, j * n + k] = K[row, j * n + k] + R[i, k]
                K[row, k * n + i] = K[row, k * n + i] + R[k, j]
    x = solve_vec(K, rhs)
    X = zeros2(n, n, z)
    for j in range(n):
        for i in range(n):
            X[i, j] = x[j * n + i]
    return X


def expm(A):
    """``exp(A)``: for 2×2 the closed form ``e^μ (ch(δ) I + sh(δ)/δ (A − μI))`` (μ = tr/2,
    δ² = μ² − det; ch/sh become cos/sin for δ² < 0), else scaling and squaring of the
    degree-12 Taylor polynomial (‖A/2^s‖₁ ≤ ½, truncation below 3e-14 relative)."""
    n = A.shape[0]
    z = 0.0 * A[0, 0]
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
        out = zeros2(2, 2, z)
        out[0, 0] = e * (ch + sh * (A[0, 0] - mu))
        out[0, 1] = e * sh * A[0, 1]
        out[1, 0] = e * sh * A[1, 0]
        out[1, 1] = e * (ch + sh * (A[1, 1] - mu))
        return out
    nrm = 0.0
    for j in range(n):
        col = 0.0
        for i in range(n):
            col = col + abs(A[i, j])
        if col > nrm:
            nrm = col
    s = 0
    while nrm > 0.5:
        nrm = nrm * 0.5
        s += 1
    As = A * (0.5**s)
    # p = B0 + X (B1 + X B2) with X = As⁴, B_i = Σ_{j<4} As^j / (4i + j)! (Paterson-Stockmeyer)
    A2 = mm(As, As)
    A3 = mm(A2, As)
    X = mm(A2, A2)
    f = np.empty(13)
    f[0] = 1.0
    for k in range(1, 13):
        f[k] = f[k - 1] / k
    B0 = zeros2(n, n, z)
    B1 = zeros2(n, n, z)
    B2 = zeros2(n, n, z)
    for i in range(n):
        for j in range(n):
            d = 1.0 if i == j else 0.0
            a1 = As[i, j]
            a2 = A2[i, j]
            a3 = A3[i, j]
            B0[i, j] = f[0] * d + f[1] * a1 + f[2] * a2 + f[3] * a3
            B1[i, j] = f[4] * d + f[5] * a1 + f[6] * a2 + f[7] * a3
            B2[i, j] = f[8] * d + f[9] * a1 + f[10] * a2 + f[11] * a3 + f[12] * X[i, j]
    E = B0 + mm(X, B1 + mm(X, B2))
    for _ in range(s):
        E = mm(E, E)
    return E


# ---------------------------------------------------------------- the planar chain's M(q)
def chain_terms(W, Tm, Tt, M_I, WD, q):
    """``(M(q), ∂M/∂q)`` of a planar revolute chain from its constant tables
    (:class:`~vtc_drake.models.ClosedFormPlanarChain`, which documents them):
    ``M = Tᵀ (W ∘ cos(θ_j − θ_j')) T + M_I`` and ``∂M/∂q_k = Tᵀ (WD[k] ∘ sin(θ_j − θ_j')) T``,
    ``θ = cumsum(q)``; for two links the paper's closed form
    ``M = [[Y1 + 2X c2, Y2 + X c2], [Y2 + X c2, Y3]]``. Float, AutoDiffXd or Expression ``q``.
    """
    n = q.shape[0]
    z = 0.0 * q[0]
    if n == 2:
        X = W[0, 1]
        Y3 = W[1, 1] + M_I[1, 1]
        Y1 = W[0, 0] + W[1, 1] + M_I[0, 0]
        c2 = np.cos(q[1])
        a = -X * np.sin(q[1])
        M = zeros2(2, 2, z)
        M[0, 0] = Y1 + 2.0 * X * c2
        M[0, 1] = Y3 + X * c2
        M[1, 0] = M[0, 1]
        M[1, 1] = z + Y3
        dM = zeros3(2, 2, 2, z)
        dM[1, 0, 0] = 2.0 * a
        dM[1, 0, 1] = a
        dM[1, 1, 0] = a
        return M, dM
    c = zeros1(n, z)
    s = zeros1(n, z)
    th = z
    for i in range(n):
        th = th + q[i]
        c[i] = np.cos(th)
        s[i] = np.sin(th)
    G = zeros2(n, n, z)
    S = zeros2(n, n, z)
    for j in range(n):
        for k in range(n):
            G[j, k] = W[j, k] * (c[j] * c[k] + s[j] * s[k])
            S[j, k] = s[j] * c[k] - c[j] * s[k]
    M = mm(mm(Tt, G), Tm) + M_I
    dM = zeros3(n, n, n, z)
    for k in range(n):
        dM[k] = mm(mm(Tt, WD[k] * S), Tm)
    return M, dM


def chain_tables_terms(tables, q):
    """:func:`chain_terms` from the tables packed as ``[W, T, Tᵀ, M_I, WD[0..n−1]]``
    (:meth:`~vtc_drake.models.ClosedFormPlanarChain.kernel_tables`)."""
    return chain_terms(tables[0], tables[1], tables[2], tables[3], tables[4:], q)


def chain_forward_dynamics(tables, q, v, tau):
    """``M(q)⁻¹ (τ − C(q, v) v)`` of a planar chain (the device's forward dynamics)."""
    M, dM = chain_tables_terms(tables, q)
    _, C = rate_and_coriolis(dM, v)
    return solve_vec(M, tau - mv(C, v))


# ---------------------------------------------------------------- a kinematic tree's M(q)
#: the float table of :func:`tree_terms`: one row per body, parents before children, columns
#: ``R_PF (9, row-major), p_PF (3), axis (3), R_MB (9), p_MB (3), mass, com in B (3),
#: rotational inertia about the com in B (9)``; a weld's fixed ``X_FM`` is folded into ``X_PF``
TREE_COLUMNS = 40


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


def _rot_mul(A, B, out):
    """``out`` ← ``A @ B`` for 3×3 matrices (``B`` may be a row of 9 in row-major order)."""
    for x in range(3):
        for y in range(3):
            out[x, y] = A[x, 0] * B[0 * 3 + y] + A[x, 1] * B[3 + y] + A[x, 2] * B[6 + y]


def _crm(s, m, out):
    """``out`` ← ``s ×ₘ m``: the spatial cross product of motion vectors ``[ω; v]``."""
    out[0] = s[1] * m[2] - s[2] * m[1]
    out[1] = s[2] * m[0] - s[0] * m[2]
    out[2] = s[0] * m[1] - s[1] * m[0]
    out[3] = s[1] * m[5] - s[2] * m[4] + s[4] * m[2] - s[5] * m[1]
    out[4] = s[2] * m[3] - s[0] * m[5] + s[5] * m[0] - s[3] * m[2]
    out[5] = s[0] * m[4] - s[1] * m[3] + s[3] * m[1] - s[4] * m[0]


def _crf(s, f, out):
    """``out`` ← ``s ×_f f``: a motion vector ``[ω; v]`` crossing a force ``[n; f]``."""
    out[0] = s[1] * f[2] - s[2] * f[1] + s[4] * f[5] - s[5] * f[4]
    out[1] = s[2] * f[0] - s[0] * f[2] + s[5] * f[3] - s[3] * f[5]
    out[2] = s[0] * f[1] - s[1] * f[0] + s[3] * f[4] - s[4] * f[3]
    out[3] = s[1] * f[5] - s[2] * f[4]
    out[4] = s[2] * f[3] - s[0] * f[5]
    out[5] = s[0] * f[4] - s[1] * f[3]


def _dot6(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3] + a[4] * b[4] + a[5] * b[5]


def _mv6(A, x, out):
    for r in range(6):
        acc = 0.0
        for c in range(6):
            acc = acc + A[r, c] * x[c]
        out[r] = acc


def tree_terms(ti, anc, tf, q):
    """``(M(q), ∂M/∂q)`` of a fixed-base tree of revolute, prismatic and weld joints (a
    ``MultibodyPlant`` arm; tables from
    :meth:`~vtc_drake.models.MultibodyManipulator.kernel_tables`).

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
    n = q.shape[0]
    z = 0.0 * q[0]
    S, row_of, IC = _tree_twists_inertias(ti, anc, tf, q)
    # M_ab = S_aᵀ I^C_b S_b for a ⪯ b (joint a moves joint b's body: anc[row of b, a])
    M = zeros2(n, n, z)
    F = zeros2(n, 6, z)
    for b in range(n):
        _mv6(IC[b], S[b], F[b])
        for a in range(n):
            if anc[row_of[b], a] == 1:
                M[a, b] = M[b, a] = _dot6(S[a], F[b])
    dM = zeros3(n, n, n, z)
    g = zeros1(6, z)
    h = zeros1(6, z)
    t = zeros1(6, z)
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
                    g[x] = g[x] - (h[x])
                for a in range(n):
                    if anc[rb, a] == 1:  # a ⪯ b
                        D[a, b] = D[b, a] = _dot6(S[a], g)
    return M, dM


def _tree_twists_inertias(ti, anc, tf, q):
    """:func:`tree_terms`' kinematics at ``q``: ``(S, row_of, IC)``, each joint's twist at the
    world origin, the table row of its body and the composite spatial inertia of what it
    moves."""
    nb = ti.shape[0]
    n = q.shape[0]
    z = 0.0 * q[0]
    RW = zeros3(nb, 3, 3, z)
    pW = zeros2(nb, 3, z)
    S = zeros2(n, 6, z)  # joint twists [ω; v at the world origin]
    row_of = np.zeros(n, np.int64)
    RF = zeros2(3, 3, z)
    RM = zeros2(3, 3, z)
    Rq = zeros2(3, 3, z)
    RI = zeros2(3, 3, z)
    Iw = zeros2(3, 3, z)
    mcx = zeros2(3, 3, z)  # m [c]×
    IC = zeros3(n, 6, 6, z)
    for i in range(nb):
        par, typ, vi = ti[i, 0], ti[i, 1], ti[i, 2]
        row = tf[i]
        pF = zeros1(3, z)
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
            _rot_mul(RF, Rq.reshape(9), RM)
        else:
            RM[:, :] = RF
            if typ == 2:
                pF[0] = pF[0] + a0 * q[vi]
                pF[1] = pF[1] + a1 * q[vi]
                pF[2] = pF[2] + a2 * q[vi]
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
        c = zeros1(3, z)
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
                    G[x, y] = G[x, y] + Iw[x, y] - m * c[x] * c[y]
                    G[x, 3 + y] = G[x, 3 + y] + mcx[x, y]
                    G[3 + y, x] = G[3 + y, x] + mcx[x, y]
                G[x, x] = G[x, x] + m * cc
                G[3 + x, 3 + x] = G[3 + x, 3 + x] + m
    return S, row_of, IC


# ---------------------------------------------------------------- the proxy: NPMI step
def npmi(M, dM, T, q, nu, f0, D, K, J, g0, Kw, Bw, engaged, onset):
    """One NPMI step (paper eqs 12-15) with implicit impedance and wall forces.

    Solves, for the representative velocity ``w = (q_{k+1} − q_k)/T``::

        (2M/T)(w − v_k) + (C − R Ṙ) w = f0 − D w − K q̄ + f_env(w),   q̄ = q_k + (T/2) w

    (paper eq 12 multiplied by ``R = M^{1/2}``; ``v_k = R⁻¹ ν_k``), one linear solve.
    Wall ``j`` (row ``J[j]`` of the gap ``g = J q − g0``, > 0 inside) adds, when
    ``engaged[j]``, the penalty ``f = −Jᵀλ, λ = Kw (J q̄ − g0) + Bw J w`` kept while ``λ ≥ 0``;
    with ``onset[j]`` also the constraint ``J v_{k+1} = 0`` (the inelastic impulse that removes
    the approach velocity), kept while its multiplier pushes out. A component that would pull
    is dropped and the step re-solved (only on the tick a contact ends): at most ``2m + 1``
    solves, usually one. Returns ``(q_next, nu_next, w, tau, f_env, f_wall, lam)`` with
    ``tau`` the impedance force, ``f_env`` every wall force (impulse as its equivalent force),
    ``f_wall`` its penalty part and ``lam`` each wall's normal force (zero when free).
    """
    n = q.shape[0]
    m = g0.shape[0]
    z = 0.0 * q[0] * M[0, 0] * nu[0] * f0[0]
    R, Rinv, U, sq = spd_sqrt(M)
    v = mv(Rinv, nu)
    Mdot, C = rate_and_coriolis(dM, v)
    RX = mm(R, sqrt_rate(R, U, sq, Mdot))
    A0 = zeros2(n, n, z)
    b0 = zeros1(n, z)
    for i in range(n):
        acc = f0[i]
        for j in range(n):
            A0[i, j] = (2.0 / T) * M[i, j] + C[i, j] - RX[i, j] + D[i, j] + (0.5 * T) * K[i, j]
            acc = acc + (2.0 / T) * M[i, j] * v[j] - K[i, j] * q[j]
        b0[i] = acc
    penalty = engaged.copy()
    impulse = np.zeros(m, dtype=np.bool_)
    for j in range(m):
        impulse[j] = engaged[j] and onset[j]
    lam = zeros1(m, z)
    mu = zeros1(m, z)
    w = zeros1(n, z)
    for _ in range(2 * m + 1):
        A = A0
        b = b0
        if penalty.any():  # copies only when a wall adds to the system
            A = A0.copy()
            b = b0.copy()
        for j in range(m):
            if penalty[j]:
                gk = Kw[j] * 0.5 * T + Bw[j]
                Jq = z
                for i in range(n):
                    Jq = Jq + J[j, i] * q[i]
                for r in range(n):
                    b[r] = b[r] - J[j, r] * (Kw[j] * (Jq - g0[j]))
                    for c in range(n):
                        A[r, c] = A[r, c] + gk * J[j, r] * J[j, c]
        k = 0
        for j in range(m):
            if impulse[j]:
                k += 1
        if k > 0:  # an onset: the constraints J v_{k+1} = 0 too
            w = _npmi_impulse_solve(A, b, J, v, impulse, mu, k, z)
        else:
            w = solve_vec(A, b)
        changed = False
        for j in range(m):
            if penalty[j]:
                Jq = z
                Jw = z
                for i in range(n):
                    Jq = Jq + J[j, i] * q[i]
                    Jw = Jw + J[j, i] * w[i]
                lam[j] = Kw[j] * (Jq - g0[j]) + (Kw[j] * 0.5 * T + Bw[j]) * Jw
                if lam[j] < 0.0:
                    penalty[j] = False
                    changed = True
            if impulse[j] and mu[j] < 0.0:
                impulse[j] = False
                changed = True
        if not changed:
            break
    f_wall = zeros1(n, z)
    f_env = zeros1(n, z)
    normal = zeros1(m, z)
    for j in range(m):
        lj = lam[j] if penalty[j] else z
        mj = mu[j] if impulse[j] else z
        for i in range(n):
            f_wall[i] = f_wall[i] - J[j, i] * lj
            f_env[i] = f_env[i] - J[j, i] * mj
        normal[j] = lj + mj
    q_next = zeros1(n, z)
    nu_next = zeros1(n, z)
    tau = zeros1(n, z)
    for i in range(n):
        q_next[i] = q[i] + T * w[i]
        acc_r = z
        acc_t = f0[i]
        for j in range(n):
            acc_r = acc_r + R[i, j] * w[j]
            acc_t = acc_t - (D[i, j] * w[j] + K[i, j] * (q[j] + (0.5 * T) * w[j]))
        nu_next[i] = 2.0 * acc_r - nu[i]
        tau[i] = acc_t
        f_env[i] = f_env[i] + f_wall[i]
    return q_next, nu_next, w, tau, f_env, f_wall, normal


def _npmi_impulse_solve(A, b, J, v, impulse, mu, k, z):
    """The velocity ``w`` of :func:`npmi`'s step from ``A w = b`` and, for each of the ``k``
    walls in ``impulse``, the constraint ``J v_{k+1} = 0`` (multipliers written to ``mu``)."""
    n = A.shape[0]
    m = impulse.shape[0]
    big = zeros2(n + k, n + k, z)
    rhs = zeros1(n + k, z)
    for r in range(n):
        rhs[r] = b[r]
        for c in range(n):
            big[r, c] = A[r, c]
    i = 0
    for j in range(m):
        if impulse[j]:
            Jv = z
            for c in range(n):
                big[c, n + i] = z + J[j, c]
                big[n + i, c] = z + J[j, c]
                Jv = Jv + J[j, c] * v[c]
            rhs[n + i] = 0.5 * Jv
            i += 1
    sol = solve_vec(big, rhs)
    w = sol[:n].copy()
    i = 0
    for j in range(m):
        if impulse[j]:
            mu[j] = sol[n + i]
            i += 1
    return w


def proxy_momentum(M, v):
    """``ν = M^{1/2} v``: the NPMI's transformed velocity."""
    return mv(spd_sqrt(M)[0], v)


# ---------------------------------------------------------------- the coupling
def device_velocity(velocity_input, T, q1, q1_prev, v1):
    """The coupling's device velocity ``ẏ_k``: the backward difference ``(q1,k − q1,k−1)/T``
    (paper eq 1), or with ``velocity_input`` the sampled ``v1`` (a velocity estimator's output:
    encoder-only sensing, :class:`~vtc_drake.config.EncoderSensing`)."""
    if velocity_input:
        return v1.copy()
    return (q1 - q1_prev) / T


def coupling_work(transparent, coupling_terms, B, K, bv, eta, q1, y_dot, q2, v2_prev,
                  F1, F2, M1, dM1, M2, dM2):
    """The coupling's work at t_k: ``(f0, D, a)``, the proxy impedance (the proxy's coupling
    force is ``f0 − D v2,k − K q̄2,k``) and the part ``a`` of the device torque fixed at t_k
    (the torque held over the tick is ``a + K q̄2,k``).

    The standard virtual coupling (paper eq 1), with ``ẏ_k`` the device velocity
    (:func:`device_velocity`: ``(q1,k − q1,k−1)/T``, or an estimator's)::

        τ1 = −B (ẏ_k − v2,k−1) − K (q1,k − q̄2,k),   T2 = −b_v v2,k − B (v2,k − ẏ_k) − K (q̄2,k − q1,k)

    With ``transparent`` the passive-decomposition feedforward (paper eqs 16-19), with
    ``φ = (M1 + M2)⁻¹ M2`` from the *estimated* device model, ``F1`` the human torque (true or
    estimated) and ``F2`` the proxy's last wall force::

        τ1 += ((1−η)/η I − φᵀ/η)(F1 + F2) + F2,   T2 += (1/η) φᵀ (F1 + F2) − F2

    and, with ``coupling_terms``, the C_LE/C_EL terms expanded from eqs (16)-(17):
    ``τ1 += [(I−φᵀ)C_LE + C_EL(I−φ)] ẏ_k + [−(I−φᵀ)C_LE + C_EL φ] v2,k−1`` and
    ``T2 += [φᵀC_LE − C_EL(I−φ)] ẏ_k − [φᵀC_LE + C_EL φ] v2,k``. ``M1, dM1, M2, dM2`` are
    read only when ``transparent``.
    """
    n = q1.shape[0]
    f0 = mv(B, y_dot) + mv(K, q1)
    D = bv + B
    a = -mv(B, y_dot - v2_prev) - mv(K, q1)
    if transparent:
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


def coupling_parts(transparent, coupling_terms, B, K, bv, eta, q1, y_dot, q2, v2_prev,
                   F1, F2, M1, dM1, M2, dM2):
    """:func:`coupling_work` split in two: ``(f0_vc, D_vc, a_vc, f0_ff, D_ff, a_ff)``, the
    standard coupling's part (eq 1) and the transparent coupling's feedforward (zero for the
    standard coupling), whose sums are :func:`coupling_work`'s ``(f0, D, a)``. The
    feedforward's device torque is ``a_ff`` and its proxy force ``f0_ff − D_ff v2,k``."""
    n = q1.shape[0]
    z = 0.0 * q1[0]
    f0, D, a = coupling_work(False, False, B, K, bv, eta, q1, y_dot, q2, v2_prev, F1, F2,
                             M1, dM1, M2, dM2)
    if not transparent:
        return f0, D, a, zeros1(n, z), zeros2(n, n, z), zeros1(n, z)
    f0t, Dt, at = coupling_work(True, coupling_terms, B, K, bv, eta, q1, y_dot, q2,
                                v2_prev, F1, F2, M1, dM1, M2, dM2)
    return f0, D, a, f0t - f0, Dt - D, at - a


def _proxy_flows(T, bv, f0_ff, D_ff, s, w):
    """Over one proxy step at representative velocity ``w``: the feedforward's work ``T (s f0_ff
    − s D_ff w)·w`` and the proxy damping's dissipation ``T wᵀ b_v w`` (the NPMI's exact
    discrete powers)."""
    n = w.shape[0]
    z = 0.0 * w[0]
    e = z
    h = z
    for i in range(n):
        ff = s * f0_ff[i]
        hb = z
        for j in range(n):
            ff = ff - s * D_ff[i, j] * w[j]
            hb = hb + bv[i, j] * w[j]
        e = e + T * ff * w[i]
        h = h + T * w[i] * hb
    return e, h


def _impedance(f0_vc, D_vc, f0_ff, D_ff, s, alpha):
    """The proxy impedance ``(f0, D)`` with the feedforward scaled by ``s`` and the PC's
    damping ``alpha`` added."""
    n = f0_vc.shape[0]
    z = 0.0 * f0_vc[0]
    f0 = zeros1(n, z)
    D = zeros2(n, n, z)
    for i in range(n):
        f0[i] = f0_vc[i] + s * f0_ff[i]
        for j in range(n):
            D[i, j] = D_vc[i, j] + s * D_ff[i, j]
        D[i, i] = D[i, i] + alpha
    return f0, D


def passivity_step(mode, harvest, capacity, reserve, ramp, max_damping, max_device_damping, T,
                   Tp, bv, K, q1, q1_last, v1, M1, P, f0_vc, D_vc, a_vc, f0_ff, D_ff, a_ff, M2, dM2, q2, nu,
                   v2_prev, J, g0, Kw, Bw, engaged, onset):
    """The feedforward's passivation at tick k: ``(f0, D, a, P_new, step)``, the coupling's
    work as :func:`coupling_work` gives it, the new passivity state (``P_*``) and the proxy's
    step with that work (the outputs of :func:`npmi`).

    The level at t_k settles what happened over [t_k−1, t_k], exactly: tick k−1's proxy-side
    flows (known after its step) and the work of its device torques (held over the tick: exact
    once the device has moved, ``ff1,k−1 · (q1,k − q1,k−1)``)::

        E_k = min(capacity, E_k−1 + harvest · (b_v's dissipation) + (the PC's dissipation)
                            − (the feedforward's work on device and proxy))

    ``mode`` :data:`PASSIVITY_TANK` (an energy tank, the fictitious flywheel): the
    feedforward is scaled by ``s_k ∈ [0, 1]``: it fades out linearly as the level falls from
    ``reserve + ramp`` to ``reserve``, rises by at most :data:`SCALE_RISE` a tick (it falls at
    once), and is at most the scale whose work over the coming
    tick leaves ``reserve`` in the tank. The proxy's part of that work is exact (the NPMI is
    solved at ``s = 1`` and, when that spends too much, at ``s = 0``; between them the step is
    interpolated in ``s`` (exact while no contact changes and without the C terms, whose
    damping makes the step rational in ``s``), and the chosen step is solved and checked: over
    the budget beyond rounding, it is scaled down once more, then ``s = 0``); the device's part is predicted at its last velocity ``ẏ_k`` and charged at
    :data:`DEVICE_MARGIN` times its size whatever its sign (a predicted return of energy is
    not counted until it is settled), and the reserve covers what error remains (the log
    shows the level staying ≥ 0, or not). Both rules are continuous, so the scale does not
    chatter.

    :data:`PASSIVITY_PO_PC` (Hannaford and Ryu's passivity observer and controller, one at
    each side of the two-port): the feedforward is never scaled; when the observed energy
    after this tick's proxy step would be negative, the deficit is dissipated by two variable
    dampers. On the device, the torque ``−γ_k (M̂1/T) v1,k``, ``γ_k ≤ max_device_damping``: it
    removes the fraction ``γ`` of the device's momentum per tick (``γ < 2`` keeps the sampled
    damper stable when the estimate M̂1 is the device's inertia; with an estimate ×c it needs
    ``c γ < 2``, which the scenario's validation checks; its dissipation, about ``γ v1ᵀM̂1 v1``,
    is settled
    exactly at t_k+1). What it cannot pay, the proxy's damping ``α_k = min(max_damping,
    rest / (T_k |w|²))`` takes (``w`` the step's velocity without it; the step is solved
    again): on the proxy the damper is exactly dissipative (``T α |w|²``, in the NPMI's energy
    balance) and stable at any value (implicit). At the bounds the deficit is paid over several
    ticks (or not, while device and proxy are still); until it is, the loop is not passive (the
    level says by how much).
    """
    n = q1.shape[0]
    z = 0.0 * q1[0]
    level, e_dev, pc_dev, e1 = _passivity_settle(harvest, capacity, T, Tp, q1, q1_last, P,
                                                 a_ff, z)
    f0, D = _impedance(f0_vc, D_vc, f0_ff, D_ff, 1.0 + z, z)
    step = npmi(M2, dM2, T, q2, nu, f0, D, K, J, g0, Kw, Bw, engaged, onset)
    s = 1.0 + z
    alpha = z
    gamma = z
    if mode == PASSIVITY_TANK:
        budget, s_max = _tank_bounds(level, reserve, ramp, P[P_SCALE], z)
        e2, _ = _proxy_flows(T, bv, f0_ff, D_ff, 1.0 + z, step[2])
        if not (s_max >= 1.0 and e1 + e2 <= budget):
            f0, D = _impedance(f0_vc, D_vc, f0_ff, D_ff, z, z)
            step0 = npmi(M2, dM2, T, q2, nu, f0, D, K, J, g0, Kw, Bw, engaged, onset)
            s = _tank_bisect(T, bv, f0_ff, D_ff, e1, budget, s_max, step0[2], step[2], z)
            for attempt in range(2):  # the exact step at s; over the budget (a contact
                if s <= 0.0:  # changed, or the C terms make w(s) not linear): once more, less
                    break
                f0, D = _impedance(f0_vc, D_vc, f0_ff, D_ff, s, z)
                step = npmi(M2, dM2, T, q2, nu, f0, D, K, J, g0, Kw, Bw, engaged, onset)
                e2s, hs = _proxy_flows(T, bv, f0_ff, D_ff, s, step[2])
                spend = s * e1 + e2s
                tol = 1e-9 * (abs(budget) + abs(spend))  # the bisection stops at the budget:
                if spend <= budget + tol or spend <= 0.0:  # rounding is not an overspend
                    break
                if attempt == 1:
                    s = z
                else:
                    s = s * (budget / spend) * (1.0 - 1e-6)
            if s == 0.0:
                f0, D = _impedance(f0_vc, D_vc, f0_ff, D_ff, z, z)
                step = step0
    elif mode == PASSIVITY_PO_PC:
        e2, h2 = _proxy_flows(T, bv, f0_ff, D_ff, 1.0 + z, step[2])
        deficit = -(level + harvest * h2 - e2)
        if deficit > PC_DEADBAND:  # first the device's damper, then the proxy's
            gamma, deficit = _pc_device_damping(n, deficit, max_device_damping, v1, M1, z)
        if deficit > PC_DEADBAND:
            alpha, moving = _pc_proxy_damping(n, deficit, max_damping, T, step[2], z)
            if moving:  # a still proxy: nothing to damp (and no ∞ · 0)
                f0, D = _impedance(f0_vc, D_vc, f0_ff, D_ff, 1.0 + z, alpha)
                step = npmi(M2, dM2, T, q2, nu, f0, D, K, J, g0, Kw, Bw, engaged, onset)
    e2, h = _proxy_flows(T, bv, f0_ff, D_ff, s, step[2])
    a, P_new = _passivity_state(n, T, P, level, s, alpha, gamma, e_dev, pc_dev, e2, h, step[2],
                                a_vc, a_ff, M1, v1, z)
    return f0, D, a, P_new, step


def _passivity_settle(harvest, capacity, T, Tp, q1, q1_last, P, a_ff, z):
    """:func:`passivity_step`'s settlement at t_k: ``(level, e_dev, pc_dev, e1)``, the level
    (capped at ``capacity``), the work of tick k−1's feedforward and PC torques on the device
    over [t_k−1, t_k], and the device's part of the feedforward's work over the coming tick at
    full feedforward, predicted and charged at :data:`DEVICE_MARGIN` times its size."""
    n = q1.shape[0]
    o_pc = P_FF1 + n
    e_dev = z
    pc_dev = z
    for i in range(n):
        e_dev = e_dev + P[P_FF1 + i] * (q1[i] - q1_last[i])
        pc_dev = pc_dev - P[o_pc + i] * (q1[i] - q1_last[i])
    level = P[P_LEVEL] + harvest * P[P_PEND_DAMPING] + P[P_PEND_PC] + pc_dev - P[P_PEND_FF] \
        - e_dev
    if level > capacity:
        level = z + capacity
    # the coming tick, at full feedforward
    e1 = z  # the device's part at s = 1, predicted; charged at DEVICE_MARGIN times its
    for i in range(n):  # size whatever its sign (a predicted credit may turn out a spend)
        e1 = e1 + a_ff[i] * (q1[i] - q1_last[i]) * (T / Tp)
    if e1 < 0.0:
        e1 = -e1
    e1 = DEVICE_MARGIN * e1
    return level, e_dev, pc_dev, e1


def _tank_bounds(level, reserve, ramp, scale_prev, z):
    """The tank's budget over the coming tick and the largest scale its level allows (the
    ramp, and a rise of at most :data:`SCALE_RISE` from ``scale_prev``), in [0, 1]."""
    budget = level - reserve
    s_max = (level - reserve) / ramp
    if s_max > scale_prev + SCALE_RISE:  # the scale recovers gradually
        s_max = scale_prev + SCALE_RISE
    if s_max > 1.0:
        s_max = 1.0 + z
    if s_max < 0.0:
        s_max = z
    return budget, s_max


def _tank_bisect(T, bv, f0_ff, D_ff, e1, budget, s_max, w0, w1, z):
    """The largest scale in [0, ``s_max``] whose work fits the ``budget`` (0 when it is
    negative), the proxy's step velocity interpolated between ``w0`` (s = 0) and ``w1``
    (s = 1)."""
    lo = z
    hi = s_max
    for _ in range(60):  # the largest s whose (interpolated) work fits the budget
        mid = 0.5 * (lo + hi)
        e2m, hm = _proxy_flows(T, bv, f0_ff, D_ff, mid, w0 + mid * (w1 - w0))
        if mid * e1 + e2m <= budget:
            lo = mid
        else:
            hi = mid
    s = lo
    if budget < 0.0:
        s = z
    return s


def _pc_device_damping(n, deficit, max_device_damping, v1, M1, z):
    """The PC's device damping ``γ`` for ``deficit`` (at most ``max_device_damping``; zero
    for a still device) and the deficit it leaves: ``(gamma, deficit)``."""
    gamma = z
    kin2 = z  # v1ᵀ M̂1 v1
    for i in range(n):
        for j in range(n):
            kin2 = kin2 + v1[i] * M1[i, j] * v1[j]
    if kin2 > 0.0:  # a still device: nothing to damp
        gamma = z + max_device_damping
        if deficit / kin2 < max_device_damping:
            gamma = deficit / kin2
        deficit = deficit - gamma * kin2
    return gamma, deficit


def _pc_proxy_damping(n, deficit, max_damping, T, w, z):
    """``(alpha, moving)``: the PC's proxy damping ``α`` for ``deficit`` at the step velocity
    ``w`` (at most ``max_damping``), and whether the proxy moves (else ``α`` is zero)."""
    alpha = z
    ww = z
    for i in range(n):
        ww = ww + w[i] * w[i]
    moving = T * ww > 0.0
    if moving:
        alpha = z + max_damping
        if deficit / (T * ww) < max_damping:
            alpha = deficit / (T * ww)
    return alpha, moving


def _passivity_state(n, T, P, level, s, alpha, gamma, e_dev, pc_dev, e2, h, w, a_vc, a_ff,
                     M1, v1, z):
    """:func:`passivity_step`'s device torque ``a`` and new passivity state ``P_new`` (``P_*``),
    with ``w`` the proxy's step velocity."""
    o_pc = P_FF1 + n
    ww = z
    for i in range(n):
        ww = ww + w[i] * w[i]
    a = zeros1(n, z)
    P_new = P.copy()
    for i in range(n):
        pc_tau = z
        for j in range(n):
            pc_tau = pc_tau - (gamma / T) * M1[i, j] * v1[j]
        a[i] = a_vc[i] + s * a_ff[i] + pc_tau
        P_new[P_FF1 + i] = s * a_ff[i]
        P_new[o_pc + i] = pc_tau
    P_new[P_LEVEL] = level
    P_new[P_SCALE] = s
    P_new[P_ALPHA] = alpha
    P_new[P_FF_DEVICE] = P[P_FF_DEVICE] + e_dev
    P_new[P_FF_PROXY] = P[P_FF_PROXY] + P[P_PEND_FF]
    P_new[P_PROXY_DAMPING] = P[P_PROXY_DAMPING] + P[P_PEND_DAMPING]
    P_new[P_PC_DISSIPATED] = P[P_PC_DISSIPATED] + P[P_PEND_PC] + pc_dev
    P_new[P_GAMMA] = gamma
    P_new[P_PEND_FF] = e2
    P_new[P_PEND_DAMPING] = h
    P_new[P_PEND_PC] = T * alpha * ww
    return a, P_new


# ---------------------------------------------------------------- the walls
def walls_engage(walls, n, T, q, v_prev, since):
    """Each contact row's state at tick k (one row of ``walls`` per wall or contact, columns
    ``W_*``).

    Row ``j`` is *engaged* for the step k→k+1 when the proxy touches it (``g(q_k) ≥ 0``) or
    would cross it on its last velocity (``g(q_k) + T J v_{k−1} > 0``); its *onset* is the
    first engaged tick after the row was free for its refractory time (``since``: ticks since
    each row was last engaged). Returns ``(J, engaged, onset, v_in)``, ``v_in = J v_{k−1}``
    the approach velocity.
    """
    m = walls.shape[0]
    J = zeros2(m, n, 0.0 * q[0])  # AutoDiff rows (geometric contacts) carry derivatives
    engaged = np.zeros(m, dtype=np.bool_)
    onset = np.zeros(m, dtype=np.bool_)
    vin = zeros1(m, 0.0 * q[0] * v_prev[0])
    for j in range(m):
        g = 0.0 * q[0] - walls[j, W_G0]
        Jv = 0.0 * v_prev[0]
        for i in range(n):
            J[j, i] = walls[j, W_J + i]
            g = g + walls[j, W_J + i] * q[i]
            Jv = Jv + walls[j, W_J + i] * v_prev[i]
        engaged[j] = g >= 0.0 or g + T * Jv > 0.0
        onset[j] = engaged[j] and walls[j, W_ONSET] > 0.5 and since[j] >= walls[j, W_REFRACTORY]
        vin[j] = Jv
    return J, engaged, onset, vin


def walls_advance(walls, n, since, pulse, left, engaged, onset, vin):
    """The walls' state after tick k: ``(since, pulse, left)``.

    ``since`` counts the ticks since each wall was last engaged, up to its refractory time
    (only ``since ≥ refractory`` is read, so a free wall is a fixed point). An onset with
    approach velocity ``v_in > 0`` fires the device pulse ``−side · pulse_gain · v_in`` on the
    wall's joint for ``pulse_ticks`` ticks (``left``), in general ``−pulse_gain · v_in · Jᵀ``
    (the row's gap gradient); the pulse ends early when every wall is free again.
    """
    m = walls.shape[0]
    z = 0.0 * pulse[0] * left
    since_new = zeros1(m, z)
    pulse_new = pulse.copy()
    any_engaged = False
    fired = False
    most = 0.0
    for j in range(m):
        if engaged[j]:
            since_new[j] = z
            any_engaged = True
        elif since[j] + 1.0 < walls[j, W_REFRACTORY]:
            since_new[j] = since[j] + 1.0
        else:
            since_new[j] = z + walls[j, W_REFRACTORY]
        if (onset[j] and walls[j, W_PULSE_TICKS] > 0 and walls[j, W_PULSE_GAIN] > 0.0
                and vin[j] > 0.0):
            if not fired:
                for i in range(n):
                    pulse_new[i] = z
                fired = True
            for i in range(n):
                pulse_new[i] = pulse_new[i] - walls[j, W_J + i] * walls[j, W_PULSE_GAIN] * vin[j]
            if walls[j, W_PULSE_TICKS] > most:
                most = walls[j, W_PULSE_TICKS]
    if fired:
        left_new = z + most
    elif left > 0.5:
        left_new = left - 1.0
    else:
        left_new = z
    if not left_new > 0.5 or not any_engaged:
        for i in range(n):
            pulse_new[i] = z
        left_new = z
    return since_new, pulse_new, left_new


# ---------------------------------------------------------------- a planar chain's contacts
#: the kinds of the objects of :func:`planar_contact_rows` (column 0 of its object table)
OBJ_PLANE, OBJ_SPHERE = 0, 1


def planar_contact_rows(q, lengths, radius, objects, const, hc, margin):
    """The contact rows (columns ``W_*``) of a planar revolute chain whose links are capsules
    of ``radius`` along them, against half-spaces and spheres: the closed forms of what
    :class:`~vtc_drake.models.geometry.ProxyGeometry` asks SceneGraph (``tests/unit/test_geometry.py``
    checks the two agree). ``(rows, nearest)``: one row per (object, link) pair, object-major,
    from ``const`` (the rows' constant columns, inert); ``nearest`` the smallest distance.

    ``objects`` rows: ``[OBJ_PLANE, u (3), c]`` (the half-space ``u·x ≤ c``, ``u`` its
    outward unit normal) or ``[OBJ_SPHERE, centre (3), R]``. Link ``i`` runs from joint ``i`` at ``p_i`` to ``p_{i+1}`` (``p_0 = 0``, ``θ =
    cumsum(q)``). Plane: the lower cap centre ``e`` gives ``φ = u·e − r − c``; sphere: the
    axis point ``s`` nearest the centre gives ``φ = |s − C| − R − r`` and the normal
    ``(s − C)/|s − C|``. The row's gradient is ``J_j = −n·(ẑ × (s − p_j))`` for the joints
    ``j ≤ i`` that move the point (zero after); the damping ``k c d`` (``hc`` per pair)."""
    n = q.shape[0]
    z = 0.0 * q[0]
    P = zeros2(n + 1, 3, z)
    th = z
    for i in range(n):
        th = th + q[i]
        P[i + 1, 0] = P[i, 0] + lengths[i] * np.cos(th)
        P[i + 1, 1] = P[i, 1] + lengths[i] * np.sin(th)
    rows = const + zeros2(const.shape[0], const.shape[1], z)
    nearest = z + 1e300
    pt = zeros1(3, z)
    nv = zeros1(3, z)
    for o in range(objects.shape[0]):
        for i in range(n):
            pair = o * n + i
            if objects[o, 0] == OBJ_PLANE:
                ha = z
                hb = z
                for x in range(3):
                    ha = ha + objects[o, 1 + x] * P[i, x]
                    hb = hb + objects[o, 1 + x] * P[i + 1, x]
                e = i + 1 if hb < ha else i
                phi = (hb if hb < ha else ha) - radius - objects[o, 4]
                for x in range(3):
                    pt[x] = P[e, x]
                    nv[x] = z + objects[o, 1 + x]
            else:
                ab2 = z
                proj = z
                for x in range(3):
                    ab = P[i + 1, x] - P[i, x]
                    ab2 = ab2 + ab * ab
                    proj = proj + (objects[o, 1 + x] - P[i, x]) * ab
                tt = proj / ab2
                if tt < 0.0:
                    tt = z
                elif tt > 1.0:
                    tt = z + 1.0
                dist2 = z
                for x in range(3):
                    pt[x] = P[i, x] + tt * (P[i + 1, x] - P[i, x])
                    nv[x] = pt[x] - objects[o, 1 + x]
                    dist2 = dist2 + nv[x] * nv[x]
                dist = np.sqrt(dist2)
                if dist > 1e-12:
                    for x in range(3):
                        nv[x] = nv[x] / dist
                else:  # the centre on the axis: push out across the link, in the plane
                    ab = np.sqrt(ab2)
                    nv[0] = -(P[i + 1, 1] - P[i, 1]) / ab
                    nv[1] = (P[i + 1, 0] - P[i, 0]) / ab
                    nv[2] = z
                phi = dist - objects[o, 4] - radius
            if phi < nearest:
                nearest = phi
            if phi < margin:
                depth = -phi
                g0 = -depth
                for j in range(n):
                    Jj = z
                    if j <= i:  # ẑ × (s − p_j) = (−(s_y − p_jy), s_x − p_jx, 0)
                        Jj = -(nv[0] * (P[j, 1] - pt[1]) + nv[1] * (pt[0] - P[j, 0]))
                    rows[pair, W_J + j] = Jj
                    g0 = g0 + Jj * q[j]
                rows[pair, W_G0] = g0
                rows[pair, W_B] = const[pair, W_K] * hc[pair] * (depth if depth > 0.0 else z)
    return rows, nearest


# ---------------------------------------------------------------- the sampled observer
def observer_sample(Y, b, T, d_prev, q_prev, p_prev, c_prev, primed, q, v, tau, M, dM):
    """One sample of the discrete-time human-force observer: ``(d̂_k, p_k, c_k)``.

    From the samples, the human torque ``d = M̂q̈ + Ĉq̇ + b̂q̇ − τ`` averaged over the last
    period is (``∫(M̂q̈ + Ĉq̇) = Δ(M̂q̇) − ∫Ĉᵀq̇``, since ``dM̂/dt = Ĉ + Ĉᵀ``; the last integral
    by the trapezoid rule)::

        d̄_k = (p_k − p_{k−1})/T − (c_k + c_{k−1})/2 + b̂ (q_k − q_{k−1})/T − τ,   p = M̂q̇, c = Ĉᵀq̇

    and the estimate is the exact zero-order-hold discretisation of ``ḋ̂ = L (d − d̂)``,
    ``L = Y M̂(q_k)⁻¹`` frozen over the period: ``d̂_k = E d̂_{k−1} + (I − E) d̄_k``,
    ``E = exp(−L T)``. ``tau`` is the torque held over ``[t_{k−1}, t_k)``; before the first
    sample (``primed ≤ ½``) the estimate stays at ``d_prev``.
    """
    n = q.shape[0]
    p = mv(M, v)
    _, C = rate_and_coriolis(dM, v)
    c = mtv(C, v)
    if not primed > 0.5:
        return d_prev.copy(), p, c
    d_bar = ((p - p_prev) + b * (q - q_prev)) * (1.0 / T) - 0.5 * (c + c_prev) - tau
    L = mm(Y, solve(M, np.eye(n)))
    E = expm(-T * L)
    return mv(E, d_prev) + d_bar - mv(E, d_bar), p, c


# ---------------------------------------------------------------- the fused servo tick
def servo_tick(opts, mats, b_obs, walls, at, x, q1, v1, F_in, tau_applied, M1, dM1, M2, dM2):
    """One tick of the whole discrete half, in the order and with the timing of the modular
    diagram (every update reads the pre-tick state): observer sample, coupling work, wall
    engagement, NPMI step, wall and coupling state, and the device torque held over
    ``[t_k, t_k+1)``.

    ``opts``: a one-element record array of :data:`vtc_drake.servo.layouts.SERVO_OPTIONS`
    (``transparent``, ``coupling_terms``, ``period`` T_k, ``period_prev`` T_{k−1} (a variable
    rate, paper eq 1: the device velocity ``(q1,k − q1,k−1)/T_{k−1}`` and the observer's
    sample span the last period, the proxy steps over the next), ``eta``, ``own_observer``,
    ``input_force``); ``mats = [B_vc, K_vc, b_v, Y]``; ``b_obs`` the observer's
    damping; ``walls`` one row per wall (``W_*``); ``at`` the start of every state field
    (``S_*``, from :class:`~vtc_drake.servo.layouts.ServoLayout`); ``x`` the pre-tick state;
    ``F_in`` the human force the coupling uses when ``input_force`` (else the servo's
    own observer estimate); ``tau_applied`` the torque applied over the last period;
    ``M1, dM1`` the estimated device model at ``q1``, ``M2, dM2`` the proxy's at its ``q``.
    Returns ``(x_new, device_torque)``.
    """
    n = q1.shape[0]
    o = opts[0]
    T = o["period"]  # T_k: the step the proxy takes now
    Tp = o["period_prev"]  # T_{k−1}: what the device velocity and the observer's sample span
    B = mats[0]
    K = mats[1]
    x_new = x.copy()
    if o["own_observer"]:
        est, p, c = observer_sample(
            mats[3], b_obs, Tp, x[at[S_D_HAT] : at[S_D_HAT] + n], x[at[S_OQ] : at[S_OQ] + n],
            x[at[S_OP] : at[S_OP] + n], x[at[S_OC] : at[S_OC] + n], x[at[S_PRIMED]],
            q1, v1, tau_applied, M1, dM1)
        x_new[at[S_D_HAT] : at[S_D_HAT] + n] = est
        x_new[at[S_OQ] : at[S_OQ] + n] = q1
        x_new[at[S_OP] : at[S_OP] + n] = p
        x_new[at[S_OC] : at[S_OC] + n] = c
        x_new[at[S_PRIMED]] = 1.0
    else:
        est = np.zeros(n)
    F1 = F_in.copy() if o["input_force"] else est
    q2 = x[at[S_Q] : at[S_Q] + n].copy()
    v2_prev = x[at[S_V_REP] : at[S_V_REP] + n].copy()
    q1_last = x[at[S_Q1] : at[S_Q1] + n].copy()
    y_dot = device_velocity(o["velocity_input"], Tp, q1, q1_last, v1)
    F2 = x[at[S_F_WALL] : at[S_F_WALL] + n].copy()
    m = walls.shape[0]
    J, engaged, onset, vin = walls_engage(walls, n, T, q2, v2_prev,
                                          x[at[S_SINCE] : at[S_SINCE] + m])
    nu = x[at[S_NU] : at[S_NU] + n].copy()
    g0 = walls[:, W_G0].copy()
    Kw = walls[:, W_K].copy()
    Bw = walls[:, W_B].copy()
    mode = o["passivity"]
    if mode == PASSIVITY_NONE:
        f0, D, a = coupling_work(o["transparent"], o["coupling_terms"], B, K, mats[2],
                                 o["eta"], q1, y_dot, q2, v2_prev, F1, F2, M1, dM1, M2, dM2)
        q_next, nu_next, w, tau2, f_env, f_wall, lam = npmi(
            M2, dM2, T, q2, nu, f0, D, K, J, g0, Kw, Bw, engaged, onset)
    else:
        ps = passivity_size(n, mode)
        f0v, Dv, av, f0f, Df, af = coupling_parts(
            o["transparent"], o["coupling_terms"], B, K, mats[2], o["eta"], q1, y_dot,
            q2, v2_prev, F1, F2, M1, dM1, M2, dM2)
        f0, D, a, P_new, step = passivity_step(
            mode, o["p_harvest"], o["p_capacity"], o["p_reserve"], o["p_ramp"],
            o["p_max_damping"], o["p_max_device_damping"], T, Tp, mats[2], K, q1, q1_last, v1,
            M1,
            x[at[S_PASSIVITY] : at[S_PASSIVITY] + ps].copy(), f0v, Dv, av, f0f, Df, af, M2,
            dM2, q2, nu, v2_prev, J, g0, Kw, Bw, engaged, onset)
        x_new[at[S_PASSIVITY] : at[S_PASSIVITY] + ps] = P_new
        q_next, nu_next, w, tau2, f_env, f_wall, lam = step
    x_new[at[S_Q] : at[S_Q] + n] = q_next
    x_new[at[S_NU] : at[S_NU] + n] = nu_next
    x_new[at[S_Q_PREV] : at[S_Q_PREV] + n] = q2
    x_new[at[S_V_REP] : at[S_V_REP] + n] = w
    x_new[at[S_TAU] : at[S_TAU] + n] = tau2
    x_new[at[S_F_ENV] : at[S_F_ENV] + n] = f_env
    x_new[at[S_F_WALL] : at[S_F_WALL] + n] = f_wall
    x_new[at[S_LAM] : at[S_LAM] + m] = lam
    since, pulse, left = walls_advance(
        walls, n, x[at[S_SINCE] : at[S_SINCE] + m], x[at[S_PULSE] : at[S_PULSE] + n],
        x[at[S_PULSE_LEFT]], engaged, onset, vin)
    x_new[at[S_SINCE] : at[S_SINCE] + m] = since
    x_new[at[S_PULSE] : at[S_PULSE] + n] = pulse
    x_new[at[S_PULSE_LEFT]] = left
    x_new[at[S_Q1] : at[S_Q1] + n] = q1
    x_new[at[S_Q1_PREV] : at[S_Q1_PREV] + n] = x[at[S_Q1] : at[S_Q1] + n]
    x_new[at[S_A] : at[S_A] + n] = a
    return x_new, device_torque(a, K, q_next, q2, pulse)


def servo_tick_chains(opts, mats, b_obs, walls, at, chain1, chain2, x, q1, v1, F_in,
                      tau_applied):
    """:func:`servo_tick` for a planar-chain device estimate and proxy given by their packed
    tables (:func:`chain_tables_terms`), the model terms computed in the same call."""
    n = q1.shape[0]
    M1, dM1 = chain_tables_terms(chain1, q1)
    M2, dM2 = chain_tables_terms(chain2, x[at[S_Q] : at[S_Q] + n].copy())
    return servo_tick(opts, mats, b_obs, walls, at, x, q1, v1, F_in, tau_applied, M1, dM1, M2,
                      dM2)


def _all_finite(x):
    for i in range(x.shape[0]):
        if not np.isfinite(x[i]):
            return False
    return True


def servo_check_inputs(n, size, x, q1, v1, F_in, tau_applied):
    """:data:`FAULT_SHAPE` when a sample or the state has the wrong length, :data:`FAULT_INPUT`
    when a sample (encoder position or velocity, human force, applied torque) or the state is
    not finite, else :data:`FAULT_NONE`: checked before any arithmetic (a compiled loop does
    not check bounds)."""
    if (x.shape[0] != size or q1.shape[0] != n or v1.shape[0] != n or F_in.shape[0] != n
            or tau_applied.shape[0] != n):
        return FAULT_SHAPE
    if not (_all_finite(q1) and _all_finite(v1) and _all_finite(F_in)
            and _all_finite(tau_applied) and _all_finite(x)):
        return FAULT_INPUT
    return FAULT_NONE


def servo_check_outputs(x_new, tau):
    """:data:`FAULT_OUTPUT` when the new state or the torque is not finite."""
    if not (_all_finite(x_new) and _all_finite(tau)):
        return FAULT_OUTPUT
    return FAULT_NONE


def servo_tick_chains_checked(opts, mats, b_obs, walls, at, chain1, chain2, x, q1, v1, F_in,
                              tau_applied):
    """:func:`servo_tick_chains` that fails safe: ``(x_new, torque, fault)``. With a bad
    sample or state (:func:`servo_check_inputs`), or a non-finite result
    (:func:`servo_check_outputs`), the state is held, the torque is zero and ``fault`` says
    which; a non-finite torque never leaves the tick."""
    n = mats.shape[1]
    f = servo_check_inputs(n, at[S_SIZE], x, q1, v1, F_in, tau_applied)
    if f != FAULT_NONE:
        return x.copy(), np.zeros(n), f
    x_new, tau = servo_tick_chains(opts, mats, b_obs, walls, at, chain1, chain2, x, q1, v1,
                                   F_in, tau_applied)
    f = servo_check_outputs(x_new, tau)
    if f != FAULT_NONE:
        return x.copy(), np.zeros(n), f
    return x_new, tau, f


def device_torque(a, K, q_next, q, pulse):
    """The device torque held over ``[t_k, t_k+1)``: ``a_k + K q̄2,k`` plus the onset pulse,
    ``q̄2,k = (q2,k+1 + q2,k)/2``."""
    return a + mv(K, 0.5 * (q_next + q)) + pulse


if __name__ == "vtc_drake._equations_compiled":  # the second import, by vtc_drake.servo.kernels
    import numba

    COMPILED = True
    numba.jit_module(cache=True)
