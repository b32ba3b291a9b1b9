# The README's commands. Everything sets itself up from scratch in .venv.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
PIP := $(PY) -m pip
STAMP := $(VENV)/.setup-done
export PYTHONUNBUFFERED := 1
export OMP_WAIT_POLICY ?= PASSIVE

.PHONY: setup test lint demo bench bench-quick clean

setup: $(STAMP)

$(STAMP): pyproject.toml setup.py build_ext_config.py $(wildcard nbs_edge/splat/csrc/*.c nbs_edge/splat/csrc/*.h)
	$(PYTHON) -m venv $(VENV)
	$(PIP) install -q --upgrade pip setuptools wheel
	$(PIP) install -q torch==2.13.0
	$(PIP) install -q -e '.[dev]'
	touch $(STAMP)

lint: setup
	$(VENV)/bin/ruff check nbs_edge hal drivers sims tests bench

test: setup lint
	$(PY) -m pytest -q

demo: setup
	$(VENV)/bin/nbs-edge run --mock --config examples/demo.toml --out runs/demo-$$(date +%Y%m%d-%H%M%S)

bench: setup
	$(PY) -m bench.all

bench-quick: setup
	$(PY) -m bench.all --quick

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache
