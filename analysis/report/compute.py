"""The report's numbers, one step a function: what was analysed, the equilibrium and its
contacts, stability, passivity (only where it can certify something), the loop's Z-width,
the hands that keep the loop stable, the exported linear model."""

from __future__ import annotations

import copy
import dataclasses as dc
import time
from typing import Any

import numpy as np

from analysis.lti.passivity import colgate_function, min_device_damping
from analysis.sampled_loop.equilibrium import find_equilibrium, smooth_loop
from analysis.sampled_loop.linearize import LoopJacobians
from analysis.sampled_loop.loop_passivity import (
    colgate_index,
    environment_system,
    environment_tf,
    loop_stability,
    port_passivity_index,
    port_passivity_study,
    robust_stability,
    system_stability,
)
from vtc_drake.config import Scenario

__all__ = ["contact_setpoint", "contacts_at", "inputs_table", "THRESHOLDS",
           "linear_vs_nonlinear", "passivity_mechanism"]

#: design thresholds the report flags margins against (the usual classical-control rules)
THRESHOLDS = {"gain_margin_db": 6.0, "phase_margin_deg": 30.0, "delay_margin_periods": 5.0,
              "disk_alpha": 0.5}

#: the robust grid's vertices
ROBUST_GRID = {"inertia_scales": (0.7, 1.0, 1.3), "K_h": (0.05, 0.2), "B_h": (0.005, 0.02)}


def contact_setpoint(scenario: Scenario) -> list[float]:
    """The hand set-point to analyse: the waypoint deepest inside the first wall, or with
    objects the waypoint that pushes farthest past the first contact on the straight way to it
    from the start (else q0)."""
    q0 = list(scenario.device.q0)
    if scenario.human.kind != "impedance":
        return q0
    if scenario.objects:
        from vtc_drake.models.geometry import first_contact, scenario_geometry

        g = scenario_geometry(scenario)
        best, beyond = q0, 0.0
        start = np.asarray(scenario.proxy.q0, float)
        for wp in scenario.human.waypoints:
            lam = first_contact(g, start, wp[1:])
            if lam is not None:
                past = (1.0 - lam) * float(np.linalg.norm(np.asarray(wp[1:]) - start))
                if past > beyond:
                    best, beyond = list(wp[1:]), past
        return best
    if not scenario.walls:
        return q0
    w = scenario.walls[0]
    best, depth = q0, 0.0
    for wp in scenario.human.waypoints:
        q = list(wp[1:])
        d = w.side * (q[w.joint] - w.position)
        if d > depth:
            best, depth = q, d
    return best


def contacts_at(eq) -> list[dict]:
    """Every contact row active at the equilibrium (the proxy penetrating): each joint wall
    (``walls[i]``, its joint, depth, force) and each (object, link) pair (object, link, depth,
    normal force), from the proxy's configuration there."""
    s = eq.scenario
    q = eq.q_proxy
    out = []
    for i, w in enumerate(s.walls):
        d = w.side * (q[w.joint] - w.position)
        if d > 0.0:
            out.append({"kind": "wall", "name": f"walls[{i}]", "link": f"joint {w.joint}",
                        "label": f"walls[{i}] on joint {w.joint}", "depth": float(d),
                        "force": float(eq.x[eq.names.index(f"proxy.lam{i}")])})
    if s.objects:
        from vtc_drake.models.geometry import object_label, scenario_geometry

        g = scenario_geometry(s)
        nw = len(s.walls)
        for c in g.contacts(q):
            if c.depth > 0.0:
                name = object_label(c.obj, g.objects[c.obj])
                key = f"proxy.lam{nw + c.pair}"
                lam = float(eq.x[eq.names.index(key)]) if key in eq.names else float("nan")
                out.append({"kind": "object", "name": name, "link": c.link,
                            "label": f"{name} on link {c.link}", "depth": float(c.depth),
                            "force": lam})
    return out


def _vec(v, p=4) -> str:
    return "[" + ", ".join(f"{float(x):.{p}g}" for x in np.asarray(v, float).ravel()) + "]"


