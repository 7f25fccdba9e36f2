"""``env.name=smaclite`` against a fake that follows SMAClite's interface, or the real package.

``COMA_REAL_SMACLITE=1`` (scripts/check_smaclite.sh) runs every test against an installed SMAClite.
"""

from __future__ import annotations

import json
import os
import re
import sys

import numpy as np
import pytest
import yaml

from coma_dist.cli import main
from coma_dist.config import EnvConfig
from coma_dist.envs.context import EnvError
from coma_dist.envs.factory import check_env, make_env
from coma_dist.envs.smaclite_env import SMAC_LIMITS
from coma_dist.sim.maps import get_scenario
from tests.helpers import fake_smaclite

REAL = os.environ.get("COMA_REAL_SMACLITE") == "1"
TINY = [
    "--inline",
    "--quiet",
    "--json",
    "t_max=120",
    "env.n_envs=2",
    "learner.batch_episodes=2",
    "eval.episodes=2",
    "eval.final_episodes=2",
    "eval.interval=0",
]


@pytest.fixture(autouse=True)
def smaclite(monkeypatch):
    if not REAL:
        fake_smaclite.install(monkeypatch)


def env(map_name: str = "3m", n_envs: int = 2, **args):
    return make_env(EnvConfig(name="smaclite", map=map_name, n_envs=n_envs, args=args), seed=5)


def random_actions(avail: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    return np.array([[rng.choice(np.flatnonzero(a)) for a in copy] for copy in avail])


def test_shipped_3m_follows_the_protocol_with_smacs_limit():
    e = env("3m")
    info = e.get_env_info()
    assert (info["n_agents"], info["n_actions"], info["episode_limit"]) == (3, 9, 60)
    e.reset()  # state, obs and masks right after the reset (SMAClite has no state before one)
    assert e.get_state().shape == (2, info["state_shape"]) and e.get_obs().shape == (2, 3, info["obs_shape"])
    avail = e.get_avail_actions()
    assert avail.dtype == bool and avail[:, :, 0].sum() == 0 and avail[:, :, 1].all()  # living: stop, no no-op
    result = e.step(random_actions(avail, np.random.default_rng(0)))
    assert result.active.all() and result.reward.shape == (2,)


def test_smaclite_presets_and_a_map_file(tmp_path):
    assert env("2s3z").get_env_info()["n_agents"] == 5
    assert env("2s3z").get_env_info()["episode_limit"] == SMAC_LIMITS["2s3z"] == 120
    path = tmp_path / "my_5m.json"
    path.write_text(
        json.dumps(
            {
                "name": "my_5m",
                "num_allied_units": 5,
                "num_enemy_units": 5,
                "groups": [
                    {"x": 9, "y": 16, "faction": "ALLY", "units": {"MARINE": 5}},
                    {"x": 23, "y": 16, "faction": "ENEMY", "units": {"MARINE": 5}},
                ],
                "attack_point": [9, 16],
                "terrain_preset": "SIMPLE",
                "num_unit_types": 1,
                "ally_has_shields": False,
                "enemy_has_shields": False,
            }
        )
    )
    with pytest.raises(EnvError, match="'my_5m' has no SMAC episode limit; set env.args.time_limit"):
        env(str(path))
    e = env(str(path), time_limit=7)
    assert e.get_env_info()["n_agents"] == 5 and e.label == "smaclite_my_5m"


def test_smac_limits_agree_with_our_maps_of_the_same_name():
    for name, limit in SMAC_LIMITS.items():
        try:
            ours = get_scenario(name).episode_limit
        except KeyError:
            continue
        assert ours == limit, name


def test_the_time_limit_truncates_and_done_copies_wait():
    e = env("3m", time_limit=3)
    e.reset()
    rng = np.random.default_rng(1)
    ends = []
    for _ in range(3):
        r = e.step(random_actions(e.get_avail_actions(), rng))
        ends.append((r.terminated | r.truncated).copy())
    assert ends[-1].all() and (r.truncated | r.terminated).all()
    r = e.step(random_actions(e.get_avail_actions(), rng))
    assert not r.active.any() and (r.reward == 0).all()


def test_copies_are_seeded_and_replay():
    def trace() -> list[np.ndarray]:
        e, rng, out = env("3m"), np.random.default_rng(2), []
        e.reset()
        for _ in range(6):
            out.append(e.get_obs())
            e.step(random_actions(e.get_avail_actions(), rng))
        return out

    for a, b in zip(trace(), trace(), strict=True):
        np.testing.assert_array_equal(a, b)


def test_dead_agents_have_only_the_no_op_and_are_counted():
    e = env("3m", n_envs=1)
    e.reset()
    for _ in range(60):
        avail = e.get_avail_actions()
        r = e.step(np.where(avail[..., 1], 1, 0))  # stand still: the enemy comes and wins
        if not r.active.any() or r.terminated.any():
            break
    assert r.terminated.all() and not r.battle_won.any() and r.dead_allies[0] == 3
    assert (e.get_avail_actions()[0] == np.eye(9, dtype=bool)[0]).all()


@pytest.mark.parametrize(
    "args, expected",
    [
        ({"map_name": "3m"}, "'map_name' is not an option of env 'smaclite'; its options: time_limit, use_cpp_rvo2"),
        ({"use_cpp_rvo2": "yes"}, "use_cpp_rvo2 must be auto, true or false, got 'yes'"),
        (
            {"time_limit": "long"},
            "env.args.time_limit must be an integer >= 0 (0: SMAC's limit for the map), got 'long'",
        ),
    ],
)
def test_options_are_checked_not_swallowed(args, expected):
    problems = check_env(EnvConfig(name="smaclite", map="3m", args=args))
    if problems:
        assert expected in problems[0]
    else:  # a bad value is the constructor's error
        with pytest.raises(EnvError, match=re.escape(expected)):
            env("3m", **args)


def test_unknown_map_lists_the_valid_ones_and_a_missing_file_says_so():
    problem = check_env(EnvConfig(name="smaclite", map="3mm"))
    assert problem and "'3mm' is not a SMAClite map; expected one of" in problem[0]
    assert "2s3z" in problem[0] and "3m" in problem[0]
    assert "no such map file" in check_env(EnvConfig(name="smaclite", map="maps/none.json"))[0]


def test_constructor_failure_names_env_class_method_and_arguments(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"name": "bad", "num_allied_units": 1, "num_enemy_units": 1}))
    with pytest.raises(EnvError) as info:
        env(str(bad), time_limit=10)
    message = str(info.value)
    assert re.match(
        r"env smaclite: [\w.]+\.SMACliteEnv\.__init__\(map_file='.*bad\.json', seed=5, "
        r"use_cpp_rvo2=False\) failed: KeyError: 'groups'$",
        message,
    ), message


