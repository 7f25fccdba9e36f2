"""``coma report``: exact statistics on hand-made run directories, and one real inline run read back."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from coma_dist.cli import add_report_command, run_report
from coma_dist.report import (
    ReportError,
    average_ranks,
    build_report,
    curve_stats,
    expand_run_dirs,
    friedman_ranks,
    group_curves,
    group_runs,
    load_run,
    seed_grid,
    write_report,
)


def fake_run(
    root: Path,
    map_name: str,
    algo: str,
    seed: int,
    win: list[float],
    ret: list[float] | None = None,
    t: list[int] | None = None,
    final_win: float | None = 0.5,
    summary_extra: dict | None = None,
    modes: tuple[str, ...] = ("greedy", "sampled"),
) -> Path:
    """A run directory laid out like the inline trainer's; sampled curves are half the greedy ones."""
    path = root / f"{map_name}_{algo}_s{seed}"
    path.mkdir(parents=True)
    t = t if t is not None else [100 * i for i in range(len(win))]
    ret = ret if ret is not None else [10.0 * w for w in win]
    config = {"algo": algo, "seed": seed, "env": {"map": map_name}, "eval": {"episodes": 4, "final_episodes": 8}}
    (path / "config.yaml").write_text(yaml.safe_dump(config))
    lines = []
    for step, w, r in zip(t, win, ret, strict=True):
        lines.append({"kind": "train", "t_env": step + 50, "train_win_rate": w, "train_return": r})
        lines.append(
            {
                "kind": "eval",
                "t_env": step,
                "episodes": 1,
                "final": False,
                **{k: v for m in modes for k, v in _mode_fields(m, w, r).items()},
            }
        )
    end = t[-1] + 50
    if final_win is not None:
        lines.append(
            {
                "kind": "eval",
                "t_env": end,
                "final": True,
                **{k: v for m in modes for k, v in _mode_fields(m, final_win, 10 * final_win).items()},
            }
        )
    (path / "metrics.jsonl").write_text("".join(json.dumps(x) + "\n" for x in lines))
    summary = {"map": map_name, "algo": algo, "seed": seed, "env_steps": end, "wall_s": 12.0, **(summary_extra or {})}
    (path / "summary.json").write_text(json.dumps(summary))
    return path


def _mode_fields(mode: str, win: float, ret: float) -> dict:
    scale = 1.0 if mode == "greedy" else 0.5
    return {f"{mode}_win_rate": win * scale, f"{mode}_return": ret * scale, f"{mode}_length": 20.0}


# ------------------------------------------------------------------ statistics
def test_curve_statistics_are_the_papers_population_statistics():
    stats = curve_stats(np.array([0.0, 0.5, 1.0]))
    assert stats["mean"] == 0.5 and stats["max"] == 1.0 and stats["min"] == 0.0
    assert stats["std"] == pytest.approx(math.sqrt(1 / 6))  # ddof=0: 0.40824829...
    assert curve_stats(np.zeros(0)) is None


def test_load_run_reads_the_chosen_mode_and_keeps_the_final_eval_apart(tmp_path):
    path = fake_run(tmp_path, "3m", "coma", 0, [0.0, 0.5, 1.0], final_win=0.75)
    greedy, sampled = load_run(path, "greedy"), load_run(path, "sampled")
    assert greedy.t_env.tolist() == [0, 100, 200] and greedy.win.tolist() == [0.0, 0.5, 1.0]
    assert sampled.win.tolist() == [0.0, 0.25, 0.5] and sampled.ret.tolist() == [0.0, 2.5, 5.0]
    assert greedy.final_win == 0.75 and sampled.final_win == 0.375
    assert (greedy.map, greedy.algo, greedy.seed, greedy.env_steps, greedy.wall_s) == ("3m", "coma", 0, 250, 12.0)
    # 3 curve evals x 4 battles x 20 steps + the final 8 battles x 20 steps, in both modes
    assert greedy.eval_env_steps == 2 * (3 * 4 * 20 + 8 * 20) and greedy.eval_steps_source == "estimated"
    assert greedy.budget_counts_eval is False


