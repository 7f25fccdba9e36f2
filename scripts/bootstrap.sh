#!/usr/bin/env bash
# Create .venv and install coma-dist with its dev and viz extras.
# torch is pinned first: the pinned CPU wheel is local, while an unpinned
# torch would pull a multi-GB CUDA build. `torch>=2.3` in pyproject is then
# already satisfied and nothing more is downloaded for it.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
.venv/bin/python -m pip install --quiet --upgrade pip
.venv/bin/python -m pip show torch >/dev/null 2>&1 || .venv/bin/python -m pip install --quiet "torch==2.13.0"
.venv/bin/python -m pip install --quiet -e ".[dev,viz,envs]"
# Compile the simulator's numba kernels once now (about 10 s; cached beside the coma_dist/sim modules),
# so the first run's processes, and the test daemons, start in well under a second.
.venv/bin/python -c "from coma_dist.sim.engine import BatchedSim; BatchedSim('3m'); BatchedSim('MMM')"
