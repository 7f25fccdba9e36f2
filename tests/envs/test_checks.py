"""Env output checks: each error names class, method, field, what was expected and what came."""

from __future__ import annotations

import re
import warnings

import numpy as np
import pytest

from coma_dist.config import ConfigError, EnvConfig
from coma_dist.envs.checks import FIRST_EPISODES, CheckedEnv, EnvCheckError, EnvOutputWarning
from coma_dist.envs.factory import make_env
from coma_dist.envs.protocol import StepResult
from coma_dist.loader import load_config


class LBFBatched:
    """A batched user env (4 copies, 2 agents, obs 23, 6 actions) whose outputs a test can spoil.

    ``faults`` maps a method or StepResult field to a function of the correct output; every
    episode lasts ``length`` steps.
    """

    def __init__(
        self, n_envs: int = 4, seed: int = 0, length: int = 2, faults: dict | None = None, info: dict | None = None
    ) -> None:
        self.n_envs, self.length, self.faults = n_envs, length, faults or {}
        self.info = {
            "n_agents": 2,
            "n_actions": 6,
            "obs_shape": 23,
            "state_shape": 46,
            "episode_limit": 50,
            "n_envs": n_envs,
            **(info or {}),
        }
        self.t = np.zeros(n_envs, np.int64)
        self.done = np.zeros(n_envs, bool)

    def _out(self, key: str, value):
        return self.faults[key](value) if key in self.faults else value

    def get_env_info(self) -> dict:
        return self.info

    def reset(self, env_mask=None) -> None:
        mask = np.ones(self.n_envs, bool) if env_mask is None else env_mask
        self.t[mask], self.done[mask] = 0, False

    def step(self, actions) -> StepResult:
        active = ~self.done
        self.t += active
        ended = active & (self.t >= self.length)
        self.done |= ended
        b = self.n_envs
        fields = {
            "reward": np.where(active, 1.0, 0.0).astype(np.float32),
            "terminated": ended,
            "truncated": np.zeros(b, bool),
            "battle_won": np.zeros(b, bool),
            "dead_allies": np.zeros(b, np.int64),
            "dead_enemies": np.zeros(b, np.int64),
            "active": active,
        }
        return StepResult(**{k: self._out(k, v) for k, v in fields.items()})

    def get_obs(self):
        return self._out("get_obs", np.zeros((self.n_envs, 2, 23), np.float32))

    def get_state(self):
        return self._out("get_state", np.zeros((self.n_envs, 46), np.float32))

    def get_avail_actions(self):
        return self._out("get_avail_actions", np.ones((self.n_envs, 2, 6), bool))


def checked(mode: str = "first", **kwargs) -> CheckedEnv:
    env = CheckedEnv(LBFBatched(**kwargs), mode)
    env.reset()
    return env


def step(env: CheckedEnv) -> StepResult:
    result = env.step(np.zeros((env.n_envs, 2), np.int64))
    env.reset(result.terminated | result.truncated)
    return result


def test_the_issue_example_message():
    env = checked(faults={"get_obs": lambda o: o[:, :, :22].astype(np.float64)})
    expected = (
        "LBFBatched.get_obs() returned float64 [4, 2, 22]; expected float32 [4, 2, 23] (obs_shape from get_env_info)"
    )
    with pytest.raises(EnvCheckError, match=re.escape(expected)):
        env.get_obs()


@pytest.mark.parametrize(
    ("fault", "call", "message"),
    [
        (
            {"get_state": lambda s: s[:, :40]},
            "get_state",
            "LBFBatched.get_state() returned float32 [4, 40]; expected float32 [4, 46] (state_shape from get_env_info)",
        ),
        (
            {"get_avail_actions": lambda a: a.astype(np.int64) * 2},
            "get_avail_actions",
            "LBFBatched.get_avail_actions() returned int64 [4, 2, 6] with values other than 0/1; expected bool",
        ),
        (
            {"get_avail_actions": lambda a: a & (np.arange(2) == 0)[None, :, None]},
            "get_avail_actions",
            "LBFBatched.get_avail_actions() gives agent 1 of copy 0 no available action",
        ),
        (
            {"get_obs": lambda o: np.where(np.arange(23) == 5, np.nan, o).astype(np.float32)},
            "get_obs",
            "LBFBatched.get_obs() returned a non-finite value nan at [0, 0, 5]",
        ),
        (
            {"reward": lambda r: r[:, None]},
            "step",
            "LBFBatched.step() returned reward float32 [4, 1]; expected float32 [4] (n_envs from get_env_info)",
        ),
        (
            {"terminated": lambda t: t.astype(np.float32) + 0.5},
            "step",
            "LBFBatched.step() returned terminated float32 [4] with values other than 0/1; expected bool [4]",
        ),
        (
            {"reward": lambda r: np.ones_like(r)},
            "step",
            "LBFBatched.step() returned reward 1.0 for copy 0, which was already done; expected 0",
        ),
        ({"get_obs": lambda o: "not an array"}, "get_obs", "LBFBatched.get_obs() returned str (not a numeric array)"),
    ],
)
def test_each_check_names_the_field_what_was_expected_and_what_came(fault, call, message):
    env = checked(faults=fault, length=1)
    with pytest.raises(EnvCheckError, match=re.escape(message)):
        if call == "step":  # the second step sees every copy done (episodes last one step)
            for _ in range(2):
                env.step(np.zeros((4, 2), np.int64))
        getattr(env, call)()


