"""A checkpoint the OS will not write (full disk, read-only folder, file-size limit) must not cost the run.

The previous checkpoint stays intact and loadable, no temporary file is left behind, old checkpoints
are pruned only after a good write, the failure is counted and named in one line, and training goes
on (the inline trainer and the learner daemon share ``RunLifecycle.save_checkpoint``).
"""

from __future__ import annotations

import errno
import os
import re
import signal
import sys
import time

import pytest
import torch

from coma_dist.loader import load_config
from coma_dist.train.inline import train_inline
from coma_dist.train.lifecycle import RunLifecycle
from coma_dist.train.run_dir import RunDir, load_checkpoint

REAL_REPLACE = os.replace


def fail_checkpoint_renames(monkeypatch, err: int = errno.ENOSPC, after: int = 0) -> list[str]:
    """``os.replace`` onto a checkpoint fails with ``err`` after ``after`` good ones; returns the targets tried."""
    tried: list[str] = []

    def replace(src, dst, *args, **kwargs):
        if os.path.basename(str(dst)).startswith("ckpt_"):
            tried.append(str(dst))
            if len(tried) > after:
                raise OSError(err, os.strerror(err), str(src), None, str(dst))
        return REAL_REPLACE(src, dst, *args, **kwargs)

    monkeypatch.setattr(os, "replace", replace)
    return tried


def leftovers(run: RunDir) -> list[str]:
    return sorted(p.name for p in run.checkpoints.iterdir() if not p.name.endswith(".pt"))


class TinyTrainer(RunLifecycle):
    """The lifecycle alone: a payload of one tensor, hook calls recorded."""

    def __init__(self, root, payload_floats: int = 16, keep: int = 3) -> None:
        super().__init__()
        self.cfg = load_config(None, [f"run_dir={root}", f"logging.keep_checkpoints={keep}"])
        self.run = RunDir(root)
        self.info = {}
        self.payload_floats = payload_floats
        self.outcomes: list[tuple[str, float]] = []

    def checkpoint_payload(self) -> dict:
        return {"w": torch.full((self.payload_floats,), float(self.t_env)), "counters": self.counters()}

    def on_checkpoint(self, outcome: str, seconds: float) -> None:
        self.outcomes.append((outcome, seconds))

    def _say(self, text: str) -> None:
        pass


# ------------------------------------------------------------------ the run directory


