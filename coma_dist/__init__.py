"""coma-dist: distributed COMA / DE-COMA with a batched micromanagement simulator."""

__version__ = "0.1.0"
