"""The run driver: the training loop, written once for the inline trainer and the learner daemon.

It owns the schedule and the records of a run; where batches come from and who plays
the test and fitness battles are the trainer's:

    until the env-step budget (DE fitness included with de.count_in_budget) is spent:
        trainer's turn (the daemon serves its sockets)
        evaluation due? -> a job for the farm
        next batch (inline: collect; daemon: the intake) -> the learner's update
        DE-COMA: start an invocation when due, log its generations, adopt its best member
        train row in metrics.jsonl, progress line, checkpoint when due
    checkpoint -> final test (unless a finished run was resumed) -> curves and summary

A subclass (``train/inline.py``, ``learner/service.py``) sets ``cfg``, ``info``, ``run``,
``learner``, ``device`` and ``farm``, calls :meth:`start_de`, and provides
:meth:`next_batch`; the other hooks have defaults. Jobs finished by the farm come back
through :meth:`job_done`: evaluation rows are built only here, fitness goes to DE.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import torch

from coma_dist.algo.episode import EpisodeBatch
from coma_dist.algo.errors import NonFiniteError
from coma_dist.algo.schedules import epsilon_at
from coma_dist.config import config_to_dict, de_active, save_config
from coma_dist.nn.actor import flat_parameters, load_flat_parameters
from coma_dist.train.de_coordinator import DECoordinator
from coma_dist.train.episodes import action_frequencies
from coma_dist.train.evaluate import eval_modes
from coma_dist.train.farm import BattleJob, Farm, JobResult
from coma_dist.train.lifecycle import EVAL_SEED_OFFSET, RunLifecycle, next_multiple
from coma_dist.train.progress import Progress
from coma_dist.train.run_dir import RESUME_FIXED, check_resumable, load_checkpoint

EVAL_SEED_STRIDE = 100_003  # evaluation k plays battles seeded base + k * stride


@dataclass
class Batch:
    """One update's episodes and what the train row reports of them."""

    batch: EpisodeBatch
    env_steps: int
    won: np.ndarray
    returns: np.ndarray
    lengths: np.ndarray
    epsilon: float | None = None  # the epsilon they were played with (None: the schedule's after the update)


