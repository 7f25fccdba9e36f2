"""``coma-learner``: the run driver fed by sockets; workers play the battles and the tests.

Messages this role sends: ``welcome`` / ``refuse`` (answer to a hello), ``heartbeat``
(every interval, to every live worker), ``credit`` (room for episodes), ``params``
(after every update, PUB), ``eval_task`` (test and fitness battles, to idle workers),
``bye`` (shutdown, or to a worker it does not know). One loop, one thread, the
driver's (``coma_dist/train/driver.py``); this class fills in its turns:

    between updates: pump the sockets (``learner/endpoint.py``) -> the control plane's
        housekeeping (liveness, tasks, credit, heartbeats)
    next batch: the intake's oldest fresh episodes, once the batch target is there
    after the update: bump the version, publish, export the figures

Training maths is ``coma_dist.algo.learner`` (the same object the inline trainer uses)
on batches made by ``coma_dist.train.episodes.episodes_to_batch``; test and DE fitness
jobs go to the workers through the task board (``learner/farm.py``).
"""

from __future__ import annotations

import secrets
import sys
import time

import numpy as np
import torch
from coma_dist.learner.control import ControlPlane, Snapshot
from coma_dist.learner.endpoint import LearnerEndpoint
from coma_dist.learner.exporter import TrainingExporter, learner_metrics
from coma_dist.learner.farm import TaskFarm
from coma_dist.learner.intake import EpisodeIntake

from coma_dist.algo.learner import make_learner
from coma_dist.config import VALUE_ALGOS, Config, config_to_dict
from coma_dist.envs.factory import make_env
from coma_dist.service.http import Health
from coma_dist.service.logs import emit
from coma_dist.service.process import StopFlag
from coma_dist.service.ratelog import RateLimitedLog
from coma_dist.train.driver import Batch, RunDriver
from coma_dist.train.episodes import episodes_to_batch
from coma_dist.train.evaluate import evaluation_cost_note
from coma_dist.train.lifecycle import resolve_device
from coma_dist.train.run_dir import RESUME_FIXED, RunDir, default_run_dir
from coma_dist.wire.episodes import make_spec
from coma_dist.wire.sockets import Endpoints, check_exposure


