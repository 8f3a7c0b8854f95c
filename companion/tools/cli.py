"""The ``hippo`` command line: one subcommand per job of the stack.

Every command takes the same verbosity flags (``-v`` more, ``-q`` less; logs go to stderr),
prints what it produced on stdout (``--json``: exactly one JSON document) and ends with the
exit status its ``--help`` lists. Failures the user can fix are one line on stderr:
``hippo: error: ...``.
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
import textwrap
from collections.abc import Sequence
from typing import Any

from companion import __version__

# benchmark name -> (module implementing add_arguments(parser) and run(args) -> dict, help).
# Modules are imported only when their benchmark runs: the ``sitl`` ones are the simulator's,
# and ``companion`` never imports ``sitl`` otherwise.
BENCHMARKS = {
    "primitive": ("companion.tools.bench.primitive", "min-jerk primitive generation throughput"),
    "planner": ("companion.tools.bench.planner", "generation + thrust/rate/wall/obstacle checks"),
    "replan": ("companion.tools.bench.replan", "plan time per step of the lock-step mission"),
    "estimator": (
        "companion.tools.bench.ring_estimator",
        "ring Kalman filter and datagram parsing",
    ),
    "sitl": ("sitl.bench.simulation", "simulation speed and attitude step responses"),
    "stand-in": ("sitl.bench.stand_in", "stand-in loop speed, MAVLink round trips, CPU"),
    "flood": (
        "companion.tools.bench.detection_flood",
        "ring catching while another process floods the detection port",
    ),
    "detect": (
        "sitl.bench.detect",
        "hippo detect's frames/s and latency on rendered 640x480 frames, one core",
    ),
}

ANALYSES = {
    "body-rates": "attitude step responses under PX4 control (thesis 4.1)",
    "timing": "planner computation time per stage (thesis 4.2)",
    "open-loop": "one plan tracked without re-planning, model mismatch (thesis 4.3)",
    "closed-loop": "ring catching with re-planning every step (thesis 4.4)",
    "campaign": "ring catching over N randomized scenarios, in parallel with Dask",
    "run": "one recorded run (steps.jsonl of hippo run/demo) as table + figure",
    "detection": "ring pose from rendered frames vs truth: accuracy, decode range, NEES",
}

# the packages of the laptop extras, and the extra that brings each
LAPTOP_PACKAGES = {
    "pymavlink": "sitl",
    "matplotlib": "analysis",
    "dask": "analysis",
    "distributed": "analysis",
    "cv2": "vision",
}

EXIT_OK_OR_BAD = """exit status:
  0  done
  2  bad arguments or input file"""

DEPLOY_FILES = {
    "unit": (
        "hippo-companion@.service",
        "the systemd template unit, one instance per mission (/etc/systemd/system/)",
    ),
    "config": ("companion.toml", "the vehicle's configuration (/etc/hippo/companion.toml)"),
    "markers": ("ring_markers.toml", "the ring's marker layout (hippo detect --markers)"),
    "camera": (
        "camera_sim_640x480.yaml",
        "the stand-in camera's calibration, an example for hippo detect --intrinsics",
    ),
}


class _Formatter(argparse.RawDescriptionHelpFormatter):
    """Keeps the epilog's layout and appends each option's default (when it has one)."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        text = action.help or ""
        default = action.default
        if (
            default not in (None, False, argparse.SUPPRESS)
            and not isinstance(default, bool)
            and action.option_strings
            and "default" not in text
            and action.nargs != 0
        ):
            text += " (default: %(default)s)"
        return text


def _common() -> argparse.ArgumentParser:
    """The options every command takes: -v / -q."""
    common = argparse.ArgumentParser(add_help=False)
    group = common.add_argument_group("output")
    group.add_argument("-v", "--verbose", action="count", default=0, help="more log output (DEBUG)")
    group.add_argument(
        "-q", "--quiet", action="count", default=0, help="less output (no status lines)"
    )
    # the unit file of earlier releases passes --log-level; kept working, not advertised
    group.add_argument("--log-level", default=None, help=argparse.SUPPRESS)
    return common