def test_convertible_outputs_are_converted_with_one_warning():
    env = checked(
        faults={"get_obs": lambda o: o.astype(np.float64), "get_avail_actions": lambda a: a.astype(np.float32)}
    )
    with pytest.warns(EnvOutputWarning, match=r"get_obs\(\) returned float64 \[4, 2, 23\]; converting to float32"):
        assert env.get_obs().dtype == np.float32
    with pytest.warns(EnvOutputWarning, match="get_avail_actions"):
        assert env.get_avail_actions().dtype == bool
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no second warning
        for _ in range(3):
            assert env.get_obs().dtype == np.float32 and env.get_avail_actions().dtype == bool


def test_first_mode_stops_checking_but_keeps_converting():
    state = {"bad": False}
    env = checked(
        length=1,
        faults={"get_obs": lambda o: o.astype(np.float64), "get_state": lambda s: s[:, :3] if state["bad"] else s},
    )
    with pytest.warns(EnvOutputWarning):
        env.get_obs()
    for _ in range(FIRST_EPISODES):
        step(env)
    state["bad"] = True
    assert env.get_state().shape == (4, 3)  # no longer checked ...
    assert env.get_obs().dtype == np.float32  # ... but still converted
    always = checked("always", length=1, faults={"get_state": lambda s: s[:, :3] if state["bad"] else s})
    for _ in range(FIRST_EPISODES):
        state["bad"] = False
        step(always)
    state["bad"] = True
    with pytest.raises(EnvCheckError, match="get_state"):
        always.get_state()


@pytest.mark.parametrize(
    ("info", "message"),
    [
        ({"obs_shape": "23"}, "LBFBatched.get_env_info() returned obs_shape='23' (str); expected a positive int"),
        ({"n_envs": 8}, "LBFBatched.get_env_info() returned n_envs=8; expected 4 (the env's n_envs attribute)"),
        ({"n_actions": 0}, "returned n_actions=0 (int); expected a positive int"),
    ],
)
def test_env_info_is_checked_at_start_up(info, message):
    with pytest.raises(EnvCheckError, match=re.escape(message)):
        CheckedEnv(LBFBatched(info=info))


def test_missing_env_info_keys_are_listed():
    env = LBFBatched()
    del env.info["episode_limit"]
    with pytest.raises(EnvCheckError, match=r"get_env_info\(\) lacks the keys \['episode_limit'\]"):
        CheckedEnv(env)


def test_step_must_return_a_step_result():
    env = checked()
    env.env.step = lambda actions: (np.zeros(4), np.zeros(4, bool))
    with pytest.raises(EnvCheckError, match=r"LBFBatched.step\(\) returned tuple; expected a StepResult"):
        env.step(np.zeros((4, 2), np.int64))


def test_make_env_wraps_user_envs_not_the_verified_simulator():
    user = make_env(EnvConfig(name=f"{__name__}:LBFBatched", n_envs=4), seed=0)
    assert isinstance(user, CheckedEnv) and user.n_envs == 4
    assert not isinstance(make_env(EnvConfig(name="smac_sim", n_envs=2), seed=0), CheckedEnv)
    assert isinstance(make_env(EnvConfig(name="smac_sim", n_envs=2, check="always"), seed=0), CheckedEnv)
    assert not isinstance(make_env(EnvConfig(name=f"{__name__}:LBFBatched", check="off"), seed=0), CheckedEnv)


def test_the_simulator_passes_every_check():
    env = make_env(EnvConfig(name="smac_sim", n_envs=3, check="always"), seed=0)
    env.reset()
    rng = np.random.default_rng(0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for _ in range(30):
            avail = env.get_avail_actions()
            env.get_obs(), env.get_state()
            actions = np.array([[rng.choice(np.flatnonzero(a)) for a in copy] for copy in avail])
            res = env.step(actions)
            env.reset(res.terminated | res.truncated)


def test_env_check_is_validated():
    with pytest.raises(ConfigError, match="env.check must be one of first, always, off"):
        load_config(None, ["env.check=sometimes"])
