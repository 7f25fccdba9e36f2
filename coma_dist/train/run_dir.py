"""The run directory: resolved config, metrics log, checkpoints, curves and summary.

``runs/<name>/config.yaml``, ``metrics.jsonl`` (one JSON object per update and per
evaluation), ``checkpoints/`` (atomic writes, newest kept), ``curves.png`` and
``summary.json``. Checkpoints are plain tensors and containers so they load with
``torch.load(weights_only=True)``; nothing is pickled.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import re
import shutil
import tempfile
import time
from pathlib import Path

import torch

from coma_dist.config import algo_label

CHECKPOINT_PREFIX = "ckpt_"
RUN_FILES = ("config.yaml", "metrics.jsonl", "summary.json")  # what a run leaves behind (besides checkpoints)


class RunDirInUse(ValueError):
    """A fresh run was asked for in a directory that already holds one."""


def env_label(env_cfg) -> str:
    """A file-name-safe name of the configured env: the map for our simulator, else the env's id or class.

    Run directories, plot titles and summaries use it, so a gymnasium run is not labelled with the
    simulator's default map.
    """
    args = dict(env_cfg.args)
    if env_cfg.name == "smac_sim":
        label = env_cfg.map
    elif env_cfg.name == "smaclite":  # a SMAClite map name, or the stem of its map file
        label = f"smaclite_{Path(env_cfg.map).stem}"
    elif args.get("id"):
        label = f"{env_cfg.name}_{args['id']}"
    elif env_cfg.name == "smac_api":  # its class, and its kwargs.map_name (the loader puts it in env.map)
        label = "_".join(p for p in ("smac_api", str(args.get("cls", "")).rsplit(":", 1)[-1], env_cfg.map) if p)
    elif ":" in env_cfg.name:
        label = env_cfg.name.rsplit(":", 1)[-1]
    else:
        label = env_cfg.name
    return re.sub(r"[^A-Za-z0-9_.-]+", "-", label).strip("-.") or "env"


def default_run_dir(cfg) -> str:
    """``cfg.run_dir``, else ``runs/<env label>_<algo>_s<seed>``."""
    return cfg.run_dir or f"runs/{env_label(cfg.env)}_{algo_label(cfg)}_s{cfg.seed}"


def held_run(root: str | Path) -> list[str]:
    """What in ``root`` shows it already holds a run (empty when it does not)."""
    root = Path(root)
    found = [name for name in RUN_FILES if (root / name).is_file()]
    ckpts = sorted((root / "checkpoints").glob(f"{CHECKPOINT_PREFIX}*.pt")) if (root / "checkpoints").is_dir() else []
    return found + ([f"{len(ckpts)} checkpoint(s)"] if ckpts else [])


def claim_fresh(root: str | Path, force: bool = False) -> Path | None:
    """Make ``root`` ready for a fresh run: refuse one that holds a run, or with ``force`` archive it.

    Appending a new run to an old one's metrics would silently mix two runs in every curve and
    summary, so this refuses unless told; the archive keeps the old run (returned), never deletes it.
    """
    root = Path(root)
    held = held_run(root)
    if not held:
        return None
    if not force:
        raise RunDirInUse(
            f"run directory {root} already holds a run ({', '.join(held)}); pass --resume to "
            f"continue it, --force to archive it and start fresh, or choose another run_dir=..."
        )
    stamp = time.strftime("%Y%m%d-%H%M%S")
    archive = root.with_name(f"{root.name}.archived-{stamp}")
    n = 1
    while archive.exists():
        n += 1
        archive = root.with_name(f"{root.name}.archived-{stamp}-{n}")
    root.rename(archive)
    return archive


@contextlib.contextmanager
def discard_failed_start(root: str | Path, resume: bool):
    """A fresh start that fails before its first update or checkpoint leaves no run directory behind.

    A misspelt option, a missing map file or an env with the wrong shapes would otherwise leave an empty
    ``runs/<name>/`` (or one holding only config.yaml) that the next start reads as a run. A directory that
    existed before keeps what was in it; a resumed run, or one that has trained, is never touched.
    """
    root = Path(root)
    existed = root.exists()
    try:
        yield
    except BaseException:
        if not resume and not _has_trained(root):
            if existed:
                for name in (*RUN_FILES, "curves.png", "actions.png"):
                    (root / name).unlink(missing_ok=True)
                with contextlib.suppress(OSError):
                    (root / "checkpoints").rmdir()  # only when empty
            else:
                shutil.rmtree(root, ignore_errors=True)
        raise


def _has_trained(root: Path) -> bool:
    if any((root / "checkpoints").glob(f"{CHECKPOINT_PREFIX}*.pt")):
        return True
    metrics = root / "metrics.jsonl"
    return metrics.is_file() and '"kind": "train"' in metrics.read_text()


def claim_run_dir(root: str | Path, resume: str | bool | None, force: bool = False, say=None) -> bool:
    """Whether to resume ``root``: ``always`` (or True) does, ``auto`` when it holds a checkpoint; else claim it fresh.

    ``auto`` without a checkpoint archives what an earlier start left (a run killed before its first
    checkpoint, a failed start), so a restart policy never stops at "already holds a run".
    """
    if resume is True or resume == "always":
        return True
    checkpoints = Path(root, "checkpoints")
    if resume == "auto" and checkpoints.is_dir() and any(checkpoints.glob(f"{CHECKPOINT_PREFIX}*.pt")):
        return True
    archived = claim_fresh(root, force or resume == "auto")
    if archived is not None and say is not None:
        say(f"no checkpoint in {root}; what an earlier start left there is kept in {archived}")
    return False


def through_defaults(saved: dict) -> dict | None:
    """A saved config as today's ``config_to_dict`` (keys added since at their defaults); None if invalid now."""
    from coma_dist.config import Config, ConfigError, build_dataclass, config_to_dict

    try:
        return config_to_dict(build_dataclass(Config, saved))
    except ConfigError:
        return None


