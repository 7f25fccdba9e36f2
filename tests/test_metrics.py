"""coma_dist/metrics.py: the names the daemons and dashboards rely on, isolation, and the /metrics endpoint."""

from __future__ import annotations

import re
import urllib.request
from pathlib import Path

import pytest
from prometheus_client import REGISTRY, CollectorRegistry

from coma_dist.metrics import (
    METRIC_NAMES,
    LearnerMetrics,
    MetricsServer,
    WorkerMetrics,
    start_metrics_server,
    stop_metrics_server,
)
from tests.helpers.prometheus import PROMETHEUS, PrometheusServer, require_binary

DOC = Path(__file__).resolve().parents[1] / "docs" / "metrics.md"

# The contract the daemons are written against: attribute -> family name.
LEARNER_ATTRS = {
    "env_steps_received": "coma_learner_env_steps_received_total",
    "env_steps_trained": "coma_learner_env_steps_trained_total",
    "episodes_received": "coma_learner_episodes_received_total",
    "episodes_trained": "coma_learner_episodes_trained_total",
    "episodes_dropped": "coma_learner_episodes_dropped_total",
    "updates": "coma_learner_updates_total",
    "update_duration": "coma_learner_update_duration_seconds",
    "busy_seconds": "coma_learner_busy_seconds_total",
    "policy_version": "coma_learner_policy_version",
    "policy_lag": "coma_learner_policy_lag_versions",
    "intake_depth": "coma_learner_intake_episodes",
    "workers_connected": "coma_learner_workers_connected",
    "heartbeat_timeouts": "coma_learner_worker_heartbeat_timeouts_total",
    "rolling_return": "coma_learner_rolling_return",
    "rolling_win": "coma_learner_rolling_win_ratio",
    "test_win": "coma_learner_test_win_ratio",
    "param_broadcasts": "coma_learner_param_broadcasts_total",
    "bad_messages": "coma_learner_bad_messages_total",
    "wire_received_bytes": "coma_learner_wire_received_bytes_total",
    "wire_sent_bytes": "coma_learner_wire_sent_bytes_total",
    "eval_tasks": "coma_learner_eval_tasks_total",
    "eval_env_steps": "coma_learner_eval_env_steps_total",
    "refused_workers": "coma_learner_workers_refused_total",
    "worker_seed": "coma_learner_worker_seed",
    "seed_collisions": "coma_learner_worker_seed_collisions_total",
    "credit_revocations": "coma_learner_credit_revocations_total",
    "batch_episodes": "coma_learner_batch_episodes",
    "worker_seconds": "coma_learner_worker_seconds",
    "worker_env_steps": "coma_learner_worker_env_steps",
    "credit_budget": "coma_learner_credit_budget_episodes",
    "de_generation": "coma_learner_de_generation",
    "de_fitness": "coma_learner_de_fitness",
    "de_diversity": "coma_learner_de_diversity",
    "de_replacements": "coma_learner_de_replacements_total",
    "build_info": "coma_build_info",
}
WORKER_ATTRS = {
    "env_steps": "coma_worker_env_steps_total",
    "episodes": "coma_worker_episodes_total",
    "messages_sent": "coma_worker_messages_sent_total",
    "wire_sent_bytes": "coma_worker_wire_sent_bytes_total",
    "wire_received_bytes": "coma_worker_wire_received_bytes_total",
    "policy_version": "coma_worker_policy_version",
    "param_updates": "coma_worker_param_updates_total",
    "blocked_seconds": "coma_worker_send_blocked_seconds_total",
    "reconnects": "coma_worker_reconnects_total",
    "learner_connected": "coma_worker_learner_connected",
    "bad_messages": "coma_worker_bad_messages_total",
    "eval_tasks": "coma_worker_eval_tasks_total",
    "eval_env_steps": "coma_worker_eval_env_steps_total",
    "rolling_return": "coma_worker_rolling_return",
    "rolling_win": "coma_worker_rolling_win_ratio",
    "build_info": "coma_build_info",
}
LABELS = {
    "coma_learner_episodes_dropped_total": ("reason",),
    "coma_learner_bad_messages_total": ("socket", "reason"),
    "coma_learner_wire_received_bytes_total": ("socket",),
    "coma_learner_wire_sent_bytes_total": ("socket",),
    "coma_learner_eval_tasks_total": ("event",),
    "coma_learner_workers_refused_total": ("reason",),
    "coma_learner_de_fitness": ("stat",),
    "coma_learner_worker_seed": ("worker", "index"),
    "coma_learner_worker_seconds": ("kind",),
    "coma_worker_bad_messages_total": ("reason",),
    "coma_build_info": ("version", "protocol"),
}
KINDS = [("learner", LearnerMetrics, LEARNER_ATTRS), ("worker", WorkerMetrics, WORKER_ATTRS)]