def test_seed_averaging_and_seed_std(tmp_path):
    runs = [
        load_run(fake_run(tmp_path, "3m", "coma", 0, [0.0, 0.5, 1.0], final_win=1.0)),
        load_run(fake_run(tmp_path, "3m", "coma", 1, [0.2, 0.2, 0.2], final_win=0.0)),
    ]
    group = build_report(runs, "greedy", "none")["groups"][0]
    win = group["win"]
    assert win["mean"] == pytest.approx(0.35) and win["seed_std_of_mean"] == pytest.approx(0.15)
    assert win["std"] == pytest.approx(math.sqrt(1 / 6) / 2)
    assert win["max"] == pytest.approx(0.6) and win["min"] == pytest.approx(0.1)
    assert group["return"]["mean"] == pytest.approx(3.5)
    assert group["final_win_rate"] == 0.5 and group["seeds"] == [0, 1]
    assert group["final_win_rate_sem"] == pytest.approx(np.std([1.0, 0.0], ddof=1) / math.sqrt(2))


def test_average_ranks_share_ties():
    assert average_ranks([0.3, 0.7, 0.3, 0.1]).tolist() == [2.5, 1.0, 2.5, 4.0]
    assert average_ranks([0.5, 0.5]).tolist() == [1.5, 1.5]


def test_friedman_ranks_paired_and_unpaired(tmp_path):
    means = {
        ("A", "coma", 0): 0.5,
        ("A", "de_coma", 0): 0.5,
        ("A", "central_v", 0): 0.2,
        ("A", "coma", 1): 0.3,
        ("A", "de_coma", 1): 0.6,
        ("A", "central_v", 1): 0.1,
        ("A", "de_coma", 2): 0.9,  # no partner seed: left out of the paired blocks
        ("B", "coma", 0): 0.4,
        ("B", "de_coma", 5): 0.2,
    }
    runs = [load_run(fake_run(tmp_path, m, a, s, [v, v])) for (m, a, s), v in means.items()]
    ranks = friedman_ranks(group_runs(runs))
    a = ranks["per_map"]["A"]
    assert a["paired"] and a["seeds"] == [0, 1]
    assert a["block_ranks"] == [[1.5, 1.5, 3.0], [1.0, 2.0, 3.0]]  # algos ordered de_coma, coma, central_v
    assert a["ranks"] == {"de_coma": 1.25, "coma": 1.75, "central_v": 3.0}
    b = ranks["per_map"]["B"]
    assert not b["paired"] and "seed-averaged" in b["basis"] and b["ranks"] == {"de_coma": 2.0, "coma": 1.0}
    assert ranks["average"]["de_coma"] == {"rank": 1.625, "n_maps": 2}
    assert ranks["average"]["coma"] == {"rank": 1.375, "n_maps": 2}
    assert ranks["average"]["central_v"] == {"rank": 3.0, "n_maps": 1}


def test_interpolation_grid_covers_only_the_shared_span(tmp_path):
    runs = [
        load_run(fake_run(tmp_path, "3m", "coma", 0, [0.0, 0.5, 1.0], t=[0, 100, 200])),
        load_run(fake_run(tmp_path, "3m", "coma", 1, [0.0, 0.0, 1.0], t=[50, 150, 250])),
    ]
    assert seed_grid(runs).tolist() == [50.0, 125.0, 200.0]
    curves = group_curves(runs)
    assert curves["win"]["mean"] == pytest.approx([0.125, 0.3125, 0.75])
    assert curves["win"]["min"] == pytest.approx([0.0, 0.0, 0.5])
    assert curves["win"]["max"] == pytest.approx([0.25, 0.625, 1.0])
    assert curves["band"] == "min..max over seeds" and curves["n_seeds"] == 2


