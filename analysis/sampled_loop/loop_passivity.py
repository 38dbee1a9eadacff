"""Passivity and stability of the linearised sampled-data haptic loop.

Built on :mod:`analysis.sampled_loop.linearize` (exact one-period models at an equilibrium) and the generic
tools of :mod:`analysis.lti.passivity` and :mod:`analysis.lti.stability`:

* :func:`environment_tf` — the sampled environment ``τ_k = −H(z) y_k`` the device sees through
  the coupling (device position samples to minus the commanded torque), for
  :func:`~analysis.lti.passivity.min_device_damping` (Colgate). The transparent coupling fits
  this form only with its human-force estimate frozen (the observer cut out).
* :func:`port_passivity_index` — passivity at the human's port (torque in, device velocity
  out) of the whole loop, observer and feedforward included, from the fast-sampled (lifted)
  model of :func:`~analysis.sampled_loop.linearize.lifted_port_model` and the discrete KYP LMI with supply
  rate ``F_hᵀ q̇ + ν q̇ᵀ q̇``: the *passivity index* ``ν*`` is the smallest extra device damping
  (``ν I`` added to ``b_d``) that makes the port passive (``ν* ≤ 0``: passive, with excess
  ``−ν*``).
* :func:`loop_stability` — spectral radius, Lyapunov certificate, per-joint loop margins with
  the loop broken at each joint's zero-order hold (:func:`broken_loop`: gain/phase/delay, disk
  margin by SLICOT's H∞ norm and a sweep) and the multi-loop disk margin.
* :func:`robust_stability` — a sampled grid of device-inertia-estimate errors and human
  impedances, with a common Lyapunov matrix over the vertices (sampled, not a proof for the
  continuum between them).
* :func:`human_stiffness_boundary` — the first stiffness at which the loop loses stability
  (every stable interval: :mod:`analysis.sampled_loop.hand_stability`).
"""

from __future__ import annotations

import copy
import dataclasses as dc
import time
from typing import Any, Sequence

import control as ct
import cvxpy as cp
import numpy as np
from scipy.linalg import matrix_balance

from analysis.lti.lmi import (
    RICCATI_OFFSETS,
    LmiResult,
    controllable_part,
    dissipativity_certificate,
    min_eig,
    solve,
    sym,
)
from analysis.lti.passivity import min_device_damping
from analysis.lti.stability import (
    common_lyapunov,
    critical_mode,
    disk_margin,
    loop_margins,
    lyapunov_certificate,
    multiloop_disk_margin,
    spectral_radius,
)
from analysis.sampled_loop.equilibrium import Equilibrium, find_equilibrium
from analysis.sampled_loop.hand_stability import HandLoop, stiffness_intervals
from analysis.sampled_loop.linearize import LoopJacobians, lifted_port_model, linearize_loop
from vtc_drake.config import Scenario

__all__ = [
    "minimal_realization",
    "broken_loop",
    "hold_state_of_full_loop",
    "environment_tf",
    "PortPassivity",
    "port_passivity_index",
    "port_passivity_study",
    "lifted_index_dc_limit",
    "colgate_index",
    "system_stability",
    "static_stiffness",
    "negative_stiffness",
    "closed_loop",
    "port_system",
    "environment_system",
    "UNSTABLE_MODULUS",
    "LoopStability",
    "loop_stability",
    "RobustStability",
    "robust_stability",
    "StiffnessBoundary",
    "human_stiffness_boundary",
    "critical_mode",
]


# ---------------------------------------------------------------------------------------------
# realisations


def structural_io_part(sys: ct.StateSpace) -> ct.StateSpace:
    """Keep the states structurally reachable from the inputs and reaching the outputs.

    Graph closure on the sparsity of ``A``, ``B``, ``C`` (exact zeros from the Jacobians): the
    dropped states cannot influence the input-output map, whatever their own dynamics.
    """
    A, B, C, D = (np.array(m, float) for m in (sys.A, sys.B, sys.C, sys.D))
    nz = np.abs(A) > 0
    obs = set(np.nonzero(np.any(np.abs(C) > 0, axis=0))[0])
    grow = True
    while grow:
        new = {j for j in range(A.shape[0]) if any(nz[i, j] for i in obs)} - obs
        obs |= new
        grow = bool(new)
    ctr = set(np.nonzero(np.any(np.abs(B) > 0, axis=1))[0])
    grow = True
    while grow:
        new = {i for i in range(A.shape[0]) if any(nz[i, j] for j in ctr)} - ctr
        ctr |= new
        grow = bool(new)
    keep = sorted(obs & ctr)
    labels = list(getattr(sys, "state_labels", [])) or [f"x{i}" for i in range(A.shape[0])]
    return ct.ss(A[np.ix_(keep, keep)], B[keep], C[:, keep], D, sys.dt,
                 states=[labels[i] for i in keep])


def minimal_realization(sys: ct.StateSpace, tol: float = 1e-9) -> ct.StateSpace:
    """Balanced, controllable and observable part of a discrete ``sys`` (same transfer)."""
    sys = structural_io_part(sys)
    A, B, C, D = (np.array(m, float) for m in (sys.A, sys.B, sys.C, sys.D))
    if A.size == 0:
        return ct.ss(A, B, C, D, sys.dt)
    _, (sc, perm) = matrix_balance(A, permute=False, separate=True)
    A = A * (1.0 / sc)[:, None] * sc[None, :]
    B = B / sc[:, None]
    C = C * sc[None, :]
    A, B, C = controllable_part(A, B, C, tol)
    if A.size:
        At, Ct, Bt = controllable_part(A.T, C.T, B.T, tol)
        A, B, C = At.T, Bt.T, Ct.T
    return ct.ss(A, B, C, D, sys.dt)


