"""Intake (policy-lag rule, lag tallies), roster (liveness, credit) and task board (splits, re-sends, late results)."""

from __future__ import annotations

import numpy as np
import pytest
from coma_dist.learner.intake import EpisodeIntake
from coma_dist.learner.roster import JOIN_GRACE_S, Roster
from coma_dist.learner.tasks import TaskBoard, summarise_job

from coma_dist.train.lag import LagTally
from tests.helpers.clock import Clock


def episode(versions: list[int]) -> dict:
    """An episode whose rows were chosen by ``versions`` (the last entry is the bootstrap row)."""
    return {"version": np.array(versions, np.int64), "length": len(versions) - 1, "return": 1.0, "won": False}


def test_stale_episodes_are_dropped_by_their_oldest_row():
    intake = EpisodeIntake(capacity=10, max_policy_lag=2)
    intake.add([episode([3, 4, 5]), episode([1, 5, 5]), episode([2, 2, 2])])
    # at version 4: lags of the oldest rows are 1, 3, 2 -> only the second is beyond 2
    batch = intake.take(2, version=4)
    assert [int(e["version"][0]) for e in batch] == [3, 2]
    assert intake.dropped_stale == 1 and len(intake) == 0
    assert intake.take(1, version=4) is None  # fewer than asked: wait


def test_lag_tally_counts_rows_and_sends():
    tally = LagTally()
    oldest = tally.add([episode([3, 4, 5]), episode([5, 5])], version=6)
    assert oldest.tolist() == [3, 1]
    # step rows (the bootstrap row is not trained on as a step): lags 3, 2 and 1
    assert tally.rows[:4].tolist() == [0, 1, 1, 1]
    assert tally.sends[:4].tolist() == [0, 2, 0, 0]  # both episodes' last rows were chosen by version 5
    s = tally.summary()
    assert s["policy_lag_p50"] == 2.0 and s["policy_lag_max"] == 3.0 and s["send_lag_p50"] == 1.0
    assert s["policy_lag_mean"] == pytest.approx(2.0)


def test_intake_round_trips_through_a_checkpoint():
    intake = EpisodeIntake(capacity=10, max_policy_lag=8)
    intake.add([episode([1, 2, 3]), episode([2, 3])])
    intake.take(1, version=3)
    other = EpisodeIntake(capacity=10, max_policy_lag=8)
    other.load_state_dict(intake.state_dict())
    assert len(other) == 1 and other.queue[0]["version"].tolist() == [2, 3]
    assert np.array_equal(other.lags.rows, intake.lags.rows)


def test_roster_expires_silent_workers_only():
    clock = Clock()
    roster = Roster(heartbeat_s=1.0, liveness=3, clock=clock)
    roster.join(b"a", "a", 4)
    roster.join(b"b", "b", 4)
    roster.join(b"c", "c", 4)  # never heard from after its welcome: it may still be building its battles
    roster.seen(b"a")
    roster.seen(b"b")
    clock.t = 2.5
    roster.seen(b"a")
    clock.t = 3.5
    assert [w.name for w in roster.expire()] == ["b"]  # b silent 3.5 s > 3 s; a heard 1 s ago
    clock.t = 6.0
    assert [w.name for w in roster.expire()] == ["a"] and len(roster) == 1
    assert roster.seen(b"a") is None
    clock.t = JOIN_GRACE_S + 0.5
    assert [w.name for w in roster.expire()] == ["c"]  # the grace is one long silence, not forever


def test_task_board_splits_resends_and_ignores_late_results():
    clock = Clock()
    board = TaskBoard(timeout_s=10.0, chunk=32, clock=clock)
    job = board.submit("eval", np.zeros(5, np.float32), version=7, episodes=80, seed=100, modes=["greedy"])
    tasks = [board.next_pending() for _ in range(3)]
    assert [(t.episodes, t.seed) for t in tasks] == [(32, 100), (32, 132), (16, 164)]  # same battles however split
    assert board.next_pending() is None
    for t in tasks:
        board.assigned(t, b"w1")
    clock.t = 11.0
    assert {t.id for t in board.expired()} == {t.id for t in tasks}  # all timed out: back in the queue
    again = board.next_pending()
    board.assigned(again, b"w2")

    def result(n: int, won: bool) -> dict:
        return {"returns": np.full(n, 2.0, np.float32), "won": np.full(n, won), "lengths": np.full(n, 10, np.int32)}

    assert board.complete(again.id, b"w1", result(again.episodes, True)) == ("late", None)  # not its task any more
    assert board.complete(again.id, b"w2", result(again.episodes + 1, True)) == ("shape", None)
    status, done = board.complete(again.id, b"w2", result(again.episodes, True))
    assert status == "ok" and done is None
    assert board.complete(again.id, b"w2", result(again.episodes, True)) == ("late", None)  # duplicate
    rest = [board.next_pending(), board.next_pending()]
    finished = None
    for t in rest:
        board.assigned(t, b"w3")
        _, finished = board.complete(t.id, b"w3", result(t.episodes, False))
    assert finished is job
    summary = summarise_job(job)["greedy"]
    assert summary["episodes"] == 80 and summary["win_rate"] == pytest.approx(32 / 80)
    assert summary["env_steps"] == 800


def test_non_finite_fitness_is_rejected():
    board = TaskBoard(timeout_s=10.0)
    board.submit("eval", np.zeros(3, np.float32), 0, 2, 0, ["greedy"])
    task = board.next_pending()
    board.assigned(task, b"w")
    bad = {"returns": np.array([1.0, np.nan], np.float32), "won": np.zeros(2, bool), "lengths": np.ones(2, np.int32)}
    assert board.complete(task.id, b"w", bad) == ("values", None)
