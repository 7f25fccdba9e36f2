#!/usr/bin/env bash
# SMAClite for real, not part of .ci/run (CI cannot reach GitHub): installs coma-dist (non-editable, as a
# user would) and SMAClite into a scratch venv, runs the smaclite adapter tests against the real package,
# then the README's SMAClite line end to end for a short budget.
#
#   scripts/check_smaclite.sh [PATH_TO_SMACLITE_CHECKOUT]   # default: clone github.com/uoe-agents/smaclite
#
# SMAClite needs Rtree, which needs the system library libspatialindex (installed here with apt-get).
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$PWD
SRC=${1:-}
VENV=${SMACLITE_VENV:-$(mktemp -d)/venv}
STEPS=${SMACLITE_STEPS:-2000}
if ! ldconfig -p | grep -q libspatialindex_c; then
  apt-get update -qq && apt-get install -y -qq libspatialindex-dev >/dev/null
fi
if [ -z "$SRC" ]; then
  SRC=$(mktemp -d)/smaclite
  git clone --quiet --depth 1 https://github.com/uoe-agents/smaclite "$SRC"
fi
echo "check_smaclite: SMAClite from $SRC ($(git -C "$SRC" rev-parse --short HEAD 2>/dev/null || echo 'no git')), venv $VENV"
python3 -m venv "$VENV"
"$VENV/bin/python" -m pip install --quiet --upgrade pip
"$VENV/bin/python" -m pip install --quiet "torch==2.13.0"
"$VENV/bin/python" -m pip install --quiet "$ROOT[dev]" "$SRC"
echo "check_smaclite: adapter tests against the real SMAClite"
COMA_REAL_SMACLITE=1 "$VENV/bin/python" -m pytest -q -p no:cacheprovider tests/envs/test_smaclite_env.py
echo "check_smaclite: the README line, $STEPS env steps, from an empty directory"
WORK=$(mktemp -d)
(cd "$WORK" && "$VENV/bin/coma" train --inline env.name=smaclite env.map=3m "t_max=$STEPS" eval.interval=0 \
   eval.final_episodes=8 --quiet --json > summary.json)
"$VENV/bin/python" - "$WORK" <<'PY'
import json, pathlib, sys
work = pathlib.Path(sys.argv[1])
summary = json.loads((work / "summary.json").read_text())
run = work / summary["run_dir"]
assert summary["run_dir"] == "runs/smaclite_3m_coma_s0" and summary["map"] == "smaclite_3m", summary
assert (run / "curves.png").is_file() and (run / "config.yaml").is_file(), sorted(p.name for p in run.iterdir())
print(f"check_smaclite: ok: {summary['env_steps']} env steps at {summary['env_steps_per_s']:.0f}/s, "
      f"final greedy win rate {summary['final_win_rate']}, run dir {run}")
PY
