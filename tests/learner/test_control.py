"""The learner's control plane without sockets: hellos, seeds, credit, heartbeats, revocation, bad input."""

from __future__ import annotations

import numpy as np
import pytest
from coma_dist.learner.control import SEED_SPACE, ControlPlane, Snapshot, worker_seed

from coma_dist.loader import load_config
from coma_dist.metrics import LearnerMetrics
from coma_dist.wire import messages as m
from tests.helpers.clock import Clock


class Plane:
    """A ControlPlane whose sends land in ``outbox`` and whose lines land in ``said`` / ``logged``."""

    def __init__(self, *overrides: str, session: str = "s1") -> None:
        self.cfg = load_config(None, ["learner.max_batch_episodes=64", *overrides])
        self.clock, self.outbox, self.said, self.logged = Clock(), [], [], []
        self.metrics = LearnerMetrics()
        snap = Snapshot(np.zeros(3, np.float32), 0, 0.5, {}, {})
        self.plane = ControlPlane(
            self.cfg,
            session,
            {},
            self._send,
            self.metrics,
            lambda: snap,
            self.said.append,
            lambda key, text: self.logged.append(text),
            clock=self.clock,
        )

    def _send(self, identity: bytes, msg: m.Message) -> bool:
        self.outbox.append((identity, msg))
        return True

    def hello(self, identity: bytes, seed: int | None = None, envs: int = 8) -> m.Message:
        self.plane.on_message(
            identity,
            m.make(
                m.HELLO,
                sender=identity.decode(),
                worker=identity.decode(),
                pid=1,
                host="h",
                spec=None,
                envs=envs,
                seed=seed,
            ),
        )
        return self.sent(identity, m.WELCOME)[-1]

    def sent(self, identity: bytes, type_: str) -> list[m.Message]:
        return [msg for who, msg in self.outbox if who == identity and msg.type == type_]

    def credit(self, identity: bytes) -> int:
        return sum(msg.body.episodes for msg in self.sent(identity, m.CREDIT) if not msg.body.revoke)

    def metric(self, name: str, **labels) -> float:
        return self.metrics.registry.get_sample_value(name, labels or None) or 0.0


def test_workers_without_a_seed_get_distinct_derived_ones_and_each_hello_a_new_index():
    p = Plane()
    welcomes = [p.hello(f"w{i}".encode()) for i in range(64)]
    indices = [w.body.worker_index for w in welcomes]
    seeds = [w.body.seed for w in welcomes]
    assert indices == list(range(64))
    assert len(set(seeds)) == 64 and all(0 <= s < SEED_SPACE for s in seeds)
    again = p.hello(b"w0")  # the same worker reconnecting: a new index, a new stream
    assert again.body.worker_index == 64 and again.body.seed not in seeds
    assert seeds[3] == worker_seed(p.cfg.seed, "s1", 3)
    other_session = Plane(session="s2").hello(b"w0")
    assert other_session.body.seed != seeds[0]  # a restarted learner never replays the old session's battles
    assert "index 5, seed" in p.said[5]
    assert p.metric("coma_learner_worker_seed", worker="w5", index="5") == seeds[5]


def test_an_explicit_seed_is_kept_and_a_twin_is_warned_about():
    p = Plane()
    assert p.hello(b"a", seed=7).body.seed == 7
    assert p.hello(b"b", seed=8).body.seed == 8
    assert not any("warning" in line for line in p.said)
    assert p.hello(b"c", seed=7).body.seed == 7
    assert any("warning: worker c uses --seed 7 like a" in line for line in p.said)
    assert p.metric("coma_learner_worker_seed_collisions_total") == 1


def test_credit_reaches_every_worker_and_follows_the_budget():
    p = Plane()
    for i in range(32):
        p.hello(f"w{i}".encode())
    p.plane.housekeeping(queued=0, version=0)
    credits = [p.credit(f"w{i}".encode()) for i in range(32)]
    assert min(credits) >= p.cfg.cluster.episodes_per_message  # all 32 hold credit (the old rule: 6)
    assert sum(credits) <= p.plane.budget() == min(64 + 32 * 8, 64 * 4)  # the lag bound: 4 batches of 64
    assert p.plane.accept_episodes("w3", 4) and not p.plane.accept_episodes("nobody", 4)
    assert not p.plane.accept_episodes("w4", credits[4] + 4)  # beyond what it was granted: refused whole


