"""How long ``vtc analyze`` takes on the device as built, step by step.

The issue's targets: with every linear fault on, at most 15 s for the 2-joint contact task and
60 s for ``arm7.urdf``. This runs the report (``analysis.report.run.compute_report``, no files
written, no figures) on the contact task with encoder-only sensing (4096 counts, an 80 Hz
second-order filtered difference), one tick of torque delay and a quarter-period compute delay,
a 300 Hz amplifier and Coulomb friction, and prints each step's seconds (``times_s``), the
stiffness budget's included; ``--arm7`` runs the 7-joint arm of ``arm7.urdf`` instead (its
budget with ``stiffness_budget=True``).

Run: ``python benchmarks/analyze_as_built.py [--arm7] [--no-budget]``. Nothing is asserted.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from analysis.report.run import compute_report  # noqa: E402
from vtc_drake.config import (  # noqa: E402
    ActuatorConfig,
    EncoderSensing,
    FilteredDifference,
    FrictionConfig,
)
from vtc_drake.scenarios import get_scenario, n_joint_contact_task  # noqa: E402


def as_built(scenario):
    n = scenario.num_joints
    d = scenario.device
    d.sensing = EncoderSensing(counts=4096, estimator=FilteredDifference(cutoff=80.0, order=2))
    d.actuator = ActuatorConfig(compute_delay=0.25, bandwidth=300.0)
    d.friction = FrictionConfig(coulomb=[0.001] * n)
    scenario.faults.torque_delay = 1
    return scenario.validate()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--arm7", action="store_true", help="the 7-joint arm7.urdf task")
    ap.add_argument("--no-budget", action="store_true", help="leave the stiffness budget out")
    args = ap.parse_args()
    s = as_built(n_joint_contact_task(model_file="arm7.urdf") if args.arm7
                 else get_scenario("contact-task"))
    t0 = time.perf_counter()
    rep, _ = compute_report(s, stiffness_budget=False if args.no_budget else True)
    wall = time.perf_counter() - t0
    print(json.dumps({"scenario": s.name, "joints": s.num_joints, "wall_s": round(wall, 2),
                      "steps_s": {k: round(v, 2) for k, v in rep["times_s"].items()},
                      "headline": rep.get("headline")}, indent=1))


if __name__ == "__main__":
    main()