#: |z| above which a mode counts as unstable (below: inside or on the unit circle; a mode on
#: the circle is the free drift of an unheld joint or a lossless integrator, which the
#: frequency-domain tests treat through their DC limit)
UNSTABLE_MODULUS = 1.0 + 1e-6


def system_stability(full: ct.StateSpace, minimal: ct.StateSpace | None = None) -> dict:
    """Whether a frequency-domain test of ``full`` can certify anything: its modes outside
    the unit circle, and which of them its input-output map (``minimal``, default
    :func:`minimal_realization` of ``full``) cannot see.

    Returns ``spectral_radius`` (of every state of ``full``), ``spectral_radius_io`` (of the
    minimal part), ``stable`` (no mode with ``|z| > UNSTABLE_MODULUS``), ``unstable`` (each
    unstable mode: ``modulus``, ``frequency_rad_s``, ``rate_per_s``, ``hidden``: not an
    eigenvalue of the minimal part, i.e. not controllable from the input or not observable
    at the output) and ``hidden`` (any unstable mode hidden).
    """
    T = full.dt
    A = np.asarray(full.A, float)
    lam = np.linalg.eigvals(A) if A.size else np.zeros(0, complex)
    mn = minimal_realization(full) if minimal is None else minimal
    Am = np.asarray(mn.A, float)
    lam_m = np.linalg.eigvals(Am) if Am.size else np.zeros(0, complex)
    out = []
    for z in lam[np.abs(lam) > UNSTABLE_MODULUS]:
        if z.imag < -1e-12:
            continue  # one of each conjugate pair
        seen = lam_m.size and np.min(np.abs(lam_m - z)) <= 1e-6 * max(1.0, abs(z))
        out.append({"modulus": float(abs(z)), "frequency_rad_s": float(abs(np.angle(z)) / T),
                    "rate_per_s": float(np.log(abs(z)) / T), "hidden": not bool(seen)})
    return {"spectral_radius": float(np.max(np.abs(lam))) if lam.size else 0.0,
            "spectral_radius_io": float(np.max(np.abs(lam_m))) if lam_m.size else 0.0,
            "stable": not out, "unstable": out, "hidden": any(u["hidden"] for u in out)}


def static_stiffness(H: ct.StateSpace, theta: float = 1e-8) -> np.ndarray:
    """The eigenvalues of the symmetric part of ``H(e^{jθ})`` as ``θ → 0`` (``θ = 1e-8``):
    the static stiffness (N m/rad) of the environment ``τ = −H q``. A negative one is a spring
    that pushes away from the rest (an energy source at DC), which Colgate's frequency
    condition does not test."""
    from analysis.lti.lmi import ss_freqresp

    G = ss_freqresp(*(np.asarray(m, float) for m in (H.A, H.B, H.C, H.D)),
                    np.exp(1j * np.array([theta])))[0]
    return np.linalg.eigvalsh(0.5 * (G + G.conj().T).real)


def negative_stiffness(k: np.ndarray) -> bool:
    """Whether static stiffness eigenvalues ``k`` have a negative one beyond rounding."""
    k = np.asarray(k, float)
    return bool(k.size and k.min() < -1e-7 * max(1.0, float(np.abs(k).max())))


def port_system(equilibrium: Equilibrium, *, jacobians: LoopJacobians | None = None
                ) -> ct.StateSpace:
    """The loop seen from the human's port with the hand cut out: the human torque in, the
    device velocity out (one period, every state kept)."""
    return linearize_loop(equilibrium.scenario, equilibrium, inputs=("human_torque",),
                          outputs=("device_velocity",), include_human=False,
                          jacobians=jacobians)


def environment_system(equilibrium: Equilibrium, *, jacobians: LoopJacobians | None = None
                       ) -> ct.StateSpace:
    """:func:`environment_tf` before its minimal realisation (every state kept), sign
    included: for :func:`system_stability`."""
    sys = linearize_loop(
        equilibrium.scenario, equilibrium, inputs=("device_position",),
        outputs=("device_torque",), include_human=False, break_at="device_position",
        extra_cuts=[("coupling", "human_force")], jacobians=jacobians,
    )
    return -sys


# ---------------------------------------------------------------------------------------------
# Colgate's environment


def environment_tf(equilibrium: Equilibrium, *, jacobians: LoopJacobians | None = None
                   ) -> ct.StateSpace:
    """``H(z)`` with ``τ_k = −H(z) y_k``: device position samples to minus the held command.

    The coupling's reading of the device position is cut and driven by ``y_k``; its reading of
    the human force (the transparent coupling's) is cut too, i.e. the estimate is frozen at its
    equilibrium value. The device and the observer drop out; what is left is coupling + proxy +
    walls, minimal.
    """
    sys = linearize_loop(
        equilibrium.scenario, equilibrium, inputs=("device_position",),
        outputs=("device_torque",), include_human=False, break_at="device_position",
        extra_cuts=[("coupling", "human_force")], jacobians=jacobians,
    )
    H = -minimal_realization(sys)
    return H