def inputs_table(s: Scenario, qh, mechanism, left_out: list[str]) -> list[tuple[str, str]]:
    """What was analysed, as (row, value) text: the gains, periods, device, hand, environment."""
    n = s.num_joints
    B, K, bv = s.coupling.matrices(n)
    c = s.coupling
    rows = [("scenario", s.name), ("coupling", c.kind)]
    rows += [("K_vc (N m/rad)", _vec(np.diag(K))), ("B_vc (N m s/rad)", _vec(np.diag(B))),
             ("b_v, proxy damping (N m s/rad)", _vec(np.diag(bv)))]
    if c.kind == "transparent":
        rows += [("η, inertia scaling", f"{c.eta:g}"),
                 ("C_LE/C_EL terms", "on" if c.coupling_terms else "off"),
                 ("human force in the feedforward", c.human_force),
                 ("passivity mechanism", mechanism.kind)]
    rows += [("servo period T (s)", f"{s.period:g}"),
             ("observer", f"{s.observer.sampling}, c = {s.observer.c:g}, anti-wind-up "
                          f"{'on' if s.observer.antiwindup else 'off'}"),
             ("device damping b_d per joint (N m s/rad)", _vec(s.device.damping)),
             ("device torque limit (N m)", _vec(s.device.torque_limit)),
             ("device inertia estimate scale", f"{s.device.inertia_estimate_scale:g}"),
             ("device model", s.device.arm.model_file or f"planar chain, {n} links")]
    h = s.human
    if h.kind == "impedance":
        rows += [("hand", "impedance in joint space"),
                 ("hand stiffness K_h (N m/rad)", _vec(h.stiffness)),
                 ("hand damping B_h (N m s/rad)", _vec(h.damping)),
                 ("hand set-point analysed (rad)", _vec(qh))]
    else:
        rows += [("hand", h.kind)]
    for i, w in enumerate(s.walls):
        rows.append((f"walls[{i}]", f"joint {w.joint}, at {w.position:g} rad, side {w.side:+d}, "
                                    f"K = {w.stiffness:g} N m/rad, B = {w.damping:g} N m s/rad"))
    for o in s.objects:
        rows.append((f"object {o.name or o.kind}", f"{o.kind}, stiffness "
                     f"{o.point_contact_stiffness:g} N/m, dissipation "
                     f"{o.hunt_crossley_dissipation:g} s/m"))
    if not s.walls and not s.objects:
        rows.append(("environment", "free space (no wall, no object)"))
    parts = device_parts(s)
    rows.append(("device as analysed", "; ".join(parts) if parts else
                 "ideal: the servo samples the exact state, the command is applied at the tick"))
    rows.append(("set aside (NOT in this analysis)", "; ".join(left_out) if left_out else
                 "nothing"))
    return rows


def conditions(s: Scenario, hold: dict) -> dict:
    """The conditions every verdict names: the hold, the hand, the gains."""
    n = s.num_joints
    B, K, bv = s.coupling.matrices(n)
    gains = (f"coupling {s.coupling.kind}: K_vc = {_vec(np.diag(K))} N m/rad, B_vc = "
             f"{_vec(np.diag(B))} N m s/rad, b_v = {_vec(np.diag(bv))} N m s/rad"
             + (f", η = {s.coupling.eta:g}" if s.coupling.kind == "transparent" else "")
             + f"; T = {s.period:g} s; b_d = {_vec(s.device.damping)} N m s/rad")
    parts = device_parts(s)
    device = "device: " + ("; ".join(parts) if parts else "ideal")
    gains = f"{gains}; {device}"
    hand = (f"hand K_h = {_vec(s.human.stiffness)} N m/rad, B_h = {_vec(s.human.damping)} "
            f"N m s/rad" if s.human.kind == "impedance" else f"hand: {s.human.kind}")
    loop = f"at the {hold['label']}; {hand}; {gains}"
    return {"hold": hold["label"], "hand": hand, "gains": gains, "device": device,
            "loop": loop}


