"""A URDF device in the loop: the MultibodyPlant-backed model gives the same haptic loop as the
closed-form chain of the same arm (two independent implementations of M, C)."""

from __future__ import annotations

import numpy as np

from vtc_drake.dynamics import planar_chain_urdf
from vtc_drake.params import ArmConfig, paper_device_arm, paper_proxy_arm
from vtc_drake.scenarios import contact_task, n_joint_contact_task
from vtc_drake.simulate import simulate


def test_urdf_device_and_proxy_reproduce_the_closed_form_loop(tmp_path):
    dev, prx = paper_device_arm(), paper_proxy_arm()
    files = {}
    for name, arm in (("device", dev), ("proxy", prx)):
        p = tmp_path / f"{name}.urdf"
        p.write_text(planar_chain_urdf(arm.masses, arm.inertias, arm.lengths, name=name))
        files[name] = str(p)
    closed = contact_task("pd")
    closed.duration = 1.5  # approach and first contact
    urdf = contact_task("pd")
    urdf.duration = 1.5
    urdf.device.arm = ArmConfig(model_file=files["device"], lengths=dev.lengths)
    urdf.proxy.arm = ArmConfig(model_file=files["proxy"], lengths=prx.lengths)
    a, b = simulate(closed), simulate(urdf)
    assert a.contact.any()
    assert np.abs(a.q_device - b.q_device).max() < 1e-6
    assert np.abs(a.q_proxy - b.q_proxy).max() < 1e-6


def test_seven_joint_urdf_arm_runs_in_the_loop_and_keeps_the_proxy_energy_balance():
    s = n_joint_contact_task(model_file="arm7.urdf", duration=0.8)
    r = simulate(s)
    assert r.q_device.shape == (801, 7)
    work = np.sum(np.diff(r.q_proxy, axis=0) * (r.tau_proxy[:-1] + r.f_env[:-1]))
    assert abs(work - (r.proxy_energy[-1] - r.proxy_energy[0])) < 1e-9 * max(
        1e-9, np.abs(r.proxy_energy).max())
    assert np.abs(r.q_device[-1, 0]) > 1e-4  # the hand really moved it
