"""Shared fixtures: simulations are expensive, so each distinct run happens once per session."""

from __future__ import annotations

import functools

import pytest

from vtc_drake.scenarios import contact_task, saturation
from vtc_drake.simulate import simulate


@functools.lru_cache(maxsize=None)
def contact_run(kind: str, estimate_scale: float = 1.0, human_force: str = "estimated"):
    s = contact_task(kind)
    s.device.inertia_estimate_scale = estimate_scale
    s.coupling.human_force = human_force
    return simulate(s)


@functools.lru_cache(maxsize=None)
def saturation_run(antiwindup: bool):
    return simulate(saturation(antiwindup))


@pytest.fixture(scope="session")
def vc_contact():
    return contact_run("vc")


@pytest.fixture(scope="session")
def pd_contact():
    return contact_run("pd")
