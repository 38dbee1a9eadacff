"""The loop's energy ledger, from a run's log: what is stored, what the hand put in, what the
transparent coupling's feedforward injected, and what was dissipated, tick by tick.

A haptic loop is passive at the hand when the net energy it delivers to the hand never
exceeds what it held at the start: with ``S_k`` the energy stored at t_k (device and proxy
kinetic energy, the coupling spring, the environment's springs, a passivity mechanism's level)
and ``W_k`` the work the hand has done on the device up to t_k,
``dissipated_k = W_k − (S_k − S_0) ≥ 0`` for every k. Everything here is computed from the
columns of ``log.csv`` (:meth:`~vtc_drake.loop.simulate.SimulationResult.columns`) and the
scenario, so a claim of passivity can be checked from the log alone.
"""

from __future__ import annotations

import numpy as np

__all__ = ["device_terms", "energy_ledger", "log_columns", "read_log"]


def log_columns(result) -> dict:
    """The columns of a :class:`~vtc_drake.loop.simulate.SimulationResult` by their CSV names."""
    return dict(zip(result.columns(), result.table().T))


def read_log(path) -> dict:
    """The columns of a ``log.csv`` by name, float arrays (as :func:`log_columns`); read with
    ``pandas.read_csv`` at round-trip precision, so every ``%.17g`` value is the one written."""
    import pandas as pd

    # pandas >= 3.1 always parses at round-trip precision (and deprecates the argument)
    old = tuple(int(x) for x in pd.__version__.split(".")[:2] if x.isdigit()) < (3, 1)
    frame = pd.read_csv(path, **({"float_precision": "round_trip"} if old else {}))
    return {nm: frame[nm].to_numpy(dtype=float) for nm in frame.columns}


def _joints(cols: dict, name: str, n: int) -> np.ndarray:
    return np.stack([cols[f"{name}_{i}"] for i in range(n)], axis=1)


def device_terms(scenario, dev, q1, v1, cols: dict) -> dict:
    """The device's own columns of the ledger: ``device_kinetic`` ½ q̇ᵀM(q)q̇, its potential
    in gravity ``device_potential`` V(q_k) − V(q_0) (zeros without ``device.gravity``), the
    friction's dissipation ``device_friction`` (the log's ``device_friction``, zeros without
    friction) and ``device_balance``, the device's energy balance from the log,
    ``Δ(kinetic + potential) − (human_work + motor_work − damping − friction)``: zero to the
    integrator's accuracy (a force left out of either side would be its work)."""
    kin = np.array([0.5 * v @ np.asarray(dev.mass_matrix(q), float) @ v
                    for q, v in zip(q1, v1)])
    zero = np.zeros(len(q1))
    pot = zero
    if scenario.device.has_gravity:
        g = np.asarray(scenario.device.gravity, float)
        V = np.array([float(dev.potential_energy(q, g)) for q in q1])
        pot = V - V[0] if len(V) else V
    friction = np.asarray(cols.get("device_friction", zero), float)
    work = (np.asarray(cols["device_human_work"], float)
            + np.asarray(cols.get("device_motor_work", zero), float)
            - np.asarray(cols.get("device_dissipated", zero), float) - friction)
    mech = kin + pot
    balance = (mech - mech[0]) - work if len(mech) else mech
    return {"device_kinetic": kin, "device_potential": pot, "device_friction": friction,
            "device_balance": balance}


