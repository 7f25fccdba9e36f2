"""Optional third-party packages (the ``envs`` and ``viz`` extras) in tests."""

from __future__ import annotations

import importlib
import os

import pytest


def need(module: str):
    """The optional package, or a skip outside CI (under CI=true a missing package fails the test)."""
    if os.environ.get("CI") != "true":
        return pytest.importorskip(module)
    return importlib.import_module(module)
