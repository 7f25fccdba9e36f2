"""The inline trainer: batched simulator + shared actor + learner in one process.

Reads top to bottom like the algorithm: seed -> env -> learner -> [collect a batch
of episodes -> train critic and actor -> log -> evaluate -> checkpoint] until the
env-step budget is spent. Deterministic for a seed: the policy's sampling uses its
own torch.Generator, battles are seeded per slot, and a checkpoint holds every
counter and RNG state so ``resume`` continues bit for bit.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np
import torch

from coma_dist.algo.learner import NonFiniteError, make_learner
from coma_dist.algo.schedules import epsilon_at
from coma_dist.config import Config, config_to_dict, save_config
from coma_dist.envs.factory import make_env
from coma_dist.nn.actor import load_flat_parameters
from coma_dist.service.process import default_threads
from coma_dist.train.episodes import action_frequencies
from coma_dist.train.evaluate import evaluate, evaluation_cost_note
from coma_dist.train.lag import LagTally
from coma_dist.train.lifecycle import (
    EVAL_SEED_OFFSET,
    RunLifecycle,
    next_multiple,
    resolve_device,
)
from coma_dist.train.progress import Progress
from coma_dist.train.rollout import RolloutCollector
from coma_dist.train.run_dir import (
    RESUME_FIXED,
    RunDir,
    check_resumable,
    claim_run_dir,
    default_run_dir,
    discard_failed_start,
    env_label,
    load_checkpoint,
)
from coma_dist.train.streaming import StreamingCollector


def env_state_dict(env) -> dict:
    """Everything needed to continue an env's battles identically (seeds, episode counters, state)."""
    if hasattr(env, "state_dict"):
        return env.state_dict()
    state = getattr(env, "state", None)
    if state is not None and dataclasses.is_dataclass(state):
        return {f.name: torch.from_numpy(np.ascontiguousarray(getattr(state, f.name)))
                for f in dataclasses.fields(state)}
    return {}


def load_env_state(env, saved: dict) -> bool:
    """Restore what ``env_state_dict`` saved; True when the env's episodes in progress continue.

    False for an env that saves nothing, or one that says it cannot restore its battles
    mid-episode (``resumes_episodes = False``, e.g. the third-party adapters): the caller must
    restart them. A state saved for another number of battles (the eval env after a change of
    ``eval.episodes``) is not loaded either: the battles start from their first episodes.
    """
    index = saved.get("episode_index")  # one per battle in our simulator's state and the adapters'
    if index is not None and tuple(index.shape) != (env.n_envs,):
        return False
    if hasattr(env, "load_state_dict"):
        env.load_state_dict(saved)
        return bool(getattr(env, "resumes_episodes", True))
    if saved and getattr(env, "state", None) is not None:
        for name, value in saved.items():
            setattr(env.state, name, value.numpy().copy())
        return True
    return False