def test_idle_credit_is_revoked_and_the_worker_is_told():
    p = Plane("cluster.credit_timeout_s=10", "cluster.heartbeat_interval_s=100")
    p.hello(b"a")
    p.hello(b"b")
    p.plane.housekeeping(queued=0, version=0)
    p.clock.t = 9.0
    assert p.plane.accept_episodes("b", 4)  # b sends, a sits on its credit
    p.clock.t = 10.5
    p.plane.housekeeping(queued=4, version=1)
    revokes = [msg for msg in p.sent(b"a", m.CREDIT) if msg.body.revoke]
    assert len(revokes) == 1 and not [msg for msg in p.sent(b"b", m.CREDIT) if msg.body.revoke]
    assert p.metric("coma_learner_credit_revocations_total") == 1
    assert p.plane.roster.workers[b"a"].credit == p.cfg.cluster.episodes_per_message  # probation: one message
    assert any("revoked the credit of worker a" in line for line in p.logged)


def test_a_silent_worker_is_expired_and_its_credit_returns():
    p = Plane("cluster.heartbeat_interval_s=1", "cluster.liveness=3")
    p.hello(b"a")
    p.hello(b"b")
    for who in (b"a", b"b"):  # both have spoken since their welcome (no join grace any more)
        p.plane.on_message(who, m.make(m.HEARTBEAT, sender="x", version=0, session="s1", stats={}))
    p.plane.housekeeping(queued=0, version=0)
    p.clock.t = 2.0
    p.plane.on_message(b"b", m.make(m.HEARTBEAT, sender="b", version=0, session="s1", stats={}))
    p.clock.t = 3.5
    p.plane.housekeeping(queued=0, version=0)
    assert list(p.plane.roster.workers) == [b"b"]
    assert p.metric("coma_learner_worker_heartbeat_timeouts_total") == 1
    assert p.plane.roster.workers[b"b"].credit <= p.plane.budget()


def test_heartbeat_stats_are_kept_and_summed_with_those_of_workers_that_left():
    p = Plane()
    p.hello(b"a")
    p.hello(b"b")
    beat = {"cpu_s": 2.0, "env_cpu_s": 0.5, "env_steps": 1000}
    for who in (b"a", b"b"):
        p.plane.on_message(who, m.make(m.HEARTBEAT, sender="x", version=0, session="s1", stats=beat))
    p.plane.on_message(b"a", m.make(m.BYE, sender="a", reason="stopping"))
    assert p.plane.worker_totals() == {
        "cpu_s": 4.0,
        "env_cpu_s": 1.0,
        "env_steps": 2000.0,
        "credit_wait_s": 0.0,
        "send_wait_s": 0.0,
    }


@pytest.mark.parametrize(
    "stats", [{"cpu_s": -1.0}, {"cpu_s": float("nan")}, {"rss": 1.0}, {"cpu_s": "1"}, {"env_steps": True}]
)
def test_bad_heartbeat_stats_are_counted_and_ignored(stats):
    p = Plane()
    p.hello(b"a")
    p.plane.on_message(b"a", m.make(m.HEARTBEAT, sender="a", version=0, session="s1", stats=stats))
    assert p.plane.roster.workers[b"a"].stats == {}
    assert p.metric("coma_learner_bad_messages_total", socket="control", reason="fields") == 1


def test_an_unknown_worker_is_told_to_say_hello_and_learner_only_types_are_refused():
    p = Plane()
    p.plane.on_message(b"x", m.make(m.HEARTBEAT, sender="x", version=0, session="s1", stats={}))
    assert p.sent(b"x", m.BYE)[0].body.reason.startswith("unknown worker")
    p.hello(b"a")
    p.plane.on_message(b"a", m.make(m.CREDIT, sender="a", episodes=4, session="s1", revoke=False))
    assert p.metric("coma_learner_bad_messages_total", socket="control", reason="type") == 1


def test_hellos_asking_for_impossible_battle_counts_are_refused():
    p = Plane()
    p.plane.on_message(b"a", m.make(m.HELLO, sender="a", worker="a", pid=1, host="h", spec=None, envs=70000, seed=None))
    assert p.sent(b"a", m.REFUSE) and not p.plane.roster.workers
    assert p.metric("coma_learner_workers_refused_total", reason="envs") == 1