def finished_summary(root: str | Path, config: dict) -> dict | None:
    """The summary of a finished run in ``root`` trained with exactly ``config``, else None.

    Long benchmarks run many runs; this lets a rerun skip the ones already done with the same
    settings instead of training them again (or archiving them). The saved config is read
    through the current defaults, so a key added since (at its default) does not make a
    finished run look different; a key since removed does.
    """
    import yaml

    root = Path(root)
    summary_path, config_path = root / "summary.json", root / "config.yaml"
    if not (summary_path.is_file() and config_path.is_file()):
        return None
    try:
        saved = through_defaults(yaml.safe_load(config_path.read_text()) or {})
        summary = json.loads(summary_path.read_text())
    except (OSError, ValueError, yaml.YAMLError):
        return None
    if saved is None:
        return None
    same = saved == yaml.safe_load(yaml.safe_dump(config, sort_keys=False))
    done = isinstance(summary, dict) and not summary.get("interrupted") and not summary.get("error")
    return summary if same and done else None


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write to a temporary file in the same folder, fsync, then rename over ``path``.

    Any failure (a full disk, a read-only or vanished folder, a file-size limit) raises, leaves ``path``
    as it was (the old file, or none) and removes the temporary file.
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name + ".", suffix=".tmp")
    try:
        try:
            handle = os.fdopen(fd, "wb")
        except BaseException:
            os.close(fd)
            raise
        with handle:
            handle.write(data)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):  # the original error is the one to report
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

    def metrics_lines(self) -> int:
        """How many lines metrics.jsonl holds now (a checkpoint records it: what a resume keeps)."""
        if not self.metrics_path.exists():
            return 0
        with self.metrics_path.open("rb") as handle:
            return sum(1 for line in handle if line.strip())

    def truncate_metrics(self, t_env: int, lines: int | None = None) -> None:
        """On resume, drop metric lines written after the checkpoint.

        ``lines``: how many the file held when the checkpoint was written; the rest go, whatever their
        t_env (an evaluation logged just after a checkpoint at the same step would otherwise stay, and the
        resumed run, whose state has it still due, would write it again). Without it (checkpoints from
        before the count) lines with a t_env beyond the checkpoint's go. A final evaluation at the
        checkpoint's step stays either way: resuming a finished run must not replace its larger final test.
        """
        if not self.metrics_path.exists():
            return
        records = [json.loads(line) for line in self.metrics_path.read_text().splitlines() if line.strip()]
        if lines is None:
            kept = [r for r in records if r.get("t_env", 0) <= t_env]
        else:
            final = [r for r in records[lines:] if r.get("kind") == "eval" and r.get("final") and r["t_env"] == t_env]
            kept = records[:lines] + final
        atomic_write_text(self.metrics_path, "".join(json.dumps(r) + "\n" for r in kept))

    def read_metrics(self) -> list[dict]:
        if not self.metrics_path.exists():
            return []
        return [json.loads(line) for line in self.metrics_path.read_text().splitlines() if line.strip()]

    def write_summary(self, summary: dict) -> None:
        atomic_write_text(self.summary_path, json.dumps(summary, indent=2) + "\n")

    def checkpoint_path(self, t_env: int) -> Path:
        return self.checkpoints / f"{CHECKPOINT_PREFIX}{t_env:012d}.pt"

    def save_checkpoint(self, payload: dict, t_env: int, keep: int) -> Path | None:
        """Atomically write a checkpoint; refuse (return None) if it holds non-finite values.

        A failed write raises ``OSError`` and changes nothing: no temporary file is left and the older
        checkpoints are only pruned (to the newest ``keep``) after a write that succeeded.
        """
        if not _all_finite(payload):
            return None
        buffer = io.BytesIO()
        torch.save(payload, buffer)
        path = self.checkpoint_path(t_env)
        atomic_write_bytes(path, buffer.getvalue())
        for old in self.list_checkpoints()[:-keep] if keep > 0 else []:
            with contextlib.suppress(OSError):  # the new checkpoint is written; an old one left over is harmless
                old.unlink(missing_ok=True)
        return path

    def list_checkpoints(self) -> list[Path]:
        return sorted(self.checkpoints.glob(f"{CHECKPOINT_PREFIX}*.pt"))

    def latest_checkpoint(self) -> Path | None:
        found = self.list_checkpoints()
        return found[-1] if found else None


