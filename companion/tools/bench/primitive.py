"""``hippo bench primitive``: minimum-jerk generation throughput over a batch of candidates."""

from __future__ import annotations

import argparse
from typing import Any

import numpy as np

from companion.planning.primitive import generate
from companion.tools.bench.timing import best_time, machine_info


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--n", type=int, default=10_000, help="batch size (default 10000)")
    parser.add_argument("--repeats", type=int, default=50, help="timed repetitions")
    parser.add_argument("--seed", type=int, default=1)


def run(args: argparse.Namespace) -> dict[str, Any]:
    """Time :func:`generate` for a fully constrained and a partly free batch of ``args.n``."""
    n = args.n
    if n < 1:
        raise ValueError("--n must be >= 1")
    rng = np.random.default_rng(args.seed)
    p0, v0, a0 = rng.normal(size=(3, n, 3))
    pf, vf, af = rng.normal(size=(3, n, 3))
    T = rng.uniform(0.5, 5.0, size=n)
    t_fixed = best_time(lambda: generate(p0, v0, a0, pf, vf, af, T), args.repeats)
    af_free = np.full_like(af, np.nan)
    t_free = best_time(lambda: generate(p0, v0, a0, pf, vf, af_free, T), args.repeats)
    mixed = pf.copy()
    mixed[rng.random(size=mixed.shape) < 0.5] = np.nan
    t_mixed = best_time(lambda: generate(p0, v0, a0, mixed, vf, af, T), args.repeats)
    return {
        "benchmark": "primitive",
        "batch": n,
        "generate_ns": t_fixed / n * 1e9,
        "generate_free_accel_ns": t_free / n * 1e9,
        "generate_mixed_ns": t_mixed / n * 1e9,
        "candidates_per_second": n / t_fixed,
        **machine_info(),
    }
