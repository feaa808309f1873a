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

# two workers (pytest-xdist): the suite on both cores of a 2-core machine, one intra-op
# thread each (small torch ops are much slower with 2 threads on a loaded machine)
test: env
	OMP_NUM_THREADS=1 $(PY) -m pytest -q -p no:cacheprovider -n 2

test-fast: env
	OMP_NUM_THREADS=1 $(PY) -m pytest -q -m "not slow" -n 2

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