def colgate_index(H: ct.StateSpace, b_d: Sequence[float], **kw) -> Any:
    """Smallest extra scalar damping ``ν`` with ``b_d + ν I`` passive for ``H`` (Colgate).

    ``He{(1 − e^{−jθ})((B_d + ν I) − (T/2) H)} ⪰ 0`` is Colgate's condition for
    ``H' = H − (2/T) B_d`` with device damping ``ν``: returns
    ``min_device_damping(H', ...)`` (its ``b_min`` is ``ν``, negative when ``b_d`` has excess).
    """
    T = H.dt
    Bd = np.diag(np.asarray(b_d, float))
    Hp = ct.ss(H.A, H.B, H.C, np.asarray(H.D) - (2.0 / T) * Bd, T)
    return min_device_damping(Hp, **kw)


# ---------------------------------------------------------------------------------------------
# passivity at the human's port, lifted


@dc.dataclass
class PortPassivity:
    """Passivity index of the human's port from the lifted model with ``N`` sub-steps.

    ``index`` (N m s/rad): smallest extra device damping ``ν`` for which
    ``∫ F_hᵀ q̇ dt + ν ∫ q̇ᵀ q̇ dt ≥ −β`` (storage ``xᵀ P x``, ``P ⪰ 0``). ``passive`` iff the LMI
    solved, verified, and ``index <= 0`` (to ``tol``).
    """

    N: int
    index: float
    passive: bool
    status: str
    verified: bool
    order: int
    lmi: LmiResult | None
    solve_time: float
    index_sweep: float = float("nan")
    omega_worst: float = float("nan")
    method: str = "sweep"
    dc_limit: dict = dc.field(default_factory=dict)


def _dissipativity_lmi(A, B, C, D, solvers=("CLARABEL", "SCS")) -> LmiResult:
    """min ν s.t. ∃ P ⪰ 0: [AᵀPA−P, AᵀPB; BᵀPA, BᵀPB] ⪯ ½[0 Cᵀ; C D+Dᵀ] + ν [C D]ᵀ[C D]."""
    n, m = B.shape
    # normalise the output so that ν is in units of the original
    P = cp.Variable((n, n), symmetric=True, name="P")
    nu = cp.Variable(name="nu")
    CD = np.hstack([C, D])
    G = CD.T @ CD
    S = 0.5 * np.block([[np.zeros((n, n)), C.T], [C, D + D.T]])
    AB = np.hstack([A, B])
    E = np.vstack([np.eye(n), np.zeros((m, n))])  # picks x
    lhs = AB.T @ P @ AB - E @ P @ E.T
    F = S + nu * G - lhs
    F = 0.5 * (F + F.T)
    sc = max(float(np.max(np.abs(S))), 1e-300)
    prob = cp.Problem(cp.Minimize(nu), [P >> 0, F / sc >> 0])
    # each solver on its own, and the first whose point *verifies* wins: a solver's
    # "optimal_inaccurate" point may check out while another's "optimal" one (SCS at its
    # default accuracy) does not
    res = None
    for name in solvers:
        out = solve(prob, (name,))
        r = LmiResult.from_outcome(out, order=n)
        if out.status in ("optimal", "optimal_inaccurate") and P.value is not None:
            Pv = 0.5 * (P.value + P.value.T)
            nv = float(nu.value)
            Fv = S + nv * G - (AB.T @ Pv @ AB - E @ Pv @ E.T)
            tol = 1e-7 * max(1.0, float(np.max(np.abs(Fv))))
            r.value = nv
            r.certificate = {"P": Pv}
            r.margin = min(min_eig(Fv) / sc, min_eig(Pv))
            r.verified = bool(min_eig(Fv) >= -tol * sc * 10 and min_eig(Pv) >= -1e-6 * max(
                1.0, float(np.max(np.abs(Pv)))))
        elif out.status == "infeasible":
            r.value = float("inf")
        if res is None or (r.verified and not res.verified):
            res = r
        if r.verified:
            break
    return res


