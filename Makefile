# Every target sets itself up: a fresh clone needs nothing but Python 3.10+.
# Two environments in one venv: `demo` and `reproduce` need only the runtime dependencies
# (`pip install -e .`, about 400 MB); `test` and `bench` add the test extras (`.[test]`:
# pytest, MAVProxy, MAVSDK and Dask, about 1.7 GB, most of it MAVProxy's vtk).
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
RUNTIME_STAMP := $(VENV)/.installed-runtime
TEST_STAMP    := $(VENV)/.installed-test

.PHONY: setup setup-test demo warmup test bench reproduce clean

$(PY):
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip

$(RUNTIME_STAMP): pyproject.toml | $(PY)
	$(PY) -m pip install --quiet -e .
	touch $(RUNTIME_STAMP)

# The test extras include the runtime dependencies, so this stamp stands for both.
$(TEST_STAMP): pyproject.toml | $(PY)
	$(PY) -m pip install --quiet -e '.[test]'
	touch $(TEST_STAMP) $(RUNTIME_STAMP)

setup: $(RUNTIME_STAMP)

setup-test: $(TEST_STAMP)

demo: setup
	$(PY) -m quadsim fly missions/square.txt --speedup 50 --out out/demo

# Compiles every numba kernel of the simulator and the autopilot ahead (about a minute once after
# install; the cache then makes every start take under a second).
warmup: setup
	$(PY) -m quadsim warmup

# The kernels are compiled once, first: on a fresh clone two test workers starting vehicles at once
# would otherwise both compile them, and the first flights' time-outs would run out meanwhile.
test: setup-test
	$(PY) -m quadsim warmup
	$(PY) -m pytest -q -n 2 --dist loadfile

bench: setup-test
	$(PY) bench/run.py

reproduce: setup
	$(PY) -m quadsim reproduce --out out/reproduce

clean:
	rm -rf $(VENV) out .pytest_cache
