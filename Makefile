# Two entry points, each sets up its own virtual environment (.venv) first:
#   make demo   the main job: solve the default scene and plot it (out/demo/)
#   make test   the test suite
PYTHON ?= $(shell tools/find-python)
VENV := .venv
BIN := $(VENV)/bin

.PHONY: demo test test-all bench lint typecheck clean docs docs-quick

$(BIN)/activate:
	@test -n "$(PYTHON)" || { echo "need Python >= 3.12"; exit 1; }
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip

$(VENV)/.installed: pyproject.toml $(BIN)/activate
	$(BIN)/pip install --quiet -e ".[dev]"
	touch $@

demo: $(VENV)/.installed
	$(BIN)/calib demo --out out/demo

# Two worker processes (one per core): the suite is compile-bound and single-threaded.
# --dist loadfile keeps each test file on one worker, so a file's module fixtures (fits
# shared by several tests) and its compiled designs are built once, not on both.
# CI runs `make test`: everything but the study and tutorial smoke runs (`full_studies`)
# and the `heavy` end-to-end fits and PINN trainings (one per library path stays in CI).
# `make test-all` runs everything (about 90 CPU-minutes on these 2-core machines).
test: $(VENV)/.installed
	$(BIN)/python -m pytest -q -n 2 --dist loadfile --durations=15 -m "not full_studies and not heavy" tests

test-all: $(VENV)/.installed
	$(BIN)/python -m pytest -q -n 2 --dist loadfile --durations=15 tests

bench: $(VENV)/.installed
	$(BIN)/python benchmarks/forward.py --out benchmarks/results
	$(BIN)/python benchmarks/fit.py --out benchmarks/results
	$(BIN)/python benchmarks/sbc.py --out benchmarks/results
	$(BIN)/python benchmarks/pinn.py --out benchmarks/results

lint: $(VENV)/.installed
	$(BIN)/ruff check calib pinn tests benchmarks studies docs tools
	$(BIN)/lint-imports

# Pyright's standard rules (basedpyright: pyright with its Node runtime from PyPI) on calib
# and pinn; the errors that predate the check are recorded in .basedpyright/baseline.json,
# so new code must be clean and the recorded ones are debt to pay down.
typecheck: $(VENV)/.installed
	$(BIN)/basedpyright

# The documentation site (docs/, mkdocs.yml) as static HTML in site/: the docs extra
# (MkDocs, Material, mkdocstrings), then every tutorial in docs/tutorials/ run at its
# real budget (figures and outputs in build/docs-tutorials/; ~20 CPU-minutes), then
# `mkdocs build --strict` (any warning fails) and a check of every link of the result.
$(VENV)/.docs-installed: pyproject.toml $(VENV)/.installed
	$(BIN)/pip install --quiet -e ".[dev,docs]"
	touch $@

docs: $(VENV)/.docs-installed
	MPLBACKEND=Agg $(BIN)/python docs/run_tutorials.py --out build/docs-tutorials
	NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs build --strict
	$(BIN)/python tools/check_links.py site

# A preview of the same site in a few CPU-minutes: the tutorials at the tiny budget (the
# same code with capped draws and steps: every figure drawn, the numbers meaningless),
# then the same strict build and link check. JAX's compilation cache in build/jax-cache
# (with calib's stored programs) makes every preview after the first cheaper.
docs-quick: $(VENV)/.docs-installed
	MPLBACKEND=Agg JAX_COMPILATION_CACHE_DIR=build/jax-cache \
		$(BIN)/python docs/run_tutorials.py --budget tiny --out build/docs-tutorials
	NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs build --strict
	$(BIN)/python tools/check_links.py site

clean:
	rm -rf $(VENV) out .pytest_cache
