"""The rollout's credit rule and its outbox, against a fake connection (no sockets) and a test clock.

No episode goes out without credit; a message the socket holds back is retried, never dropped, and
after a reconnection its episodes go out again first, on the new connection's credit. The last test
builds real battles (the matrix game: a fraction of a second) to check the build and the policy.
"""

from __future__ import annotations

from collections import deque

import numpy as np
import pytest
import torch
from coma_dist.workers.rollout import Rollout

from coma_dist.config import ClusterConfig, Config, EnvConfig
from coma_dist.metrics import WorkerMetrics
from coma_dist.wire import messages as m
from coma_dist.wire.base import Message
from coma_dist.wire.codec import decode
from coma_dist.wire.episodes import make_spec, unpack_episodes
from tests.helpers.clock import Clock

K = 2  # episodes_per_message
INTERVAL_S = 0.05  # send_interval_s


def episode(i: int, length: int = 2, n: int = 2) -> dict:
    """A finished episode as the streaming collector makes them; its return is ``i``."""
    rows = length + 1
    return {
        "obs": np.zeros((rows, n, 3), np.float32),
        "state": np.zeros((rows, 4), np.float32),
        "avail": np.ones((rows, n, 3), bool),
        "actions": np.zeros((rows, n), np.int64),
        "probs": np.full((rows, n), 0.5, np.float32),
        "version": np.zeros(rows, np.int64),
        "epsilon": np.zeros(rows, np.float32),
        "reward": np.full(length, float(i), np.float32),
        "terminated": np.arange(length) == length - 1,
        "truncated": np.zeros(length, bool),
        "length": length,
        "return": float(i),
        "won": bool(i % 2),
    }


class FakeCollector:
    """One episode finishes at every step (episode i has return i)."""

    def __init__(self) -> None:
        self.finished: deque[dict] = deque()
        self.steps = 0
        self.policy_version = 0
        self.env = None

    def step(self, epsilon: float) -> int:
        self.steps += 1
        self.finished.append(episode(self.steps))
        return 2

    def pop_finished(self, max_episodes: int | None = None) -> list[dict]:
        k = len(self.finished) if max_episodes is None else min(max_episodes, len(self.finished))
        return [self.finished.popleft() for _ in range(k)]

    def discard_in_progress(self) -> None:
        pass


class FakeOutlet:
    """A connection's credit and episodes socket; ``room=False`` holds every message back."""

    def __init__(self, credit: int = 0, identity: str = "w-0001", room: bool = True) -> None:
        self.credit, self.identity, self.session_id, self.room = credit, identity, "s1", room
        self.sent: list[Message] = []
        self.waits: list[str] = []

    def try_send_episodes(self, frames: list) -> bool:
        if not self.room:
            return False
        self.sent.append(decode(frames))
        return True

    def wait_for_room(self, timeout_ms: int) -> None:
        self.waits.append("room")

    def wait_for_control(self, timeout_ms: int) -> None:
        self.waits.append("credit")


def returns(msg: Message) -> list[float]:
    lengths = msg.arrays["lengths"]
    return [float(r) for r in msg.arrays["reward"][np.cumsum(lengths) - 1]]


@pytest.fixture
def rollout() -> Rollout:
    r = Rollout(WorkerMetrics(), clock=Clock())
    r.collector = FakeCollector()
    r.cluster = ClusterConfig(episodes_per_message=K, send_interval_s=INTERVAL_S)
    return r


def test_no_episode_goes_out_without_credit_and_stepping_stops_at_a_messages_worth(rollout):
    out = FakeOutlet(credit=0)
    for _ in range(6):
        rollout.advance(out)
    assert out.sent == []
    assert rollout.collector.steps == K  # then it waited for credit, not stepping: memory stays bounded
    assert out.waits == ["credit"] * 4
    assert rollout.metrics.env_steps._value.get() == 2 * K


