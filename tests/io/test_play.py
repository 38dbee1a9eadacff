"""``vtc play``: a browser drives a meshcat slider while the loop runs in real time, and what
was played (the slider's change, and the device following the hand) is in the log."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import time

import numpy as np
import pytest
from conftest import launch_chromium


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_a_slider_moved_in_the_browser_moves_the_hand_and_is_logged(tmp_path):
    sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed")
    port, out = _free_port(), tmp_path / "play"
    proc = subprocess.Popen(
        [sys.executable, "-m", "vtc_drake.cli", "play", "contact-task", "--duration", "10",
         "--port", str(port), "--out", str(out)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        with sync_api.sync_playwright() as pw:
            browser = launch_chromium(pw)
            try:
                page = browser.new_page(viewport={"width": 1200, "height": 800})
                deadline = time.monotonic() + 120  # the first run may compile the kernels
                while True:
                    try:
                        page.goto(f"http://localhost:{port}", timeout=5_000)
                        break
                    except sync_api.Error:
                        if time.monotonic() > deadline or proc.poll() is not None:
                            raise
                        time.sleep(0.5)
                row = page.locator("li.cr.number", has_text="hand target q0")
                row.wait_for(state="attached", timeout=60_000)
                page.get_by_text("Open Controls").click()
                page.wait_for_timeout(500)  # the clock has started: the hand rests at 0
                box = row.locator("input")
                box.fill("0.6")
                box.press("Enter")
                page.wait_for_timeout(300)
            finally:
                browser.close()
        printed, _ = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, printed
    assert "the clock starts when a browser connects" in printed
    view = (out / "view.html").read_text()  # the live scene in a page with title and legend
    assert "<title>live: contact-task" in view and "vtc-legend" in view
    assert "target q_h(t)" in view and "iframe" in view
    events = (out / "events.csv").read_text().splitlines()
    assert events[0] == "t,control,value"
    changes = [e.split(",") for e in events[1:]]
    moved = [c for c in changes if c[1] == "hand target q0 [rad]"]
    assert moved and float(moved[0][2]) == pytest.approx(0.6), events
    t_change = float(moved[0][0])
    data = np.loadtxt(out / "log.csv", delimiter=",", skiprows=1)
    header = (out / "log.csv").read_text().splitlines()[0].split(",")
    t, q0 = data[:, header.index("t")], data[:, header.index("q_device_0")]
    assert abs(q0[t < t_change]).max() < 0.05  # at rest before the change
    # at least 1 s of the 10 s after the change (a loaded machine takes seconds to move the
    # slider): the hand's impedance pulled the device towards 0.6
    assert t_change < 9.0 and q0[-1] > 0.3
    run = json.loads((out / "run.json").read_text())
    assert run["status"] == "complete" and 0.8 < run["realtime_factor"] < 1.05


@pytest.mark.slow
def test_ctrl_c_stops_play_cleanly_and_writes_what_was_played(tmp_path):
    import signal

    out = tmp_path / "play"
    proc = subprocess.Popen(
        [sys.executable, "-m", "vtc_drake.cli", "play", "contact-task", "--no-wait",
         "--duration", "60", "--port", str(_free_port()), "--out", str(out)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 120
        line = ""
        while "running contact-task" not in line:  # the clock has started
            line = proc.stdout.readline()
            assert line or proc.poll() is None, "vtc play ended before running"
            assert time.monotonic() < deadline
        time.sleep(1.5)
        proc.send_signal(signal.SIGINT)
        printed, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, printed
    assert "stopped by Ctrl-C" in printed
    run = json.loads((out / "run.json").read_text())
    assert run["status"] == "interrupted"
    rows = (out / "log.csv").read_text().splitlines()
    assert 1000 < len(rows) < 10_000  # about the 1.5 s played, not the 60 asked for
    assert not list(tmp_path.glob(".play*"))  # no half-written folder left
