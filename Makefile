# herdrl: every target runs inside .venv/, created from environment.lock by `make setup`.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
comma := ,

# Torch is fastest on the 2-core project machines with one thread and a passive OpenMP wait.
export OMP_NUM_THREADS ?= 1
export OMP_WAIT_POLICY ?= PASSIVE

.PHONY: setup test lock bench bench-train clean-venv tables figures all replay train clean-results campaign

setup: $(STAMP)

# The lock pins every package (transitive ones included), so it is installed with --no-deps:
# that keeps pyrvo (the real RVO2, used as the ORCA reference) from pulling in its unneeded
# simulator dependency, and the exact torch==2.13.0 pin takes the local CPU wheel on the
# project machines. Elsewhere PyPI's torch 2.13.0 for Linux is a CUDA build: scripts/
# setup_check.py then warns and installs the CUDA runtime packages it declares (several GB),
# so that it imports. For the CPU build instead, take torch from PyTorch's CPU index first
# (its 2.13.0+cpu satisfies the pin, so the lock keeps it):
#   make clean-venv && make setup TORCH_INDEX=https://download.pytorch.org/whl/cpu
# Pythons: every pin has a wheel for CPython 3.11, 3.12 and 3.13 on Linux x86_64 with glibc
# >= 2.28 (torch's wheels are manylinux_2_28); 3.14 lacks a pyrvo wheel (pip builds its sdist
# with scikit-build-core: CMake and a C++ compiler; untried), 3.10 is too old (numpy, pandas,
# contourpy, ... need 3.11). Checked without installing anything:
#   $(PY) scripts/setup_check.py wheels --python-version 3.11 3.12 3.13 3.14
# (pip install --dry-run --no-deps --only-binary=:all: --python-version X.Y would agree, but
# downloads every wheel.) The lock is compiled for Linux: other systems' markers are not in it.
TORCH_INDEX ?=
$(STAMP): environment.lock pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(if $(TORCH_INDEX),$(PY) scripts/setup_check.py torch-index $(TORCH_INDEX))
	$(PY) -m pip install --quiet --disable-pip-version-check --no-deps -r environment.lock
	$(PY) -m pip install --quiet --disable-pip-version-check --no-deps --no-build-isolation -e .
	$(PY) scripts/setup_check.py check
	touch $(STAMP)

test: setup
	$(PY) -m pytest -q

bench: setup
	$(PY) benchmarks/env_speed.py
	$(PY) benchmarks/orca_speed.py
	$(PY) benchmarks/update_speed.py
	$(PY) benchmarks/eval_speed.py --cases 1000 --st2-eval-mode

# Time 500 training episodes per method (HeR-DRL, LM-SARL: ~5 min) and extrapolate to the full
# schedule. ST2 costs ~7 s per episode here, so it gets 50 episodes and validates on 10 cases,
# scaled to 100 (~6 min). mkl_on_amd.py: the learning steps with and without MKL's AVX-512
# kernels on AMD CPUs (herdrl/util/mkl_on_amd.py; ratios ~1 elsewhere, ~3 min).
bench-train: setup
	$(PY) benchmarks/step_speed.py
	$(PY) benchmarks/mkl_on_amd.py
	$(PY) benchmarks/train_speed.py --episodes 500 --methods her-drl lm-sarl lstm-rl
	$(PY) benchmarks/train_speed.py --episodes 50 --methods st2 --val-cases 10

# Tables I, II, the ablation and the paper's claims (then paper_figures/runs.md, the campaign's
# runs, and profiles.md, HeR-DRL vs HoR-DRL under both observation profiles): papermill runs
# notebooks/{table1,table2,ablation,claims}.ipynb into paper_figures/ (md, csv, tex, claims.md,
# paper_settings.md + executed notebooks and HTML). Evaluations are cached in
# data/results/cache/, keyed by checkpoint content hash + scenario + profile + backend +
# settings. By default the tables are built as a fresh clone builds them (--as-fresh-clone: no
# authors' checkpoints, only the git-tracked runs), so the committed files are reproduced byte
# for byte anywhere; authors' evaluations missing from the cache then read "not available".
# `make tables TABLE_PARAMS=` uses the imported checkpoints and evaluates what the cache lacks,
# ST2's Table II cells included (ST2 acts ~100x slower than the other models: ~10 min each).
TABLE_PARAMS ?= --as-fresh-clone --param compute_st2=false
tables: setup
	$(PY) -m herdrl.repro.reproduce table1 table2 ablation claims $(TABLE_PARAMS)
	$(PY) -m herdrl campaign campaign/plan.toml --table paper_figures/runs.md --readme README.md
	$(PY) -m herdrl.repro.profiles

# Figure 5 (trajectories) and the learning curves, PNG + PDF under paper_figures/.
# Built as a fresh clone builds them, like the tables (FIGURE_PARAMS= redraws with the imported
# authors' checkpoints and refreshes the rollout cache from them).
FIGURE_PARAMS ?= --as-fresh-clone
figures: setup
	$(PY) -m herdrl.repro.reproduce trajectories training_curves $(FIGURE_PARAMS)

all: tables figures

# A rerun replay: make replay POLICY=her-drl CASE=12 SCENARIO=5H2O  (POLICY may list several,
# comma-separated, to compare them on the same case).
POLICY ?= her-drl
CASE ?= 0
SCENARIO ?= 5H2O
replay: setup
	$(PY) -m herdrl record $(foreach p,$(subst $(comma), ,$(POLICY)),--policy $(p)) \
		--scenario $(SCENARIO) --case $(CASE) \
		--out replays/$(subst $(comma),+,$(POLICY))_$(SCENARIO)_case$(CASE).rrd

# Train one policy with the paper's schedule (resumes a killed run):
# make train POLICY=her-drl SCENARIO=5H2O SEED=0
SEED ?= 0
train: setup
	$(PY) -m herdrl train --policy $(POLICY) --scenario $(SCENARIO) --seed $(SEED) --resume

# The training campaign: every run of the plan file (herdrl/campaign.py), at most WORKERS at a
# time through submitit (local processes here, a SLURM job array where srun exists), each
# finished run evaluated into the results cache. Finished runs are skipped, killed ones resume
# from last.pt: rerun it after any stop. CAMPAIGN_ARGS=--dry-run lists the runs and their state.
PLAN ?= campaign/plan.toml
WORKERS ?= 2
CAMPAIGN_ARGS ?=
campaign: setup
	$(PY) -m herdrl campaign $(PLAN) --workers $(WORKERS) $(CAMPAIGN_ARGS)

# Drop cached evaluations (committed per-checkpoint results in data/results/cache/).
clean-results:
	rm -rf data/results/cache

# Regenerate environment.lock from requirements.in with uv (seconds). The local wheel folder is
# searched so torch resolves to the CPU build (no CUDA packages); its '+cpu' tag is dropped so
# the lock pins torch==2.13.0, which pip satisfies with that wheel. pyrvo is appended by hand:
# it is installed without its declared dependency.
lock:
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	test -x $(VENV)/bin/uv || $(PY) -m pip install --quiet --disable-pip-version-check uv
	$(VENV)/bin/uv pip compile requirements.in --python-version 3.11 --find-links /opt/wheels \
		--no-header --no-annotate --quiet -o environment.lock.tmp
	{ echo "# Generated by 'make lock' from requirements.in; install with pip --no-deps -r."; \
	  sed 's/+cpu$$//' environment.lock.tmp; \
	  echo "pyrvo==0.4.3"; } > environment.lock
	rm -f environment.lock.tmp

clean-venv:
	rm -rf $(VENV)