def _verbosity(args: argparse.Namespace) -> int:
    level = {"DEBUG": 1, "INFO": 0, "WARNING": -1, "ERROR": -2}.get(
        str(getattr(args, "log_level", None)).upper(), 0
    )
    return int(getattr(args, "verbose", 0)) - int(getattr(args, "quiet", 0)) + level


def _sub(
    sub: argparse._SubParsersAction, name: str, summary: str, description: str, epilog: str
) -> argparse.ArgumentParser:
    paragraphs = description.split("\n  ")  # indented lines (examples) stay as they are
    wrapped = "\n  ".join([textwrap.fill(paragraphs[0], 88), *paragraphs[1:]])
    return sub.add_parser(
        name,
        help=summary,
        description=wrapped,
        epilog=epilog,
        formatter_class=_Formatter,
        parents=[_common()],
    )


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
    parser = argparse.ArgumentParser(
        prog=f"hippo bench {name}",
        description=description,
        epilog=EXIT_OK_OR_BAD,
        formatter_class=_Formatter,
        parents=[_common()],
    )
    module.add_arguments(parser)
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args(argv)
    args.verbosity = _verbosity(args)
    figures = module.run(args)
    render = getattr(module, "render_text", None)  # a table of its own, where it has one
    if render is not None and not args.json:
        print(render(figures))
    else:
        _print_figures(figures, args.json)
    return 0


def _add_bench(sub: argparse._SubParsersAction) -> None:
    bench = _sub(
        sub,
        "bench",
        "measure the speed of the numerical core and the stand-in",
        "Benchmarks (figures on stdout; --json: one object). `hippo bench NAME --help` lists "
        "the options of one.",
        EXIT_OK_OR_BAD,
    )
    names = bench.add_subparsers(dest="benchmark", required=True, metavar="NAME")
    for name, (_, description) in BENCHMARKS.items():
        # the benchmark's own options are parsed by _run_benchmark (see main)
        p = names.add_parser(name, help=description, add_help=False)
        p.set_defaults(func=None, bench_name=name)


def _config_command(args: argparse.Namespace) -> int:
    from companion.runtime.config import load_config

    config = load_config(args.file)
    if args.action == "show":
        print(config.to_toml(), end="")
    else:
        print(f"{args.file}: OK")
    return 0


def _add_config(sub: argparse._SubParsersAction) -> None:
    epilog = EXIT_OK_OR_BAD.replace("bad arguments or input file", "the configuration is invalid")
    cfg = _sub(
        sub,
        "config",
        "validate or print the companion configuration",
        "The companion's TOML configuration: every key optional, every error names its key.",
        epilog,
    )
    actions = cfg.add_subparsers(dest="action", required=True, metavar="ACTION")
    check = _sub(
        actions,
        "check",
        "validate FILE",
        "Validate a configuration file; prints 'FILE: OK'.",
        epilog,
    )
    check.add_argument("file", metavar="FILE", help="companion TOML file")
    show = _sub(
        actions,
        "show",
        "print the effective configuration",
        "Print every key with its effective value (FILE over the defaults) as TOML.",
        epilog,
    )
    show.add_argument("file", metavar="FILE", nargs="?", default=None, help="TOML file (defaults)")
    for p in (check, show):
        p.set_defaults(func=_config_command)


def _add_params(sub: argparse._SubParsersAction) -> None:
    from companion.tools import params_tool

    epilog = params_tool.EXIT_CODES
    params = _sub(
        sub,
        "params",
        "apply or check a PX4 .params file through MAVSDK",
        "PX4 parameters (QGroundControl .params file) on the vehicle, through MAVSDK.",
        epilog,
    )
    actions = params.add_subparsers(dest="action", required=True, metavar="ACTION")
    for name, summary in (
        ("apply", "set what differs from FILE, then verify"),
        ("check", "compare the vehicle with FILE"),
    ):
        p = _sub(actions, name, summary, f"{summary[0].upper()}{summary[1:]}.", epilog)
        params_tool.add_arguments(p)
        p.set_defaults(func=params_tool.run)


