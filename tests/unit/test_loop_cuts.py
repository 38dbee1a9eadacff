"""Loops broken at the zero-order hold are the loop: closed at unit gain, every broken loop
(one joint, or all at once) gives back the full loop's dynamics exactly.

Two checks per case, both independent of the margins computed from the broken loops:

* the intertwining identity ``A_cl V = V A_full`` with ``V = [I; c]`` (``c`` the coupling's
  torque command of the last period, the hold's copy of the coupling state), to 1e-9;
* the closed broken loop's eigenvalues are the full loop's plus one zero per cut joint.
"""

import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment

from analysis.sampled_loop.equilibrium import find_equilibrium
from analysis.sampled_loop.linearize import LoopJacobians
from analysis.sampled_loop.loop_passivity import broken_loop, closed_loop, hold_state_of_full_loop
from vtc_drake.scenarios import contact_task


def _closed(L):
    A, B, C, D = (np.asarray(m, float) for m in (L.A, L.B, L.C, L.D))
    p = B.shape[1]
    return A - B @ np.linalg.solve(np.eye(p) + D, C)  # u = −L u: negative feedback at gain 1


@pytest.fixture(scope="module", params=[(k, T, smp) for k in ("vc", "transparent")
                                        for T in (0.5e-3, 1e-3, 2e-3)
                                        for smp in ("discrete", "continuous")],
                ids=lambda p: f"{p[0]}-T{p[1] * 1e3:g}ms-{p[2]}")
def loop(request):
    kind, T, sampling = request.param
    s = contact_task(kind)
    s.period = T
    s.observer.sampling = sampling
    s.validate()
    e = find_equilibrium(s, hand_setpoint=[1.75, 0.0])
    assert e.converged
    J = LoopJacobians(e)
    return J, np.asarray(closed_loop(e, J).A, float)


@pytest.mark.parametrize("joints", [[0], [1], [0, 1]], ids=["joint0", "joint1", "all"])
def test_broken_loop_closed_at_unit_gain_is_the_full_loop(loop, joints):
    J, A_full = loop
    L = broken_loop(J, joints)
    assert np.all(np.asarray(L.D) == 0.0)  # nothing passes through the hold within a period
    Acl = _closed(L)
    V = np.vstack([np.eye(A_full.shape[0]), hold_state_of_full_loop(J, joints)])
    scale = max(1.0, float(np.max(np.abs(A_full))))
    assert np.max(np.abs(Acl @ V - V @ A_full)) <= 1e-9 * scale
    lam_full = np.concatenate([np.linalg.eigvals(A_full), np.zeros(len(joints))])
    lam_cl = np.linalg.eigvals(Acl)
    cost = np.abs(lam_full[:, None] - lam_cl[None, :])
    r, c = linear_sum_assignment(cost)
    # eigenvalues of a cluster (the integrator-like modes at z = 1) move like sqrt(eps)
    assert np.max(cost[r, c]) < 1e-6
    assert max(abs(lam_cl)) == pytest.approx(max(abs(lam_full[:-len(joints)])), abs=1e-9)