class LearnerService(RunDriver):
    MODE = "cluster"
    RESUME_FIXED = RESUME_FIXED  # the workers' battle counts may change across a restart

    def __init__(
        self, cfg: Config, quiet: bool = False, endpoints_file: str | None = None, stop: StopFlag | None = None
    ) -> None:
        super().__init__()
        check_exposure(cfg.cluster)
        self.cfg, self.c, self.quiet = cfg, cfg.cluster, quiet
        self.stop = stop if stop is not None else StopFlag()
        self._build_learner()
        self._build_service(endpoints_file)
        self.start_de()
        self.cpu_started = time.process_time()
        self.busy_s = 0.0  # seconds in training updates in this process

    def _build_learner(self) -> None:
        """The env's sizes (from a probe: before the run directory, so a failed start leaves none) and the learner."""
        cfg = self.cfg
        self.device = resolve_device(cfg.device)
        self.info = make_env(cfg.env, seed=cfg.seed, n_envs=1).get_env_info()
        self.run = RunDir(default_run_dir(cfg))
        if note := evaluation_cost_note(cfg, self.info["episode_limit"]):
            self._say(f"note: {note}")
        self.spec = make_spec(cfg.env.name, cfg.env.map, self.info, cfg.actor.noise_dim)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(cfg.seed)
            self.learner = make_learner(cfg, self.info, self.device)

    def _build_service(self, endpoints_file: str | None) -> None:
        """Metrics, sockets, the control plane, the intake and the farm, wired to each other."""
        self.session = secrets.token_hex(8)
        self.metrics = learner_metrics(self.cfg, self.run.root.name)
        self.exporter = TrainingExporter(self.metrics)
        self.health = Health(self.c.health_timeout_s)
        log = RateLimitedLog("coma-learner")
        self.endpoint = LearnerEndpoint(self.c, self.session, self.metrics, self.health, log, endpoints_file)
        send, snapshot = self.endpoint.send_control, self._snapshot
        self.control = ControlPlane(self.cfg, self.session, self.spec, send, self.metrics, snapshot, self._say, log)
        self.roster, self.tasks = self.control.roster, self.control.tasks
        off_policy = self.cfg.algo in VALUE_ALGOS  # learns from every episode: lag is measured, never a reason to drop
        self.intake = EpisodeIntake(self._intake_capacity(), None if off_policy else self.c.max_policy_lag)
        self.endpoint.route(self.control, self.intake, self.spec, lambda: self.version)
        self.farm = TaskFarm(self.tasks, self, self.c.eval_task_timeout_s, self._say)
        self.control.on_job_done, self.farm.on_done = self.farm.finished, self.job_done

    def bind(self) -> Endpoints:
        return self.endpoint.bind()

    def close(self) -> None:
        self.endpoint.close()

    @property
    def stopping(self) -> bool:
        return bool(self.stop)

    def live_workers(self) -> int:
        return len(self.roster)

    def _snapshot(self) -> Snapshot:
        return Snapshot(self.params(), self.version, self.epsilon(), config_to_dict(self.cfg), self.spec)

    def _intake_capacity(self) -> int:
        """The credit budget plus a message of slack per worker (late sends of revoked credit)."""
        return self.control.budget() + self.c.episodes_per_message * (1 + len(self.roster))

    def publish(self) -> None:
        self.endpoint.publish(self.params(), self.version, self.epsilon())

    # ------------------------------------------------------------ the driver's turns
    def train(self) -> dict:
        """Bind if not bound, publish the policy, say ready, and run the driver's loop."""
        if self.endpoint.sockets is None:
            self.bind()
        self.metrics.policy_version.set(self.version)
        self.publish()
        self.health.set_ready(True)
        return super().train()

    serve = train  # the daemon's word for it

    def between_updates(self) -> None:
        self.endpoint.pump(0 if len(self.intake) >= self.control.batch_target() else 20)
        self.housekeeping()

    def housekeeping(self) -> None:
        """The control plane's turn: liveness, tasks, credit within the budget, heartbeats."""
        self.control.housekeeping(len(self.intake), self.version)
        self.intake.capacity = self._intake_capacity()
        self.metrics.credit_budget.set(self.control.budget())

    def serve_control(self, timeout_ms: int) -> None:
        self.endpoint.pump(timeout_ms, episodes=False)
        self.housekeeping()

    def next_batch(self) -> Batch | None:
        episodes = self.intake.take(self.control.batch_target(), self.version)
        self.exporter.stale(self.intake.dropped_stale)
        if episodes is None:
            return None
        self.housekeeping()  # credit for the room just made, before the update keeps this loop busy
        return Batch(
            episodes_to_batch(episodes),
            int(sum(e["length"] for e in episodes)),
            np.array([e["won"] for e in episodes]),
            np.array([e["return"] for e in episodes]),
            np.array([e["length"] for e in episodes]),
        )

    def update(self, batch: Batch) -> dict:
        try:
            return super().update(batch)
        finally:  # a NonFiniteError too: the skip that ended training is counted
            self.exporter.skips(self.learner.counters["nonfinite_skips"])

    def after_update(self, batch: Batch, stats: dict, seconds: float) -> dict:
        self.publish()
        lags = self.intake.last_oldest_lags
        self.exporter.update(batch, seconds, lags, stats)
        self.busy_s += seconds
        return {
            "version": self.version,
            "policy_lag_mean": float(lags.mean()),
            "policy_lag_max": int(lags.max()),
            "workers": len(self.roster),
            "intake": len(self.intake),
            "update_s": seconds,
            "batch_episodes": len(batch.lengths),
            "credit_budget": self.control.budget(),
            "wall_s": self.elapsed_s(),
        }

    def after_adoption(self) -> None:
        self.version += 1
        self.publish()

    def on_de_record(self, record: dict) -> None:
        self.exporter.de_record(record)

    def on_eval_record(self, record: dict) -> None:
        self.exporter.eval_record(record)

    def on_late_job(self, result) -> None:
        self.metrics.eval_tasks.labels(event="late").inc()  # e.g. a job of an invocation lost to a resume

    def on_checkpoint(self, outcome: str, seconds: float) -> None:
        self.exporter.checkpoint(outcome, seconds)

    def on_stop(self, saved: bool) -> None:
        self.health.set_ready(False, "stopping")
        kept = "checkpoint saved" if saved else "the last checkpoint could not be written (see above)"
        self._say(f"stopping: {kept}" if self.stop else f"stopping after an error; {kept}")
        self.control.say_goodbye("learner stopping")  # not 'shutdown': the workers wait for a resumed learner

    def on_finished(self) -> None:
        self.control.say_goodbye("shutdown")  # before the plots: a worker must not give up on a silent learner first

    def progress_extra(self) -> str:
        lag = self.intake.lags.summary()
        return (
            f"workers {len(self.roster)} | lag p50 {lag['policy_lag_p50']:.0f} max {lag['policy_lag_max']:.0f} "
            f"| intake {len(self.intake)} | batch {self.control.batch_target()}"
        )

    # ------------------------------------------------------------ checkpoints and the summary
    def counters(self) -> dict:
        return {**super().counters(), "eval_env_steps": self.control.eval_env_steps}

    def checkpoint_extra(self) -> dict:
        return {"rng": {"torch": torch.random.get_rng_state()}, "intake": self.intake.state_dict()}

    def load_extra(self, ckpt: dict) -> None:
        self.exporter.skips_exported = self.learner.counters["nonfinite_skips"]  # the metric counts this process's
        if (latest := self.run.latest_checkpoint()) is not None:  # the last good write, for the checkpoint-age alert
            self.metrics.checkpoint_last_success.set(latest.stat().st_mtime)
        self.control.eval_env_steps = int(ckpt["counters"]["eval_env_steps"])
        torch.random.set_rng_state(ckpt["rng"]["torch"])
        self.intake.load_state_dict(ckpt["intake"])
        self.exporter.stale_exported = self.intake.dropped_stale

    def summary_extra(self) -> dict:
        return {
            "version": self.version,
            "eval_env_steps": self.control.eval_env_steps,
            "episodes_dropped_stale": self.intake.dropped_stale,
            **self.intake.lags.summary(),
            "learner_cpu_s": time.process_time() - self.cpu_started,
            "learner_busy_s": self.busy_s,
            **self.control.worker_figures(),
        }

    def _warn(self, text: str) -> None:
        emit("coma-learner", text, "warning", sys.stderr)

    def _say(self, text: str) -> None:
        if not self.quiet:
            emit("coma-learner", text)