def energy_ledger(scenario, cols: dict) -> dict:
    """Per tick (arrays of the log's length): ``device_kinetic`` ½ q̇ᵀM(q)q̇ (the true device
    model), ``device_potential`` its potential in gravity relative to the start (zeros
    without gravity), ``proxy_kinetic`` κ_k, ``coupling_spring`` ½ eᵀK_vc e (e = q1 − q2),
    ``environment`` the walls' and objects' springs, ``level`` a passivity mechanism's level
    (zero without one), ``stored`` their sum, ``human_work`` the hand's work on the device,
    ``delivered`` the net energy delivered to the hand (−human_work), ``dissipated`` =
    human_work − (stored − stored₀) and where it went: ``device_damping`` (b_d's),
    ``device_friction`` (the joints' friction's; zeros without), ``proxy_damping`` (b_v's
    less the ``harvested`` share, which went into the level), ``capacity_spill`` (what the
    level's capacity let go) and ``coupling_and_contacts`` (the rest); ``pc_recycled`` is
    what a PO/PC's dampers took, into the level. ``device_balance`` is the device's own
    energy balance (:func:`device_terms`), zero to integration accuracy. With a ledger in
    the log (a mechanism, or ``NoPassivity(ledger=True)``, whose level is only a record, not
    stored), ``feedforward``, its settled work (device + proxy). Needs
    the device's energy integrals in the log (``device_human_work``: logged when tracked, the
    default)."""
    from vtc_drake.plan import arm_models

    n = scenario.num_joints
    if "device_human_work" not in cols:
        raise ValueError("the log has no device_human_work column: the run did not track the "
                         "device's energy (build_diagram(track_energy=True), the default)")
    q1, v1 = _joints(cols, "q_device", n), _joints(cols, "qd_device", n)
    q2 = _joints(cols, "q_proxy", n)
    device = device_terms(scenario, arm_models(scenario).device, q1, v1, cols)
    kin = device["device_kinetic"]
    K = scenario.coupling.matrices(n)[1]
    e = q1 - q2
    spring = 0.5 * np.einsum("ki,ij,kj->k", e, K, e)
    if "env_energy" in cols:
        env = np.asarray(cols["env_energy"], float)
    else:
        env = np.zeros(len(q1))
        for w in scenario.walls:
            depth = np.maximum(w.side * (q2[:, w.joint] - w.position), 0.0)
            env += 0.5 * w.stiffness * depth**2
    mech = scenario.coupling.passivity
    # a mechanism's level is stored energy; the ledger-only run's (NoPassivity(ledger=True))
    # is minus the feedforward's net work, a record, not a store
    level = np.asarray(cols["tank_level"], float) if "tank_level" in cols and \
        mech.kind != "none" else np.zeros(len(q1))
    stored = kin + device["device_potential"] + cols["proxy_energy"] + spring + env + level
    work = np.asarray(cols["device_human_work"], float)
    dissipated = work - (stored - stored[0])
    # where it went: b_d's (the device's integral), b_v's (T wᵀ b_v w, from the log's
    # representative velocities: the NPMI's exact discrete power) less the share harvested
    # into the level, what the level's capacity let go, and the rest (the coupling's spring
    # and damper as sampled, the walls' and objects' damping and onset impulses); a PC's
    # dissipation is recycled into the level, not lost
    w = _joints(cols, "v_proxy", n)
    bv = scenario.coupling.matrices(n)[2]
    t = np.asarray(cols["t"], float)  # the tick times (a variable rate's too)
    T = np.append(np.diff(t), scenario.period)
    per_tick = T * np.einsum("ki,ij,kj->k", w, bv, w)
    proxy_damping = np.concatenate([[0.0], np.cumsum(per_tick)[:-1]])
    device_damping = np.asarray(cols.get("device_dissipated", np.zeros(len(q1))), float)
    zero = np.zeros(len(q1))
    pc = np.asarray(cols.get("pc_dissipated", zero), float)
    harvest = mech.harvest
    spill = zero
    out = {}
    if "tank_level" in cols:
        ff = np.asarray(cols["ff_device_work"] + cols["ff_proxy_work"], float)
        out["feedforward"] = ff
        if mech.kind != "none":  # the level's own balance: what the capacity let go
            spill = mech.initial + harvest * proxy_damping + pc - ff - level
    friction = device["device_friction"]
    out.update(device)
    out.update({
        "proxy_kinetic": np.asarray(cols["proxy_energy"], float),
        "coupling_spring": spring, "environment": env, "level": level, "stored": stored,
        "human_work": work, "delivered": -work, "dissipated": dissipated,
        "device_damping": device_damping, "proxy_damping": (1.0 - harvest) * proxy_damping,
        "harvested": harvest * proxy_damping, "pc_recycled": pc, "capacity_spill": spill,
        "coupling_and_contacts": dissipated - device_damping - friction
        - (1.0 - harvest) * proxy_damping - spill})
    return out
