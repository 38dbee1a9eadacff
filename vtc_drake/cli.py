"""The ``vtc`` command line (argument parsing only; the work is in the library)."""

from __future__ import annotations

import argparse
import dataclasses as dc
import sys
from pathlib import Path

__all__ = ["main"]


def _on_off(s: str) -> bool:
    v = s.strip().lower()
    if v in ("on", "true", "1", "yes"):
        return True
    if v in ("off", "false", "0", "no"):
        return False
    raise argparse.ArgumentTypeError(f"--antiwindup={s!r} must be 'on' or 'off'")


def _scenario_from_args(args):
    from vtc_drake.params import ConfigError, apply_overrides, coupling_kind, with_coupling
    from vtc_drake.scenarios import get_scenario

    s = get_scenario(args.scenario)
    if args.coupling is not None:
        s.coupling = with_coupling(s.coupling, coupling_kind(args.coupling, "--coupling"))
    if args.eta is not None:
        if s.coupling.kind != "transparent":
            raise ConfigError(f"--eta={args.eta!r}: inertia scaling is a parameter of the "
                              f"transparent coupling, this scenario's is {s.coupling.kind!r} "
                              "(add --coupling transparent)")
        s.coupling.eta = args.eta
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
    return s.validate()


def _add_scenario_args(p):
    p.add_argument("scenario", help="built-in name (contact-task, inertia-scaling, saturation) "
                   "or a YAML file")
    p.add_argument("--coupling", default=None, metavar="vc|transparent",
                   help="the standard virtual coupling or the transparent "
                        "(passive-decomposition) one")
    p.add_argument("--eta", type=float, default=None,
                   help="inertia scaling (transparent coupling)")
    p.add_argument("--set", action="append", default=[], metavar="PATH=VALUE",
                   help="override a scenario field, e.g. --set coupling.eta=0.8, "
                        "--set walls[0].position=0.7, --set 'coupling=!TransparentCoupling "
                        "{eta: 0.8}' (VALUE is YAML; repeatable)")
    p.add_argument("--antiwindup", type=_on_off, default=None, metavar="on|off",
                   help="feed the observer the applied (on) or commanded (off) torque")
    p.add_argument("--observer", choices=("discrete", "continuous"), default=None,
                   help="observer sampled at the servo period (default) or continuous-time")
    p.add_argument("--duration", type=float, default=None, metavar="S")


def cmd_simulate(args) -> int:
    from vtc_drake.params import save_scenario
    from vtc_drake.simulate import simulate

    s = _scenario_from_args(args)
    out = Path(args.out)
    scene = meshcat = None
    if args.meshcat or args.html:
        from vtc_drake.visualization import ArmScene, start_meshcat

        meshcat = start_meshcat()
        if args.meshcat:
            print(f"meshcat: {meshcat.web_url()}", flush=True)
        scene = ArmScene(
            meshcat,
            device_lengths=s.device.arm.draw_lengths(),
            proxy_lengths=s.proxy.arm.draw_lengths(),
            walls=[(w.joint, w.position, w.side) for w in s.walls],
        )
    r = simulate(s, scene=scene if args.meshcat else None,
                 realtime_rate=1.0 if args.meshcat else 0.0, backend=args.backend,
                 continuous=args.continuous, servo=args.servo)
    path = r.to_csv(out / "log.csv")
    save_scenario(s, out / "scenario.yaml")
    print(f"simulated {s.name} ({s.coupling.kind}, {s.duration:g} s, {s.num_ticks} ticks) "
          f"in {r.wall_time:.2f} s wall")
    print(f"wrote {path}")
    print(f"wrote {out / 'scenario.yaml'}")
    if args.html:
        from vtc_drake.visualization import record_result_html

        html = record_result_html(r, args.html, meshcat=meshcat, scene=scene)
        print(f"wrote {html}")
    if args.meshcat and sys.stdin.isatty():
        input("meshcat is still serving the last frame; press Enter to quit ")
    return 0


def cmd_analyze(args) -> int:
    from analysis.report import analyze

    s = _scenario_from_args(args)
    out = Path(args.out)
    result = analyze(s, out,
                     progress=lambda msg: print(f"analysing: {msg}", flush=True))
    for line in result.get("verdict_sentences", []):
        print(line)
    for key in ("report_html", "report_json"):
        if key in result:
            print(f"wrote {result[key]}")
    if "report_html" not in result:
        print(f"wrote {out / 'report.html'}")
        print(f"wrote {out / 'report.json'}")
    return 0


def cmd_reproduce(args) -> int:
    from vtc_drake.reproduce import reproduce

    index = reproduce(Path(args.out), quick=args.quick)
    print(f"wrote {index}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="vtc",
        description="Transparent virtual coupling for haptic rendering (Kim & Lee 2013) on Drake.",
    )
    sub = p.add_subparsers(dest="command", required=True)
    ps = sub.add_parser("simulate", help="simulate a scenario and write DIR/log.csv")
    _add_scenario_args(ps)
    ps.add_argument("--out", default="out/simulate", metavar="DIR")
    ps.add_argument("--backend", choices=("auto", "fast", "symbolic", "python"), default="auto",
                    help="fast (default): compiled continuous half + fused servo; python: the "
                    "reference LeafSystems")
    ps.add_argument("--continuous", choices=("reference", "compiled", "plant"), default=None,
                    help="how the continuous half is built (overrides --backend's)")
    ps.add_argument("--servo", choices=("modular", "fused"), default=None,
                    help="the discrete half as one system per element or one fused servo")
    ps.add_argument("--meshcat", action="store_true",
                    help="serve the live scene on localhost while simulating (real time)")
    ps.add_argument("--html", default=None, metavar="FILE",
                    help="save a self-contained meshcat recording that replays offline")
    ps.set_defaults(func=cmd_simulate)
    pa = sub.add_parser("analyze", help="passivity/stability report: DIR/report.html, .json")
    _add_scenario_args(pa)
    pa.add_argument("--out", default="out/analyze", metavar="DIR")
    pa.set_defaults(func=cmd_analyze)
    pr = sub.add_parser("reproduce", help="run every experiment of the paper: DIR/index.html")
    pr.add_argument("--out", default="out/reproduce", metavar="DIR")
    pr.add_argument("--quick", action="store_true",
                    help="shortened runs (for tests and a first look)")
    pr.set_defaults(func=cmd_reproduce)
    return p


def main(argv=None) -> int:
    from vtc_drake.params import ConfigError

    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except ConfigError as e:
        print(f"vtc: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
