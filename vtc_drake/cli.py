"""The ``vtc`` command line (argument parsing only; the work is in the library)."""

from __future__ import annotations

import argparse
import dataclasses as dc
import sys

import numpy as np

from vtc_drake.files import progress_bar  # the commands' bars

__all__ = ["main"]


def _on_off(s: str) -> bool:
    v = s.strip().lower()
    if v in ("on", "true", "1", "yes"):
        return True
    if v in ("off", "false", "0", "no"):
        return False
    raise argparse.ArgumentTypeError(f"--antiwindup={s!r} must be 'on' or 'off'")


def _scenario_from_args(args, *, validate: bool = True):
    from vtc_drake.config import apply_overrides, coupling_kind, with_coupling
    from vtc_drake.scenarios import get_scenario
    from vtc_drake.errors import ConfigError

    s = get_scenario(args.scenario)
    # a flag and a --set of the same field: which one was meant is not ours to guess
    set_paths = {item.partition("=")[0].strip() for item in (getattr(args, "set", None) or [])}
    for flag, path in (("--eta", "coupling.eta"), ("--passivity", "coupling.passivity"),
                       ("--duration", "duration"),
                       ("--antiwindup", "observer.antiwindup"),
                       ("--observer", "observer.sampling"), ("--coupling", "coupling")):
        if getattr(args, flag[2:]) is not None and path in set_paths:
            raise ConfigError(f"{flag} and --set {path}=... both set {path}: give one")
    if args.coupling is not None:
        s.coupling = with_coupling(s.coupling, coupling_kind(args.coupling, "--coupling"))
    if args.eta is not None:
        if s.coupling.kind != "transparent":
            raise ConfigError(f"--eta={args.eta!r}: inertia scaling is a parameter of the "
                              f"transparent coupling, this scenario's is {s.coupling.kind!r} "
                              "(add --coupling transparent)")
        s.coupling.eta = args.eta
    if args.passivity is not None:
        from vtc_drake.config import PASSIVITY_KINDS

        if args.passivity not in PASSIVITY_KINDS:
            raise ConfigError(f"--passivity={args.passivity!r} must be one of "
                              f"{', '.join(PASSIVITY_KINDS)}")
        if s.coupling.kind != "transparent":
            raise ConfigError(f"--passivity={args.passivity!r}: passivation is a setting of the "
                              f"transparent coupling, this scenario's is {s.coupling.kind!r} "
                              "(add --coupling transparent)")
        s.coupling.passivity = PASSIVITY_KINDS[args.passivity]()
    if getattr(args, "set", None):
        s = apply_overrides(s, args.set)
    if args.antiwindup is not None:
        s.observer.antiwindup = args.antiwindup
    if args.observer is not None:
        s.observer.sampling = args.observer
    if args.duration is not None:
        if not args.duration > 0:
            raise ConfigError(f"--duration={args.duration!r} must be > 0")
        s = dc.replace(s, duration=args.duration)
    return s.validate() if validate else s