def test_episodes_go_out_as_far_as_the_credit_reaches_a_partial_message_after_the_interval(rollout):
    out = FakeOutlet(credit=3)
    rollout.advance(out)  # one finished: not a message's worth, and it has not waited
    assert out.sent == []
    rollout.advance(out)
    assert [returns(msg) for msg in out.sent] == [[1.0, 2.0]] and out.credit == 1
    rollout.advance(out)
    rollout.advance(out)  # two finished, credit for one: a partial message only once the oldest has waited
    assert len(out.sent) == 1
    rollout.clock.t += INTERVAL_S
    rollout.advance(out)
    assert [returns(msg) for msg in out.sent] == [[1.0, 2.0], [3.0]] and out.credit == 0
    for _ in range(5):
        rollout.advance(out)
    assert len(out.sent) == 2  # no more credit, no more episodes: 3 granted, 3 sent
    first = out.sent[0]
    assert first.type == m.EPISODES and first.sender == "w-0001" and first.body.session == "s1"
    assert [msg.seq for msg in out.sent] == [1, 2]
    assert rollout.metrics.episodes._value.get() == 3 and rollout.metrics.messages_sent._value.get() == 2
    assert rollout.metrics.rolling_return._value.get() == pytest.approx(2.0)


def test_a_held_back_message_is_retried_without_stepping_and_goes_out_intact(rollout):
    out = FakeOutlet(credit=4, room=False)
    rollout.advance(out)
    rollout.advance(out)  # the message is made, the socket holds it back
    assert rollout.pending is not None and out.credit == 2
    for _ in range(3):
        rollout.advance(out)
    assert rollout.collector.steps == 2 and out.waits == ["room"] * 4  # retried, not stepping meanwhile
    out.room = True
    rollout.advance(out)
    assert [returns(msg) for msg in out.sent] == [[1.0, 2.0]] and out.sent[0].seq == 1
    assert rollout.pending is None and rollout.collector.steps == 2
    assert rollout.stats()["send_wait_s"] == 0.0  # (the test clock did not move)


def test_a_held_back_message_goes_back_to_the_queue_and_out_on_the_next_connections_credit(rollout):
    old = FakeOutlet(credit=2, identity="w-old", room=False)
    rollout.advance(old)
    rollout.advance(old)
    assert rollout.pending is not None
    rollout.requeue_pending()  # a new connection: a new identity, credit 0
    new = FakeOutlet(credit=0, identity="w-new")
    assert [e["return"] for e in rollout.collector.finished] == [1.0, 2.0]
    rollout.advance(new)
    assert new.sent == [] and new.waits == ["credit"]
    new.credit = 2
    rollout.advance(new)  # steps once (episode 3 queues behind), then the old episodes go out first
    assert [returns(msg) for msg in new.sent] == [[1.0, 2.0]] and new.sent[0].sender == "w-new"
    assert [e["return"] for e in rollout.collector.finished] == [3.0]


def test_a_new_learner_session_drops_what_the_old_policy_made(rollout):
    out = FakeOutlet(credit=2, room=False)
    for _ in range(3):
        rollout.advance(out)
    rollout.version = 5
    rollout.new_learner_session(discard=False)
    assert rollout.version == -1 and rollout.pending is not None
    rollout.new_learner_session(discard=True)
    assert rollout.pending is None and not rollout.collector.finished and rollout.first_finished_at is None


# ---------------------------------------------------------------- real battles


def game() -> Config:
    return Config(
        env=EnvConfig(name="matrix_game", n_envs=2),
        cluster=ClusterConfig(episodes_per_message=K, send_interval_s=INTERVAL_S),
    )


def test_built_battles_send_episodes_that_unpack_against_their_spec_and_keep_the_newest_policy():
    cfg, cpu = game(), torch.device("cpu")
    r = Rollout(WorkerMetrics())
    r.build(cfg, seed=3, n_envs=2, device=cpu)
    size = sum(p.numel() for p in r.actor.parameters())
    r.adopt(4, 0.25, np.full(size, 0.01, np.float32), force=True)
    r.adopt(3, 0.5, np.zeros(size, np.float32))  # older than the policy acting: ignored
    assert (r.version, r.epsilon) == (4, 0.25)
    with pytest.raises(ValueError, match="1-D vector"):
        r.adopt(9, 0.0, np.zeros(size + 1, np.float32))
    out = FakeOutlet(credit=4)
    while len(out.sent) < 2:
        r.advance(out)
    spec = make_spec("matrix_game", cfg.env.map, r.collector.info)
    episodes = [e for msg in out.sent for e in unpack_episodes(msg, spec, 4, 8)]
    assert len(episodes) == 4 and all((e["version"] == 4).all() for e in episodes)
    finished = len(r.collector.finished)
    r.build(cfg, seed=4, n_envs=2, device=cpu)  # a new seed: new battles, the same actor, the queue kept
    assert r.seed == 4 and len(r.collector.finished) == finished and r.collector.policy_version == 4
