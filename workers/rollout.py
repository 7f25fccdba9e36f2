"""The worker's battles and the episodes on their way to the learner.

``B`` battles stepped as one batched env by the same ``StreamingCollector`` the inline trainer uses,
with an inference copy of the shared actor that adopts the learner's parameters between steps.

Episodes go out only against credit the learner granted (its backpressure: the learner's intake,
and so the memory on both sides, stays bounded). Each turn does one of three things:

* retry the message the episodes socket held back (its high-water mark is the learner's other brake);
  a held-back message is kept, never dropped, and after a reconnection its episodes go back to the
  front of the queue, to be sent again on the new connection's credit;
* wait briefly, not stepping, while there is no credit and a message's worth of finished episodes;
* step the battles once, then send ``episodes_per_message`` finished episodes, or fewer once the
  oldest has waited ``send_interval_s``, as far as the credit reaches.

The seconds spent not stepping are counted by cause (no credit, the socket held back) for the
learner's figures, and both go into ``coma_worker_send_blocked_seconds_total``.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable
from typing import Protocol

import numpy as np
import torch

from coma_dist.config import ClusterConfig, Config
from coma_dist.envs.factory import make_env
from coma_dist.metrics import WorkerMetrics
from coma_dist.nn.actor import RNNActor, load_flat_parameters
from coma_dist.nn.inputs import make_actor
from coma_dist.train.streaming import StreamingCollector
from coma_dist.wire.codec import encode
from coma_dist.wire.episodes import pack_episodes

WAIT_MS = 10  # how long a turn waits for credit or for room on the socket before turning again


class Outlet(Protocol):
    """The connection as the rollout sees it (``LearnerSession``).

    Credit to spend (this connection's), the identity and learner session episodes are addressed
    from, and an episodes socket that may hold a message back.
    """

    credit: int
    identity: str
    session_id: str | None

    def try_send_episodes(self, frames: list) -> bool:
        """Send without blocking; False when the socket holds the message back."""

    def wait_for_room(self, timeout_ms: int) -> None:
        """Wait (at most ``timeout_ms``) for room on the episodes socket."""

    def wait_for_control(self, timeout_ms: int) -> None:
        """Wait (at most ``timeout_ms``) for a control message: credit, perhaps."""


class Rollout:
    """The battles, the policy acting in them, and the outbox of finished episodes."""

    def __init__(self, metrics: WorkerMetrics, clock: Callable[[], float] = time.monotonic) -> None:
        self.metrics, self.clock = metrics, clock
        self.collector: StreamingCollector | None = None
        self.actor: RNNActor | None = None
        self.seed: int | None = None  # the seed the collector's battles and sampling were built with
        self.cluster = ClusterConfig()  # episodes_per_message, send_interval_s: the config's, from the build on
        self.version, self.epsilon = -1, 0.0  # the policy acting now (-1: none of this learner session yet)
        self.pending: list | None = None  # encoded frames held back by the socket
        self.pending_episodes: list[dict] = []  # ... and the episodes in them
        self.first_finished_at: float | None = None  # when the oldest episode not yet sent finished
        self.seq = 0
        self.recent: deque[tuple[float, bool]] = deque(maxlen=200)  # (return, won) of the last episodes sent
        self.env_steps = 0
        self.cpu_started = time.process_time()
        self.credit_wait_s = self.send_wait_s = 0.0  # seconds not stepping: no credit / the socket held back

    # ------------------------------------------------------------ the battles and the policy
    def build(self, cfg: Config, seed: int, n_envs: int, device: torch.device) -> None:
        """Battles and sampling seeded with ``seed``; the actor and the finished episodes of an earlier build stay."""
        env = make_env(cfg.env, seed=seed, n_envs=n_envs)
        info = env.get_env_info()
        if self.actor is None:
            self.actor = make_actor(info, cfg.actor).to(device).eval().requires_grad_(False)
        finished = self.collector.finished if self.collector is not None else None
        self.collector = StreamingCollector(
            env, self.actor, cfg.actor, info, device, torch.Generator().manual_seed(seed), batch_episodes=1
        )
        if finished:
            self.collector.finished.extend(finished)
        self.collector.policy_version = max(self.version, 0)
        if self.seed is None:  # CPU counted from the first battles on: imports and start-up are not per step
            self.cpu_started = time.process_time()
        self.seed, self.cluster = seed, cfg.cluster

    def adopt(self, version: int, epsilon: float, params: np.ndarray, force: bool = False) -> None:
        """Act with ``params`` from now on; never an older version than the one acting (unless ``force``).

        A vector that does not fit the actor raises ValueError.
        """
        if version <= self.version and not force:
            return
        load_flat_parameters(self.actor, torch.from_numpy(np.array(params)))
        self.version, self.epsilon = version, float(epsilon)
        self.collector.policy_version = version
        self.metrics.policy_version.set(version)
        self.metrics.param_updates.inc()

    def new_learner_session(self, discard: bool) -> None:
        """Another learner session welcomed us; ``discard``: what an earlier one's policy made is not wanted."""
        if discard:
            self.collector.discard_in_progress()
            self.collector.pop_finished()
            self.pending, self.pending_episodes, self.first_finished_at = None, [], None
        self.version = -1

    def requeue_pending(self) -> None:
        """A new connection: the held-back message was made for the old identity and credit; its episodes go
        back to the front of the queue, to be sent on the new connection's credit."""
        if self.pending is not None:
            self.collector.finished.extendleft(reversed(self.pending_episodes))
            self.pending, self.pending_episodes = None, []

    # ------------------------------------------------------------ each turn
    def advance(self, outlet: Outlet) -> None:
        """One turn: retry a held-back message, or wait for credit, or step the battles once."""
        now = self.clock()
        if self.pending is not None:
            self._flush(outlet, now)
            return
        if outlet.credit == 0 and len(self.collector.finished) >= self.cluster.episodes_per_message:
            outlet.wait_for_control(WAIT_MS)  # the learner wants no more yet
            self.credit_wait_s += self._blocked_since(now)
            return
        steps = self.collector.step(self.epsilon)
        self.env_steps += steps
        self.metrics.env_steps.inc(steps)
        self._queue_finished(outlet, now)

    def _queue_finished(self, outlet: Outlet, now: float) -> None:
        """Make the next message of finished episodes, as many as are due and the credit covers, and send it."""
        sendable = self._sendable(outlet.credit, now)
        if not sendable:
            return
        episodes = self.collector.pop_finished(sendable)
        outlet.credit -= sendable
        self._remember(episodes)
        self.seq += 1
        self.pending = encode(pack_episodes(episodes, outlet.session_id, sender=outlet.identity, seq=self.seq))
        self.pending_episodes = episodes
        self.first_finished_at = now if self.collector.finished else None
        self._flush(outlet, now)

    def _sendable(self, credit: int, now: float) -> int:
        """How many finished episodes go out now: a full message's worth, or fewer once the oldest waited
        ``send_interval_s``; never more than ``credit`` (0: none)."""
        finished = len(self.collector.finished)
        if finished == 0:
            return 0
        if self.first_finished_at is None:
            self.first_finished_at = now
        k = self.cluster.episodes_per_message
        sendable = min(finished, k, credit)
        if sendable == k or now - self.first_finished_at >= self.cluster.send_interval_s:
            return sendable
        return 0

    def _flush(self, outlet: Outlet, now: float) -> None:
        """Send the pending message, or wait briefly (not stepping) while the learner holds back."""
        if not outlet.try_send_episodes(self.pending):
            outlet.wait_for_room(WAIT_MS)
            self.send_wait_s += self._blocked_since(now)
            return
        self.metrics.messages_sent.inc()
        self.metrics.episodes.inc(len(self.pending_episodes))
        self.metrics.wire_sent_bytes.inc(sum(len(f) for f in self.pending))
        self.pending, self.pending_episodes = None, []

    def _blocked_since(self, now: float) -> float:
        waited = self.clock() - now
        self.metrics.blocked_seconds.inc(waited)
        return waited

    def _remember(self, episodes: list[dict]) -> None:
        """The rolling return and win ratio of the episodes sent lately (gauges)."""
        self.recent.extend((e["return"], e["won"]) for e in episodes)
        self.metrics.rolling_return.set(float(np.mean([r for r, _ in self.recent])))
        self.metrics.rolling_win.set(float(np.mean([w for _, w in self.recent])))

    def stats(self) -> dict:
        """Cumulative CPU counters for the learner's figures: the whole process, and inside the env."""
        env = self.collector.env if self.collector is not None else None
        return {
            "cpu_s": time.process_time() - self.cpu_started,
            "env_steps": self.env_steps,
            "env_cpu_s": float(getattr(env, "env_cpu_s", 0.0)),
            "credit_wait_s": self.credit_wait_s,
            "send_wait_s": self.send_wait_s,
        }
