"""The worker's connection to the learner, in the manner of the ZeroMQ guide's worker API.

As in the Paranoid Pirate and Majordomo workers, one object owns the connection's whole life and the
worker it serves only answers what arrives: :class:`LearnerSession` lives as long as the worker, and
each connection in it goes

1. resolve the learner's host (DNS may come up after the worker: a failure is retried like silence);
2. connect all three sockets (SUB subscribed first: the Clone pattern, so no broadcast after the
   snapshot is missed) under a fresh identity that holds no credit;
3. hello; a welcome starts the connection, a refuse ends the worker (exit 2), silence is retried
   (named as a refused CURVE handshake when the socket monitor saw one);
4. pump: read what is waiting (parameters, credit, tasks, goodbyes), count the learner alive while it
   is heard within ``liveness`` heartbeat intervals, send a heartbeat every interval, and end the
   connection when a TCP link under it dropped (what was in flight on it is lost);
5. close the sockets and wait 1 s, doubling to 32 s, before the next; after ``--give-up-s`` without a
   connection that got as far as a session, exit 3.

What a connection does not know itself (the policy, the battles, evaluation) it asks of a :class:`Role`,
and the rollout sends its episodes through the session's credit and episodes socket
(``workers/rollout.py``'s ``Outlet``).

A connection ends with one of these outcomes: ``stop`` (the worker was told to stop), ``shutdown`` (the
learner finished), ``refused``, ``silent`` (no welcome), ``lost`` (the learner fell silent, or said
goodbye for another reason) and ``dropped`` (a TCP connection under it dropped).
"""

from __future__ import annotations

import math
import os
import secrets
import socket as pysocket
import time
from collections.abc import Callable
from typing import Any, Protocol

import zmq
from coma_dist.workers.options import Refused, WorkerOptions

from coma_dist.config import ClusterConfig
from coma_dist.metrics import WorkerMetrics
from coma_dist.service.http import Health
from coma_dist.service.logs import emit
from coma_dist.service.process import StopFlag
from coma_dist.service.ratelog import RateLimitedLog
from coma_dist.wire import messages as m
from coma_dist.wire.base import Limits, Message, WireError
from coma_dist.wire.codec import decode, decode_single, encode
from coma_dist.wire.handshakes import WATCHED, HandshakeWatch, refusal_hint
from coma_dist.wire.sockets import Endpoints, WorkerSockets, connect_worker

HELLO_TIMEOUT_S = 5.0
FIRST_BACKOFF_S = 1.0
MAX_BACKOFF_S = 32.0
MAX_GRANT = 1 << 16  # a larger credit grant is ignored (a bad learner cannot make the worker hold unbounded)
MAX_CREDIT = 1 << 20

# the outcomes that end the worker and its exit status; "stop" (a signal) is 128 + the signal: a worker stopped
# before the run finished did not finish, so restart policies that restart on failure bring it back
EXIT_CODES = {"stop": None, "shutdown": 0, "refused": 2}
HAD_A_SESSION = ("lost", "dropped")  # ... and those after which the back-off and the give-up clock start over


class Backoff:
    """The wait before the next connection: 1 s doubling to 32 s; and whether to give up.

    Both start over when a connection that had a session ends (:meth:`reset`): a learner that
    was there a moment ago is likely back soon, and ``give_up_s`` counts time without one.
    """

    def __init__(self, give_up_s: float = 0.0, clock: Callable[[], float] = time.monotonic) -> None:
        self.give_up_s, self.clock = give_up_s, clock
        self.reset()

    def reset(self) -> None:
        self.wait_s, self.alone_since = FIRST_BACKOFF_S, self.clock()

    def next(self) -> float:
        """The wait to take now; the one after it is twice as long, up to :data:`MAX_BACKOFF_S`."""
        wait_s, self.wait_s = self.wait_s, min(2 * self.wait_s, MAX_BACKOFF_S)
        return wait_s

    def gave_up(self) -> bool:
        """True once ``give_up_s`` (0: never) has passed since the last session ended, or since the start."""
        return bool(self.give_up_s) and self.clock() - self.alone_since > self.give_up_s


