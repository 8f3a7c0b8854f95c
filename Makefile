# Two commands on a fresh machine:  `make demo`  and  `make test`.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

# mypy checks both packages: the numerical core and the edges (all must stay clean)
MYPY_TARGETS := companion sitl px4_params

.PHONY: venv demo test test-blas lint format typecheck bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --upgrade pip
	$(BIN)/python -m pip install -e '.[sitl,analysis,test,vision]'
	touch $(STAMP)

venv: $(STAMP)

# the main job: SITL stand-in + companion catching the ring (default scenario), logs in runs/
demo: $(STAMP)
	$(BIN)/hippo demo

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

typecheck: $(STAMP)
	$(BIN)/mypy $(MYPY_TARGETS)

# the suite in parallel worker processes (pytest-xdist, one per core), then the real-time
# integration tests (a stand-in and the service in real time) on their own, one after the
# other: beside the other workers' numerics a 2-core machine let their stand-in fall behind
PYTEST_PARALLEL := -n auto --dist loadgroup
# numpy's OpenBLAS picks its kernels per CPU: the numerical tests once more under another kernel
# set (AVX without FMA) than this machine's own (the main run, unset), so that no test depends on
# one kernel's rounding — the numerical core and the simulator's physics, not the tests of
# sockets, processes, the CLI or the runtime (they compare nothing computed through BLAS closely)
BLAS_KERNELS := Sandybridge
BLAS_TESTS := tests/companion -m "not integration" --ignore=tests/companion/tools \
	--ignore=tests/companion/runtime tests/sitl/vehicle/test_thrusters.py tests/sitl/vehicle/test_dynamics.py \
	tests/sitl/px4/test_attitude_control.py tests/sitl/vehicle/test_world.py tests/sitl/simulation/test_braking.py

test: $(STAMP) lint typecheck test-blas
	$(BIN)/python -m pytest -m "not integration" $(PYTEST_PARALLEL)
	$(BIN)/python -m pytest -m integration

test-blas: $(STAMP)
	@for kernel in $(BLAS_KERNELS); do \
		echo "numerical tests with OPENBLAS_CORETYPE=$$kernel"; \
		OPENBLAS_CORETYPE=$$kernel $(BIN)/python -m pytest $(BLAS_TESTS) -q $(PYTEST_PARALLEL) \
			|| exit 1; \
	done

bench: $(STAMP)
	$(BIN)/hippo bench primitive

format: $(STAMP)
	$(BIN)/ruff format .
	$(BIN)/ruff check --fix .

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache .hypothesis
