"""Beyond the paper (its future work): the transparent coupling passivated by an energy tank
and by a PO/PC, and what each costs in transparency.

* A hand stiffer than the transparent coupling's free-space boundary (K_h = 2 N m/rad, the
  boundary is ≈ 0.29): un-passivated, the loop runs away; with either mechanism it stays
  bounded and settles. Panels: the error (all three, then the passivated two), the tank's
  level and the PO's observed energy, the feedforward's scale, the PO/PC's dampers.
* Passive by the ledger (:mod:`vtc_drake.measure.ledger`, from each run's log): the most energy the
  hand received beyond what the loop held at t = 0.
* Transparency at the default hand: the steady error per unit contact torque (VC,
  transparent, each mechanism), the largest error over the contact task, and the apparent
  inertia of η = 0.65 shaking.
* A hand inside the analysis's unstable band in contact (2.5 N m/rad) pressing and holding.
* Where PO/PC falls short: the stiff hand pressing the wall.
* Chattering: the root mean square of the device torque's change from tick to tick.

Run: ``python diagrams/passivity.py [--out DIR] [--quick]`` (from a checkout).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from vtc_drake.config import EnergyTank, ImpedanceHand, NoPassivity, PoPc
from vtc_drake.scenarios import contact_task
from vtc_drake.loop.guard import SimulationStopped
from vtc_drake.loop.simulate import simulate
from vtc_drake.measure.ledger import energy_ledger, log_columns
from vtc_drake.output.figures import Panel, Series, time_series_figure
from vtc_drake.studies import experiments as ex

NAME = "passivity"
#: the title the index shows
TITLE = "Beyond the paper — the transparent coupling passivated (energy tank, PO/PC)"
STIFF = 2.0  # N m/rad: beyond the transparent coupling's free-space boundary (≈ 0.29)
BAND = 2.5  # N m/rad: inside its unstable band in contact, (1.40, 3.99) (vtc analyze)
#: the un-passivated coupling with its ledger logged (the loop unchanged)
MECHANISMS = {"un-passivated": lambda: NoPassivity(ledger=True), "tank": EnergyTank,
              "PO/PC": PoPc}


def stiff_free_space(passivity, *, quick: bool = False):
    """The paper's device and proxy, no wall, a stiff hand holding set-points."""
    s = contact_task("transparent")
    s.name = "stiff-hand-free-space"
    s.walls = []
    s.duration = 10.0  # also when quick: the motion dies out over seconds (3 short runs)
    s.coupling.passivity = passivity
    s.human = ImpedanceHand(stiffness=[STIFF, STIFF], damping=[0.02, 0.02],
                            waypoints=[[0, 0, 0], [0.3, 0, 0], [1.0, 0.5, 0.2],
                                       [3.0, 0.5, 0.2], [4.0, -0.3, 0.0]])
    return s.validate()


def _run(s):
    try:
        return simulate(s)
    except SimulationStopped as e:  # a run that ran away: its partial log
        return e.result


def excess(r) -> float:
    """The most energy [J] the hand received beyond what the loop held at t = 0 (≤ 0:
    passive by the ledger)."""
    L = energy_ledger(r.scenario, log_columns(r))
    return float((L["delivered"] - L["stored"][0]).max())


def feedforward_work(r) -> float:
    """The feedforward's net work on device and proxy over the run [J] (its ledger)."""
    return float(r.passivity["ff_device_work"][-1] + r.passivity["ff_proxy_work"][-1])


def roughness(r) -> float:
    """The RMS change of the device torque from one tick to the next [N m] (both joints)."""
    return float(np.sqrt(np.mean(np.diff(r.tau_device, axis=0) ** 2)))


def _with(s, passivity):
    s = s.replace()
    s.coupling.passivity = passivity
    return s.validate()


