"""coma-learner's command line: a fresh start refuses a run directory that holds a run."""

from __future__ import annotations

from coma_dist.learner.cli import main


def test_fresh_learner_refuses_a_held_run_directory(tmp_path, capsys):
    run = tmp_path / "run"
    run.mkdir()
    (run / "metrics.jsonl").write_text('{"t_env": 7}\n')
    assert (
        main(
            [
                "configs/3m.yaml",
                f"run_dir={run}",
                "--episode-port",
                "0",
                "--param-port",
                "0",
                "--control-port",
                "0",
                "--metrics-port",
                "0",
                "--quiet",
            ]
        )
        == 2
    )
    err = capsys.readouterr().err
    assert "coma-learner: error:" in err and "already holds a run" in err and "--resume" in err
    assert (run / "metrics.jsonl").read_text() == '{"t_env": 7}\n'
