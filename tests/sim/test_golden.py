"""Today's battles, bit for bit: every trace of tests/sim/golden.py hashes as stored in tests/sim/data/golden.json."""

from __future__ import annotations

import json

from tests.sim.golden import DATA, compute, traces


def test_golden_traces_are_unchanged() -> None:
    want = json.loads(DATA.read_text())
    assert sorted(want) == sorted(name for name, *_ in traces())
    got = compute()
    assert {k: v for k, v in got.items() if want[k] != v} == {}
