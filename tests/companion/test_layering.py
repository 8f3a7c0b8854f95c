"""The tree is the architecture: layers import downward only, no circles, no simulator.

Layers of ``companion`` in the order of one control step (docs/design.md §1):
``params`` ← ``model`` ← ``estimation`` | ``planning`` ← ``control`` | ``vision`` ← ``mission`` ←
``runtime`` ← ``tools``. ``estimation`` and ``planning`` are siblings and do not import each
other; ``vision`` (the camera side, ``hippo detect``) needs only the estimation's datagram.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("companion", "sitl")

LAYER = {
    "params": 0,
    "model": 1,
    "estimation": 2,
    "planning": 2,
    "control": 3,
    "vision": 3,
    "mission": 4,
    "runtime": 5,
    "tools": 6,
}


def _modules(package: str) -> list[str]:
    names = []
    for path in sorted((ROOT / package).rglob("*.py")):
        parts = path.relative_to(ROOT).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        names.append(".".join(parts))
    return names


def _layer_of(module: str) -> str | None:
    """The layer name of a companion module (None for the package root and ``__main__``)."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 and parts[1] in LAYER else None


def _imports(module: str) -> list[tuple[str, bool]]:
    """(imported module, at module level?) for every import statement of ``module``."""
    path = ROOT / Path(*module.split("."))
    path = path / "__init__.py" if path.is_dir() else path.with_suffix(".py")
    tree = ast.parse(path.read_text(encoding="utf-8"))
    top_level = {id(node) for node in tree.body}
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(alias.name, id(node) in top_level) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [f"{node.module}.{alias.name}" for alias in node.names]
            found += [(name, id(node) in top_level) for name in [node.module, *names]]
    return found


_FRESH_IMPORTS = """
import importlib, sys, traceback
failed = []
for name in sys.argv[1:]:
    own = ("companion", "sitl", "px4_params")
    for loaded in [m for m in sys.modules if m.split(".")[0] in own]:
        del sys.modules[loaded]
    try:
        importlib.import_module(name)
    except Exception:
        failed.append(name + ": " + traceback.format_exc(limit=-1).strip())
print("\\n".join(failed))
sys.exit(1 if failed else 0)
"""


def test_every_module_imports_on_its_own():
    """Each module imported first, with no project module loaded: no circle hides behind order.

    Third-party packages stay loaded between modules (that is what keeps it to one interpreter);
    every project module is forgotten before each import.
    """
    every = _modules("companion") + _modules("sitl") + _modules("px4_params")
    modules = [m for m in every if not m.endswith("__main__")]
    done = subprocess.run(
        [sys.executable, "-c", _FRESH_IMPORTS, *modules],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    assert len(modules) > 55


@pytest.mark.parametrize("module", _modules("companion"))
def test_companion_layers_import_downward_only(module):
    own = _layer_of(module)
    for imported, top_level in _imports(module):
        if imported == "sitl" or imported.startswith("sitl."):
            # only the laptop commands load the simulator, on demand inside a function
            assert own == "tools" and not top_level, f"{module} imports {imported}"
            continue
        target = _layer_of(imported)
        if not imported.startswith("companion.") or target is None or own is None:
            continue
        if target == own:
            continue
        assert LAYER[target] < LAYER[own], f"{module} ({own}) imports {imported} ({target})"


# ``sitl`` grouped by what it simulates (docs/design.md §1): the vehicle's physics and PX4's side
# at the bottom, neither importing the other, then the sensors, the runs, the analyses and the
# benchmarks on top
SITL_LAYER = {
    "vehicle": 0,
    "px4": 0,
    "sensors": 1,
    "simulation": 2,
    "analysis": 3,
    "bench": 4,
}


def _sitl_group_of(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 and parts[0] == "sitl" else None


def test_sitl_has_only_its_groups_at_the_top():
    groups = {m.split(".")[1] for m in _modules("sitl") if m.count(".") >= 1}
    assert groups == set(SITL_LAYER)


@pytest.mark.parametrize("module", _modules("sitl"))
def test_sitl_groups_import_downward_only(module):
    own = _sitl_group_of(module)
    for imported, _ in _imports(module):
        target = _sitl_group_of(imported)
        if own is None or target is None or target == own:
            continue
        assert SITL_LAYER[target] < SITL_LAYER[own], f"{module} ({own}) imports {imported}"
