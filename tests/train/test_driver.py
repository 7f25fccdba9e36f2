"""The run driver: the one schedule (tests, checkpoints, the final test, budgets) and the one eval row."""

from __future__ import annotations

import numpy as np
import pytest

from coma_dist.config import ConfigError
from coma_dist.loader import load_config
from coma_dist.train.driver import eval_record
from coma_dist.train.evaluate import eval_modes
from coma_dist.train.farm import JobResult
from coma_dist.train.inline import InlineTrainer
from coma_dist.train.run_dir import load_checkpoint

MATRIX = [
    "env.name=matrix_game",
    "env.args.n_agents=2",
    "env.args.n_rounds=5",
    "env.args.luck=0",
    "env.n_envs=4",
    "learner.batch_episodes=4",
    "eval.episodes=4",
    "eval.final_episodes=8",
    "logging.progress_interval_s=0",
]


def trainer(tmp_path, *extra: str) -> InlineTrainer:
    return InlineTrainer(load_config(None, [*MATRIX, f"run_dir={tmp_path / 'run'}", *extra]), quiet=True)


class SilentFarm:
    """A farm whose battles never come back (a cluster with no worker): jobs are kept, never answered."""

    def __init__(self) -> None:
        self.jobs = []

    def submit(self, job) -> str:
        self.jobs.append(job)
        return f"silent-{len(self.jobs)}"

    def run_pending(self) -> None:
        pass

    def wait(self, done) -> bool:
        return done()


