"""The vehicle install (no extras) runs every on-board command without the laptop's packages."""

from __future__ import annotations

import subprocess
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
LAPTOP_ONLY = ("pymavlink", "matplotlib")
OPTIONAL = ("cv2",)  # the vision extra: the camera side, not the base install

# Import every companion module (and the parameter data) with the laptop-only packages made
# unimportable, then run the commands a vehicle runs offline.
_WITHOUT_LAPTOP_PACKAGES = """
import importlib, pkgutil, sys
for name in {blocked!r}:
    sys.modules[name] = None  # any import of it now raises ImportError
import companion, px4_params
names = [m.name for m in pkgutil.walk_packages(companion.__path__, "companion.")]
for name in names:
    if name != "companion.__main__":
        importlib.import_module(name)
from companion.tools.cli import main
assert main(["config", "show"]) == 0
assert main(["config", "check", "companion/deploy/companion.toml"]) == 0
from companion.runtime.px4_param_file import ParamFile
assert len(ParamFile.load(px4_params.param_file())) > 10
loaded = sorted(m for m in sys.modules if m.split(".")[0] in ("sitl",) + {blocked!r})
assert not [m for m in loaded if sys.modules[m] is not None], loaded
print(len(names))
"""


def test_companion_runs_without_pymavlink_matplotlib_and_opencv():
    done = subprocess.run(
        [sys.executable, "-c", _WITHOUT_LAPTOP_PACKAGES.format(blocked=LAPTOP_ONLY + OPTIONAL)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert done.returncode == 0, done.stderr
    assert int(done.stdout.strip().splitlines()[-1]) > 30


def test_the_vehicle_dependencies_leave_the_laptop_packages_to_extras():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["project"]
    base = " ".join(project["dependencies"])
    for name in (*LAPTOP_ONLY, "pytest"):
        assert name not in base
    extras = project["optional-dependencies"]
    assert any(d.startswith("pymavlink") for d in extras["sitl"])
    assert any(d.startswith("matplotlib") for d in extras["analysis"])
    for name in ("numpy", "scipy", "filterpy", "mavsdk", "threadpoolctl", "tomli-w"):
        assert any(d.startswith(name) for d in project["dependencies"]), name
