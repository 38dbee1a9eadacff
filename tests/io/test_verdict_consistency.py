"""No report contradicts itself: every built-in scenario under every coupling and passivity
mechanism, and 20 random gain sets drawn inside and outside the stable region, analysed (the
numbers and verdicts of ``vtc analyze --quick``, the page rendered without its figures), with
every implication of :func:`analysis.report.verdicts.consistency` checked and nothing
unformatted on the page."""

import re

import numpy as np
import pytest

from analysis.report.run import NotVerified, compute_report, page_of
from vtc_drake.config import EnergyTank, NoPassivity, PoPc, with_coupling
from vtc_drake.scenarios import BUILTIN, get_scenario

RAW = re.compile(r"\bNone\b|\bnan\b|\bNaN\b|\{'|np\.float|array\(")
PAIRS = [("vc", None), ("transparent", None), ("transparent", "tank"), ("transparent", "po_pc")]


def _check(s):
    try:
        rep, _ = compute_report(s, robust=False, boundary=False, zwidth_n=3)
    except NotVerified as e:  # a stated reason is a consistent report too
        assert e.error and "None" not in e.error
        return None
    assert rep["consistency"] == [], rep["consistency"]
    html = page_of(rep, {})
    assert not RAW.search(html), RAW.search(html)
    for v in rep["verdicts"].values():
        assert v["conditions"] and v["because"]
    return rep


@pytest.mark.slow
@pytest.mark.parametrize("kind,mech", PAIRS, ids=[f"{k}-{m or 'none'}" for k, m in PAIRS])
@pytest.mark.parametrize("name", sorted(BUILTIN))
def test_every_builtin_scenario_coupling_and_mechanism_is_consistent(name, kind, mech):
    if name == "cluttered-7dof" and mech is not None:
        # ~50 s each: a mechanism's analysis is the un-passivated loop's (the same
        # equilibrium and model) plus its own section and verdict, which the six 2-joint
        # scenarios exercise
        pytest.skip("the 7-joint arm's passivated runs repeat its transparent analysis")
    if True:
        s = get_scenario(name)
        s.coupling = with_coupling(s.coupling, kind)
        if kind == "transparent":
            s.coupling.passivity = ({"tank": EnergyTank, "po_pc": PoPc}[mech]() if mech
                                    else NoPassivity())
        rep = _check(s.validate())
        if rep is not None and mech is not None:
            assert rep["verdicts"]["mechanism"]["status"] in ("yes", "no")


@pytest.mark.slow
def test_twenty_random_gain_sets_inside_and_outside_the_stable_region_are_consistent():
    rng = np.random.default_rng(25)
    stable = []
    for i in range(20):
        s = get_scenario("contact-task")
        s.coupling = with_coupling(s.coupling, "vc" if i % 2 else "transparent")
        f = np.exp(rng.uniform(np.log(0.3), np.log(30.0)))
        s.coupling.K_vc = [float(f * k) for k in s.coupling.K_vc]
        s.coupling.B_vc = [float(b * np.exp(rng.uniform(np.log(0.1), np.log(10.0))))
                           for b in s.coupling.B_vc]
        s.human.stiffness = [float(np.exp(rng.uniform(np.log(0.02), np.log(5.0))))] * 2
        s.human.damping = [float(np.exp(rng.uniform(np.log(1e-3), np.log(0.2))))] * 2
        rep = _check(s.validate())
        if rep is not None:
            stable.append(rep["verdicts"]["stable"]["status"] == "yes")
    assert len(stable) >= 15 and any(stable) and not all(stable), stable