@pytest.mark.parametrize("stage", ["write", "fsync", "replace"])
def test_a_failed_write_keeps_the_previous_checkpoint_and_leaves_no_temporary_file(tmp_path, monkeypatch, stage):
    run = RunDir(tmp_path / "run")
    first = run.save_checkpoint({"w": torch.ones(4)}, 100, keep=1)

    def boom(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")

    if stage == "replace":
        fail_checkpoint_renames(monkeypatch)
    elif stage == "fsync":
        monkeypatch.setattr(os, "fsync", boom)
    else:  # the data itself: a short write on a full disk
        real_fdopen = os.fdopen

        def fdopen(fd, *args, **kwargs):
            handle = real_fdopen(fd, *args, **kwargs)
            handle.write = boom
            return handle

        monkeypatch.setattr(os, "fdopen", fdopen)
    with pytest.raises(OSError, match="No space left"):
        run.save_checkpoint({"w": torch.full((4,), 2.0)}, 200, keep=1)
    with pytest.raises(OSError, match="No space left"):  # over a checkpoint of the same name: the old one stays
        run.save_checkpoint({"w": torch.full((4,), 3.0)}, 100, keep=1)
    monkeypatch.undo()
    assert run.list_checkpoints() == [first]  # not pruned by the failed writes (keep=1)
    assert leftovers(run) == []
    assert torch.equal(load_checkpoint(run.root)["w"], torch.ones(4))
    assert run.save_checkpoint({"w": torch.full((4,), 5.0)}, 300, keep=1).name == "ckpt_000000000300.pt"
    assert [p.name for p in run.list_checkpoints()] == ["ckpt_000000000300.pt"]  # pruned after a good one


# ------------------------------------------------------------------ the lifecycle both trainers share


def test_a_failed_checkpoint_is_counted_named_and_survived(tmp_path, monkeypatch, capsys):
    trainer = TinyTrainer(tmp_path / "run")
    trainer.t_env = 100
    good = trainer.save_checkpoint()
    tried = fail_checkpoint_renames(monkeypatch)
    trainer.t_env = 200
    assert trainer.save_checkpoint() is None  # no exception: a periodic checkpoint never ends training
    trainer.t_env = 300
    assert trainer.save_checkpoint() is None
    assert trainer.checkpoint_failures == 2
    assert [o for o, _ in trainer.outcomes] == ["ok", "io", "io"]
    lines = [line for line in capsys.readouterr().err.splitlines() if "checkpoint" in line]
    assert len(lines) == 2, lines
    assert tried[0] in lines[0] and "No space left on device (ENOSPC)" in lines[0]
    assert good.name in lines[0] and "training goes on" in lines[0]
    assert ".tmp" not in lines[0]  # the checkpoint's path, not the temporary file's
    monkeypatch.undo()
    assert trainer.run.list_checkpoints() == [good] and leftovers(trainer.run) == []
    assert float(load_checkpoint(trainer.run.root)["w"][0]) == 100


def test_a_refused_non_finite_checkpoint_is_counted(tmp_path):
    trainer = TinyTrainer(tmp_path / "run")
    trainer.checkpoint_payload = lambda: {"w": torch.tensor([float("nan")])}
    assert trainer.save_checkpoint() is None
    assert trainer.checkpoint_failures == 1 and trainer.outcomes[0][0] == "nonfinite"


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="RLIMIT_FSIZE and SIGXFSZ as on Linux")
def test_a_real_file_size_limit_is_survived(tmp_path, capsys):
    """The kernel refuses the write (EFBIG), as root too; nothing is monkeypatched."""
    import resource

    trainer = TinyTrainer(tmp_path / "run", payload_floats=16)
    trainer.t_env = 100
    good = trainer.save_checkpoint()
    trainer.payload_floats = 1 << 20  # a 4 MiB tensor over a 1 MiB limit
    trainer.t_env = 200
    soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
    handler = signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # else the kernel's signal ends the process
    try:
        resource.setrlimit(resource.RLIMIT_FSIZE, (1 << 20, hard))
        saved = trainer.save_checkpoint()
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))
        signal.signal(signal.SIGXFSZ, handler)
    assert saved is None and trainer.checkpoint_failures == 1
    assert "File too large (EFBIG)" in capsys.readouterr().err
    assert trainer.run.list_checkpoints() == [good] and leftovers(trainer.run) == []
    assert float(load_checkpoint(trainer.run.root)["w"][0]) == 100


# ------------------------------------------------------------------ the inline trainer, end to end

TINY = [
    "map=3m",
    "env.n_envs=4",
    "learner.batch_episodes=4",
    "eval.interval=0",
    "eval.episodes=4",
    "eval.final_episodes=4",
    "logging.checkpoint_interval=100",
    "logging.progress_interval_s=0",
    "logging.keep_checkpoints=1",
]


def test_inline_training_goes_on_through_failed_checkpoints(tmp_path, monkeypatch, capsys):
    tried = fail_checkpoint_renames(monkeypatch, errno.EROFS, after=1)  # the first is written, the rest fail
    summary = train_inline(load_config(None, [*TINY, f"run_dir={tmp_path / 'run'}", "t_max=300"]), quiet=True)
    monkeypatch.undo()
    run = RunDir(tmp_path / "run")
    assert summary["env_steps"] >= 300 and not summary["error"]  # trained to the end
    assert len(tried) >= 2 and summary["checkpoint_failures"] == len(tried) - 1
    assert [p.name for p in run.list_checkpoints()] == [os.path.basename(tried[0])]  # kept; keep=1 pruned nothing
    assert leftovers(run) == []
    assert load_checkpoint(run.root)["counters"]["t_env"] == int(re.search(r"(\d+)\.pt$", tried[0]).group(1))
    err = capsys.readouterr().err
    assert err.count("checkpoint NOT saved") == len(tried) - 1 and "Read-only file system (EROFS)" in err


def test_checkpoint_timings_are_reported(tmp_path):
    trainer = TinyTrainer(tmp_path / "run")
    started = time.perf_counter()
    trainer.save_checkpoint()
    ((outcome, seconds),) = trainer.outcomes
    assert outcome == "ok" and 0 <= seconds <= time.perf_counter() - started
