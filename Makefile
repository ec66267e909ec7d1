# hilc: the README's two commands are `make report` and `make check`.
VENV := .venv
BIN := $(VENV)/bin
REPORT ?= report

.PHONY: venv report check lint typecheck test bench clean

venv:
	@scripts/ensure_venv.sh

## The main job: the paper's experiment through the node graph, written to $(REPORT)/.
report: venv
	$(BIN)/experiment --out $(REPORT)

## Every check and test (what CI runs).
check: venv lint typecheck test

lint:
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

typecheck:
	$(BIN)/mypy src/hilc_core/hilc_core src/hilc_ros/hilc_ros src/joint_sim/joint_sim src/hilc_experiment/hilc_experiment

test:
	$(BIN)/python -m pytest

## Benchmarks (not part of `check`): writes bench/results.json.
bench: venv
	$(BIN)/python bench/run_all.py --out bench/results.json

clean:
	rm -rf build install log .pytest_cache .mypy_cache .ruff_cache
