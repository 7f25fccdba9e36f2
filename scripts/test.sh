#!/usr/bin/env bash
# Set up (idempotent) and run the lint and the test suite.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/bootstrap.sh
bash scripts/system_deps.sh
bash scripts/tools.sh
.venv/bin/ruff check .
.venv/bin/python -m pytest "$@"