class RunDriver(RunLifecycle):
    MODE = "inline"  # the summary's ``mode``: 'inline' or 'cluster'
    RESUME_FIXED = (*RESUME_FIXED, "env.n_envs")  # config keys a resume must keep (the trainer's saved state)
    COUNTERS = (*RunLifecycle.COUNTERS, "eval_index", "version")
    farm: Farm
    device: torch.device
    quiet: bool

    def __init__(self) -> None:
        super().__init__()
        self.eval_index = 0  # evaluations submitted so far (their battles' seeds follow it)
        self.version = 0  # the policy version: one per update, one per DE adoption in the daemon
        self.de = None
        self.de_env_steps = 0  # env steps played in DE fitness battles
        self.final_record: dict | None = None
        # Scheduled tests whose rows are not written yet, in submission order (job id -> (job, its row once
        # played)). Rows leave in that order, so a test a slow or stopped worker held is never logged after a
        # later one; a checkpoint keeps the jobs, so a resume plays again exactly those it would have lost.
        self.pending_evals: dict[str, tuple[BattleJob, dict | None]] = {}
        self._started = time.monotonic()  # set again when the loop starts

    def start_de(self) -> None:
        """DE-COMA's coordinator, scoring members through this trainer's farm (after learner and farm exist)."""
        if de_active(self.cfg):
            self.de = DECoordinator(self.cfg, self.learner.actor, self._submit_fitness)

    # ------------------------------------------------------------ the trainer's side
    def next_batch(self) -> Batch | None:
        """The episodes of the next update, or None while there are not enough yet."""
        raise NotImplementedError

    def between_updates(self) -> None:
        """The trainer's turn at the top of every loop (the daemon serves its sockets here)."""

    def after_update(self, batch: Batch, stats: dict, seconds: float) -> dict:
        """The trainer's bookkeeping after an update; returns fields for the train row."""
        return {}

    def after_adoption(self) -> None:
        """DE replaced the actor's parameters (the daemon publishes them as a new version)."""

    def on_de_record(self, record: dict) -> None:
        """A DE generation or re-entry was logged (the daemon exports it as metrics)."""

    def on_eval_record(self, record: dict) -> None:
        """A test evaluation came back (the daemon exports its win rate)."""

    def on_late_job(self, result: JobResult) -> None:
        """A fitness result no invocation owns (e.g. one a resume abandoned)."""

    def on_stop(self, saved: bool) -> None:
        """Training stopped early (signal, interrupt or error) after the last checkpoint attempt."""

    def on_finished(self) -> None:
        """The final test is in (or could not be had); before the curves and summary are drawn."""

    def progress_extra(self) -> str:
        return ""

    def summary_extra(self) -> dict:
        return {}

    def checkpoint_extra(self) -> dict:
        """What the trainer checkpoints besides the learner, the counters and DE."""
        return {}

    def load_extra(self, ckpt: dict) -> None:
        """Restore what :meth:`checkpoint_extra` saved."""

    @property
    def stopping(self) -> bool:
        """True once a stop was asked for (the daemon's signals; inline stops by KeyboardInterrupt)."""
        return False

    # ------------------------------------------------------------ the loop
    def train(self) -> dict:
        """Train to ``t_max`` (or a stop), test, and return the run summary."""
        cfg = self.cfg
        if not self.run.config_path.exists() or self.t_env == 0:
            save_config(cfg, self.run.config_path)
        progress = Progress(cfg.t_max, cfg.logging.progress_interval_s, self.t_env)
        next_ckpt = next_multiple(self.t_env, cfg.logging.checkpoint_interval)
        self._started = time.monotonic() - self.wall_s
        error, interrupted = None, False
        try:
            while self.t_env + self.budget_extra() < cfg.t_max and not self.stopping:
                self.between_updates()
                if cfg.eval.interval and self.t_env >= self.next_eval:
                    self.submit_evaluation()
                    self.next_eval = next_multiple(self.t_env, cfg.eval.interval)
                batch = self.next_batch()
                record = self.update(batch) if batch is not None else None
                if self.de is not None:
                    self.evolve()
                if record is None:
                    continue
                self.wall_s = self.elapsed_s()
                record["steps_per_s"] = self.t_env / max(self.wall_s, 1e-9)
                self.run.log(record)
                if not self.quiet:
                    progress.update(
                        self.t_env,
                        self.episodes,
                        record["train_win_rate"],
                        record["train_return"],
                        record["epsilon"],
                        self.last_test_win,
                        extra=self.progress_extra(),
                    )
                if cfg.logging.checkpoint_interval and self.t_env >= next_ckpt:
                    self.save_checkpoint()
                    next_ckpt = next_multiple(self.t_env, cfg.logging.checkpoint_interval)
        except KeyboardInterrupt:
            interrupted = True
            self._say("interrupted: saving a checkpoint")
        except NonFiniteError as exc:
            error = str(exc)
            self._say(f"stopping: {exc}")
        self.wall_s = self.elapsed_s()
        return self.conclude(interrupted, error)

    def elapsed_s(self) -> float:
        """Training wall time of the run so far, earlier sessions of a resumed run included."""
        return time.monotonic() - self._started

    def update(self, batch: Batch) -> dict:
        """One learner update on ``batch``; the train row (without the speed, filled in by the loop)."""
        started = time.perf_counter()
        self.t_env += batch.env_steps
        self.episodes += len(batch.lengths)
        stats = self.learner.train(batch.batch.to(self.device), self.t_env, self.episodes)
        self.updates += 1
        self.version += 1
        extra = self.after_update(batch, stats, time.perf_counter() - started)
        epsilon = batch.epsilon if batch.epsilon is not None else self.epsilon()
        return {
            "kind": "train",
            "t_env": self.t_env,
            "episodes": self.episodes,
            "epsilon": epsilon,
            "train_win_rate": float(np.mean(batch.won)),
            "train_return": float(np.mean(batch.returns)),
            "train_length": float(np.mean(batch.lengths)),
            "action_freq": action_frequencies(batch.batch, self.info["n_actions"]),
            **extra,
            **stats,
        }

    def conclude(self, interrupted: bool, error: str | None) -> dict:
        """Checkpoint, then the final test unless stopped early; the summary either way."""
        saved = self.save_checkpoint() is not None  # before the final test: a resumed run replays the same tests
        if interrupted or error or self.stopping:
            self.on_stop(saved)
            return self.finish(interrupted=True, error=error)
        if not self.final_evaluation_done():  # a finished run resumed keeps its final test
            try:
                self.run_final_evaluation()
            except KeyboardInterrupt:
                self._say("interrupted during the final evaluation; resume to run it")
                return self.finish(interrupted=True)
        if self.stopping:  # stopped during the final test: a resumed run finishes it
            self.on_stop(saved)
            return self.finish(interrupted=True)
        self.on_finished()
        return self.finish()

    def budget_extra(self) -> int:
        """Env steps besides training that count toward t_max (DE fitness with de.count_in_budget)."""
        return self.de_env_steps if self.de is not None and self.cfg.de.count_in_budget else 0

    def epsilon(self) -> float:
        return float(epsilon_at(self.cfg.exploration, self.t_env, self.episodes))

    def params(self) -> np.ndarray:
        """The actor as one float32 vector (the wire's and the farm's order)."""
        return flat_parameters(self.learner.actor).detach().cpu().numpy().astype(np.float32)

    # ------------------------------------------------------------ evaluation
    def submit_evaluation(self, final: bool = False) -> str:
        """A test of the actor as it is now: ``eval.episodes`` battles per mode (``final_episodes`` at the end)."""
        ev = self.cfg.eval
        seed = self.cfg.seed + EVAL_SEED_OFFSET + self.eval_index * EVAL_SEED_STRIDE
        self.eval_index += 1
        job = BattleJob(
            "final" if final else "eval",
            self.params(),
            self.version,
            ev.final_episodes if final else ev.episodes,
            seed,
            eval_modes(ev),
            {"t_env": self.t_env, "episodes": self.episodes},
        )
        return self._submit_test(job)

    def _submit_test(self, job: BattleJob) -> str:
        job_id = self.farm.submit(job)
        if job.kind == "eval":
            self.pending_evals[job_id] = (job, None)
        self.farm.run_pending()
        return job_id

    def _log_tests_in_order(self) -> None:
        """Write the played tests' rows up to the first one still out."""
        while self.pending_evals:
            job_id, (_, record) = next(iter(self.pending_evals.items()))
            if record is None:
                return
            del self.pending_evals[job_id]
            self.run.log(record)

    def run_final_evaluation(self) -> bool:
        """The final test; True when its row is in metrics.jsonl."""
        self.submit_evaluation(final=True)
        self.farm.wait(lambda: self.final_record is not None and not self.pending_evals)
        if self.final_record is None:
            return False
        lost = [job.meta["t_env"] for job, record in self.pending_evals.values() if record is None]
        if lost:  # the farm gave up on a scheduled test: the rows of the others, then the final
            self._say(f"no result for the test(s) at t_env {lost}: their rows are missing")
            self.pending_evals = {key: entry for key, entry in self.pending_evals.items() if entry[1] is not None}
            self._log_tests_in_order()
        self.run.log(self.final_record)
        return True

    def job_done(self, result: JobResult) -> None:
        """A finished job from the farm: a test becomes an eval row, a fitness score goes to DE."""
        if result.kind == "fitness":
            if self.de is None or not self.de.owns(result.id):
                self.on_late_job(result)
                return
            self.de_env_steps += result.env_steps
            self.de.on_job_done(result.id, result.returns, self.t_env)
            return
        record = eval_record(result)
        self.last_test_win = record.get(f"{next(iter(result.modes))}_win_rate") if result.modes else None
        self.on_eval_record(record)
        if result.kind == "final":
            self.final_record = record  # logged once the final test is whole
        elif result.id in self.pending_evals:
            self.pending_evals[result.id] = (self.pending_evals[result.id][0], record)
            self._log_tests_in_order()
        else:
            self.run.log(record)

    # ------------------------------------------------------------ DE-COMA
    def _submit_fitness(self, params: np.ndarray, episodes: int, seed: int, meta: dict) -> str:
        mode = "greedy" if self.cfg.de.greedy else "sampled"
        return self.farm.submit(BattleJob("fitness", params, self.version, episodes, seed, [mode], meta))

    def evolve(self) -> None:
        """Start an invocation when due, play what the farm plays now, log DE's rows, adopt its best member."""
        self.de.step(self.t_env)
        self.farm.run_pending()
        for record in self.de.take_records():
            self.run.log({**record, "de_env_steps": self.de_env_steps})
            self.on_de_record(record)
        vector = self.de.take_result()
        if vector is not None:
            load_flat_parameters(self.learner.actor, torch.from_numpy(vector))
            self.after_adoption()

    # ------------------------------------------------------------ checkpoints
    def checkpoint_payload(self) -> dict:
        de = {"de": self.de.state_dict(), "de_env_steps": self.de_env_steps} if self.de is not None else {}
        return {
            "learner": self.learner.state_dict(),
            "counters": self.counters(),
            **self.checkpoint_extra(),
            **de,
            "pending_evals": [job_state(job) for job, _ in self.pending_evals.values()],
            "config": config_to_dict(self.cfg),
            "env_info": dict(self.info),
        }

    def load_counters(self, saved: dict) -> None:
        super().load_counters(saved)
        # absent in checkpoints written before the driver counted them for both trainers
        self.eval_index = int(saved.get("eval_index", 0))
        self.version = int(saved.get("version", self.updates))

    def resume(self) -> None:
        """Continue the run directory's latest checkpoint: learner, counters, DE and the trainer's own state."""
        ckpt = load_checkpoint(self.run.root)
        check_resumable(ckpt, config_to_dict(self.cfg), dict(self.info), self.RESUME_FIXED)
        self.learner.load_state_dict(ckpt["learner"])
        self.load_counters(ckpt["counters"])
        if self.de is not None and "de" in ckpt:
            self.de.load_state_dict(ckpt["de"])
            self.de_env_steps = int(ckpt["de_env_steps"])
        self.load_extra(ckpt)
        self.after_resume(ckpt.get("metrics_lines"))
        for state in ckpt.get("pending_evals", []):  # tests out when it was written: their rows come after it
            self._submit_test(job_from_state(state))
        self._say(f"resumed from t_env {self.t_env:,} ({self.updates:,} updates, version {self.version:,})")

    def finish(self, interrupted: bool = False, error: str | None = None) -> dict:
        de = (
            {
                "de_invocations": self.de.invocation,
                "de_replacements": self.de.replacements,
                "de_env_steps": self.de_env_steps,
            }
            if self.de is not None
            else {}
        )
        return self.finish_run(self.MODE, interrupted, error, **self.summary_extra(), **de)


