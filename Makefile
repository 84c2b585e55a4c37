# articap: `make demo` and `make test` each work as the first command on a fresh machine.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
ARTICAP := $(VENV)/bin/articap
STAMP := $(VENV)/.installed
OUT ?= out
DATASET ?= $(OUT)/demo

.PHONY: setup demo test lint bench pipeline batch calibrate contact clean

setup: $(STAMP)

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

demo: $(STAMP)
	$(ARTICAP) demo "$(OUT)/demo"

# the users' verbs on a dataset folder (DATASET, default the demo's): one sequence, all of them, one object, contact
pipeline: $(STAMP)
	@test -n "$(SEQ)" || { echo "usage: make pipeline SEQ=<subject>/<sequence> [DATASET=<dataset dir>]"; exit 2; }
	$(ARTICAP) pipeline "$(DATASET)" "$(SEQ)"

batch: $(STAMP)
	$(ARTICAP) batch "$(DATASET)"

test: lint
	$(VENV)/bin/pytest

# the floors (import-linter's contracts in pyproject.toml) and ruff, before the tests
lint: $(STAMP)
	$(VENV)/bin/lint-imports
	$(VENV)/bin/ruff check .

bench: $(STAMP)
	@for b in bench/bench_*.py; do echo "== $$b"; $(PY) $$b || exit 1; done

calibrate: $(STAMP)
	@test -n "$(OBJ)" || { echo "usage: make calibrate OBJ=<object name> [DATASET=<dataset dir>], or OBJ=<object dir> CAL=<capture>"; exit 2; }
	$(ARTICAP) calibrate $(if $(CAL),"$(OBJ)" "$(CAL)",--dataset "$(DATASET)" "$(OBJ)")

contact: $(STAMP)
	@test -n "$(SEQ)" || { echo "usage: make contact SEQ=<subject>/<sequence> [DATASET=<dataset dir>] [THRESHOLD_MM=3], or SEQ=<solved-sequence dir>"; exit 2; }
	if test -d "$(SEQ)"; then $(ARTICAP) contact "$(SEQ)" $(if $(THRESHOLD_MM),--threshold-mm $(THRESHOLD_MM)); \
	else $(ARTICAP) contact --dataset "$(DATASET)" "$(SEQ)" $(if $(THRESHOLD_MM),--threshold-mm $(THRESHOLD_MM)); fi

clean:
	rm -rf "$(VENV)" "$(OUT)" *.egg-info
