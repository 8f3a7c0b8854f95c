# Two commands on a fresh machine:  `make demo`  and  `make test`.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

# numerical core checked by mypy (pure numpy modules, no I/O)
MYPY_CORE := companion/vehicle.py companion/params.py companion/primitive.py companion/bernstein.py companion/feasibility.py companion/collision.py companion/environment.py companion/detection_format.py companion/config.py companion/toml_writer.py companion/ring_estimator.py companion/thruster_model.py companion/px4_param_file.py sitl/rotations.py sitl/dynamics.py sitl/thrusters.py sitl/attitude_control.py sitl/world.py sitl/scenario.py sitl/sim.py sitl/px4_commander.py sitl/param_table.py sitl/camera.py

.PHONY: venv demo test lint format typecheck bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --upgrade pip
	$(BIN)/python -m pip install -e '.[test,analysis]'
	touch $(STAMP)

venv: $(STAMP)

# the main job: SITL stand-in + companion catching the ring (default scenario), logs in runs/
demo: $(STAMP)
	$(BIN)/hippo demo

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

typecheck: $(STAMP)
	$(BIN)/mypy $(MYPY_CORE)

test: $(STAMP) lint typecheck
	$(BIN)/python -m pytest

bench: $(STAMP)
	$(BIN)/hippo bench primitive

format: $(STAMP)
	$(BIN)/ruff format .
	$(BIN)/ruff check --fix .

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache .hypothesis
