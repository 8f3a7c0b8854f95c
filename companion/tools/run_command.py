"""``hippo run`` (the on-board service) and ``hippo demo`` (SITL stand-in + service on a laptop).

``hippo run`` is what the systemd unit starts on the vehicle: the configuration file, with a
few command-line overrides, and SIGTERM/SIGINT as the stop signal (the vehicle is then made
safe before the process exits); systemd's notify protocol when ``$NOTIFY_SOCKET`` is set.
Exit status: 0 ring caught, 3 mission aborted, stopped or made safe by the watchdog, 1 link
failure or another instance already on the link (one line, nothing touched), 2 bad
configuration, arguments, a used run directory or a failed PX4 preflight (offending values
listed).

``hippo demo`` starts the SITL stand-in (``hippo sitl``) as a child process on free loopback
ports, runs the service against it through real MAVSDK and prints a summary. Everything it
starts is stopped again, also on Ctrl-C; if the stand-in dies, its own error is reported.

Both print one status line a second on stderr while the mission runs (``-q`` silences them)
and the summary on stdout: with units and the next step for a human, or exactly one JSON
document with ``--json``. Logs always go to stderr.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import dataclasses
import errno
import json
import logging
import math
import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from threadpoolctl import threadpool_limits

from companion.params import ConfigError
from companion.runtime.config import CompanionConfig, load_config

log = logging.getLogger("hippo.demo")

EXIT_CAUGHT = 0
EXIT_LINK = 1
EXIT_BAD_CONFIG = 2
EXIT_ABORTED = 3

RUN_EXIT_CODES = """exit status:
  0  ring caught
  1  link failure (no autopilot, link lost, a refused command; demo: the stand-in died),
     or another instance already runs on the same link
  2  bad configuration or arguments (also: run directory used or unusable, detection port
     unusable, PX4 preflight failed: the offending parameters are listed)
  3  mission aborted or stopped (signal, timeout, no feasible plan, watchdog)"""


def add_run_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``hippo run``."""
    parser.add_argument("--config", default=None, help="companion TOML file (defaults if omitted)")
    parser.add_argument(
        "--connect", default=None, help="MAVSDK URL (overrides link.url, udpin://127.0.0.1:14540)"
    )
    parser.add_argument(
        "--detections",
        default=None,
        metavar="HOST:PORT",
        help="where to listen for detections (overrides [detections], 127.0.0.1:5005)",
    )
    parser.add_argument(
        "--run-dir", default=None, help="log directory of this run (a new one under runs/)"
    )
    parser.add_argument("--no-arm", action="store_true", help="do not arm (an operator does)")
    parser.add_argument(
        "--skip-preflight",
        action="store_true",
        help="do not compare PX4's parameters with [preflight] param_file before arming",
    )
    parser.add_argument("--json", action="store_true", help="print the summary as one JSON object")


