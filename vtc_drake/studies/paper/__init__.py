"""The paper's experiments (Kim & Lee, WHC 2013, figs 3-7) and the studies beyond it, one module
each, registered here for ``vtc reproduce`` (:mod:`vtc_drake.studies.reproduce`).

Each module has ``NAME`` (its key and the folder it writes), ``TITLE`` (the index's heading)
and ``run(out_dir, quick=False) -> dict`` (the figure files written, the JSON's path, the
measured numbers and the simulated runs by label). ``diagrams/<name>.py`` runs one from the
command line (:func:`vtc_drake.studies.experiments.script_main`).
"""

from __future__ import annotations

from types import ModuleType

from vtc_drake.studies.paper import (
    beyond_paper,
    contact_task,
    error_vs_torque,
    geometric_contact,
    inertia_scaling,
    passivity,
    saturation,
    stability_map,
)

__all__ = ["EXPERIMENTS", "STUDIES", "get"]

#: name -> module, in the order ``vtc reproduce`` runs them and the index shows them
EXPERIMENTS: dict[str, ModuleType] = {m.NAME: m for m in (
    contact_task, error_vs_torque, inertia_scaling, saturation, beyond_paper, geometric_contact,
    passivity)}

#: name -> module of the studies ``vtc reproduce --full`` adds (sweeps on Dask: minutes)
STUDIES: dict[str, ModuleType] = {stability_map.NAME: stability_map}


def get(name: str) -> ModuleType:
    """The module of the experiment or study ``name`` (a KeyError names the known ones)."""
    known = {**EXPERIMENTS, **STUDIES}
    if name not in known:
        raise KeyError(f"no experiment {name!r}; known: {', '.join(known)}")
    return known[name]
