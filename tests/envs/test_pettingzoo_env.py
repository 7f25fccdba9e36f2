"""The PettingZoo adapter on a fake Parallel env (the mapping, pinned) and on mpe2 simple_spread_v3."""

from __future__ import annotations

import sys

import numpy as np
import pytest

from coma_dist.config import EnvConfig
from coma_dist.envs.factory import make_env
from tests.helpers.optional import need

need("pettingzoo")
gym = need("gymnasium")


class FakeParallel:
    """Agents a, b, c (2 actions each): c leaves after step 2 (terminated), a and b are truncated at step 4.

    rewards a: 1, b: 2, c: 3 per step; b's dict observation masks its action 1; state() = [t, seed draw].
    """

    metadata: dict = {}

    def __init__(self, max_cycles: int = 4, all_end_at: int = 0) -> None:
        self.possible_agents = ["a", "b", "c"]
        self.max_cycles, self.all_end_at, self.t, self.agents = max_cycles, all_end_at, 0, []
        self.state_space = gym.spaces.Box(-np.inf, np.inf, (2,))
        self.draw, self.received = 0.0, {}

    def observation_space(self, agent):
        box = gym.spaces.Box(-1, 1, (2,))
        return gym.spaces.Dict({"observation": box, "action_mask": gym.spaces.MultiBinary(2)}) if agent == "b" else box

    def action_space(self, agent):
        return gym.spaces.Discrete(2)

    def _obs(self) -> dict:
        out = {a: np.array([self.t, i], np.float32) for i, a in enumerate(self.possible_agents) if a in self.agents}
        if "b" in out:
            out["b"] = {"observation": out["b"], "action_mask": np.array([1, 0], np.int8)}
        return out

    def state(self):
        return np.array([self.t, self.draw], np.float32)

    def reset(self, seed=None, options=None):
        self.t, self.agents = 0, list(self.possible_agents)
        self.draw = float(np.random.default_rng(seed).random())
        return self._obs(), {a: {} for a in self.agents}

    def step(self, actions: dict):
        self.received = dict(actions)
        self.t += 1
        rewards = {a: float(i + 1) for i, a in enumerate(self.possible_agents) if a in self.agents}
        terms = {a: (a == "c" and self.t >= 2) or self.t == self.all_end_at for a in self.agents}
        truncs = {a: self.t >= self.max_cycles for a in self.agents}
        obs = self._obs()
        self.agents = [a for a in self.agents if not (terms[a] or truncs[a])]
        return obs, rewards, terms, truncs, {a: {} for a in rewards}

    def close(self) -> None:
        pass


def fake_factory(**kwargs) -> FakeParallel:
    return FakeParallel(**kwargs)


def fake(n_envs: int = 2, seed: int = 0, **args):
    return make_env(
        EnvConfig(name="pettingzoo", n_envs=n_envs, args={"id": f"{__name__}:fake_factory", **args}), seed=seed
    )


def test_agents_in_order_masks_state_and_rewards():
    env = fake()
    info = env.get_env_info()
    assert (info["n_agents"], info["n_actions"], info["obs_shape"], info["state_shape"], info["episode_limit"]) == (
        3,
        2,
        2,
        2,
        4,
    )
    assert env.label == "pettingzoo_fake_factory"
    env.reset()
    assert env.get_obs()[0, :, 1].tolist() == [0.0, 1.0, 2.0]  # a, b, c in possible_agents order
    assert env.get_avail_actions()[0].tolist() == [[True, True], [True, False], [True, True]]
    assert env.get_state()[0, 0] == 0.0 and env.get_state()[0, 1] != env.get_state()[1, 1]  # state(), seeded
    assert env.step(np.ones((2, 3), np.int64)).reward.tolist() == [6.0, 6.0]


def test_a_departed_agent_gets_zero_obs_and_only_the_noop():
    env = fake(n_envs=1, reward="mean")
    env.reset()
    env.step(np.ones((1, 3), np.int64))
    res = env.step(np.ones((1, 3), np.int64))  # c terminates here
    assert res.reward.tolist() == [2.0] and not res.terminated.any()
    res = env.step(np.ones((1, 3), np.int64))
    assert res.reward.tolist() == [1.0]  # (1 + 2 + 0) / 3
    assert env.get_obs()[0, 2].tolist() == [0.0, 0.0]
    assert env.get_avail_actions()[0, 2].tolist() == [True, False]
    assert set(env.env.runner.copies[0].env.received) == {"a", "b"}  # no action sent for c


def test_truncation_when_the_last_agents_time_out():
    env = fake(n_envs=1)
    env.reset()
    ends = [env.step(np.ones((1, 3), np.int64)) for _ in range(4)]
    assert [bool(r.truncated[0]) for r in ends] == [False, False, False, True]
    assert not any(bool(r.terminated[0]) for r in ends)


def test_all_agents_terminated_is_a_termination():
    env = fake(n_envs=1, kwargs={"all_end_at": 3})
    env.reset()
    res = [env.step(np.ones((1, 3), np.int64)) for _ in range(3)]
    assert [bool(r.terminated[0]) for r in res] == [False, False, True] and not res[-1].truncated.any()


def test_the_time_limit_option_truncates_earlier():
    env = fake(n_envs=1, kwargs={"max_cycles": 50}, time_limit=3)
    env.reset()
    res = [env.step(np.ones((1, 3), np.int64)) for _ in range(3)]
    assert [bool(r.truncated[0]) for r in res] == [False, False, True]  # the adapter's own limit
    assert env.get_env_info()["episode_limit"] == 3


def test_subprocess_mode_equals_sync_mode():
    sync, sub = fake(n_envs=3, seed=2), fake(n_envs=3, seed=2, vector="subprocess", workers=2)
    try:
        sync.reset()
        sub.reset()
        assert np.array_equal(sync.get_state(), sub.get_state())
        for _ in range(5):
            a, b = sync.step(np.ones((3, 3), np.int64)), sub.step(np.ones((3, 3), np.int64))
            assert np.array_equal(a.reward, b.reward) and np.array_equal(a.truncated, b.truncated)
            assert np.array_equal(sync.get_obs(), sub.get_obs())
    finally:
        sub.close()


def test_missing_package_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "pettingzoo", None)
    with pytest.raises(ImportError, match=r"pip install coma-dist\[envs\]"):
        fake()


def test_a_module_without_parallel_env_is_named():
    with pytest.raises(ValueError, match="has no parallel_env"):
        make_env(EnvConfig(name="pettingzoo", args={"id": "numpy"}), seed=0)


def test_mpe2_simple_spread_through_the_adapter():
    need("mpe2")
    env = make_env(EnvConfig(name="pettingzoo", n_envs=2, args={"id": "mpe2.simple_spread_v3"}), seed=0)
    info = env.get_env_info()
    assert (info["n_agents"], info["n_actions"], info["obs_shape"], info["state_shape"], info["episode_limit"]) == (
        3,
        5,
        18,
        54,
        25,
    )
    env.reset()
    rng = np.random.default_rng(0)
    for t in range(1, 26):
        res = env.step(rng.integers(0, 5, (2, 3)))
        assert (res.reward < 0).all() and res.truncated.all() == (t == 25) and not res.terminated.any()
