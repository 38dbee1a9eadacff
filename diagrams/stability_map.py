"""``python diagrams/stability_map.py [--out DIR] [--quick]``: the study
:mod:`vtc_drake.studies.paper.stability_map` (``vtc reproduce --full`` runs it too), run from
the command line."""

from __future__ import annotations

import sys
from pathlib import Path

try:
    import vtc_drake  # noqa: F401
except ModuleNotFoundError:  # run from a checkout without installing
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from vtc_drake.studies.experiments import script_main
from vtc_drake.studies.paper import stability_map as experiment

run = experiment.run

if __name__ == "__main__":
    script_main(experiment.run, experiment.NAME, experiment.__doc__)