def test_tests_run_when_due_and_the_final_test_comes_last(tmp_path):
    t = trainer(tmp_path, "t_max=200", "eval.interval=60")
    summary = t.train()
    rows = t.run.read_metrics()
    evals = [r for r in rows if r["kind"] == "eval"]
    trains = [r for r in rows if r["kind"] == "train"]
    # one test before the first update, then one at the first update at or past each multiple of 60
    steps = [r["t_env"] for r in trains]
    due, expected = 0, []
    for t_env in [0, *steps[:-1]]:
        if t_env >= due:
            expected.append(t_env)
            due = (t_env // 60 + 1) * 60
    assert [r["t_env"] for r in evals[:-1]] == expected
    assert evals[-1]["final"] and evals[-1]["t_env"] == summary["env_steps"] == t.t_env >= 200
    assert not any(r["final"] for r in evals[:-1])
    assert evals[-1]["greedy_episodes"] == 8 and evals[0]["greedy_episodes"] == 4
    # inline, the version is the update count: the updates whose batch ended at or before the test
    assert [r["version"] for r in evals] == [sum(s <= r["t_env"] for s in steps) for r in evals]
    assert rows.index(evals[-1]) == len(rows) - 1
    # the last checkpoint is written before the final test, so a resume replays that test with the same seed
    assert load_checkpoint(tmp_path / "run")["counters"]["eval_index"] == len(evals) - 1


def test_a_final_test_that_never_comes_back_marks_the_run_interrupted(tmp_path):
    t = trainer(tmp_path, "t_max=40", "eval.interval=0")
    t.farm = SilentFarm()
    summary = t.train()
    assert [job.kind for job in t.farm.jobs] == ["final"]
    assert summary["interrupted"] and not summary["final_evaluation"]
    assert not [r for r in t.run.read_metrics() if r["kind"] == "eval"]


def test_a_resumed_finished_run_keeps_its_final_test(tmp_path):
    trainer(tmp_path, "t_max=40", "eval.interval=0").train()
    again = trainer(tmp_path, "t_max=40", "eval.interval=0")
    again.resume()
    again.farm = SilentFarm()
    summary = again.train()
    assert again.farm.jobs == [] and not summary["interrupted"]


def eval_rows(t: InlineTrainer) -> list[dict]:
    return [r for r in t.run.read_metrics() if r["kind"] == "eval"]


def test_test_rows_are_written_in_the_order_the_tests_were_due(tmp_path):
    """Before: a row was written when its battles came back, so a test a slow worker held landed after later ones."""
    t = trainer(tmp_path, "t_max=40")
    t.farm = SilentFarm()
    first, second = t.submit_evaluation(), t.submit_evaluation()
    figures = {"win_rate": 0.5, "mean_return": 1.0, "mean_length": 5.0, "episodes": 4, "env_steps": 20}

    def answer(job_id: str, t_env: int) -> JobResult:
        return JobResult(job_id, "eval", 0, {"t_env": t_env, "episodes": 0}, {"greedy": figures}, np.zeros(4))

    t.job_done(answer(second, 60))
    assert eval_rows(t) == [], "the later test waits for the earlier one"
    t.job_done(answer(first, 0))
    assert [r["t_env"] for r in eval_rows(t)] == [0, 60] and t.pending_evals == {}


def test_a_test_that_never_comes_back_is_named_and_the_others_and_the_final_are_still_written(tmp_path):
    t = trainer(tmp_path, "t_max=40")
    t.farm = SilentFarm()
    figures = {"win_rate": 0.5, "mean_return": 1.0, "mean_length": 5.0, "episodes": 4, "env_steps": 20}

    def answer(job_id: str, kind: str, t_env: int) -> JobResult:
        return JobResult(job_id, kind, 0, {"t_env": t_env, "episodes": 0}, {"greedy": figures}, np.zeros(4))

    t.submit_evaluation()  # never answered
    played = t.submit_evaluation()
    t.job_done(answer(played, "eval", 60))
    t.farm.wait = lambda done: t.job_done(answer("final", "final", 90)) or done()  # the final alone comes back
    said = []
    t._say = said.append
    assert t.run_final_evaluation()
    assert [(r["t_env"], r["final"]) for r in eval_rows(t)] == [(60, False), (90, True)] and t.pending_evals == {}
    assert said == ["no result for the test(s) at t_env [0]: their rows are missing"]


def test_tests_out_at_a_stop_are_played_on_resume_as_the_uninterrupted_run_played_them(tmp_path):
    """Before: a test still out when the checkpoint was written was lost for good: its row never came."""
    extra = ("t_max=200", "eval.interval=60")
    whole = trainer(tmp_path / "whole", *extra)
    whole.train()
    held = trainer(tmp_path / "held", *extra)
    held.farm = SilentFarm()  # a cluster whose workers never answer, then the learner is stopped
    assert held.train()["interrupted"] and eval_rows(held) == []
    assert len(load_checkpoint(tmp_path / "held" / "run")["pending_evals"]) == len(eval_rows(whole)) - 1
    again = trainer(tmp_path / "held", *extra)
    again.resume()
    summary = again.train()
    assert not summary["interrupted"]
    assert eval_rows(again) == eval_rows(whole), "the same tests, in the same order, with the same results"


def test_de_fitness_counts_in_the_budget_only_when_asked(tmp_path):
    for count, name in ((True, "in"), (False, "out")):
        t = trainer(
            tmp_path / name,
            "algo=de_coma",
            "t_max=200",
            "eval.interval=0",
            "de.interval=40",
            "de.np=4",
            "de.rounds=1",
            "de.episodes=4",
            "de.validate_episodes=4",
            f"de.count_in_budget={count}",
        )
        t.train()
        assert t.de_env_steps > 0
        assert (t.t_env + t.de_env_steps >= 200) and (t.t_env < 200 if count else t.t_env >= 200)


def test_a_fitness_result_no_invocation_owns_is_late_and_changes_nothing(tmp_path):
    t = trainer(tmp_path, "algo=de_coma", "t_max=40")
    late = []
    t.on_late_job = late.append
    result = JobResult("nobody", "fitness", 0, {}, {"sampled": {"env_steps": 5}}, np.ones(4))
    t.job_done(result)
    assert late == [result] and t.de_env_steps == 0


def test_the_eval_row_has_every_mode_and_the_job_s_counts():
    figures = {"win_rate": 0.5, "mean_return": 3.0, "mean_length": 7.0, "episodes": 4, "env_steps": 28}
    result = JobResult(
        "j", "final", 9, {"t_env": 100, "episodes": 12}, {"greedy": figures, "sampled": figures}, np.zeros(8)
    )
    row = eval_record(result)
    assert row == {
        "kind": "eval",
        "t_env": 100,
        "episodes": 12,
        "final": True,
        "version": 9,
        "greedy_win_rate": 0.5,
        "greedy_return": 3.0,
        "greedy_length": 7.0,
        "greedy_episodes": 4,
        "sampled_win_rate": 0.5,
        "sampled_return": 3.0,
        "sampled_length": 7.0,
        "sampled_episodes": 4,
    }
    assert result.env_steps == 56


def test_the_evaluation_modes_are_one_rule_and_a_config_that_tests_nothing_is_refused():
    assert eval_modes(load_config(None, []).eval) == ["greedy", "sampled"]
    assert eval_modes(load_config(None, ["eval.greedy=false"]).eval) == ["sampled"]
    with pytest.raises(ConfigError, match=r"eval.greedy and eval.sampled are both false"):
        load_config(None, ["eval.greedy=false", "eval.sampled=false"])


def test_de_runs_over_the_agent_network_of_a_value_based_learner(tmp_path):
    """DE over any algorithm: de.enabled with algo=qmix evolves the Q agents and may adopt a member."""
    t = trainer(
        tmp_path,
        "algo=qmix",
        "de.enabled=true",
        "t_max=400",
        "eval.interval=0",
        "de.interval=100",
        "de.np=4",
        "de.rounds=1",
        "de.episodes=4",
        "de.validate_episodes=4",
        "value.batch_size=8",
        "value.buffer_size=64",
        "value.updates_per_batch=1",
    )
    summary = t.train()
    rows = [r for r in t.run.read_metrics() if r["kind"] == "de"]
    assert {r["event"] for r in rows} >= {"population", "generation", "reentry"}
    assert summary["algo"] == "de_qmix" and summary["de_invocations"] >= 2 and t.de_env_steps > 0


def test_de_options_without_de_are_refused_and_name_the_way_to_turn_it_on():
    with pytest.raises(ConfigError, match=r"de.np is an option of differential evolution .*de.enabled=true"):
        load_config(None, ["algo=qmix", "de.np=6"])
    assert load_config(None, ["algo=qmix", "de.enabled=true", "de.np=6"]).de.np == 6
