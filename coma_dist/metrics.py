"""Prometheus metrics of the learner and worker daemons, and the /metrics endpoint.

Each daemon object owns its own ``CollectorRegistry`` (never the global default), so
several daemons can live in one process, as they do in the tests. Names follow the
Prometheus conventions: a ``coma_`` prefix, base units (seconds, bytes, ratios 0..1),
``_total`` on counters, labels only from small fixed sets, every known label value
exported at 0 from the start (so ``rate()`` and ``increase()`` see the first event).
``docs/metrics.md`` says how to read each one; ``docker/alerts.yml`` alerts on them.
"""

from __future__ import annotations

import itertools
import threading

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, ProcessCollector

from coma_dist import __version__
from coma_dist.service.http import DaemonHTTPServer, Health

UPDATE_SECONDS_BUCKETS = (0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0)
CHECKPOINT_SECONDS_BUCKETS = (0.01, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0, 60.0)
LAG_VERSION_BUCKETS = (0, 1, 2, 3, 4, 6, 8, 12, 16, 32)
DROP_REASONS = ("stale", "session", "no_credit")
EVAL_EVENTS = ("sent", "completed", "resent", "late")
WORKER_SECONDS = ("cpu", "env_cpu", "credit_wait", "send_wait")
# WireError reasons (coma_dist/wire/codec.py, messages.py, episodes.py) each daemon can meet: the learner decodes
# multipart messages on both sockets (never single frames: no "truncated") and counts a handler's own bug as
# "internal"; a worker also decodes the single-frame parameter broadcasts.
WIRE_REASONS = ("oversized", "garbage", "version", "fields", "frames", "type", "dtype", "shape", "size", "values")
LEARNER_SOCKETS = ("episodes", "control")
LEARNER_BAD_REASONS = (*WIRE_REASONS, "internal")
WORKER_BAD_REASONS = (*WIRE_REASONS, "truncated")
REFUSE_REASONS = ("protocol", "spec", "envs", "full")  # learner/service.py and learner/control.py refuse(...)
AUTH_REASONS = ("unknown_key", "plaintext", "wrong_server_key", "other")  # coma_dist/wire/handshakes.py
CHECKPOINT_FAILURES = ("io", "nonfinite")  # an OSError while writing; refused for non-finite values


def _touch(metric: Counter | Gauge, label: str | tuple[str, ...], *values: tuple[str, ...]) -> None:
    """Create the known label values up front, so their series exist (at 0) before the first event.

    ``_touch(m, "reason", REASONS)`` for one label; ``_touch(m, ("socket", "reason"), SOCKETS, REASONS)``
    for every combination of several.
    """
    labels = (label,) if isinstance(label, str) else label
    for combo in itertools.product(*values):
        metric.labels(**dict(zip(labels, combo, strict=True)))


class _DaemonMetrics:
    """What both daemons share: the private registry, process_* metrics and the build info."""

    def __init__(self, registry: CollectorRegistry | None) -> None:
        self.registry = CollectorRegistry() if registry is None else registry
        ProcessCollector(registry=self.registry)
        self.build_info = Gauge(
            "coma_build_info",
            "Always 1; the labels name the package and wire protocol versions.",
            ("version", "protocol"),
            registry=self.registry,
        )

    def set_build_info(self, protocol: int | str, version: str = __version__) -> None:
        """Publish the versions once at start-up (``coma_build_info{version, protocol} 1``)."""
        self.build_info.labels(version=version, protocol=str(protocol)).set(1)


