# heightmesh — every target sets up what it needs from nothing.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
HM     := $(VENV)/bin/heightmesh
SHARED ?= ../shared

.PHONY: all venv node test demo bench experiments samples clean
.DELETE_ON_ERROR:

all: test

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test]'
	touch $@

venv: $(VENV)/.installed

node_modules/.installed: package.json
	@if command -v npm >/dev/null 2>&1; then \
	  npm install --no-audit --no-fund --loglevel=error && touch $@; \
	else echo "npm not found: glTF-Validator tests will be skipped"; fi

node: node_modules/.installed

test: venv node
	$(PY) -m pytest -q

demo: venv
	mkdir -p out
	$(HM) mesh data/samples/diagonal_hill.pgm --max-error 0.5 \
	  -o out/demo.glb -o out/demo.obj --report out/demo.json --report-png out/demo.png
	@echo "wrote out/demo.glb out/demo.obj out/demo.json out/demo.png"

samples: venv
	$(PY) data/samples/make_samples.py

$(VENV)/.bench: $(VENV)/.installed
	$(PY) -m pip install -q -e '.[test,bench]'
	touch $@

bench: $(VENV)/.bench
	$(PY) bench/run.py --shared $(SHARED)

experiments: venv
	$(PY) docs/experiments.py --shared $(SHARED)

clean:
	rm -rf out bench/out .pytest_cache
