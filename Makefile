# `make test` and `make reproduce` create .venv from environment.txt when it is missing or older
# than environment.txt / pyproject.toml, then run.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# Pinned thread counts: deterministic numbers and no oversubscription on 2 cores.
export OMP_NUM_THREADS ?= 2
export MKL_NUM_THREADS ?= 2
export MPLBACKEND ?= Agg

.PHONY: test typecheck reproduce reproduce-quick lab venv clean

venv: $(STAMP)

$(STAMP): environment.txt pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet -r environment.txt
	$(BIN)/python -m pip install --quiet --no-deps --no-build-isolation -e .
	@touch $(STAMP)

# Two pytest workers on two cores: one BLAS/OpenMP thread each, or they oversubscribe.
test: $(STAMP)
	OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 $(BIN)/python -m pytest -n 2 --durations=15 -ra

# mypy on the library and the widgets (non-strict; config in pyproject.toml [tool.mypy]).
typecheck: $(STAMP)
	$(BIN)/mypy spcp widgets

reproduce: $(STAMP)
	$(BIN)/spcp reproduce --out results

reproduce-quick: $(STAMP)
	$(BIN)/spcp reproduce --out results-quick --quick

# Not under the Agg backend exported above: a kernel without MPLBACKEND plots inline, so the
# notebooks' figures show (under Agg they print as "<Figure size ...>").
lab: $(STAMP)
	env -u MPLBACKEND $(BIN)/jupyter lab --ServerApp.ip=127.0.0.1 --notebook-dir=notebooks

clean:
	rm -rf $(VENV) results results-quick results-notebooks
