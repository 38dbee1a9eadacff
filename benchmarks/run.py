"""Benchmarks: speed and memory of the haptic loop and of the analysis, on this machine.

Run: ``python benchmarks/run.py [--repeat 5] [--quick] [--out benchmarks/results.json]``.
Prints a table and writes JSON (median of ``--repeat`` runs for each timing). Nothing here is
asserted; targets are compared in the printout.
"""

from __future__ import annotations

import argparse
import gc
import json
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from vtc_drake.scenarios import contact_task, n_joint_contact_task  # noqa: E402
from vtc_drake.files import atomic_write_text  # noqa: E402
from vtc_drake.loop.simulate import simulate  # noqa: E402


def _tight(accuracy):
    """A tight-tolerance reference: error-controlled RK5."""
    from vtc_drake.config import default_simulator_config

    c = default_simulator_config()
    c.integration_scheme = "runge_kutta5"
    c.accuracy = accuracy
    return c


def median_time(fn, repeat):
    times = []
    out = None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def bench_contact(kind, repeat, duration, backend="auto"):
    s = contact_task(kind)
    s.duration = duration
    simulate(s, duration=0.05, backend=backend)  # warm the compiled kernels
    walls = []
    res = None
    for _ in range(repeat):
        res = simulate(s, backend=backend)
        walls.append(res.wall_time)
    tight = contact_task(kind)
    tight.duration = duration
    tight.simulator = _tight(1e-12)
    ref = simulate(tight, backend=backend)  # the same diagram
    err = float(np.abs(res.q_device - ref.q_device).max())
    w = statistics.median(walls)
    return {"backend": backend, "duration_s": duration, "wall_s": w,
            "realtime_factor": duration / w, "wall_s_all": walls,
            "integrator": f"{s.simulator.integration_scheme}, accuracy {s.simulator.accuracy:g}",
            "device_integration_error_rad": err, "reference": "runge_kutta5, accuracy 1e-12"}


def bench_geometric(repeat, duration):
    """Issue 14's targets: the 2-joint ``tip-wall`` (≥ 15× real time) and ``cluttered-7dof``
    (≥ 4×), each interleaved with today's joint-wall contact task of the same duration in the
    same run (min of ``repeat``: a shared machine only ever slows a run down)."""
    from vtc_drake.scenarios import get_scenario

    cases = {"contact-task (joint wall)": contact_task("vc"),
             "tip-wall": get_scenario("tip-wall"), "cluttered-7dof": get_scenario("cluttered-7dof")}
    for s in cases.values():
        s.duration = duration
        simulate(s, duration=0.05)  # warm the kernels
    walls = {k: [] for k in cases}
    for _ in range(repeat):
        for k, s in cases.items():
            walls[k].append(simulate(s).wall_time)
    out = {}
    for k, w in walls.items():
        out[k] = {"duration_s": duration, "wall_s": min(w), "realtime_factor": duration / min(w),
                  "wall_s_all": w}
    out["target"] = {"tip-wall": 15.0, "cluttered-7dof": 4.0}
    return out


def bench_passivity(repeat, duration):
    """The transparent coupling's contact task with each passivity mechanism, interleaved in
    one run (min of ``repeat``)."""
    from vtc_drake.config import EnergyTank, NoPassivity, PoPc

    cases = {"none": NoPassivity(), "ledger only": NoPassivity(ledger=True),
             "tank": EnergyTank(), "po_pc": PoPc()}
    scen = {}
    for k, p in cases.items():
        s = contact_task("transparent")
        s.duration = duration
        s.coupling.passivity = p
        scen[k] = s.validate()
        simulate(scen[k], duration=0.05)  # warm the kernels
    walls = {k: [] for k in cases}
    for _ in range(repeat):
        for k, s in scen.items():
            walls[k].append(simulate(s).wall_time)
    return {k: {"duration_s": duration, "wall_s": min(w), "realtime_factor": duration / min(w),
                "wall_s_all": w} for k, w in walls.items()}


def _tick_scenario(n):
    return contact_task("transparent") if n == 2 else n_joint_contact_task(n, coupling="transparent")