# ------------------------------------------------------------------ the written report
def _de_vs_coma(tmp_path: Path, de: list[float], coma: list[float]) -> list[Path]:
    return [fake_run(tmp_path, "3m", "de_coma", 0, de), fake_run(tmp_path, "3m", "coma", 0, coma)]


def test_report_with_de_coma_paper_numbers_and_pngs(tmp_path):
    out = tmp_path / "out"
    md = write_report(_de_vs_coma(tmp_path / "runs", [0.6, 0.8], [0.7, 0.9]), out, "greedy", "de_coma")
    text = md.read_text()
    assert "0.700 ± 0.000 (paper 0.75)" in text and "0.800 ± 0.000 (paper 0.668)" in text
    assert "(paper 14.1)" in text and "(paper 12.9)" in text  # Table 8 means beside our returns
    assert "On 3m DE-COMA's curve mean 0.70 is below COMA's 0.80." in text
    for which in ("win", "return"):
        png = out / f"curves_3m_{which}.png"
        assert png.is_file() and png.stat().st_size > 0 and f"]({png.name})" in text
    numbers = json.loads((out / "report.json").read_text())
    assert numbers["paper_numbers"]["win"]["3m"]["de_coma"]["mean"] == 0.75
    assert numbers["verdicts"][0]["below"] is True and numbers["ranks"]["per_map"]["3m"]["ranks"]["coma"] == 1.0


@pytest.mark.parametrize(
    ("de", "coma", "relation"), [([0.8, 0.9], [0.7, 0.8], "is above"), ([0.7, 0.8], [0.8, 0.7], "equals")]
)
def test_below_sentence_only_when_our_mean_is_lower(tmp_path, de, coma, relation):
    report = build_report([load_run(p) for p in _de_vs_coma(tmp_path, de, coma)], "greedy", "none")
    texts = [v["text"] for v in report["verdicts"]]
    assert len(texts) == 1 and "below" not in texts[0] and relation in texts[0]


def test_close_numbers_get_enough_decimals(tmp_path):
    report = build_report(
        [load_run(p) for p in _de_vs_coma(tmp_path, [0.741, 0.741], [0.744, 0.744])], "greedy", "none"
    )
    assert report["verdicts"][0]["text"] == "On 3m DE-COMA's curve mean 0.741 is below COMA's 0.744."


def test_coma_table1_layout_with_and_without_a_heuristic(tmp_path):
    paths = [fake_run(tmp_path, "bw_3m", "coma", s, [0.5, 0.9], final_win=w) for s, w in ((0, 0.8), (1, 0.9))]
    text = write_report(paths, tmp_path / "a", "greedy", "coma_table1").read_text()
    assert "| bw_3m | – / 35 | – / 47 (3) | – / 56 (6) | – / 83 (3) | – / 83 (5) | 85 (5) / 87 (3) |" in text
    assert "No heuristic run" in text and "| bw_2d_3z |" in text
    heur = fake_run(tmp_path, "bw_3m", "coma", 7, [0.3, 0.3], final_win=0.4, summary_extra={"policy": "focus_fire"})
    text = write_report([*paths, heur], tmp_path / "b", "greedy", "coma_table1").read_text()
    assert "| bw_3m | 40 / 35 |" in text and "No heuristic run" not in text
    assert "On bw_3m COMA's final win rate 0.85 is above heuristic's 0.40." in text


# ------------------------------------------------------------------ bad inputs
def _strip(path: Path, name: str) -> Path:
    (path / name).unlink()
    return path


