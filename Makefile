# ssmr-codegen: see README.md for what each target does.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
# Opt-in CPU target for build/libssmr.so and the C harness, e.g. `make generate bench
# MARCH=x86-64-v3` (or native). Empty (the default) is a portable build. Passed on as
# $SSMR_MARCH, which the Python loader also reads: export SSMR_MARCH to keep the choice,
# otherwise the next load without it rebuilds the portable library.
MARCH  ?=
ifneq ($(strip $(MARCH)),)
export SSMR_MARCH := $(MARCH)
endif

.PHONY: setup generate build test lint typecheck pytest docs simulate bench fuzz compare montecarlo tune clean

# (Re)install only when .venv is missing or pyproject.toml changed.
setup: $(STAMP)
$(STAMP): pyproject.toml
	@echo "setup: installing ssmr-codegen and its dev extra into $(VENV) (about 2 min the first time):"
	@echo "  the pinned generator toolchain (sympy, casadi), numpy, matplotlib, h5py, dask,"
	@echo "  and for CI: pytest, hypothesis, ruff, mypy, scipy, fmpy, mkdocs, nbclient"
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	@$(PY) -m pip install --quiet --upgrade pip
	@$(PY) -m pip install --quiet -e '.[dev]'
	@touch $(STAMP)
	@echo "setup: done ($$($(PY) -m pip list --format=freeze 2>/dev/null | wc -l) packages in $(VENV))"

# Derive, write derivations/, generate generated/, compile build/. A no-op when nothing changed.
generate: setup
	$(PY) -m ssmr_codegen.generate

lint: setup
	$(PY) -m ruff check src tests docs
	$(PY) -m ruff format --check src tests docs

typecheck: setup
	$(PY) -m mypy

pytest: setup
	$(PY) -m pytest

# The documentation site (mkdocs + material + mkdocstrings) into site/, warnings as errors.
docs: setup
	NO_MKDOCS_2_WARNING=1 $(PY) -m mkdocs build --strict --quiet --site-dir site

# Everything CI checks.
test: setup lint typecheck pytest docs

simulate: setup
	$(PY) -m ssmr_codegen.simulate

# Timings and instruction counts, each row marked met or missed against its target. The
# Numba and JAX rows need the bench extra, installed here on first use.
bench: setup
	@$(PY) -c "import numba, jax" 2>/dev/null || { echo "bench: installing the bench extra (numba, jax) for the Numba and JAX rows"; $(PY) -m pip install --quiet -e '.[dev,bench]'; }
	$(PY) -m ssmr_codegen.bench

# Every controller on the paper scenario, its |sin| reading and the realistic robot.
compare: setup
	$(PY) -m ssmr_codegen.compare --config paper
	$(PY) -m ssmr_codegen.compare --config paper_sin
	$(PY) -m ssmr_codegen.compare --config paper_realistic

# The paper's law and the corrected design on the slip plant (docs/slip-plant.md).
.PHONY: on-plant
on-plant: setup
	$(PY) -m ssmr_codegen.on_plant --plant slip

# Every law on the paper's and the corrected scenario on the three plants (docs/physics.md).
.PHONY: physics
physics: setup
	$(PY) -m ssmr_codegen.physics --out docs/physics.md --figures docs/figures --json docs/physics.json

# A law's gains tuned through the compiled loop on 32 draws of paper_mc (docs/tuning.md),
# e.g. `make tune CONTROLLER=smc`. Needs the tune extra (cma, pymoo); installed here on first
# use. BUDGET candidates, each run on every draw.
BUDGET ?= 200
.PHONY: tune
tune: setup
	@$(PY) -c "import cma, pymoo" 2>/dev/null || { echo "tune: installing the tune extra (cma, pymoo)"; $(PY) -m pip install --quiet -e '.[dev,tune]'; }
	$(PY) -m ssmr_codegen.tune --config paper_mc --controller $(or $(strip $(CONTROLLER)),ntsmc) --budget $(BUDGET)

# The tuned comparison of docs/tuning.md: every controller tuned by CMA-ES with the same
# budget, draws and constraints, first its own gains (A), then with the kinematic gains (B),
# into results/tune-compare/. About 40 min on 2 cores.
TUNE_COMPARE = --config paper_mc --draws 4 --budget 80 --seed 1 --tau-max 150 \
	--constraint tv\<=200 --constraint saturation_duty\<=0.02
