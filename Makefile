# vgt_sym: `make report` sets everything up and runs the paper's studies; `make test` tests.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
GEOMETRY ?= codegen/geometry.toml
OUT ?= generated
REPORT ?= out/report

.PHONY: setup codegen check-generated check-derivation test bench lint report docs api-docs clean-cache

setup: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test,plot,codegen,bench]'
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
	$(VENV)/bin/ruff check codegen src tests bench

report: setup
	$(VENV)/bin/vgt-sym report --out $(REPORT) --force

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
