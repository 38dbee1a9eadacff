"""The verdict model: stability first, each test only where it certifies something, and the
implications between verdicts (the passivity theorem, Colgate against the Z-width marks)
checked. Synthetic reports, so each rule is tested on its own."""

import copy

import pytest

from analysis.report.verdicts import build_verdicts, consistency


def _report(**over):
    rep = {
        "coupling": "vc",
        "conditions": {"loop": "at the hold; hand K_h = [1], B_h = [0.02]; coupling vc",
                       "gains": "coupling vc", "hand": "hand", "hold": "hold"},
        "stability": {"stable": True, "spectral_radius": 0.99, "order": 4,
                      "critical": {"frequency_rad_s": 3.0, "rate_per_s": -10.0},
                      "lyapunov": {"verified": True, "status": "optimal", "method": "LMI"},
                      "margins": [{"joint": 0, "loop": {}, "disk": {},
                                   "below_threshold": {"gain_margin_db": False}}]},
        "port_system": {"stable": True, "unstable": [], "hidden": False},
        "port_passivity": {"index": -1e-3, "verified": True, "passive": True,
                           "sentence": "-0.001 at N = 16"},
        "environment_system": {"stable": True, "unstable": []},
        "colgate": {"b_min": 1e-3, "b_sweep": 1e-3, "verified": True, "device_damping_ok": True,
                    "omega_worst": 3.0, "extra_damping_needed": -1e-3,
                    "static_stiffness_eigenvalues": [0.1, 0.2]},
        "eq2": {"holds": True, "device_margin": [1e-4], "proxy_margin": [1e-4]},
    }
    for k, v in over.items():
        rep[k] = v
    rep["verdicts"] = build_verdicts(rep)
    return rep


UNSTABLE = {"stable": False, "spectral_radius": 1.01, "order": 4,
            "critical": {"frequency_rad_s": 0.0, "rate_per_s": 10.0},
            "lyapunov": {"verified": False, "status": "infeasible", "method": "LMI"},
            "margins": []}
MODE = {"modulus": 1.003, "frequency_rad_s": 0.0, "rate_per_s": 3.0}


def test_a_consistent_stable_passive_loop_says_yes_to_each():
    rep = _report()
    assert {k: v["status"] for k, v in rep["verdicts"].items()} == {
        "stable": "yes", "lyapunov": "yes", "margins": "yes", "port_passive": "yes",
        "colgate": "yes", "eq2": "yes"}
    assert consistency(rep) == []
    assert all(v["conditions"] for v in rep["verdicts"].values())


def test_an_unstable_loop_has_no_margins_and_no_lyapunov_certificate():
    rep = _report(stability=UNSTABLE, port_passivity={"index": 1e-3, "verified": True,
                                                      "passive": False, "sentence": "+0.001"})
    V = rep["verdicts"]
    assert V["stable"]["status"] == "no"
    assert V["margins"]["status"] == "not applicable" and V["lyapunov"]["status"] == "not applicable"
    assert consistency(rep) == []


def test_an_unstable_port_system_gets_no_passivity_claim_whatever_its_index():
    rep = _report(port_system={"stable": False, "unstable": [{**MODE, "hidden": False}],
                               "hidden": False})
    v = rep["verdicts"]["port_passive"]
    assert v["status"] == "not applicable" and "certifies nothing" in v["because"]


def test_a_mode_hidden_from_the_port_is_named_and_claims_nothing():
    rep = _report(stability=UNSTABLE,
                  port_system={"stable": False, "unstable": [{**MODE, "hidden": True}],
                               "hidden": True})
    v = rep["verdicts"]["port_passive"]
    assert v["status"] == "not applicable"
    assert "cannot see" in v["because"] and "1.003" in v["because"]
    assert consistency(rep) == []


def test_a_passive_port_with_an_unstable_loop_is_a_contradiction_not_a_yes():
    """The passivity theorem: a passive port closed by a passive hand is stable. A report
    that finds both must not print both as if they agreed."""
    rep = _report(stability=UNSTABLE)
    assert rep["verdicts"]["port_passive"]["status"] == "not verified"
    assert "contradiction" in rep["verdicts"]["port_passive"]["because"]
    assert rep["verdicts"]["colgate"]["status"] == "not verified"  # VC's Colgate too
    assert consistency(rep) == []


def test_colgate_for_the_transparent_coupling_names_its_frozen_estimate():
    rep = _report(coupling="transparent", stability=UNSTABLE,
                  port_passivity={"index": 1.0, "verified": True, "passive": False,
                                  "sentence": "1.0"})
    v = rep["verdicts"]["colgate"]
    assert v["status"] == "yes" and "frozen" in v["conditions"]
    assert consistency(rep) == []


def test_colgate_needs_a_stable_environment_and_no_negative_static_stiffness():
    rep = _report(environment_system={"stable": False, "unstable": [{**MODE, "hidden": False}]})
    assert rep["verdicts"]["colgate"]["status"] == "not applicable"
    rep = _report(colgate={**_report()["colgate"], "static_stiffness_eigenvalues": [-0.0174, 0.13]})
    v = rep["verdicts"]["colgate"]
    assert v["status"] == "no" and "-0.0174" in v["because"]


def test_an_unverified_index_or_certificate_is_not_verified():
    rep = _report(port_passivity={"index": -1e-3, "verified": False, "passive": True,
                                  "sentence": "not converged in N"},
                  colgate={**_report()["colgate"], "verified": False})
    assert rep["verdicts"]["port_passive"]["status"] == "not verified"
    assert rep["verdicts"]["colgate"]["status"] == "not verified"


@pytest.mark.parametrize("break_it,word", [
    (lambda r: r["verdicts"]["margins"].update(status="yes"), "unstable loop, yet margins"),
    (lambda r: r["verdicts"]["port_passive"].update(status="yes"), "port passive with a passive hand"),
    (lambda r: r["verdicts"]["stable"].update(conditions=""), "no conditions"),
    (lambda r: r.update(zwidth={"marks": [{"kind": "coupling", "label": "joint 0",
                                           "status": "no"}]}), "Z-width coupling mark"),
    (lambda r: r.update(zwidth={"marks": [{"kind": "wall (this scenario's)", "label": "w",
                                           "status": "yes", "stable": True}]}),
     "the scenario's wall is stable"),
    (lambda r: r.update(hand_stiffness={"holds": [{"hold": "h", "analysed": True,
                                                   "nominal_stable": True}]}),
     "inside the stable region"),
])
def test_the_consistency_check_catches_each_contradiction(break_it, word):
    rep = _report(stability=UNSTABLE, port_passivity={"index": 1e-3, "verified": True,
                                                      "passive": False, "sentence": "+0.001"})
    assert consistency(rep) == []
    bad = copy.deepcopy(rep)
    break_it(bad)
    found = consistency(bad)
    assert any(word in f for f in found), found


def test_the_scenario_written_beside_a_report_carries_the_coupling_asked_for():
    """``analyze(..., coupling=...)`` writes the scenario with that coupling (a passivated
    transparent one switched to VC included), its faults and other fields as given."""
    from analysis.report.compute import switched
    from vtc_drake.config import EnergyTank
    from vtc_drake.scenarios import contact_task

    s = contact_task("transparent")
    s.coupling.passivity = EnergyTank()
    s.faults.encoder_counts = 4096
    v = switched(s, "vc")
    assert v.coupling.kind == "vc" and v.faults.encoder_counts == 4096
    assert s.coupling.kind == "transparent"  # the caller's scenario untouched
    assert switched(s, None).coupling.passivity.kind == "tank"
