# plantsim: two commands do all set-up on a fresh machine.
#   make demo   creates/reuses .venv, installs the pinned package, builds the FMU, runs the demo
#   make test   the same set-up, then the whole test suite
PYTHON ?= python3
VENV   := .venv
VPY    := $(VENV)/bin/python
STAMP  := $(VENV)/.plantsim-installed
FMU    := build/fmu/CSTR.fmu

.PHONY: demo test fmu bench lint venv clean

venv: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(VPY) || $(PYTHON) -m venv $(VENV)
	$(VPY) -m pip install --quiet --disable-pip-version-check -e '.[dev]'
	touch $(STAMP)

$(FMU): $(STAMP) fmu/build.py fmu/cstr/cstr.c fmu/cstr/modelDescription.xml
	$(VPY) fmu/build.py --out $(FMU)

fmu: $(FMU)

demo: $(FMU)
	$(VENV)/bin/plantsim demo
	$(VENV)/bin/plantsim sets compute --robust
	$(VENV)/bin/plantsim study offline-training --preset quick
	$(VENV)/bin/plantsim study sampling-efficiency --preset quick
	$(VENV)/bin/plantsim study online-stability --preset quick
	$(VENV)/bin/plantsim study offline-training --preset quick --runs 1 --set-file results/sets/rcis.json --out results/robust
	$(VENV)/bin/plantsim study online-robust --preset quick
	$(VENV)/bin/plantsim study timing --preset quick
	$(VENV)/bin/plantsim study objectives --preset quick

test: $(FMU)
	$(VPY) -m pytest

bench: $(FMU)
	@for b in benchmarks/bench_*.py; do echo "== $$b"; $(VPY) $$b --quick || exit 1; done

lint: $(STAMP)
	$(VENV)/bin/ruff check plantsim controllers studies tests benchmarks fmu
	$(VENV)/bin/ruff format --check plantsim controllers studies tests benchmarks fmu

clean:
	rm -rf build results
