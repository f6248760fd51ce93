# vgt_sym: `make report` sets everything up and runs the paper's studies; `make test` tests.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
GEOMETRY ?= codegen/geometry.toml
OUT ?= generated
REPORT ?= out/report
STUDIES ?= out/studies

.PHONY: setup codegen check-generated check-derivation test bench lint report studies docs api-docs \
	clean-cache c-example c-static

setup: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test,plot,codegen,bench,sweep]'
	touch $@

# Derive the model with SymPy and write OUT (default generated/) atomically: a failed run keeps
# the old one; an OUT that is not absent, empty or a generated directory is refused (exit 2).
codegen: setup
	PYTHONHASHSEED=0 $(PY) -m codegen --geometry $(GEOMETRY) --out $(OUT)

# CI: regenerate and fail if the checked-in generated/ differs (stale or not reproducible).
check-generated: codegen
	@git diff --exit-code --stat -- generated/ && test -z "$$(git status --porcelain -- generated/)" \
	  || { echo "generated/ is stale: run 'make codegen' and commit the result"; exit 1; }

check-derivation: setup
	$(VENV)/bin/vgt-sym check-derivation

test: setup
	$(PY) -m pytest

bench: setup
	$(PY) bench/run.py

lint: setup
	$(VENV)/bin/ruff check codegen src tests bench examples

report: setup
	$(VENV)/bin/vgt-sym report --out $(REPORT) --force $(if $(wildcard $(STUDIES)/*.json),--studies $(STUDIES))

# The studies beyond the paper in their complete forms (minutes; the Monte-Carlo sweep on a Dask
# LocalCluster of every core into STUDIES/monte_carlo/, resumable); make report then reads them.
studies: setup
	$(VENV)/bin/vgt-sym studies --full --out $(STUDIES) --force

# The conventions' figure of the mechanism, drawn from the model's own kinematics.
docs: setup
	$(PY) -c "import vgt_sym; from vgt_sym.figures import draw_mechanism; \
	  draw_mechanism(vgt_sym.load(), (0.23, 0.32, 0.42), 'docs/mechanism.png')"

# The API reference, from the docstrings, into out/api/ (open out/api/index.html). Any warning
# of pdoc (an unresolvable annotation, a broken reference) fails the build, as in CI.
# The CLI's modules are not API (vgt-sym COMMAND --help documents them).
API_MODULES = $(PY) -c "import pkgutil, vgt_sym; print(' '.join(['vgt_sym'] + [m.name for m in \
	pkgutil.walk_packages(vgt_sym.__path__, 'vgt_sym.') if not m.name.startswith('vgt_sym.cli.')]))"
api-docs: setup
	rm -rf out/api
	$(PY) -W error -m pdoc --docformat restructuredtext -o out/api $$($(API_MODULES))

clean-cache:
	rm -rf $${VGT_SYM_CACHE:-$${XDG_CACHE_HOME:-$$HOME/.cache}/vgt_sym}

# The generated model from plain C (no Python): examples/c/vgt_example.c against generated/,
# built into C_OUT (gitignored) and run. Line 1 of its output: M row by row, then C.
CC ?= cc
C_OUT ?= out/c-example
C_STD := -std=c99
C_WARN := -Wall -Wextra -pedantic

c-example: $(C_OUT)/vgt_example
	$(C_OUT)/vgt_example

$(C_OUT)/vgt_model.o: generated/vgt_model.c generated/vgt_model.h
	@mkdir -p $(C_OUT)
	$(CC) -O2 $(C_STD) -c generated/vgt_model.c -o $@

$(C_OUT)/vgt_example: examples/c/vgt_example.c generated/vgt_model.h $(C_OUT)/vgt_model.o
	$(CC) -O2 $(C_STD) $(C_WARN) -Igenerated examples/c/vgt_example.c $(C_OUT)/vgt_model.o \
	  -o $@ -lm

# For embedded use: the model as a static library, and the example linked against it.
c-static: $(C_OUT)/libvgt_model.a
	$(CC) -O2 $(C_STD) $(C_WARN) -Igenerated examples/c/vgt_example.c -L$(C_OUT) -lvgt_model \
	  -lm -o $(C_OUT)/vgt_example_static
	$(C_OUT)/vgt_example_static

$(C_OUT)/libvgt_model.a: $(C_OUT)/vgt_model.o
	rm -f $@
	$(AR) rcs $@ $(C_OUT)/vgt_model.o
