"""``hippo bench estimator``: cost of fusing detections, predicting the ring and parsing datagrams.

Figures: microseconds per :meth:`RingEstimator.add` (in order, and out of order with the
replay it causes) and per :meth:`RingEstimator.predict` call for K horizons, for the
constant-velocity and circular models; microseconds per datagram for
:func:`~companion.estimation.detection_format.decode` of a valid and a garbage datagram; and the
rate at which a real :class:`~companion.runtime.detections.DetectionListener` on 127.0.0.1
counts a flood of garbage sent from a thread, with the worst event-loop lag seen
meanwhile (a 1 ms ticker).
"""

from __future__ import annotations

import argparse
import asyncio
import functools
import logging
import socket
import time
from typing import Any

import numpy as np

from companion.estimation.detection_format import RingDetection, decode, encode
from companion.estimation.ring_estimator import RingEstimator, RingEstimatorParams
from companion.runtime.detections import DetectionInputParams, DetectionListener
from companion.tools.bench.timing import best_time, machine_info


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--horizons", type=int, default=100, help="K for predict (default 100)")
    parser.add_argument("--detections", type=int, default=300, help="detections per add run")
    parser.add_argument("--flood", type=int, default=20_000, help="datagrams in the flood")
    parser.add_argument("--repeats", type=int, default=5, help="timed repetitions")
    parser.add_argument("--seed", type=int, default=1)


def _detections(n: int, rng: np.random.Generator) -> list[RingDetection]:
    t = 1000.0 + np.arange(n) / 15.0
    a = 0.6 * (t - 1000.0)
    pos = np.stack([1 + 0.5 * np.cos(a), 2 + 0.5 * np.sin(a), 0.7 + 0 * a], -1)
    pos += rng.normal(0.0, 0.02, pos.shape)
    nrm = np.stack([np.cos(a), np.sin(a), 0 * a], -1)
    return [
        RingDetection(stamp=float(s), position=p, normal=m, seq=i)
        for i, (s, p, m) in enumerate(zip(t, pos, nrm))
    ]


def _time_add(params: RingEstimatorParams, dets: list[RingDetection], order: list[int]) -> float:
    def run() -> None:
        est = RingEstimator(params)
        for i in order:
            est.add(dets[i])

    return best_time(run, 3, min_total=0.1) / len(dets)


async def _flood(n: int) -> dict[str, float]:
    """Blast ``n`` garbage datagrams from a thread; the listener's counting rate and loop lag."""
    params = DetectionInputParams(port=0, max_rate=1e9, burst=10**9)
    loop = asyncio.get_running_loop()
    lags: list[float] = []
    flooding = True

    async def ticker() -> None:
        while flooding:
            t = loop.time()
            await asyncio.sleep(0.001)
            lags.append(loop.time() - t - 0.001)

    async with DetectionListener(params) as listener:
        address = listener.address

        def blast() -> None:
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sender:
                for _ in range(n):
                    sender.sendto(b'{"v":1,"stamp":"x"}', address)

        task = asyncio.create_task(ticker())
        t0 = time.perf_counter()
        await asyncio.to_thread(blast)
        last_count, last_change = listener.received, time.perf_counter()
        while time.perf_counter() - last_change < 0.1:
            if listener.received != last_count:
                last_count, last_change = listener.received, time.perf_counter()
            await asyncio.sleep(0.005)
        flooding = False
        await task
    return {
        "listener_flood_sent": float(n),
        "listener_flood_counted": float(last_count),
        "listener_datagrams_per_second": last_count / max(last_change - t0, 1e-9),
        "listener_flood_max_loop_lag_ms": 1e3 * max(lags, default=0.0),
    }


def run(args: argparse.Namespace) -> dict[str, Any]:
    """Time the estimator and the datagram path; returns the figures."""
    if args.horizons < 1 or args.detections < 10 or args.flood < 1:
        raise ValueError("--horizons >= 1, --detections >= 10 and --flood >= 1 required")
    rng = np.random.default_rng(args.seed)
    dets = _detections(args.detections, rng)
    in_order = list(range(len(dets)))
    swapped = list(in_order)
    for i in range(1, len(swapped) - 1, 3):  # every third pair arrives swapped
        swapped[i], swapped[i + 1] = swapped[i + 1], swapped[i]
    figures: dict[str, Any] = {"benchmark": "estimator", "horizons": args.horizons}
    for name, params in (
        ("cv", RingEstimatorParams()),
        ("circular", RingEstimatorParams(motion_model="circular")),
    ):
        figures[f"{name}_add_us"] = _time_add(params, dets, in_order) * 1e6
        figures[f"{name}_add_out_of_order_us"] = _time_add(params, dets, swapped) * 1e6
        est = RingEstimator(params)
        for d in dets:
            est.add(d)
        times = dets[-1].stamp + np.linspace(0.1, 3.0, args.horizons)
        for label, query in (("predict_us", times), ("predict_1_us", times[:1])):
            seconds = best_time(functools.partial(est.predict, query), args.repeats)
            figures[f"{name}_{label}"] = seconds * 1e6
    valid = encode(dets[0])
    garbage = bytes(rng.integers(0, 256, 200, dtype=np.uint8))
    figures["decode_valid_us"] = best_time(lambda: decode(valid), args.repeats) * 1e6

    def bad() -> None:
        try:
            decode(garbage)
        except ValueError:
            pass

    figures["decode_garbage_us"] = best_time(bad, args.repeats) * 1e6
    # the flood is garbage: keep its warnings out of the figures
    logging.getLogger("companion.runtime.detections").setLevel(logging.ERROR)
    figures.update(asyncio.run(_flood(args.flood)))
    return {**figures, **machine_info()}