def _setup_logging(verbosity: int) -> None:
    """Console logging on stderr: INFO by default, -v DEBUG, -q WARNING, -qq ERROR."""
    level = {-1: logging.WARNING, 0: logging.INFO, 1: logging.DEBUG}.get(
        max(-2, min(1, verbosity)), logging.ERROR
    )
    logging.basicConfig(
        level=level,
        stream=sys.stderr,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    # One BLAS thread (numpy's and scipy's OpenBLAS, both loaded by the config import above):
    # the planner's products are small, and a threaded BLAS call on a busy 2-core computer can
    # stall a whole scheduler slice waiting for a descheduled worker: a missed control step.
    threadpool_limits(limits=1, user_api="blas")


def _host_port(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not port.isdigit():
        raise ConfigError(f"--detections must be HOST:PORT, got {text!r}")
    return host or "127.0.0.1", int(port)


def configured(args: argparse.Namespace) -> CompanionConfig:
    """The configuration file with the command-line overrides applied (validated)."""
    config = load_config(args.config)
    try:
        if args.connect:
            config = dataclasses.replace(
                config, link=dataclasses.replace(config.link, url=args.connect)
            )
        if args.detections:
            host, port = _host_port(args.detections)
            config = dataclasses.replace(
                config, detections=dataclasses.replace(config.detections, host=host, port=port)
            )
    except ConfigError as exc:
        raise ConfigError(f"command line: {exc}") from None
    if args.no_arm:
        config = dataclasses.replace(config, service=dataclasses.replace(config.service, arm=False))
    if getattr(args, "skip_preflight", False):
        config = dataclasses.replace(
            config, preflight=dataclasses.replace(config.preflight, enabled=False)
        )
    return config


def prepare_run_directory(requested: str | Path | None, parent: str | Path) -> Path:
    """The run's log directory, created now: ``requested``, or a new one under ``parent``.

    Raises ConfigError (one line) when it cannot be created, RunDirectoryError when the
    requested one already holds a run (a new run never appends to an old one).
    """
    from companion.runtime.service import new_run_directory
    from companion.runtime.step_log import RunDirectoryError

    target = Path(requested) if requested is not None else Path(parent)
    if requested is not None and target.is_dir() and any(target.iterdir()):
        raise RunDirectoryError(
            f"run directory {target} already holds a run (not empty); choose a new --run-dir"
        )
    try:
        if requested is None:
            return new_run_directory(parent)
        target.mkdir(parents=True, exist_ok=True)
        probe = target / ".hippo-write-test"
        probe.touch()
        probe.unlink()
        return target
    except OSError as exc:
        reason = exc.strerror or str(exc)
        raise ConfigError(f"cannot create the run directory under {target}: {reason}") from None


def check_detection_port(host: str, port: int) -> None:
    """Raise ConfigError if the detection input cannot bind ``host:port`` (e.g. in use)."""
    if port == 0:
        return
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_DGRAM) as sock:
        try:
            sock.bind((host, port))
        except OSError as exc:
            hint = ""
            if exc.errno == errno.EADDRINUSE:
                hint = " (another hippo run or demo? choose one with --detections HOST:PORT)"
            raise ConfigError(
                f"cannot listen for detections on {host}:{port}: {exc.strerror}{hint}"
            ) from None


def _last_record(path: Path) -> dict[str, Any] | None:
    """The last complete JSON line of ``path`` (read from its end), or None."""
    try:
        with path.open("rb") as fh:
            fh.seek(0, os.SEEK_END)
            size = fh.tell()
            fh.seek(max(0, size - 65536))
            lines = fh.read().splitlines()
    except OSError:
        return None
    for line in reversed(lines):
        try:
            record = json.loads(line)
        except ValueError:
            continue  # a line being written, or cut by the seek
        if isinstance(record, dict):
            return record
    return None


def status_line(record: dict[str, Any] | None, elapsed: float) -> str:
    """One status line of a running mission from its last logged control step."""
    if record is None:
        return f"hippo: {elapsed:5.1f} s  connecting / arming (no control step yet)"
    p = record.get("position") or [math.nan] * 3
    plan = record.get("plan") or {}
    duration = plan.get("calculation_duration")
    planning = f"  plan {duration * 1e3:4.1f} ms" if isinstance(duration, float) else ""
    return (
        f"hippo: {elapsed:5.1f} s  step {record.get('step', 0):5d}  "
        f"ring {record.get('track', '-'):<9}  setpoint {record.get('source', '-'):<13}  "
        f"pos ({p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f}) m{planning}"
    )


async def _status_lines(steps_file: Path, period: float = 1.0) -> None:
    """Print :func:`status_line` to stderr every ``period`` seconds until cancelled."""
    loop = asyncio.get_running_loop()
    start = loop.time()
    while True:
        await asyncio.sleep(period)
        print(status_line(_last_record(steps_file), loop.time() - start), file=sys.stderr)


async def _serve(
    config: CompanionConfig,
    run_dir: Path,
    *,
    status: bool,
    child: subprocess.Popen[bytes] | None = None,
) -> tuple[Any, int | None]:
    """Run the service in ``run_dir``; (summary, exit status of ``child`` if it died first).

    ``child`` (the demo's stand-in) is watched: if it exits while the service runs, the
    service is cancelled (it still makes the vehicle safe and closes its log) and the
    child's exit status is returned instead of waiting for the link to time out.
    """
    from companion.runtime.instance_lock import InstanceLocked
    from companion.runtime.sd_notify import SystemdNotifier
    from companion.runtime.service import run_service

    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    notifier = SystemdNotifier.from_environment()
    service = asyncio.ensure_future(
        run_service(config, stop=stop, run_directory=run_dir, notifier=notifier)
    )
    helpers = []
    if status:
        helpers.append(asyncio.ensure_future(_status_lines(run_dir / "steps.jsonl")))

    async def watch(proc: subprocess.Popen[bytes]) -> int:
        while proc.poll() is None:
            await asyncio.sleep(0.1)
        return int(proc.returncode)

    watcher = asyncio.ensure_future(watch(child)) if child is not None else None
    died: int | None = None
    try:
        waiting = {service} if watcher is None else {service, watcher}
        await asyncio.wait(waiting, return_when=asyncio.FIRST_COMPLETED)
        if watcher is not None and watcher.done() and not service.done():
            died = watcher.result()
            service.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            summary = await service
        return (summary if not service.cancelled() else None), died
    except InstanceLocked as exc:  # another instance holds the link: nothing was touched
        raise LinkTaken(str(exc)) from None
    finally:
        notifier.close()
        for task in [*helpers, *([watcher] if watcher is not None else [])]:
            task.cancel()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.remove_signal_handler(sig)


class LinkTaken(RuntimeError):
    """Another instance already runs on the link (the instance lock is held)."""


def _exit_status(summary: Any) -> int:
    if summary.phase == "CAUGHT":
        return EXIT_CAUGHT
    if summary.reason.startswith("preflight"):
        return EXIT_BAD_CONFIG
    if summary.reason.startswith("link"):
        return EXIT_LINK
    return EXIT_ABORTED


def _counts(counts: dict[str, int]) -> str:
    shown = {k: v for k, v in counts.items() if v}
    return ", ".join(f"{k} {v}" for k, v in shown.items()) or "none"


def format_summary(
    figures: dict[str, Any], config: CompanionConfig, simulator: dict[str, int] | None = None
) -> str:
    """The human summary of a run: what happened, with units, and what to do next."""
    period_ms = 1e3 / config.mission.rate
    lines = [("phase", figures["phase"] + (f" ({figures['reason']})" if figures["reason"] else ""))]
    catch = figures["catch_time"]
    lines.append(("time to catch", f"{catch:.2f} s after the first control step" if catch else "-"))
    lines.append(("control steps", f"{figures['steps']} at {config.mission.rate:g} Hz"))
    if figures["plan_time_median_ms"] is not None:
        lines.append(
            (
                "planning time",
                f"median {figures['plan_time_median_ms']:.1f} ms, max "
                f"{figures['plan_time_max_ms']:.1f} ms (control period {period_ms:.0f} ms)",
            )
        )
    lines.append(
        ("overruns", f"{figures['overruns']} (control steps started late, after a slow one)")
    )
    if figures.get("budget_exhausted"):
        lines.append(
            (
                "planning budget",
                f"{figures['budget_exhausted']} steps flew the best plan found within "
                f"{config.mission.planning_budget * 1e3:.0f} ms",
            )
        )
    lines.append(("detections", _counts(figures["detections"])))
    lines.append(("ring estimator", _counts(figures["estimator"])))
    if simulator is not None:
        lines.append(
            (
                "simulator (truth)",
                f"{simulator['catches']} caught of {simulator['ring_passes']} ring passes, "
                f"{simulator['contacts']} wall/obstacle contacts",
            )
        )
    lines.append(("run log", figures["run_directory"]))
    width = max(len(k) for k, _ in lines)
    text = "\n".join(f"{k:<{width}}  {v}" for k, v in lines)
    return f"{text}\nplot: hippo analyse run --log {figures['run_directory']}"


def _report(
    summary: Any, args: argparse.Namespace, config: CompanionConfig, simulator: Any = None
) -> None:
    figures = summary.as_dict()
    if simulator is not None:
        figures["simulator"] = simulator
    if args.json:
        print(json.dumps(figures, sort_keys=True))
    else:
        print(format_summary(figures, config, simulator))


def run(args: argparse.Namespace) -> int:
    """Entry point of ``hippo run``."""
    _setup_logging(args.verbosity)
    config = configured(args)
    check_detection_port(config.detections.host, config.detections.port)
    existed = args.run_dir is not None and Path(args.run_dir).exists()
    run_dir = prepare_run_directory(args.run_dir, config.service.run_directory)
    try:
        summary, _ = asyncio.run(_serve(config, run_dir, status=args.verbosity >= 0))
    except LinkTaken as exc:
        if not existed:  # another instance serves the link: leave no trace of this one
            with contextlib.suppress(OSError):
                run_dir.rmdir()
        print(f"hippo: {exc}", file=sys.stderr)
        return EXIT_LINK
    _report(summary, args, config)
    if summary.reason.startswith("preflight"):
        print(f"hippo: refusing to arm: {summary.reason}", file=sys.stderr)
    return _exit_status(summary)


# ---- demo -------------------------------------------------------------------------------------


def add_demo_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``hippo demo``."""
    parser.add_argument("--scenario", default="default", help="SITL scenario NAME or TOML FILE")
    parser.add_argument("--config", default=None, help="companion TOML file (defaults if omitted)")
    parser.add_argument(
        "--run-dir", default=None, help="log directory (a new runs/demo-<time>/ if omitted)"
    )
    parser.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    parser.add_argument(
        "--vision",
        action="store_true",
        help="the stand-in renders its camera's frames and hippo detect finds the ring in them "
        "(camera-frame detections; the vision extra) instead of simulated detections",
    )


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that is free right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def _last_line(path: Path) -> str:
    lines = [line for line in path.read_text(encoding="utf-8", errors="replace").splitlines()]
    lines = [line.strip() for line in lines if line.strip()]
    return lines[-1] if lines else "(no output)"


def stand_in_command(
    scenario: str,
    mavlink_port: int,
    detection_port: int,
    duration: float,
    video_port: int | None = None,
) -> list[str]:
    """The demo's child process: ``hippo sitl`` sending to the two loopback ports (with
    ``video_port``: its rendered frames there instead of simulated detections)."""
    detections = ["--detections", f"udp://127.0.0.1:{detection_port}"]
    if video_port is not None:
        detections = ["--detections", "off", "--video", f"tcp://127.0.0.1:{video_port}"]
    return [
        sys.executable,
        "-m",
        "companion",
        "sitl",
        "--scenario",
        scenario,
        "--mavlink",
        f"udpout://127.0.0.1:{mavlink_port}",
        *detections,
        "--duration",
        str(duration),
    ]


def detector_command(video_port: int, detection_port: int, intrinsics: Path) -> list[str]:
    """The demo's camera process with ``--vision``: ``hippo detect`` on the stand-in's video."""
    from sitl.sensors.camera import CameraParams

    return [
        sys.executable,
        "-m",
        "companion",
        "detect",
        "-q",
        "--json",
        "--source",
        f"tcp://127.0.0.1:{video_port}",
        "--intrinsics",
        str(intrinsics),
        "--send",
        f"udp://127.0.0.1:{detection_port}",
        "--latency",
        str(CameraParams().latency),
        "--open-timeout",
        "60",
    ]


def stop_child(child: subprocess.Popen[Any]) -> None:
    """End a child process: SIGTERM (its clean shutdown), SIGKILL after 10 s; reaped."""
    if child.poll() is None:
        child.send_signal(signal.SIGTERM)
    try:
        child.wait(timeout=10)
    except subprocess.TimeoutExpired:
        child.kill()
        child.wait()


def beside_simulator(config: CompanionConfig) -> CompanionConfig:
    """``config`` for a companion that shares its computer with the real-time stand-in: the
    planner's threads leave one CPU to the simulator (whose 1 kHz physics falls behind real
    time when the planner takes every core: a 2-core laptop plans on one thread)."""
    from companion.planning.planner import usable_cpus

    threads = max(1, min(config.planner.threads, usable_cpus() - 1))
    return dataclasses.replace(config, planner=dataclasses.replace(config.planner, threads=threads))


def demo(args: argparse.Namespace) -> int:
    """Entry point of ``hippo demo``: stand-in child process + the service, then a summary."""
    _setup_logging(args.verbosity)
    mavlink_port, detection_port = free_udp_port(), free_udp_port()
    namespace = argparse.Namespace(
        config=args.config,
        connect=f"udpin://127.0.0.1:{mavlink_port}",
        detections=f"127.0.0.1:{detection_port}",
        no_arm=False,
    )
    # the demo is a simulator command: like ``hippo sitl`` it may import ``sitl`` (lazily) to
    # tell the companion what an operator would configure for that tank (obstacles, ring size)
    from companion.runtime.service import build_mission
    from sitl.simulation.lockstep import companion_config_for
    from sitl.simulation.scenario import load_scenario

    scenario = load_scenario(args.scenario)
    config = beside_simulator(companion_config_for(scenario, configured(namespace)))
    run_dir = prepare_run_directory(
        args.run_dir
        or Path(config.service.run_directory) / f"demo-{time.strftime('%Y%m%d-%H%M%S')}",
        config.service.run_directory,
    )
    vision = bool(getattr(args, "vision", False))
    video_port = free_udp_port() if vision else None  # a TCP port: the same numbers are free
    if vision:  # the stand-in draws its marker textures before it answers: give it time
        link = dataclasses.replace(
            config.link, connect_timeout=max(config.link.connect_timeout, 60)
        )
        config = dataclasses.replace(config, link=link)
    command = stand_in_command(
        args.scenario,
        mavlink_port,
        detection_port,
        duration=config.mission.timeout + 30.0,
        video_port=video_port,
    )
    # compile (first run after an install: ~20 s) or load the planner's kernels before the
    # simulated world starts moving, so that the ring is where the scenario puts it when the
    # companion is ready, however long compiling took
    kernel_seconds = build_mission(config).planner.warm_up()
    log.info("planner kernels ready in %.1f s", kernel_seconds)
    sitl_log = run_dir / "sitl.log"
    sitl_out = sitl_log.open("w", encoding="utf-8")
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    stand_in = subprocess.Popen(command, stdout=sitl_out, stderr=subprocess.STDOUT, env=env)
    log.info("stand-in pid %d (scenario %r), logs in %s", stand_in.pid, args.scenario, run_dir)
    detector: subprocess.Popen[bytes] | None = None
    if video_port is not None:
        from companion.vision.camera_model import simulated_camera_file

        calibration = run_dir / "camera.yaml"
        calibration.write_text(simulated_camera_file().read_text(encoding="utf-8"))
        with (run_dir / "detect.json").open("w") as out, (run_dir / "detect.log").open("w") as err:
            detector = subprocess.Popen(
                detector_command(video_port, detection_port, calibration),
                stdout=out,
                stderr=err,
                env=env,
            )
        log.info("hippo detect pid %d on the stand-in's video", detector.pid)
    try:
        try:
            summary, died = asyncio.run(
                _serve(config, run_dir / "companion", status=args.verbosity >= 0, child=stand_in)
            )
        except LinkTaken as exc:
            print(f"hippo: {exc}", file=sys.stderr)
            return EXIT_LINK
        if died is None:
            time.sleep(1.0)  # the vehicle coasts on: let the simulator see the pass (or the miss)
    finally:
        if detector is not None:
            stop_child(detector)
        stop_child(stand_in)
        sitl_out.close()
    if died is not None:
        print(
            f"hippo: error: the stand-in (hippo sitl) exited with status {died} before the "
            f"mission ended: {_last_line(sitl_log)} (log: {sitl_log})",
            file=sys.stderr,
        )
        return EXIT_LINK
    truth = simulator_counts(sitl_log.read_text(encoding="utf-8"))
    _report(summary, args, config, simulator=truth)
    return _exit_status(summary)


_COUNTS = re.compile(r"caught=(\d+)/(\d+) hits=(\d+)")


def simulator_counts(sitl_output: str) -> dict[str, int] | None:
    """Catches, ring passes and contacts from the stand-in's last status line (ground truth)."""
    found = _COUNTS.findall(sitl_output)
    if not found:
        return None
    catches, passes, hits = (int(x) for x in found[-1])
    return {"catches": catches, "ring_passes": passes, "contacts": hits}
