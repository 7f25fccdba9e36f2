"""Config layering, overrides, type checks and early rejection of impossible values."""

from __future__ import annotations

import re

import pytest

from coma_dist.config import Config, ConfigError, overrides_to_dict, save_config
from coma_dist.loader import load_config


def test_defaults_load_and_layers_apply(tmp_path):
    cfg = load_config()
    assert isinstance(cfg, Config)
    assert cfg.algo == "coma" and cfg.env.map == "3m"
    assert cfg.env.args == {}
    exp = tmp_path / "exp.yaml"
    exp.write_text("env:\n  map: 8m\n  args:\n    reward_only_positive: false\nlearner:\n  gamma: 0.9\n")
    cfg = load_config(exp, ["learner.gamma=0.95", "seed=3", "env.args.spawn_jitter=0.2"])
    assert cfg.env.map == "8m" and cfg.learner.gamma == 0.95 and cfg.seed == 3
    # env.args merges key by key: the override adds an option, the file's stays
    assert cfg.env.args == {"reward_only_positive": False, "spawn_jitter": 0.2}


def test_stable_top_level_names():
    cfg = load_config("configs/3m.yaml", ["algo=central_v", "t_max=200000", "run_dir=runs/cv"])
    assert (cfg.algo, cfg.t_max, cfg.run_dir) == ("central_v", 200000, "runs/cv")


def test_shortcut_and_float_parsing():
    assert overrides_to_dict(["map=8m", "learner.actor_lr=1e-4"]) == {
        "env": {"map": "8m"},
        "learner": {"actor_lr": "1e-4"},
    }
    assert load_config(None, ["learner.actor_lr=1e-4"]).learner.actor_lr == pytest.approx(1e-4)


@pytest.mark.parametrize(
    "override, fragment",
    [
        ("learner.actor_lrr=0.1", "did you mean 'learner.actor_lr'"),
        ("learner.td_lambda=1.5", "td_lambda must be in [0, 1]"),
        ("learner.actor_lr=-0.001", "actor_lr must be > 0"),
        ("learner.batch_episodes=0", "batch_episodes must be > 0"),
        ("torch_threads=-1", "torch_threads must be >= 0"),
        ("algo=comma", "did you mean 'coma'"),
        ("t_max=many", "t_max: expected int"),
        ("learner=3", "expected a section"),
        ("env.map=no_such_map", "no_such_map"),
        ("env.name=nowhere.module:Env", "cannot import module"),
        ("env.name=gym", "not one of"),
        ("env.args={obs_all_healht: true}", "obs_all_health"),
        ("learner.optimizer=sgd", "rmsprop or adam"),
        ("learner.value_advantage=td", "learner.value_advantage must be one of td_error, lambda_return, got 'td'"),
        ("learner.actor_gradient=all", "learner.actor_gradient must be one of sampled, expected, got 'all'"),
        ("seed", "key=value"),
    ],
)
def test_bad_values_fail_with_the_key(override, fragment):
    with pytest.raises(ConfigError) as err:
        load_config(None, [override])
    assert fragment in str(err.value)


def test_malformed_file(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("env: [unclosed\n")
    with pytest.raises(ConfigError, match="bad.yaml"):
        load_config(bad)
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "missing.yaml")


def test_resolved_config_round_trips(tmp_path):
    cfg = load_config(None, ["map=2s3z", "learner.td_lambda=0.6"])
    save_config(cfg, tmp_path / "config.yaml")
    assert load_config(tmp_path / "config.yaml") == cfg


def test_default_yaml_matches_the_dataclass_defaults():
    """configs/default.yaml documents the defaults; it must not become a second, drifting source."""
    assert load_config() == Config()


@pytest.mark.parametrize(
    "overrides, fragment",
    [
        (["algo=iac_v", "learner.actor_gradient=expected"], "needs a critic with Q for every action"),
        (["algo=central_v", "learner.actor_gradient=expected"], "iac_q, central_qv); central_v has only V"),
        (["learner.actor_gradient=expected", "learner.off_policy_correction=truncated_is"], "no importance ratio"),
    ],
)
def test_expected_actor_gradient_needs_a_q_critic_and_no_importance_ratio(overrides, fragment):
    with pytest.raises(ConfigError, match=re.escape(fragment)):
        load_config(None, overrides)
    for algo in ("coma", "de_coma", "iac_q", "central_qv"):
        cfg = load_config(None, [f"algo={algo}", "learner.actor_gradient=expected"])
        assert cfg.learner.actor_gradient == "expected"


@pytest.mark.parametrize("algo", ["iac_v", "central_v"])
def test_value_ablations_default_to_the_td_error_and_accept_the_lambda_return(algo):
    assert load_config(None, [f"algo={algo}"]).learner.value_advantage == "td_error"
    cfg = load_config(None, [f"algo={algo}", "learner.value_advantage=lambda_return"])
    assert cfg.learner.value_advantage == "lambda_return"


def test_the_growing_batch_and_credit_options_are_checked():
    from coma_dist.config import ConfigError
    from coma_dist.loader import load_config

    assert load_config(None, ["learner.max_batch_episodes=64"]).learner.max_batch_episodes == 64
    assert load_config(None, ["learner.batch_episodes=512"]).learner.batch_episodes == 512  # then a fixed batch
    with pytest.raises(ConfigError, match="max_batch_episodes"):
        load_config(None, ["learner.max_batch_episodes=-1"])
    with pytest.raises(ConfigError, match="credit_timeout_s"):
        load_config(None, ["cluster.credit_timeout_s=0"])