def hold_of(eq, qh) -> dict:
    """The analysed hold, named from the equilibrium's own contacts."""
    cs = contacts_at(eq)
    sp = ", ".join(f"{v:g}" for v in qh)
    label = (f"contact hold ({'; '.join(c['label'] for c in cs)}), hand set-point [{sp}] rad"
             if cs else f"free space, hand at [{sp}] rad")
    return {"label": label, "in_contact": bool(cs), "contacts": cs,
            "hand_setpoint": [float(v) for v in qh]}


def margin_flags(lp: dict, dk: dict, T: float) -> dict:
    """Which margins are below :data:`THRESHOLDS` (None when the margin is not defined)."""
    gm, pm, dm = lp.get("gain_margin_db"), lp.get("phase_margin_deg"), lp.get("delay_margin_s")
    a = dk.get("alpha")
    return {
        "gain_margin_db": None if gm is None else bool(gm >= THRESHOLDS["gain_margin_db"]),
        "phase_margin_deg": None if pm is None else bool(abs(pm) >= THRESHOLDS["phase_margin_deg"]),
        "delay_margin_periods": None if dm is None else bool(
            dm / T >= THRESHOLDS["delay_margin_periods"]),
        "disk_alpha": None if a is None else bool(a >= THRESHOLDS["disk_alpha"]),
    }


def step_stability(eq, J, s) -> tuple[dict, Any]:
    st = loop_stability(eq, jacobians=J, solvers=("CLARABEL",))
    for m in st.margins:
        m["below_threshold"] = {k: (v is False) for k, v in
                                margin_flags(m["loop"], m["disk"], s.period).items()}
    out = {
        "spectral_radius": st.spectral_radius, "stable": st.stable, "critical": st.critical,
        "order": st.order,
        "lyapunov": {"status": st.lyapunov.status, "verified": bool(st.lyapunov.ok),
                     "margin": st.lyapunov.margin,
                     "method": st.lyapunov.info.get("method", "LMI, " + str(st.lyapunov.solver))},
        "margins": st.margins if st.stable else [],
        "multiloop_disk": st.multiloop_disk if st.stable else {},
        "margins_note": ("each loop broken at one joint's zero-order hold (the torque held "
                         "over the period), the other joints closed; the multi-loop disk "
                         "margin perturbs every joint's hold at once" if st.stable else
                         "not computed: the loop is unstable, and the margins of an unstable "
                         "loop certify nothing"),
        "eigenvalues": [[float(z.real), float(z.imag)] for z in st.eigenvalues],
    }
    return out, st


def step_eq2(s) -> dict:
    from analysis.lti.passivity import max_rate_jitter, vc_passivity_margins

    B, K, bv = (np.diag(m) for m in s.coupling.matrices(s.num_joints))
    m2 = vc_passivity_margins(s.device.damping, B, K, bv, s.period)
    return {"device_margin": m2.device_margin, "proxy_margin": m2.proxy_margin,
            "holds": bool(m2.passive),
            "max_rate_jitter": max_rate_jitter(s.device.damping, B, K, bv, s.period),
            "note": "the paper's eq (2) for the coupling's spring and damper (the diagonal of "
                    "B_vc, K_vc, b_v); max_rate_jitter is the largest j for which it holds at "
                    "every servo period T_k in [T(1-j), T(1+j)] (Lee's variable-rate "
                    "condition)"}


