"""A coupling of one's own (``!CustomCoupling``, the example in ``diagrams/custom_coupling.py``)
runs through ``simulate`` and ``vtc analyze``: at device gain 1 it is the standard virtual
coupling, so its log and its analysis equal the built-in coupling's; bad plug-ins fail with
errors that name the field."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from vtc_drake.cli import main
from vtc_drake.config import make_coupling, save_scenario
from vtc_drake.scenarios import contact_task
from vtc_drake.errors import ConfigError
from vtc_drake.loop.diagram import build_diagram
from vtc_drake.loop.simulate import simulate
from vtc_drake.plan import resolve_choices

DIAGRAMS = Path(__file__).resolve().parents[2] / "diagrams"


@pytest.fixture(autouse=True)
def _diagrams_on_path(monkeypatch):
    monkeypatch.syspath_prepend(str(DIAGRAMS))


def custom(gain: float, duration: float = 3.0):
    base = contact_task("vc").replace(duration=duration)
    return base.replace(coupling=make_coupling(
        "custom", system="custom_coupling:make", parameters={"device_gain": gain},
        B_vc=base.coupling.B_vc, K_vc=base.coupling.K_vc, b_v=base.coupling.b_v))


def test_custom_coupling_at_unit_gain_reproduces_the_builtin_virtual_coupling():
    ref = simulate(contact_task("vc").replace(duration=3.0))  # the fused servo
    assert resolve_choices(custom(1.0), "fast") == ("compiled", "modular")
    r = simulate(custom(1.0))
    for key in ("q_device", "q_proxy", "tau_device_cmd", "tau_proxy", "f_env"):
        a, b = getattr(r, key), getattr(ref, key)
        assert np.abs(a - b).max() <= 1e-12 * max(1.0, np.abs(b).max()), key
    assert r.contact.any()
    half = simulate(custom(0.5))
    # the hand feels half the coupling force: it pushes the device further for the same motion
    assert np.abs(half.error).max() > 1.2 * np.abs(r.error).max()


def test_custom_coupling_is_analysed_by_vtc_analyze_like_the_builtin_one(tmp_path):
    reports = {}
    for name, s in (("builtin", contact_task("vc")), ("custom", custom(1.0, duration=10.0))):
        path = save_scenario(s, tmp_path / f"{name}.yaml")
        assert main(["analyze", str(path), "--quick", "--out", str(tmp_path / name)]) == 0
        reports[name] = json.loads((tmp_path / name / "report.json").read_text())
    a, b = reports["custom"]["stability"], reports["builtin"]["stability"]
    assert a["stable"] and b["stable"]
    assert abs(a["spectral_radius"] - b["spectral_radius"]) < 1e-10
    assert reports["custom"]["coupling"] == "custom"


def test_bad_plugins_fail_naming_the_field(tmp_path):
    s = custom(1.0)
    s.coupling.system = "no_such_module_here:make"
    with pytest.raises(ConfigError, match=r"coupling.system='no_such_module_here:make'"):
        build_diagram(s)
    s.coupling.system = "custom_coupling:NAME"  # a string, not a function
    with pytest.raises(ConfigError, match="is not callable"):
        build_diagram(s)
    mod = tmp_path / "portless.py"
    mod.write_text("from pydrake.systems.framework import LeafSystem\n"
                   "def make(*args):\n    return LeafSystem()\n")
    sys.path.insert(0, str(tmp_path))
    try:
        s.coupling.system = "portless:make"
        with pytest.raises(ConfigError, match="without the coupling's ports: input "
                                              "'device_state'"):
            build_diagram(s)
    finally:
        sys.path.remove(str(tmp_path))
    with pytest.raises(ConfigError, match="must be 'package.module:function'"):
        make_coupling("custom", system="custom_coupling").validate("coupling", 2)
    with pytest.raises(ConfigError, match="servo='fused' runs the built-in couplings"):
        build_diagram(custom(1.0), servo="fused")