def run(out_dir, quick: bool = False) -> dict:
    out = Path(out_dir)
    stiff = {k: _run(stiff_free_space(m(), quick=quick)) for k, m in MECHANISMS.items()}
    t = stiff["tank"].t
    figs = []
    j = 0
    panels = [
        Panel("error q1 − q2, joint 0 [rad]",
              [Series(k, r.t, r.error[:, j]) for k, r in stiff.items()]),
        Panel("error, passivated only [rad]",
              [Series(k, stiff[k].t, stiff[k].error[:, j]) for k in ("tank", "PO/PC")]),
        Panel("tank level / PO's observed energy [J]",
              [Series(k, stiff[k].t, stiff[k].passivity["tank_level"]) for k in
               ("tank", "PO/PC")]),
        Panel("feedforward scale (tank) [-]",
              [Series("tank", t, stiff["tank"].passivity["ff_scale"])]),
        Panel("PO/PC: α [N m s/rad], γ [-]",
              [Series("PO/PC proxy α", stiff["PO/PC"].t, stiff["PO/PC"].passivity["pc_damping"]),
               Series("PO/PC device γ", stiff["PO/PC"].t,
                      stiff["PO/PC"].passivity["pc_device_damping"], dash=True)]),
    ]
    chart = time_series_figure(panels, title=f"A hand of {STIFF:g} N m/rad in free space: the "
                               "transparent coupling un-passivated, with a tank, with PO/PC")
    figs += ex.save_figures(chart, out, "passivity_stiff_hand")

    # transparency at the default hand: the contact task and η = 0.65 shaking
    contact = {"VC": ex.run_scenario(ex.contact_scenario("vc", quick=quick))}
    base = ex.contact_scenario("transparent", quick=quick)
    for k, m in MECHANISMS.items():
        contact[k] = ex.run_scenario(_with(base, m()))
    slope = {k: ex.steady_error_fit(r)["slope"] for k, r in contact.items()}
    vc, tr = slope["VC"], slope["un-passivated"]
    kept = {k: (vc - slope[k]) / (vc - tr) for k in ("tank", "PO/PC")}
    shaking = ex.inertia_scenario(0.65, quick=quick)
    window = ex.shaking_window(shaking)
    inertia, fits = {}, {}
    for k, m in MECHANISMS.items():
        r = ex.run_scenario(_with(shaking, m()))
        fits[k] = ex.apparent_inertia(r, *window)
        inertia[k] = fits[k]["inertia"]
    expected_inertia = float(0.65 * ex.locked_inertia(shaking)[0, 0])

    # the stiff hand pressing the wall: where the PO/PC falls short
    press = contact_task("transparent")
    press.human.stiffness = [STIFF, STIFF]
    if quick:
        press.human.waypoints = [list(w) for w in ex.QUICK_CONTACT_WAYPOINTS]
        press.duration = 4.5
    pressed = {k: _run(_with(press, m())) for k, m in MECHANISMS.items()}

    # a hand in the analysis's contact band (the transparent coupling unstable in contact for
    # K_h in (1.40, 3.99) N m/rad): press and hold
    band = contact_task("transparent")
    band.duration = 10.0
    band.human = ImpedanceHand(stiffness=[BAND, BAND], damping=[0.02, 0.02],
                               waypoints=[[0, 0, 0], [0.3, 0, 0], [1.5, 1.75, 0],
                                          [10, 1.75, 0]])
    banded = {k: _run(_with(band, m())) for k, m in MECHANISMS.items()}

    measured = {
        "stiff_hand_N_m_per_rad": STIFF,
        "band_hand_N_m_per_rad": BAND,
        "contact_band": {k: {"max_speed_last_2s": float(np.abs(r.qd_device[-2000:]).max()),
                             "contact_fraction_after_3s": float(r.contact[3000:].mean()),
                             "excess_energy_J": excess(r)} for k, r in banded.items()},
        "stiff_free_space": {k: {"max_abs_error": float(np.abs(r.error).max()),
                                 "max_speed_last_2s": float(np.abs(
                                     r.qd_device[-2000:]).max()),
                                 "max_speed_2_to_6s": float(np.abs(
                                     r.qd_device[2000:6000]).max()),
                                 "excess_energy_J": excess(r),
                                 "min_level_J": float(r.passivity["tank_level"].min())
                                 if r.passivity else None,
                                 "torque_roughness_N_m": roughness(r),
                                 "feedforward_net_work_J": feedforward_work(r),
                                 "status": r.status}
                             for k, r in stiff.items()},
        "steady_error_per_torque": slope,
        "reduction_kept": kept,
        "max_abs_error_contact_task": {k: float(np.abs(r.error[:, 0]).max())
                                       for k, r in contact.items()},
        "contact_task_excess_energy_J": {k: excess(r) for k, r in contact.items()
                                         if k != "VC"},
        "contact_task_torque_roughness_N_m": {k: roughness(r) for k, r in contact.items()},
        "contact_task_feedforward_net_work_J": {k: feedforward_work(r)
                                                for k, r in contact.items() if k != "VC"},
        "apparent_inertia_eta_065": inertia,
        "apparent_inertia_fit_eta_065": fits,
        "expected_inertia_eta_065": expected_inertia,
        "stiff_press_excess_energy_J": {k: excess(r) for k, r in pressed.items()},
        "stiff_press_min_level_J": {k: float(r.passivity["tank_level"].min())
                                    for k, r in pressed.items() if r.passivity},
    }
    path = ex.write_json(out / f"{NAME}.json", measured)
    runs = {f"stiff hand, {k}": r for k, r in stiff.items()}
    return {"name": NAME, "figures": figs, "json": path, "measured": measured, "runs": runs}

