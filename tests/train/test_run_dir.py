"""Run directories: names from the env, fresh runs never append to an old one, finished runs are reused."""

from __future__ import annotations

import json
import os

import pytest
import yaml

from coma_dist.cli import main
from coma_dist.config import EnvConfig, config_to_dict, save_config
from coma_dist.envs.matrix_game import MatrixGame
from coma_dist.loader import load_config
from coma_dist.train.run_dir import (
    RunDir,
    RunDirInUse,
    check_resumable,
    claim_fresh,
    discard_failed_start,
    env_label,
    finished_summary,
    held_run,
    load_checkpoint,
)

TINY = [
    "--inline",
    "--quiet",
    "--json",
    "t_max=200",
    "env.n_envs=4",
    "learner.batch_episodes=4",
    "eval.episodes=4",
    "eval.final_episodes=4",
    "eval.interval=0",
]


def test_env_label_names_the_env_not_the_default_map():
    assert env_label(EnvConfig(name="smac_sim", map="8m")) == "8m"
    assert (
        env_label(EnvConfig(name="gymnasium", args={"id": "Foraging-10x10-3p-3f-v3"}))
        == "gymnasium_Foraging-10x10-3p-3f-v3"
    )
    assert (
        env_label(EnvConfig(name="pettingzoo", args={"id": "mpe2.simple_spread_v3"}))
        == "pettingzoo_mpe2.simple_spread_v3"
    )
    assert (
        env_label(EnvConfig(name="smac_api", map="", args={"cls": "smac.env:StarCraft2Env"}))
        == "smac_api_StarCraft2Env"
    )
    assert (
        env_label(
            load_config(None, ["env.name=smac_api", "env.args.cls=json:JSONDecoder", "env.args.kwargs.map_name=3m"]).env
        )
        == "smac_api_JSONDecoder_3m"
    )
    assert env_label(EnvConfig(name="smaclite", map="3m")) == "smaclite_3m"
    assert load_config(None, ["env.name=matrix_game"]).env.map == ""  # not the simulator's default map
    assert env_label(EnvConfig(name="smaclite", map="maps/my_5m.json")) == "smaclite_my_5m"
    assert env_label(EnvConfig(name="my_pkg.envs:GridWorld")) == "GridWorld"
    assert env_label(EnvConfig(name="gymnasium", args={"id": "a b/c"})) == "gymnasium_a-b-c"


def test_default_run_dir_uses_the_env_label():
    from coma_dist.train.run_dir import default_run_dir

    cfg = load_config(None, ["env.name=matrix_game", "seed=3"])
    assert default_run_dir(cfg) == "runs/matrix_game_coma_s3"


def test_claim_fresh_allows_an_empty_or_missing_directory(tmp_path):
    assert claim_fresh(tmp_path / "new") is None
    (tmp_path / "empty").mkdir()
    assert claim_fresh(tmp_path / "empty") is None
    assert held_run(tmp_path / "empty") == []


def test_claim_fresh_refuses_a_held_run_and_names_the_ways_out(tmp_path):
    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    (run / "metrics.jsonl").write_text('{"t_env": 1}\n')
    (run / "checkpoints" / "ckpt_000000000100.pt").write_bytes(b"x")
    with pytest.raises(RunDirInUse) as err:
        claim_fresh(run)
    text = str(err.value)
    assert str(run) in text and "--resume" in text and "--force" in text
    assert "metrics.jsonl" in text and "1 checkpoint(s)" in text
    assert (run / "metrics.jsonl").read_text() == '{"t_env": 1}\n'  # nothing lost


