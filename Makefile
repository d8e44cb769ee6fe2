# rail_localization: set up, test, demo and benchmark on a fresh clone.
VENV ?= .venv
PY := $(VENV)/bin/python
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST

.PHONY: setup test lint demo bench clean

setup:
	@bash scripts/bootstrap_venv.sh

lint: setup
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check rail_localization test bench
	$(VENV)/bin/mypy

# Two pytest workers (one per core here); each claims a ROS domain of its own, and a test
# file stays on one worker (--dist loadfile), so its module fixtures run once.
TEST_JOBS ?= 2

test: lint
	$(PY) -m pytest -n $(TEST_JOBS) --dist loadfile

demo: setup
	$(PY) -m rail_localization.demo

bench: setup
	$(PY) -m bench.run

clean:
	rm -rf build install log demo_output bench_results.json .pytest_cache .mypy_cache .ruff_cache
