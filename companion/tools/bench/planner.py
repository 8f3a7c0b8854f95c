"""``hippo bench planner``: generation + thrust + body-rate + wall (+ obstacle) checks per second.

Both implementations on the same candidates, side by side: the fused compiled kernels
(:mod:`companion.planning.fused`, what the planner runs) and the numpy reference.
``candidates_per_second`` is the fused path running generation and every check (thrust, body
rate, the 6 walls) on every candidate of the batch; ``numpy_candidates_per_second`` the same
with the reference; ``numpy_cascade_candidates_per_second`` the reference checking walls only
for candidates the input check did not reject (same verdicts). ``obstacle_ns`` and
``numpy_obstacle_ns`` are per obstacle and candidate, on the same batch. The verdicts of the
two paths are compared and must be identical (``identical_verdicts``). ``--rate-check`` picks
how the body rate is checked in these figures (default: the configuration's, the bound).

The body-rate check itself: ``input_feasible_bound`` / ``input_feasible_exact`` count the
candidates of a separate batch of ``--admission-n`` (100,000) that the thrust and body-rate
check proves feasible with the bound ‖Ḟ‖ ≤ ω‖F‖ and with the exact roll-free rate, at ω_max and
(``_fresh``) at the planner's ``rate_headroom`` share of it, the limit fresh candidates are
checked against; ``exact_rate_gain_percent`` is how many more the exact check admits.
``candidates_per_second_<rate_check>`` time the fused pipeline above with each way of checking
the rate.

The batch is a realistic candidate distribution (:func:`realistic_candidates`): hippo3 in the
2 × 4 × 1.5 m tank, moving at up to 1 m/s with a thrust consistent with its start
acceleration, end states that put the nose through a ring (tip on a small disc in the ring,
approach within 20° of the ring normal at 0.2–1 m/s, af = 0 so the thrust at the ring points
along the approach), horizons 0.5–5 s.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import time
from typing import Any

import numpy as np
from threadpoolctl import threadpool_info, threadpool_limits

from companion.model.environment import CylinderObstacle, Environment, SphereObstacle, Tank
from companion.model.vehicle import HIPPO3, VehicleParams
from companion.planning import fused
from companion.planning.collision import check_obstacles, check_walls, wall_planes
from companion.planning.feasibility import (
    RATE_CHECKS,
    FeasibilityLimits,
    check_inputs,
    combine,
    count_by_reason,
    is_feasible,
    is_indeterminable,
    is_infeasible,
)
from companion.planning.planner import PlannerParams
from companion.planning.primitive import FloatArray, generate
from companion.tools.bench.timing import best_time, machine_info


def _cone(rng: np.random.Generator, axis: FloatArray, half_angle: float) -> FloatArray:
    """Unit vectors uniform in cones of ``half_angle`` [rad] about ``axis``: (N, 3)."""
    n = axis.shape[0]
    c = axis / np.linalg.norm(axis, axis=1, keepdims=True)
    helper = np.where(np.abs(c[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    u = np.cross(c, helper)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    w = np.cross(c, u)
    cos_a = np.asarray(rng.uniform(np.cos(half_angle), 1.0, size=n))[:, None]
    phi = np.asarray(rng.uniform(0.0, 2.0 * np.pi, size=n))[:, None]
    sin_a = np.sqrt(1.0 - cos_a**2)
    return cos_a * c + sin_a * (np.cos(phi) * u + np.sin(phi) * w)


def realistic_candidates(
    rng: np.random.Generator,
    n: int,
    limits: FeasibilityLimits,
    tank: Tank | None = None,
) -> dict[str, FloatArray]:
    """Keyword arguments for :func:`companion.planning.primitive.generate`: n realistic candidates.

    Start: CoG uniform in the tank shrunk by the wall distance + 5 cm, velocity of 0–1 m/s in
    a random direction, thrust 1–10 N within 30° of the velocity (a0 = (F0 − d v0)/m̃). Goal:
    a ring centre 0.5 m inside the tank (0.5 m below the surface and above the floor), ring
    normal within ±30° of horizontal; tip on a 5 cm disc, approach within 20° of the normal
    at 0.2–1 m/s, af = 0, pf = tip − L_tip·x_B. Horizon 0.5–5 s. NED, SI units.
    """
    tank = tank or Tank()
    lo = np.asarray(tank.lower)
    hi = np.asarray(tank.upper)
    m, d = limits.mass, limits.damping
    inset = limits.wall_distance + 0.05
    p0 = rng.uniform(lo + inset, hi - inset, size=(n, 3))
    v0 = rng.uniform(0.0, 1.0, size=(n, 1)) * _cone(rng, rng.normal(size=(n, 3)), np.pi)
    heading = np.where(np.linalg.norm(v0, axis=1, keepdims=True) > 1e-6, v0, [[1.0, 0.0, 0.0]])
    F0 = rng.uniform(1.0, 10.0, size=(n, 1)) * _cone(rng, heading, np.radians(30.0))
    a0 = (F0 - d * v0) / m
    ring = rng.uniform(lo + 0.5, hi - 0.5, size=(n, 3))
    elevation = rng.uniform(-np.pi / 6, np.pi / 6, size=n)
    azimuth = rng.uniform(0.0, 2.0 * np.pi, size=n)
    normal = np.stack(
        [
            np.cos(elevation) * np.cos(azimuth),
            np.cos(elevation) * np.sin(azimuth),
            np.sin(elevation),
        ],
        axis=1,
    )
    x_end = _cone(rng, normal, np.radians(20.0))
    disc = _cone(rng, normal, np.pi / 2)  # directions ⟂ normal (half angle 90°: on the rim)
    disc -= np.sum(disc * normal, axis=1, keepdims=True) * normal
    disc *= rng.uniform(0.0, 0.05, size=(n, 1)) / np.maximum(
        np.linalg.norm(disc, axis=1, keepdims=True), 1e-12
    )
    tip = ring + disc
    return {
        "p0": p0,
        "v0": v0,
        "a0": a0,
        "pf": tip - limits.tip_length * x_end,
        "vf": rng.uniform(0.2, 1.0, size=(n, 1)) * x_end,
        "af": np.zeros((n, 3)),
        "T": rng.uniform(0.5, 5.0, size=n),
    }


def benchmark_obstacles(rng: np.random.Generator, count: int) -> Environment:
    """``count`` moving obstacles in the default tank, alternating spheres and cylinders."""
    spheres = []
    cylinders = []
    for i in range(count):
        velocity = tuple(float(x) for x in rng.uniform(-0.2, 0.2, size=3))
        if i % 2 == 0:
            c = rng.uniform([0.4, 0.4, 0.4], [1.6, 3.6, 1.1])
            spheres.append(
                SphereObstacle(
                    center=(float(c[0]), float(c[1]), float(c[2])),
                    radius=0.1,
                    velocity=(velocity[0], velocity[1], velocity[2]),
                )
            )
        else:
            c = rng.uniform([0.4, 0.4], [1.6, 3.6])
            cylinders.append(
                CylinderObstacle(
                    center=(float(c[0]), float(c[1])),
                    radius=0.05,
                    z_range=(0.5, 1.5),
                    velocity=(velocity[0], velocity[1], 0.0),
                )
            )
    return Environment(spheres=tuple(spheres), cylinders=tuple(cylinders))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--n", type=int, default=10_000, help="batch size (default 10000)")
    parser.add_argument(
        "--obstacles", type=int, default=2, help="moving obstacles for obstacle_ns (default 2)"
    )
    parser.add_argument("--repeats", type=int, default=20, help="timed repetitions")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument(
        "--rate-check",
        choices=RATE_CHECKS,
        default=None,
        help="how the body rate is checked in the pipeline figures (default: the configuration's)",
    )
    parser.add_argument(
        "--admission-n",
        type=int,
        default=100_000,
        help="candidates on which the bound and the exact rate check are compared (100000)",
    )


def rate_admission(
    rng: np.random.Generator, n: int, limits: FeasibilityLimits, headroom: float
) -> dict[str, Any]:
    """Input-feasible candidates of ``n`` realistic ones with the bound and the exact rate
    check, at ``limits.omega_max`` and at ``headroom`` times it (numpy reference)."""
    prim = generate(**realistic_candidates(rng, n, limits))
    figures: dict[str, Any] = {"admission_batch": n}
    for suffix, omega in (("", limits.omega_max), ("_fresh", headroom * limits.omega_max)):
        feasible = {}
        for mode in ("bound", "exact"):
            lim = dataclasses.replace(limits, omega_max=omega, rate_check=mode)
            feasible[mode] = int(np.count_nonzero(is_feasible(check_inputs(prim, lim).outcome)))
            figures[f"input_feasible_{mode}{suffix}"] = feasible[mode]
        gain = 100.0 * (feasible["exact"] / feasible["bound"] - 1.0) if feasible["bound"] else None
        figures[f"exact_rate_gain{suffix}_percent"] = gain
        figures[f"omega{suffix}"] = omega
    return figures


def run(args: argparse.Namespace, vehicle: VehicleParams = HIPPO3) -> dict[str, Any]:
    """Time each stage on one realistic batch of ``args.n`` and the full pipeline."""
    n = args.n
    if n < 1:
        raise ValueError("--n must be >= 1")
    if args.obstacles < 0:
        raise ValueError("--obstacles must be >= 0")
    if args.repeats < 1:
        raise ValueError("--repeats must be >= 1")
    if args.admission_n < 1:
        raise ValueError("--admission-n must be >= 1")
    threadpool_limits(limits=1, user_api="blas")  # the figures are meant for one core
    blas_threads = max(
        (p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"), default=None
    )
    rng = np.random.default_rng(args.seed)
    limits = FeasibilityLimits.from_vehicle(vehicle)
    if args.rate_check is not None:
        limits = dataclasses.replace(limits, rate_check=args.rate_check)
    batch = realistic_candidates(rng, n, limits)
    env = benchmark_obstacles(rng, args.obstacles)
    normals, offsets = wall_planes(env, limits.wall_distance)
    primitive = generate(**batch)

    def pipeline() -> np.ndarray:
        prim = generate(**batch)
        inputs = check_inputs(prim, limits)
        walls = check_walls(prim, normals, offsets, limits.min_section_time)
        return combine(inputs.outcome, walls.outcome)

    def cascade() -> np.ndarray:
        # what a planner does: walls only for candidates that survive the input check
        prim = generate(**batch)
        codes = check_inputs(prim, limits).outcome
        alive = np.flatnonzero(~is_infeasible(codes))
        walls = check_walls(prim.take(alive), normals, offsets, limits.min_section_time)
        codes[alive] = np.maximum(codes[alive], walls.outcome)
        return codes

    # the fused path: generation into buffers kept between calls, then every check
    n_rows = {k: np.ascontiguousarray(v, dtype=np.float64) for k, v in batch.items()}
    alpha, beta, gamma = (np.empty((n, 3)) for _ in range(3))
    cost = np.empty(n)
    order = np.arange(n, dtype=np.int64)
    codes_f = np.zeros(n, dtype=np.int8)
    witness_f = np.full(n, np.nan)
    clearance_f = np.full(n, np.inf)
    planes = fused.plane_arrays(normals, offsets)
    lim = fused.limit_vector(limits)
    compile_s = fused.warm_up()

    def fused_generate() -> None:
        fused.generate_into(
            n_rows["p0"],
            n_rows["v0"],
            n_rows["a0"],
            n_rows["pf"],
            n_rows["vf"],
            n_rows["af"],
            n_rows["T"],
            alpha,
            beta,
            gamma,
            cost,
        )

    def fused_pipeline(obstacles: tuple[np.ndarray, ...], lim: FloatArray = lim) -> np.ndarray:
        fused_generate()
        fused.check_into(
            order,
            0,
            n,
            n_rows["p0"],
            n_rows["v0"],
            n_rows["a0"],
            alpha,
            beta,
            gamma,
            n_rows["T"],
            lim,
            *planes,
            *obstacles,
            np.zeros(1),
            True,
            codes_f,
            witness_f,
            clearance_f,
            scratch[len(obstacles[2])],
        )
        return codes_f.copy()

    none = fused.obstacle_arrays((), ())
    some = fused.obstacle_arrays(env.spheres, env.cylinders)
    scratch = {0: fused.make_scratch(0), len(some[2]): fused.make_scratch(len(some[2]))}
    t_fused = best_time(lambda: fused_pipeline(none), args.repeats)
    t_fused_generate = best_time(fused_generate, args.repeats)
    fused_codes = fused_pipeline(none)
    per_rate_check = {}
    for mode in RATE_CHECKS:  # the same pipeline with each way of checking the rate
        mode_lim = fused.limit_vector(dataclasses.replace(limits, rate_check=mode))
        t_mode = best_time(functools.partial(fused_pipeline, none, mode_lim), args.repeats)
        per_rate_check[f"candidates_per_second_{mode}"] = n / t_mode

    t_generate = best_time(lambda: generate(**batch), args.repeats)
    t_inputs = best_time(lambda: check_inputs(primitive, limits), args.repeats)
    t_walls = best_time(
        lambda: check_walls(primitive, normals, offsets, limits.min_section_time), args.repeats
    )
    t_pipeline = best_time(pipeline, args.repeats)
    t_cascade = best_time(cascade, args.repeats)
    codes = pipeline()
    if not np.array_equal(is_feasible(codes), is_feasible(cascade())):
        raise RuntimeError("cascade and full pipeline disagree")  # pragma: no cover
    identical = bool(np.array_equal(codes, fused_codes))
    figures: dict[str, Any] = {
        "benchmark": "planner",
        "batch": n,
        "candidates_per_second": n / t_fused,
        "pipeline_ns": t_fused / n * 1e9,
        "generate_ns": t_fused_generate / n * 1e9,
        "numpy_candidates_per_second": n / t_pipeline,
        "numpy_pipeline_ns": t_pipeline / n * 1e9,
        "numpy_cascade_candidates_per_second": n / t_cascade,
        "numpy_generate_ns": t_generate / n * 1e9,
        "numpy_input_ns": t_inputs / n * 1e9,
        "numpy_walls_ns": t_walls / n * 1e9,
        "speedup": t_pipeline / t_fused,
        "identical_verdicts": identical,
        "compile_or_load_s": compile_s,
        "obstacles": args.obstacles,
        "rate_check": limits.rate_check,
        **per_rate_check,
    }
    if args.obstacles:
        t0 = time.perf_counter()
        obstacles = check_obstacles(primitive, env.spheres, env.cylinders, limits)
        t_obstacles = min(
            time.perf_counter() - t0,
            best_time(
                lambda: check_obstacles(primitive, env.spheres, env.cylinders, limits),
                max(1, args.repeats // 4),
            ),
        )
        figures["numpy_obstacle_ns"] = t_obstacles / (n * args.obstacles) * 1e9
        codes = combine(codes, obstacles.outcome)
        t_all = best_time(lambda: fused_pipeline(some), max(1, args.repeats // 4))
        figures["obstacle_ns"] = max(t_all - t_fused, 0.0) / (n * args.obstacles) * 1e9
        figures["identical_verdicts"] = identical and bool(
            np.array_equal(codes, fused_pipeline(some))
        )
    else:
        figures["obstacle_ns"] = None
        figures["numpy_obstacle_ns"] = None
    figures["indeterminable_fraction"] = float(np.mean(is_indeterminable(codes)))
    figures["feasible_fraction"] = float(np.mean(codes == 0))
    figures["counts"] = count_by_reason(codes)
    figures.update(
        rate_admission(
            np.random.default_rng(args.seed + 1),
            args.admission_n,
            limits,
            PlannerParams().rate_headroom,
        )
    )
    figures["blas_threads"] = blas_threads
    figures.update(machine_info())
    return figures
