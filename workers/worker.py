"""``coma-worker``: B battles as one batched simulator and an inference copy of the shared actor.

Messages this role sends: ``hello`` (on every (re)connection), ``heartbeat`` (every
interval), ``episodes`` (PUSH, as soon as ``episodes_per_message`` have finished or the
oldest waited ``send_interval_s``), ``eval_result`` (answer to an ``eval_task``),
``bye`` (when it stops).

Life cycle (Paranoid Pirate, with the Clone pattern for parameters):

1. connect all three sockets (SUB subscribed first), send hello, wait for welcome
   (its parameters are the snapshot) or refuse (exit 2 with the learner's reason);
2. loop: adopt newer parameters from the broadcast (never an older version of this
   session), answer tasks, heartbeat, then either retry a send that the sockets held
   back, or wait while it has no send credit and a message's worth of finished
   episodes (the learner's backpressure: memory stays bounded), or step the battles
   once with the same ``StreamingCollector`` the inline trainer uses; episodes go out
   only against credit the learner granted;
3. when the learner has been silent for ``liveness`` intervals, close the sockets and
   reconnect with exponential back-off (1 s doubling to 32 s). A learner that comes
   back as a new session (restarted) replaces the parameters, and the episodes in
   progress, made by the old session's policy, are discarded.
"""

from __future__ import annotations

import os
import secrets
import socket as pysocket
import time
from collections import deque
from dataclasses import dataclass

import numpy as np
import torch
import zmq

from coma_dist.config import ClusterConfig, Config, ConfigError, build_dataclass
from coma_dist.envs.factory import make_env
from coma_dist.loader import check_config
from coma_dist.metrics import WorkerMetrics, start_metrics_server, stop_metrics_server
from coma_dist.nn.actor import RNNActor, load_flat_parameters
from coma_dist.nn.inputs import actor_input_dim
from coma_dist.service.http import Health
from coma_dist.service.process import StopFlag
from coma_dist.service.ratelog import RateLimitedLog
from coma_dist.train.rollout import RolloutCollector
from coma_dist.train.streaming import StreamingCollector
from coma_dist.wire import messages as m
from coma_dist.wire.base import PROTOCOL_VERSION, Limits, Message, WireError
from coma_dist.wire.codec import decode, decode_single, encode
from coma_dist.wire.episodes import make_spec, pack_episodes, spec_mismatch
from coma_dist.wire.handshakes import WATCHED, HandshakeWatch, refusal_hint
from coma_dist.wire.sockets import Endpoints, WorkerSockets, connect_worker

HELLO_TIMEOUT_S = 5.0
MAX_BACKOFF_S = 32.0


@dataclass
class WorkerOptions:
    learner: str = "127.0.0.1"
    episode_port: int = 5555
    param_port: int = 5556
    control_port: int = 5557
    envs: int = 0  # 0: the config's cluster.worker_envs, else env.n_envs
    seed: int | None = None  # None: the learner derives a distinct one at welcome (learner/control.py)
    name: str = ""
    device: str = "cpu"
    metrics_port: int = 0
    metrics_host: str = "127.0.0.1"
    keys_dir: str = ""
    client_name: str = ""  # which pair in keys_dir/clients (needed when there are several)
    client_key: str = ""  # the client secret certificate itself (a secret's file)
    server_key: str = ""  # the server public certificate itself
    config: Config | None = None  # --config: the worker's own config (its env spec is checked at hello)
    give_up_s: float = 0.0  # stop (exit 3) after this long without a learner; 0: keep trying
    quiet: bool = False


class Refused(Exception):
    """The learner refused this worker, or the worker cannot use what the learner sent."""


