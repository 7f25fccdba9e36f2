"""A run's life in its directory, written once for both ways to train (inline and the learner daemon).

Both trainers keep the same counters (env steps, episodes, updates, the next evaluation,
wall time), checkpoint them with the learner, resume them (dropping the metric lines
written after the checkpoint), and finish with the same curves, action plot and summary.
What differs, what each checkpoints besides (collectors and envs inline; the intake,
policy version and evaluation index in the cluster), stays with the trainer.
"""

from __future__ import annotations

import errno
import sys
import time
from pathlib import Path

import torch

from coma_dist.config import Config, algo_label
from coma_dist.service.logs import emit
from coma_dist.train.episodes import action_names
from coma_dist.train.plots import plot_action_frequencies, plot_curves
from coma_dist.train.run_dir import RunDir, env_label
from coma_dist.train.summary import summarise

EVAL_SEED_OFFSET = 1_000_003  # eval battles never share seeds with training battles


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise RuntimeError(f"device {name!r} requested but CUDA is not available")
    return torch.device(name)


def describe_os_error(err: OSError) -> str:
    """``No space left on device (ENOSPC)``: the OS's words and the errno's name, without temporary file names."""
    if err.errno is None or not err.strerror:
        return str(err) or type(err).__name__
    return f"{err.strerror} ({errno.errorcode.get(err.errno, err.errno)})"


def next_multiple(t: int, interval: int) -> int:
    """The first multiple of ``interval`` after ``t`` (never, for an interval of 0)."""
    return (t // interval + 1) * interval if interval else 1 << 62


class RunLifecycle:
    """Counters, checkpoints, resume and the closing summary of one run directory (a trainer's base class).

    A subclass sets ``cfg``, ``run`` and ``info`` and provides ``checkpoint_payload()`` (holding
    ``counters()``) and ``_say``.
    """

    COUNTERS = ("t_env", "episodes", "updates", "next_eval", "wall_s")
    cfg: Config
    run: RunDir
    info: dict

    def __init__(self) -> None:
        self.t_env = self.episodes = self.updates = self.next_eval = 0
        self.wall_s = 0.0
        self.last_test_win: float | None = None
        self.checkpoint_failures = 0  # checkpoints not written by this process (not saved in the checkpoint)

    def checkpoint_payload(self) -> dict:
        raise NotImplementedError

    def _say(self, text: str) -> None:
        raise NotImplementedError

    def counters(self) -> dict:
        return {k: getattr(self, k) for k in self.COUNTERS}

    def load_counters(self, saved: dict) -> None:
        self.t_env, self.episodes, self.updates = int(saved["t_env"]), int(saved["episodes"]), int(saved["updates"])
        self.next_eval, self.wall_s = int(saved["next_eval"]), float(saved["wall_s"])

    def save_checkpoint(self) -> Path | None:
        """The trainer's payload as the checkpoint at the current t_env; its path, or None when none was written.

        Never one with non-finite values. A write the OS fails (a full disk, a read-only folder, a file-size
        limit) does not end training: the previous checkpoint is kept, one line names the path and the error,
        ``checkpoint_failures`` counts it (the summary reports it) and ``on_checkpoint`` hears of it.
        """
        started = time.perf_counter()
        try:
            payload = {**self.checkpoint_payload(), "metrics_lines": self.run.metrics_lines()}
            path = self.run.save_checkpoint(payload, self.t_env, self.cfg.logging.keep_checkpoints)
        except OSError as err:
            self.checkpoint_failures += 1
            kept = self.run.latest_checkpoint()
            self._warn(
                f"checkpoint NOT saved: writing {self.run.checkpoint_path(self.t_env)} failed: "
                f"{describe_os_error(err)}; kept {kept.name if kept else 'no earlier checkpoint'}, training "
                f"goes on ({self.checkpoint_failures} checkpoint failure(s) in this run)"
            )
            self.on_checkpoint("io", time.perf_counter() - started)
            return None
        if path is None:
            self.checkpoint_failures += 1
            self._warn("refusing to write a checkpoint with non-finite values; the previous one is kept")
            self.on_checkpoint("nonfinite", time.perf_counter() - started)
            return None
        self.on_checkpoint("ok", time.perf_counter() - started)
        return path

    def on_checkpoint(self, outcome: str, seconds: float) -> None:
        """A hook for each checkpoint attempt: ``outcome`` is ``ok``, ``io`` (an OSError) or ``nonfinite``."""

    def _warn(self, text: str) -> None:
        """A line the operator must see, ``--quiet`` or not (stderr)."""
        emit("", text, "warning", sys.stderr)

    def after_resume(self, metrics_lines: int | None = None) -> None:
        """Drop the metric lines written after the checkpoint (it holds their count, ``metrics_lines``); pick up the
        last test win rate for progress lines."""
        self.run.truncate_metrics(self.t_env, metrics_lines)
        evals = [r for r in self.run.read_metrics() if r.get("kind") == "eval"]
        self.last_test_win = evals[-1].get("greedy_win_rate", evals[-1].get("sampled_win_rate")) if evals else None

    def final_evaluation_done(self, records: list[dict] | None = None) -> bool:
        """metrics.jsonl holds a final evaluation at this t_env (a finished run resumed: never replay or replace it)."""
        records = self.run.read_metrics() if records is None else records
        return any(r.get("kind") == "eval" and r.get("final") and r.get("t_env") == self.t_env for r in records)

    def finish_run(self, mode: str, interrupted: bool = False, error: str | None = None, **extra) -> dict:
        """Plots and summary.json from metrics.jsonl; ``extra`` adds the trainer's own figures.

        A run whose final evaluation did not complete is ``interrupted`` whatever stopped it, so
        ``finished_summary`` never takes it for a finished one and a resume runs that evaluation.
        """
        records = self.run.read_metrics()
        final_done = self.final_evaluation_done(records)
        interrupted = interrupted or not final_done
        title = f"{env_label(self.cfg.env)} {algo_label(self.cfg)}" + (" (cluster)" if mode == "cluster" else "")
        plot_curves(records, self.run.curves_path, title)
        plot_action_frequencies(
            records, self.run.root / "actions.png", title, action_names(self.cfg.env.name, self.info["n_actions"])
        )
        summary = summarise(records, self.t_env, self.episodes, self.updates, self.wall_s)
        summary.update(
            {
                "interrupted": interrupted,
                "final_evaluation": final_done,
                "error": error,
                "run_dir": str(self.run.root),
                "map": env_label(self.cfg.env),
                "algo": algo_label(self.cfg),
                "seed": self.cfg.seed,
                "mode": mode,
                "checkpoint_failures": self.checkpoint_failures,
                **extra,
            }
        )
        self.run.write_summary(summary)
        return summary