def lifted_index_dc_limit(A, B, C, D, *, tol: float = 1e-7) -> dict:
    """The ``θ → 0`` (``z → 1``) limit of ``λmax(−He Z(e^{jθ}))``, ``Z = G⁻¹``, analytically.

    ``Z`` is realised as the inverse system (``G``'s feedthrough is invertible); its poles at
    ``z = 1`` (the zeros of the port admittance at DC, e.g. a joint held by a wall) are split
    off by an ordered Schur form and a Sylvester equation, ``Z = R/(z − 1) + Z_r(z)``. With
    ``1/(e^{jθ} − 1) = −1/2 − j cot(θ/2)/2``:

    * ``R`` symmetric: the limit is finite, ``λmax(R/2 − sym Z_r(1))``;
    * ``R`` not symmetric: ``−He Z`` has the eigenvalue ``cot(θ/2) ‖R − Rᵀ‖/4 → ∞``; the index
      is not finite and grows like ``growth/θ`` (``θ = ωT``, ``growth = ‖R − Rᵀ‖/2``);
    * a pole of higher order at ``z = 1``: not finite either.

    Returns ``{"value", "finite", "growth", "poles_at_1"}``.
    """
    from scipy.linalg import schur, solve_sylvester

    A, B, C, D = (np.asarray(m, float) for m in (A, B, C, D))
    Di = np.linalg.inv(D)
    Az, Bz, Cz, Dz = A - B @ Di @ C, B @ Di, -Di @ C, Di
    n = Az.shape[0]
    if n == 0:
        return {"value": float(np.linalg.eigvalsh(-sym(Dz))[-1]), "finite": True,
                "growth": 0.0, "poles_at_1": 0}
    scale = max(1.0, float(np.max(np.abs(Az))))
    T_, U, k = schur(Az, output="real", sort=lambda re, im: abs(complex(re, im) - 1.0)
                     <= tol * scale)
    Bt, Ct = U.T @ Bz, Cz @ U
    if k == 0:
        Z1 = Dz + Ct @ np.linalg.solve(np.eye(n) - T_, Bt)
        return {"value": float(np.linalg.eigvalsh(-sym(Z1))[-1]), "finite": True,
                "growth": 0.0, "poles_at_1": 0}
    T11, T12, T22 = T_[:k, :k], T_[:k, k:], T_[k:, k:]
    # block-diagonalise: [I X; 0 I]⁻¹ T [I X; 0 I] = diag(T11, T22) with T11 X − X T22 = −T12
    X = solve_sylvester(T11, -T22, -T12) if n > k else np.zeros((k, 0))
    B1 = Bt[:k] - X @ Bt[k:]
    C1, C2 = Ct[:, :k], Ct[:, k:] + Ct[:, :k] @ X
    B2 = Bt[k:]
    Zr1 = Dz + (C2 @ np.linalg.solve(np.eye(n - k) - T22, B2) if n > k else 0.0)
    N11 = T11 - np.eye(k)
    if np.max(np.abs(N11)) > 1e3 * tol * scale:  # a Jordan block at 1: 1/(z−1)² terms
        return {"value": float("inf"), "finite": False, "growth": float("inf"), "poles_at_1": k}
    R = C1 @ B1
    skew = 0.5 * (R - R.T)
    nrm = float(np.linalg.norm(skew, 2))
    # noise relative to the impedance's size (a spurious split pole has a tiny residue)
    if nrm > 1e-6 * max(float(np.linalg.norm(R, 2)), float(np.linalg.norm(Zr1, 2)), 1e-300):
        return {"value": float("inf"), "finite": False, "growth": nrm, "poles_at_1": k}
    return {"value": float(np.linalg.eigvalsh(sym(0.5 * R) - sym(Zr1))[-1]), "finite": True,
            "growth": 0.0, "poles_at_1": k}


def lifted_index_sweep(R: ct.StateSpace, n_freq: int = 400) -> tuple[float, float, dict]:
    """``sup_θ min{ν : He G(e^{jθ}) + ν G^H G ⪰ 0}`` of a stable lifted ``G``, its frequency
    (rad/s; 0 when the supremum is the DC limit) and the analytic DC limit
    (:func:`lifted_index_dc_limit`).

    The frequency-domain form of the same dissipativity (supply ``wᵀy + ν yᵀy``) as the LMI.
    With ``G`` invertible (the lifted feedthrough is) it is ``λmax(−He G⁻¹)``: the extra
    damping that makes the lifted impedance positive real. The grid runs from ``θ = 1e-6`` to
    ``π`` and the ``θ → 0`` limit is taken analytically, so the supremum is over the whole band.
    """
    from analysis.lti.lmi import ss_freqresp

    A, B, C, D = (np.asarray(m, float) for m in (R.A, R.B, R.C, R.D))
    # below θ = 1e-6 the inverse is ill-conditioned (Z has its pole at z = 1 there, and
    # He Z is a difference of large numbers); the θ → 0 limit is taken analytically instead
    th = np.unique(np.concatenate([np.linspace(0.0, np.pi, n_freq)[1:],
                                   np.logspace(-6, np.log10(np.pi), n_freq)]))
    G = ss_freqresp(A, B, C, D, np.exp(1j * th), method="solve")  # inverted below: exact
    # He G + ν GᴴG ⪰ 0  <=>  He(G⁻¹) + ν I ⪰ 0  (congruence by G⁻¹): ν ≥ λmax(−He Z), Z = G⁻¹
    best, arg = -np.inf, 0.0
    for k in range(th.size):
        Z = np.linalg.inv(G[k])
        lam = np.linalg.eigvalsh(-0.5 * (Z + Z.conj().T))[-1]
        if lam > best:
            best, arg = float(lam), float(th[k])
    dc_lim = lifted_index_dc_limit(A, B, C, D)
    if dc_lim["value"] >= best:
        best, arg = dc_lim["value"], 0.0
    return best, arg / R.dt, dc_lim


