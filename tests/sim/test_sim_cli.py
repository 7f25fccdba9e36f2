"""``coma sim ...`` through a stand-in top-level parser: JSON shapes, sane values, exit codes."""

from __future__ import annotations

import argparse
import json
import sys

import pytest

from coma_dist.sim.bench import FEATURE_PHASES
from coma_dist.sim.cli import add_sim_commands, run_sim
from coma_dist.sim.engine import BatchedSim
from tests.helpers.optional import need


def parser() -> argparse.ArgumentParser:
    """What coma_dist/cli.py does: a `command` subparser with `sim` added by add_sim_commands."""
    p = argparse.ArgumentParser(prog="coma")
    sub = p.add_subparsers(dest="command", required=True)
    add_sim_commands(sub)
    return p


def run(argv: list[str], capsys) -> tuple[int, str, str]:
    args = parser().parse_args(["sim", *argv])
    assert args.command == "sim"
    code = run_sim(args)
    out = capsys.readouterr()
    return code, out.out, out.err


def run_json(argv: list[str], capsys) -> dict:
    code, out, err = run([*argv, "--json"], capsys)
    assert code == 0, err
    assert out.count("\n") == 1 and out.endswith("\n"), f"expected one JSON line, got {out!r}"
    result = json.loads(out)
    assert isinstance(result, dict)
    return result


def test_info_3m_sizes(capsys) -> None:
    info = run_json(["info", "3m"], capsys)
    assert info["map"] == "3m"
    assert (info["n_agents"], info["n_enemies"], info["n_actions"]) == (3, 3, 9)
    assert (info["obs_shape"], info["state_shape"], info["episode_limit"]) == (30, 48, 60)


def test_play_focus_fire_beats_random(capsys) -> None:
    # without spawn jitter 3m is an exact mirror and focus fire trades evenly (draws)
    common = ["play", "3m", "--episodes", "16", "--envs", "16", "--seed", "1", "--set", "spawn_jitter=1.0"]
    focus = run_json([*common, "--policy", "focus_fire"], capsys)
    rand = run_json([*common, "--policy", "random"], capsys)
    for r in (focus, rand):
        assert r["episodes"] == 16
        assert 0.0 <= r["win_rate"] <= 1.0
        assert 0 < r["mean_length"] <= 60
    assert focus["win_rate"] > rand["win_rate"]
    assert focus["mean_return"] > rand["mean_return"]


def test_play_counts_exactly_n_episodes_across_rounds(capsys) -> None:
    r = run_json(["play", "3m", "--policy", "attack_nearest", "--episodes", "5", "--envs", "2"], capsys)
    assert r["episodes"] == 5 and r["n_envs"] == 2
    assert r["win_rate"] * 5 == pytest.approx(round(r["win_rate"] * 5))


def test_bench_reports_rates_and_phases(capsys) -> None:
    r = run_json(["bench", "3m", "--envs", "4", "--steps", "20"], capsys)
    assert r["n_envs"] == 4 and r["steps"] == 20
    assert r["env_steps_per_s"] > 0
    assert r["agent_steps_per_s"] == pytest.approx(3 * r["env_steps_per_s"])
    assert set(BatchedSim.PHASES) | set(FEATURE_PHASES) <= set(r["phases_s"])
    assert all(v >= 0 for v in r["phases_s"].values())
    assert sum(r["phases_pct"].values()) == pytest.approx(100.0)
    assert r["policy_s"] > 0 and r["reset_s"] >= 0


def test_maps_lists_the_registry(capsys) -> None:
    rows = {row["name"]: row for row in run_json(["maps"], capsys)["maps"]}
    assert {"3m", "27m_vs_30m"} <= set(rows)
    assert rows["3m"]["roster"] == {"allies": {"marine": 3}, "enemies": {"marine": 3}}
    big = rows["27m_vs_30m"]
    assert (big["n_agents"], big["n_enemies"], big["episode_limit"]) == (27, 30, 180)


def test_render_writes_a_gif(capsys, tmp_path) -> None:
    need("PIL")
    out = tmp_path / "3m.gif"
    r = run_json(["render", "3m", "--policy", "focus_fire", "--out", str(out), "--scale", "6"], capsys)
    assert out.exists() and r["out"] == str(out)
    assert r["frames"] == r["steps"] + 1 >= 2


@pytest.mark.parametrize(
    "argv",
    [["info", "3mm"], ["play", "nope", "--episodes", "1"], ["bench", "27m_vs_31m", "--steps", "1"]],
)
def test_unknown_map_exits_2_listing_names(argv, capsys) -> None:
    code, out, err = run([*argv, "--json"], capsys)
    assert code == 2
    assert out == ""
    assert "unknown map" in err and "3m" in err and "27m_vs_30m" in err
    assert "Traceback" not in err


def test_unknown_policy_exits_2_listing_names(capsys) -> None:
    code, out, err = run(["play", "3m", "--policy", "focusfire", "--episodes", "1"], capsys)
    assert code == 2 and out == ""
    assert "focus_fire" in err and "random" in err


def test_bad_simulator_option_exits_2(capsys) -> None:
    code, out, err = run(["info", "3m", "--set", "spawn_jiter=1", "--json"], capsys)
    assert code == 2 and out == ""
    assert "spawn_jitter" in err
    code, _, err = run(["info", "3m", "--set", "spawn_jitter"], capsys)
    assert code == 2 and "KEY=VALUE" in err


def test_human_output(capsys) -> None:
    code, out, _ = run(["info", "3m"], capsys)
    assert code == 0 and "obs_shape: 30" in out
    code, out, _ = run(["maps"], capsys)
    assert code == 0 and "27m_vs_30m" in out


def test_subcommand_required() -> None:
    with pytest.raises(SystemExit) as exc:
        parser().parse_args(["sim"])
    assert exc.value.code == 2


def test_render_without_pillow_is_a_clean_error(capsys, tmp_path, monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, "PIL", None)
    code, out, err = run(["render", "3m", "--out", str(tmp_path / "x.gif"), "--max-steps", "2", "--json"], capsys)
    assert code == 1 and out == ""
    assert "pillow" in err.lower() and "viz" in err and "Traceback" not in err
