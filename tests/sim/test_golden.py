"""Today's battles, bit for bit: every trace of tests/sim/golden.py hashes as stored in tests/sim/data/golden.json.

The traces run in a few chunks, so that parallel test processes share them instead of one process taking all.
"""

from __future__ import annotations

import json

import pytest

from tests.sim.golden import DATA, compute, traces

CHUNKS = 4
NAMES = sorted(name for name, *_ in traces())


def test_the_stored_digests_are_those_of_every_trace() -> None:
    assert sorted(json.loads(DATA.read_text())) == NAMES


@pytest.mark.parametrize("chunk", range(CHUNKS))
def test_golden_traces_are_unchanged(chunk: int) -> None:
    want = json.loads(DATA.read_text())
    got = compute(only=set(NAMES[chunk::CHUNKS]))
    assert len(got) == len(NAMES[chunk::CHUNKS])
    assert {k: v for k, v in got.items() if want[k] != v} == {}
