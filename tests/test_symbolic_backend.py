"""The compiled continuous half (symbolic backend) is the same model as the Python reference
systems: identical runs to rounding, across couplings, saturation, wind-up, human models."""

from __future__ import annotations

import numpy as np
import pytest

from vtc_drake.diagram import build_diagram
from vtc_drake.params import ConfigError
from vtc_drake.scenarios import contact_task, inertia_scaling, n_joint_contact_task, saturation
from vtc_drake.simulate import simulate


def cases():
    pd_true = contact_task("pd")
    pd_true.coupling.human_force = "true"
    pd_est = contact_task("pd")
    pd_est.device.inertia_estimate_scale = 0.7
    pd_est.device.v0 = [0.1, -0.2]
    force = contact_task("vc")
    force.human.kind = "force"
    force.human.waypoints = [[0.0, 0.0, 0.0], [0.5, 0.15, -0.02], [1.2, 0.15, -0.02]]
    return {
        "vc": contact_task("vc"),
        "pd-true-force": pd_true,
        "pd-estimate-0.7-moving-start": pd_est,
        "saturation-windup": saturation(False),
        "inertia-eta-0.65": inertia_scaling(0.65),
        "force-human": force,
        "3-joint": n_joint_contact_task(3),
    }


@pytest.mark.parametrize("name", list(cases()))
def test_symbolic_backend_reproduces_the_python_reference(name):
    s = cases()[name]
    s.duration = 1.5
    a = simulate(s, backend="python")
    b = simulate(s, backend="symbolic")
    assert np.abs(a.q_device - b.q_device).max() < 1e-8
    assert np.abs(a.q_proxy - b.q_proxy).max() < 1e-8
    assert np.abs(a.f_human_est - b.f_human_est).max() < 1e-8
    assert np.abs(a.tau_device - b.tau_device).max() < 1e-8
    for k in a.energy:
        assert np.abs(a.energy[k] - b.energy[k]).max() < 1e-9
    assert np.abs(a.q_device).max() > 1e-3  # something happened


def test_auto_backend_falls_back_to_python_for_a_urdf_arm():
    s = n_joint_contact_task(model_file="arm7.urdf", duration=0.05)
    with pytest.raises(ConfigError, match="backend='symbolic'"):
        build_diagram(s, backend="symbolic")
    r = simulate(s)  # auto
    assert r.q_device.shape[1] == 7