.PHONY: tune-compare
tune-compare: setup
	@$(PY) -c "import cma, pymoo" 2>/dev/null || { echo "tune: installing the tune extra (cma, pymoo)"; $(PY) -m pip install --quiet -e '.[dev,tune]'; }
	for c in kanayama_pi computed_torque smc ntsmc ntsmc_corrected; do \
	  $(PY) -m ssmr_codegen.tune $(TUNE_COMPARE) --controller $$c --out results/tune-compare/A-$$c || exit $$?; \
	  g=$$($(PY) -c "from ssmr_codegen import tune; print(','.join(tune.gains_with_kinematics('$$c', 'paper_mc')))"); \
	  $(PY) -m ssmr_codegen.tune $(TUNE_COMPARE) --controller $$c --gains $$g --out results/tune-compare/B-$$c || exit $$?; \
	done

# The rounds of the fair comparison on realistic plants (docs/tuning.md): every controller
# tuned by CMA-ES (its gains and the kinematic ones) with the same budget, draws and
# constraints on a study scenario of examples/tuning/, then checked with compare on the
# nominal scenario and a Monte Carlo study of new draws, into results/tune-rounds/ROUND/
# (table.md, round.png). A finished tuning is kept, an interrupted one resumed. Measured on
# the shared 2-core machine (load 5-10): realistic 28 min (5 x 160 candidates x 8 sampled
# runs at 3-6 runs/s, then 2 min of checks), slip about 18 min (5 x 80 x 6 slip-plant runs,
# checks on 30 new draws), mujoco 17 min (6 x 32 x 4 MuJoCo runs at about 1 run/s, measured
# with one worker beside other work; checks on 8 draws).
.PHONY: tune-compare-realistic tune-compare-slip tune-compare-mujoco
tune-compare-realistic tune-compare-slip tune-compare-mujoco: setup
	@$(PY) -c "import cma, pymoo" 2>/dev/null || { echo "tune: installing the tune extra (cma, pymoo)"; $(PY) -m pip install --quiet -e '.[dev,tune]'; }
	$(PY) -m ssmr_codegen.tune_rounds $(@:tune-compare-%=%) --figure docs/figures/tuning_$(@:tune-compare-%=%).png

# The Monte Carlo robustness study of paper_mc.toml (1000 runs on a local Dask cluster).
montecarlo: setup
	$(PY) -m ssmr_codegen.montecarlo --config paper_mc --n 1000 --seed 1

# Hostile-input fuzzing of the CLI with fresh random seeds (CI runs a derandomized share).
FUZZ_EXAMPLES ?= 2000
fuzz: setup
	SSMR_FUZZ_EXAMPLES=$(FUZZ_EXAMPLES) $(PY) -m pytest tests/test_fuzz.py -q -p no:cacheprovider

clean:
	rm -rf build results bench.json site .pytest_cache .mypy_cache .ruff_cache .hypothesis

# The controller as a standalone C library in dist/firmware/ (git-ignored): general and
# frozen builds, example, Makefile/CMakeLists, README. SCENARIO picks the defaults and the
# frozen values, e.g. `make firmware SCENARIO=paper`; CONTROLLER picks the law (or preset)
# of the step, e.g. `make firmware CONTROLLER=smc` (default: the scenario's own law).
SCENARIO ?= paper
CONTROLLER ?=
.PHONY: firmware
firmware: setup
	$(PY) -m ssmr_codegen.firmware --scenario $(SCENARIO) $(if $(strip $(CONTROLLER)),--controller $(CONTROLLER))

# FMI 2.0 FMUs in dist/fmu/ (git-ignored): ssmr_plant.fmu (model exchange + co-simulation)
# and ssmr_controller.fmu (co-simulation, the firmware step of CONTROLLER, default the
# scenario's law). Needs the fmu extra (FMPy,
# for the FMI headers); installed here on first use. SCENARIO picks the start values.
.PHONY: fmu
fmu: setup
	@$(PY) -c "import fmpy" 2>/dev/null || { echo "fmu: installing the fmu extra (FMPy, for the FMI headers)"; $(PY) -m pip install --quiet -e '.[dev,fmu]'; }
	$(PY) -m ssmr_codegen.fmu --config $(SCENARIO) --out dist/fmu $(if $(strip $(CONTROLLER)),--controller $(CONTROLLER))
