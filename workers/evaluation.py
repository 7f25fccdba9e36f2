"""The learner's evaluation tasks, answered on the worker: battles played with the task's parameters.

Evaluation (and DE-COMA's fitness jobs) runs where the battles are, as tasks: a parameter vector,
a battle count, a seed and greedy or sampled actions. The worker plays them with
``coma_dist.train.evaluate.play_battles`` (the library's, the same as in process) into a scratch
actor of its own, so the training policy and its battles are untouched, and answers with each
battle's return, win and length.
"""

from __future__ import annotations

import numpy as np
import torch

from coma_dist.config import Config
from coma_dist.envs.protocol import EnvInfo
from coma_dist.metrics import WorkerMetrics
from coma_dist.nn.inputs import make_actor
from coma_dist.train.evaluate import play_battles
from coma_dist.wire import messages as m
from coma_dist.wire.base import Message, WireError

MAX_TASK_EPISODES = 1024  # a larger task is refused as bad: a learner bug must not make a worker build a huge env


class Evaluation:
    """Answers ``eval_task`` messages of the learner session that welcomed the worker."""

    def __init__(self, cfg: Config, env_info: EnvInfo, device: torch.device, metrics: WorkerMetrics) -> None:
        self.env_cfg, self.actor_cfg, self.device, self.metrics = cfg.env, cfg.actor, device, metrics
        self.actor = make_actor(env_info, cfg.actor).to(device).eval().requires_grad_(False)
        self.n_params = sum(p.numel() for p in self.actor.parameters())

    def answer(self, msg: Message, session_id: str | None, sender: str) -> Message:
        """Play the task's battles with its parameters (epsilon 0); the ``eval_result`` with per-battle results.

        A task of another learner session, of an impossible size or with a vector that does not fit
        the actor raises WireError (a bad message), before any battle is built.
        """
        task = msg.body
        if task.session != session_id or not 0 < task.episodes <= MAX_TASK_EPISODES:
            raise WireError("fields", f"evaluation task {task.task[:40]!r} not for this session or size")
        params = msg.arrays["params"]
        if params.size != self.n_params:  # (play_battles' load would say the same, as a ValueError)
            raise WireError("shape", f"expected a 1-D vector of {self.n_params} values, got shape {params.shape}")
        stats = play_battles(
            self.env_cfg, self.actor_cfg, self.actor, params, task.episodes, task.seed, task.greedy, self.device
        )
        self.metrics.eval_tasks.inc()
        self.metrics.eval_env_steps.inc(int(stats.lengths.sum()))
        return m.make(
            m.EVAL_RESULT,
            sender=sender,
            task=task.task,
            arrays={
                "returns": stats.returns.astype(np.float32),
                "won": stats.won.astype(bool),
                "lengths": stats.lengths.astype(np.int32),
            },
        )