class LearnerMetrics(_DaemonMetrics):
    """The learner's metrics: intake, training progress and health, policy lag, workers, checkpoints and the wire.

    The ``coma_learner_de_*`` families exist only with ``de=True`` (a DE-COMA run): a COMA run does not
    export DE series that can never move.
    """

    def __init__(self, registry: CollectorRegistry | None = None, de: bool = False) -> None:
        super().__init__(registry)
        r = self.registry
        self.run_info = Gauge(
            "coma_learner_run_info",
            "Always 1; the labels name the run directory, algorithm, env, map and package version.",
            ("run", "algo", "env", "map", "version"),
            registry=r,
        )
        self.env_steps_received = Counter(
            "coma_learner_env_steps_received_total", "Env steps in episodes accepted into the intake.", registry=r
        )
        self.env_steps_trained = Counter(
            "coma_learner_env_steps_trained_total", "Env steps in episodes the learner has trained on.", registry=r
        )
        self.episodes_received = Counter(
            "coma_learner_episodes_received_total", "Episodes accepted into the intake.", registry=r
        )
        self.episodes_trained = Counter(
            "coma_learner_episodes_trained_total", "Episodes the learner has trained on.", registry=r
        )
        self.episodes_dropped = Counter(
            "coma_learner_episodes_dropped_total",
            "Episodes discarded without training, by reason.",
            ("reason",),
            registry=r,
        )
        _touch(self.episodes_dropped, "reason", DROP_REASONS)
        self.updates = Counter("coma_learner_updates_total", "Training updates (policy versions made).", registry=r)
        self.update_duration = Histogram(
            "coma_learner_update_duration_seconds",
            "Wall time of one training update.",
            buckets=UPDATE_SECONDS_BUCKETS,
            registry=r,
        )
        self.busy_seconds = Counter(
            "coma_learner_busy_seconds_total",
            "Seconds spent in training updates; its rate is the busy fraction.",
            registry=r,
        )
        self.critic_loss = Gauge(
            "coma_learner_critic_loss", "Critic (TD) loss of the latest finite update.", registry=r
        )
        self.actor_loss = Gauge(
            "coma_learner_actor_loss", "Actor (policy-gradient) loss of the latest finite update.", registry=r
        )
        self.critic_grad_norm = Gauge(
            "coma_learner_critic_grad_norm",
            "Critic gradient L2 norm (before clipping) of the latest finite update.",
            registry=r,
        )
        self.actor_grad_norm = Gauge(
            "coma_learner_actor_grad_norm",
            "Actor gradient L2 norm (before clipping) of the latest finite update.",
            registry=r,
        )
        self.policy_entropy = Gauge(
            "coma_learner_policy_entropy",
            "Mean entropy (nats) of the policy on the latest finite update's batch.",
            registry=r,
        )
        self.nonfinite_skips = Counter(
            "coma_learner_nonfinite_skips_total",
            "Critic or actor steps skipped for non-finite targets, losses or gradients.",
            registry=r,
        )
        self.policy_version = Gauge("coma_learner_policy_version", "Version of the current policy.", registry=r)
        self.policy_lag = Histogram(
            "coma_learner_policy_lag_versions",
            "Versions between the current policy and the one that acted, per trained episode.",
            buckets=LAG_VERSION_BUCKETS,
            registry=r,
        )
        self.intake_depth = Gauge("coma_learner_intake_episodes", "Episodes waiting in the intake.", registry=r)
        self.workers_connected = Gauge("coma_learner_workers_connected", "Workers with a live session.", registry=r)
        self.workers_expected = Gauge(
            "coma_learner_workers_expected",
            "Workers the operator expects (cluster.expected_workers; 0: no expectation).",
            registry=r,
        )
        self.heartbeat_timeouts = Counter(
            "coma_learner_worker_heartbeat_timeouts_total", "Workers declared dead after missed heartbeats.", registry=r
        )
        self.rolling_return = Gauge(
            "coma_learner_rolling_return", "Mean return of recent training episodes.", registry=r
        )
        self.rolling_win = Gauge(
            "coma_learner_rolling_win_ratio", "Win ratio (0..1) of recent training episodes.", registry=r
        )
        self.test_win = Gauge("coma_learner_test_win_ratio", "Win ratio (0..1) of the latest evaluation.", registry=r)
        self.param_broadcasts = Counter(
            "coma_learner_param_broadcasts_total", "Parameter messages published to the workers.", registry=r
        )
        self.bad_messages = Counter(
            "coma_learner_bad_messages_total",
            "Messages rejected as malformed or unexpected.",
            ("socket", "reason"),
            registry=r,
        )
        _touch(self.bad_messages, ("socket", "reason"), LEARNER_SOCKETS, LEARNER_BAD_REASONS)
        self.auth_failures = Counter(
            "coma_learner_auth_failures_total",
            "CURVE handshakes the learner refused or that failed, by reason.",
            ("reason",),
            registry=r,
        )
        _touch(self.auth_failures, "reason", AUTH_REASONS)
        self.wire_received_bytes = Counter(
            "coma_learner_wire_received_bytes_total", "Bytes received, by socket.", ("socket",), registry=r
        )
        _touch(self.wire_received_bytes, "socket", LEARNER_SOCKETS)
        self.wire_sent_bytes = Counter(
            "coma_learner_wire_sent_bytes_total", "Bytes sent, by socket.", ("socket",), registry=r
        )
        _touch(self.wire_sent_bytes, "socket", ("params", "control"))
        self.eval_tasks = Counter("coma_learner_eval_tasks_total", "Evaluation task events.", ("event",), registry=r)
        _touch(self.eval_tasks, "event", EVAL_EVENTS)
        self.eval_env_steps = Counter(
            "coma_learner_eval_env_steps_total",
            "Env steps spent in evaluation tasks (not counted as training).",
            registry=r,
        )
        self.refused_workers = Counter(
            "coma_learner_workers_refused_total", "Worker hellos refused, by reason.", ("reason",), registry=r
        )
        _touch(self.refused_workers, "reason", REFUSE_REASONS)
        self.worker_seed = Gauge(
            "coma_learner_worker_seed",
            "Seed of each connected worker's battles and sampling.",
            ("worker", "index"),
            registry=r,
        )
        self.seed_collisions = Counter(
            "coma_learner_worker_seed_collisions_total",
            "Workers that joined with the same explicit --seed as a connected one.",
            registry=r,
        )
        self.credit_revocations = Counter(
            "coma_learner_credit_revocations_total", "Times a worker's idle send credit was taken back.", registry=r
        )
        self.worker_seconds = Gauge(
            "coma_learner_worker_seconds",
            "Workers' cumulative seconds by kind, from their heartbeats (those gone included): "
            "process CPU, CPU inside the env, not stepping for want of credit, or held back "
            "by the socket.",
            ("kind",),
            registry=r,
        )
        _touch(self.worker_seconds, "kind", WORKER_SECONDS)
        self.worker_env_steps = Gauge(
            "coma_learner_worker_env_steps",
            "Workers' cumulative training env steps, from their heartbeats.",
            registry=r,
        )
        self.batch_episodes = Gauge("coma_learner_batch_episodes", "Episodes in the latest training batch.", registry=r)
        self.credit_budget = Gauge(
            "coma_learner_credit_budget_episodes",
            "Queued + granted episodes allowed now (grows with the workers).",
            registry=r,
        )
        self.checkpoint_duration = Histogram(
            "coma_learner_checkpoint_duration_seconds",
            "Wall time of one good checkpoint (serialise, write, fsync, rename).",
            buckets=CHECKPOINT_SECONDS_BUCKETS,
            registry=r,
        )
        self.checkpoint_last_success = Gauge(
            "coma_learner_checkpoint_last_success_timestamp_seconds",
            "Unix time of the newest good checkpoint (0: none yet).",
            registry=r,
        )
        self.checkpoint_failures = Counter(
            "coma_learner_checkpoint_failures_total",
            "Checkpoints not written, by reason; the previous one is kept.",
            ("reason",),
            registry=r,
        )
        _touch(self.checkpoint_failures, "reason", CHECKPOINT_FAILURES)
        if de:
            self.de_generation = Gauge("coma_learner_de_generation", "DE-COMA generations completed.", registry=r)
            self.de_fitness = Gauge(
                "coma_learner_de_fitness",
                "DE-COMA population fitness (average return), by stat.",
                ("stat",),
                registry=r,
            )
            _touch(self.de_fitness, "stat", ("best", "mean", "worst"))
            self.de_diversity = Gauge(
                "coma_learner_de_diversity", "Mean pairwise Euclidean distance between population members.", registry=r
            )
            self.de_replacements = Counter(
                "coma_learner_de_replacements_total", "Times the best DE member replaced the actor.", registry=r
            )

    def set_run_info(self, run: str, algo: str, env: str, map: str, version: str = __version__) -> None:  # noqa: A002
        """Publish what this learner trains once at start-up (``coma_learner_run_info{...} 1``)."""
        self.run_info.labels(run=run, algo=algo, env=env, map=map, version=version).set(1)


