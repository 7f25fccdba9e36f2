"""Evaluation tasks answered on the worker: played with the task's parameters, seeded; a bad task is a bad message."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from coma_dist.workers.evaluation import Evaluation

from coma_dist.config import Config, EnvConfig
from coma_dist.envs.factory import make_env
from coma_dist.metrics import WorkerMetrics
from coma_dist.wire import messages as m
from coma_dist.wire.base import Message, WireError


def test_an_evaluation_task_is_played_with_its_parameters_and_a_bad_one_is_a_bad_message():
    cfg, cpu, metrics = Config(env=EnvConfig(name="matrix_game", n_envs=2)), torch.device("cpu"), WorkerMetrics()
    ev = Evaluation(cfg, make_env(cfg.env, seed=0, n_envs=2).get_env_info(), cpu, metrics)

    def task(session: str = "s1", episodes: int = 3, size: int = ev.n_params) -> Message:
        return m.make(
            m.EVAL_TASK,
            task="t1",
            session=session,
            version=1,
            episodes=episodes,
            seed=5,
            greedy=True,
            arrays={"params": np.zeros(size, np.float32)},
        )

    answer = ev.answer(task(), "s1", "w")
    assert answer.type == m.EVAL_RESULT and answer.body.task == "t1" and answer.sender == "w"
    assert len(answer.arrays["returns"]) == 3 and metrics.eval_tasks._value.get() == 1
    assert ev.answer(task(), "s1", "w").arrays["returns"].tolist() == answer.arrays["returns"].tolist()  # seeded
    for bad, reason in ((task(session="s0"), "fields"), (task(episodes=2000), "fields"), (task(size=3), "shape")):
        with pytest.raises(WireError) as err:
            ev.answer(bad, "s1", "w")
        assert err.value.reason == reason
    assert metrics.eval_tasks._value.get() == 2
