"""The plan: a scenario validated once at the edge, every arm model built once, and a frozen
record that the loop is built from."""

import collections
import dataclasses as dc

import numpy as np
import pytest

from vtc_drake.cli import main
from vtc_drake.config import ArmConfig, Scenario
from vtc_drake.errors import ConfigError
from vtc_drake.models import ClosedFormPlanarChain, MultibodyManipulator
from vtc_drake.plan import LoopPlan, arm_model, resolve
from vtc_drake.scenarios import contact_task, n_joint_contact_task

pytestmark = pytest.mark.unit


@pytest.fixture
def counted(monkeypatch):
    """Counts of Scenario.validate and of every arm model constructed (a planar chain's
    ``__init__``, a model file read by Drake's parser)."""
    counts = collections.Counter()

    def counting(cls, name, key):
        f = getattr(cls, name)

        def wrapper(*a, **k):
            counts[key] += 1
            return f(*a, **k)

        monkeypatch.setattr(cls, name, wrapper if name != "from_file" else
                            classmethod(lambda c, *a, **k: (counts.update([key]),
                                                            f(*a, **k))[1]))

    counting(Scenario, "validate", "validate")
    counting(ClosedFormPlanarChain, "__init__", "models")
    counting(MultibodyManipulator, "from_file", "models")
    return counts


def test_a_traced_simulate_validates_once_and_builds_each_arm_once(counted, tmp_path, capsys):
    """`vtc simulate contact-task --coupling transparent --set coupling.eta=0.8`: the scenario
    validated once (by the plan), the device and proxy models built once each (the estimate
    is the device model itself at inertia_estimate_scale = 1)."""
    code = main(["simulate", "contact-task", "--coupling", "transparent", "--set",
                 "coupling.eta=0.8", "--duration", "0.05", "--out", str(tmp_path / "run")])
    assert code == 0, capsys.readouterr().err
    assert counted["validate"] == 1
    assert counted["models"] <= 3
    assert (tmp_path / "run" / "log.csv").is_file()


def test_a_urdf_arm_is_parsed_by_drake_once(counted, tmp_path, capsys):
    """A model-file arm: Drake parses the file once for the device, once for the proxy; the
    per-joint lists are sized from the file's XML, which is not a model build."""
    s = n_joint_contact_task(model_file="arm7.urdf", duration=0.02)
    counted.clear()
    plan = resolve(s, backend="fast")
    assert plan.n == 7
    assert counted["validate"] == 1
    assert counted["models"] <= 3


@pytest.mark.parametrize("model_file", ["arm7.urdf", "planar7.urdf"])
def test_a_model_files_joint_count_from_its_xml_is_drakes(model_file):
    """Two independent counts of a model file's joints: the config layer's from the XML, and
    the degrees of freedom of Drake's parsed plant."""
    arm = ArmConfig(model_file=model_file)
    assert arm.num_joints == arm_model(arm, "arm").n


def test_the_plan_is_frozen_and_leaves_its_scenario_alone():
    s = contact_task("transparent")
    before = dc.replace(s)
    plan = resolve(s)
    assert isinstance(plan, LoopPlan) and plan.scenario is not s
    assert s == before
    with pytest.raises(dc.FrozenInstanceError):
        plan.n = 3
    for a in (plan.wall_rows, plan.observer_gain, plan.velocity_noise, plan.dropped):
        with pytest.raises(ValueError):
            a[...] = 0
    # what it decoded is what the scenario says
    assert plan.n == s.num_joints and plan.period == s.period
    assert plan.num_ticks == s.num_ticks and len(plan.walls) == len(s.walls)
    assert np.array_equal(plan.hand(1.0), plan.hand(1.0))


def test_a_scenario_is_plain_data_and_the_plan_names_a_bad_value():
    """Constructing a Scenario checks nothing (Drake's loader fills it field by field);
    resolve names the bad field."""
    s = Scenario(period=-1.0)
    assert s.period == -1.0
    with pytest.raises(ConfigError, match="period=-1.0 must be > 0"):
        resolve(s)


def test_a_singular_chain_is_refused_by_the_plan():
    s = contact_task("vc")
    s.device.arm.masses = [1e-300, 1e-300]
    s.device.arm.inertias = [0.0, 0.0]
    with pytest.raises(ConfigError, match="device.arm: the mass matrix is singular"):
        resolve(s)