def port_passivity_index(
    equilibrium: Equilibrium,
    N: int = 16,
    *,
    jacobians: LoopJacobians | None = None,
    solvers: tuple[str, ...] = ("CLARABEL", "SCS"),
    tol: float = 1e-7,
    method: str = "sweep",
    n_freq: int = 400,
    lmi_max_order: int = 30,
) -> PortPassivity:
    """Passivity index of the human's port (force in, device velocity out), ``N`` sub-steps.

    The lifted model (:func:`~analysis.sampled_loop.linearize.lifted_port_model`, human cut out of the
    loop) is reduced to its minimal part, and the discrete KYP LMI of the supply rate
    ``h Σ (w_iᵀ y_i + ν y_iᵀ y_i)`` is solved for the smallest ``ν``. As ``N → ∞`` the supply
    tends to ``∫ F_hᵀ q̇ + ν q̇ᵀ q̇ dt`` and ``ν*`` to the extra damping needed (for vc it tends
    to :func:`colgate_index` of :func:`environment_tf`).
    """
    t0 = time.perf_counter()
    J = jacobians or LoopJacobians(equilibrium)
    L = lifted_port_model(equilibrium, N, jacobians=J)
    R = minimal_realization(L)
    A, B, C, D = (np.asarray(m, float) for m in (R.A, R.B, R.C, R.D))
    if A.shape[0] == 0:
        A, B, C = np.zeros((1, 1)), np.zeros((1, B.shape[1])), np.zeros((C.shape[0], 1))
    if method not in ("sweep", "lmi", "both"):
        raise ValueError(f"method={method!r} must be 'sweep', 'lmi' or 'both'")
    nu_s, om, dc_lim = (lifted_index_sweep(ct.ss(A, B, C, D, R.dt), n_freq)
                        if method != "lmi" else (float("nan"), float("nan"), {}))
    lmi = None
    if method == "both" and np.isfinite(nu_s):
        # a Riccati storage just above the sweep's index, checked on the KYP inequality: with
        # the sweep's lower bound it brackets the index in [ν_sweep, ν_sweep + δ]. δ steps up
        # by half decades from 1e-6 relative: close to the index the Riccati pencil touches the
        # unit circle (at DC for the transparent coupling in contact) and scipy's DARE either
        # fails or returns a solution that is not a storage (the check rejects it), and which
        # offsets work moves with rounding-level changes of the model
        for rel in RICCATI_OFFSETS:
            nu_c = nu_s + max(rel * abs(nu_s), 1e-12)
            cert = dissipativity_certificate(
                A, B, nu_c * C.T @ C, 0.5 * C.T + nu_c * C.T @ D,
                0.5 * (D + D.T) + nu_c * D.T @ D)
            if cert.verified:
                cert.value = nu_c
                cert.info["bracket"] = (float(nu_s), float(nu_c))
                lmi = cert
                break
    if lmi is None and method == "both" and (nu_s > tol or A.shape[0] > lmi_max_order):
        # an LMI certifies an upper bound on the index; a positive sweep value is itself a
        # counterexample to passivity (the frequency where the inequality fails), and above
        # lmi_max_order states an interior-point solve takes minutes
        why = ("the sweep already shows the port is not passive (a counterexample at "
               f"{om:.4g} rad/s); an LMI would only bound the index from above"
               if nu_s > tol else f"order {A.shape[0]} > lmi_max_order={lmi_max_order}")
        lmi = LmiResult(status="skipped", value=float("nan"), info={"reason": why})
    if lmi is None and method != "sweep":
        lmi = _dissipativity_lmi(A, B, C, D, solvers)
    if lmi is not None and lmi.status == "skipped":
        # verified only as "not passive" (the counterexample); a passive claim needs the LMI
        index, status, verified = nu_s, "skipped", bool(nu_s > tol)
    elif lmi is not None:
        ok = lmi.status in ("optimal", "optimal_inaccurate") and lmi.verified
        if method == "both":  # the LMI value must also agree with the sweep's
            ok = ok and abs(lmi.value - nu_s) <= 1.01e-2 * max(abs(nu_s), 1e-6)
        index, status, verified = float(lmi.value), lmi.status, bool(ok)
    else:
        index, status, verified = nu_s, "sweep", bool(np.isfinite(nu_s))
    return PortPassivity(
        N=int(N), index=index, passive=bool(verified and index <= tol),
        status=status, verified=verified, order=int(A.shape[0]), lmi=lmi,
        solve_time=time.perf_counter() - t0, index_sweep=nu_s, omega_worst=om, method=method,
        dc_limit=dc_lim,
    )


