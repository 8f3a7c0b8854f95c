"""The ``hippo`` command line: one subcommand per job of the stack."""

from __future__ import annotations

import argparse
import importlib
import json
import sys
from collections.abc import Sequence
from typing import Any

from companion import __version__

# benchmark name -> (module implementing add_arguments(parser) and run(args) -> dict, help).
# Modules are imported only when their benchmark runs: the ``sitl`` ones are the simulator's,
# and ``companion`` never imports ``sitl`` otherwise.
BENCHMARKS = {
    "primitive": ("companion.tools.bench.primitive", "min-jerk primitive generation throughput"),
    "planner": ("companion.tools.bench.planner", "generation + thrust/rate/wall/obstacle checks"),
    "estimator": (
        "companion.tools.bench.ring_estimator",
        "ring Kalman filter and datagram parsing",
    ),
    "sitl": ("sitl.bench", "simulation speed and attitude step responses"),
    "stand-in": ("sitl.bench_stand_in", "stand-in loop speed, MAVLink round trips, CPU"),
    "flood": (
        "companion.tools.bench.detection_flood",
        "ring catching while another process floods the detection port",
    ),
}


def _print_figures(figures: dict[str, Any], as_json: bool) -> None:
    if as_json:
        print(json.dumps(figures, sort_keys=True))
        return
    width = max(len(k) for k in figures)
    for key, value in figures.items():
        text = f"{value:,.1f}" if isinstance(value, float) else str(value)
        print(f"{key:<{width}}  {text}")


def _run_benchmark(name: str, argv: list[str]) -> int:
    module_name, description = BENCHMARKS[name]
    module = importlib.import_module(module_name)
    parser = argparse.ArgumentParser(prog=f"hippo bench {name}", description=description)
    module.add_arguments(parser)
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args(argv)
    _print_figures(module.run(args), args.json)
    return 0


def _add_bench(sub: argparse._SubParsersAction) -> None:
    bench = sub.add_parser("bench", help="measure the speed of the numerical core and the stand-in")
    names = bench.add_subparsers(dest="benchmark", required=True, metavar="NAME")
    for name, (_, description) in BENCHMARKS.items():
        # the benchmark's own options are parsed by _run_benchmark (see main)
        p = names.add_parser(name, help=description, add_help=False)
        p.set_defaults(func=None, bench_name=name)


def _config_command(args: argparse.Namespace) -> int:
    from companion.runtime.config import load_config

    if args.action == "check" and args.file is None:
        raise ValueError("config check needs a FILE")
    config = load_config(args.file)
    if args.action == "show":
        print(config.to_toml(), end="")
    else:
        print(f"{args.file}: OK")
    return 0


def _add_config(sub: argparse._SubParsersAction) -> None:
    cfg = sub.add_parser("config", help="validate or print the companion configuration")
    cfg.add_argument(
        "action", choices=["check", "show"], help="check FILE, or show the effective config"
    )
    cfg.add_argument("file", nargs="?", default=None, help="TOML file (show: defaults if omitted)")
    cfg.set_defaults(func=_config_command)


def _add_params(sub: argparse._SubParsersAction) -> None:
    from companion.tools import params_tool

    p = sub.add_parser("params", help="apply or check a PX4 .params file through MAVSDK")
    params_tool.add_arguments(p)
    p.set_defaults(func=params_tool.run)


def _sitl_command(args: argparse.Namespace) -> int:
    from sitl.runner import run  # lazy: importing companion never imports sitl

    return run(args)


