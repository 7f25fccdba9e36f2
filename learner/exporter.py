"""What the learner daemon's training does, as Prometheus metrics (``coma_dist/metrics.py`` declares them).

Kept apart from the loop so the service reads as training: after each update, each
evaluation and DE row, each checkpoint attempt, it calls one method here.
"""

from __future__ import annotations

import math
import time
from collections import deque

import numpy as np

from coma_dist.config import Config, algo_label, de_active
from coma_dist.metrics import LearnerMetrics
from coma_dist.train.driver import Batch
from coma_dist.train.run_dir import env_label
from coma_dist.wire.base import PROTOCOL_VERSION


class TrainingExporter:
    def __init__(self, metrics: LearnerMetrics) -> None:
        self.m = metrics
        self.recent: deque[tuple[float, bool]] = deque(maxlen=200)  # the rolling return and win ratio
        self.skips_exported = 0  # the learner's nonfinite_skips already in coma_learner_nonfinite_skips_total
        self.stale_exported = 0  # the intake's dropped_stale already in coma_learner_episodes_dropped_total
        m = metrics  # (gauge, key in the update's stats): the actor-critic's names, then the value learners'
        self.health_gauges = (
            (m.critic_loss, "critic_loss"),
            (m.actor_loss, "actor_loss"),
            (m.critic_grad_norm, "critic_grad_norm"),
            (m.actor_grad_norm, "actor_grad_norm"),
            (m.policy_entropy, "entropy"),
            (m.critic_loss, "td_loss"),
            (m.critic_grad_norm, "grad_norm"),
        )

    def update(self, batch: Batch, seconds: float, lags: np.ndarray, stats: dict) -> None:
        m = self.m
        m.updates.inc()
        m.update_duration.observe(seconds)
        m.busy_seconds.inc(seconds)
        m.env_steps_trained.inc(batch.env_steps)
        m.episodes_trained.inc(len(batch.lengths))
        m.batch_episodes.set(len(batch.lengths))
        for lag in lags.tolist():
            m.policy_lag.observe(lag)
        self.recent.extend(zip(batch.returns.tolist(), batch.won.tolist(), strict=True))
        m.rolling_return.set(float(np.mean([r for r, _ in self.recent])))
        m.rolling_win.set(float(np.mean([w for _, w in self.recent])))
        self.health(stats)

    def health(self, stats: dict) -> None:
        """The update's losses, gradient norms and entropy; a skipped (NaN) one leaves the last finite values."""
        for gauge, key in self.health_gauges:
            value = stats.get(key)
            if value is not None and math.isfinite(value):
                gauge.set(value)

    def skips(self, total: int) -> None:
        """The learner's cumulative non-finite skips: this process's new ones go to the counter."""
        if total > self.skips_exported:
            self.m.nonfinite_skips.inc(total - self.skips_exported)
        self.skips_exported = total

    def stale(self, dropped_total: int) -> None:
        if dropped_total > self.stale_exported:
            self.m.episodes_dropped.labels(reason="stale").inc(dropped_total - self.stale_exported)
        self.stale_exported = dropped_total

    def de_record(self, record: dict) -> None:
        if record["event"] == "reentry":
            if record["replaced_actor"]:
                self.m.de_replacements.inc()
            return
        self.m.de_generation.set(record["generation"])
        for stat in ("best", "mean", "worst"):
            self.m.de_fitness.labels(stat=stat).set(record[f"{stat}_fitness"])
        self.m.de_diversity.set(record["diversity"])

    def eval_record(self, record: dict) -> None:
        win = record.get("greedy_win_rate", record.get("sampled_win_rate"))
        if win is not None:
            self.m.test_win.set(win)

    def checkpoint(self, outcome: str, seconds: float) -> None:
        if outcome == "ok":
            self.m.checkpoint_duration.observe(seconds)
            self.m.checkpoint_last_success.set(time.time())
        else:
            self.m.checkpoint_failures.labels(reason=outcome).inc()


def learner_metrics(cfg: Config, run_name: str) -> LearnerMetrics:
    """The learner's metric families, with the run's labels and the build's protocol version set."""
    metrics = LearnerMetrics(de=de_active(cfg))  # the coma_learner_de_* families only where DE runs
    metrics.set_build_info(PROTOCOL_VERSION)
    metrics.set_run_info(run=run_name, algo=algo_label(cfg), env=cfg.env.name, map=env_label(cfg.env))
    metrics.workers_expected.set(cfg.cluster.expected_workers)
    return metrics