class RolloutWorker:
    def __init__(self, opts: WorkerOptions, stop: StopFlag | None = None) -> None:
        self.opts = opts
        self.stop = stop if stop is not None else StopFlag()
        self.name = opts.name or f"{pysocket.gethostname()}-{os.getpid()}"
        self.metrics = WorkerMetrics()
        self.metrics.set_build_info(PROTOCOL_VERSION)
        self.log = RateLimitedLog(f"coma-worker {self.name}")
        self.cfg: Config | None = opts.config
        self.session: str | None = None
        self.version = -1
        self.epsilon = 0.0
        self.collector: StreamingCollector | None = None
        self.seed: int | None = None  # the seed the collector's battles and sampling were built with
        self.index = -1  # this connection's worker index, handed out by the learner
        self.pending: list | None = None  # encoded frames held back by the socket
        self.pending_list: list[dict] = []  # ... and the episodes in them
        self.first_finished_at: float | None = None
        self.sockets: WorkerSockets | None = None
        self.ctx = zmq.Context()
        self.keys = None
        self.limits = Limits()
        self.heartbeat_s, self.liveness = 1.0, 5
        self.seq = 0
        self.env_steps = 0
        self.cpu_started = time.process_time()
        self.credit_wait_s = self.send_wait_s = 0.0  # seconds not stepping: no credit / the socket held back
        self.recent: deque[tuple[float, bool]] = deque(maxlen=200)
        self.handshakes: HandshakeWatch | None = None
        self.drops: HandshakeWatch | None = None  # the episodes socket's dropped connections
        self.handshake_failure = ""  # what the last connection's CURVE handshakes failed with, if they did
        if opts.keys_dir or opts.client_key or opts.server_key:
            from coma_dist.wire.auth import load_client_keys

            self.keys = load_client_keys(opts.keys_dir, opts.client_name or None, opts.client_key, opts.server_key)
        self.health = Health((opts.config.cluster if opts.config else ClusterConfig()).health_timeout_s)
        self.health.set_ready(False, "no session with the learner yet")
        self.metrics_port = (start_metrics_server(opts.metrics_port, self.metrics.registry, opts.metrics_host,
                                                  self.health) if opts.metrics_port else 0)

    # ------------------------------------------------------------ the outer loop
    def run(self) -> int:
        """0 after a clean stop or the learner's shutdown, 2 when refused."""
        backoff, alone_since = 1.0, time.monotonic()
        try:
            while not self.stop:
                problem = self._resolve()
                if problem is None:
                    self._connect()
                    try:
                        outcome = self._session()
                    except Refused as exc:
                        self._say(f"refused: {exc}")
                        return 2
                    finally:
                        self._disconnect()
                    if outcome in ("shutdown", "stop"):
                        return 0
                    if outcome in ("lost", "dropped"):
                        backoff, alone_since = 1.0, time.monotonic()
                    problem = self._why(outcome)
                self.metrics.reconnects.inc()
                if self.opts.give_up_s and time.monotonic() - alone_since > self.opts.give_up_s:
                    self._say(f"{problem}; giving up after {self.opts.give_up_s:.0f}s")
                    return 3
                self._say(f"{problem}; retrying in {backoff:.0f}s")
                self._sleep(backoff)
                backoff = min(2 * backoff, MAX_BACKOFF_S)
            return 0
        finally:
            if self.metrics_port:
                stop_metrics_server(self.metrics_port)
            self.ctx.term()

    def _resolve(self) -> str | None:
        """None when the learner's host name resolves, else why not (DNS may come up later)."""
        try:
            pysocket.getaddrinfo(self.opts.learner, self.opts.control_port)
        except OSError as exc:
            return f"cannot resolve learner host {self.opts.learner!r} ({exc.strerror or exc})"
        return None

    def _why(self, outcome: str) -> str:
        url = f"{self.opts.learner}:{self.opts.control_port}"
        if outcome == "silent" and self.handshake_failure:
            return f"{refusal_hint(self.handshake_failure, self.keys.client_public if self.keys else None)} ({url})"
        if outcome == "silent":
            return f"no answer from the learner at {url} within {HELLO_TIMEOUT_S:.0f}s"
        if outcome == "dropped":
            return f"a connection to the learner at {url} dropped (what was in flight is lost): a new session"
        return f"lost the learner at {url}"

    def _connect(self) -> None:
        o = self.opts
        identity = f"{self.name}-{secrets.token_hex(4)}".encode()
        self.identity, self.credit = identity.decode(), 0  # a new identity starts with no credit
        if self.pending is not None:  # made for the old identity and credit: back to the queue, re-sent on credit
            self.collector.finished.extendleft(reversed(self.pending_list))
            self.pending, self.pending_list = None, []
        cluster = self.cfg.cluster if self.cfg else ClusterConfig()
        max_bytes, hwm = cluster.max_message_bytes, cluster.send_hwm
        self.sockets = connect_worker(self.ctx, Endpoints(o.learner, o.episode_port, o.param_port, o.control_port),
                                      identity, hwm, max_bytes, self.keys, watch=self._watch)
        self.handshake_failure = ""
        self.drops = HandshakeWatch({"episodes": self.sockets.episodes}, zmq.EVENT_DISCONNECTED)

    def _watch(self, control: zmq.Socket) -> None:
        """Monitor the control socket's handshakes (before it connects), so a refusal can be named."""
        self.handshakes = HandshakeWatch({"control": control}, WATCHED | zmq.EVENT_DISCONNECTED)

    def _disconnect(self) -> None:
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

    def _sleep(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while not self.stop and time.monotonic() < end:
            self.health.tick()
            time.sleep(max(0.0, min(0.1, end - time.monotonic())))

    # ------------------------------------------------------------ one connection
    def _send_control(self, msg: Message) -> None:
        frames = encode(msg)
        try:
            self.sockets.control.send_multipart(frames, flags=zmq.NOBLOCK, copy=False)
        except zmq.Again:
            return
        self.metrics.wire_sent_bytes.inc(sum(len(f) for f in frames))

    def _hello(self) -> Message | None:
        spec = make_spec(self.cfg.env.name, self.cfg.env.map, self._probe_info()) if self.opts.config else None
        self._send_control(m.make(m.HELLO, sender=self.name, worker=self.name, pid=os.getpid(),
                                  host=pysocket.gethostname(), spec=spec, envs=self._envs(), seed=self.opts.seed))
        # (seed None: the learner hands one out, distinct from every other worker's)
        deadline = time.monotonic() + HELLO_TIMEOUT_S
        while time.monotonic() < deadline and not self.stop:
            self.health.tick()
            msg = self._recv_control(100)
            if msg is None:
                continue
            if msg.type == m.REFUSE:
                raise Refused(msg.body["reason"])
            if msg.type == m.WELCOME:
                return msg
        return None

    def _session(self) -> str:
        welcome = self._hello()
        if welcome is None:
            return "stop" if self.stop else "silent"
        self._on_welcome(welcome)
        self.metrics.learner_connected.set(1)
        self.health.set_ready(True)
        self._say(f"connected to {self.opts.learner} (session {self.session}, version {self.version})")
        last_heard, last_beat = time.monotonic(), -float("inf")  # a first heartbeat at once: built, and alive
        k = self.cfg.cluster.episodes_per_message
        while True:
            if self.stop:
                self._send_control(m.make(m.BYE, sender=self.name, reason="worker stopping"))
                return "stop"
            heard, outcome = self._drain()
            self.health.tick()
            now = time.monotonic()
            if heard:
                last_heard = now
            if outcome:
                return outcome
            if now - last_heard > self.heartbeat_s * self.liveness:
                return "lost"
            if now - last_beat >= self.heartbeat_s:
                if self._link_dropped():
                    return "dropped"
                self._send_control(m.make(m.HEARTBEAT, sender=self.name, version=self.version,
                                          session=self.session, stats=self._stats()))
                last_beat = now
            if self.pending is not None:
                self._flush(now)
                continue
            if self.credit == 0 and len(self.collector.finished) >= k:  # the learner wants no more yet
                self.sockets.control.poll(10, zmq.POLLIN)
                waited = time.monotonic() - now
                self.metrics.blocked_seconds.inc(waited)
                self.credit_wait_s += waited
                continue
            steps = self.collector.step(self.epsilon)
            self.env_steps += steps
            self.metrics.env_steps.inc(steps)
            self._queue_finished(now, k)

    def _link_dropped(self) -> bool:
        """A TCP connection to the learner (control or episodes) dropped since the last look.

        libzmq re-establishes it by itself under the same identity, but what was in flight on it (credit
        grants, an episodes message) is gone, and the learner would go on counting credit this worker does not
        hold until ``cluster.credit_timeout_s`` revokes it. So a drop ends the connection: a new identity, a new
        hello, credit 0 on both sides (the old identity's credit returns when the learner expires it).
        """
        events = self.drops.poll() + (self.handshakes.poll() if self.handshakes is not None else [])
        return any(outcome == "disconnected" for _, outcome in events)

    def _stats(self) -> dict:
        """Cumulative CPU counters for the learner's figures: the whole process, and inside the env."""
        env = self.collector.env if self.collector is not None else None
        return {"cpu_s": time.process_time() - self.cpu_started, "env_steps": self.env_steps,
                "env_cpu_s": float(getattr(env, "env_cpu_s", 0.0)), "credit_wait_s": self.credit_wait_s,
                "send_wait_s": self.send_wait_s}

    def _on_welcome(self, msg: Message) -> None:
        b = msg.body
        if self.cfg is None:
            self.cfg = config_from_wire(b["config"])
        self.index = b["worker_index"]
        if self.collector is None or b["seed"] != self.seed:
            self._build(b["seed"])
            self._say(f"worker index {self.index}: battles and sampling seeded with {self.seed}"
                      + (" (--seed)" if self.opts.seed is not None else " (from the learner)"))
        diff = spec_mismatch(make_spec(self.cfg.env.name, self.cfg.env.map, self.collector.info), b["spec"])
        if diff:
            self._send_control(m.make(m.BYE, sender=self.name, reason="env spec differs: " + "; ".join(diff)))
            raise Refused("this worker's env spec differs from the learner's: " + "; ".join(diff))
        if b["session"] != self.session:
            if self.session is not None:  # a restarted learner: what the old policy made is not wanted
                self.collector.discard_in_progress()
                self.collector.pop_finished()
                self.pending, self.first_finished_at = None, None
            self.session, self.version = b["session"], -1
        self.heartbeat_s, self.liveness = b["heartbeat_s"], b["liveness"]
        try:
            self._adopt(b["version"], b["epsilon"], msg.arrays["params"], force=True)
        except ValueError as exc:
            raise Refused(f"the learner's parameters do not fit this worker's actor: {exc}") from None

    def _adopt(self, version: int, epsilon: float, params: np.ndarray, force: bool = False) -> None:
        if version <= self.version and not force:
            return  # never go back to an older policy
        load_flat_parameters(self.actor, torch.from_numpy(np.array(params)))
        self.version, self.epsilon = version, float(epsilon)
        self.collector.policy_version = version
        self.metrics.policy_version.set(version)
        self.metrics.param_updates.inc()

    # ------------------------------------------------------------ incoming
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
            self._bad(err)
            return None

    def _bad(self, err: WireError) -> None:
        self.metrics.bad_messages.labels(reason=err.reason).inc()
        self.log(err.reason, f"dropped a bad message ({err})")

    def _drain(self) -> tuple[bool, str | None]:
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
            self._adopt_params(newest)
        while control.get(zmq.EVENTS) & zmq.POLLIN:
            msg = self._read_control()
            if msg is None:
                continue
            heard = True
            outcome = self._on_control(msg)
            if outcome:
                return heard, outcome
        return heard, None

    def _newest(self, newest: Message | None, frame) -> Message | None:
        """The later of ``newest`` and the broadcast in ``frame`` (checked; a bad or foreign one is not kept)."""
        self.metrics.wire_received_bytes.inc(len(frame))
        try:
            msg = decode_single(frame, self.limits)
            if msg.type != m.PARAMS:
                raise WireError("type", f"{msg.type!r} on the parameter socket")
        except WireError as err:
            self._bad(err)
            return newest
        if msg.body["session"] != self.session:
            return newest  # another learner session's broadcast (we follow the one that welcomed us)
        return msg if newest is None or msg.body["version"] > newest.body["version"] else newest

    def _adopt_params(self, msg: Message) -> None:
        try:
            self._adopt(msg.body["version"], msg.body["epsilon"], msg.arrays["params"])
        except ValueError as err:  # a vector of the wrong length
            self._bad(WireError("shape", str(err)))

    def _on_control(self, msg: Message) -> str | None:
        if msg.type == m.HEARTBEAT:
            return None
        if msg.type == m.CREDIT:
            if msg.body["session"] != self.session:
                return None
            if msg.body["revoke"]:  # the learner took back credit this worker sat on
                self.credit = 0
            elif 0 < msg.body["episodes"] <= 1 << 16:
                self.credit = min(self.credit + msg.body["episodes"], 1 << 20)
            return None
        if msg.type == m.EVAL_TASK:
            self._evaluate(msg)
            return None
        if msg.type == m.BYE:
            if msg.body["reason"] == "shutdown":
                self._say("learner finished; stopping")
                return "shutdown"
            return "lost"  # e.g. 'unknown worker': say hello again
        if msg.type == m.REFUSE:
            raise Refused(msg.body["reason"])
        self._bad(WireError("type", f"{msg.type!r} is not sent to a worker"))
        return None

    # ------------------------------------------------------------ outgoing
    def _queue_finished(self, now: float, k: int) -> None:
        finished = len(self.collector.finished)
        if finished == 0:
            return
        if self.first_finished_at is None:
            self.first_finished_at = now
        sendable = min(finished, k, self.credit)
        if sendable and (sendable == k or now - self.first_finished_at >= self.cfg.cluster.send_interval_s):
            episodes = self.collector.pop_finished(sendable)
            self.credit -= sendable
            self.recent.extend((e["return"], e["won"]) for e in episodes)
            self.metrics.rolling_return.set(float(np.mean([r for r, _ in self.recent])))
            self.metrics.rolling_win.set(float(np.mean([w for _, w in self.recent])))
            self.seq += 1
            self.pending = encode(pack_episodes(episodes, self.session, sender=self.identity, seq=self.seq))
            self.pending_list = episodes
            self.first_finished_at = now if self.collector.finished else None
            self._flush(now)

    def _flush(self, now: float) -> None:
        """Send the pending message, or wait briefly (not stepping) while the learner holds back."""
        try:
            self.sockets.episodes.send_multipart(self.pending, flags=zmq.NOBLOCK, copy=False)
        except zmq.Again:  # the learner holds back: wait a little for room, without stepping
            self.sockets.episodes.poll(10, zmq.POLLOUT)
            waited = time.monotonic() - now
            self.metrics.blocked_seconds.inc(waited)
            self.send_wait_s += waited
            return
        self.metrics.messages_sent.inc()
        self.metrics.episodes.inc(len(self.pending_list))
        self.metrics.wire_sent_bytes.inc(sum(len(f) for f in self.pending))
        self.pending, self.pending_list = None, []

    # ------------------------------------------------------------ building
    def _envs(self) -> int:
        if self.opts.envs:
            return self.opts.envs
        if self.cfg is not None:
            return self.cfg.cluster.worker_envs or self.cfg.env.n_envs
        return 0

    def _probe_info(self) -> dict:
        return make_env(self.cfg.env, seed=0, n_envs=1).get_env_info()

    def _build(self, seed: int) -> None:
        """Battles and sampling seeded with ``seed``; finished episodes of an earlier build are kept."""
        cfg = self.cfg
        self.limits = Limits(max_message_bytes=cfg.cluster.max_message_bytes)
        self.device = torch.device(self.opts.device)
        env = make_env(cfg.env, seed=seed, n_envs=self._envs())
        info = env.get_env_info()
        if self.collector is None:
            self.actor = RNNActor(actor_input_dim(info, cfg.actor), cfg.actor.hidden_dim, info["n_actions"])
            self.actor.to(self.device).eval().requires_grad_(False)
            self.eval_actor = RNNActor(actor_input_dim(info, cfg.actor), cfg.actor.hidden_dim, info["n_actions"])
            self.eval_actor.to(self.device).eval().requires_grad_(False)
        finished = self.collector.finished if self.collector is not None else None
        generator = torch.Generator().manual_seed(seed)
        self.collector = StreamingCollector(env, self.actor, cfg.actor, info, self.device, generator,
                                            batch_episodes=1)
        if finished:
            self.collector.finished.extend(finished)
        self.collector.policy_version = max(self.version, 0)
        if self.seed is None:  # CPU counted from the first battles on: imports and start-up are not per step
            self.cpu_started = time.process_time()
        self.seed = seed

    def _evaluate(self, msg: Message) -> None:
        """Play the task's battles with its parameters (epsilon 0) and answer with per-battle results."""
        b = msg.body
        if b["session"] != self.session or not 0 < b["episodes"] <= 1024:
            self._bad(WireError("fields", f"evaluation task {b['task'][:40]!r} not for this session or size"))
            return
        try:
            load_flat_parameters(self.eval_actor, torch.from_numpy(np.array(msg.arrays["params"])))
        except ValueError as err:
            self._bad(WireError("shape", str(err)))
            return
        env = make_env(self.cfg.env, seed=b["seed"], n_envs=b["episodes"])
        collector = RolloutCollector(env, self.eval_actor, self.cfg.actor, env.get_env_info(), self.device,
                                     torch.Generator().manual_seed(b["seed"]))
        _, stats = collector.collect(epsilon=0.0, record=False, greedy=b["greedy"])
        self.metrics.eval_tasks.inc()
        self.metrics.eval_env_steps.inc(int(stats.lengths.sum()))
        self._send_control(m.make(m.EVAL_RESULT, sender=self.name, task=b["task"], arrays={
            "returns": stats.returns.astype(np.float32), "won": stats.won.astype(bool),
            "lengths": stats.lengths.astype(np.int32)}))

    def _say(self, text: str) -> None:
        if not self.opts.quiet:
            print(f"coma-worker {self.name}: {text}", flush=True)


def config_from_wire(data: object) -> Config:
    """The learner's config, checked like a file (a learner running other code gets a clear refusal)."""
    if not isinstance(data, dict):
        raise Refused("the learner sent a config that is not a mapping")
    try:
        return check_config(build_dataclass(Config, data))
    except (ConfigError, TypeError, ValueError) as exc:
        raise Refused(f"the learner's config does not load here: {exc}") from None
