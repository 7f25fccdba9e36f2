"""The local cluster's plan of the cores: threads that add up, each process's pools, one line when it cannot fit."""

from __future__ import annotations

import os
import sys

import pytest

from bench import cluster_speed
from coma_dist.loader import load_config
from coma_dist.service import local_cluster
from coma_dist.service.local_cluster import LocalCluster, plan_cluster
from coma_dist.service.process import THREAD_VARS, set_threads, thread_env


def cfg(*overrides: str):
    return load_config(None, ["map=3m", *overrides])


def test_the_default_plan_fits_two_cores_and_says_nothing():
    plan = plan_cluster(cfg(), 2)
    assert (plan.workers, plan.worker_threads, plan.learner_threads, plan.worker_envs) == (1, 1, 1, 32)
    assert plan.busy_threads == 2 and not plan.oversubscribed
    assert plan.warning(32) is None


def test_more_workers_than_the_cores_run_is_one_line_naming_the_cost():
    plan = plan_cluster(cfg("workers=2"), 2)
    assert (plan.workers, plan.learner_threads, plan.worker_envs) == (2, 1, 16)  # env.n_envs 32 split
    assert plan.oversubscribed and plan.busy_threads == 3
    note = plan.warning(32)
    assert "\n" not in note and note.startswith("coma: note: workers=2 asks for 3 busy threads")
    assert "on 2 cores" in note and "16 of the 32 battles" in note and "workers=1" in note
    assert "--workers 1,2" in note
    # battles not split: the note has no advice about them
    assert "battles" not in plan_cluster(cfg("workers=2", "cluster.worker_envs=32"), 2).warning(32)


def test_a_learner_given_too_many_threads_is_told_to_lower_them():
    note = plan_cluster(cfg("cluster.learner_threads=4"), 2).warning(32)
    assert note is not None and "lower cluster.learner_threads" in note and "expect fewer" not in note


def test_on_more_cores_the_learner_gets_what_the_workers_leave():
    plan = plan_cluster(cfg("workers=3"), 8)
    assert (plan.learner_threads, plan.busy_threads, plan.worker_envs) == (5, 8, 11)
    assert not plan.oversubscribed


def test_every_child_gets_every_pool_pinned(monkeypatch):
    monkeypatch.setattr(local_cluster, "cores", lambda: 2)
    cluster = LocalCluster(cfg("workers=2", "run_dir=/nonexistent/never-made"), quiet=True)
    env = cluster._env(cluster.worker_threads)
    assert {var: env[var] for var in THREAD_VARS} == thread_env(1)
    assert {"NUMBA_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"} <= set(THREAD_VARS)


def test_set_threads_leaves_numba_s_variable_alone(monkeypatch):
    import torch

    before = torch.get_num_threads()
    monkeypatch.delenv("NUMBA_NUM_THREADS", raising=False)
    for var in THREAD_VARS:
        if var != "NUMBA_NUM_THREADS":
            monkeypatch.setenv(var, "7")
    try:
        set_threads(1)
        assert torch.get_num_threads() == 1 and os.environ["OMP_NUM_THREADS"] == "1"
        assert "NUMBA_NUM_THREADS" not in os.environ  # numba refuses a changed value once its threads run
    finally:
        torch.set_num_threads(before)


def test_the_note_is_said_at_start_even_when_quiet(monkeypatch, capsys):
    monkeypatch.setattr(local_cluster, "cores", lambda: 2)
    cluster = LocalCluster(cfg("workers=2", "run_dir=/nonexistent/never-made"), quiet=True)

    def refuse():
        raise local_cluster.ClusterError("not starting anything in this test")

    monkeypatch.setattr(cluster, "_start_learner", refuse)
    assert cluster.run() == 1
    err = capsys.readouterr().err.splitlines()
    assert err[0].startswith("coma: note: workers=2 asks for 3 busy threads") and "not starting" in err[1]


def test_the_bench_pairs_each_run_with_the_workers_1_run_of_its_repetition():
    def row(rep, n, rate, w_us, l_ms):
        return {
            "rep": rep,
            "workers": n,
            "asked": n,
            "env_steps_per_s": rate,
            "steady_steps_per_s": None,
            "worker_cpu_us_per_step": w_us,
            "learner_cpu_ms_per_update": l_ms,
            "cpu_us_per_step": None,
            "dropped_stale": 0,
            "episodes": 100,
        }

    rows = [
        row(0, 1, 100.0, 30.0, 20.0),
        row(0, 2, 80.0, 60.0, 30.0),
        row(1, 1, 50.0, 30.0, 20.0),
        row(1, 2, 45.0, 45.0, 20.0),
    ]
    cluster_speed.add_ratios(rows)
    assert [r["x_w1"] for r in rows] == [1.0, 0.8, 1.0, 0.9]  # against its own repetition, not the first
    assert [r["worker_cpu_x_w1"] for r in rows] == [1.0, 2.0, 1.0, 1.5]
    medians = cluster_speed.median_ratios(rows, [1, 2])
    assert medians["w=2"]["x_w1"] == pytest.approx(0.85) and medians["w=2"]["learner_cpu_x_w1"] == 1.25
    assert medians["w=1"]["runs"] == 2


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_the_bench_reads_threads_and_context_switches_from_proc():
    snap = cluster_speed._proc_snapshot(os.getpid())
    assert snap is not None and str(os.getpid()) in snap["threads"] and snap["cpu"] >= 0
    assert snap["nvcsw"] >= 0 and snap["vcsw"] > 0
    assert cluster_speed._proc_snapshot(2**22 + 12345) is None  # no such process


class FakeChild(local_cluster.Child):
    """A daemon whose exit statuses are scripted: ``codes`` are what successive poll() calls return."""

    def __init__(self, name: str, codes: list) -> None:
        super().__init__(name, [], {})
        self.codes, self.starts = codes, 0

    def start(self) -> None:
        self.starts += 1

    def poll(self):
        return self.codes.pop(0) if len(self.codes) > 1 else self.codes[0]


def test_a_worker_that_stops_mid_run_is_restarted_and_one_that_finished_is_not():
    """A worker SIGTERM'd mid-run exits 143 (workers/session.py): restarted; before, it exited 0 and the cluster
    idled without it."""
    cluster = LocalCluster(cfg("run_dir=/nonexistent/never-made"), quiet=True)
    cluster.learner = FakeChild("learner", [None] * 15 + [0])  # runs 1.5 s (the supervisor polls every 0.1 s)
    stopped, finished = FakeChild("w0", [143]), FakeChild("w1", [0])
    cluster.workers = [stopped, finished]
    cluster._wait_workers = lambda: None
    assert cluster._supervise() == 0
    assert stopped.starts == 1 and stopped.restarts == 1  # after the 1 s back-off
    assert finished.starts == 0  # exit 0: the run is over for it


def test_the_local_clusters_daemons_print_plain_lines_unless_told_otherwise(monkeypatch):
    """Their lines are `coma train`'s progress: no timestamps on a laptop; COMA_LOG_FORMAT still wins."""
    cluster = LocalCluster(cfg("run_dir=/nonexistent/never-made"), quiet=True)
    monkeypatch.delenv("COMA_LOG_FORMAT", raising=False)
    assert cluster._env(1)["COMA_LOG_FORMAT"] == "plain"
    monkeypatch.setenv("COMA_LOG_FORMAT", "json")
    assert cluster._env(1)["COMA_LOG_FORMAT"] == "json"
