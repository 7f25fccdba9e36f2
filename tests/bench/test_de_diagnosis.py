"""The DE diagnosis: its figures on a run written by hand."""

from __future__ import annotations

import json

import pytest

from bench.de_diagnosis import by_map, diagnose_run, markdown, win_change


def write_run(path, adopted: bool) -> None:
    path.mkdir()
    rows = [
        {"kind": "eval", "t_env": 90, "greedy_win_rate": 0.5},
        {"kind": "de", "event": "population", "t_env": 100, "invocation": 1, "best_fitness": 10.0,
         "worst_fitness": 7.0, "diversity": 1.0},
        {"kind": "de", "event": "generation", "t_env": 100, "invocation": 1, "best_fitness": 10.0,
         "worst_fitness": 10.0, "diversity": 2.0},
        {"kind": "de", "event": "generation", "t_env": 100, "invocation": 1, "best_fitness": 12.0,
         "worst_fitness": 9.0, "diversity": 4.0},
        {"kind": "de", "event": "reentry", "t_env": 100, "invocation": 1, "best_fitness": 12.0,
         "actor_fitness": 8.0, "validated_fitness": 9.0, "replaced_actor": adopted},
        {"kind": "eval", "t_env": 110, "greedy_win_rate": 0.75},
    ]  # fmt: skip
    (path / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    summary = {"map": "3m", "algo": "de_coma", "env_steps": 900, "de_env_steps": 100, "curve_mean_win_rate": 0.6}
    (path / "summary.json").write_text(json.dumps(summary))


def test_each_figure_comes_from_the_runs_records(tmp_path):
    write_run(tmp_path / "a", adopted=True)
    write_run(tmp_path / "b", adopted=False)
    a, b = diagnose_run(tmp_path / "a"), diagnose_run(tmp_path / "b")
    assert a["budget_share"] == pytest.approx(0.1) and (a["invocations"], a["adopted"], b["adopted"]) == (1, 1, 0)
    assert a["initial_spread"] == 3.0 and a["tied_generations"] == 0.5 and a["operator_gain"] == 2.0
    assert a["winners_curse"] == 3.0 and a["validated_margin"] == 1.0
    assert a["win_change_adopted"] == 0.25 and a["win_change_kept"] is None and b["win_change_kept"] == 0.25
    row = by_map([a, b])["3m"]
    assert (row["runs"], row["invocations"], row["adopted"]) == (2, 2, 1) and row["diversity_last"] == 3.0
    assert "| 3m | 2 | 0.100 | 1 / 2 |" in markdown(by_map([a, b]))


def test_a_run_without_de_records_is_skipped_and_an_edge_evaluation_counts_before(tmp_path):
    (tmp_path / "c").mkdir()
    (tmp_path / "c" / "metrics.jsonl").write_text(json.dumps({"kind": "eval", "t_env": 5}) + "\n")
    assert diagnose_run(tmp_path / "c") is None
    assert win_change([(100, 0.2), (200, 0.6)], 100) == pytest.approx(0.4) and win_change([(100, 0.2)], 100) is None