# settings the saved state depends on: a resume that changes one would fail deep inside torch or numpy (or
# continue our simulator's battles on another map). env.args may change (e.g. vector: subprocess); what they
# do to the env's sizes is caught by comparing get_env_info() with the checkpoint's.
RESUME_FIXED = ("algo", "env.name", "env.map", "actor", "critic")
DE_FIXED = ("de.np",)  # the saved population's size, wherever DE runs


def _flat(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        out.update(_flat(v, key + ".") if isinstance(v, dict) and v else {key: v})
    return out


def check_resumable(ckpt: dict, config: dict, env_info: dict, fixed: tuple[str, ...] = RESUME_FIXED) -> None:
    """Raise ValueError naming every setting and env size that differs from the checkpoint's, where it must not.

    ``env_info``'s sizes are compared except ``n_envs`` (pin ``env.n_envs`` in ``fixed`` where it matters:
    the inline trainer restores every battle; the learner daemon's workers may run any number).

    ``config`` is today's ``config_to_dict``; the saved one is read through today's defaults, so a key added
    since (at its default) is no difference. Other settings (``t_max``, learning rates, ...) may change.
    """
    raw = ckpt.get("config") or {}
    before, now = _flat(through_defaults(raw) or raw), _flat(config)
    de_now = now.get("algo") == "de_coma" or bool(now.get("de.enabled"))
    fixed = (*fixed, *(DE_FIXED if de_now else ()))
    pinned = [k for k in sorted(set(before) | set(now)) if any(k == f or k.startswith(f + ".") for f in fixed)]
    diffs = [f"{k} (checkpoint {before.get(k)!r}, now {now.get(k)!r})" for k in pinned if before.get(k) != now.get(k)]
    saved_info = ckpt.get("env_info") or {}
    diffs += [
        f"env {k} (checkpoint {saved_info[k]}, now {v})"
        for k, v in env_info.items()  # e.g. another
        if k != "n_envs" and k in saved_info and saved_info[k] != v
    ]  # package version's obs size
    if diffs:
        raise ValueError(
            "cannot resume: " + "; ".join(diffs) + ". Resume with the checkpoint's settings, or "
            "start a fresh run there with --force instead of --resume (the old one is archived)"
        )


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
