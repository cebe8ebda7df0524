# Two-command quickstart: `make demo` and `make test` each build .venv if it is missing.
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test check bench robustness damage compensators cluster sweep soak clean kernels docs

$(STAMP): pyproject.toml
	@command -v $(PYTHON) >/dev/null || { echo "error: $(PYTHON) not found (Python >= 3.11 is required); set PYTHON=..." >&2; exit 2; }
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

# The compiled loops built ahead of time (~20 s once; up to date: ~0.2 s): the processes then
# start without importing numba (autopilot/kernels.py, sitl/plant_kernels.py). Never fails: without
# it, numba's JIT.
kernels: $(STAMP)
	$(BIN)/python -m rhcflight.autopilot.kernel_build
	$(BIN)/python -m rhcflight.sitl.plant_build

# The whole stack as separate processes (SITL, autopilot, recorder) flying Example 2, recorded.
INSTANCE ?= 0
demo: $(STAMP) kernels
	$(BIN)/rhc-ground demo --scenario example2 --instance $(INSTANCE) --out out/flight.rrd
	$(BIN)/rhc-ground plot out/flight.rrd --out out/figures

# The generated tables of docs/mavlink.md (parameters) and docs/settings.md (every knob).
docs: $(STAMP)
	$(BIN)/python -m rhcflight.ground.doc_tables

# MAVSDK-Python 3 (gRPC to the mavsdk_server its wheel carries) for tests/test_gcs_clients.py, in a
# folder of its own: MAVSDK 4 (the test extra) has the same import name, so they cannot share the venv.
MAVSDK3 := $(VENV)/mavsdk3
$(MAVSDK3)/.installed: $(STAMP)
	$(BIN)/python -m pip install --quiet --target $(MAVSDK3) 'mavsdk==3.17.4'
	touch $@

# Two workers (pytest-xdist): a module's tests stay together on one, in order (tests/conftest.py)
test: $(STAMP) kernels $(MAVSDK3)/.installed
	$(BIN)/python -m pytest -q -n 2 --dist loadgroup

# The in-process tests only (no process started, no sweep): under 2 minutes, for every edit.
check: $(STAMP) kernels
	$(BIN)/python -m pytest -q -m "not process and not slow"

bench: $(STAMP) kernels
	$(BIN)/python bench/run.py
	$(BIN)/python bench/robustness.py --optimum

# The robustness table of docs/results.md alone (plant mismatch and sensor cases, RHC and LQR)
robustness: $(STAMP) kernels
	$(BIN)/python bench/robustness.py --optimum

# The damage-in-flight table of docs/results.md (fan faults, a stuck fan, a camera dropout; ~2 minutes)
damage: $(STAMP) kernels
	$(BIN)/python bench/damage.py

# A sweep on a Dask scheduler and two workers in network namespaces (root; docs/scaling.md; ~4 minutes)
cluster: $(STAMP) kernels
	$(BIN)/python bench/cluster.py

# The worked compensators of docs/compensators.md (LQI, LQG, lead-lag), saved as .npz and flown on Example 2
compensators: $(STAMP) kernels
	$(BIN)/python bench/compensators.py

# The two 200-flight sweeps of docs/results.md (nominal, then mismatched plants): ~4 minutes each
sweep: $(STAMP) kernels
	$(BIN)/rhc-sim --sweep 200 --seed 1
	$(BIN)/rhc-sim --sweep 200 --seed 1 --mismatch

# 10 minutes of real-time flight with a new circle every 30 s (not part of the tests)
soak: $(STAMP) kernels
	$(BIN)/python bench/soak.py

clean:
	rm -rf $(VENV) build *.egg-info
	rm -f autopilot/__pycache__/kernel_loops_aot_*