class Liveness:
    """Heartbeats both ways: the learner is alive while heard within ``liveness`` intervals; ours go every one.

    The first heartbeat is due at once (the worker has built its battles and is alive).
    """

    def __init__(self, heartbeat_s: float, liveness: int, now: float) -> None:
        self.heartbeat_s, self.window_s = heartbeat_s, heartbeat_s * liveness
        self.last_heard, self.last_beat = now, -math.inf

    def heard(self, now: float) -> None:
        self.last_heard = now

    def lost(self, now: float) -> bool:
        return now - self.last_heard > self.window_s

    def beat_due(self, now: float) -> bool:
        return now - self.last_beat >= self.heartbeat_s

    def beat(self, now: float) -> None:
        self.last_beat = now


class Role(Protocol):
    """What a connection asks of the worker it serves (``RolloutWorker``).

    The two ``on_`` calls raise WireError for a message they cannot use: it is counted and logged as bad.
    """

    def on_params(self, msg: Message) -> None:
        """Adopt the newest parameter broadcast of this learner session."""

    def on_eval_task(self, msg: Message) -> Message:
        """Play an evaluation task; the answer to send."""

    def heartbeat(self) -> tuple[int, dict]:
        """The policy version and the CPU counters a heartbeat carries."""


class LearnerSession:
    """The worker's connections to the learner, one at a time, from the first hello to the last goodbye."""

    def __init__(
        self,
        opts: WorkerOptions,
        name: str,
        metrics: WorkerMetrics,
        health: Health,
        stop: StopFlag,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        self.opts, self.name, self.metrics, self.health, self.stop = opts, name, metrics, health, stop
        self.clock, self.sleep = clock, sleep
        self.log = RateLimitedLog(f"coma-worker {name}")
        self.keys = None
        if opts.keys_dir or opts.client_key or opts.server_key:
            from coma_dist.wire.auth import load_client_keys

            self.keys = load_client_keys(opts.keys_dir, opts.client_name or None, opts.client_key, opts.server_key)
        self.ctx = zmq.Context()
        self.cluster = opts.config.cluster if opts.config else ClusterConfig()  # socket sizes; the learner's later
        self.limits = Limits()
        self.hello_timeout_s = HELLO_TIMEOUT_S
        self.identity, self.credit = "", 0  # this connection's: a new identity starts with no credit
        self.session_id: str | None = None  # the learner session that welcomed us (we follow only its messages)
        self.heartbeat_s, self.liveness = 1.0, 5
        self.alive: Liveness | None = None
        self.sockets: WorkerSockets | None = None
        self.handshakes: HandshakeWatch | None = None  # the control socket's handshakes and dropped connections
        self.drops: HandshakeWatch | None = None  # the episodes socket's dropped connections
        self.carried: set[str] = set()  # the sockets of this connection whose handshake succeeded
        self.handshake_failure = ""  # what the last connection's CURVE handshakes failed with, if they did

    def say(self, text: str) -> None:
        if not self.opts.quiet:
            emit(f"coma-worker {self.name}", text)

    # ------------------------------------------------------------ connection after connection
    def run(self, serve: Callable[[], str]) -> int:
        """Connect, ``serve()`` the connection (its outcome), and again, until the worker ends; the exit status.

        0 when the learner finished the run, 2 when refused, 3 after ``--give-up-s`` without a learner, 128 + the
        signal when stopped by one (143 for SIGTERM, 130 for Ctrl-C).
        """
        backoff = Backoff(self.opts.give_up_s, self.clock)
        while not self.stop:
            problem = self.resolve()
            if problem is None:
                outcome = self._connection(serve)
                if outcome in EXIT_CODES:
                    return self._stopped() if outcome == "stop" else EXIT_CODES[outcome]
                if outcome in HAD_A_SESSION:
                    backoff.reset()
                problem = self.why(outcome)
            self.metrics.reconnects.inc()
            if backoff.gave_up():
                self.say(f"{problem}; giving up after {self.opts.give_up_s:.0f}s")
                return 3
            wait_s = backoff.next()
            self.say(f"{problem}; retrying in {wait_s:.0f}s")
            self._sleep(wait_s)
        return self._stopped()

    def _stopped(self) -> int:
        """The exit status of a stop: 128 + the signal that asked for it (0 when none did)."""
        signum = getattr(self.stop, "signal", None)
        return 128 + int(signum) if signum else 0

    def _connection(self, serve: Callable[[], str]) -> str:
        self.connect()
        try:
            return serve()
        except Refused as exc:
            self.say(f"refused: {exc}")
            return "refused"
        finally:
            self.disconnect()

    def resolve(self) -> str | None:
        """None when the learner's host name resolves, else why not (DNS may come up later)."""
        try:
            pysocket.getaddrinfo(self.opts.learner, self.opts.control_port)
        except OSError as exc:
            return f"cannot resolve learner host {self.opts.learner!r} ({exc.strerror or exc})"
        return None

    def why(self, outcome: str) -> str:
        """The log line's reason for a connection that ended with ``outcome`` (and is retried)."""
        url = f"{self.opts.learner}:{self.opts.control_port}"
        if outcome == "silent" and self.handshake_failure:
            return f"{refusal_hint(self.handshake_failure, self.keys.client_public if self.keys else None)} ({url})"
        if outcome == "silent":
            return f"no answer from the learner at {url} within {self.hello_timeout_s:.0f}s"
        if outcome == "dropped":
            return f"a connection to the learner at {url} dropped (what was in flight is lost): a new session"
        return f"lost the learner at {url}"

    def _sleep(self, seconds: float) -> None:
        """Wait, still answering the health probe and a stop."""
        end = self.clock() + seconds
        while not self.stop and self.clock() < end:
            self.health.tick()
            self.sleep(max(0.0, min(0.1, end - self.clock())))

    def close(self) -> None:
        self.ctx.destroy(linger=0)  # closes what a failed connection left open: term() alone would wait for it

    # ------------------------------------------------------------ one connection's sockets
    def adopt_cluster(self, cluster: ClusterConfig) -> None:
        """The socket sizes and message limit of the config the worker runs with (its own or the learner's)."""
        self.cluster, self.limits = cluster, Limits(max_message_bytes=cluster.max_message_bytes)

    def connect(self) -> None:
        o = self.opts
        identity = f"{self.name}-{secrets.token_hex(4)}".encode()
        self.identity, self.credit = identity.decode(), 0
        self.sockets = connect_worker(
            self.ctx,
            Endpoints(o.learner, o.episode_port, o.param_port, o.control_port),
            identity,
            self.cluster.send_hwm,
            self.cluster.max_message_bytes,
            self.keys,
            watch=self._watch,
        )
        self.handshake_failure = ""
        self.drops = HandshakeWatch(
            {"episodes": self.sockets.episodes}, zmq.EVENT_HANDSHAKE_SUCCEEDED | zmq.EVENT_DISCONNECTED
        )
        self.carried = set()

    def _watch(self, control: zmq.Socket) -> None:
        """Monitor the control socket's handshakes (before it connects), so a refusal can be named."""
        self.handshakes = HandshakeWatch({"control": control}, WATCHED | zmq.EVENT_DISCONNECTED)

    def disconnect(self) -> None:
        """Close the sockets, keeping what the CURVE handshakes failed with for :meth:`why`."""
        if self.handshakes is not None:
            failures = [outcome for _, outcome in self.handshakes.poll() if outcome not in ("ok", "disconnected")]
            self.handshake_failure = failures[-1] if failures else ""
            self.handshakes.close()
            self.handshakes = None
        if self.drops is not None:
            self.drops.close()
            self.drops = None
        if self.sockets is not None:
            self.sockets.close()
            self.sockets = None
        self.metrics.learner_connected.set(0)
        self.health.set_ready(False, "no session with the learner")

    # ------------------------------------------------------------ hello, welcome, goodbye
    def hello(self, spec: dict | None, envs: int, seed: int | None) -> Message | None:
        """Say hello and wait for the welcome (None: none came in time); a refuse raises :class:`Refused`.

        ``seed`` None lets the learner hand one out, distinct from every other worker's.
        """
        self.send_control(
            m.make(
                m.HELLO,
                sender=self.name,
                worker=self.name,
                pid=os.getpid(),
                host=pysocket.gethostname(),
                spec=spec,
                envs=envs,
                seed=seed,
            )
        )
        deadline = self.clock() + self.hello_timeout_s
        while self.clock() < deadline and not self.stop:
            self.health.tick()
            msg = self._recv_control(100)
            if msg is None:
                continue
            if msg.type == m.REFUSE:
                raise Refused(msg.body.reason)
            if msg.type == m.WELCOME:
                return msg
        return None

    def welcomed(self, session_id: str, heartbeat_s: float, liveness: int) -> None:
        """Follow the learner session that welcomed us, at the heartbeat interval and liveness it set."""
        self.session_id, self.heartbeat_s, self.liveness = session_id, heartbeat_s, liveness

    def established(self, version: int) -> None:
        """The welcome is adopted: the worker is connected and ready; the learner counts as just heard."""
        self._link_events()  # what closed before the welcome carried nothing of this session
        self.metrics.learner_connected.set(1)
        self.health.set_ready(True)
        self.say(f"connected to {self.opts.learner} (session {self.session_id}, version {version})")
        self.alive = Liveness(self.heartbeat_s, self.liveness, self.clock())

    def send_bye(self, reason: str) -> None:
        self.send_control(m.make(m.BYE, sender=self.name, reason=reason))

    def send_control(self, msg: Message) -> None:
        """Send without blocking; a message the full control socket will not take is not sent."""
        frames = encode(msg)
        try:
            self.sockets.control.send_multipart(frames, flags=zmq.NOBLOCK, copy=False)
        except zmq.Again:
            return
        self.metrics.wire_sent_bytes.inc(sum(len(f) for f in frames))

    # ------------------------------------------------------------ each turn of a connection
    def pump(self, role: Role) -> str | None:
        """Read everything waiting, then liveness and our heartbeat; the outcome when the connection ends here."""
        heard, outcome = self._drain(role)
        self.health.tick()
        now = self.clock()
        if heard:
            self.alive.heard(now)
        if outcome:
            return outcome
        if self.alive.lost(now):
            return "lost"
        if self.alive.beat_due(now):
            if self._link_dropped():
                return "dropped"
            version, stats = role.heartbeat()
            self.send_control(
                m.make(m.HEARTBEAT, sender=self.name, version=version, session=self.session_id, stats=stats)
            )
            self.alive.beat(now)
        return None

    def _link_dropped(self) -> bool:
        """A TCP connection to the learner (control or episodes) dropped since the last look.

        libzmq re-establishes it by itself under the same identity, but what was in flight on it (credit
        grants, an episodes message) is gone, and the learner would go on counting credit this worker does not
        hold until ``cluster.credit_timeout_s`` revokes it. So a drop ends the connection: a new identity, a new
        hello, credit 0 on both sides (the old identity's credit returns when the learner expires it).

        Neither is a drop: a TCP connection closed before its handshake (a proxy or load balancer in front of a
        learner that is not listening yet accepts one and closes it), nor one that closed before this session's
        welcome (a stopped learner still finishing its summary took a reconnect, then exited). Before, the
        workers of a restarted learner often started their session twice, and one between sessions when the
        run finished never heard the goodbye.
        """
        return self._link_events()

    def _link_events(self) -> bool:
        """Follow which sockets hold a connection through its handshake; True when one of those closed."""
        if self.drops is None:
            return False
        dropped = False
        events = self.drops.poll() + (self.handshakes.poll() if self.handshakes is not None else [])
        for name, outcome in events:
            if outcome == "ok":
                self.carried.add(name)
            elif outcome == "disconnected" and name in self.carried:
                self.carried.discard(name)
                dropped = True
        return dropped

    def _drain(self, role: Role) -> tuple[bool, str | None]:
        """Read everything waiting; (heard from the learner, outcome or None).

        Readiness is read from ``ZMQ_EVENTS`` (a socket option, no poll call or exception per step),
        and of several parameter broadcasts waiting only the newest is loaded.
        """
        heard, newest = False, None
        params, control = self.sockets.params, self.sockets.control
        while params.get(zmq.EVENTS) & zmq.POLLIN:
            frame = params.recv(copy=False)
            heard = True
            newest = self._newest(newest, frame)
        if newest is not None:
            self._hand_over(role.on_params, newest)
        while control.get(zmq.EVENTS) & zmq.POLLIN:
            msg = self._read_control()
            if msg is None:
                continue
            heard = True
            outcome = self._on_control(msg, role)
            if outcome:
                return heard, outcome
        return heard, None

    def _newest(self, newest: Message | None, frame: zmq.Frame | bytes) -> Message | None:
        """The later of ``newest`` and the broadcast in ``frame`` (checked; a bad or foreign one is not kept)."""
        self.metrics.wire_received_bytes.inc(len(frame))
        try:
            msg = decode_single(frame, self.limits)
            if msg.type != m.PARAMS:
                raise WireError("type", f"{msg.type!r} on the parameter socket")
        except WireError as err:
            self.bad(err)
            return newest
        if msg.body.session != self.session_id:
            return newest  # another learner session's broadcast (we follow the one that welcomed us)
        return msg if newest is None or msg.body.version > newest.body.version else newest

    def _on_control(self, msg: Message, role: Role) -> str | None:
        if msg.type == m.HEARTBEAT:
            return None
        if msg.type == m.CREDIT:
            self._on_credit(msg.body)
            return None
        if msg.type == m.EVAL_TASK:
            answer = self._hand_over(role.on_eval_task, msg)
            if answer is not None:
                self.send_control(answer)
            return None
        if msg.type == m.BYE:
            if msg.body.reason == "shutdown":
                self.say("learner finished; stopping")
                return "shutdown"
            return "lost"  # e.g. 'unknown worker': say hello again
        if msg.type == m.REFUSE:
            raise Refused(msg.body.reason)
        self.bad(WireError("type", f"{msg.type!r} is not sent to a worker"))
        return None

    def _on_credit(self, grant: Any) -> None:  # (a CreditBody: the records are generated in messages.py)
        """More credit (bounded), or none: the learner took back credit this worker sat on."""
        if grant.session != self.session_id:
            return
        if grant.revoke:
            self.credit = 0
        elif 0 < grant.episodes <= MAX_GRANT:
            self.credit = min(self.credit + grant.episodes, MAX_CREDIT)

    def _hand_over(self, handler: Callable[[Message], Message | None], msg: Message) -> Message | None:
        """``handler(msg)``, or None when it found the message unusable (counted and logged)."""
        try:
            return handler(msg)
        except WireError as err:
            self.bad(err)
            return None

    # ------------------------------------------------------------ reading the control socket
    def _recv_control(self, timeout_ms: int) -> Message | None:
        if not self.sockets.control.poll(timeout_ms, zmq.POLLIN):
            return None
        return self._read_control()

    def _read_control(self) -> Message | None:
        """One waiting control message, decoded (None when it is bad: counted and logged)."""
        frames = self.sockets.control.recv_multipart(copy=False)
        self.metrics.wire_received_bytes.inc(sum(len(f) for f in frames))
        try:
            return decode(frames, self.limits)
        except WireError as err:
            self.bad(err)
            return None

    def bad(self, err: WireError) -> None:
        self.metrics.bad_messages.labels(reason=err.reason).inc()
        self.log(err.reason, f"dropped a bad message ({err})")

    # ------------------------------------------------------------ the episodes socket (the rollout's Outlet)
    def try_send_episodes(self, frames: list) -> bool:
        """Send an episodes message without blocking; False when the socket holds it back (backpressure)."""
        try:
            self.sockets.episodes.send_multipart(frames, flags=zmq.NOBLOCK, copy=False)
        except zmq.Again:
            return False
        return True

    def wait_for_room(self, timeout_ms: int) -> None:
        self.sockets.episodes.poll(timeout_ms, zmq.POLLOUT)

    def wait_for_control(self, timeout_ms: int) -> None:
        self.sockets.control.poll(timeout_ms, zmq.POLLIN)
