"""Fixtures the wire tests share."""

from __future__ import annotations

import pytest
import zmq


@pytest.fixture
def ctx():
    """A fresh ZeroMQ context, destroyed without lingering at the end of the test."""
    context = zmq.Context()
    yield context
    context.destroy(linger=0)