def family_name(metric) -> str:
    """The PromQL name of a prometheus_client metric object (counters carry ``_total``)."""
    return metric._name + "_total" if metric._type == "counter" else metric._name


def scrape(port: int) -> str:
    with urllib.request.urlopen(f"http://127.0.0.1:{port}/metrics", timeout=5) as reply:
        return reply.read().decode()


@pytest.mark.parametrize(("kind", "cls", "attrs"), KINDS)
def test_attributes_carry_the_agreed_names_and_labels(kind, cls, attrs):
    metrics = cls()
    assert {attr: family_name(getattr(metrics, attr)) for attr in attrs} == attrs
    assert sorted(METRIC_NAMES[kind]) == sorted(attrs.values())
    for attr, name in attrs.items():
        assert tuple(getattr(metrics, attr)._labelnames) == LABELS.get(name, ()), name


@pytest.mark.parametrize(("kind", "cls", "attrs"), KINDS)
def test_names_follow_the_prometheus_conventions(kind, cls, attrs):
    metrics = cls()
    for attr, name in attrs.items():
        kind_of = getattr(metrics, attr)._type
        assert re.fullmatch(r"coma_[a-z0-9_]+", name), name
        assert name.endswith("_total") == (kind_of == "counter"), f"{name}: only counters end in _total"
        assert not re.search(r"milli|micro|percent|kilo|mega|minute|hour|_ms_|_ms$", name), f"{name}: not a base unit"
    assert all(n.startswith(f"coma_{kind}_") for n in METRIC_NAMES[kind] if n != "coma_build_info")


def test_time_and_size_metrics_use_base_units():
    for name in METRIC_NAMES["learner"] + METRIC_NAMES["worker"]:
        if "second" in name:
            assert re.search(r"_seconds(_total)?$", name), name
        if "byte" in name:
            assert re.search(r"_bytes(_total)?$", name), name
        if "win" in name:
            assert name.endswith("_ratio"), name


def test_histogram_buckets():
    registry = LearnerMetrics().registry
    lag = {s.labels["le"] for f in registry.collect() if f.name == "coma_learner_policy_lag_versions"
           for s in f.samples if s.name.endswith("_bucket")}
    assert lag == {"0.0", "1.0", "2.0", "3.0", "4.0", "6.0", "8.0", "12.0", "16.0", "32.0", "+Inf"}
    update = [float(s.labels["le"]) for f in registry.collect() if f.name == "coma_learner_update_duration_seconds"
              for s in f.samples if s.name.endswith("_bucket")]
    assert min(update) <= 0.005 and 5.0 in update


def test_two_learners_in_one_process_do_not_share_series():
    a, b = LearnerMetrics(), LearnerMetrics()
    a.updates.inc(3)
    a.episodes_dropped.labels(reason="stale").inc()
    assert a.registry.get_sample_value("coma_learner_updates_total") == 3
    assert b.registry.get_sample_value("coma_learner_updates_total") == 0
    assert b.registry.get_sample_value("coma_learner_episodes_dropped_total", {"reason": "stale"}) == 0
    assert REGISTRY.get_sample_value("coma_learner_updates_total") is None  # the global registry is untouched


def test_a_given_registry_is_used():
    registry = CollectorRegistry()
    metrics = WorkerMetrics(registry)
    metrics.env_steps.inc(7)
    assert metrics.registry is registry
    assert registry.get_sample_value("coma_worker_env_steps_total") == 7


