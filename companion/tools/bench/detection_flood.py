"""``hippo bench flood``: ring catching while another local process floods the detection port.

What ``hippo demo`` does — the stand-in as a child process, the service in this process over
real MAVSDK on free loopback ports — once without and once with a third process sending
``--rate`` malformed datagrams per second (random bytes, broken JSON, well-formed JSON with
bad fields) to the companion's detection port from its own socket, bounded in count
(``--rate`` × the run's time limit) and stopped when the run ends. Loopback only.

Figures per run: caught (the simulator's ground truth), the share of the camera's good
detections the companion accepted (accepted over the span of camera sequence numbers seen),
control-loop overruns, planning time p95, the flood actually delivered (datagrams and
datagrams/s) with the listener's counters, and the CPU share of the detection receiver thread
(its CPU time over the run's wall time: what the flood costs the companion's process).
``python -m companion.tools.bench.detection_flood HOST PORT RATE COUNT`` is the flooding
process itself.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from companion.tools.bench.timing import machine_info


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--rate", type=float, default=10_000.0, help="flood datagrams/s")
    parser.add_argument("--scenario", default="default", help="SITL scenario NAME or FILE")
    parser.add_argument("--no-baseline", action="store_true", help="only the flooded run")
    parser.add_argument("--timeout", type=float, default=40.0, help="mission timeout [s]")


def _garbage(rng: random.Random) -> list[bytes]:
    """A pool of malformed datagrams, every kind the decoder rejects."""
    stamp = time.time()
    pool = [bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 200))) for _ in range(50)]
    pool += [b"{not json", b"[1, 2, 3]", b'{"v":1,"stamp":"x"}', b"\xff\xfe", b" " * 3000]
    pool += [
        json.dumps(
            {"v": 1, "stamp": stamp, "position": [1.0, 2.0, 0.7], "normal": [0.0, 2.0, 0.0]}
        ).encode(),
        json.dumps({"v": 2, "stamp": stamp, "position": [0, 0, 0], "normal": [1, 0, 0]}).encode(),
    ]
    return pool


def flood(host: str, port: int, rate: float, count: int) -> int:
    """Send ``count`` malformed datagrams at ``rate``/s to host:port (batches every 10 ms);
    returns how many went out (fewer if interrupted with SIGINT)."""
    pool = _garbage(random.Random(7))
    sent = 0
    per_batch = max(1, round(rate * 0.01))
    start = time.monotonic()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        try:
            while sent < count:
                for _ in range(min(per_batch, count - sent)):
                    try:
                        sock.sendto(pool[sent % len(pool)], (host, port))
                    except OSError:  # nobody listening yet (ICMP refused): keep going
                        pass
                    sent += 1
                delay = start + sent / rate - time.monotonic()
                if delay > 0:
                    time.sleep(delay)  # pacing of the flood
        except KeyboardInterrupt:  # stopped by the benchmark when the run ends
            pass
    return sent


def _one_run(args: argparse.Namespace, flooded: bool, directory: Path) -> dict[str, Any]:
    import asyncio
    import dataclasses

    from companion.runtime.config import CompanionConfig
    from companion.runtime.service import run_service
    from companion.tools.run_command import (
        beside_simulator,
        free_udp_port,
        simulator_counts,
        stop_child,
    )
    from sitl.simulation.lockstep import (
        companion_config_for,
    )  # laptop benchmark: the simulator, lazily
    from sitl.simulation.scenario import load_scenario

    mav_port, det_port = free_udp_port(), free_udp_port()
    base = CompanionConfig()
    config = companion_config_for(
        load_scenario(args.scenario),
        dataclasses.replace(
            base,
            link=dataclasses.replace(base.link, url=f"udpin://127.0.0.1:{mav_port}"),
            detections=dataclasses.replace(base.detections, port=det_port),
            mission=dataclasses.replace(base.mission, timeout=args.timeout),
            service=dataclasses.replace(base.service, lock_directory=str(directory)),
        ),
    )
    config = beside_simulator(config)
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    sitl_log = (directory / "sitl.log").open("w", encoding="utf-8")
    stand_in = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "companion",
            "sitl",
            "--scenario",
            args.scenario,
            "--mavlink",
            f"udpout://127.0.0.1:{mav_port}",
            "--detections",
            f"udp://127.0.0.1:{det_port}",
            "--duration",
            str(args.timeout + 30.0),
        ],
        stdout=sitl_log,
        stderr=subprocess.STDOUT,
        env=env,
    )
    flooder = None
    if flooded:
        count = int(args.rate * (args.timeout + 30.0))
        flooder = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "companion.tools.bench.detection_flood",
                "127.0.0.1",
                str(det_port),
                str(args.rate),
                str(count),
            ],
            stdout=subprocess.PIPE,
            text=True,
            env=env,
        )
    flood_sent = flood_seconds = 0.0
    try:
        started = time.monotonic()
        summary = asyncio.run(run_service(config, run_directory=directory / "companion"))
        elapsed = time.monotonic() - started
        time.sleep(1.0)  # the vehicle coasts on: let the simulator see the pass
    finally:
        if flooder is not None:
            flooder.send_signal(signal.SIGINT)
            out, _ = flooder.communicate(timeout=30)
            figures = json.loads(out.strip().splitlines()[-1]) if out.strip() else {}
            flood_sent = float(figures.get("sent", 0))
            flood_seconds = float(figures.get("seconds", 0.0))
        stop_child(stand_in)
        sitl_log.close()
    truth = simulator_counts((directory / "sitl.log").read_text(encoding="utf-8")) or {}
    counts = summary.detection_counts
    span = summary.detection_seq_span or 0
    times = np.asarray(summary.plan_times) if summary.plan_times else np.zeros(1)
    return {
        "phase": summary.phase,
        "reason": summary.reason,
        "caught": int(truth.get("catches", 0)),
        "contacts": int(truth.get("contacts", 0)),
        "good_detections": span,
        "accepted": counts.get("accepted", 0),
        "accepted_share": counts.get("accepted", 0) / span if span else 0.0,
        "overruns": summary.overruns,
        "steps": summary.steps,
        "plan_p95_ms": float(np.percentile(times, 95) * 1e3),
        "flood_sent": flood_sent,
        "flood_rate": flood_sent / flood_seconds if flood_seconds else 0.0,
        "flood_counted": sum(v for k, v in counts.items() if k != "accepted"),
        "rate_limited": counts.get("rate_limited", 0),
        "input_cpu_share": summary.detection_cpu_seconds / elapsed,
    }


def run(args: argparse.Namespace) -> dict[str, Any]:
    """Baseline and flooded runs; returns their figures side by side."""
    if not (args.rate > 0 and args.timeout > 0):
        raise ValueError("--rate and --timeout must be > 0")
    import logging

    logging.getLogger("companion.runtime.detections").setLevel(logging.ERROR)
    figures: dict[str, Any] = {"benchmark": "flood", "rate": args.rate}
    with tempfile.TemporaryDirectory(prefix="hippo-flood-") as tmp:
        runs = [("flood", True)] if args.no_baseline else [("baseline", False), ("flood", True)]
        for name, flooded in runs:
            directory = Path(tmp) / name
            directory.mkdir()
            for key, value in _one_run(args, flooded, directory).items():
                figures[f"{name}_{key}"] = value
    return {**figures, **machine_info()}


def _main(argv: list[str]) -> int:
    host, port, rate, count = argv[0], int(argv[1]), float(argv[2]), int(argv[3])
    start = time.monotonic()
    sent = flood(host, port, rate, count)
    print(json.dumps({"sent": sent, "seconds": time.monotonic() - start}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(_main(sys.argv[1:]))