def _add_detect(sub: argparse._SubParsersAction) -> None:
    from companion.tools import detect_command

    p = _sub(
        sub,
        "detect",
        "ring pose from fiducial markers in camera frames (the vision extra)",
        "The camera side on the vehicle: frames from a camera device, a video file or a stream "
        "(OpenCV VideoCapture), the ring's pose from its AprilTag markers, sent as camera-frame "
        "detections with the capture stamp to the companion's detection port. E.g.\n"
        "  hippo detect --source /dev/video0 --intrinsics camera.yaml --latency 0.03\n"
        "  hippo detect --source tcp://127.0.0.1:5600 --intrinsics camera.yaml\n"
        "  hippo detect --calibrate board.mp4 --board 9x6 --square 0.025 --out camera.yaml",
        detect_command.EXIT_CODES,
    )
    detect_command.add_arguments(p)
    p.set_defaults(func=detect_command.run)


def _sitl_command(args: argparse.Namespace) -> int:
    from sitl.simulation.runner import run  # lazy: importing companion never imports sitl

    return run(args)


def _add_sitl(sub: argparse._SubParsersAction) -> None:
    from companion.runtime.detections import DetectionInputParams

    defaults = DetectionInputParams()
    p = _sub(
        sub,
        "sitl",
        "run the SITL stand-in (simulated PX4 HippoCampus)",
        "The stand-in alone: a simulated PX4 HippoCampus that real MAVSDK talks to, with a "
        "simulated camera sending ring detections to the companion's detection port. One "
        "status line a second; Ctrl-C or SIGTERM stops it. A mission leaves the vehicle past "
        "the ring: restart the stand-in for the next one.",
        "exit status:\n  0  stopped (signal or --duration)\n  1  the simulation failed\n"
        "  2  bad arguments, scenario or parameter file",
    )
    p.add_argument("--scenario", default="default", help="scenario NAME or TOML FILE")
    p.add_argument(
        "--mavlink",
        default="udpout://127.0.0.1:14540",
        help="udpout://HOST:PORT (to the companion) or udpin://HOST:PORT",
    )
    p.add_argument(
        "--detections",
        default=f"udp://{defaults.host}:{defaults.port}",
        help="udp://HOST:PORT for ring detections (the companion's [detections]), or 'off'",
    )
    p.add_argument(
        "--speed", type=float, default=None, help="simulated seconds per wall second (1)"
    )
    p.add_argument(
        "--params", default=None, help="PX4 .params file (the shipped hippocampus.params)"
    )
    p.add_argument("--config", default=None, help="TOML with [mavlink] and [camera] tables")
    p.add_argument(
        "--video",
        default=None,
        metavar="tcp://HOST:PORT",
        help="also render the camera's frames and serve them there as a YUV4MPEG2 stream "
        "(for hippo detect --source; the vision extra)",
    )
    p.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    p.set_defaults(func=_sitl_command)


def _run_analysis(name: str, argv: list[str]) -> int:
    from sitl.analysis import EXPERIMENTS  # lazy: analyses run the simulator

    module = importlib.import_module(EXPERIMENTS[name])
    parser = argparse.ArgumentParser(
        prog=f"hippo analyse {name}",
        description=ANALYSES[name],
        epilog=EXIT_OK_OR_BAD,
        formatter_class=_Formatter,
        parents=[_common()],
    )
    module.add_arguments(parser)
    parser.add_argument("--out", default=None, help="output directory (runs/analysis/NAME)")
    parser.add_argument("--quick", action="store_true", help="fewer cases (for a first look)")
    args = parser.parse_args(argv)
    args.verbosity = _verbosity(args)
    report = module.run(args)
    paths = report.write(args.out or f"runs/analysis/{name}")
    print(report.markdown())
    for path in paths:
        print(f"wrote {path}")
    return 0