def test_bad_run_directories_name_the_path(tmp_path):
    cases = {
        "summary.json": _strip(fake_run(tmp_path, "3m", "coma", 0, [0.1]), "summary.json"),
        "config.yaml": _strip(fake_run(tmp_path, "3m", "coma", 1, [0.1]), "config.yaml"),
        "metrics.jsonl": _strip(fake_run(tmp_path, "3m", "coma", 2, [0.1]), "metrics.jsonl"),
    }
    for missing, path in cases.items():
        with pytest.raises(ReportError, match=missing) as info:
            load_run(path)
        assert str(path) in str(info.value)
    no_evals = fake_run(tmp_path, "3m", "coma", 3, [0.1])
    (no_evals / "metrics.jsonl").write_text(json.dumps({"kind": "train", "t_env": 5}) + "\n")
    with pytest.raises(ReportError, match="no eval lines") as info:
        load_run(no_evals)
    assert str(no_evals) in str(info.value)
    greedy_only = fake_run(tmp_path, "3m", "coma", 4, [0.1], modes=("greedy",))
    with pytest.raises(ReportError, match="no sampled evaluations"):
        load_run(greedy_only, "sampled")
    with pytest.raises(ReportError, match="not a directory"):
        load_run(tmp_path / "nowhere")


def test_duplicate_seed_and_empty_input_are_refused(tmp_path):
    a = load_run(fake_run(tmp_path / "x", "3m", "coma", 0, [0.1]))
    b = load_run(fake_run(tmp_path / "y", "3m", "coma", 0, [0.2]))
    with pytest.raises(ReportError, match="same map, algo and seed"):
        group_runs([a, b])
    with pytest.raises(ReportError, match="no run directories"):
        write_report([], tmp_path / "out")


def test_a_folder_of_runs_expands(tmp_path):
    paths = [fake_run(tmp_path / "runs", "3m", "coma", s, [0.1]) for s in (0, 1)]
    assert expand_run_dirs([tmp_path / "runs"]) == sorted(paths)
    assert expand_run_dirs([paths[0]]) == [paths[0]]


def _cli(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    add_report_command(parser.add_subparsers(dest="command"))
    return parser.parse_args(["report", *argv])


def test_cli_prints_the_path_and_table_or_one_error_line(tmp_path, capsys):
    runs = _de_vs_coma(tmp_path / "runs", [0.1, 0.2], [0.3, 0.4])
    assert run_report(_cli([str(p) for p in runs] + ["--out", str(tmp_path / "o"), "--paper", "de_coma"])) == 0
    out = capsys.readouterr().out
    assert f"wrote {tmp_path / 'o' / 'report.md'}" in out and "| 3m | DE-COMA |" in out and "is below" in out
    assert run_report(_cli([str(tmp_path / "missing"), "--out", str(tmp_path / "o2")])) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(tmp_path / "missing") in err


# ------------------------------------------------------------------ the real writer
def test_report_reads_a_real_inline_run(tmp_path):
    from coma_dist.loader import load_config
    from coma_dist.train.inline import train_inline

    run_dir = tmp_path / "run"
    cfg = load_config(
        "configs/3m.yaml",
        [
            "t_max=600",
            "env.n_envs=4",
            "learner.batch_episodes=4",
            "eval.interval=200",
            "eval.episodes=4",
            "eval.final_episodes=4",
            f"run_dir={run_dir}",
        ],
    )
    summary = train_inline(cfg, quiet=True)
    run = load_run(run_dir, "greedy")
    assert (run.map, run.algo, run.seed, run.env_steps) == ("3m", "coma", 0, summary["env_steps"])
    assert run.t_env.size >= 3 and run.t_env[0] == 0 and np.all(np.diff(run.t_env) > 0)
    assert run.final is not None and run.final_win == summary["final_greedy_win_rate"]
    # the trainer's curve statistic, like the report's, leaves the final (larger) evaluation out
    assert float(run.win.mean()) == pytest.approx(summary["curve_mean_win_rate"])
    assert run.budget_counts_eval is False and run.eval_env_steps > 0
    md = write_report([run], tmp_path / "out", "greedy", "de_coma")
    assert "| 3m | COMA | 1 |" in md.read_text() and (tmp_path / "out" / "curves_3m_win.png").stat().st_size > 0