def test_known_label_values_exist_before_the_first_event():
    registry = LearnerMetrics().registry
    for reason in ("stale", "session", "intake_full", "shutdown"):
        assert registry.get_sample_value("coma_learner_episodes_dropped_total", {"reason": reason}) == 0
    for event in ("sent", "completed", "resent", "late"):
        assert registry.get_sample_value("coma_learner_eval_tasks_total", {"event": event}) == 0


def test_build_info():
    metrics = WorkerMetrics()
    metrics.set_build_info(protocol=1, version="9.9.9")
    assert metrics.registry.get_sample_value("coma_build_info", {"version": "9.9.9", "protocol": "1"}) == 1


def test_servers_on_free_ports_serve_every_name_and_stop():
    learner, worker = LearnerMetrics(), WorkerMetrics()
    learner.env_steps_trained.inc(42)
    ports = [start_metrics_server(0, learner.registry, addr="127.0.0.1"),
             start_metrics_server(0, worker.registry, addr="127.0.0.1")]
    try:
        assert 0 not in ports and ports[0] != ports[1]
        texts = [scrape(port) for port in ports]
        for text, kind in zip(texts, ("learner", "worker"), strict=True):
            for name in METRIC_NAMES[kind]:
                assert f"# TYPE {name} " in text, name
        assert "coma_learner_env_steps_trained_total 42.0" in texts[0]
        assert "coma_learner" not in texts[1]
    finally:
        for port in ports:
            stop_metrics_server(port)
    with pytest.raises(OSError):
        scrape(ports[0])


def test_metrics_server_context_manager_frees_its_port():
    with MetricsServer(0, WorkerMetrics().registry, addr="127.0.0.1") as server:
        assert "coma_worker_env_steps_total" in scrape(server.port)
    with pytest.raises(OSError):
        scrape(server.port)


def doc_table_names(section: str) -> list[str]:
    """The metric names in the first column of the table under ``## section`` of docs/metrics.md."""
    text = DOC.read_text().split(f"\n## {section}\n", 1)[1].split("\n## ", 1)[0]
    return re.findall(r"^\| `(coma_[a-z0-9_]+)` \|", text, flags=re.MULTILINE)


@pytest.mark.parametrize(("kind", "section"), [("learner", "Learner"), ("worker", "Worker")])
def test_doc_tables_list_exactly_the_metrics(kind, section):
    names = doc_table_names(section)
    assert len(names) == len(set(names)), "a metric is listed twice"
    assert sorted(names) == sorted(METRIC_NAMES[kind])


def test_doc_mentions_only_real_metrics():
    known = set(METRIC_NAMES["learner"] + METRIC_NAMES["worker"])
    for name in set(re.findall(r"coma_(?:learner|worker|build)_[a-z0-9_]+", DOC.read_text())):
        assert re.sub(r"_(bucket|sum|count)$", "", name) in known or name in known, name


def test_prometheus_scrapes_a_learner():
    binary = require_binary(PROMETHEUS)
    metrics = LearnerMetrics()
    metrics.env_steps_trained.inc(1234)
    port = start_metrics_server(0, metrics.registry, addr="127.0.0.1")
    try:
        with PrometheusServer({"coma-learner": [f"127.0.0.1:{port}"]}, binary=binary) as prom:
            result = prom.wait_for("coma_learner_env_steps_trained_total", lambda r: len(r) == 1, timeout_s=20)
            up = prom.query('up{job="coma-learner"}')
    finally:
        stop_metrics_server(port)
    assert float(result[0]["value"][1]) == 1234
    assert result[0]["metric"]["job"] == "coma-learner"
    assert result[0]["metric"]["instance"] == f"127.0.0.1:{port}"
    assert [float(r["value"][1]) for r in up] == [1.0]


def test_a_missing_tool_skips_locally_and_fails_under_ci(monkeypatch):
    monkeypatch.delenv("CI", raising=False)
    with pytest.raises(pytest.skip.Exception):
        require_binary("/nonexistent/coma-tool")
    monkeypatch.setenv("CI", "true")
    with pytest.raises(pytest.fail.Exception):
        require_binary("/nonexistent/coma-tool")
