"""vulture finds no unused code in the library and the daemons, besides what tests/vulture_whitelist.py explains.

vulture lives in the tools venv (``scripts/tools.sh`` pins it into ``.venv-tools``). Without it the
test skips, saying so, except under ``CI=true``, where a missing tool is a failure.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCANNED = ["coma_dist", "learner", "workers"]


def _vulture() -> str | None:
    for candidate in (ROOT / ".venv-tools" / "bin" / "vulture", Path(sys.executable).parent / "vulture"):
        if candidate.is_file():
            return str(candidate)
    return shutil.which("vulture")


def test_no_dead_code_outside_the_whitelist():
    tool = _vulture()
    if tool is None:
        if os.environ.get("CI") == "true":
            pytest.fail("vulture is missing under CI=true: scripts/tools.sh installs it into .venv-tools")
        pytest.skip("vulture is not installed (run scripts/tools.sh, which pins it into .venv-tools)")
    run = subprocess.run(
        [tool, *SCANNED, "tests/vulture_whitelist.py"], cwd=ROOT, capture_output=True, text=True, timeout=300
    )
    assert run.returncode == 0, (
        "vulture found unused code (delete it, or list it with a reason in "
        f"tests/vulture_whitelist.py):\n{run.stdout}{run.stderr}"
    )
