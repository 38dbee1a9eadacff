"""Bad input fails early, with an error that names the field and the value.

A scenario is plain data: constructing, loading (beyond syntax and types), overriding or
replacing one checks no values; :func:`vtc_drake.plan.resolve` (or ``Scenario.validate``, the
config layer alone) does."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vtc_drake.config import (
    ArmConfig,
    DeviceConfig,
    Scenario,
    TransparentCoupling,
    VirtualCoupling,
    apply_overrides,
    load_scenario,
    make_coupling,
    save_scenario,
)
from vtc_drake.scenarios import contact_task, get_scenario
from vtc_drake.errors import ConfigError
from vtc_drake.loop.diagram import build_diagram
from vtc_drake.models import ClosedFormPlanarChain
from vtc_drake.plan import resolve
from vtc_drake.systems.virtual_proxy import VirtualProxy


def test_negative_mass_is_rejected_naming_the_field():
    with pytest.raises(ConfigError, match=r"device\.arm\.masses\[1\]=-0\.1 must be > 0"):
        resolve(Scenario(device=DeviceConfig(arm=ArmConfig(
            masses=[0.05, -0.1], inertias=[1e-5, 1e-5], lengths=[0.1, 0.1]))))


def test_inertia_not_positive_definite_is_rejected():
    # a proxy gain matrix that is not PSD, and a mass matrix that is singular
    with pytest.raises(ConfigError, match=r"coupling\.K_vc=.*positive semidefinite"):
        resolve(Scenario(coupling=VirtualCoupling(K_vc=[[0.1, 0.5], [0.5, 0.1]])))
    with pytest.raises(ValueError, match="masses"):
        ClosedFormPlanarChain(masses=[1.0, 0.0], inertias=[0.1, 0.0], lengths=[1.0, 1.0])
    with pytest.raises(ValueError, match="inertias"):
        ClosedFormPlanarChain(masses=[1.0, 1.0], inertias=[0.1, -0.1], lengths=[1.0, 1.0])


def test_mismatched_joint_counts_between_device_and_proxy_are_rejected():
    s = contact_task()
    s.proxy.arm = ArmConfig(masses=[1.0], inertias=[0.1], lengths=[1.0])
    with pytest.raises(ConfigError, match="proxy.arm has 1 joints but device.arm has 2"):
        s.validate()


@pytest.mark.parametrize("T", [0.0, -1e-3, math.nan])
def test_non_positive_or_nan_period_is_rejected(T):
    with pytest.raises(ConfigError, match="period="):
        resolve(contact_task().replace(period=T))
    model = ClosedFormPlanarChain(masses=[1.0], inertias=[0.1], lengths=[1.0])
    with pytest.raises(ConfigError, match="period="):
        VirtualProxy(model, T)


@pytest.mark.parametrize("eta", [0.0, -0.5])
def test_non_positive_eta_is_rejected(eta):
    with pytest.raises(ConfigError, match=r"coupling\.eta="):
        resolve(Scenario(coupling=TransparentCoupling(eta=eta)))


def test_nan_gain_is_rejected():
    with pytest.raises(ConfigError, match=r"coupling\.B_vc\[1\]=nan must be finite"):
        resolve(Scenario(coupling=VirtualCoupling(B_vc=[0.001, float("nan")])))


def test_wrong_gain_length_is_rejected():
    with pytest.raises(ConfigError, match=r"coupling\.K_vc"):
        resolve(Scenario(coupling=VirtualCoupling(K_vc=[0.1, 0.2, 0.3])))


def test_unknown_yaml_key_is_rejected(tmp_path):
    p = tmp_path / "s.yaml"
    p.write_text("period: 0.001\ncoupling: !TransparentCoupling\n  knd: 1\n")
    with pytest.raises(ConfigError, match="knd"):
        load_scenario(p)


def test_bad_yaml_value_names_the_file(tmp_path):
    p = tmp_path / "s.yaml"
    p.write_text("period: -1\n")
    s = load_scenario(p)  # well-formed and well-typed: the value is checked by resolve
    with pytest.raises(ConfigError, match="period=-1"):
        resolve(s)


def test_missing_file_is_reported():
    with pytest.raises(ConfigError, match="no such file"):
        load_scenario("/nonexistent/scenario.yaml")
    with pytest.raises(ConfigError, match="no such file"):
        get_scenario("missing.yaml")
    with pytest.raises(ConfigError, match="not a built-in scenario"):
        get_scenario("no-such-scenario")
    s = contact_task()
    s.device.arm = ArmConfig(model_file="nope.urdf")
    with pytest.raises(ConfigError, match="nope.urdf"):
        build_diagram(s)


def test_yaml_round_trip_reproduces_the_scenario(tmp_path):
    s = contact_task("transparent")
    s.coupling.eta = 0.8
    p = save_scenario(s, tmp_path / "s.yaml")
    s2 = load_scenario(p)
    assert s2 == s


def test_yaml_loads_partial_scenario_with_paper_defaults(tmp_path):
    p = tmp_path / "s.yaml"
    p.write_text("name: mine\ncoupling: !TransparentCoupling {eta: 0.65}\nwalls: [{joint: 1, "
                 "side: -1, position: -0.5}]\n")
    s = load_scenario(p)
    assert s.coupling.kind == "transparent" and s.coupling.eta == 0.65
    assert s.walls[0].joint == 1 and s.walls[0].side == -1
    assert s.coupling.K_vc == [0.14, 0.12]  # paper default
    assert np.allclose(s.device.arm.masses, [0.05352, 0.03277])


def test_wall_on_a_joint_that_does_not_exist_is_rejected():
    s = contact_task()
    s.walls[0].joint = 2
    with pytest.raises(ConfigError, match=r"walls\[0\]\.joint=2"):
        s.validate()


def test_human_waypoints_must_have_one_entry_per_joint_plus_time():
    s = contact_task()
    s.human.waypoints = [[0.0, 1.0]]
    with pytest.raises(ConfigError, match=r"human\.waypoints\[0\]"):
        s.validate()


def test_nothing_is_written_when_the_scenario_is_bad(tmp_path):
    from vtc_drake.cli import main

    p = tmp_path / "bad.yaml"
    p.write_text("device: {damping: [-1, 0.002]}\n")
    out = tmp_path / "out"
    assert main(["simulate", str(p), "--out", str(out)]) == 2
    assert not out.exists()


def test_old_spellings_name_the_current_ones(tmp_path):
    """'pd' reads as proportional-derivative: the error names 'transparent'; the untagged
    ``kind:`` form and the old ``integrator:`` section name their replacements."""
    with pytest.raises(ConfigError, match="'pd' is now 'transparent'"):
        make_coupling("pd")
    with pytest.raises(ConfigError, match="'pd' is now 'transparent'"):
        contact_task("pd")
    p = tmp_path / "s.yaml"
    p.write_text("coupling: {kind: pd, eta: 0.65}\n")
    with pytest.raises(ConfigError, match="'pd' is now 'transparent'"):
        load_scenario(p)
    p.write_text("coupling: {kind: transparent}\n")
    with pytest.raises(ConfigError, match="!TransparentCoupling"):
        load_scenario(p)
    p.write_text("integrator: {scheme: runge_kutta3}\n")
    with pytest.raises(ConfigError, match="'integrator:' is now 'simulator:'"):
        load_scenario(p)


def test_duplicate_keys_and_malformed_yaml_are_errors_naming_the_line(tmp_path):
    p = tmp_path / "s.yaml"
    p.write_text("period: 0.001\nduration: 2.0\nperiod: 0.002\n")
    with pytest.raises(ConfigError, match="line 3: key 'period' appears twice"):
        load_scenario(p)
    p.write_text("walls: [{joint: 0, position: 0.7}\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_scenario(p)
    p.write_text("- 1\n- 2\n")
    with pytest.raises(ConfigError, match="a scenario is a mapping"):
        load_scenario(p)


def test_every_bad_value_is_reported_not_only_the_first():
    s = contact_task()
    s.device.damping = [-1.0, 0.0]
    s.walls[0].side = 3
    s.human.stiffness = [0.1]
    with pytest.raises(ConfigError) as e:
        s.validate()
    lines = str(e.value).splitlines()
    assert len(lines) == 3
    assert any(line.startswith("device.damping[0]=-1.0") for line in lines)
    assert any(line.startswith("walls[0].side=3") for line in lines)
    assert any(line.startswith("human.stiffness=") for line in lines)


def test_overrides_set_fields_switch_variants_and_name_bad_paths():
    s = apply_overrides(contact_task("transparent"),
                        ["coupling.eta=0.8", "walls[0].position=0.7", "simulator.accuracy=1e-5",
                         "human.stiffness=[0.2, 0.1]"])
    assert (s.coupling.eta, s.walls[0].position, s.simulator.accuracy) == (0.8, 0.7, 1e-5)
    assert s.human.stiffness == [0.2, 0.1]
    v = contact_task("vc")
    v.coupling.K_vc = [0.2, 0.1]
    t = apply_overrides(v, ["coupling=!TransparentCoupling {eta: 0.5}"])
    assert isinstance(t.coupling, TransparentCoupling) and t.coupling.eta == 0.5
    assert t.coupling.K_vc == [0.2, 0.1]  # the gains carried over
    for bad, msg in [("coupling.eta=0.8", "VirtualCoupling has no field 'eta'"),
                     ("walls[3].position=1", r"index \[3\] is out of range"),
                     ("period=abc", "period=.abc. must be a number"),
                     ("coupling", "must be PATH=VALUE")]:
        with pytest.raises(ConfigError, match=msg):
            apply_overrides(contact_task("vc"), [bad])
    # a well-typed bad value is set as given; resolve names it
    bad_value = apply_overrides(contact_task("vc"), ["period=-1"])
    with pytest.raises(ConfigError, match="period=-1.0 must be > 0"):
        resolve(bad_value)