def bench_tick(n, repeat, N=5000):
    """Cost of one tick's discrete work (transparent coupling + proxy NPMI step + observer sample, with
    the contact task's walls), three ways: ``servo_tick_us`` the pure function a hardware loop
    would call (:meth:`HapticServo.tick`), ``servo_update_us`` the same through Drake's discrete
    update of the fused system, and ``modular_update_us`` the reference modular systems'
    updates (coupling, proxy, walls, sampled observer)."""
    from vtc_drake.loop.diagram import build_diagram

    s = _tick_scenario(n)
    rng = np.random.default_rng(0)
    out = {"n": n}
    # the pure function
    d = build_diagram(s, backend="fast", log=False)
    servo = d.GetSubsystemByName("servo")
    sctx = servo.CreateDefaultContext()
    x = sctx.get_discrete_state(0).CopyToVector()
    tau = sctx.get_discrete_state(1).CopyToVector()
    qs = 0.3 + 1e-3 * rng.standard_normal((N, 2 * n))
    zero = np.zeros(n)

    def run_pure():
        xx, tt = x, tau
        for k in range(N):
            xx, tt = servo.tick(xx, tt, qs[k, :n], qs[k, n:], zero, tt)
        return tt

    run_pure()
    out["servo_tick_us"] = median_time(run_pure, repeat)[0] / N * 1e6

    def per_update(diagram, names):
        ctx = diagram.CreateDefaultContext()
        syss = [diagram.GetSubsystemByName(k) for k in names]
        ctxs = [sy.GetMyMutableContextFromRoot(ctx) for sy in syss]
        # the device's state lives in the plant when the fast backend makes it one
        dev = diagram.GetSubsystemByName(
            "device_plant" if diagram.HasSubsystemNamed("device_plant") else "device")
        dctx = dev.GetMyMutableContextFromRoot(ctx)
        x0 = dctx.get_continuous_state_vector().CopyToVector()

        def one():
            # perturb the device so every cache recomputes, as at a real tick (~1 µs)
            xx = x0.copy()
            xx[: 2 * n] += 1e-3 * rng.standard_normal(2 * n)
            dctx.SetContinuousState(xx)
            for sy, c in zip(syss, ctxs):
                sy.EvalUniquePeriodicDiscreteUpdate(c)

        one()

        def loop():
            for _ in range(N // 5):
                one()

        return median_time(loop, repeat)[0] / (N // 5) * 1e6

    out["servo_update_us"] = per_update(d, ["servo"])
    dm = build_diagram(s, backend="python", log=False)
    names = ["coupling", "proxy", "observer"] + (["walls"] if s.walls else [])
    out["modular_update_us"] = per_update(dm, names)
    return out


def bench_seven(repeat, duration):
    """7-joint device and proxy at each scenario's default integrator: the planar chain, the
    URDF arm with uniform impedances (stiff wrist: radau3) and with impedances scaled to each
    joint's inertia (RK3). The fast backend runs each device as a continuous MultibodyPlant.
    The integration error is against RK5 at 1e-11 of the same diagram."""
    out = {}
    cases = (("planar_chain_7", {"n": 7}),
             ("urdf_arm7", {"model_file": "arm7.urdf"}),
             ("urdf_arm7_inertia_scaled", {"model_file": "arm7.urdf", "impedances": "inertia"}))
    for label, kw in cases:
        s = n_joint_contact_task(duration=duration, **kw)
        simulate(s, duration=0.05)  # warm the compiled kernels
        runs = [simulate(s) for _ in range(repeat)]
        walls = [r.wall_time for r in runs]
        tight = n_joint_contact_task(duration=duration, **kw)
        tight.simulator = _tight(1e-11)
        ref = simulate(tight)
        w = statistics.median(walls)
        out[label] = {"duration_s": duration, "wall_s": w, "realtime_factor": duration / w,
                      "wall_s_all": walls,
                      "integrator": f"{s.simulator.integration_scheme}, accuracy {s.simulator.accuracy:g}",
                      "device_integration_error_rad":
                          float(np.abs(runs[-1].q_device - ref.q_device).max()),
                      "reference": "runge_kutta5, accuracy 1e-11"}
    return out


def bench_multibody(repeat, N=2000):
    """Where a 7-joint MultibodyPlant tick goes: ``M`` and ``∂M/∂q`` of ``arm7.urdf`` from the
    compiled tree kernel against Drake (``CalcMassMatrix`` + the AutoDiff partials), one
    derivative evaluation of the fast backend's continuous half, and the integrator's steps
    and derivative evaluations per tick for each 7-joint scenario."""
    from vtc_drake.loop.diagram import build_diagram, initialize_context
    from vtc_drake.loop.simulate import make_simulator
    from vtc_drake.models import MODELS_DIR, MultibodyManipulator

    model = MultibodyManipulator.from_file(MODELS_DIR / "arm7.urdf")
    qs = np.random.default_rng(1).uniform(-1.0, 1.0, (N, model.n))
    model.terms(qs[0])

    def kernel():
        for q in qs:
            model.terms(q)

    def drake():
        for q in qs[: N // 10]:
            model.mass_matrix(q)
            model.mass_matrix_partials(q)

    out = {"arm7_terms_kernel_us": median_time(kernel, repeat)[0] / N * 1e6,
           "arm7_terms_drake_autodiff_us": median_time(drake, repeat)[0] / (N // 10) * 1e6}
    cases = (("planar_chain_7", {"n": 7}), ("urdf_arm7", {"model_file": "arm7.urdf"}),
             ("urdf_arm7_inertia_scaled", {"model_file": "arm7.urdf", "impedances": "inertia"}))
    for label, kw in cases:
        s = n_joint_contact_task(duration=2.0, **kw)
        d = build_diagram(s, backend="fast")
        ctx = d.CreateDefaultContext()
        initialize_context(d, ctx, s)
        dx = d.AllocateTimeDerivatives()
        x0 = ctx.get_continuous_state_vector().CopyToVector()

        def derivs(ctx=ctx, d=d, dx=dx, x0=x0):
            x = x0.copy()
            for k in range(N):
                x[0] = 1e-6 * k  # a new state: nothing cached
                ctx.SetContinuousState(x)
                d.CalcTimeDerivatives(ctx, dx)

        row = {"derivative_us": median_time(derivs, repeat)[0] / N * 1e6,
               "integrator": s.simulator.integration_scheme}
        sim = make_simulator(d, s)
        initialize_context(d, sim.get_mutable_context(), s)
        sim.Initialize()
        sim.AdvanceTo(s.duration)
        integ = sim.get_integrator()
        ticks = s.duration / s.period
        row["steps_per_tick"] = integ.get_num_steps_taken() / ticks
        row["derivatives_per_tick"] = integ.get_num_derivative_evaluations() / ticks
        out[label] = row
    return out


def bench_analysis(repeat):
    from analysis.lti.passivity import min_device_damping
    from analysis.lti.zwidth import wall, zwidth_map

    out = {}
    H = wall(20.0, 0.03, 1e-3)
    t0 = time.perf_counter()
    min_device_damping(H, method="lmi")
    out["min_device_damping_first_s"] = time.perf_counter() - t0
    resolve = []
    for k in range(max(repeat, 5)):
        Hk = wall(10.0 + k, 0.01 + 0.001 * k, 1e-3)
        t0 = time.perf_counter()
        min_device_damping(Hk, method="lmi")
        resolve.append(time.perf_counter() - t0)
    out["min_device_damping_resolve_s"] = statistics.median(resolve)
    w, _ = median_time(lambda: zwidth_map(0.0025, 1e-3, (0.0, 10.0), (0.0, 0.003), n_K=50,
                                          n_B=50, method="sweep"), repeat)
    out["zwidth_map_50x50_sweep_s"] = w
    return out


def bench_analyze_cli(repeat):
    """``vtc analyze`` as a user runs it (a fresh process: start-up, imports, the report):
    the 2-joint contact task and the 7-joint tasks (planar chain and ``arm7.urdf``), both
    couplings."""
    from vtc_drake.config import save_scenario

    arm7 = str(ROOT / "vtc_drake" / "models" / "arm7.urdf")
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        cases = {f"contact_task_{k}": ["analyze", "contact-task", "--coupling", k]
                 for k in ("vc", "transparent")}
        for k in ("vc", "transparent"):
            for name, s in ((f"planar7_{k}", n_joint_contact_task(7, coupling=k)),
                            (f"arm7_urdf_{k}", n_joint_contact_task(model_file=arm7,
                                                                    coupling=k))):
                path = save_scenario(s, Path(tmp) / f"{name}.yaml")
                cases[name] = ["analyze", str(path)]
        for name, args in cases.items():
            out[name] = run_cli(args + ["--out", f"{tmp}/{name}"], repeat)
            print(f"vtc analyze {name}:", out[name], flush=True)
    return out


_PEAK = """
import runpy, sys
sys.argv = ["vtc"] + sys.argv[1:]
try:
    runpy.run_module("vtc_drake.cli", run_name="__main__")
finally:
    # VmHWM: the peak RSS of this process's own address space (getrusage would also count
    # the forked copy of the parent that existed before exec)
    hwm = [l.split()[1] for l in open("/proc/self/status") if l.startswith("VmHWM")]
    print("PEAK_RSS_KB", hwm[0], file=sys.stderr)
"""


def run_cli(args, repeat):
    """Wall time and peak resident memory of a `vtc` command in a fresh process (the peak is
    the child's own VmHWM: RUSAGE_CHILDREN would count the pages of this large benchmark
    process that the fork copied before exec)."""
    walls, peaks = [], []
    for _ in range(repeat):
        t0 = time.perf_counter()
        p = subprocess.run([sys.executable, "-c", _PEAK, *args], check=True, cwd=ROOT,
                           stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        walls.append(time.perf_counter() - t0)
        kb = [int(line.split()[1]) for line in p.stderr.splitlines()
              if line.startswith("PEAK_RSS_KB")]
        peaks.append(kb[-1] / 1024.0)
    return {"wall_s": statistics.median(walls), "peak_rss_mb": max(peaks)}


def versions() -> dict:
    """Python and the packages whose versions move the numbers."""
    from importlib import metadata

    out = {"python": platform.python_version()}
    for pkg in ("drake", "numpy", "scipy", "numba", "control", "cvxpy", "clarabel", "scs"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = None
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--quick", action="store_true", help="short runs, one repeat")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results.json"))
    ap.add_argument("--skip", default="",
                    help="comma list: contact,geometric,passivity,tick,seven,multibody,analysis,"
                         "analyze,cli")
    a = ap.parse_args(argv)
    rep = 1 if a.quick else a.repeat
    skip = set(filter(None, a.skip.split(",")))
    res = {"machine": {"cpus": __import__("os").cpu_count(), "platform": platform.platform()},
           "versions": versions(), "repeat": rep}
    dur = 2.0 if a.quick else 8.0
    if "contact" not in skip:
        gc.collect()
        res["contact_task"] = {k: bench_contact(k, rep, dur) for k in ("vc", "transparent")}
        print("contact task:", json.dumps(res["contact_task"], indent=1), flush=True)
        res["contact_task_python_backend"] = {
            k: bench_contact(k, rep, dur, backend="python") for k in ("vc", "transparent")}
        print("contact task, python backend:",
              json.dumps(res["contact_task_python_backend"], indent=1), flush=True)
    if "geometric" not in skip:
        gc.collect()
        res["geometric"] = bench_geometric(rep, 2.0 if a.quick else 6.0)
        print("geometric:", json.dumps(res["geometric"], indent=1), flush=True)
    if "passivity" not in skip:
        gc.collect()
        res["passivity"] = bench_passivity(rep, 2.0 if a.quick else 10.0)
        print("passivity:", json.dumps(res["passivity"], indent=1), flush=True)
    if "tick" not in skip:
        res["tick"] = [bench_tick(n, rep) for n in (2, 3, 7)]
        res["tick_note"] = ("servo_tick_us: HapticServo.tick, the pure function; "
                            "servo_update_us: through Drake's discrete update; "
                            "modular_update_us: coupling + proxy + walls + sampled observer")
        print("tick:", res["tick"], flush=True)
    if "seven" not in skip:
        gc.collect()
        res["seven_joints"] = bench_seven(rep, 0.5 if a.quick else 2.0)
        print("7 joints:", res["seven_joints"], flush=True)
    if "multibody" not in skip:
        res["multibody"] = bench_multibody(rep)
        print("multibody:", res["multibody"], flush=True)
    if "analysis" not in skip:
        res["analysis"] = bench_analysis(rep)
        print("analysis:", res["analysis"], flush=True)
    if "analyze" not in skip:
        res["vtc_analyze"] = bench_analyze_cli(1 if a.quick else min(rep, 3))
    if "cli" not in skip:
        with tempfile.TemporaryDirectory() as tmp:
            res["vtc_simulate_contact_task"] = run_cli(
                ["simulate", "contact-task", "--out", f"{tmp}/sim"], 1)
            print("vtc simulate:", res["vtc_simulate_contact_task"], flush=True)
            res["vtc_analyze_contact_task"] = run_cli(
                ["analyze", "contact-task", "--out", f"{tmp}/an"], 1)
            print("vtc analyze:", res["vtc_analyze_contact_task"], flush=True)
            rargs = ["reproduce", "--out", f"{tmp}/rep"] + (["--quick"] if a.quick else [])
            res["vtc_reproduce"] = run_cli(rargs, 1)
            print("vtc reproduce:", res["vtc_reproduce"], flush=True)
    out = Path(a.out)
    if skip and out.exists():
        # a partial run updates the rows it measured and keeps the others
        old = json.loads(out.read_text())
        if old.get("versions") != res["versions"]:
            raise SystemExit(f"{out} was measured with {old.get('versions')}, this run with "
                             f"{res['versions']}: a partial run cannot mix them (use --out)")
        old.update({k: v for k, v in res.items() if k != "commands"})
        res = old
    cmd = "python benchmarks/run.py " + " ".join(argv if argv is not None else sys.argv[1:])
    res["commands"] = [c for c in res.get("commands", []) if c != cmd.strip()] + [cmd.strip()]
    if not skip:
        res["commands"] = [cmd.strip()]
    atomic_write_text(out, json.dumps(res, indent=2) + "\n")
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
