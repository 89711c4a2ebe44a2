# plantsim: two commands do all set-up on a fresh machine.
#   make demo   creates/reuses .venv, installs the pinned package, builds the FMU, runs the demo
#   make test   the same set-up, then the whole test suite
PYTHON ?= python3
VENV   := .venv
VPY    := $(VENV)/bin/python
STAMP  := $(VENV)/.plantsim-installed
FMU    := build/fmu/CSTR.fmu
# The CSTR generated from its definition (plantsim/fmu_codegen.py + fmu/generic/plant_fmu.c), an
# oracle beside the hand-written one. Every other plant's FMU, build/fmu/<name>.fmu, is generated
# by the commands themselves when missing or older than its definition (plantsim/fmu_build.py).
GEN_FMU := build/fmu/CSTR_generated.fmu
GEN_DEPS := $(STAMP) fmu/build.py plantsim/fmu_build.py plantsim/fmu_codegen.py \
	fmu/generic/plant_fmu.c fmu/common/dopri54.h $(wildcard plantsim/plants/*.py)

.PHONY: demo test fmu fmu-pythonfmu bench bench-quick lint venv clean

venv: $(STAMP)

$(STAMP): pyproject.toml $(wildcard plantsim/*.c controllers/*.c controllers/*.h)
	test -x $(VPY) || $(PYTHON) -m venv $(VENV)
	$(VPY) -m pip install --quiet --disable-pip-version-check -e '.[dev]'
	touch $(STAMP)

$(FMU): $(STAMP) fmu/build.py plantsim/fmu_build.py fmu/cstr/cstr.c fmu/cstr/modelDescription.xml fmu/common/dopri54.h
	$(VPY) fmu/build.py --out $(FMU)

$(GEN_FMU): $(GEN_DEPS)
	$(VPY) fmu/build.py --plant cstr --out $(GEN_FMU)

# the Van de Vusse plant as a foreign FMU, written with PythonFMU (fmu/pythonfmu/; needs the
# `byo` extra, which `dev` includes; the build takes under a second)
PYFMU := build/fmu/van_de_vusse_pythonfmu.fmu
$(PYFMU): $(STAMP) fmu/pythonfmu/build.py fmu/pythonfmu/van_de_vusse_pythonfmu.py
	$(VPY) fmu/pythonfmu/build.py --out $@

fmu-pythonfmu: $(PYFMU)

fmu: $(FMU) $(GEN_FMU) $(PYFMU)

# run-all runs, in dependency order and independent ones side by side (one per core; JOBS=N to
# change, JOBS=1 one after another): sets compute --robust; the quick presets of offline-training,
# sampling-efficiency, online-stability, the RCIS agent (offline-training --runs 1 --set-file
# results/sets/rcis.json --out results/robust), online-robust, timing, objectives; then the report
demo: $(FMU)
	$(VENV)/bin/plantsim demo
	$(VENV)/bin/plantsim run-all --preset quick$(if $(JOBS), --jobs $(JOBS))

test: $(FMU)
	$(VPY) -m pytest

# bench: the benchmarks of docs/performance.md at their measured sizes, and the page written from
# their output (benchmarks/write_performance.py, template benchmarks/performance.md.in);
# bench-quick: every benchmark's --quick once (make test runs these too)
bench: $(FMU)
	$(VPY) benchmarks/write_performance.py

bench-quick: $(FMU)
	@for b in benchmarks/bench_*.py; do echo "== $$b"; $(VPY) $$b --quick || exit 1; done

lint: $(STAMP)
	$(VENV)/bin/ruff check plantsim controllers studies tests benchmarks fmu
	$(VENV)/bin/ruff format --check plantsim controllers studies tests benchmarks fmu

clean:
	rm -rf build results