def _add_sitl(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sitl", help="run the SITL stand-in (simulated PX4 HippoCampus)")
    p.add_argument("--scenario", default="default", help="scenario NAME or TOML FILE")
    p.add_argument(
        "--mavlink",
        default="udpout://127.0.0.1:14540",
        help="udpout://HOST:PORT (default 127.0.0.1:14540) or udpin://HOST:PORT",
    )
    p.add_argument(
        "--detections", default=None, help="udp://HOST:PORT for ring detections (off if omitted)"
    )
    p.add_argument(
        "--speed", type=float, default=None, help="simulated seconds per wall second (1)"
    )
    p.add_argument(
        "--params", default=None, help="PX4 .params file (px4_params/hippocampus.params)"
    )
    p.add_argument("--config", default=None, help="TOML with [mavlink] and [camera] tables")
    p.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    p.add_argument("--quiet", action="store_true", help="no status lines")
    p.set_defaults(func=_sitl_command)


ANALYSES = {
    "body-rates": "attitude step responses under PX4 control (thesis 4.1)",
    "timing": "planner computation time per stage (thesis 4.2)",
    "open-loop": "one plan tracked without re-planning, model mismatch (thesis 4.3)",
    "closed-loop": "ring catching with re-planning every step (thesis 4.4)",
    "campaign": "ring catching over N randomized scenarios, in parallel with Dask",
    "run": "one recorded run (steps.jsonl of hippo run/demo) as table + figure",
}


def _run_analysis(name: str, argv: list[str]) -> int:
    from sitl.analysis import EXPERIMENTS  # lazy: analyses run the simulator

    module = importlib.import_module(EXPERIMENTS[name])
    parser = argparse.ArgumentParser(prog=f"hippo analyse {name}", description=ANALYSES[name])
    module.add_arguments(parser)
    parser.add_argument("--out", default=None, help="output directory (runs/analysis/NAME)")
    parser.add_argument("--quick", action="store_true", help="fewer cases (for a first look)")
    args = parser.parse_args(argv)
    report = module.run(args)
    paths = report.write(args.out or f"runs/analysis/{name}")
    print(report.markdown())
    for path in paths:
        print(f"wrote {path}")
    return 0


def _add_analyse(sub: argparse._SubParsersAction) -> None:
    analyse = sub.add_parser("analyse", help="reproduce the thesis experiments as tables + plots")
    names = analyse.add_subparsers(dest="analysis", required=True, metavar="NAME")
    for name, description in ANALYSES.items():
        # the analysis' own options are parsed by _run_analysis (see main)
        p = names.add_parser(name, help=description, add_help=False)
        p.set_defaults(func=None, analysis_name=name)


def _add_run_and_demo(sub: argparse._SubParsersAction) -> None:
    from companion.tools import run_command

    p = sub.add_parser("run", help="run the ring-catching service (on the vehicle)")
    run_command.add_run_arguments(p)
    p.set_defaults(func=run_command.run)
    p = sub.add_parser("demo", help="SITL stand-in + companion: catch the ring on a laptop")
    run_command.add_demo_arguments(p)
    p.set_defaults(func=run_command.demo)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="hippo", description="Agile ring catching for the HippoCampus micro AUV"
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    _add_bench(sub)
    _add_config(sub)
    _add_params(sub)
    _add_sitl(sub)
    _add_run_and_demo(sub)
    _add_analyse(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    # options after ``bench NAME`` / ``analyse NAME`` belong to that benchmark or analysis,
    # whose module (and parser) is only imported when it runs; every other command must
    # consume all its arguments
    args, extra = parser.parse_known_args(argv)
    bench_name = getattr(args, "bench_name", None)
    analysis_name = getattr(args, "analysis_name", None)
    if extra and bench_name is None and analysis_name is None:
        parser.error(f"unrecognized arguments: {' '.join(extra)}")
    try:
        if bench_name is not None:
            return _run_benchmark(bench_name, extra)
        if analysis_name is not None:
            return _run_analysis(analysis_name, extra)
        result = args.func(args)
    except ValueError as exc:  # includes ConfigError: a clear message, no traceback
        print(f"hippo: error: {exc}", file=sys.stderr)
        return 2
    return int(result or 0)


if __name__ == "__main__":
    sys.exit(main())