def job_state(job: BattleJob) -> dict:
    """A test job as checkpoint data (tensors and plain values: loads with ``weights_only=True``)."""
    return {
        "kind": job.kind,
        "params": torch.from_numpy(np.asarray(job.params, dtype=np.float32).copy()),
        "version": int(job.version),
        "episodes": int(job.episodes),
        "seed": int(job.seed),
        "modes": list(job.modes),
        "meta": {key: int(value) for key, value in job.meta.items()},
    }


def job_from_state(state: dict) -> BattleJob:
    return BattleJob(
        state["kind"],
        state["params"].numpy(),
        state["version"],
        state["episodes"],
        state["seed"],
        list(state["modes"]),
        dict(state["meta"]),
    )


def eval_record(result: JobResult) -> dict:
    """The metrics.jsonl row of a test: per mode win rate, return, length and battles."""
    record = {
        "kind": "eval",
        "t_env": result.meta["t_env"],
        "episodes": result.meta["episodes"],
        "final": result.kind == "final",
        "version": result.version,
    }
    for mode, res in result.modes.items():
        record[f"{mode}_win_rate"], record[f"{mode}_return"] = res["win_rate"], res["mean_return"]
        record[f"{mode}_length"], record[f"{mode}_episodes"] = res["mean_length"], res["episodes"]
    return record
