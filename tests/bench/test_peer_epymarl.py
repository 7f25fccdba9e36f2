"""The EPyMARL side-by-side bench's accounting: equal env steps, equal wall time, memory of a process tree."""

from __future__ import annotations

import os
import subprocess
import sys
import time

from bench import peer_epymarl


def test_equal_steps_takes_each_tools_last_evaluation_within_the_fewer_steps():
    ours = {"env_steps": 9000, "wall_s": 10.0, "peak_rss_bytes": 2**20, "curve": [(0, 0.1, 0.2), (5000, 0.5, 0.4)]}
    theirs = {
        "env_steps": 6000,
        "wall_s": 12.0,
        "peak_rss_bytes": 3 * 2**20,
        "curve": [(0, 0.0, None), (4000, 0.3, 0.25), (6000, 0.6, 0.5)],
    }
    text = peer_epymarl.table({"lbforaging": {"coma-dist": ours, "EPyMARL": theirs}})
    rows = text.splitlines()[2:]
    assert rows[0] == (
        "| Foraging-10x10-3p-3f-v3 | coma-dist | 900 | 1 MiB | 0.500 / 0.400 (at 5,000) | 0.500 / 0.400 (at 5,000) |"
    )
    assert rows[1] == (
        "| Foraging-10x10-3p-3f-v3 | EPyMARL | 500 | 3 MiB | 0.600 / 0.500 (at 6,000) | 0.600 / 0.500 (at 6,000) |"
    )
    assert peer_epymarl.fmt(peer_epymarl.at_steps(theirs["curve"], 3999)) == "0.000 / n/a (at 0)"
    assert peer_epymarl.fmt(None) == "no evaluation yet"


def test_a_value_learner_is_reported_greedy_only_and_its_settings_reach_both_tools():
    """QMIX / VDN: no sampled figure (greedy at epsilon 0; EPyMARL's training return is its exploration's)."""
    point = {"env_steps": 100, "wall_s": 1.0, "peak_rss_bytes": 2**20, "curve": [(50, 0.25, None)]}
    text = peer_epymarl.table({"lbforaging": {"coma-dist": point, "EPyMARL": point}}, "qmix")
    assert "| greedy return at equal env steps |" in text and "0.250 (at 50) | 0.250 (at 50) |" in text
    assert " / " not in text.splitlines()[2]
    assert set(peer_epymarl.VALUE_ALGOS) < set(peer_epymarl.ALGOS) and "coma" in peer_epymarl.ALGOS


def test_tree_rss_counts_the_children():
    child = subprocess.Popen([sys.executable, "-c", "import time; b = bytearray(64 << 20); time.sleep(30)"])
    try:
        deadline = time.monotonic() + 20
        while peer_epymarl.tree_rss(child.pid) < 64 << 20 and time.monotonic() < deadline:
            time.sleep(0.1)
        assert peer_epymarl.tree_rss(os.getpid()) >= peer_epymarl.tree_rss(child.pid) >= 64 << 20
    finally:
        child.kill()
        child.wait()


def test_ours_runs_inline_or_as_the_local_cluster_with_the_interpreter_given(tmp_path, monkeypatch):
    seen = []

    def fake_run(cmd, cwd, budget, stop_signal, log):
        seen.append(cmd)
        run_dir = tmp_path / "ours"
        run_dir.mkdir(exist_ok=True)
        (run_dir / "metrics.jsonl").write_text('{"kind": "eval", "t_env": 50, "greedy_return": 1.5}\n')
        return {"wall_s": 1.0, "peak_rss_bytes": 0, "returncode": 0}

    monkeypatch.setattr(peer_epymarl, "run_for", fake_run)
    task = peer_epymarl.TASKS["lbforaging"]
    for mode in ("inline", "cluster"):
        got = peer_epymarl.ours(task, "qmix", 1.0, 100, tmp_path, mode, "/venv/bin/python")
        assert got["curve"] == [(50, 1.5, None)] and got["env_steps"] == 50
    inline, cluster = seen
    assert inline[:4] == ["/venv/bin/python", "-m", "coma_dist.cli", "train"] and "--inline" in inline
    assert "--inline" not in cluster and "algo=qmix" in cluster and "eval.sampled=false" in cluster


def test_epymarl_runs_its_gru_agent_unless_told_to_keep_its_default(tmp_path, monkeypatch):
    seen = []
    info = tmp_path / "results" / "sacred" / "qmix" / "task" / "1" / "info.json"

    def fake_run(cmd, cwd, budget, stop_signal, log):
        seen.append(cmd)
        info.parent.mkdir(parents=True, exist_ok=True)
        info.write_text(
            '{"test_return_mean": [0.5], "test_return_mean_T": [100], "return_mean": [], "return_mean_T": []}'
        )
        return {"wall_s": 1.0, "peak_rss_bytes": 0, "returncode": 0}

    monkeypatch.setattr(peer_epymarl, "run_for", fake_run)
    task = peer_epymarl.TASKS["lbforaging"]
    for agent in ("rnn", "default"):
        info.unlink(missing_ok=True)
        got = peer_epymarl.theirs(task, "qmix", 1.0, 100, tmp_path, tmp_path, "/epy/bin/python", agent)
        assert got["curve"] == [(100, 0.5, None)]
    rnn, default = seen
    assert "use_rnn=True" in rnn and "--config=qmix" in rnn and not any("use_rnn" in a for a in default)
