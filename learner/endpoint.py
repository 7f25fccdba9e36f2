"""The learner's sockets: bind (CURVE when configured), serve the control and episode sockets, publish.

The socket half of ``coma-learner``; the training half is the run driver
(``learner/service.py``). One thread: :meth:`LearnerEndpoint.pump` waits up to a
timeout for traffic, decodes what came (nothing is trusted before ``wire/codec.py``
has checked it), hands control messages to the control plane and accepted episodes to
the intake, and stops reading the episode socket while the intake is full, so
ZeroMQ's high-water marks push back on the workers. While an update runs, libzmq keeps
receiving in its own I/O thread, up to those marks.
"""

from __future__ import annotations

import json
import os
import queue
from collections.abc import Callable
from pathlib import Path

import numpy as np
import zmq
from coma_dist.learner.control import ControlPlane
from coma_dist.learner.intake import EpisodeIntake

from coma_dist.algo.errors import NonFiniteError
from coma_dist.metrics import LearnerMetrics, start_metrics_server, stop_metrics_server
from coma_dist.service.http import Health
from coma_dist.service.ratelog import RateLimitedLog
from coma_dist.wire import messages as m
from coma_dist.wire.base import Limits, Message, WireError
from coma_dist.wire.codec import decode, encode, encode_single
from coma_dist.wire.episodes import unpack_episodes
from coma_dist.wire.handshakes import LEARNER_HINTS, HandshakeWatch
from coma_dist.wire.sockets import Endpoints, LearnerSockets, bind_learner

MAX_EPISODES_PER_MESSAGE = 256
DRAIN_PER_PUMP = 64