def port_passivity_study(
    equilibrium: Equilibrium,
    Ns: Sequence[int] = (4, 8, 16),
    *,
    jacobians: LoopJacobians | None = None,
    n_freq: int = 400,
) -> dict:
    """The human port's passivity index for a sequence of liftings ``N``, and whether it
    converged in ``N``.

    Each ``N`` gives the index over the whole band (sweep down to ``θ = 1e-6`` and the
    analytic DC limit). With successive differences ``d_i`` shrinking by a ratio ``r < 0.75``
    the sequence is taken as converging geometrically; the extrapolated value is
    ``ν_N + d_last r/(1 − r)``, and ``converged`` needs ``|d_last| <= 10 %`` of ``|ν_N|`` as
    well. Otherwise the report says it did not converge, and by how much the last doubling of
    ``N`` changed it; the passivity verdict is then only verified when every ``ν_N`` and the
    extrapolation have the same sign.
    """
    J = jacobians or LoopJacobians(equilibrium)
    rows = []
    for N in Ns:
        p = port_passivity_index(equilibrium, int(N), jacobians=J, n_freq=n_freq)
        rows.append({"N": int(N), "index": p.index, "omega_worst": p.omega_worst,
                     "dc_limit": p.dc_limit, "order": p.order})
    v = np.array([r["index"] for r in rows], float)
    out: dict = {"lifted": rows, "index": float(v[-1]), "N": int(Ns[-1]),
                 "omega_worst": rows[-1]["omega_worst"]}
    if not np.all(np.isfinite(v)):
        out.update(converged=False, extrapolated=float("inf") if np.isinf(v[-1]) else None,
                   change_last=None, passive=False, verified=bool(np.all(np.isinf(v))),
                   sentence=("not finite: the index grows without bound toward DC "
                             f"(growth {rows[-1]['dc_limit'].get('growth')})"))
        return out
    d = np.diff(v)
    r = float(abs(d[-1] / d[-2])) if len(d) >= 2 and d[-2] != 0 else float("nan")
    geometric = bool(len(d) >= 2 and np.isfinite(r) and r < 0.75)
    ext = float(v[-1] + d[-1] * r / (1 - r)) if geometric else None
    settled = bool(abs(d[-1]) <= 1e-6 * max(abs(v[-1]), 1e-12))  # no longer moves with N
    if settled:
        ext = float(v[-1])
    converged = bool(settled or (geometric and abs(d[-1]) <= 0.1 * max(abs(v[-1]), 1e-12)))
    signs = {bool(x <= 0) for x in v} | ({bool(ext <= 0)} if ext is not None else set())
    passive = bool(v[-1] <= 0)
    verified = bool(converged or len(signs) == 1)
    unit = "N m s/rad"
    if converged:
        sent = (f"{v[-1]:.4g} {unit} at N = {Ns[-1]} (extrapolated {ext:.4g}; the last "
                f"doubling of N changed it by {d[-1]:+.2g})")
    else:
        sent = (f"not converged in N: {', '.join(f'{x:.4g}' for x in v)} for N = "
                f"{', '.join(str(int(n)) for n in Ns)} (the last doubling changed it by "
                f"{d[-1]:+.3g}, {abs(d[-1]) / max(abs(v[-1]), 1e-300):.0%})")
    where = ("at DC (the z → 1 limit)" if out["omega_worst"] == 0.0
             else f"at {out['omega_worst']:.4g} rad/s")
    out.update(converged=converged, extrapolated=ext, change_last=float(d[-1]),
               ratio=r, passive=passive, verified=verified,
               sentence=f"{sent}, worst {where}")
    return out


# ---------------------------------------------------------------------------------------------
# stability


def closed_loop(equilibrium, jacobians=None) -> ct.StateSpace:
    """The loop with the hand closed (an additive human torque in; device position and
    velocity, proxy position and the force estimate out), every state kept."""
    sys = linearize_loop(
        equilibrium.scenario, equilibrium, inputs=("human_torque",),
        outputs=("device_position", "device_velocity", "proxy_position", "human_torque_estimate"),
        include_human=True, jacobians=jacobians,
    )
    return sys


@dc.dataclass
class LoopStability:
    spectral_radius: float
    stable: bool
    critical: dict
    lyapunov: LmiResult
    margins: list[dict]
    eigenvalues: np.ndarray
    order: int
    multiloop_disk: dict = dc.field(default_factory=dict)
    #: each joint's broken loop (minimal realisation), as the margins were computed from it
    loops: list = dc.field(default_factory=list)


def loop_stability(
    equilibrium: Equilibrium, *, jacobians: LoopJacobians | None = None,
    disk_method: str = "both",
    solvers: tuple[str, ...] = ("CLARABEL", "SCS"),
) -> LoopStability:
    """Spectral radius, Lyapunov certificate, per-joint margins and the multi-loop disk margin.

    The loop is broken at one joint's zero-order hold at a time (:func:`broken_loop`, the other
    joints closed; negative-feedback convention), then
    :func:`~analysis.lti.stability.loop_margins` and :func:`~analysis.lti.stability.disk_margin`; all
    joints at once for :func:`~analysis.lti.stability.multiloop_disk_margin`.
    The Lyapunov LMI is solved on the minimal realisation of the closed loop (the spectral
    radius is from the full model minus inert states and agrees with it), unless the full
    model has an unstable mode the minimal one lacks: then both are of the full model.
    """
    J = jacobians or LoopJacobians(equilibrium)
    full = closed_loop(equilibrium, J)
    cl = minimal_realization(full)
    A = np.asarray(cl.A, float)
    # an unstable mode is instability whether or not the human port and the outputs see it
    # (the minimal realisation drops modes it cannot see, and with modes growing by 1e13 per
    # tick its balancing can drop everything): the full loop's spectral radius bounds it
    A_full = np.asarray(full.A, float)
    rho_full = float(np.max(np.abs(np.linalg.eigvals(A_full)))) if A_full.size else 0.0
    rho_min = spectral_radius(A) if A.size else 0.0
    hidden = rho_full > 1.0 + 1e-6 and rho_full > rho_min * (1.0 + 1e-6) + 1e-12
    if hidden or not A.size:
        A = A_full
    rho = spectral_radius(A) if A.size else 0.0
    lyap = lyapunov_certificate(A, solvers=solvers)
    n = J.n
    margins, loops = [], []
    for j in range(n):
        Lr = minimal_realization(broken_loop(J, [j]))
        loops.append(Lr)
        try:
            lm = loop_margins(Lr)
            lmd = dc.asdict(lm)
        except Exception as exc:  # noqa: BLE001 - python-control raises various errors
            lmd = {"error": str(exc)}
        try:
            dm = disk_margin(Lr, method=disk_method, solvers=solvers)
            dmd = {k: v for k, v in dc.asdict(dm).items() if k != "lmi"}
            dmd["lmi_status"] = None if dm.lmi is None else dm.lmi.status
        except Exception as exc:  # noqa: BLE001
            dmd = {"error": str(exc)}
        margins.append({"joint": j, "loop": lmd, "disk": dmd, "order": int(Lr.nstates)})
    try:
        ml = multiloop_disk_margin(minimal_realization(broken_loop(J)))
        multiloop = dc.asdict(ml)
    except Exception as exc:  # noqa: BLE001
        multiloop = {"error": str(exc)}
    return LoopStability(
        spectral_radius=rho, stable=bool(rho < 1.0), critical=critical_mode(A, J.T),
        lyapunov=lyap, margins=margins, eigenvalues=np.linalg.eigvals(A), order=A.shape[0],
        multiloop_disk=multiloop, loops=loops,
    )


