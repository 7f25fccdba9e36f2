"""The run directory: resolved config, metrics log, checkpoints, curves and summary.

``runs/<name>/config.yaml``, ``metrics.jsonl`` (one JSON object per update and per
evaluation), ``checkpoints/`` (atomic writes, newest kept), ``curves.png`` and
``summary.json``. Checkpoints are plain tensors and containers so they load with
``torch.load(weights_only=True)``; nothing is pickled.
"""

from __future__ import annotations

import io
import json
import math
import os
import tempfile
from pathlib import Path

import torch

CHECKPOINT_PREFIX = "ckpt_"


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write to a temporary file in the same folder, fsync, then rename over ``path``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name + ".", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as handle:
            handle.write(data)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_text(path: Path, text: str) -> None:
    atomic_write_bytes(path, text.encode())


def _all_finite(obj) -> bool:
    if isinstance(obj, torch.Tensor):
        return not obj.is_floating_point() or bool(torch.isfinite(obj).all())
    if isinstance(obj, dict):
        return all(_all_finite(v) for v in obj.values())
    if isinstance(obj, (list, tuple)):
        return all(_all_finite(v) for v in obj)
    if isinstance(obj, float):
        return math.isfinite(obj)
    return True


class RunDir:
    """Paths and writers of one run."""

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)
        self.checkpoints = self.root / "checkpoints"
        self.root.mkdir(parents=True, exist_ok=True)
        self.checkpoints.mkdir(exist_ok=True)
        self.config_path = self.root / "config.yaml"
        self.metrics_path = self.root / "metrics.jsonl"
        self.curves_path = self.root / "curves.png"
        self.summary_path = self.root / "summary.json"

    def log(self, record: dict) -> None:
        with self.metrics_path.open("a") as handle:
            handle.write(json.dumps(record) + "\n")

    def truncate_metrics(self, t_env: int) -> None:
        """On resume, drop metric lines written after the checkpoint (and the final evaluation)."""
        if not self.metrics_path.exists():
            return
        records = [json.loads(line) for line in self.metrics_path.read_text().splitlines() if line.strip()]
        kept = [json.dumps(r) for r in records if r.get("t_env", 0) <= t_env and not r.get("final")]
        atomic_write_text(self.metrics_path, "".join(line + "\n" for line in kept))

    def read_metrics(self) -> list[dict]:
        if not self.metrics_path.exists():
            return []
        return [json.loads(line) for line in self.metrics_path.read_text().splitlines() if line.strip()]

    def write_summary(self, summary: dict) -> None:
        atomic_write_text(self.summary_path, json.dumps(summary, indent=2) + "\n")

    def save_checkpoint(self, payload: dict, t_env: int, keep: int) -> Path | None:
        """Atomically write a checkpoint; refuse (return None) if it holds non-finite values."""
        if not _all_finite(payload):
            return None
        buffer = io.BytesIO()
        torch.save(payload, buffer)
        path = self.checkpoints / f"{CHECKPOINT_PREFIX}{t_env:012d}.pt"
        atomic_write_bytes(path, buffer.getvalue())
        for old in self.list_checkpoints()[:-keep] if keep > 0 else []:
            old.unlink(missing_ok=True)
        return path

    def list_checkpoints(self) -> list[Path]:
        return sorted(self.checkpoints.glob(f"{CHECKPOINT_PREFIX}*.pt"))

    def latest_checkpoint(self) -> Path | None:
        found = self.list_checkpoints()
        return found[-1] if found else None


def load_checkpoint(path: str | Path) -> dict:
    """Load a checkpoint safely (``weights_only=True``: tensors and containers only)."""
    path = Path(path)
    if path.is_dir():
        found = RunDir(path).latest_checkpoint() if (path / "checkpoints").is_dir() else None
        found = found or (sorted(path.glob(f"{CHECKPOINT_PREFIX}*.pt")) or [None])[-1]
        if found is None:
            raise FileNotFoundError(f"no checkpoint in {path}")
        path = found
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint not found: {path}")
    return torch.load(path, map_location="cpu", weights_only=True)
