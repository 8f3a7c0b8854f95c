"""``hippo run`` (the on-board service) and ``hippo demo`` (SITL stand-in + service on a laptop).

``hippo run`` is what the systemd unit starts on the vehicle: the configuration file, with a
few command-line overrides, and SIGTERM/SIGINT as the stop signal (the vehicle is then made
safe before the process exits). Exit status: 0 ring caught, 3 mission aborted or stopped,
1 link failure, 2 bad configuration or arguments.

``hippo demo`` starts the SITL stand-in (``hippo sitl``) as a child process on free loopback
ports, runs the service against it through real MAVSDK and prints a summary. Everything it
starts is stopped again, also on Ctrl-C.
"""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import json
import logging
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

from companion.runtime.config import CompanionConfig, load_config

EXIT_CAUGHT = 0
EXIT_LINK = 1
EXIT_ABORTED = 3


def add_run_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``hippo run``."""
    parser.add_argument("--config", default=None, help="companion TOML file (defaults if omitted)")
    parser.add_argument("--connect", default=None, help="MAVSDK URL (overrides link.url)")
    parser.add_argument(
        "--detections", default=None, help="HOST:PORT to listen on (overrides [detections])"
    )
    parser.add_argument("--run-dir", default=None, help="log directory of this run")
    parser.add_argument("--no-arm", action="store_true", help="do not arm (an operator does)")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")
    _add_log_level(parser)


def _add_log_level(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--log-level",
        default="WARNING",
        choices=["DEBUG", "INFO", "WARNING", "ERROR"],
        help="console log level (the run log keeps everything regardless)",
    )


def _setup_logging(level: str) -> None:
    # One BLAS thread (numpy's and scipy's OpenBLAS, both loaded by the config import above):
    # the planner's products are small, and a threaded BLAS call on a busy 2-core computer can
    # stall a whole scheduler slice waiting for a descheduled worker: a missed control step.
    threadpool_limits(limits=1, user_api="blas")
    logging.basicConfig(
        level=getattr(logging, level),
        stream=sys.stderr,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )


def _host_port(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not port.isdigit():
        raise ValueError(f"--detections must be HOST:PORT, got {text!r}")
    return host or "127.0.0.1", int(port)


def configured(args: argparse.Namespace) -> CompanionConfig:
    """The configuration file with the command-line overrides applied (validated)."""
    config = load_config(args.config)
    if args.connect:
        config = dataclasses.replace(
            config, link=dataclasses.replace(config.link, url=args.connect)
        )
    if args.detections:
        host, port = _host_port(args.detections)
        config = dataclasses.replace(
            config, detections=dataclasses.replace(config.detections, host=host, port=port)
        )
    if args.no_arm:
        config = dataclasses.replace(config, service=dataclasses.replace(config.service, arm=False))
    return config


async def _serve(config: CompanionConfig, run_dir: str | None) -> Any:
    from companion.runtime.service import run_service

    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    try:
        return await run_service(config, stop=stop, run_directory=run_dir)
    finally:
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.remove_signal_handler(sig)


def _exit_status(summary: Any) -> int:
    if summary.phase == "CAUGHT":
        return EXIT_CAUGHT
    if summary.reason.startswith("link"):
        return EXIT_LINK
    return EXIT_ABORTED


def _report(summary: Any, as_json: bool, simulator: dict[str, int] | None = None) -> None:
    figures = summary.as_dict()
    if simulator is not None:
        figures["simulator"] = simulator
    if as_json:
        print(json.dumps(figures, sort_keys=True))
        return
    for key, value in figures.items():
        if isinstance(value, dict):  # counters (of the input paths: only the non-zero ones)
            shown = value if key == "simulator" else {k: v for k, v in value.items() if v}
            value = ", ".join(f"{k}={v}" for k, v in shown.items()) or "none"
        elif isinstance(value, float):
            value = f"{value:.3f}"
        print(f"{key:<22} {value}")


def run(args: argparse.Namespace) -> int:
    """Entry point of ``hippo run``."""
    _setup_logging(args.log_level)
    config = configured(args)
    summary = asyncio.run(_serve(config, args.run_dir))
    _report(summary, args.json)
    return _exit_status(summary)


# ---- demo -------------------------------------------------------------------------------------


def add_demo_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``hippo demo``."""
    parser.add_argument("--scenario", default="default", help="SITL scenario NAME or FILE")
    parser.add_argument("--config", default=None, help="companion TOML file (defaults if omitted)")
    parser.add_argument("--run-dir", default=None, help="log directory (default runs/demo-…)")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")
    _add_log_level(parser)


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that is free right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def demo(args: argparse.Namespace) -> int:
    """Entry point of ``hippo demo``: stand-in child process + the service, then a summary."""
    _setup_logging(args.log_level)
    mavlink_port, detection_port = free_udp_port(), free_udp_port()
    namespace = argparse.Namespace(
        config=args.config,
        connect=f"udpin://127.0.0.1:{mavlink_port}",
        detections=f"127.0.0.1:{detection_port}",
        no_arm=False,
    )
    # the demo is a simulator command: like ``hippo sitl`` it may import ``sitl`` (lazily) to
    # tell the companion what an operator would configure for that tank (obstacles, ring size)
    from sitl.lockstep import companion_config_for
    from sitl.scenario import load_scenario

    config = companion_config_for(load_scenario(args.scenario), configured(namespace))
    run_dir = Path(
        args.run_dir
        or Path(config.service.run_directory) / f"demo-{time.strftime('%Y%m%d-%H%M%S')}"
    )
    run_dir.mkdir(parents=True, exist_ok=True)
    duration = config.mission.timeout + 30.0
    command = [
        sys.executable,
        "-m",
        "companion",
        "sitl",
        "--scenario",
        args.scenario,
        "--mavlink",
        f"udpout://127.0.0.1:{mavlink_port}",
        "--detections",
        f"udp://127.0.0.1:{detection_port}",
        "--duration",
        str(duration),
    ]
    sitl_out = (run_dir / "sitl.log").open("w", encoding="utf-8")
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    stand_in = subprocess.Popen(command, stdout=sitl_out, stderr=subprocess.STDOUT, env=env)
    print(
        f"hippo demo: stand-in pid {stand_in.pid} (scenario {args.scenario!r}), logs in {run_dir}"
    )
    try:
        summary = asyncio.run(_serve(config, str(run_dir / "companion")))
        time.sleep(1.0)  # the vehicle coasts on: let the simulator see the pass (or the miss)
    finally:
        stand_in.send_signal(signal.SIGTERM)
        try:
            stand_in.wait(timeout=10)
        except subprocess.TimeoutExpired:
            stand_in.kill()
            stand_in.wait()
        sitl_out.close()
    truth = simulator_counts((run_dir / "sitl.log").read_text(encoding="utf-8"))
    _report(summary, args.json, simulator=truth)
    return _exit_status(summary)


_COUNTS = re.compile(r"caught=(\d+)/(\d+) hits=(\d+)")


def simulator_counts(sitl_output: str) -> dict[str, int] | None:
    """Catches, ring passes and contacts from the stand-in's last status line (ground truth)."""
    found = _COUNTS.findall(sitl_output)
    if not found:
        return None
    catches, passes, hits = (int(x) for x in found[-1])
    return {"catches": catches, "ring_passes": passes, "contacts": hits}
