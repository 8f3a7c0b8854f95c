"""The planner benchmark runs, prints the documented fields and measures real work."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest

from companion.model.vehicle import HIPPO3
from companion.planning.feasibility import FeasibilityLimits
from companion.planning.primitive import generate
from companion.tools.bench.planner import add_arguments, realistic_candidates, run
from companion.tools.bench.replan import SCENARIOS, render_text
from companion.tools.bench.timing import cpu_model
from companion.tools.cli import main


def _args(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    return parser.parse_args(list(argv))


def test_figures_have_the_documented_fields():
    figures = run(_args("--n", "300", "--repeats", "1", "--obstacles", "2"))
    for key in (
        "candidates_per_second",
        "numpy_candidates_per_second",
        "numpy_cascade_candidates_per_second",
        "generate_ns",
        "numpy_input_ns",
        "numpy_walls_ns",
        "obstacle_ns",
        "numpy_obstacle_ns",
        "indeterminable_fraction",
        "compile_or_load_s",
        "batch",
    ):
        assert key in figures, key
    assert figures["batch"] == 300
    assert figures["candidates_per_second"] > 0 and figures["numpy_obstacle_ns"] > 0
    # the compiled path and the reference agree on every candidate, obstacles included
    assert figures["identical_verdicts"] is True
    assert 0.0 <= figures["indeterminable_fraction"] < 0.05
    assert sum(figures["counts"].values()) == 300


def test_cli_json_output(capsys):
    assert (
        main(["bench", "planner", "--n", "200", "--repeats", "1", "--obstacles", "0", "--json"])
        == 0
    )
    figures = json.loads(capsys.readouterr().out)
    assert figures["benchmark"] == "planner" and figures["obstacle_ns"] is None


def test_bad_arguments_are_clear_errors(capsys):
    assert main(["bench", "planner", "--n", "0"]) == 2
    assert "--n must be >= 1" in capsys.readouterr().err
    with pytest.raises(ValueError, match="--obstacles"):
        run(_args("--obstacles", "-1"))


def test_realistic_candidates_start_inside_and_end_at_the_ring():
    lim = FeasibilityLimits.from_vehicle(HIPPO3)
    batch = realistic_candidates(np.random.default_rng(0), 500, lim)
    p0 = batch["p0"]
    assert np.all(p0 >= lim.wall_distance) and np.all(
        p0 <= np.array([2, 4, 1.5]) - lim.wall_distance
    )
    assert np.all((batch["T"] >= 0.5) & (batch["T"] <= 5.0))
    assert np.all(np.linalg.norm(batch["v0"], axis=1) <= 1.0)
    speed = np.linalg.norm(batch["vf"], axis=1)
    assert np.all((speed >= 0.2) & (speed <= 1.0))
    prim = generate(**batch)
    # the nose (CoG + L_tip along the end velocity, where F = d·vf) sits in the ring region
    tip = prim.end_state()[0] + lim.tip_length * batch["vf"] / speed[:, None]
    assert np.all((tip >= 0.45) & (tip <= np.array([2, 4, 1.5]) - 0.45))


def test_replan_benchmark_reports_plan_times_per_step_and_the_outcomes(capsys):
    argv = ["bench", "replan", "--scenarios", "static", "--max-time", "6", "--no-large"]
    assert main([*argv, "--repeat", "1", "--json"]) == 0
    figures = json.loads(capsys.readouterr().out)
    assert figures["benchmark"] == "replan" and figures["backend"] == "fused"
    assert figures["repeat"] == 1
    assert 0 < figures["plan_p50_ms"] <= figures["plan_p99_ms"] <= figures["plan_max_ms"]
    assert figures["planning_steps"] > 0
    # up to the default 5,760 (fewer horizons when the arrival is committed) + the committed goal
    assert 0 < figures["candidates_per_step"] <= 5760 + 1
    assert 0 < figures["evaluated_per_step"] <= figures["candidates_per_step"]
    assert set(figures["outcomes"]) == {"static"}
    assert "large" not in figures
    # the machine's speed before and after, to compare runs on a shared machine
    assert set(figures["reference_ms"]) == {"before", "after"}
    assert all(0 < v < 1e3 for v in figures["reference_ms"].values())
    text = render_text(figures)
    assert "machine reference (argsort of 51,840 doubles)" in text


def test_replan_benchmark_reports_the_two_segment_candidates_per_scenario(capsys):
    """The blocked scenario (a post on the straight line) needs two-segment candidates; the
    static one (no obstacle) has none. Per scenario and overall, in the JSON and the table."""
    argv = ["bench", "replan", "--scenarios", "blocked", "static", "--no-large"]
    assert main([*argv, "--max-time", "8", "--repeat", "2", "--json"]) == 0
    figures = json.loads(capsys.readouterr().out)
    assert figures["sampled_candidates"] == 5760 and figures["repeat"] == 2
    assert figures["cpu_model"] and figures["cpu_model"] == cpu_model()
    blocked, static = figures["scenarios"]["blocked"], figures["scenarios"]["static"]
    assert blocked["outcome"] == "caught" and blocked["contacts"] == 0
    assert 0 < blocked["detour_step_share"] <= 1 and blocked["detour_plans"] > 0
    assert blocked["detour_candidates_p50"] <= blocked["detour_candidates_max"]
    assert 0 < blocked["detour_candidates_per_step"] <= blocked["detour_candidates_max"]
    assert static["detour_candidates_max"] == 0 and static["detour_step_share"] == 0.0
    assert static["candidates_per_step"] <= 5760 + 1
    steps = blocked["planning_steps"] + static["planning_steps"]
    assert figures["planning_steps"] == steps
    share = blocked["detour_step_share"] * blocked["planning_steps"] / steps
    assert figures["detour_step_share"] == pytest.approx(share)
    assert figures["outcomes"]["blocked"]["caught"] is True

    text = render_text(figures)
    assert f"CPU {cpu_model()}" in text
    rows = {line.split()[1]: line.split() for line in text.splitlines() if line[:5] == "5,760"}
    assert set(rows) == {"blocked", "static", "all"}
    assert rows["blocked"][2] == "caught" and rows["static"][-2:] == ["0%", "0"]


def test_a_step_s_time_is_its_fastest_run_of_the_same_steps():
    from types import SimpleNamespace

    from companion.tools.bench.replan import step_minimum

    def run(times, costs):
        records = [{"plan": {"cost": c}} if c is not None else {} for c in costs]
        return SimpleNamespace(plan_times=times, records=records)

    costs = [1.5, float("nan"), None, 2.0]  # a plan, no feasible plan, no planning step
    runs = [run([3e-3, 2e-3, 5e-3], costs), run([1e-3, 4e-3, 6e-3], costs)]
    assert step_minimum(runs) == [1e-3, 2e-3, 5e-3]
    with pytest.raises(ValueError, match="planned different steps"):
        step_minimum([runs[0], run([1e-3, 2e-3, 3e-3], [1.5, float("nan"), None, 2.5])])


def test_the_bench_scenarios_include_the_blocked_one():
    assert "blocked" in SCENARIOS


def test_the_cpu_model_is_lscpus_model_name(monkeypatch):
    import shutil
    import subprocess

    lscpu = shutil.which("lscpu")
    if lscpu is not None:
        out = subprocess.run([lscpu], capture_output=True, text=True, check=True).stdout
        fields = [line.partition(":") for line in out.splitlines()]
        names = [value.strip() for key, _, value in fields if key.strip() == "Model name"]
        if names:
            assert cpu_model().split(" + ")[0] == names[0]
    # without lscpu: /proc/cpuinfo's model name, else the platform's processor string
    monkeypatch.setattr(shutil, "which", lambda name: None)
    cpu_model.cache_clear()
    try:
        assert cpu_model()
    finally:
        cpu_model.cache_clear()
