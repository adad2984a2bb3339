# heightmesh — every target sets up what it needs from nothing.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
HM     := $(VENV)/bin/heightmesh
SHARED ?= ../shared

.PHONY: all venv pyc node test baseline demo bench bench-scale bench-tileset experiments samples clean
.DELETE_ON_ERROR:

all: test

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test]'
	$(PY) -m compileall -q heightmesh
	touch $@

venv: $(VENV)/.installed

node_modules/.installed: package.json
	@if command -v npm >/dev/null 2>&1; then \
	  npm install --no-audit --no-fund --loglevel=error && touch $@; \
	else echo "npm not found: glTF-Validator tests will be skipped"; fi

node: node_modules/.installed

SAMPLES := $(wildcard data/samples/*.pgm data/samples/*.tif)
BASELINE := data/samples/baseline.json

test: venv node
	$(PY) -m pytest -q
	$(HM) regress $(SAMPLES) --baseline $(BASELINE) --max-error 1

# after an intended change of the meshes: rewrite the committed baseline
baseline: venv
	$(HM) regress $(SAMPLES) --baseline $(BASELINE) --max-error 1 --update

demo: venv
	mkdir -p out
	$(HM) mesh data/samples/island_utm.tif --max-error 1 \
	  -o out/demo.glb -o out/demo.ply --report out/demo.json --report-png out/demo.png
	@echo "wrote out/demo.glb out/demo.ply out/demo.json out/demo.png"

samples: venv
	$(PY) data/samples/make_samples.py

$(VENV)/.bench: $(VENV)/.installed
	$(PY) -m pip install -q -e '.[test,bench]'
	touch $@

# bytecode as a regular install has it (an editable install under PYTHONDONTWRITEBYTECODE
# would compile every module from source on each command: 0.1-0.15 s)
pyc: venv
	$(PY) -m compileall -q heightmesh

bench: $(VENV)/.bench pyc
	$(PY) bench/run.py --shared $(SHARED)

# tiled meshing of fBm 4097² and 8193² on local Dask clusters (about 30 minutes)
bench-scale: $(VENV)/.bench
	$(PY) bench/scale.py

# tiles --tileset against tiles alone on fBm 4097² (about 12 minutes)
bench-tileset: $(VENV)/.bench
	$(PY) bench/tileset_scale.py

experiments: venv
	$(PY) docs/experiments.py --shared $(SHARED)

# compiled kernels live in a per-user folder named for the version and a hash of
# the kernel sources (heightmesh/jit.py), so a stale kernel is never loaded;
# clean drops them (and the in-tree caches of older builds)
clean:
	rm -rf out bench/out .pytest_cache
	find heightmesh -name '*.nbi' -delete -o -name '*.nbc' -delete
	rm -rf "$${NUMBA_CACHE_DIR:-$${XDG_CACHE_HOME:-$$HOME/.cache}/heightmesh}"/heightmesh-*
