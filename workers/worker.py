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

This module is the composition only: the connection (1, the heartbeats and 3) is
``session.py``'s ``LearnerSession``, the battles and the outbox of episodes (2) ``rollout.py``'s
``Rollout``, the tasks ``evaluation.py``'s ``Evaluation``. What it keeps is what belongs to
none of them alone: the config (the worker's own, or the learner's), the welcome, whose
steps touch all three, and the loop that turns the session and the battles in step.
"""

from __future__ import annotations

import os
import socket as pysocket

import numpy as np
import torch
from coma_dist.workers.evaluation import Evaluation
from coma_dist.workers.options import Refused, WorkerOptions
from coma_dist.workers.rollout import Rollout
from coma_dist.workers.session import HELLO_TIMEOUT_S, MAX_BACKOFF_S, LearnerSession

from coma_dist.config import ClusterConfig, Config, ConfigError, build_dataclass
from coma_dist.envs.factory import make_env
from coma_dist.loader import check_config
from coma_dist.metrics import WorkerMetrics, start_metrics_server, stop_metrics_server
from coma_dist.service.http import Health
from coma_dist.service.process import StopFlag
from coma_dist.wire.base import PROTOCOL_VERSION, Message, WireError
from coma_dist.wire.episodes import make_spec, spec_mismatch

__all__ = ["HELLO_TIMEOUT_S", "MAX_BACKOFF_S", "Refused", "RolloutWorker", "WorkerOptions", "config_from_wire"]


class RolloutWorker:
    """The ``coma-worker`` daemon: a session with the learner, serving its rollout and its evaluation tasks."""

    def __init__(self, opts: WorkerOptions, stop: StopFlag | None = None) -> None:
        self.opts = opts
        self.stop = stop if stop is not None else StopFlag()
        self.name = opts.name or f"{pysocket.gethostname()}-{os.getpid()}"
        self.metrics = WorkerMetrics()
        self.metrics.set_build_info(PROTOCOL_VERSION)
        self.cfg: Config | None = opts.config
        self.index = -1  # this connection's worker index, handed out by the learner
        self.health = Health((opts.config.cluster if opts.config else ClusterConfig()).health_timeout_s)
        self.health.set_ready(False, "no session with the learner yet")
        self.session = LearnerSession(opts, self.name, self.metrics, self.health, self.stop)  # (loads the keys)
        self.rollout = Rollout(self.metrics)
        self.evaluation: Evaluation | None = None  # built with the first battles
        self.metrics_port = (
            start_metrics_server(opts.metrics_port, self.metrics.registry, opts.metrics_host, self.health)
            if opts.metrics_port
            else 0
        )

    def run(self) -> int:
        """0 after the learner's shutdown (the run finished), 2 when refused, 3 after ``--give-up-s`` alone,
        128 + the signal after a stop by one (143: SIGTERM)."""
        try:
            return self.session.run(self._serve)
        finally:
            if self.metrics_port:
                stop_metrics_server(self.metrics_port)
            self.session.close()

    def _serve(self) -> str:
        """One connection: hello, the welcome adopted, then turns until it ends; the outcome says how."""
        self.rollout.requeue_pending()
        welcome = self.session.hello(self._hello_spec(), self._envs(), self.opts.seed)
        if welcome is None:
            return "stop" if self.stop else "silent"
        self._on_welcome(welcome)
        self.session.established(self.rollout.version)
        while not self.stop:
            outcome = self.session.pump(self)
            if outcome:
                return outcome
            self.rollout.advance(self.session)
        self.session.send_bye("worker stopping")
        return "stop"

    # ------------------------------------------------------------ the welcome, step by step
    def _on_welcome(self, welcome: Message) -> None:
        """Adopt a welcome: the config, the battles (re)built if the seed is new, the spec checked, the learner
        session followed, its parameters (the snapshot) loaded. Anything unusable raises :class:`Refused`."""
        body = welcome.body
        self._adopt_config(body.config)
        self.index = body.worker_index
        self._build_battles_if_needed(body.seed)
        self._check_spec(body.spec)
        self._start_or_continue_session(body.session, body.heartbeat_s, body.liveness)
        self._adopt_snapshot(body.version, body.epsilon, welcome.arrays["params"])

    def _adopt_config(self, wire_config: dict) -> None:
        """The worker's own config (``--config``) if it has one, else the learner's, taken at the first welcome."""
        if self.cfg is None:
            self.cfg = config_from_wire(wire_config)
        self.session.adopt_cluster(self.cfg.cluster)

    def _build_battles_if_needed(self, seed: int) -> None:
        """Battles and sampling seeded with the welcome's seed, built the first time and when the seed changes."""
        if self.rollout.collector is not None and seed == self.rollout.seed:
            return
        device = torch.device(self.opts.device)
        self.rollout.build(self.cfg, seed, self._envs(), device)
        if self.evaluation is None:
            self.evaluation = Evaluation(self.cfg, self.rollout.collector.info, device, self.metrics)
        self.session.say(
            f"worker index {self.index}: battles and sampling seeded with {seed}"
            + (" (--seed)" if self.opts.seed is not None else " (from the learner)")
        )

    def _check_spec(self, theirs: dict) -> None:
        """The battles built here must be the learner's env: else both sides are told, and the worker ends."""
        ours = make_spec(self.cfg.env.name, self.cfg.env.map, self.rollout.collector.info, self.cfg.actor.noise_dim)
        diff = spec_mismatch(ours, theirs)
        if diff:
            self.session.send_bye("env spec differs: " + "; ".join(diff))
            raise Refused("this worker's env spec differs from the learner's: " + "; ".join(diff))

    def _start_or_continue_session(self, session_id: str, heartbeat_s: float, liveness: int) -> None:
        """Follow the welcoming learner session; a new one after another (a restarted learner) does not want
        what the old policy made, so the battles in progress and the episodes not yet sent are dropped."""
        previous = self.session.session_id
        self.session.welcomed(session_id, heartbeat_s, liveness)
        if session_id != previous:
            self.rollout.new_learner_session(discard=previous is not None)

    def _adopt_snapshot(self, version: int, epsilon: float, params: np.ndarray) -> None:
        """The welcome's parameters, whatever the version acting now (a new session may count from 0 again)."""
        try:
            self.rollout.adopt(version, epsilon, params, force=True)
        except ValueError as exc:
            raise Refused(f"the learner's parameters do not fit this worker's actor: {exc}") from None

    # ------------------------------------------------------------ what the session asks (its Role)
    def on_params(self, msg: Message) -> None:
        try:
            self.rollout.adopt(msg.body.version, msg.body.epsilon, msg.arrays["params"])
        except ValueError as err:  # a vector of the wrong length
            raise WireError("shape", str(err)) from None

    def on_eval_task(self, msg: Message) -> Message:
        return self.evaluation.answer(msg, self.session.session_id, self.name)

    def heartbeat(self) -> tuple[int, dict]:
        return self.rollout.version, self.rollout.stats()

    # ------------------------------------------------------------ what the hello says
    def _envs(self) -> int:
        """Battles stepped together: ``--envs``, else the config's ``cluster.worker_envs``, else ``env.n_envs``."""
        if self.opts.envs:
            return self.opts.envs
        if self.cfg is not None:
            return self.cfg.cluster.worker_envs or self.cfg.env.n_envs
        return 0

    def _hello_spec(self) -> dict | None:
        """The env spec of the worker's own config, for the learner to check (None: the learner's is taken)."""
        if not self.opts.config:
            return None
        info = make_env(self.cfg.env, seed=0, n_envs=1).get_env_info()
        return make_spec(self.cfg.env.name, self.cfg.env.map, info, self.cfg.actor.noise_dim)


def config_from_wire(data: object) -> Config:
    """The learner's config, checked like a file (a learner running other code gets a clear refusal)."""
    if not isinstance(data, dict):
        raise Refused("the learner sent a config that is not a mapping")
    try:
        return check_config(build_dataclass(Config, data))
    except (ConfigError, TypeError, ValueError) as exc:
        raise Refused(f"the learner's config does not load here: {exc}") from None
