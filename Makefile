# Every target sets itself up: a fresh clone needs nothing but Python 3.10+.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: setup demo test bench reproduce clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test]'
	touch $(STAMP)

setup: $(STAMP)

demo: setup
	$(PY) -m quadsim fly missions/square.txt --speedup 50 --out out/demo

test: setup
	$(PY) -m pytest -q

bench: setup
	$(PY) bench/run.py

reproduce: setup
	$(PY) -m quadsim reproduce --out out/reproduce

clean:
	rm -rf $(VENV) out .pytest_cache
