#!/usr/bin/env bash
# Set up (idempotent) and run the lint and the test suite.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/bootstrap.sh
bash scripts/system_deps.sh
bash scripts/tools.sh
.venv/bin/ruff check .
.venv/bin/ruff format --check .  # one formatter for the tree (ruff pinned in the dev extra: its output is version-stable)
# Three test processes on two cores: most process tests wait on sockets and timers, not the CPU.
# One BLAS/OpenMP thread each (torch_threads=0 follows OMP_NUM_THREADS): pools of two threads in three
# processes on two cores spin against each other and cost a fifth of the wall time.
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-1} MKL_NUM_THREADS=${MKL_NUM_THREADS:-1} OPENBLAS_NUM_THREADS=${OPENBLAS_NUM_THREADS:-1}
# COMA_TEST_WORKERS=0 runs them in this process (pytest-xdist off), e.g. to debug one.
workers=${COMA_TEST_WORKERS:-3}
if [ "$workers" = "0" ]; then
  .venv/bin/python -m pytest "$@"
else
  .venv/bin/python -m pytest -n "$workers" --dist worksteal "$@"
fi
