"""The command line's defaults, in a module that imports nothing heavy: ``tunebench --help``
shows them without importing numba, scipy, pandas or optuna (seconds together). The library
modules named beside each one import it from here; that is where it is used and documented.
"""

from __future__ import annotations

from pathlib import Path

# --- bench, simulate, report (tunebench.reports.preflight, .bench, .reproduction) ---
DEFAULT_OUT = Path("results/bench")  # bench's folder, and simulate's
TRACE_EVERY = 10  # trace every 10 steps: 2 ms at the paper's dt, enough for the figures
# Refused above DEFAULT_MAX_TRACE_MB of trace (memory or CSV, whichever is larger): 1 GB is more
# than any figure or analysis of ours needs, and well inside a CI runner's 7 GB of memory.
DEFAULT_MAX_TRACE_MB = 1000.0
WARN_TRACE_MB = 250.0
TUNED_GAINS_DIR = Path("results/gains")  # relative to the working directory
DEFAULT_REPORT = Path("results/reproduction.md")

# --- the limits a loop is judged by (tunebench.sim.metrics) ---
# Tracking is lost when rms(e) exceeds this fraction of the reference amplitude (the Monte Carlo
# summaries' lost_rate, the tuner's fail rate).
DEFAULT_LOST_FRACTION = 0.05
# The effort limits a loop must stay within (the tuner's constraints, the gate's, the Monte
# Carlo bench's over-limit rate, the margins'): the valve demand before the command limit at
# most DEFAULT_U_LIMIT V, the usual rated input of a servo valve, and at most
# DEFAULT_MAX_SAT_FRACTION of the control steps with the demand at the command limit: a loop
# that tracks within its actuator saturates only in short transients (the paper's ABCA on
# rig-table2: 0.0008 %), while the best ABCA a search finds with neither effort bound sits at
# the limit in 53 % of the steps (docs/rig-and-robustness.md, "A realistic rig").
DEFAULT_U_LIMIT = 10.0  # V
DEFAULT_MAX_SAT_FRACTION = 0.01

# --- how much a check or a tune may simulate (tunebench.phases.check_work) ---
# 1e11 member-steps: about 80 min at exact mode's 50 ns a member-step on 2 cores; the largest
# committed study (rig, 512 trials x 64 loops x 125 000 steps) is 4.1e9.
DEFAULT_MAX_MEMBER_STEPS = 1e11

# --- tuning (tunebench.tuning.storage, .workers) ---
DEFAULT_STORAGE = "sqlite:///results/studies.db"
DEFAULT_LEASE = 60.0  # s without a heartbeat after which another host's worker counts as dead

# --- the names the command line checks before it imports the library (tunebench.cli) ---
# tunebench.controllers.REGISTRY's names, in its order (tests/test_startup.py holds them equal):
# the registry imports numba, and an unknown controller's one-line error should not wait for it.
CONTROLLER_NAMES = ("abca", "bsmca", "pid", "openloop", "pff", "adrc", "replay")