def broken_loop(J: LoopJacobians, joints: Sequence[int] | None = None) -> ct.StateSpace:
    """The loop broken at the zero-order hold of the device torque of ``joints``.

    Input ``u_k``: the torque the hold applies to those joints over ``[t_k, t_k+1)``; output
    ``y_k``: the coupling's torque command for them computed at ``t_k`` (negative-feedback
    convention, ``L = −∂y/∂u``). The hold is a state of its own, ``m_k = u_k−1``: at ``t_k``
    every discrete system that reads the device's torque (the sampled observer through the
    applied torque) reads the torque held over the *last* period, as in the real loop, and the
    device flows with ``u_k`` after the tick. Closing ``u = y`` therefore gives back the full
    loop exactly: its eigenvalues plus one zero per cut joint (the hold's copy of the
    coupling's state), ``tests/unit/test_loop_cuts.py``. All other joints stay closed.
    """
    joints = list(range(J.n)) if joints is None else [int(j) for j in joints]
    p = len(joints)
    sl = J.u_off[("device", "torque")]
    rows = [sl.start + j for j in joints]
    E = np.zeros((J.nU, p))
    E[rows, range(p)] = 1.0
    W = J.W.copy()
    W[rows, :] = 0.0
    M = np.eye(J.nY) - J.Dy @ W
    Yx = np.linalg.solve(M, J.Cy)
    Yu = np.linalg.solve(M, J.Dy @ E)
    Px, Pu = W @ Yx, W @ Yu + E
    nc, nd = J.smap.nc, J.smap.nd
    Tx, Tm = J.Gx + J.Gu @ Px, J.Gu @ Pu  # the tick reads the held torque m_k
    Fx, Au = J.Fx + J.Fu @ Px, J.Fu @ Pu  # the flow runs on the new one, u_k
    Phi, Gd, Gu = J.zoh(Fx[:, :nc], Fx[:, nc:], Au, J.T)
    S = np.vstack([np.hstack([np.eye(nc), np.zeros((nc, nd))]), Tx])
    Rm = np.vstack([np.zeros((nc, p)), Tm])
    Fl = np.block([[Phi, Gd], [np.zeros((nd, nc)), np.eye(nd)]])
    Flu = np.vstack([Gu, np.zeros((nd, p))])
    nX = nc + nd
    A = np.block([[Fl @ S, Fl @ Rm], [np.zeros((p, nX)), np.zeros((p, p))]])
    B = np.vstack([Flu, np.eye(p)])
    so = J.y_off[("coupling", "device_torque")]
    sel = np.zeros((p, J.nY))
    sel[range(p), [so.start + j for j in joints]] = 1.0
    C = np.hstack([sel @ Yx @ S, sel @ Yx @ Rm])
    D = sel @ Yu
    names = [nm.replace(".", "_") for nm in J.smap.names] + [f"hold_tau{j}" for j in joints]
    return ct.ss(A, B, -C, -D, J.T, states=names,
                 inputs=[f"held_torque[{j}]" for j in joints],
                 outputs=[f"torque_command[{j}]" for j in joints])


def hold_state_of_full_loop(J: LoopJacobians, joints: Sequence[int] | None = None) -> np.ndarray:
    """``m = c X``: the torque the full loop's hold applies to ``joints`` before the tick at the
    pre-tick state ``X`` (the coupling's command of the last period)."""
    joints = list(range(J.n)) if joints is None else [int(j) for j in joints]
    Yx = np.linalg.solve(np.eye(J.nY) - J.Dy @ J.W, J.Cy)
    so = J.y_off[("coupling", "device_torque")]
    return Yx[[so.start + j for j in joints]]


# ---------------------------------------------------------------------------------------------
# robust stability over a sampled grid


@dc.dataclass
class RobustStability:
    """Stability over a sampled grid of vertices (NOT a proof between grid points)."""

    vertices: list[dict]
    all_stable: bool | None  # None: some vertex's equilibrium did not converge
    worst_spectral_radius: float
    common_lyapunov: LmiResult | None
    common_lyapunov_note: str


