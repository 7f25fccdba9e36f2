"""env.latency_ms: every batched step waits, the inner env is untouched, and its CPU is counted apart."""

from __future__ import annotations

import time

import numpy as np
import pytest

from coma_dist.config import ConfigError, EnvConfig
from coma_dist.envs.factory import make_env
from coma_dist.envs.latency import LatencyEnv
from coma_dist.loader import load_config


def test_each_step_waits_and_the_battles_are_the_plain_envs():
    plain = make_env(EnvConfig(), seed=3, n_envs=4)
    slow = make_env(EnvConfig(latency_ms=30.0), seed=3, n_envs=4)
    assert isinstance(slow, LatencyEnv) and slow.get_env_info() == plain.get_env_info()
    plain.reset()
    slow.reset()
    actions = np.zeros((4, plain.get_env_info()["n_agents"]), np.int64)
    for _ in range(3):
        avail = plain.get_avail_actions()
        actions = avail.argmax(-1)
        start = time.perf_counter()
        got = slow.step(actions)
        assert time.perf_counter() - start >= 0.03
        want = plain.step(actions)
        assert np.array_equal(got.reward, want.reward) and np.array_equal(slow.get_obs(), plain.get_obs())
    assert slow.waited_s == pytest.approx(0.09)
    assert slow.env_cpu_s > 0  # the simulator's own CPU, counted apart from the wait


def test_jitter_is_uniform_on_top_and_seeded():
    class Stub:
        n_envs = 1

        def step(self, actions):
            return None

    a, b = LatencyEnv(Stub(), 0.0, 2.0, seed=5), LatencyEnv(Stub(), 0.0, 2.0, seed=5)
    for _ in range(5):
        a.step(None)
        b.step(None)
    assert a.waited_s == b.waited_s and 0 < a.waited_s < 5 * 0.002


@pytest.mark.parametrize("override", ["env.latency_ms=-1", "env.latency_jitter_ms=-0.5"])
def test_a_negative_latency_is_refused_before_any_work(override):
    with pytest.raises(ConfigError, match="latency"):
        load_config(None, [override])
