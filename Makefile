# Two-command quickstart: `make demo` and `make test` each build .venv if it is missing.
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test bench clean

$(STAMP): pyproject.toml
	@command -v $(PYTHON) >/dev/null || { echo "error: $(PYTHON) not found (Python >= 3.11 is required); set PYTHON=..." >&2; exit 2; }
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

# Until the two-process flight stack exists: the paper's Example 2, clipped LQR then RHC.
demo: $(STAMP)
	@echo "== Example 2, LQR with clipped forces (the paper's failure) =="
	$(BIN)/rhc-sim --scenario example2 --controller lqr --plot out/figures
	@echo "== Example 2, receding-horizon controller (LTV, OSQP) =="
	$(BIN)/rhc-sim --scenario example2 --controller rhc --plot out/figures

test: $(STAMP)
	$(BIN)/python -m pytest -q

bench: $(STAMP)
	$(BIN)/python bench/run.py

clean:
	rm -rf $(VENV) build *.egg-info
