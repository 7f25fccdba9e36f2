"""Rules the test suite keeps so that it cannot hide a failure.

An ``importorskip`` of the project's own modules would turn an import error into a skip, and a
bare ``importorskip`` of an optional tool would skip under CI too: optional packages go through
``tests/helpers/optional.need`` and external tools through ``tests/helpers/prometheus.require_binary``,
which fail under ``CI=true``.
"""

from __future__ import annotations

import re
from pathlib import Path

TESTS = Path(__file__).resolve().parent
HELPERS = {TESTS / "helpers" / "optional.py"}
IMPORTORSKIP = re.compile(r"importorskip\(\s*['\"]([\w.]+)['\"]")


def test_no_test_skips_on_a_missing_module_by_itself():
    found = []
    for path in sorted(TESTS.rglob("*.py")):
        if path in HELPERS or path == Path(__file__).resolve():
            continue
        for match in IMPORTORSKIP.finditer(path.read_text()):
            found.append(f"{path.relative_to(TESTS)}: importorskip({match.group(1)!r})")
    assert not found, "use tests.helpers.optional.need (fails under CI) instead:\n" + "\n".join(found)


def test_the_rule_sees_an_importorskip():
    assert IMPORTORSKIP.search('pytest.importorskip("coma_dist.sim.features")').group(1) == "coma_dist.sim.features"