def step_colgate(eq, J, s) -> tuple[dict, dict, Any]:
    """Colgate's b_min of the environment through the coupling, only for a stable
    environment (``environment_system``: its stability, every state kept)."""
    es = system_stability(environment_system(eq, jacobians=J))
    if not es["stable"]:
        return ({"not_applicable": "the environment through the coupling is unstable"}, es,
                None)
    try:
        H = environment_tf(eq, jacobians=J)
        r = min_device_damping(H, method="both")
        ci = colgate_index(H, s.device.damping, method="sweep")
        om = np.logspace(-1, np.log10(np.pi / s.period), 300)
        bw = colgate_function(H, om)
    except ValueError as exc:
        return {"error": str(exc)}, es, None
    from analysis.sampled_loop.loop_passivity import static_stiffness

    static = static_stiffness(H)
    lm = r.lmi
    how = ("not certified" if lm is None else
           lm.info.get("method", f"KYP LMI ({lm.solver}, '{lm.status}')"))
    return ({"b_min": r.b_min, "b_lmi": r.b_lmi, "b_sweep": r.b_sweep, "status": r.status,
             "verified": bool(r.verified), "certificate": how, "omega_worst": r.omega_worst,
             "extra_damping_needed": ci.b_min, "order": H.nstates,
             "observer_frozen": s.coupling.kind == "transparent",
             "device_damping_ok": bool(r.b_min <= min(s.device.damping)),
             "static_stiffness_eigenvalues": static,
             "omega": om, "b_of_omega": bw}, es, r)


def step_port(eq, J) -> tuple[dict, dict]:
    """The human port: its system's stability first; the lifted index only when it can
    certify something (a stable port system)."""
    from analysis.sampled_loop.linearize import lifted_port_model, lifted_sub_steps

    # the sub-steps: with a compute delay, ends at t_k + δT among them
    Ns = sorted({lifted_sub_steps(eq.scenario, N) for N in (4, 8, 16)})
    # the model the index is computed from (its one-period map is the port system's)
    ps = system_stability(lifted_port_model(eq, Ns[0], jacobians=J))
    if not ps["stable"]:
        return ps, {"not_applicable": "the loop seen from the hand is unstable"}
    study = port_passivity_study(eq, tuple(Ns), jacobians=J)
    N2 = lifted_sub_steps(eq.scenario, 2)
    lmi = port_passivity_index(eq, N2, jacobians=J, method="both", solvers=("CLARABEL",))
    study["lmi_N2"] = {"N": N2, "index": lmi.index, "index_sweep": lmi.index_sweep,
                       "status": lmi.status, "verified": bool(lmi.verified),
                       "method": None if lmi.lmi is None else lmi.lmi.info.get(
                           "method", lmi.lmi.solver),
                       "reason": None if lmi.lmi is None else lmi.lmi.info.get("reason")}
    return ps, study


def linear_vs_nonlinear(eq, jacobians, *, ticks: int = 300, tolerance: float = 0.02) -> dict:
    """The exact sampled-data linear model against the nonlinear loop from the equilibrium
    kicked by a small device velocity (1e-3 rad/s on every joint, alternating in sign): the
    largest deviation of the device and proxy positions over ``ticks``, relative to each
    one's largest linear excursion. With geometric contacts this checks the contact rows'
    derivatives (the rate of the contact Jacobian) against what the loop does."""
    from analysis.sampled_loop.linearize import linearize_loop, nonlinear_response

    sys_ = linearize_loop(eq.scenario, eq, jacobians=jacobians)
    n = eq.scenario.num_joints
    dx = np.zeros(len(eq.x))
    for j in range(n):
        dx[eq.names.index(f"device.v{j}")] = 1e-3 * (-1) ** j
    X = nonlinear_response(eq, dx=dx, ticks=ticks)
    A = np.asarray(sys_.A)
    x, L = dx.copy(), [dx.copy()]
    for _ in range(ticks):
        x = A @ x
        L.append(x)
    L = np.array(L)
    worst, where = 0.0, ""
    for part in ("device", "proxy"):
        for j in range(n):
            i = eq.names.index(f"{part}.q{j}")
            scale = np.max(np.abs(L[:, i]))
            if scale < 1e-12:
                continue
            rel = float(np.max(np.abs(X[:, i] - L[:, i])) / scale)
            if rel > worst:
                worst, where = rel, f"{part}.q{j}"
    return {"ticks": ticks, "kick_rad_s": 1e-3, "worst_relative": worst,
            "worst_variable": where, "tolerance": tolerance, "agrees": worst <= tolerance}