def test_force_archives_the_old_run_beside_it(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    (run / "summary.json").write_text("{}")
    first = claim_fresh(run, force=True)
    assert not run.exists() and (first / "summary.json").read_text() == "{}"
    assert first.parent == tmp_path and first.name.startswith("run.archived-")
    run.mkdir()
    (run / "config.yaml").write_text("seed: 1\n")
    second = claim_fresh(run, force=True)  # same second: a distinct archive, the first one kept
    assert second != first and first.exists() and (second / "config.yaml").exists()


def test_finished_summary_only_for_the_same_config_and_a_clean_finish(tmp_path):
    cfg = load_config(None, ["seed=1", f"run_dir={tmp_path}"])
    save_config(cfg, tmp_path / "config.yaml")
    (tmp_path / "summary.json").write_text(json.dumps({"env_steps": 5, "interrupted": False, "error": None}))
    assert finished_summary(tmp_path, config_to_dict(cfg))["env_steps"] == 5
    other = load_config(None, ["seed=2", f"run_dir={tmp_path}"])
    assert finished_summary(tmp_path, config_to_dict(other)) is None
    (tmp_path / "summary.json").write_text(json.dumps({"env_steps": 5, "interrupted": True}))
    assert finished_summary(tmp_path, config_to_dict(cfg)) is None
    (tmp_path / "summary.json").write_text("{not json")
    assert finished_summary(tmp_path, config_to_dict(cfg)) is None


def test_finished_summary_reads_the_saved_config_through_todays_defaults(tmp_path):
    """A key added after the run (at its default) keeps the run reusable; a changed or unknown key does not."""
    cfg = load_config(None, ["seed=1", f"run_dir={tmp_path}"])
    (tmp_path / "summary.json").write_text(json.dumps({"env_steps": 5}))
    saved = config_to_dict(cfg)
    del saved["learner"]["actor_gradient"]
    (tmp_path / "config.yaml").write_text(yaml.safe_dump(saved))
    assert finished_summary(tmp_path, config_to_dict(cfg))["env_steps"] == 5
    saved["learner"]["actor_gradient"] = "expected"
    (tmp_path / "config.yaml").write_text(yaml.safe_dump(saved))
    assert finished_summary(tmp_path, config_to_dict(cfg)) is None
    saved["learner"] = {**config_to_dict(cfg)["learner"], "retired_key": 1}
    (tmp_path / "config.yaml").write_text(yaml.safe_dump(saved))
    assert finished_summary(tmp_path, config_to_dict(cfg)) is None


def test_second_fresh_train_is_refused_then_forced(tmp_path, capsys):
    run = tmp_path / "run"
    assert main(["train", "configs/3m.yaml", *TINY, f"run_dir={run}"]) == 0
    lines_before = (run / "metrics.jsonl").read_text()
    capsys.readouterr()
    assert main(["train", "configs/3m.yaml", *TINY, f"run_dir={run}"]) == 2
    err = capsys.readouterr().err
    assert "already holds a run" in err and "--resume" in err and "--force" in err
    assert (run / "metrics.jsonl").read_text() == lines_before  # not appended to
    assert main(["train", "configs/3m.yaml", *TINY, "--force", f"run_dir={run}"]) == 0
    archived = [p for p in tmp_path.iterdir() if p.name.startswith("run.archived-")]
    assert len(archived) == 1 and (archived[0] / "metrics.jsonl").read_text() == lines_before
    summary = json.loads((run / "summary.json").read_text())
    assert summary["map"] == "3m" and summary["run_dir"] == str(run)


def test_check_resumable_pins_shapes_not_budgets():
    cfg = config_to_dict(load_config(None, []))
    info = {"n_agents": 3, "n_actions": 9, "obs_shape": 30, "state_shape": 48, "episode_limit": 60, "n_envs": 32}
    old = {k: dict(v) if isinstance(v, dict) else v for k, v in cfg.items()}
    old["de"] = {k: v for k, v in old["de"].items() if k != "greedy"}  # a key added since: no difference
    ckpt = {"config": old, "env_info": info}
    check_resumable(ckpt, config_to_dict(load_config(None, ["t_max=5", "learner.critic_lr=0.1"])), info)
    check_resumable(ckpt, cfg, {**info, "n_envs": 8})  # the learner daemon's workers may run other counts
    with pytest.raises(ValueError, match=r"env obs_shape \(checkpoint 30, now 31\)"):  # another package version
        check_resumable(ckpt, cfg, {**info, "obs_shape": 31})
    with pytest.raises(ValueError, match=r"env.map \(checkpoint '3m', now '8m'\)"):
        check_resumable(ckpt, config_to_dict(load_config(None, ["map=8m"])), info)


def test_check_resumable_pins_the_population_size_only_where_de_runs():
    info = {"n_agents": 3, "n_actions": 9, "obs_shape": 30, "state_shape": 48, "episode_limit": 60, "n_envs": 32}
    coma = {"config": config_to_dict(load_config(None, [])), "env_info": info}
    other_np = config_to_dict(load_config(None, []))
    other_np["de"]["np"] = 12  # (a config that loads refuses de.* without DE; the rule must not depend on that)
    check_resumable(coma, other_np, info)  # COMA keeps no population
    qmix = {"config": config_to_dict(load_config(None, ["algo=qmix", "de.enabled=true"])), "env_info": info}
    with pytest.raises(ValueError, match=r"de.np \(checkpoint 10, now 12\)"):
        check_resumable(qmix, config_to_dict(load_config(None, ["algo=qmix", "de.enabled=true", "de.np=12"])), info)
    de = {"config": config_to_dict(load_config(None, ["algo=de_coma"])), "env_info": info}
    with pytest.raises(ValueError, match=r"de.np \(checkpoint 10, now 12\)"):
        check_resumable(de, config_to_dict(load_config(None, ["algo=de_coma", "de.np=12"])), info)


class WrongObsEnv(MatrixGame):
    """A user env whose observations lose the agent axis."""

    def get_obs(self):
        return super().get_obs()[:, 0]


@pytest.mark.parametrize("existed", [False, True])
def test_a_start_that_fails_on_the_env_leaves_no_run_directory(existed, tmp_path, capsys):
    run = tmp_path / "run"
    if existed:
        run.mkdir()
        (run / "notes.txt").write_text("mine")
    code = main(["train", *TINY, f"env.name={__name__}:WrongObsEnv", f"run_dir={run}"])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1
    assert f"env {__name__}:WrongObsEnv: WrongObsEnv.get_obs() returned float32 [4, " in err
    assert sorted(p.name for p in run.iterdir()) == ["notes.txt"] if existed else not run.exists()


def test_a_failure_after_training_started_keeps_the_run(tmp_path):
    run = tmp_path / "run"
    with pytest.raises(RuntimeError), discard_failed_start(run, resume=False):
        run.mkdir()
        (run / "metrics.jsonl").write_text(json.dumps({"kind": "train", "t_env": 8}) + "\n")
        raise RuntimeError("a crash mid-run")
    assert (run / "metrics.jsonl").is_file()
    with pytest.raises(RuntimeError), discard_failed_start(run, resume=True):  # a resumed run: never touched
        (run / "metrics.jsonl").write_text("")
        raise RuntimeError("a crash at resume")
    assert run.is_dir()


def test_the_latest_checkpoint_is_the_one_with_the_most_steps_not_the_newest_file(tmp_path):
    """9,000 and 10,000 steps (whose unpadded names would sort the wrong way as strings), the older written last.

    Resume loads ``load_checkpoint(run_dir)``: picking by file time, or the first of the list, would replay
    from an older step and still reach the same end, so only the step loaded shows the choice.
    """
    run = RunDir(tmp_path / "run")
    for step in (10_000, 9_000, 500):  # written out of order: the smallest step is the newest file
        run.save_checkpoint({"t_env": step}, step, keep=0)
    for age, step in enumerate((10_000, 9_000, 500)):  # and its mtime says so, whatever the file system's clock
        os.utime(run.checkpoint_path(step), (1_000_000 + age, 1_000_000 + age))
    assert [int(load_checkpoint(p)["t_env"]) for p in run.list_checkpoints()] == [500, 9_000, 10_000]
    assert run.latest_checkpoint() == run.checkpoint_path(10_000)
    assert load_checkpoint(run.root)["t_env"] == 10_000  # what resume loads
    assert load_checkpoint(run.checkpoints)["t_env"] == 10_000  # the checkpoints folder itself
    run.save_checkpoint({"t_env": 11_000}, 11_000, keep=2)  # pruning keeps the two with the most steps
    assert [p.name for p in run.list_checkpoints()] == [run.checkpoint_path(s).name for s in (10_000, 11_000)]
