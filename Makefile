# Two commands a newcomer needs: `make demo` and `make test`. Each creates .venv on first use.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test test-portable test-full lint bench soak fuzz golden golden-refly clean venv

venv: $(STAMP)

# The packages' bytecode is compiled after the install, on both cores (pip compiles one file at a time: 62 s
# for the install, against 27 s without and 20 s for compileall -j0). It must be compiled: this machine runs
# with PYTHONDONTWRITEBYTECODE=1, so a module without its .pyc is compiled again in every process that imports
# it (the suite's CPU rose by a quarter when the install skipped it). A file that does not compile is left to
# its import, as pip leaves it. Then the numba kernels are compiled into their cache (tools/harness/warmup.py:
# every strategy's step, the plant's and the batch MA-INS), so the first `hrc-auv run` loads them instead of
# compiling for half a minute before its first sample (docs/vehicle.md does the same on a vehicle, into the
# service's NUMBA_CACHE_DIR); `make warm` again after an edit of a kernel's module
$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet --no-compile -e '.[dev,docs]'
	$(BIN)/python -m compileall -q -j0 $(VENV)/lib > /dev/null || true
	$(BIN)/python -m tools.harness.warmup
	touch $(STAMP)

.PHONY: warm
warm: $(STAMP)
	$(BIN)/python -m tools.harness.warmup

demo: $(STAMP)
	$(BIN)/hrc-auv demo

# three workers on the machine's two cores: the system tests spend much of their time waiting on the wall clock
# (faults paced at real time, link timeouts, process start-ups), and a third worker fills those gaps (measured
# on the same tree: 524 s with two workers, 474 s with three); a test file's tests stay together, in order, on
# one worker; files go out in collection order (tests/conftest.py puts the long ones first), not xdist's
# by-count reorder; PYTEST_ARGS=--durations=20 lists the slowest, TEST_WORKERS=2 the old way. The project's own
# modules are compiled first, for the same reason as the packages': the tests start a few hundred app, SITL and
# tool processes
TEST_WORKERS ?= 3
test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/deptry .
	$(BIN)/lint-imports --no-logo --no-cache
	$(DOCS_BUILD) -d out/site
	$(BIN)/python -m compileall -q -j0 app drivers sim tools > /dev/null
	$(BIN)/python -m pytest -q -n $(TEST_WORKERS) --dist loadfile --no-loadscope-reorder $(PYTEST_ARGS)

# another machine, simulated on this one: the tests that compare numbers to committed values or to each other
# (marker ``portable``) with the CPU seen as an x86-64-v2 one, no AVX, FMA, AVX2 or AVX-512, by every library
# that picks its code by CPU: glibc (libm's and the string functions' variants), numpy's SIMD dispatch (every
# target above its baseline; the names change between numpy releases, so numpy lists them), OpenBLAS's kernel
# (numpy's and scipy's; numba's matrix products go through scipy's), and numba compiling for a generic x86-64
# into a cache of its own (a kernel built for this CPU must not be loaded by the generic build, nor the other
# way round); tests/conftest.py warms that cache first, under the same environment.
# tests/unit/test_portable_env.py fails when one of these masks did not take effect
PORTABLE_GLIBC := glibc.cpu.hwcaps=-AVX,-AVX2,-FMA,-AVX512F,-AVX512VL,-AVX512BW,-AVX512DQ,-AVX512CD
PORTABLE_BLAS := Nehalem
PORTABLE_CACHE := $(CURDIR)/$(VENV)/numba-generic-cache
test-portable: $(STAMP)
	$(BIN)/python -m compileall -q -j0 app drivers sim tools > /dev/null
	HRC_AUV_PORTABLE=1 GLIBC_TUNABLES=$(PORTABLE_GLIBC) OPENBLAS_CORETYPE=$(PORTABLE_BLAS) \
	  NUMBA_CPU_NAME=generic NUMBA_CPU_FEATURES= NUMBA_CACHE_DIR=$(PORTABLE_CACHE) \
	  NPY_DISABLE_CPU_FEATURES="$$($(BIN)/python -c 'from numpy._core._multiarray_umath import __cpu_dispatch__ as d; print(" ".join(d))')" \
	  $(BIN)/python -m pytest -q -m portable -n $(TEST_WORKERS) --dist loadfile --no-loadscope-reorder $(PYTEST_ARGS)

# the heavy sweeps at their full size (make test runs a small size of them)
test-full: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/python -m compileall -q -j0 app drivers sim tools > /dev/null
	HRC_AUV_FULL=1 $(BIN)/python -m pytest -q -n $(TEST_WORKERS) --dist loadfile --no-loadscope-reorder

# the golden log's expected estimate again, after a deliberate change of the estimator (tools/analysis/golden.py); it
# prints by how much each array moved from the one it replaces, and whether within the cross-machine allowance;
# golden-refly flies the SITL run again too (a change of the log format or of the SITL)
golden: $(STAMP)
	$(BIN)/python -m tools.cli.golden

golden-refly: $(STAMP)
	$(BIN)/python -m tools.cli.golden --refly

lint: $(STAMP)
	$(BIN)/ruff check .

# the documentation site (docs/, mkdocs.yml) into out/site; strict: a broken link, a page left out of the nav or
# a docstring that does not render fails it (make test builds it too; not --quiet, which would hide the
# warnings that --strict counts). The build needs no network
DOCS_BUILD = PYTHONPATH=$(CURDIR) NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs build --strict
.PHONY: docs
docs: $(STAMP)
	$(DOCS_BUILD) -d out/site

bench: $(STAMP)
	$(BIN)/hrc-auv bench app
	$(BIN)/hrc-auv bench sitl
	$(BIN)/hrc-auv bench replay
	$(BIN)/hrc-auv bench sim
	$(BIN)/hrc-auv bench filter
	$(BIN)/hrc-auv bench ks
	$(BIN)/hrc-auv bench em
	$(BIN)/hrc-auv bench xbus
	$(BIN)/hrc-auv bench nmea

# 10 h of simulated mission in lockstep (50 min to 2 h of wall time here, with the load): covariance, memory and latency drift,
# a table and out/soak/soak.json, soak.png (tools/harness/soak.py); SOAK_ARGS="--hours 1" for a shorter one
soak: $(STAMP)
	$(BIN)/hrc-auv soak $(SOAK_ARGS)

# the path-following goals' grid (docs/path-following.md) at its full size (3 plans x 3 currents x 4 directions x 3 seeds, the app's guidance
# and the paper's plain LOS: 216 in-process runs, hours); make test flies its small size
# (tests/scenario/test_path_grid.py); PATH_GRID_ARGS="--plans lawnmower --seeds 1" for a part of it
.PHONY: path-grid
path-grid: $(STAMP)
	$(BIN)/hrc-auv path-grid --size full --workers 2 --jsonl out/path-grid.jsonl $(PATH_GRID_ARGS)

# every parser and input surface under 10^6 generated inputs, one process (tools/fuzz/; a table at the end;
# exit 1 on a finding); FUZZ_ARGS="--budget 2e4" for a quick one, "--save --update-corpus" to keep inputs for
# tests/unit/test_fuzz_corpus.py
fuzz: $(STAMP)
	$(BIN)/python -m tools.fuzz $(FUZZ_ARGS)

clean:
	rm -rf $(VENV) out .pytest_cache