def _add_analyse(sub: argparse._SubParsersAction) -> None:
    analyse = _sub(
        sub,
        "analyse",
        "reproduce the thesis experiments as tables + plots",
        "Thesis experiments in lock step with the simulator (no sockets): table.md, table.csv, "
        "summary.json and figure.png in runs/analysis/NAME/, one progress line per case on "
        "stderr. `hippo analyse NAME --help` lists the options of one.",
        EXIT_OK_OR_BAD,
    )
    names = analyse.add_subparsers(dest="analysis", required=True, metavar="NAME")
    for name, description in ANALYSES.items():
        # the analysis' own options are parsed by _run_analysis (see main)
        p = names.add_parser(name, help=description, add_help=False)
        p.set_defaults(func=None, analysis_name=name)


def _add_run_and_demo(sub: argparse._SubParsersAction) -> None:
    from companion.tools import run_command

    p = _sub(
        sub,
        "run",
        "run the ring-catching service (on the vehicle)",
        "The on-board service: detections in, MAVSDK offboard out, one mission per start. "
        "SIGTERM/SIGINT end it safely (neutral setpoint, offboard stopped, disarmed).",
        run_command.RUN_EXIT_CODES,
    )
    run_command.add_run_arguments(p)
    p.set_defaults(func=run_command.run)
    p = _sub(
        sub,
        "demo",
        "SITL stand-in + companion: catch the ring on a laptop",
        "Starts the stand-in (hippo sitl) on free loopback ports, runs the service against it "
        "through real MAVSDK and prints a summary with the simulator's ground truth.",
        run_command.RUN_EXIT_CODES,
    )
    run_command.add_demo_arguments(p)
    p.set_defaults(func=run_command.demo)


def _deploy_command(args: argparse.Namespace) -> int:
    from importlib.resources import files

    name, _ = DEPLOY_FILES[args.file]
    print((files("companion") / "deploy" / name).read_text(encoding="utf-8"), end="")
    return 0


def _add_deploy(sub: argparse._SubParsersAction) -> None:
    p = _sub(
        sub,
        "deploy",
        "print a file the vehicle installs (systemd unit, configuration)",
        "The deployment files shipped in the package, e.g.\n"
        "  hippo deploy unit > /etc/systemd/system/hippo-companion@.service\n"
        "  hippo deploy config > /etc/hippo/companion.toml",
        "exit status:\n  0  printed",
    )
    p.add_argument(
        "file",
        choices=list(DEPLOY_FILES),
        help="; ".join(f"{k}: {v[1]}" for k, v in DEPLOY_FILES.items()),
    )
    p.set_defaults(func=_deploy_command)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="hippo",
        description="Agile ring catching for the HippoCampus micro AUV",
        epilog="`hippo COMMAND --help` describes a command, its defaults and its exit status.",
        formatter_class=_Formatter,
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    _add_run_and_demo(sub)
    _add_sitl(sub)
    _add_detect(sub)
    _add_config(sub)
    _add_params(sub)
    _add_deploy(sub)
    _add_bench(sub)
    _add_analyse(sub)
    return parser


def _error(message: str) -> None:
    print(f"hippo: error: {message}", file=sys.stderr)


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
    args.verbosity = _verbosity(args)
    try:
        if bench_name is not None:
            return _run_benchmark(bench_name, extra)
        if analysis_name is not None:
            return _run_analysis(analysis_name, extra)
        result = args.func(args)
    except ModuleNotFoundError as exc:  # a laptop command on the vehicle install
        top = (exc.name or "").split(".")[0]
        if top not in LAPTOP_PACKAGES:
            raise
        _error(f"this command needs {top}: pip install 'hippo-agile[{LAPTOP_PACKAGES[top]}]'")
        return 2
    except ValueError as exc:  # includes ConfigError: a clear message, no traceback
        _error(str(exc))
        return 2
    except OSError as exc:  # e.g. a socket that cannot be opened: one line, no traceback
        if args.verbosity > 0:
            raise
        _error(str(exc))
        return 1
    except KeyboardInterrupt:
        _error("interrupted")
        return 130
    return int(result or 0)


if __name__ == "__main__":
    sys.exit(main())
