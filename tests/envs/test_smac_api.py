"""The SMAC-API adapter on a fake SMAC-style class: the mapping of reward, ends, wins, seeds and masks."""

from __future__ import annotations

import numpy as np
import pytest

from coma_dist.config import EnvConfig
from coma_dist.envs.factory import make_env


class FakeSmac:
    """2 agents, 3 actions, episode_limit 3: action 2 by agent 0 wins (and kills an enemy); seeded draws in obs.

    Agent 1 is dead after the first step: only the no-op (action 0) is available to it.
    """

    def __init__(self, map_name: str = "fake", seed: int | None = None, episode_limit: int = 3) -> None:
        self.map_name, self.seed, self.limit = map_name, seed, episode_limit
        self.rng, self.t = np.random.default_rng(seed), 0

    def get_env_info(self) -> dict:
        return {"n_agents": 2, "n_actions": 3, "obs_shape": 2, "state_shape": 3, "episode_limit": self.limit}

    def reset(self):
        self.t = 0
        return self.get_obs(), self.get_state()

    def get_obs(self):
        return [np.array([self.rng.random(), self.t], np.float32), np.array([self.seed or 0, 0.0], np.float32)]

    def get_state(self):
        return np.array([self.t, 1.0, 2.0], np.float32)

    def get_avail_actions(self):
        return [[1, 1, 1], [1, 1, 1] if self.t == 0 else [1, 0, 0]]

    def step(self, actions):
        self.t += 1
        if actions[0] == 2:
            return 20.0, True, {"battle_won": True, "dead_allies": 1, "dead_enemies": 2}
        if self.t >= self.limit:
            return 0.5, True, {"battle_won": False, "episode_limit": True}
        return 0.5, False, {}


class NoSeedSmac(FakeSmac):
    def __init__(self, map_name: str = "fake") -> None:
        super().__init__(map_name)


class Incomplete:
    def __init__(self, **kwargs) -> None:
        pass

    def get_obs(self):
        return []


def fake(n_envs: int = 2, seed: int = 0, cls: str = "FakeSmac", **args):
    return make_env(
        EnvConfig(
            name="smac_api", n_envs=n_envs, args={"cls": f"{__name__}:{cls}", "kwargs": {"map_name": "2x"}, **args}
        ),
        seed=seed,
    )


def test_info_label_and_the_seed_of_each_copy():
    env = fake(n_envs=3, seed=5)
    assert env.get_env_info()["state_shape"] == 3 and env.label == "smac_api_FakeSmac_2x"
    env.reset()
    assert env.get_obs()[:, 1, 0].tolist() == [5.0, 6.0, 7.0]  # copy i built with seed + i


def test_win_termination_and_time_limit_truncation():
    env = fake()
    env.reset()
    res = env.step(np.array([[2, 0], [1, 0]]))
    assert res.terminated.tolist() == [True, False] and res.battle_won.tolist() == [True, False]
    assert res.dead_allies.tolist() == [1, 0] and res.dead_enemies.tolist() == [2, 0]
    assert res.reward.tolist() == [20.0, 0.5]
    for _ in range(2):
        res = env.step(np.array([[1, 0], [1, 0]]))
    assert res.truncated.tolist() == [False, True] and not res.terminated[1] and not res.battle_won.any()
    assert res.reward[0] == 0.0 and not res.active[0]


def test_avail_actions_become_bool_masks():
    env = fake()
    env.reset()
    env.step(np.array([[1, 0], [1, 0]]))
    assert env.get_avail_actions().dtype == bool
    assert env.get_avail_actions()[0].tolist() == [[True, True, True], [True, False, False]]


def test_a_class_without_a_seed_keyword():
    with pytest.raises(ValueError, match="seed_kwarg=''"):
        fake(cls="NoSeedSmac")
    assert fake(cls="NoSeedSmac", seed_kwarg="").get_env_info()["n_agents"] == 2


def test_a_class_lacking_smac_methods_is_named():
    with pytest.raises(ValueError, match=r"Incomplete lacks SMAC's methods \['reset', 'step'"):
        fake(cls="Incomplete")


def test_subprocess_mode_equals_sync_mode():
    sync, sub = fake(n_envs=3, seed=1), fake(n_envs=3, seed=1, vector="subprocess", workers=2)
    try:
        sync.reset()
        sub.reset()
        for actions in ([[1, 0]] * 3, [[2, 0], [1, 0], [1, 0]], [[1, 0]] * 3):
            a, b = sync.step(np.array(actions)), sub.step(np.array(actions))
            assert np.array_equal(a.reward, b.reward) and np.array_equal(a.battle_won, b.battle_won)
            assert np.array_equal(sync.get_obs(), sub.get_obs())
    finally:
        sub.close()
