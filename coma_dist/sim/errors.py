"""The simulator's data error, in a module of its own so that every data loader can raise it."""

from __future__ import annotations


class DataError(ValueError):
    """A malformed data file; the message names the file and the field."""