def _add_scenario_args(p):
    from vtc_drake.scenarios import BUILTIN

    p.add_argument("scenario", help=f"built-in name ({', '.join(BUILTIN)}) or a YAML file")
    p.add_argument("--coupling", default=None, metavar="vc|transparent",
                   help="the standard virtual coupling or the transparent "
                        "(passive-decomposition) one (default: the scenario's)")
    p.add_argument("--eta", type=float, default=None,
                   help="inertia scaling (transparent coupling; default: the scenario's, 1 in "
                        "the built-in ones but inertia-scaling)")
    p.add_argument("--passivity", default=None, metavar="none|tank|po_pc",
                   help="passivate the transparent coupling's feedforward: an energy tank or "
                        "a passivity observer/controller, with their default settings (tune "
                        "them with --set coupling.passivity.<field>=...; default: the "
                        "scenario's, none in the built-in ones)")
    p.add_argument("--set", action="append", default=[], metavar="PATH=VALUE",
                   help="override a scenario field, e.g. --set coupling.eta=0.8, "
                        "--set walls[0].position=0.7, --set 'coupling=!TransparentCoupling "
                        "{eta: 0.8}' (VALUE is YAML; repeatable)")
    p.add_argument("--antiwindup", type=_on_off, default=None, metavar="on|off",
                   help="feed the observer the applied (on) or commanded (off) torque "
                        "(default: the scenario's, on in the built-in ones but saturation's "
                        "wind-up run)")
    p.add_argument("--observer", choices=("discrete", "continuous"), default=None,
                   help="observer sampled at the servo period or continuous-time (default: the "
                        "scenario's, discrete in the built-in ones)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="simulated seconds (default: the scenario's)")


#: exit codes: 0 done; 1 an internal error (a bug); 2 bad input (a field, a flag, an output
#: path); 3 the loop diverged or a run did not finish in its budget; 4 writing the outputs
#: failed (disk full, ...); 130 interrupted (Ctrl-C)
EXIT_OK, EXIT_BUG, EXIT_INPUT, EXIT_UNSTABLE, EXIT_WRITE, EXIT_INTERRUPTED = 0, 1, 2, 3, 4, 130


#: what a simulate run writes into its folder
RUN_FILES = ("log.csv", "log.partial.csv", "scenario.yaml", "run.json")


def passivity_summary(s, r) -> dict:
    """What ``run.json`` and the printout say of a passivated run (from its log)."""
    from vtc_drake.measure.ledger import energy_ledger, log_columns

    L = energy_ledger(s, log_columns(r))
    worst = float((L["delivered"] - L["stored"][0]).max())
    tol = 1e-9 * max(1.0, float(np.abs(L["stored"]).max()))
    P = r.passivity
    return {"mechanism": s.coupling.passivity.kind,
            "min_level_J": float(P["tank_level"].min()),
            "mean_scale": float(P["ff_scale"].mean()),
            "max_pc_damping": float(P["pc_damping"].max()),
            "max_pc_device_damping": float(P["pc_device_damping"].max()),
            "most_received_beyond_start_J": worst, "passive_by_ledger": worst <= tol}


def _stopped_exit(stop) -> int:
    return EXIT_INTERRUPTED if stop.status == "interrupted" else EXIT_UNSTABLE


#: how long ``vtc simulate --meshcat`` waits for a browser [s] (as ``vtc play``)
WAIT_TIMEOUT_S = 600.0


def cmd_simulate(args) -> int:
    from vtc_drake.errors import ConfigError
    from vtc_drake.files import OutputFolder, check_output_file
    from vtc_drake.loop.guard import interrupts_noted
    from vtc_drake.loop.simulate import check_size
    from vtc_drake.plan import resolve, scenario_warnings

    plan = resolve(_scenario_from_args(args, validate=False),
                   backend="fast" if args.backend == "auto" else args.backend,
                   continuous=args.continuous, servo=args.servo)
    s = plan.scenario
    _compile_notice()
    log = not args.no_log
    check_size(s, log=log, where="--duration")
    for w in scenario_warnings(s):
        print(f"vtc: warning: {w}", file=sys.stderr)
    if args.no_wait and not args.meshcat:
        raise ConfigError("--no-wait is an option of --meshcat (the live scene): give "
                          "--meshcat too, or drop --no-wait")
    html = check_output_file(args.html, "--html") if args.html else None
    if html is not None and not log:
        raise ConfigError("--html needs the log: drop --no-log")
    with OutputFolder(args.out) as folder, interrupts_noted():
        if html is not None and html.resolve().parent == folder.path.resolve():
            # inside the run's folder: part of the run, written before the commit
            if html.name in RUN_FILES:
                raise ConfigError(f"--html={str(html)!r} would overwrite the run's "
                                  f"{html.name}: give another name")
            html = folder.file(html.name)
        meshcat, scene = _simulate_scene(args, s, folder, html)
        code, r, html, recorded, info = _simulate_run(args, plan, folder, log, html, meshcat,
                                                      scene)
        if code is not None:
            return code
    return _simulate_report(args, s, r, info, folder, log, html, recorded, meshcat, scene)


def _simulate_scene(args, s, folder, html):
    """The meshcat scene of ``vtc simulate`` (live with ``--meshcat``, recorded for
    ``--html``): ``(meshcat, scene)``, both None without either."""
    from vtc_drake.errors import ConfigError

    if not (args.meshcat or html):
        return None, None
    from vtc_drake.output.visualization import ArmScene, start_meshcat

    meshcat = start_meshcat()
    scene = ArmScene(
        meshcat,
        device_lengths=s.device.arm.draw_lengths(),
        proxy_lengths=s.proxy.arm.draw_lengths(),
        walls=[(w.joint, w.position, w.side) for w in s.walls],
        view=args.view, hand_target=getattr(s.human, "kind", "") == "impedance",
    )
    if not args.meshcat:
        return meshcat, scene
    from vtc_drake.output.visualization import (
        legend_entries,
        replay_title,
        wait_for_browser,
        write_live_page,
    )

    live = write_live_page(meshcat, "live: " + replay_title(s),
                           legend_entries(scene, bool(s.objects)),
                           copy_to=folder.file("view.html"))
    print(f"meshcat: {meshcat.web_url()} (with a title and a legend: "
          f"{live.resolve().as_uri()}; a copy is kept in "
          f"{folder.path} at the end)", flush=True)
    if args.no_wait:
        print("vtc simulate: not waiting for a browser (--no-wait): the run "
              "starts now", flush=True)
        return meshcat, scene
    print(f"vtc simulate: waiting for a browser: open {meshcat.web_url()} or "
          "the page above (the run starts when one connects; --no-wait starts "
          "it at once)", flush=True)
    try:
        wait_for_browser(meshcat, timeout=WAIT_TIMEOUT_S)
    except TimeoutError as e:
        raise ConfigError(f"{e} (--no-wait starts without one)") from None
    print("vtc simulate: a browser connected", flush=True)
    return meshcat, scene


def _simulate_run(args, plan, folder, log, html, meshcat, scene):
    """Run the plan of ``vtc simulate`` and write the run's folder: ``(exit code of a stopped
    run or None, result, html path, whether it was recorded, the run's record)``."""
    from vtc_drake.config import save_scenario
    from vtc_drake.loop.guard import SimulationStopped
    from vtc_drake.loop.simulate import simulate

    s = plan.scenario
    stop = None
    print(f"simulating {s.name} ({s.coupling.kind}, {s.duration:g} s, {s.num_ticks} "
          "ticks; Ctrl-C stops it and keeps the log so far)", flush=True)
    try:
        r = simulate(plan, scene=scene if args.meshcat else None,
                     realtime_rate=1.0 if args.meshcat else 0.0, log=log)
    except SimulationStopped as e:
        stop, r = e, e.result
    info = {"command": "simulate", "scenario": s.name, "coupling": s.coupling.kind,
            "duration_s": s.duration, "ticks_logged": len(r.t), "final": r.final,
            "provenance": _run_provenance(args)}
    if r.passivity and len(r.t):
        info["passivity"] = passivity_summary(s, r)
    name = "log.csv" if stop is None else "log.partial.csv"
    if log:
        r.to_csv(folder.file(name))
    save_scenario(s, folder.file("scenario.yaml"))
    if html is not None and folder.tmp in html.parents and stop is None:
        from vtc_drake.output.visualization import record_result_html

        record_result_html(r, html, meshcat=meshcat, scene=scene)
        html = folder.final(html)
        recorded = True
    else:
        recorded = False
    if stop is not None:
        folder.commit(status=stop.status, reason=str(stop), stopped_at_s=stop.time, **info)
        print(f"vtc: error: {stop}", file=sys.stderr)
        if log:
            print(f"vtc: the {len(r.t)} ticks before it are in {folder.path / name} "
                  f"(partial; {folder.path / 'run.json'} says why)", file=sys.stderr)
        return _stopped_exit(stop), r, html, recorded, info
    folder.commit(**info)
    return None, r, html, recorded, info


def _simulate_report(args, s, r, info, folder, log, html, recorded, meshcat, scene) -> int:
    """What ``vtc simulate`` says once its folder is in place."""
    print(f"simulated {s.name} ({s.coupling.kind}, {s.duration:g} s, {s.num_ticks} ticks) "
          f"in {r.wall_time:.2f} s wall")
    if "passivity" in info:
        p = info["passivity"]
        print(f"passivity ({p['mechanism']}): level {p['min_level_J']:.3g} J at its lowest, "
              f"feedforward scale {p['mean_scale']:.3f} on average, PC damping up to "
              f"{p['max_pc_damping']:.3g} N m s/rad; by the ledger the hand received "
              f"{p['most_received_beyond_start_J']:.3g} J beyond what the loop held at t = 0 "
              f"({'passive' if p['passive_by_ledger'] else 'NOT passive'})")
    if log:
        print(f"wrote {folder.path / 'log.csv'}")
    else:
        print("final state: " + ", ".join(f"{k} = {np.round(v, 6).tolist()}"
                                          for k, v in r.final.items()))
    print(f"wrote {folder.path / 'scenario.yaml'}")
    if args.meshcat:
        print(f"wrote {folder.path / 'view.html'}")
    if html is not None:
        from vtc_drake.output.visualization import record_result_html

        out = html if recorded else record_result_html(r, html, meshcat=meshcat, scene=scene)
        print(f"wrote {out}")
    if args.meshcat and sys.stdin.isatty():
        input("meshcat is still serving the last frame; press Enter to quit ")
    return EXIT_OK


def _command_line() -> str:
    import shlex

    return "vtc " + " ".join(shlex.quote(a) for a in sys.argv[1:])


def _run_provenance(args) -> dict:
    """What made a run's folder: the command line, the scenario given and its overrides, and
    the code (commit, uncommitted changes, versions, date). The scenario as run is the
    folder's scenario.yaml."""
    from vtc_drake.provenance import provenance

    return {**provenance(), "command": _command_line(), "source": args.scenario,
            "overrides": list(getattr(args, "set", None) or []), "scenario_file": "scenario.yaml"}


def cmd_analyze(args) -> int:
    from analysis.report import analyze
    from vtc_drake.plan import scenario_warnings
    from vtc_drake.errors import ConfigError
    from vtc_drake.files import OutputFolder

    s = _scenario_from_args(args)
    _compile_notice()
    for w in scenario_warnings(s):
        print(f"vtc: warning: {w}", file=sys.stderr)
    if not (args.budget > 0 and np.isfinite(args.budget)):
        raise ConfigError(f"--budget={args.budget!r} must be a number of seconds > 0")
    given = {"command": _command_line(), "overrides": list(args.set or []),
             "flags": (" --quick" if args.quick else "")
             + (" --stiffness-budget" if args.stiffness_budget else ""), "out": str(args.out),
             "source": args.scenario}
    with OutputFolder(args.out) as folder, progress_bar(f"analysing {s.name}") as bar:
        def said(msg):
            bar.update()
            bar.set_postfix_str(msg[:60])
            bar.write(f"analysing: {msg}", file=sys.stdout)

        result = analyze(s, folder.tmp, budget_s=args.budget, robust=not args.quick,
                         boundary=not args.quick, progress=said, provenance=given,
                         stiffness_budget=True if args.stiffness_budget else "auto")
        status = "complete" if "error" not in result else "not verified"
        folder.commit(status=status, command="analyze", scenario=s.name,
                      coupling=s.coupling.kind, provenance=result.get("provenance", given))
    if result.get("headline"):
        print(f"stiffness budget: {result['headline']}")
    cond = result.get("conditions", {}).get("loop")
    if cond:
        print(f"conditions: {cond}")
    for line in result.get("verdict_sentences", []):
        print(line)
    print(f"wrote {folder.path / 'report.html'}")
    print(f"wrote {folder.path / 'report.json'}")
    print(f"wrote {folder.path / 'scenario.yaml'} (the scenario as analysed: vtc analyze "
          f"{folder.path / 'scenario.yaml'}{given['flags']} reruns it)")
    print(f"open {_file_uri(folder.path / 'report.html')}")
    if "error" in result:
        print(f"vtc: not verified: {result['error']}", file=sys.stderr)
        return EXIT_UNSTABLE
    return EXIT_OK


def cmd_compare(args) -> int:
    import json

    from analysis.report.compare import compare_html, compare_reports, compare_text
    from vtc_drake.errors import ConfigError
    from vtc_drake.files import OutputFolder, atomic_write_text, to_jsonable

    try:
        c = compare_reports(args.reports)
    except ValueError as e:
        raise ConfigError(str(e)) from None
    with OutputFolder(args.out) as folder:
        atomic_write_text(folder.file("compare.json"),
                          json.dumps(to_jsonable(c, nonfinite="string"), indent=1))
        atomic_write_text(folder.file("compare.html"), compare_html(c))
        folder.commit(command="compare", provenance={"command": _command_line()},
                      reports=list(args.reports))
    print(compare_text(c))
    print(f"wrote {folder.path / 'compare.html'}")
    print(f"open {_file_uri(folder.path / 'compare.html')}")
    return EXIT_OK


def cmd_play(args) -> int:
    from vtc_drake.config import save_scenario
    from vtc_drake.files import OutputFolder
    from vtc_drake.output.visualization import start_meshcat
    from vtc_drake.realtime.play import play, write_events

    s = _scenario_from_args(args)
    _compile_notice()
    from vtc_drake.output.visualization import legend_entries, replay_title, write_live_page

    with OutputFolder(args.out) as folder:
        meshcat = start_meshcat(args.port)
        # the live page where a browser opens it now (the run's folder exists at the end),
        # and a copy kept with the run
        played = play(s, meshcat, duration=args.duration, wait=not args.no_wait,
                      say=lambda msg: print(msg, flush=True),
                      page=lambda scene: write_live_page(
                          meshcat, "live: " + replay_title(s), legend_entries(scene),
                          copy_to=folder.file("view.html")))
        r = played.result
        r.to_csv(folder.file("log.csv"))
        write_events(played.events, folder.file("events.csv"))
        save_scenario(s, folder.file("scenario.yaml"))
        folder.commit(command="play", scenario=s.name,
                      provenance=_run_provenance(args), status=played.status,
                      realtime_factor=played.realtime_factor, most_behind_s=played.lagged_s,
                      ticks_logged=len(r.t), slider_changes=len(played.events))
    how = "stopped by Ctrl-C" if played.status == "interrupted" else played.status
    print(f"vtc play: {how} after {r.t[-1] if len(r.t) else 0:.2f} s of play "
          f"({played.realtime_factor:.2f}× real time, at most {played.lagged_s:.2f} s behind; "
          f"{len(played.events)} slider changes)")
    print(f"wrote {folder.path / 'log.csv'}")
    print(f"wrote {folder.path / 'events.csv'}")
    print(f"wrote {folder.path / 'view.html'}")
    return EXIT_OK if played.status in ("complete", "interrupted") else EXIT_UNSTABLE


def _host_port(text: str, flag: str) -> tuple[str, int]:
    from vtc_drake.errors import ConfigError

    host, _, port = text.rpartition(":")
    try:
        p = int(port)
    except ValueError:
        p = -1
    if not host or not 1 <= p <= 65535:
        raise ConfigError(f"{flag}={text!r} must be HOST:PORT (e.g. 127.0.0.1:9000)")
    return host, p


def cmd_serve(args) -> int:
    """The servo against a device over UDP (vtc_drake.realtime.device_io)."""
    import json

    from vtc_drake.files import OutputFolder
    from vtc_drake.realtime.device_io import NetworkServo

    s = _scenario_from_args(args)
    _compile_notice()
    with OutputFolder(args.out) as folder:
        servo = NetworkServo(s, bind=_host_port(args.listen, "--listen"))
        servo.warm_up()
        print(f"vtc serve: warmed up; answering STATE packets on {args.listen} (waits a minute "
              f"for the first, stops after {args.timeout:g} s without one)", flush=True)
        try:
            servo.run(ticks=args.ticks, timeout=args.timeout)
        finally:
            servo.close()
        stats = servo.stats.summary()
        import pandas as pd

        from vtc_drake.files import atomic_write_text

        n = s.num_joints
        seq, t_dev, tau = zip(*servo.log) if servo.log else ((), (), ())
        tau = np.asarray(tau, dtype=float).reshape(-1, n)
        log = pd.DataFrame({"seq": np.asarray(seq, dtype=np.int64),
                            "t_device": np.asarray(t_dev, dtype=float),
                            **{f"tau_{i}": tau[:, i] for i in range(n)}})
        # written: t_device to the ns (%.9f), the torques exact (%.17g)
        log["t_device"] = log["t_device"].map("{:.9f}".format)
        atomic_write_text(folder.file("servo_log.csv"),
                          log.to_csv(index=False, float_format="%.17g", na_rep="nan",
                                     lineterminator="\n"))
        atomic_write_text(folder.file("timing.json"), json.dumps(stats, indent=1))
        folder.commit(command="serve", scenario=s.name,
                      provenance=_run_provenance(args), ticks=stats["ticks"])
    print(f"vtc serve: {stats['ticks']} ticks; jitter {stats['jitter_us']['mean']:+.1f} ± "
          f"{stats['jitter_us']['std']:.1f} µs (max |{stats['jitter_us']['max_abs']:.0f}| µs); "
          f"compute median {stats['compute_us']['median']:.1f} µs, max "
          f"{stats['compute_us']['max']:.1f} µs; {stats['overruns']} overruns, "
          f"{stats['late']} late packets")
    print(f"wrote {folder.path / 'timing.json'}")
    return EXIT_OK


def cmd_device(args) -> int:
    """The stand-in device (the simulated Drake device) behind the UDP protocol."""
    import json

    from vtc_drake.files import OutputFolder, atomic_write_text
    from vtc_drake.realtime.device_io import StandInDevice

    s = _scenario_from_args(args)
    with OutputFolder(args.out) as folder:
        dev = StandInDevice(s, _host_port(args.servo, "--servo"), watchdog=args.watchdog,
                            deadline=args.deadline)
        try:
            dev.run(int(round(s.duration / s.period)))
        finally:
            dev.close()
        stats = dev.stats.summary()
        import pandas as pd

        n = s.num_joints
        k = min(len(dev.t), len(dev.q), len(dev.tau_held))  # the ticks with all three
        q = np.asarray(dev.q[:k], dtype=float).reshape(-1, n)
        tau = np.asarray(dev.tau_held[:k], dtype=float).reshape(-1, n)
        log = pd.DataFrame({"t": np.asarray(dev.t[:k], dtype=float),
                            **{f"q_{i}": q[:, i] for i in range(n)},
                            **{f"tau_{i}": tau[:, i] for i in range(n)}})
        # written: t to the ns (%.9f), q and tau exact (%.17g)
        log["t"] = log["t"].map("{:.9f}".format)
        atomic_write_text(folder.file("device_log.csv"),
                          log.to_csv(index=False, float_format="%.17g", na_rep="nan",
                                     lineterminator="\n"))
        atomic_write_text(folder.file("timing.json"), json.dumps(stats, indent=1))
        folder.commit(command="device", scenario=s.name,
                      provenance=_run_provenance(args), ticks=stats["ticks"])
    print(f"vtc device: {stats['ticks']} ticks, {stats['late']} late or missing answers, "
          f"{stats['watchdog_trips']} watchdog trips")
    print(f"wrote {folder.path / 'device_log.csv'}")
    return EXIT_OK


def cmd_reproduce(args) -> int:
    from vtc_drake.files import OutputFolder
    from vtc_drake.studies.reproduce import reproduce

    _compile_notice()
    from vtc_drake.studies.reproduce import num_steps

    with OutputFolder(args.out) as folder, progress_bar(
            "reproducing", num_steps(args.full)) as bar:
        index = reproduce(folder.tmp, quick=args.quick, full=args.full,
                          progress=lambda msg: bar.write(msg, file=sys.stdout),
                          on_step=bar.update)
        folder.commit(command="reproduce", quick=bool(args.quick), full=bool(args.full))
    print(f"wrote {folder.final(index)}")
    print(f"open {_file_uri(folder.final(index))}")
    return EXIT_OK


def cmd_sweep(args) -> int:
    from vtc_drake.errors import ConfigError
    from vtc_drake.studies.sweep import make_spec, run_sweep

    s = _scenario_from_args(args)
    if not args.grid and not args.random:
        raise ConfigError("vtc sweep needs at least one --grid PATH=VALUES or --random "
                          "PATH=DIST(ARGS)")
    if args.workers is not None and args.workers < 1:
        raise ConfigError(f"--workers={args.workers} must be >= 1")
    if args.batch_size is not None and args.batch_size < 1:
        raise ConfigError(f"--batch-size={args.batch_size} must be >= 1")
    if args.serial and (args.scheduler or args.workers):
        raise ConfigError("--serial runs in this process: give it without --scheduler and "
                          "--workers")
    if args.scheduler and args.workers:
        raise ConfigError("--workers starts a LocalCluster; with --scheduler the cluster's "
                          "own workers run the cases: give one")
    metrics = [m.strip() for m in args.metrics.split(",") if m.strip()]
    spec = make_spec(s, grid=args.grid, random=args.random, samples=args.samples,
                     seed=args.seed, metrics=metrics)
    _compile_notice()
    print(f"sweep of {s.name}: {spec.num_cases} cases -> {args.out}", flush=True)
    summary = run_sweep(spec, args.out, scheduler=args.scheduler, workers=args.workers,
                        serial=args.serial, batch_size=args.batch_size,
                        figures=not args.no_figures,
                        say=lambda msg: print(msg, flush=True))
    done = len(summary.table)
    print(f"{summary.computed} cases run now, {summary.skipped} already in the table; "
          f"{done} of {summary.cases} in {args.out}/results.parquet, {summary.failed} failed "
          f"({summary.wall_time:.1f} s)")
    if summary.status == "interrupted":
        print(f"vtc: interrupted (Ctrl-C): {done} of {summary.cases} cases are saved; run the "
              "same command again to resume", file=sys.stderr)
        return EXIT_INTERRUPTED
    from pathlib import Path

    index = Path(args.out) / "index.html"
    if index.exists():
        print(f"open {_file_uri(index)}")
    return EXIT_OK


class _HelpWithDefaults(argparse.HelpFormatter):
    """Help that names each option's default: argparse's own where there is one (not None,
    not a flag off, not an empty list) and the help does not say it already."""

    def _get_help_string(self, action):
        h = action.help or ""
        d = action.default
        if ("default" in h or d in (None, False, argparse.SUPPRESS) or d == []
                or not action.option_strings):
            return h
        return f"{h} (default: %(default)s)"


def version_string() -> str:
    """``vtc-drake X (drake Y, python Z)`` (:func:`vtc_drake.provenance.version_string`)."""
    from vtc_drake.provenance import version_string as v

    return v()


def _file_uri(path) -> str:
    from pathlib import Path

    return Path(path).resolve().as_uri()


def _compile_notice() -> None:
    """Say so when the compiled kernels are about to be built (the first run after install or
    after an update of the equations)."""
    from vtc_drake.servo.kernels import cache_is_warm

    if not cache_is_warm():
        print("vtc: compiling the servo's kernels (first run only; about 30 s)", file=sys.stderr,
              flush=True)


def build_parser() -> argparse.ArgumentParser:
    fmt = _HelpWithDefaults
    p = argparse.ArgumentParser(
        prog="vtc", formatter_class=fmt,
        description="Transparent virtual coupling for haptic rendering (Kim & Lee 2013) on Drake.",
    )
    p.add_argument("--version", action="version", version=version_string())
    sub = p.add_subparsers(dest="command", required=True)
    _parser_simulate(sub, fmt)
    _parser_analyze(sub, fmt)
    _parser_compare(sub, fmt)
    _parser_play(sub, fmt)
    _parser_serve(sub, fmt)
    _parser_device(sub, fmt)
    _parser_sweep(sub, fmt)
    _parser_reproduce(sub, fmt)
    return p


def _parser_simulate(sub, fmt) -> None:
    """``vtc simulate``'s arguments."""
    ps = sub.add_parser("simulate", help="simulate a scenario and write DIR/log.csv",
                        formatter_class=fmt)
    _add_scenario_args(ps)
    ps.add_argument("--out", default="out/simulate", metavar="DIR",
                    help="the run's folder (log.csv, scenario.yaml, run.json), written whole "
                         "or not at all")
    ps.add_argument("--backend", choices=("auto", "fast", "symbolic", "python"), default="auto",
                    help="auto = fast: compiled continuous half + fused servo; python: the "
                    "reference LeafSystems; symbolic: compiled continuous half + modular servo")
    ps.add_argument("--continuous", choices=("reference", "compiled", "plant"), default=None,
                    help="how the continuous half is built (default: --backend's choice)")
    ps.add_argument("--servo", choices=("modular", "fused"), default=None,
                    help="the discrete half as one system per element or one fused servo "
                         "(default: --backend's choice)")
    ps.add_argument("--meshcat", action="store_true",
                    help="serve the live scene on localhost while simulating (real time); "
                         "the run starts when a browser connects (it waits up to 10 min; "
                         "see --no-wait)")
    ps.add_argument("--no-wait", action="store_true",
                    help="with --meshcat: start the run at once instead of when a browser "
                         "connects")
    ps.add_argument("--html", default=None, metavar="FILE",
                    help="save a self-contained meshcat recording that replays offline "
                         "(default: none)")
    ps.add_argument("--view", choices=("oblique", "top"), default="oblique",
                    help="the meshcat camera (--meshcat, --html): from the front above, or "
                         "straight down on a planar arm's plane")
    ps.add_argument("--no-log", action="store_true",
                    help="keep no per-tick log (for runs longer than the log holds: "
                    "DIR/run.json keeps the final state)")
    ps.set_defaults(func=cmd_simulate)


def _parser_analyze(sub, fmt) -> None:
    """``vtc analyze``'s arguments."""
    pa = sub.add_parser("analyze", help="passivity/stability report: DIR/report.html, .json",
                        formatter_class=fmt)
    _add_scenario_args(pa)
    pa.add_argument("--out", default="out/analyze", metavar="DIR",
                    help="the report's folder (report.html, report.json, scenario.yaml as "
                         "analysed, loop.npz/loop.json the linear models, run.json)")
    pa.add_argument("--budget", type=float, default=600.0, metavar="S",
                    help="wall-clock seconds the analysis may take; past it, what is left "
                    "is reported as not verified")
    pa.add_argument("--quick", action="store_true",
                    help="a first look: skip the sampled robust grid, the hand-stiffness "
                    "intervals and the stiffness budget")
    pa.add_argument("--stiffness-budget", dest="stiffness_budget", action="store_true",
                    help="compute the stiffness budget (how far K_vc and B_vc scale, stable "
                    "and passive) also for more than 3 joints or with objects, where it is "
                    "not computed by default (each scale is a new equilibrium and model)")
    pa.set_defaults(func=cmd_analyze)


def _parser_compare(sub, fmt) -> None:
    """``vtc compare``'s arguments."""
    pc = sub.add_parser("compare", help="reports of vtc analyze side by side: what differs in "
                        "the inputs, every verdict, every number with the better one marked",
                        formatter_class=fmt)
    pc.add_argument("reports", nargs="+", metavar="REPORT_DIR",
                    help="two or more folders written by vtc analyze")
    pc.add_argument("--out", default="out/compare", metavar="DIR",
                    help="the folder of the comparison (compare.html, compare.json, run.json)")
    pc.set_defaults(func=cmd_compare)


def _parser_play(sub, fmt) -> None:
    """``vtc play``'s arguments."""
    pp = sub.add_parser("play", help="move the hand and tune the coupling live in meshcat, "
                        "in real time: DIR/log.csv, DIR/events.csv", formatter_class=fmt)
    _add_scenario_args(pp)
    pp.add_argument("--out", default="out/play", metavar="DIR",
                    help="the folder of what was played (log.csv, events.csv, scenario.yaml, "
                         "run.json)")
    pp.add_argument("--port", type=int, default=None,
                    help="meshcat's port on localhost (default: the first free from 7000)")
    pp.add_argument("--no-wait", action="store_true",
                    help="start the clock at once instead of when a browser connects")
    pp.set_defaults(func=cmd_play)


def _parser_serve(sub, fmt) -> None:
    """``vtc serve``'s arguments."""
    pv = sub.add_parser("serve", help="run the servo tick against a device over UDP (one "
                        "packet per tick each way; vtc_drake.realtime.device_io)", formatter_class=fmt)
    _add_scenario_args(pv)
    pv.add_argument("--listen", default="127.0.0.1:9000", metavar="HOST:PORT",
                    help="where the device's STATE packets arrive")
    pv.add_argument("--ticks", type=int, default=None,
                    help="stop after this many ticks (default: when packets stop)")
    pv.add_argument("--timeout", type=float, default=2.0, metavar="S",
                    help="stop after this long without a packet")
    pv.add_argument("--out", default="out/serve", metavar="DIR",
                    help="the folder of servo_log.csv and timing.json")
    pv.set_defaults(func=cmd_serve)


def _parser_device(sub, fmt) -> None:
    """``vtc device``'s arguments."""
    pdv = sub.add_parser("device", help="the stand-in device: the simulated Drake device "
                         "behind the UDP protocol, at 1 kHz in real time", formatter_class=fmt)
    _add_scenario_args(pdv)
    pdv.add_argument("--servo", default="127.0.0.1:9000", metavar="HOST:PORT",
                     help="where the servo listens")
    pdv.add_argument("--watchdog", type=float, default=0.005, metavar="S",
                     help="zero torque after this long without an answer")
    pdv.add_argument("--deadline", type=float, default=0.0008, metavar="S",
                     help="how long a tick waits for its answer before holding the last one")
    pdv.add_argument("--out", default="out/device", metavar="DIR",
                     help="the folder of device_log.csv and timing.json")
    pdv.set_defaults(func=cmd_device)


def _parser_sweep(sub, fmt) -> None:
    """``vtc sweep``'s arguments."""
    psw = sub.add_parser(
        "sweep", formatter_class=fmt,
        help="run a scenario over a grid of fields and/or random draws (Monte Carlo), on Dask: "
             "DIR/results.parquet (one row per case), DIR/index.html with maps and histograms",
        description="Each case is the scenario with some fields set (by their YAML paths, as "
        "--set takes them), simulated and/or analysed; its metrics are one row of "
        "DIR/results.parquet. Rerun the same command to resume an interrupted sweep.")
    _add_scenario_args(psw)
    psw.add_argument("--grid", action="append", default=[], metavar="PATH=VALUES",
                     help="a grid axis: start:stop:num (both ends included), "
                          "log:start:stop:num, or a YAML list [v1, v2, ...] (a tagged variant "
                          "too: 'coupling=[!VirtualCoupling {}, !TransparentCoupling {}]'); a "
                          "number on a per-joint list sets every joint (repeatable: the grid "
                          "is the product)")
    psw.add_argument("--random", action="append", default=[], metavar="PATH=DIST(ARGS)",
                     help="a random field: normal(mean, std), uniform(low, high), "
                          "lognormal(mu, sigma), loguniform(low, high); PATH*=... draws a "
                          "factor on the scenario's value; a per-joint list gets a draw per "
                          "joint (repeatable)")
    psw.add_argument("--samples", type=int, default=0, metavar="N",
                     help="random draws per grid point (with --random)")
    psw.add_argument("--seed", type=int, default=0,
                     help="the draws' seed (draw j comes from numpy's default_rng([seed, j]))")
    from vtc_drake.studies.sweep import METRIC_SETS, METRICS

    sets = ", ".join(f"{k} ({'+'.join(v)})" for k, v in METRIC_SETS.items())
    psw.add_argument("--metrics", default="simulation", metavar="NAMES",
                     help=f"comma-separated metrics or sets: sets {sets}; metrics "
                          f"{', '.join(METRICS)}")
    psw.add_argument("--out", default="out/sweep", metavar="DIR",
                     help="the sweep's folder (results.parquet, sweep.json, index.html, "
                          "figures/); the same folder resumes")
    psw.add_argument("--scheduler", default=None, metavar="ADDRESS",
                     help="a running Dask scheduler (tcp://host:8786) whose workers run the "
                          "cases (default: a LocalCluster on this machine)")
    psw.add_argument("--workers", type=int, default=None, metavar="N",
                     help="the LocalCluster's worker processes (default: the machine's cores)")
    psw.add_argument("--serial", action="store_true",
                     help="run every case in this process, without Dask")
    psw.add_argument("--batch-size", type=int, default=None, metavar="N",
                     help="cases per Dask task (default: about 8 tasks per worker, at most "
                          "16 cases)")
    psw.add_argument("--no-figures", action="store_true",
                     help="write the table and sweep.json only (no figures, no index.html)")
    psw.set_defaults(func=cmd_sweep)


def _parser_reproduce(sub, fmt) -> None:
    """``vtc reproduce``'s arguments."""
    pr = sub.add_parser("reproduce", help="run every experiment of the paper: DIR/index.html",
                        formatter_class=fmt)
    pr.add_argument("--out", default="out/reproduce", metavar="DIR",
                    help="the folder of index.html, claims.json, the figures, replays and "
                         "reports")
    pr.add_argument("--quick", action="store_true",
                    help="shortened runs (for tests and a first look)")
    pr.add_argument("--full", action="store_true",
                    help="add the studies beyond the default run: the nonlinear stability maps "
                         "against the linear boundary, of both couplings over the hand's "
                         "(K_h, B_h) and of VC over its gains (K_vc, B_vc): sweeps of 192 and "
                         "28 cases on a Dask LocalCluster (about 2.5 minutes on 2 cores)")
    pr.set_defaults(func=cmd_reproduce)

def main(argv=None) -> int:
    import os
    import signal

    from vtc_drake.errors import ConfigError
    from vtc_drake.files import OutputError

    parser = build_parser()
    args = parser.parse_args(argv)
    for name in ("out", "html"):
        if getattr(args, name, None) == "":
            print(f"vtc: error: --{name}='' is empty: give a path", file=sys.stderr)
            return EXIT_INPUT

    old_term = None
    try:
        old_term = signal.signal(signal.SIGTERM, lambda n, f: _raise_interrupt(n, f))
    except ValueError:  # not the main thread
        pass
    try:
        return args.func(args)
    except (ConfigError, OutputError) as e:
        print(f"vtc: error: {e}", file=sys.stderr)
        return EXIT_INPUT
    except KeyboardInterrupt:
        print("vtc: interrupted (Ctrl-C); nothing was written", file=sys.stderr)
        return EXIT_INTERRUPTED
    except OSError as e:
        where = f" {e.filename}" if e.filename else ""
        print(f"vtc: error: cannot write{where}: {e.strerror or e}; nothing was written",
              file=sys.stderr)
        return EXIT_WRITE
    except MemoryError:
        print("vtc: error: out of memory (shorten --duration, or use --no-log); nothing was "
              "written", file=sys.stderr)
        return EXIT_WRITE
    except Exception as e:  # a bug: one line, the traceback on request
        if os.environ.get("VTC_TRACEBACK"):
            raise
        print(f"vtc: internal error: {type(e).__name__}: {e} (a bug; VTC_TRACEBACK=1 shows "
              "where)", file=sys.stderr)
        return EXIT_BUG
    finally:
        if old_term is not None:
            signal.signal(signal.SIGTERM, old_term)
        # a meshcat scene can be held in a reference cycle (a scene and the systems drawing
        # it); collected here, on this thread, since Drake's Meshcat must be destroyed on the
        # thread that made it (a later collection on another thread, such as the device
        # bridge's, aborts the process)
        import gc

        gc.collect()


def _raise_interrupt(signum, frame):
    """SIGTERM as SIGINT: the guard's handler if a run is going (it stops at its next check),
    else a KeyboardInterrupt."""
    import signal

    handler = signal.getsignal(signal.SIGINT)
    if callable(handler):
        handler(signum, frame)
    else:
        raise KeyboardInterrupt


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