class InlineTrainer(RunLifecycle):
    """Owns one run: env, eval env, learner, collectors, counters and the run directory."""

    def __init__(self, cfg: Config, quiet: bool = False) -> None:
        super().__init__()
        self.cfg, self.quiet = cfg, quiet
        torch.set_num_threads(cfg.torch_threads or default_threads())
        self.device = resolve_device(cfg.device)
        self.env = make_env(cfg.env, seed=cfg.seed)  # before the run directory: a failed start leaves none
        self.info = self.env.get_env_info()
        eval_envs = min(cfg.eval.episodes, 32)
        self.eval_env = make_env(cfg.env, seed=cfg.seed + EVAL_SEED_OFFSET, n_envs=eval_envs)
        self.run = RunDir(default_run_dir(cfg))
        if note := evaluation_cost_note(cfg, self.info["episode_limit"]):
            self._say(f"note: {note}")
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(cfg.seed)
            self.learner = make_learner(cfg, self.info, self.device)
        self.generator = torch.Generator().manual_seed(cfg.seed)
        self.eval_generator = torch.Generator().manual_seed(cfg.seed + EVAL_SEED_OFFSET)
        self.collector = StreamingCollector(self.env, self.learner.actor, cfg.actor, self.info, self.device,
                                            self.generator, batch_episodes=cfg.learner.batch_episodes)
        self.eval_collector = RolloutCollector(self.eval_env, self.learner.actor, cfg.actor,
                                               self.eval_env.get_env_info(), self.device, self.eval_generator)
        self.lags = LagTally()  # same-process policy lag of the streaming collector (docs/training.md)
        self.de, self.farm = None, None
        if cfg.algo == "de_coma":  # the DE coordinator with battles played in this process
            from coma_dist.train.de_coordinator import DECoordinator, LocalFarm

            self.farm = LocalFarm(cfg, self.device)
            self.de = DECoordinator(cfg, self.learner.actor, self.farm.submit)

    # ------------------------------------------------------------ checkpoints
    def checkpoint_payload(self) -> dict:
        return {
            "learner": self.learner.state_dict(),
            "counters": self.counters(),
            "rng": {"policy": self.generator.get_state(), "eval": self.eval_generator.get_state()},
            "env": env_state_dict(self.env), "eval_env": env_state_dict(self.eval_env),
            "collector": self.collector.state_dict(), "lags": self.lags.state_dict(),
            "config": config_to_dict(self.cfg), "env_info": dict(self.info),
            **({"de": self.de.state_dict(), "de_env_steps": self.farm.env_steps} if self.de is not None else {}),
        }

    def resume(self, path: str | Path | None = None) -> None:
        ckpt = load_checkpoint(path or self.run.root)
        check_resumable(ckpt, config_to_dict(self.cfg), dict(self.info), (*RESUME_FIXED, "env.n_envs"))
        self.learner.load_state_dict(ckpt["learner"])
        self.load_counters(ckpt["counters"])
        self.generator.set_state(ckpt["rng"]["policy"])
        self.eval_generator.set_state(ckpt["rng"]["eval"])
        continued = load_env_state(self.env, ckpt["env"])
        self.collector.load_state_dict(ckpt["collector"])
        if not continued:  # the env could not save its battles: restart them, keep the finished episodes
            self.collector.discard_in_progress()
            self._say(f"{env_label(self.cfg.env)} cannot restore episodes in progress: its battles restart "
                      "(finished episodes and everything else resume exactly)")
        if "lags" in ckpt:
            self.lags.load_state_dict(ckpt["lags"])
        if self.de is not None and "de" in ckpt:
            self.de.load_state_dict(ckpt["de"])
            self.farm.env_steps = int(ckpt["de_env_steps"])
        load_env_state(self.eval_env, ckpt["eval_env"])
        self.after_resume()
        self._say(f"resumed from t_env {self.t_env:,} ({self.updates:,} updates)")

    # ------------------------------------------------------------ the loop
    def run_evaluation(self, final: bool = False) -> dict:
        record: dict = {"kind": "eval", "t_env": self.t_env, "episodes": self.episodes, "final": final}
        modes = [m for m, on in (("greedy", self.cfg.eval.greedy), ("sampled", self.cfg.eval.sampled)) if on]
        episodes = self.cfg.eval.final_episodes if final else self.cfg.eval.episodes
        for mode in modes:
            result = evaluate(self.eval_collector, episodes, greedy=mode == "greedy")
            record[f"{mode}_win_rate"], record[f"{mode}_return"] = result["win_rate"], result["mean_return"]
            record[f"{mode}_length"] = result["mean_length"]
        self.last_test_win = record.get(f"{modes[0]}_win_rate") if modes else None
        self.run.log(record)
        return record

    def train(self) -> dict:
        cfg = self.cfg
        if not self.run.config_path.exists() or self.t_env == 0:
            save_config(cfg, self.run.config_path)
        progress = Progress(cfg.t_max, cfg.logging.progress_interval_s, self.t_env)
        next_ckpt = next_multiple(self.t_env, cfg.logging.checkpoint_interval)
        started = time.monotonic() - self.wall_s
        try:
            while self.t_env + self._budget_extra() < cfg.t_max:
                if cfg.eval.interval and self.t_env >= self.next_eval:
                    self.run_evaluation()
                    self.next_eval = next_multiple(self.t_env, cfg.eval.interval)
                epsilon = epsilon_at(cfg.exploration, self.t_env, self.episodes)
                self.collector.policy_version = self.updates
                batch, stats = self.collector.collect(epsilon)
                self.lags.add([{"version": v, "length": len(v) - 1} for v in self.collector.last_episodes_versions],
                              self.updates)
                self.t_env += stats.env_steps
                self.episodes += len(stats.lengths)
                train_stats = self.learner.train(batch.to(self.device), self.t_env, self.episodes)
                self.updates += 1
                if self.de is not None:
                    self._evolve()
                self.wall_s = time.monotonic() - started
                self.run.log({"kind": "train", "t_env": self.t_env, "episodes": self.episodes, "epsilon": epsilon,
                              "train_win_rate": float(stats.won.mean()), "train_return": float(stats.returns.mean()),
                              "train_length": float(stats.lengths.mean()),
                              "steps_per_s": self.t_env / max(self.wall_s, 1e-9),
                              "action_freq": action_frequencies(batch, self.info["n_actions"]), **train_stats})
                if not self.quiet:
                    progress.update(self.t_env, self.episodes, float(stats.won.mean()), float(stats.returns.mean()),
                                    epsilon, self.last_test_win)
                if cfg.logging.checkpoint_interval and self.t_env >= next_ckpt:
                    self.save_checkpoint()
                    next_ckpt = next_multiple(self.t_env, cfg.logging.checkpoint_interval)
        except KeyboardInterrupt:
            self._say("interrupted: saving a checkpoint")
            self.save_checkpoint()
            return self.finish(interrupted=True)
        except NonFiniteError as exc:
            self._say(f"stopping: {exc}")
            return self.finish(interrupted=True, error=str(exc))
        self.save_checkpoint()  # before the final evaluation, so a resumed run replays the same evals
        if not self.final_evaluation_done():  # a finished run resumed keeps its final test
            try:
                self.run_evaluation(final=True)
            except KeyboardInterrupt:
                self._say("interrupted during the final evaluation; resume to run it")
                return self.finish(interrupted=True)
        return self.finish()

    def _budget_extra(self) -> int:
        """Env steps besides training that count toward t_max (DE fitness with de.count_in_budget)."""
        return self.farm.env_steps if self.de is not None and self.cfg.de.count_in_budget else 0

    def _evolve(self) -> None:
        """DE-COMA: start an invocation when due, play its battles here, log it, adopt its best member."""
        self.de.step(self.t_env)
        self.farm.run(self.de, self.t_env)
        for record in self.de.take_records():
            self.run.log({**record, "de_env_steps": self.farm.env_steps})
        vector = self.de.take_result()
        if vector is not None:
            load_flat_parameters(self.learner.actor, torch.from_numpy(vector))

    def finish(self, interrupted: bool = False, error: str | None = None) -> dict:
        de = ({"de_invocations": self.de.invocation, "de_replacements": self.de.replacements,
               "de_env_steps": self.farm.env_steps} if self.de is not None else {})
        return self.finish_run("inline", interrupted, error, **self.lags.summary(), **de)

    def _say(self, text: str) -> None:
        if not self.quiet:
            print(text, flush=True)


def train_inline(cfg: Config, resume: str | bool | None = False, quiet: bool = False, force: bool = False) -> dict:
    """Train in one process; a fresh run refuses a run directory that holds one unless ``force`` archives it.

    ``resume``: True / ``"always"`` continues the latest checkpoint, ``"auto"`` does when there is one.
    """
    resume = claim_run_dir(default_run_dir(cfg), resume, force, say=None if quiet else print)
    with discard_failed_start(default_run_dir(cfg), resume):
        trainer = InlineTrainer(cfg, quiet=quiet)
        if resume:
            trainer.resume()
        return trainer.train()
