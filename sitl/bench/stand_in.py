"""Speed of the SITL stand-in: physics cost, the fastest ``--speed`` it sustains, link latency.

Run ``hippo bench stand-in [--json] [--seconds S]`` (the CLI imports this module only when the
benchmark runs: ``companion`` itself never imports ``sitl``). Figures:

- ``sim_step_us``: one 4 ms control step of :class:`sitl.simulation.sim.Simulation` (4 physics steps
  of 1 ms with the attitude controller), armed; ``physics_max_speed`` = 4 ms / that.
- ``loop_max_speed``: vehicle seconds per wall second the whole stand-in loop (physics, telemetry
  at 50 Hz, socket service) reaches when asked for speed 100, disarmed, nobody connected.
- ``ack_rtt_median_ms`` / ``ack_rtt_p95_ms``: COMMAND_LONG → COMMAND_ACK over loopback UDP
  (pymavlink client in this process), armed in offboard at speed 1 with setpoints streaming.
- ``param_rtt_median_ms``: PARAM_REQUEST_READ → PARAM_VALUE, same conditions.
- ``cpu_percent_speed1``: process CPU (stand-in + the client) in that run, % of one core.
"""

from __future__ import annotations

import argparse
import math
import resource
import socket
import statistics
import time
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from companion.tools.bench.timing import machine_info
from sitl.simulation.runner import create_stand_in, make_setpoint
from sitl.simulation.scenario import load_scenario
from sitl.simulation.sim import Simulation


def _sim_step_us(n: int = 500) -> float:
    sim = Simulation(load_scenario("static"))
    q = np.array([math.cos(0.2), 0.0, math.sin(0.2), 0.0])
    setpoint = make_setpoint(q, np.array([0.3, 0.0, 0.0]), None)
    t0 = time.perf_counter()
    for _ in range(n):
        sim.step(setpoint, 0.004)
    return (time.perf_counter() - t0) / n * 1e6


def _loop_max_speed(seconds: float) -> float:
    stand_in = create_stand_in("static", "udpin://127.0.0.1:0", speed=100.0)
    with stand_in:
        time.sleep(0.2)
        wall0, sim0 = time.monotonic(), stand_in.vehicle.status().time
        time.sleep(seconds)
        status = stand_in.vehicle.status()
        return (status.time - sim0) / (time.monotonic() - wall0)


class _Client:
    def __init__(self, target: tuple[str, int]) -> None:
        self.target = target
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.5)
        self.mav = mavlink2.MAVLink(None, srcSystem=245, srcComponent=190)

    def send(self, msg: Any) -> None:
        self.sock.sendto(msg.pack(self.mav), self.target)

    def wait(self, kind: str) -> Any:
        deadline = time.monotonic() + 1.0
        while time.monotonic() < deadline:
            for msg in self.mav.parse_buffer(self.sock.recv(65535)) or []:
                if msg.get_type() == kind:
                    return msg
        raise TimeoutError(kind)


def _link_figures(seconds: float) -> dict[str, float]:
    stand_in = create_stand_in("static", "udpin://127.0.0.1:0")
    with stand_in:
        c = _Client(stand_in.vehicle.local_address)
        try:
            c.send(c.mav.heartbeat_encode(6, 8, 0, 0, 0))
            time.sleep(0.6)
            q = list(stand_in.vehicle.status().quaternion)
            c.send(c.mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
            c.wait("COMMAND_ACK")
            c.send(c.mav.set_attitude_target_encode(0, 1, 1, 7, q, 0, 0, 0, 0.0))
            c.send(c.mav.command_long_encode(1, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0))
            c.wait("COMMAND_ACK")
            acks: list[float] = []
            params: list[float] = []
            usage0 = resource.getrusage(resource.RUSAGE_SELF)
            wall0 = time.monotonic()
            while time.monotonic() - wall0 < seconds:
                c.send(c.mav.set_attitude_target_encode(0, 1, 1, 7, q, 0, 0, 0, 0.0))
                t = time.perf_counter()
                c.send(c.mav.command_long_encode(1, 1, 31000, 0, 0, 0, 0, 0, 0, 0, 0))
                c.wait("COMMAND_ACK")
                acks.append(time.perf_counter() - t)
                t = time.perf_counter()
                c.send(c.mav.param_request_read_encode(1, 1, b"UUV_ROLL_P", -1))
                c.wait("PARAM_VALUE")
                params.append(time.perf_counter() - t)
                time.sleep(0.02)
            usage1 = resource.getrusage(resource.RUSAGE_SELF)
            wall = time.monotonic() - wall0
            mode = stand_in.vehicle.status().mode
        finally:
            c.sock.close()
    if mode != "OFFBOARD":
        raise RuntimeError(f"benchmark left offboard ({mode})")
    cpu = (usage1.ru_utime + usage1.ru_stime) - (usage0.ru_utime + usage0.ru_stime)
    acks.sort()
    return {
        "ack_rtt_median_ms": statistics.median(acks) * 1e3,
        "ack_rtt_p95_ms": acks[int(0.95 * (len(acks) - 1))] * 1e3,
        "param_rtt_median_ms": statistics.median(params) * 1e3,
        "cpu_percent_speed1": cpu / wall * 100.0,
    }


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seconds", type=float, default=2.0, help="duration of each run [s]")


def run(args: argparse.Namespace) -> dict[str, Any]:
    """All figures (see the module docstring)."""
    seconds = args.seconds
    if not (math.isfinite(seconds) and seconds > 0):
        raise ValueError("--seconds must be > 0")
    step_us = _sim_step_us()
    figures: dict[str, Any] = {
        "benchmark": "stand-in",
        "sim_step_us": step_us,
        "physics_max_speed": 4000.0 / step_us,
    }
    figures["loop_max_speed"] = _loop_max_speed(seconds)
    figures.update(_link_figures(seconds))
    figures.update(machine_info())
    return figures