class WorkerMetrics(_DaemonMetrics):
    """A worker's metrics: simulation, sending and backpressure, parameters and its link to the learner."""

    def __init__(self, registry: CollectorRegistry | None = None) -> None:
        super().__init__(registry)
        r = self.registry
        self.env_steps = Counter("coma_worker_env_steps_total", "Env steps simulated for training.", registry=r)
        self.episodes = Counter("coma_worker_episodes_total", "Training episodes finished.", registry=r)
        self.messages_sent = Counter("coma_worker_messages_sent_total", "Episode messages sent.", registry=r)
        self.wire_sent_bytes = Counter("coma_worker_wire_sent_bytes_total", "Bytes sent to the learner.", registry=r)
        self.wire_received_bytes = Counter(
            "coma_worker_wire_received_bytes_total", "Bytes received from the learner.", registry=r
        )
        self.policy_version = Gauge("coma_worker_policy_version", "Version of the policy acting now.", registry=r)
        self.param_updates = Counter("coma_worker_param_updates_total", "Parameter sets loaded.", registry=r)
        self.blocked_seconds = Counter(
            "coma_worker_send_blocked_seconds_total", "Seconds spent waiting on backpressure to send.", registry=r
        )
        self.reconnects = Counter("coma_worker_reconnects_total", "New sessions after losing the learner.", registry=r)
        self.learner_connected = Gauge(
            "coma_worker_learner_connected", "1 while the session is live, else 0.", registry=r
        )
        self.bad_messages = Counter(
            "coma_worker_bad_messages_total", "Messages rejected, by reason.", ("reason",), registry=r
        )
        _touch(self.bad_messages, "reason", WORKER_BAD_REASONS)
        self.eval_tasks = Counter("coma_worker_eval_tasks_total", "Evaluation tasks completed.", registry=r)
        self.eval_env_steps = Counter(
            "coma_worker_eval_env_steps_total", "Env steps spent in evaluation tasks.", registry=r
        )
        self.rolling_return = Gauge("coma_worker_rolling_return", "Mean return of recent episodes.", registry=r)
        self.rolling_win = Gauge("coma_worker_rolling_win_ratio", "Win ratio (0..1) of recent episodes.", registry=r)