def test_readme_line_trains_names_the_run_and_draws_curves(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["train", *TINY, "env.name=smaclite", "env.map=3m"]) == 0
    summary = json.loads(capsys.readouterr().out)
    run = tmp_path / "runs" / "smaclite_3m_coma_s0"
    assert summary["run_dir"] == "runs/smaclite_3m_coma_s0" and summary["map"] == "smaclite_3m"
    assert yaml.safe_load((run / "config.yaml").read_text())["env"]["map"] == "3m"
    assert (run / "curves.png").stat().st_size > 0


@pytest.mark.parametrize(
    "overrides, expected",
    [
        (["env.map=nosuch"], "'nosuch' is not a SMAClite map"),
        (["env.map=3m", "env.args.map_name=3m"], "'map_name' is not an option of env 'smaclite'"),
    ],
)
def test_bad_input_is_one_line_exit_2_and_no_run_dir(overrides, expected, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["train", *TINY, "env.name=smaclite", *overrides]) == 2
    err = capsys.readouterr().err
    assert expected in err and err.startswith("error: ")
    assert not (tmp_path / "runs").exists()


def test_without_smaclite_the_error_says_how_to_install_it(monkeypatch):
    for name in ("smaclite", "smaclite.env", "smaclite.env.maps", "smaclite.env.maps.map"):
        monkeypatch.setitem(sys.modules, name, None)  # as if not installed
    problem = check_env(EnvConfig(name="smaclite", map="3m"))
    assert problem and "needs SMAClite, which is not installed" in problem[0]
    assert "git+https://github.com/uoe-agents/smaclite" in problem[0] and "libspatialindex" in problem[0]
