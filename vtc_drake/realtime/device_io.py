"""A device you can plug in: the servo tick against a device over UDP, one packet per tick
each way, and a stand-in device (the Drake device behind the same protocol).

The protocol (loopback by default; little-endian; n the number of joints):

* device → servo, ``STATE``: ``b"VTCS"``, ``u32 seq`` (the tick k), ``f64 t`` (the device's
  time of the sample [s]), ``u8 n``, then ``q[n]``, ``q̇[n]`` and the torque applied over the
  last period ``τ_applied[n]`` (``f64`` each);
* servo → device, ``TORQ``: ``b"VTCT"``, ``u32 seq`` (the STATE it answers), ``f64 t`` (the
  servo's clock [s]), ``u8 n``, then the torque ``τ[n]`` to hold over ``[t_k, t_k+1)``.

The device drives the clock: at each tick it sends its sample and waits for the answer up to a
deadline; a late or missing answer keeps the last torque, and after ``watchdog`` seconds
without one the torque is zero (the watchdog trips). A user with hardware writes the device
side (the driver) and runs :class:`NetworkServo` against it; :class:`StandInDevice` is that
driver for the simulated Drake device (tests, an example).
"""

from __future__ import annotations

import dataclasses as dc
import socket
import struct
import threading
import time

import numpy as np

from vtc_drake.config import Scenario
from vtc_drake.errors import ConfigError

__all__ = ["NetworkServo", "StandInDevice", "TimingStats", "pack_state", "pack_torque",
           "unpack_state", "unpack_torque"]

_HEAD = struct.Struct("<4sIdB")
STATE_MAGIC, TORQUE_MAGIC = b"VTCS", b"VTCT"


def pack_state(seq: int, t: float, q, v, applied) -> bytes:
    q, v, a = (np.asarray(x, "<f8") for x in (q, v, applied))
    return _HEAD.pack(STATE_MAGIC, seq, t, q.size) + q.tobytes() + v.tobytes() + a.tobytes()


def unpack_state(data: bytes):
    """``(seq, t, q, v, applied)`` of a STATE packet; ConfigError on a malformed one."""
    magic, seq, t, n = _HEAD.unpack_from(data)
    if magic != STATE_MAGIC or len(data) != _HEAD.size + 24 * n:
        raise ConfigError(f"not a STATE packet ({len(data)} bytes, magic {magic!r})")
    x = np.frombuffer(data, "<f8", offset=_HEAD.size).astype(float)
    return seq, t, x[:n], x[n : 2 * n], x[2 * n :]


def pack_torque(seq: int, t: float, tau) -> bytes:
    tau = np.asarray(tau, "<f8")
    return _HEAD.pack(TORQUE_MAGIC, seq, t, tau.size) + tau.tobytes()


def unpack_torque(data: bytes):
    """``(seq, t, tau)`` of a TORQ packet; ConfigError on a malformed one."""
    magic, seq, t, n = _HEAD.unpack_from(data)
    if magic != TORQUE_MAGIC or len(data) != _HEAD.size + 8 * n:
        raise ConfigError(f"not a TORQ packet ({len(data)} bytes, magic {magic!r})")
    return seq, t, np.frombuffer(data, "<f8", offset=_HEAD.size).astype(float)


@dc.dataclass
class TimingStats:
    """A real-time loop's timing: the periods between its ticks [s], the compute time of each
    tick [s], and counts of overruns (a tick's work longer than the period), late packets (an
    answer past the deadline, or a sample more than 1.5 periods after the last) and watchdog
    trips."""

    period: float
    intervals: list = dc.field(default_factory=list)
    compute: list = dc.field(default_factory=list)
    late: int = 0
    watchdog_trips: int = 0

    @property
    def overruns(self) -> int:
        return int(sum(c > self.period for c in self.compute))

    def histogram(self, bins_us=(-1000, -250, -100, -25, 25, 100, 250, 1000)) -> dict:
        """The period jitter (interval − period) [µs] in bins, with the tails."""
        j = (np.asarray(self.intervals) - self.period) * 1e6
        edges = [-np.inf, *bins_us, np.inf]
        counts, _ = np.histogram(j, bins=edges)
        labels = [f"[{a:g}, {b:g}) µs" for a, b in zip(edges[:-1], edges[1:])]
        return dict(zip(labels, counts.tolist()))

    def summary(self) -> dict:
        j = (np.asarray(self.intervals) - self.period) * 1e6
        c = np.asarray(self.compute) * 1e6
        return {"ticks": len(self.compute), "period_s": self.period,
                "jitter_us": {"mean": float(j.mean()) if j.size else 0.0,
                              "std": float(j.std()) if j.size else 0.0,
                              "max_abs": float(np.abs(j).max()) if j.size else 0.0},
                "compute_us": {"median": float(np.median(c)) if c.size else 0.0,
                               "max": float(c.max()) if c.size else 0.0},
                "overruns": self.overruns, "late": self.late,
                "watchdog_trips": self.watchdog_trips, "jitter_histogram": self.histogram()}