def family_names(registry: CollectorRegistry) -> list[str]:
    """The ``coma_*`` family names as PromQL sees them (counters with their ``_total``)."""
    return [
        f.name + "_total" if f.type == "counter" else f.name for f in registry.collect() if f.name.startswith("coma_")
    ]


METRIC_NAMES: dict[str, list[str]] = {  # every family a daemon can export (the learner's DE ones included)
    "learner": family_names(LearnerMetrics(de=True).registry),
    "worker": family_names(WorkerMetrics().registry),
}


class MetricsServer(DaemonHTTPServer):
    """A daemon's /metrics (and /healthz, /readyz) endpoint; ``stop()`` frees its port."""

    def __enter__(self) -> MetricsServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


_servers: dict[int, MetricsServer] = {}
_servers_lock = threading.Lock()


def start_metrics_server(
    port: int, registry: CollectorRegistry, addr: str = "127.0.0.1", health: Health | None = None
) -> int:
    """Serve ``registry`` (and ``health``'s probes) on ``addr:port`` (0: a free port); returns the port bound."""
    server = MetricsServer(port, registry, addr, health)
    with _servers_lock:
        _servers[server.port] = server
    return server.port


def stop_metrics_server(port: int) -> None:
    """Stop the server ``start_metrics_server`` returned ``port`` for (no-op if none)."""
    with _servers_lock:
        server = _servers.pop(port, None)
    if server is not None:
        server.stop()