def robust_stability(
    scenario: Scenario,
    *,
    hand_setpoint: Sequence[float],
    inertia_scales: Sequence[float] = (0.7, 1.0, 1.3),
    human_stiffness: Sequence[float] = (0.05, 0.1, 0.2),
    human_damping: Sequence[float] = (0.005, 0.01, 0.02),
    solvers: tuple[str, ...] = ("CLARABEL", "SCS"),
    find_common_lyapunov: bool = True,
) -> RobustStability:
    """Spectral radius at every vertex of a grid, and one Lyapunov matrix for all of them.

    For each device-inertia-estimate scale the equilibrium with the hand at ``hand_setpoint``
    (the scenario's hand impedance) is found and linearised once; the hand's impedance then
    varies over the grid with that hold's force fixed (:class:`~analysis.sampled_loop.hand_stability.
    HandLoop`: same equilibrium state, only the hand's rows of the model change). The state
    coordinates are the same at every vertex, so a common ``P`` is meaningful. A common ``P``
    over the vertices certifies the polytope of the *vertex matrices* (and arbitrary switching
    among them) — the true parameter dependence is nonlinear, so this is a sampled check. A
    scale whose equilibrium does not converge gives vertices marked not verified, never used.
    """
    verts, As = [], []
    for sc in inertia_scales:
        s = copy.deepcopy(scenario)
        s.device.inertia_estimate_scale = float(sc)
        s.validate()
        eq = find_equilibrium(s, hand_setpoint=hand_setpoint)
        loop = HandLoop(eq) if eq.converged else None
        for K in human_stiffness:
            for B in human_damping:
                v = {"inertia_estimate_scale": sc, "K_h": K, "B_h": B,
                     "equilibrium_converged": eq.converged,
                     "equilibrium_residual": max(eq.residual_continuous, eq.residual_discrete)}
                if loop is None:  # never used as a value
                    verts.append(v | {"spectral_radius": None, "stable": None})
                    continue
                A = loop.A(K, B)
                rho = spectral_radius(A)
                verts.append(v | {"spectral_radius": rho, "stable": bool(rho < 1.0)})
                As.append(A)
    for v, A in zip([v for v in verts if v["spectral_radius"] is not None], As):
        cert = lyapunov_certificate(A, solvers=solvers) if v["stable"] else None
        v["lyapunov_verified"] = None if cert is None else bool(cert.ok)
    shapes = {A.shape for A in As}
    cl, note = None, ""
    if not find_common_lyapunov:
        note = ("each vertex stable by its own spectral radius and Lyapunov certificate (a "
                "sampled check, not a proof between the grid points); no common Lyapunov "
                "matrix was sought (robust_stability(..., find_common_lyapunov=True))")
    elif len(shapes) == 1:
        # common balancing of the vertex matrices for conditioning
        _, (sc_, _) = matrix_balance(As[len(As) // 2], permute=False, separate=True)
        Ab = [A * (1.0 / sc_)[:, None] * sc_[None, :] for A in As]
        cl = common_lyapunov(Ab, solvers=solvers)
        note = ("common P over the sampled vertex matrices (in a balanced basis); a sampled "
                "check, not a proof for parameters between the grid points")
    else:
        note = "vertex models have different reduced orders: no common Lyapunov LMI"
    bad = [v for v in verts if not v["equilibrium_converged"]]
    if bad:
        note += (f"; {len(bad)} of {len(verts)} vertices have no converged equilibrium and are "
                 "not verified")
    rhos = [v["spectral_radius"] for v in verts if v["spectral_radius"] is not None]
    return RobustStability(
        vertices=verts,
        all_stable=None if bad else all(v["stable"] for v in verts),
        worst_spectral_radius=max(rhos) if rhos else float("nan"),
        common_lyapunov=cl, common_lyapunov_note=note,
    )


# ---------------------------------------------------------------------------------------------
# the human-stiffness stability boundary


@dc.dataclass
class StiffnessBoundary:
    K_critical: float
    frequency_rad_s: float
    critical_eigenvalue: list
    bracket: tuple[float, float]
    iterations: int
    B_h: float
    history: list[tuple[float, float]]


def human_stiffness_boundary(
    scenario: Scenario,
    *,
    hand_setpoint: Sequence[float] | None = None,
    B_h: float | None = None,
    K_lo: float = 0.0,
    K_hi: float = 2.0,
    rtol: float = 1e-3,
) -> StiffnessBoundary:
    """Smallest human stiffness ``K_h`` (same on every joint) in ``[K_lo, K_hi]`` at which the
    loop loses stability, at the equilibrium with the hand at ``hand_setpoint`` (default: the
    device's start), the hand's force there held fixed.

    The first boundary of :func:`analysis.sampled_loop.hand_stability.stiffness_intervals` (which finds
    them all; use it when stability may return at larger ``K_h``). Raises if the loop is stable
    on the whole range, or if the equilibrium did not converge.
    """
    qh = list(scenario.device.q0) if hand_setpoint is None else list(hand_setpoint)
    eq = find_equilibrium(scenario, hand_setpoint=qh)
    if not eq.converged:
        raise ValueError(f"the equilibrium with the hand at {qh} did not converge (residuals "
                         f"{eq.residual_continuous:.2e}, {eq.residual_discrete:.2e})")
    loop = HandLoop(eq)
    si = stiffness_intervals(loop, B_h=B_h, K_range=(K_lo, K_hi),
                             xtol=min(rtol, 1e-6) if rtol else 1e-6)
    loss = [c for c in si.crossings if c["becomes"] == "unstable"]
    if not loss:
        raise ValueError(f"K_h in [{K_lo}, {K_hi}] does not bracket the boundary: "
                         f"{si.sentence()}")
    c = loss[0]
    m = loop.critical(min(K_hi, c["K"] * (1 + 1e-9) + 1e-12), si.B_h)
    return StiffnessBoundary(
        K_critical=c["K"], frequency_rad_s=c["frequency_rad_s"],
        critical_eigenvalue=m["eigenvalue"], bracket=c["bracket"],
        iterations=len(si.grid_K), B_h=si.B_h,
        history=list(zip(si.grid_K, si.grid_rho)),
    )
