"""`coma train` and `coma eval` through the real entry point."""

from __future__ import annotations

import json

from coma_dist.cli import main


def test_train_then_eval_json(tmp_path, capsys):
    run = tmp_path / "run"
    code = main(
        [
            "train",
            "configs/3m.yaml",
            "--inline",
            "--quiet",
            "--json",
            "t_max=300",
            "env.n_envs=4",
            "learner.batch_episodes=4",
            "eval.episodes=4",
            "eval.final_episodes=4",
            f"run_dir={run}",
        ]
    )
    assert code == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["env_steps"] >= 300 and summary["run_dir"] == str(run)
    gif = tmp_path / "replay.gif"
    code = main(["eval", str(run), "--episodes", "6", "--greedy", "--json", "--render", str(gif)])
    assert code == 0
    result = json.loads(capsys.readouterr().out)
    assert result["episodes"] == 6 and 0.0 <= result["win_rate"] <= 1.0
    assert isinstance(result["mean_return"], float) and gif.stat().st_size > 0


def test_bad_config_is_a_clean_error(capsys):
    assert main(["train", "configs/3m.yaml", "--inline", "learner.td_lambda=2"]) == 2
    err = capsys.readouterr().err
    assert "td_lambda" in err and "Traceback" not in err
    assert main(["train", "configs/3m.yaml", "--inline", "map=4m"]) == 2
    assert "4m" in capsys.readouterr().err


def test_eval_missing_checkpoint(tmp_path, capsys):
    assert main(["eval", str(tmp_path / "nothing"), "--json"]) == 2
    assert "not found" in capsys.readouterr().err


def test_train_without_a_config_file_takes_overrides_only(tmp_path, capsys):
    run = tmp_path / "mg"
    code = main(
        [
            "train",
            "--inline",
            "env.name=matrix_game",
            "--quiet",
            "--json",
            "t_max=64",
            "env.n_envs=4",
            "learner.batch_episodes=4",
            "eval.episodes=4",
            "eval.final_episodes=4",
            f"run_dir={run}",
        ]
    )
    assert code == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["map"] == "matrix_game" and summary["env_steps"] >= 64


def test_eval_of_a_user_env_names_it_and_refuses_sim_only_flags(tmp_path, capsys):
    run = tmp_path / "mg"
    assert (
        main(
            [
                "train",
                "--inline",
                "env.name=matrix_game",
                "--quiet",
                "--json",
                "t_max=64",
                "env.n_envs=4",
                "learner.batch_episodes=4",
                "eval.episodes=4",
                "eval.final_episodes=4",
                f"run_dir={run}",
            ]
        )
        == 0
    )
    capsys.readouterr()
    assert main(["eval", str(run), "--episodes", "4", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["env"] == "matrix_game" and "map" not in result  # not the simulator's default map
    for flag in (["--map", "8m"], ["--render", str(tmp_path / "r.gif")]):
        assert main(["eval", str(run), *flag]) == 2
        err = capsys.readouterr().err
        assert flag[0] in err and "env.name=matrix_game" in err and "Traceback" not in err
