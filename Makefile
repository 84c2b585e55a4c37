# articap: `make demo` and `make test` each work as the first command on a fresh machine.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
ARTICAP := $(VENV)/bin/articap
STAMP := $(VENV)/.installed
OUT ?= out

.PHONY: setup demo test lint bench calibrate contact clean

setup: $(STAMP)

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

demo: $(STAMP)
	$(ARTICAP) demo $(OUT)/demo

test: lint
	$(VENV)/bin/pytest

# the floors (import-linter's contracts in pyproject.toml) and ruff, before the tests
lint: $(STAMP)
	$(VENV)/bin/lint-imports
	$(VENV)/bin/ruff check .

bench: $(STAMP)
	@for b in bench/bench_*.py; do echo "== $$b"; $(PY) $$b || exit 1; done

calibrate: $(STAMP)
	@test -n "$(OBJ)" -a -n "$(CAL)" || { echo "usage: make calibrate OBJ=<object dir> CAL=<capture>"; exit 2; }
	$(ARTICAP) calibrate $(OBJ) $(CAL)

contact: $(STAMP)
	@test -n "$(SEQ)" || { echo "usage: make contact SEQ=<solved-sequence dir> [THRESHOLD_MM=3]"; exit 2; }
	$(ARTICAP) contact $(SEQ) $(if $(THRESHOLD_MM),--threshold-mm $(THRESHOLD_MM))

clean:
	rm -rf $(VENV) $(OUT) *.egg-info
