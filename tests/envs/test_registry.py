"""The env registry: built-in names, user classes by import path, clear errors."""

from __future__ import annotations

import pytest

from coma_dist.config import EnvConfig
from coma_dist.envs import MultiAgentEnv
from coma_dist.envs.context import EnvError
from coma_dist.envs.factory import ENVS, check_env, make_env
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


def test_unknown_env_args_are_one_error_listing_the_valid_ones():
    cfg = EnvConfig(name="matrix_game", args={"no_such_arg": 1})
    expected = "'no_such_arg' is not an option of env 'matrix_game'; its options: n_agents, n_actions"
    with pytest.raises(ValueError, match=expected):
        make_env(cfg, seed=0)
    assert check_env(cfg) and expected in check_env(cfg)[0]  # the loader's check says the same before any work


class Exploding:
    def __init__(self, n_envs: int, seed: int, size: int = 1) -> None:
        raise KeyError("size 7 is not a board")


def test_user_env_constructor_failure_is_one_line_with_its_context():
    with pytest.raises(EnvError) as info:
        make_env(EnvConfig(name=f"{__name__}:Exploding", args={"size": 7}), seed=3, n_envs=2)
    assert str(info.value) == (
        f"env {__name__}:Exploding: {__name__}.Exploding.__init__(n_envs=2, seed=3, size=7) "
        "failed: KeyError: 'size 7 is not a board'"
    )


def test_unknown_names_list_the_valid_ones():
    with pytest.raises(UnknownNameError, match="smac_sim"):
        ENVS.get("smac")
    reg: Registry[int] = Registry("thing")
    reg.add("a", 1)
    with pytest.raises(ValueError, match="already registered"):
        reg.add("a", 2)
    with pytest.raises(ValueError, match="package.module:attr"):
        reg.resolve("no_colon_here:")