def passivity_mechanism(s: Scenario, mechanism) -> dict:
    """What the linear analysis can say of a passivated transparent coupling
    (``coupling.passivity``), and what it cannot: the guarantee is the energy ledger's.

    The tank at scale 1 (never short) and the PO/PC with its observer non-negative (its
    dampers off) are the un-passivated transparent coupling: that loop is what the rest of the
    report analyses. The empty tank (scale 0) is the standard coupling (``vtc analyze
    --coupling vc``). Between them, and while the PO/PC's dampers act, the loop is switched by
    its own state (a level, a deficit): no linearisation covers it, and none is claimed. What
    the mechanism guarantees rests on one condition checked here: the standard coupling with
    the proxy damping the harvest leaves, ``(1 − harvest) b_v``, still meets paper eq (2)."""
    from analysis.lti.passivity import vc_passivity_margins

    n = s.num_joints
    B, K, bv = s.coupling.matrices(n)
    m = vc_passivity_margins(s.device.damping, B, K, (1.0 - mechanism.harvest) * bv, s.period)
    name = {"tank": "energy tank", "po_pc": "PO/PC"}[mechanism.kind]
    linear = ("the un-passivated transparent coupling: the tank at scale 1 (never short); the "
              "empty tank (scale 0) is the standard coupling, `vtc analyze --coupling vc`"
              if mechanism.kind == "tank" else
              "the un-passivated transparent coupling: the PO/PC with its observer "
              "non-negative (its dampers off)")
    ok = bool(m.passive)
    return {
        "mechanism": mechanism.kind, "settings": dc.asdict(mechanism),
        "linear_analysis_of": linear,
        "guarantee": ("from the energy ledger, not from this linearisation: the feedforward "
                      "spends only what the level holds, the level is filled by a fraction of "
                      "b_v's dissipation, and with the rest of b_v the standard coupling meets "
                      "eq (2); so the hand never receives more than the loop held at t = 0 "
                      "while the level stays ≥ 0 (vtc_drake.measure.ledger checks a run's log)"),
        "harvest_keeps_eq2": ok,
        "eq2_with_harvest": {"device_margin": m.device_margin.tolist(),
                             "proxy_margin": m.proxy_margin.tolist()},
        "sentence": (f"The {name} passivates the feedforward: its guarantee is the ledger's "
                     f"(check a run's log), the analysis below is of {linear}. "
                     + ("With the harvest's share of b_v taken, eq (2) still holds (proxy "
                        f"margins {', '.join(f'{x:.3g}' for x in m.proxy_margin)} N m s/rad)."
                        if ok else
                        "With the harvest's share of b_v taken, eq (2) FAILS: the harvested "
                        "energy is not dissipation the standard coupling can spare, and the "
                        "mechanism's guarantee does not hold (lower coupling.passivity."
                        "harvest).")),
    }


def step_robust(s, qh) -> dict:
    g = ROBUST_GRID
    rb = robust_stability(s, hand_setpoint=qh, inertia_scales=g["inertia_scales"],
                          human_stiffness=g["K_h"], human_damping=g["B_h"],
                          solvers=("CLARABEL",), find_common_lyapunov=False)
    return {"vertices": rb.vertices, "all_stable": rb.all_stable,
            "worst_spectral_radius": rb.worst_spectral_radius,
            "grid": {k: list(v) for k, v in g.items()}, "note": rb.common_lyapunov_note}


