"""The env registry: built-in names, user classes by import path, clear errors."""

from __future__ import annotations

import pytest

from coma_dist.config import EnvConfig
from coma_dist.envs import MultiAgentEnv
from coma_dist.envs.factory import ENVS, make_env
from coma_dist.registry import Registry, UnknownNameError


def test_builtin_smac_sim_follows_the_protocol():
    env = make_env(EnvConfig(map="3m", n_envs=2), seed=0)
    assert isinstance(env, MultiAgentEnv)
    info = env.get_env_info()
    assert (info["n_agents"], info["n_actions"], info["n_envs"]) == (3, 9, 2)


def test_user_env_by_import_path():
    env = make_env(EnvConfig(name="coma_dist.envs.matrix_game:MatrixGame", n_envs=3), seed=1)
    assert env.get_env_info()["n_envs"] == 3


class NotAnEnv:
    def __init__(self, n_envs: int, seed: int) -> None:
        self.n_envs = n_envs


def test_class_missing_protocol_methods_is_rejected():
    with pytest.raises(ValueError, match="missing"):
        make_env(EnvConfig(name=f"{__name__}:NotAnEnv"), seed=0)


def test_bad_constructor_args_are_reported():
    with pytest.raises(ValueError, match="cannot build env"):
        make_env(EnvConfig(name="matrix_game", args={"no_such_arg": 1}), seed=0)


def test_unknown_names_list_the_valid_ones():
    with pytest.raises(UnknownNameError, match="smac_sim"):
        ENVS.get("smac")
    reg: Registry[int] = Registry("thing")
    reg.add("a", 1)
    with pytest.raises(ValueError, match="already registered"):
        reg.add("a", 2)
    with pytest.raises(ValueError, match="package.module:attr"):
        reg.resolve("no_colon_here:")
