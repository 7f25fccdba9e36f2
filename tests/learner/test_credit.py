"""The credit rule with many simulated workers and no sockets: every worker keeps stepping, the budget holds."""

from __future__ import annotations

import pytest
from coma_dist.learner.credit import CreditRule, batch_target, plan_grants, revoke_stalled, spend
from coma_dist.learner.roster import WorkerEntry

from coma_dist.config import Config
from coma_dist.loader import load_config

RULE = CreditRule(chunk=4, window=8, floor=24, lag_updates=4, timeout_s=30.0)


def workers(n: int) -> list[WorkerEntry]:
    return [WorkerEntry(f"w{i}".encode(), f"w{i}", 8, joined=float(i), last_seen=0.0) for i in range(n)]


def simulate(rule: CreditRule, n: int, ticks: int, take: int, produce: int = 1) -> dict:
    """Each tick: grants for updates of ``take``, every worker finishes ``produce`` episodes and sends whole
    messages against its credit, the learner trains on ``take`` once that many wait. Returns what was seen."""
    ws = workers(n)
    finished = {w.identity: 0 for w in ws}
    budget = rule.budget(n, take)
    queued, worst_queue, worst_budget, idle, holders = 0, 0, 0, 0, []
    for t in range(ticks):
        plan_grants(rule, ws, queued, take, now=float(t))
        worst_budget = max(worst_budget, queued + sum(w.credit for w in ws) - budget)
        holders.append(sum(w.credit > 0 for w in ws))
        for w in ws:
            finished[w.identity] += produce
            while finished[w.identity] >= rule.chunk and spend(w, rule.chunk, float(t)):
                finished[w.identity] -= rule.chunk
                queued += rule.chunk
            # a worker stops stepping when it has a message waiting and no credit for it
            stopped = finished[w.identity] >= rule.chunk and w.credit < rule.chunk
            idle += stopped and queued + sum(x.credit for x in ws) < budget
        worst_queue = max(worst_queue, queued)
        if queued >= take:
            queued -= take
    return {
        "worst_queue": worst_queue,
        "over_budget": worst_budget,
        "idle_with_room": idle,
        "min_holders": min(holders[5:]),
        "max_holders": max(holders),
    }


def test_every_one_of_64_workers_holds_credit_when_the_batch_grows_with_their_battles():
    take = batch_target(16, 256, 32, battles=64 * 8)  # 64 workers x 8 battles: 256 episodes an update
    seen = simulate(RULE, 64, ticks=200, take=take)
    assert seen["min_holders"] == 64  # the old fixed 24-episode intake in chunks of 4: at most 6
    assert seen["idle_with_room"] == 0  # nobody stops for want of credit while the budget has room
    assert seen["over_budget"] <= 0


def test_the_budget_grows_with_the_workers_up_to_the_lag_bound():
    assert RULE.budget(1, take=16) == 24 and RULE.budget(2, take=16) == 32 and RULE.budget(64, take=16) == 64
    assert RULE.budget(64, take=256) == 256 + 64 * 8
    assert RULE.budget(10_000, take=256) == 256 * 4  # never more than lag_updates updates' worth queued
    assert RULE.share(1, take=16) == 24  # a lone worker may fill it (two messages throttled it into lockstep)
    assert RULE.share(64, take=16) == 4 and RULE.share(64, take=256) == 12  # whole messages, at least one


def test_a_learner_bound_fixed_batch_queues_no_more_than_the_lag_bound():
    """64 workers against a learner taking 16 a tick: the queue stays within lag_updates batches."""
    seen = simulate(RULE, 64, ticks=300, take=16)
    assert seen["worst_queue"] <= 16 * RULE.lag_updates
    assert seen["over_budget"] <= 0
    assert seen["max_holders"] <= RULE.budget(64, 16) // RULE.chunk  # credit goes no further than the budget


@pytest.mark.parametrize("n", [1, 2, 8, 32, 64])
def test_grants_are_whole_messages_spread_evenly(n):
    ws = workers(n)
    take = batch_target(16, 256, 32, battles=8 * n)
    plan_grants(RULE, ws, queued=0, take=take, now=0.0)
    credits = [w.credit for w in ws]
    assert all(c % RULE.chunk == 0 for c in credits)
    assert max(credits) - min(credits) <= RULE.chunk
    assert sum(credits) <= RULE.budget(n, take)


def test_idle_credit_is_revoked_and_the_worker_gets_one_message_at_a_time_until_it_sends():
    ws = workers(3)
    plan_grants(RULE, ws, queued=0, take=16, now=0.0)
    held = ws[0].credit
    for w in ws[1:]:  # the others keep sending
        assert spend(w, 4, now=29.0)
    assert revoke_stalled(RULE, ws, now=31.0) == [ws[0]]
    assert ws[0].credit == 0 and ws[0].probation and ws[0].grace == held
    plan_grants(RULE, ws, queued=0, take=16, now=31.0)
    assert ws[0].credit == RULE.chunk  # probation: one message's worth
    assert spend(ws[0], 4, now=32.0) and not ws[0].probation  # sending ends the probation
    assert spend(ws[0], 4, now=32.0)  # a message sent against the revoked grant, still in flight: accepted
    assert ws[0].grace == held - 4


def test_a_sender_beyond_its_credit_or_unknown_is_refused():
    (w,) = workers(1)
    assert not spend(None, 4, now=0.0)
    assert not spend(w, 4, now=0.0)  # no credit yet
    w.credit = 4
    assert not spend(w, 8, now=0.0)  # more than granted: refused whole, credit untouched
    assert w.credit == 4
    assert not spend(w, 0, now=0.0) and not spend(w, -4, now=0.0)
    assert spend(w, 4, now=0.0) and w.credit == 0


def test_the_rule_follows_the_config():
    rule = CreditRule.from_config(load_config(None, ["cluster.worker_window_episodes=12", "cluster.max_policy_lag=4"]))
    assert (rule.window, rule.chunk, rule.lag_updates) == (12, 4, 2)
    default = CreditRule.from_config(Config())
    assert (default.window, default.floor, default.lag_updates) == (8, 24, 4)


def test_the_batch_follows_the_battles_in_flight_with_the_inline_ratio():
    assert batch_target(16, 0, 32, battles=512) == 16  # fixed batch: no growth
    assert batch_target(16, 256, 32, battles=32) == 16  # the inline trainer's 32 battles: its batch
    assert batch_target(16, 256, 32, battles=128) == 64  # 16 workers x 8 battles
    assert batch_target(16, 256, 32, battles=8) == 16  # never below batch_episodes
    assert batch_target(16, 256, 32, battles=4096) == 256  # nor above the maximum
