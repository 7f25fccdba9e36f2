"""The simulator's data error and the YAML reader of its data files, in a module of their own so that every
data loader (rosters, maps, the game-data table) raises the same error the same way."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml


class DataError(ValueError):
    """A malformed data file; the message names the file and the field."""


def read_yaml(path: Path) -> Any:
    """A data file's YAML; a syntax error is a ``DataError`` naming the file."""
    try:
        return yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise DataError(f"{path}: not valid YAML: {exc}") from exc
