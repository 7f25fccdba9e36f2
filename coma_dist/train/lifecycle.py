"""A run's life in its directory, written once for both ways to train (inline and the learner daemon).

Both trainers keep the same counters (env steps, episodes, updates, the next evaluation,
wall time), checkpoint them with the learner, resume them (dropping the metric lines
written after the checkpoint), and finish with the same curves, action plot and summary.
What differs, what each checkpoints besides (collectors and envs inline; the intake,
policy version and evaluation index in the cluster), stays with the trainer.
"""

from __future__ import annotations

import torch

from coma_dist.config import Config
from coma_dist.train.episodes import action_names
from coma_dist.train.plots import plot_action_frequencies, plot_curves
from coma_dist.train.run_dir import RunDir, env_label
from coma_dist.train.summary import summarise

EVAL_SEED_OFFSET = 1_000_003  # eval battles never share seeds with training battles


def default_run_dir(cfg: Config) -> str:
    return cfg.run_dir or f"runs/{env_label(cfg.env)}_{cfg.algo}_s{cfg.seed}"


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise RuntimeError(f"device {name!r} requested but CUDA is not available")
    return torch.device(name)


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

    def checkpoint_payload(self) -> dict:
        raise NotImplementedError

    def _say(self, text: str) -> None:
        raise NotImplementedError

    def counters(self) -> dict:
        return {k: getattr(self, k) for k in self.COUNTERS}

    def load_counters(self, saved: dict) -> None:
        self.t_env, self.episodes, self.updates = int(saved["t_env"]), int(saved["episodes"]), int(saved["updates"])
        self.next_eval, self.wall_s = int(saved["next_eval"]), float(saved["wall_s"])

    def save_checkpoint(self) -> None:
        """The trainer's payload as the checkpoint at the current t_env (never one with non-finite values)."""
        path = self.run.save_checkpoint(self.checkpoint_payload(), self.t_env, self.cfg.logging.keep_checkpoints)
        if path is None:
            self._say("refusing to write a checkpoint with non-finite values; the previous one is kept")

    def after_resume(self) -> None:
        """Drop the metric lines written after the checkpoint; pick up the last test win rate for progress lines."""
        self.run.truncate_metrics(self.t_env)
        evals = [r for r in self.run.read_metrics() if r.get("kind") == "eval"]
        self.last_test_win = evals[-1].get("greedy_win_rate", evals[-1].get("sampled_win_rate")) if evals else None

    def finish_run(self, mode: str, interrupted: bool = False, error: str | None = None, **extra) -> dict:
        """Plots and summary.json from metrics.jsonl; ``extra`` adds the trainer's own figures."""
        records = self.run.read_metrics()
        title = f"{env_label(self.cfg.env)} {self.cfg.algo}" + (" (cluster)" if mode == "cluster" else "")
        plot_curves(records, self.run.curves_path, title)
        plot_action_frequencies(records, self.run.root / "actions.png", title,
                                action_names(self.cfg.env.name, self.info["n_actions"]))
        summary = summarise(records, self.t_env, self.episodes, self.updates, self.wall_s)
        summary.update({"interrupted": interrupted, "error": error, "run_dir": str(self.run.root),
                        "map": env_label(self.cfg.env), "algo": self.cfg.algo, "seed": self.cfg.seed, "mode": mode,
                        **extra})
        self.run.write_summary(summary)
        return summary