class NetworkServo:
    """The fused servo's tick against a device on the network: each STATE packet gets its
    TORQ answer. Call :meth:`warm_up` before the device's clock starts (the first ticks load
    the compiled kernels), then :meth:`run`."""

    def __init__(self, scenario: Scenario, *, bind=("127.0.0.1", 0), device=None):
        from vtc_drake.plan import arm_models
        from vtc_drake.systems.haptic_servo import HapticServo

        _, est, proxy = arm_models(scenario)
        self.scenario = scenario
        self.servo = HapticServo.from_scenario(scenario, est, proxy)
        ctx = self.servo.CreateDefaultContext()
        self.x = ctx.get_discrete_state(0).CopyToVector()
        self.tau = ctx.get_discrete_state(1).CopyToVector()
        self.n = scenario.num_joints
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(bind)
        self.address = self.sock.getsockname()
        self.device = device
        self.stats = TimingStats(scenario.period)
        self.log: list = []
        self._stop = threading.Event()

    def warm_up(self, ticks: int = 20) -> None:
        z = np.zeros(self.n)
        x, tau = self.x.copy(), self.tau.copy()
        for _ in range(ticks):
            x, tau = self.servo.tick(x, tau, z, z, human_force=z, applied_torque=z)

    def stop(self) -> None:
        self._stop.set()

    def run(self, *, ticks: int | None = None, timeout: float = 2.0,
            first_timeout: float = 60.0) -> None:
        """Answer STATE packets until ``ticks`` were answered, :meth:`stop`, or no packet for
        ``timeout`` seconds (``first_timeout`` for the first: the device may start later)."""
        z = np.zeros(self.n)
        last = None
        done = 0
        t0 = time.perf_counter()
        while not self._stop.is_set() and (ticks is None or done < ticks):
            self.sock.settimeout(first_timeout if done == 0 else timeout)
            try:
                data, sender = self.sock.recvfrom(65536)
            except socket.timeout:
                break
            now = time.perf_counter()
            seq, t, q, v, applied = unpack_state(data)
            if last is not None:
                gap = now - last
                self.stats.intervals.append(gap)
                if gap > 1.5 * self.stats.period:
                    self.stats.late += 1
            last = now
            self.x, self.tau = self.servo.tick(self.x, self.tau, q, v, human_force=z,
                                               applied_torque=applied)
            self.sock.sendto(pack_torque(seq, now - t0, self.tau), self.device or sender)
            self.stats.compute.append(time.perf_counter() - now)
            self.log.append((seq, t, self.tau.copy()))
            done += 1

    def close(self) -> None:
        self.sock.close()


class StandInDevice:
    """The simulated Drake device behind the protocol: at each tick it samples its state,
    sends it to ``servo``, waits up to ``deadline`` seconds for the answer and holds that
    torque (the last one if late; zero after ``watchdog`` seconds without one) while it
    integrates one period. ``realtime`` paces the ticks to the wall clock."""

    def __init__(self, scenario: Scenario, servo, *, deadline: float = 0.0008,
                 watchdog: float = 0.005, realtime: bool = True, bind=("127.0.0.1", 0)):
        from pydrake.systems.analysis import ApplySimulatorConfig, Simulator

        from vtc_drake.loop.diagram import build_device_diagram, initialize_context
        from vtc_drake.loop.guard import configure_integrator

        if not (deadline > 0 and watchdog > 0):
            raise ConfigError(f"deadline={deadline!r} and watchdog={watchdog!r} must be > 0")
        self.scenario = scenario
        self.diagram = build_device_diagram(scenario)
        self.sim = Simulator(self.diagram)
        ApplySimulatorConfig(scenario.simulator, self.sim)
        configure_integrator(self.sim, scenario)
        self.ctx = self.sim.get_mutable_context()
        initialize_context(self.diagram, self.ctx, scenario)
        self.n = scenario.num_joints
        self.servo = servo
        self.deadline, self.watchdog, self.realtime = deadline, watchdog, realtime
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(bind)
        self.address = self.sock.getsockname()
        self.stats = TimingStats(scenario.period)
        self.t: list = []
        self.q: list = []
        self.tau_held: list = []

    def run(self, ticks: int) -> None:
        T = self.scenario.period
        torque_in = self.diagram.get_input_port(0)
        state = self.diagram.GetOutputPort("device_state")
        applied = self.diagram.GetOutputPort("applied_torque")
        tau = np.zeros(self.n)
        torque_in.FixValue(self.ctx, tau)
        self.sim.Initialize()
        last_rx = time.perf_counter()
        wall0 = time.perf_counter()
        prev = None
        for k in range(ticks):
            if self.realtime:  # the tick's start on the wall clock: sleep (which lets
                due = wall0 + k * T  # other threads run), then spin the last 0.2 ms
                rest = due - time.perf_counter() - 2e-4
                if rest > 0:
                    time.sleep(rest)
                while time.perf_counter() < due:
                    pass
            start = time.perf_counter()
            if prev is not None:
                self.stats.intervals.append(start - prev)
            prev = start
            x = state.Eval(self.ctx)
            self.t.append(self.ctx.get_time())
            self.q.append(np.array(x[: self.n]))
            self.sock.sendto(pack_state(k, self.ctx.get_time(), x[: self.n],
                                        x[self.n : 2 * self.n], applied.Eval(self.ctx)),
                             self.servo)
            got = False
            limit = start + self.deadline
            while True:
                wait = limit - time.perf_counter()
                if wait <= 0:
                    break
                self.sock.settimeout(wait)
                try:
                    data, _ = self.sock.recvfrom(65536)
                except socket.timeout:
                    break
                seq, _t, answer = unpack_torque(data)
                if seq == k:
                    tau, got = answer, True
                    last_rx = time.perf_counter()
                    break  # an older, late answer is dropped
            if not got:
                self.stats.late += 1
                if time.perf_counter() - last_rx > self.watchdog and tau.any():
                    self.stats.watchdog_trips += 1
                    tau = np.zeros(self.n)
            torque_in.FixValue(self.ctx, tau)
            self.tau_held.append(tau.copy())
            self.sim.AdvanceTo((k + 1) * T)
            self.stats.compute.append(time.perf_counter() - start)

    def close(self) -> None:
        self.sock.close()