def zwidth_grid(s, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Log grids of wall stiffness and damping spanning the textbook boundary, the scenario's
    wall and the coupling's gains."""
    Bc, Kc, _ = s.coupling.matrices(s.num_joints)
    T = s.period
    b = np.asarray(s.device.damping, float)
    Ks = [2.0 * float(b.max()) / T, *np.diag(Kc)] + [w.stiffness for w in s.walls]
    Bs = [float(b.max()), *np.diag(Bc)] + [w.damping for w in s.walls if w.damping > 0]
    Ks = [k for k in Ks if k > 0]
    Bs = [x for x in Bs if x > 0]
    return (np.geomspace(0.3 * min(Ks), 3.0 * max(Ks), n),
            np.geomspace(0.3 * min(Bs), 3.0 * max(Bs), n))


def step_zwidth(eq, s, hold: dict, colgate_status: str, n: int) -> dict:
    """The loop's Z-width at the analysed hold when it touches a joint wall, with the
    marks: each joint's coupling gains (coloured by the Colgate verdict) and the scenario's
    wall (by its own exact cell)."""
    from analysis.sampled_loop.loop_zwidth import contact_wall, loop_zwidth, wall_cell

    Bc, Kc, _ = s.coupling.matrices(s.num_joints)
    marks = [{"K": float(Kc[j, j]), "B": float(Bc[j, j]), "kind": "coupling",
              "label": f"coupling, joint {j} (Colgate: {colgate_status})",
              "status": colgate_status}
             for j in range(s.num_joints)]
    i = contact_wall(eq)
    if i is None:
        why = ("the analysed hold touches objects, not a joint wall: the loop's Z-width is "
               "built for a joint wall's (K, B)" if hold["in_contact"] else
               "the analysed hold touches no wall: the loop's Z-width needs a contact")
        return {"not_drawn": why, "marks": marks}
    Kg, Bg = zwidth_grid(s, n)
    zw = loop_zwidth(eq, Kg, Bg, wall=i)
    w = s.walls[i]
    own = wall_cell(eq, i, w.stiffness, w.damping)
    marks.append({"K": float(w.stiffness), "B": float(w.damping),
                  "kind": "wall (this scenario's)",
                  "label": f"walls[{i}]: {own.region}, ρ = {own.spectral_radius:.6f}",
                  "status": "yes" if own.stable else "no", "stable": own.stable,
                  "passive": own.passive, "spectral_radius": own.spectral_radius})
    return {"K": zw.K, "B": zw.B, "regions": zw.regions(), "wall": i, "joint": zw.joint,
            "spectral_radius": [[c.spectral_radius for c in r] for r in zw.cells],
            "colgate_extra_damping": [[c.colgate_extra_damping for c in r] for r in zw.cells],
            "note": zw.note, "marks": marks,
            "reference": "textbook Z-width K = 2(b_d − B)/T of a wall applied directly to the "
                         "device (drawn for each joint's b_d, as a reference only)"}


def step_hands(s, qh, eq, J, K_range, say, loops: dict | None = None) -> tuple[dict, list]:
    """Every stable K_h interval at every hold the scenario visits, and at the analysed hold
    and the first hold of the other kind (free space / contact) the (K_h, B_h) region and
    its map. Each other converged hold is added to ``loops`` (name -> (label, eq, J, in
    contact)) for the export."""
    from analysis.sampled_loop.hand_stability import (
        hand_loops,
        hand_region,
        stability_map,
        stiffness_intervals,
    )

    holds, maps = [], []
    for h, e, loop in hand_loops(s, known={tuple(qh): (eq, J)}):
        if e.converged:
            hd = hold_of(e, h.hand_setpoint)
            label = hd["label"]
        else:
            hd, label = {"in_contact": h.in_contact}, h.label
        say(f"hand stiffness: every stable interval, {label}")
        analysed = bool(np.allclose(h.hand_setpoint, qh, atol=1e-12))
        if loop is None:
            holds.append({"hold": label, "in_contact": hd["in_contact"], "converged": False,
                          "analysed": analysed, "nominal_stable": None,
                          "sentence": f"{label}: not verified (its equilibrium did not "
                                      f"converge, residuals {e.residual_continuous:.2e}, "
                                      f"{e.residual_discrete:.2e})"})
            continue
        if loops is not None and not analysed:
            loops[f"hold_{len(loops)}"] = (label, e, loop.J, hd["in_contact"])
        si = stiffness_intervals(loop, hold=label, K_range=K_range)
        d = dc.asdict(si)
        d.pop("grid_K"), d.pop("grid_rho")
        d["in_contact"] = hd["in_contact"]
        d["analysed"] = analysed
        d["contacts"] = hd.get("contacts", [])
        rho0 = loop.spectral_radius(loop.K0, loop.B0)
        d["nominal_stable"] = bool(rho0 < 1.0)
        d["nominal_spectral_radius"] = float(rho0)
        sentence = si.sentence()
        draw = len(maps) < 2 and (
            not maps or hd["in_contact"] != maps[0]["in_contact"])
        if draw:
            say(f"hand region (K_h, B_h), {label}")
            reg = hand_region(loop, hold=label, K_range=K_range)
            d["region"] = dc.asdict(reg)
            d["region"]["sentence"] = reg.sentence()
            sentence += "; " + reg.sentence()
            Kg = np.geomspace(max(K_range[0], 1e-3 * K_range[1]), K_range[1], 31)
            Bg = np.geomspace(1e-3, 0.2, 13)
            maps.append({"hold": label, "in_contact": hd["in_contact"], "K": Kg, "B": Bg,
                         "rho": stability_map(loop, Kg, Bg),
                         "nominal": {"K": float(loop.K0[0]), "B": float(loop.B0[0])},
                         "b_star": [c["B"] for c in reg.crossings_some_K]})
        d["sentence"] = sentence
        holds.append(d)
    return {"holds": holds, "K_range": K_range,
            "parametrisation": "each hold's hand force is kept; K_h and B_h are the hand's "
            "impedance about it (its set-point moves with K_h), the same on every joint"}, maps


def switched(scenario: Scenario, coupling: str | None) -> Scenario:
    """A copy of ``scenario`` with its coupling switched to ``coupling`` (a kind name; None
    keeps it): the scenario as the user asked for it, faults and mechanism kept."""
    from vtc_drake.config import coupling_kind, with_coupling

    s = copy.deepcopy(scenario)
    if coupling is not None:
        s.coupling = with_coupling(s.coupling, coupling_kind(coupling))
        s.validate()
    return s


def as_analysed(scenario: Scenario, coupling: str | None):
    """The scenario as analysed: the coupling switched if asked, its non-smooth parts set
    aside (:func:`~analysis.sampled_loop.equilibrium.smooth_loop`: quantisation, noise,
    drops, jitter, Coulomb friction), a passivity mechanism set aside (the linear analysis
    is of the un-passivated loop). Returns ``(s, mechanism, left_out)``, ``left_out`` what
    was set aside, in words."""
    from vtc_drake.config import NoPassivity

    s, left_out = smooth_loop(switched(scenario, coupling))
    mechanism = getattr(s.coupling, "passivity", NoPassivity())
    if mechanism.mode:
        s.coupling.passivity = NoPassivity()
    return s, mechanism, left_out


def device_parts(s: Scenario) -> list[str]:
    """The device as analysed beyond the ideal one (sampled exact state, the command applied
    at the tick), in words; empty for the ideal device."""
    dev, out = s.device, []
    if dev.sensing.kind == "encoder":
        e = dev.sensing.estimator
        est = {"backward_difference": "the backward difference",
               "filtered_difference": f"the backward difference through an order-"
               f"{getattr(e, 'order', 0)} Butterworth low-pass at {getattr(e, 'cutoff', 0):g} Hz",
               "discrete_tf": "a discrete estimator of its own"}[e.kind]
        out.append(f"encoder-only sensing, the velocity from {est}")
    d, frac = s.faults.torque_delay, dev.actuator.compute_delay
    if d or frac:
        out.append(f"the command applied {d} tick(s)" + (f" + {frac:g} T" if frac else "")
                   + " late")
    if dev.actuator.lag:
        out.append(f"an amplifier lag at {dev.actuator.bandwidth:g} Hz")
    if dev.has_gravity:
        out.append(f"gravity {_vec(dev.gravity)} m/s², " + (
            "compensated from the estimated model" if dev.gravity_compensation
            else "not compensated"))
    return out


def equilibrium(s, qh, deadline):
    t0 = time.perf_counter()
    eq = find_equilibrium(s, hand_setpoint=qh, deadline=deadline)
    J = LoopJacobians(eq)
    return eq, J, time.perf_counter() - t0
