PYTHON ?= python3
TORCH ?= torch==2.13.0
VENV := .venv
PY := $(VENV)/bin/python
EXTRAS := dev,kinematics,train,lasa

.PHONY: env test test-fast run bench reports lint clean

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet "$(TORCH)"
	$(PY) -m pip install --quiet -e ".[$(EXTRAS)]"
	touch $@

env: $(VENV)/.installed

test: env
	$(PY) -m pytest -q -p no:cacheprovider

test-fast: env
	$(PY) -m pytest -q -m "not slow"

run: env
	$(PY) train.py

bench: env
	$(PY) bench/bench_core.py
	$(PY) bench/bench_online_phase.py
	$(PY) bench/bench_quality.py
	$(PY) bench/bench_shrinkage.py
	$(PY) bench/bench_scale.py
	$(PY) bench/bench_ddp.py

reports: env
	$(PY) evaluate.py experiment=all reports=true

lint: env
	$(PY) -m ruff check torchpromp tests bench

clean:
	rm -rf $(VENV) outputs multirun
