# Two commands do all the set-up on a fresh machine: `make demo` and `make test`.
# `make test-fast` is the tier to run while editing: everything but the tests
# marked slow (whole campaigns, the wheel install, FMU rebuilds).
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-stamp
FMU    := fmus/InjectionUnit.fmu

.PHONY: demo test test-fast fmu bench clean venv

venv: $(STAMP)

$(STAMP): pyproject.toml constraints.txt
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -c constraints.txt -e '.[test]'
	touch $@

# The exporter itself decides whether the FMU is stale (it records a hash of
# the Modelica sources and of the exporter in the FMU), so always ask it.
fmu: $(STAMP)
	$(BIN)/ilc build-fmu

demo: fmu
	$(BIN)/ilc run campaigns/paper.yaml

test: fmu
	$(BIN)/python -m pytest -n 2 --dist loadfile

# two workers, each test file on one of them (module fixtures are built once)
test-fast: fmu
	$(BIN)/python -m pytest -m "not slow" -n 2 --dist loadfile

bench: fmu
	$(BIN)/python bench/run.py

clean:
	rm -rf fmus/*.fmu build runs .pytest_cache