class LearnerEndpoint:
    def __init__(
        self,
        cluster,
        session: str,
        metrics: LearnerMetrics,
        health: Health,
        log: RateLimitedLog,
        endpoints_file: str | None = None,
    ) -> None:
        self.c, self.session, self.metrics, self.health, self.log = cluster, session, metrics, health, log
        self.endpoints_file = endpoints_file
        self.limits = Limits(max_message_bytes=cluster.max_message_bytes)
        self.denied_keys: queue.SimpleQueue[bytes] = queue.SimpleQueue()  # filled by the ZAP thread
        self.handshakes: HandshakeWatch | None = None
        self.sockets: LearnerSockets | None = None
        self.ctx: zmq.Context | None = None
        self.auth = None
        self.metrics_port = 0
        self.control: ControlPlane | None = None  # set by ``route``
        self.intake: EpisodeIntake | None = None
        self.spec: dict = {}
        self.version: Callable[[], int] = lambda: 0

    def route(self, control: ControlPlane, intake: EpisodeIntake, spec: dict, version: Callable[[], int]) -> None:
        """Where decoded traffic goes: control messages to the plane, episodes (checked against ``spec``) to the
        intake, tagged with the learner's ``version()`` when they arrive."""
        self.control, self.intake, self.spec, self.version = control, intake, spec, version

    # ------------------------------------------------------------ lifetime
    def bind(self) -> Endpoints:
        c = self.c
        self.ctx = zmq.Context()
        keys = None
        if c.curve:
            from coma_dist.wire.auth import load_server_keys, start_authenticator

            keys = load_server_keys(c.keys_dir, c.server_key_file, c.allowed_keys)
            self.auth = start_authenticator(self.ctx, keys, on_denied=self.denied_keys.put)
        self.sockets = bind_learner(
            self.ctx, Endpoints(c.host, c.episode_port, c.param_port, c.control_port), c.max_message_bytes, keys
        )
        if keys is not None:
            self.handshakes = HandshakeWatch({"control": self.sockets.control})  # every worker dials it first
        ends = self.sockets.endpoints
        if c.metrics_port or self.endpoints_file:
            self.metrics_port = start_metrics_server(c.metrics_port, self.metrics.registry, c.metrics_host, self.health)
        if self.endpoints_file:
            Path(self.endpoints_file).write_text(
                json.dumps(
                    {
                        "host": ends.host,
                        "episode_port": ends.episode_port,
                        "param_port": ends.param_port,
                        "control_port": ends.control_port,
                        "metrics_port": self.metrics_port,
                        "pid": os.getpid(),
                        "session": self.session,
                    }
                )
            )
        return ends

    def close(self) -> None:
        if self.metrics_port:
            stop_metrics_server(self.metrics_port)
            self.metrics_port = 0
        if self.handshakes is not None:
            self.handshakes.close()
            self.handshakes = None
        if self.sockets is not None:
            self.sockets.close()
            self.sockets = None
        if self.auth is not None:
            self.auth.stop()
            self.auth = None
        if self.ctx is not None:
            self.ctx.destroy(linger=0)  # closes any socket still open (a failed bind): term() alone would wait
            self.ctx = None

    # ------------------------------------------------------------ sending
    def send_control(self, identity: bytes, msg: Message) -> bool:
        frames = encode(msg)
        try:
            self.sockets.control.send_multipart([identity, *frames], flags=zmq.NOBLOCK, copy=False)
        except zmq.ZMQError:  # EHOSTUNREACH (gone) or EAGAIN (its queue is full): it will time out
            return False
        self.metrics.wire_sent_bytes.labels(socket="control").inc(sum(len(f) for f in frames))
        return True

    def publish(self, params: np.ndarray, version: int, epsilon: float) -> None:
        """The policy to every worker (one frame: the subscribers keep only the newest)."""
        msg = m.make(
            m.PARAMS,
            sender="learner",
            seq=version,
            arrays={"params": params},
            session=self.session,
            version=version,
            epsilon=epsilon,
        )
        frame = encode_single(msg)
        try:
            self.sockets.params.send(frame, flags=zmq.NOBLOCK, copy=False)
        except zmq.Again:
            return
        self.metrics.param_broadcasts.inc()
        self.metrics.wire_sent_bytes.labels(socket="params").inc(len(frame))
        self.metrics.policy_version.set(version)

    # ------------------------------------------------------------ receiving
    def pump(self, timeout_ms: int, episodes: bool = True) -> None:
        """Wait up to ``timeout_ms`` for traffic, then drain what is there (episodes only while the intake has
        room, and not at all with ``episodes=False``: the final test serves only the control socket)."""
        socks = self.sockets
        self.health.tick()
        self._count_auth_failures()
        poller = zmq.Poller()
        poller.register(socks.control, zmq.POLLIN)
        if episodes and not self.intake.full:
            poller.register(socks.episodes, zmq.POLLIN)
        ready = dict(poller.poll(timeout_ms))
        if socks.control in ready:
            self._drain(socks.control, self.on_control)
        if socks.episodes in ready:
            self._drain(socks.episodes, self.on_episodes, until_full=True)
        self.metrics.intake_depth.set(len(self.intake))

    def _drain(self, socket: zmq.Socket, handler: Callable[[list], None], until_full: bool = False) -> None:
        for _ in range(DRAIN_PER_PUMP):
            if until_full and self.intake.full:
                break
            try:
                frames = socket.recv_multipart(flags=zmq.NOBLOCK, copy=False)
            except zmq.Again:
                break
            self._guarded("control" if socket is self.sockets.control else "episodes", handler, frames)

    def _guarded(self, socket: str, handler: Callable[[list], None], frames: list) -> None:
        """A message that trips a bug of ours is counted and logged; the daemon stays up."""
        try:
            handler(frames)
        except NonFiniteError:
            raise
        except Exception as exc:  # noqa: BLE001 - one bad message must never end training
            self.bad(socket, WireError("internal", f"{type(exc).__name__}: {exc}"))

    def bad(self, socket: str, err: WireError) -> None:
        self.metrics.bad_messages.labels(socket=socket, reason=err.reason).inc()
        self.log(f"{socket}:{err.reason}", f"dropped a bad {socket} message ({err})")

    def on_episodes(self, frames: list) -> None:
        self.metrics.wire_received_bytes.labels(socket="episodes").inc(sum(len(f) for f in frames))
        try:
            msg = decode(frames, self.limits)
            if msg.type != m.EPISODES:
                raise WireError("type", f"{msg.type!r} on the episode socket")
            declared = len(msg.arrays["lengths"])
            if msg.body.session != self.session:
                self.metrics.episodes_dropped.labels(reason="session").inc(declared)
                return
            if not self.control.accept_episodes(msg.sender, declared):  # unknown sender, or beyond its credit
                self.metrics.episodes_dropped.labels(reason="no_credit").inc(declared)
                self.log("no_credit", f"dropped {declared} episodes from {msg.sender[:40]!r} beyond its credit")
                return
            # the credit is spent by the worker whether or not the contents pass
            episodes = unpack_episodes(msg, self.spec, self.version(), MAX_EPISODES_PER_MESSAGE)
        except WireError as err:
            self.bad("episodes", err)
            return
        self.intake.add(episodes)
        self.metrics.episodes_received.inc(len(episodes))
        self.metrics.env_steps_received.inc(sum(e["length"] for e in episodes))

    def on_control(self, frames: list) -> None:
        if len(frames) < 2:
            self.bad("control", WireError("frames", "no routing id"))
            return
        identity = bytes(frames[0].buffer)
        self.metrics.wire_received_bytes.labels(socket="control").inc(sum(len(f) for f in frames))
        try:
            msg = decode(frames[1:], self.limits)
        except WireError as err:
            self.bad("control", err)
            if err.reason == "version":
                self.control.refuse(
                    identity, "protocol", f"protocol mismatch ({err}); upgrade the worker or the learner"
                )
            return
        self.control.on_message(identity, msg)

    def _count_auth_failures(self) -> None:
        """Refused handshakes: keys the allow-list denied (named, rate-limited) and failures the monitors saw."""
        while not self.denied_keys.empty():
            key = self.denied_keys.get_nowait().decode(errors="replace")
            self.metrics.auth_failures.labels(reason="unknown_key").inc()
            self.log(
                f"auth:{key}",
                f"refused a worker: its public key {key} is not in the allow-list "
                f"({self.c.allowed_keys or self.c.keys_dir})",
            )
        for socket, outcome in self.handshakes.poll() if self.handshakes is not None else []:
            if outcome in ("ok", "unknown_key"):  # unknown_key: counted above, with the key
                continue
            self.metrics.auth_failures.labels(reason=outcome).inc()
            self.log(f"auth:{outcome}", f"a CURVE handshake failed on the {socket} socket: {LEARNER_HINTS[outcome]}")
