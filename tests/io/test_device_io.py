"""The device bridge on loopback: the servo tick against the stand-in device (the Drake device
behind the UDP protocol). With every answer on time the networked loop is the simulated loop;
in real time its timing is measured; when the servo stops answering, the watchdog zeroes the
torque."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from vtc_drake.scenarios import contact_task
from vtc_drake.errors import ConfigError
from vtc_drake.loop.simulate import simulate
from vtc_drake.realtime.device_io import (
    NetworkServo,
    StandInDevice,
    pack_state,
    pack_torque,
    unpack_state,
    unpack_torque,
)


def _pair(s, **device_kw):
    servo = NetworkServo(s)
    device = StandInDevice(s, servo.address, **device_kw)
    servo.device = device.address
    servo.warm_up()
    return servo, device


def test_packets_round_trip_and_malformed_ones_are_refused():
    seq, t, q, v, a = unpack_state(pack_state(7, 0.5, [1.0, 2.0], [3.0, 4.0], [5.0, 6.0]))
    assert (seq, t) == (7, 0.5) and q.tolist() == [1, 2] and v.tolist() == [3, 4]
    assert a.tolist() == [5, 6]
    seq, t, tau = unpack_torque(pack_torque(7, 0.25, [0.1, -0.2]))
    assert (seq, t, tau.tolist()) == (7, 0.25, [0.1, -0.2])
    with pytest.raises(ConfigError, match="STATE"):
        unpack_state(pack_torque(1, 0.0, [0.0, 0.0]))
    with pytest.raises(ConfigError, match="TORQ"):
        unpack_torque(pack_state(1, 0.0, [0.0], [0.0], [0.0]))


def test_with_every_answer_on_time_the_networked_loop_is_the_simulated_loop():
    """The oracle: the stand-in waits for each answer (no deadline pressure, not paced), so
    the torque over each period is the one the servo computed from that period's sample:
    exactly the simulated loop's timing. The device's motion through the approach and the
    first press equals ``simulate`` (same device, same integrator)."""
    s = contact_task("transparent")
    ticks = 2000
    servo, device = _pair(s, deadline=1.0, realtime=False)
    th = threading.Thread(target=servo.run, kwargs={"ticks": ticks})
    th.start()
    try:
        device.run(ticks)
    finally:
        th.join(10)
        servo.close()
        device.close()
    ref = simulate(s.replace(duration=ticks * s.period))
    q = np.array(device.q)
    assert device.stats.late == 0 and len(servo.log) == ticks
    assert np.abs(q).max() > 0.5  # it moved, and pressed the wall
    np.testing.assert_allclose(q, ref.q_device[:ticks], atol=1e-9)
    np.testing.assert_allclose(np.array(device.tau_held)[:-1], ref.tau_device[: ticks - 1],
                               atol=1e-9)


@pytest.mark.slow
def test_in_real_time_the_timing_is_measured_and_a_silent_servo_trips_the_watchdog():
    """1 kHz on loopback, paced to the wall clock: period jitter, compute time, late answers
    are counted on both sides. The servo stops answering after 500 ticks: within the 5 ms
    watchdog the device's torque is zero, and stays zero."""
    s = contact_task("vc")
    servo, device = _pair(s, deadline=0.0008, watchdog=0.005, realtime=True)
    th = threading.Thread(target=servo.run, kwargs={"ticks": 500})
    th.start()
    try:
        device.run(1000)
    finally:
        th.join(10)
        servo.close()
        device.close()
    sv, dv = servo.stats.summary(), device.stats.summary()
    assert sv["ticks"] == 500 and sum(sv["jitter_histogram"].values()) == 499
    assert dv["ticks"] == 1000
    answered = np.asarray(device.stats.intervals[:499]) - s.period
    assert abs(answered.mean()) < 50e-6  # paced at 1 kHz while the servo answers
    # the first 500 answered (a few late on a shared machine: two threads, one GIL), then
    # silence: every tick after it late, and the watchdog zeroes the torque within 5 ticks
    assert 500 <= device.stats.late <= 500 + 25
    assert device.stats.watchdog_trips >= 1
    held = np.array(device.tau_held)
    assert held[:500].any() and not held[506:].any()


@pytest.mark.slow
def test_the_serve_and_device_commands_talk_across_processes(tmp_path):
    """`vtc serve` and `vtc device` as two processes on loopback: both write their logs and
    timing statistics, and nearly every one of the 1000 ticks is answered on time."""
    import json
    import socket
    import subprocess
    import sys

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    serve = subprocess.Popen(
        [sys.executable, "-m", "vtc_drake.cli", "serve", "contact-task", "--listen",
         f"127.0.0.1:{port}", "--out", str(tmp_path / "serve")],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        while "warmed up" not in (line := serve.stdout.readline()):
            assert line, "vtc serve ended before it was ready"
        dev = subprocess.run(
            [sys.executable, "-m", "vtc_drake.cli", "device", "contact-task", "--servo",
             f"127.0.0.1:{port}", "--duration", "1", "--out", str(tmp_path / "device")],
            capture_output=True, text=True, timeout=120)
        out, _ = serve.communicate(timeout=60)
    finally:
        if serve.poll() is None:
            serve.kill()
    assert dev.returncode == 0 and serve.returncode == 0, (dev.stdout, dev.stderr, out)
    st = json.loads((tmp_path / "serve" / "timing.json").read_text())
    dt = json.loads((tmp_path / "device" / "timing.json").read_text())
    assert st["ticks"] == 1000 and dt["ticks"] == 1000
    # a shared 2-core machine stalls a process now and then: a few late answers, at most a
    # couple of 5 ms gaps that trip the watchdog (which is what it is for)
    assert dt["late"] < 100 and dt["watchdog_trips"] <= 2, dt
    assert "jitter" in out and (tmp_path / "device" / "device_log.csv").is_file()
