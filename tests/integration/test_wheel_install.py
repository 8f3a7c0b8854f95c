"""The vehicle install as a user does it: a non-editable wheel in a fresh venv, run elsewhere.

The wheel is built from the checkout (``pip wheel``: the build backend comes from the package
index, the checkout gets no ``build/`` or ``*.egg-info``) and installed with ``--no-deps`` in
a new virtual environment; the dependencies come from this test environment's site-packages,
appended to the new one's path *after* the install (a ``.pth`` line adds the directory only, so
the checkout's editable hook there is not run). ``hippo demo --json`` then runs from an empty
directory: the parameter file, the scenarios and the deployment files must come from the wheel.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import sysconfig
import venv
from pathlib import Path

import pytest

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parents[2]


def _left_in_tree() -> set[str]:
    return {p.name for p in ROOT.iterdir() if p.name == "build" or p.name.endswith(".egg-info")}


def _run(argv: list[str], **kwargs) -> subprocess.CompletedProcess[str]:
    return subprocess.run(argv, capture_output=True, text=True, check=False, **kwargs)


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Path:
    """bin/ of a fresh venv holding only the wheel (dependencies: this venv's, on the path)."""
    tmp = tmp_path_factory.mktemp("wheel")
    before = _left_in_tree()
    built = _run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(tmp / "dist"), "."],
        cwd=ROOT,
        timeout=300,
    )
    assert built.returncode == 0, built.stderr
    assert _left_in_tree() == before, "building the wheel left build/ or egg-info in the tree"
    (wheel,) = (tmp / "dist").glob("hippo_agile-*.whl")
    env_dir = tmp / "venv"
    venv.create(env_dir, with_pip=False)
    python = env_dir / "bin" / "python"
    done = _run(
        [
            sys.executable,
            "-m",
            "pip",
            "--python",
            str(python),
            "install",
            "-q",
            "--no-deps",
            str(wheel),
        ],
        timeout=300,
    )
    assert done.returncode == 0, done.stderr
    site = _run([str(python), "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"])
    deps = sysconfig.get_path("purelib")
    (Path(site.stdout.strip()) / "test-dependencies.pth").write_text(deps + "\n")
    return env_dir / "bin"


def _clean_env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["PYTHONNOUSERSITE"] = "1"
    return env


def test_the_wheel_carries_its_data_and_not_the_checkout(installed, tmp_path):
    probe = (
        "import companion, sitl, px4_params, sitl.simulation.scenario as s\n"
        "print(companion.__file__); print(px4_params.param_file()); print(s.available_scenarios())"
    )
    done = _run([str(installed / "python"), "-c", probe], cwd=tmp_path, env=_clean_env())
    assert done.returncode == 0, done.stderr
    module, params, scenarios = done.stdout.splitlines()
    venv_dir = str(installed.parent)
    assert module.startswith(venv_dir) and params.startswith(venv_dir)
    assert Path(params).read_text() == (ROOT / "px4_params" / "hippocampus.params").read_text()
    assert "default" in scenarios and "obstacles" in scenarios
    unit = _run([str(installed / "hippo"), "deploy", "unit"], cwd=tmp_path, env=_clean_env())
    assert unit.returncode == 0 and "ExecStart=" in unit.stdout


# A fresh install has no compiled kernels yet: the demo's companion compiles them before it
# arms (~100 s on the CI machine, then cached in the installed package), so this one test
# gets longer than the suite's 120 s.
@pytest.mark.timeout(600)
def test_hippo_demo_from_another_directory_catches_and_prints_one_json(installed, tmp_path):
    # a real-time demo misses now and then (test_demo.py): one that ends aborted (exit 3,
    # the vehicle left safe) runs once more, with the kernels the first run compiled
    for name, timeout in (("run", 420), ("run-again", 150)):
        done = _run(
            [str(installed / "hippo"), "demo", "--json", "--run-dir", str(tmp_path / name)],
            cwd=tmp_path,
            env=_clean_env(),
            timeout=timeout,
        )
        if done.returncode != 3:
            break
    assert done.returncode == 0, done.stderr[-3000:]
    summary = json.loads(done.stdout)  # the whole of stdout is one JSON document
    assert summary["phase"] == "CAUGHT"
    assert summary["simulator"]["catches"] >= 1 and summary["simulator"]["contacts"] == 0
