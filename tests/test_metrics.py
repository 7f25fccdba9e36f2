"""coma_dist/metrics.py: the names the daemons and dashboards rely on, isolation, and the /metrics endpoint."""

from __future__ import annotations

import errno
import functools
import inspect
import math
import os
import re
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest
from coma_dist.learner.control import ControlPlane
from prometheus_client import REGISTRY, CollectorRegistry, Counter

from coma_dist import __version__
from coma_dist import metrics as metrics_module
from coma_dist.algo.errors import NonFiniteError
from coma_dist.loader import load_config
from coma_dist.metrics import (
    METRIC_NAMES,
    LearnerMetrics,
    MetricsServer,
    WorkerMetrics,
    family_names,
    start_metrics_server,
    stop_metrics_server,
)
from tests.helpers.prometheus import PROMETHEUS, PrometheusServer, require_binary

REPO = Path(__file__).resolve().parents[1]
DOC = REPO / "docs" / "metrics.md"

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
    "run_info": "coma_learner_run_info",
    "workers_expected": "coma_learner_workers_expected",
    "auth_failures": "coma_learner_auth_failures_total",
    "critic_loss": "coma_learner_critic_loss",
    "actor_loss": "coma_learner_actor_loss",
    "critic_grad_norm": "coma_learner_critic_grad_norm",
    "actor_grad_norm": "coma_learner_actor_grad_norm",
    "policy_entropy": "coma_learner_policy_entropy",
    "nonfinite_skips": "coma_learner_nonfinite_skips_total",
    "checkpoint_duration": "coma_learner_checkpoint_duration_seconds",
    "checkpoint_last_success": "coma_learner_checkpoint_last_success_timestamp_seconds",
    "checkpoint_failures": "coma_learner_checkpoint_failures_total",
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
    "coma_learner_auth_failures_total": ("reason",),
    "coma_learner_checkpoint_failures_total": ("reason",),
    "coma_learner_run_info": ("run", "algo", "env", "map", "version"),
    "coma_learner_de_fitness": ("stat",),
    "coma_learner_worker_seed": ("worker", "index"),
    "coma_learner_worker_seconds": ("kind",),
    "coma_worker_bad_messages_total": ("reason",),
    "coma_build_info": ("version", "protocol"),
}
DE_FAMILIES = {
    "coma_learner_de_generation",
    "coma_learner_de_fitness",
    "coma_learner_de_diversity",
    "coma_learner_de_replacements_total",
}
DE_LEARNER = functools.partial(LearnerMetrics, de=True)  # every family the learner can export
KINDS = [("learner", DE_LEARNER, LEARNER_ATTRS), ("worker", WorkerMetrics, WORKER_ATTRS)]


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
    lag = {
        s.labels["le"]
        for f in registry.collect()
        if f.name == "coma_learner_policy_lag_versions"
        for s in f.samples
        if s.name.endswith("_bucket")
    }
    assert lag == {"0.0", "1.0", "2.0", "3.0", "4.0", "6.0", "8.0", "12.0", "16.0", "32.0", "+Inf"}
    update = [
        float(s.labels["le"])
        for f in registry.collect()
        if f.name == "coma_learner_update_duration_seconds"
        for s in f.samples
        if s.name.endswith("_bucket")
    ]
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
    for reason in ("stale", "session", "no_credit"):
        assert registry.get_sample_value("coma_learner_episodes_dropped_total", {"reason": reason}) == 0
    for event in ("sent", "completed", "resent", "late"):
        assert registry.get_sample_value("coma_learner_eval_tasks_total", {"event": event}) == 0
    for socket in ("episodes", "control"):
        for reason in ("garbage", "version", "oversized", "fields", "type", "values", "internal"):
            assert (
                registry.get_sample_value("coma_learner_bad_messages_total", {"socket": socket, "reason": reason}) == 0
            ), (socket, reason)
    for reason in ("protocol", "spec", "envs", "full"):
        assert registry.get_sample_value("coma_learner_workers_refused_total", {"reason": reason}) == 0
    for reason in ("unknown_key", "plaintext", "wrong_server_key", "other"):
        assert registry.get_sample_value("coma_learner_auth_failures_total", {"reason": reason}) == 0
    for reason in ("io", "nonfinite"):
        assert registry.get_sample_value("coma_learner_checkpoint_failures_total", {"reason": reason}) == 0
    worker = WorkerMetrics().registry
    for reason in ("garbage", "version", "truncated", "type", "shape"):
        assert worker.get_sample_value("coma_worker_bad_messages_total", {"reason": reason}) == 0


@pytest.mark.parametrize("cls", [DE_LEARNER, WorkerMetrics], ids=["learner", "worker"])
def test_every_labelled_counter_is_exported_before_its_first_event(cls):
    counters = [m for m in vars(cls()).values() if isinstance(m, Counter) and m._labelnames]
    assert len(counters) >= 1
    for counter in counters:
        totals = [s for f in counter.collect() for s in f.samples if s.name.endswith("_total")]
        assert totals and all(s.value == 0 for s in totals), counter._name


def source(*parts: str) -> str:
    return "\n".join(path.read_text() for part in parts for path in sorted(REPO.glob(part)))


LEARNER_SOURCES = (
    "coma_dist/wire/codec.py",
    "coma_dist/wire/messages.py",
    "coma_dist/wire/episodes.py",
    "learner/*.py",
)
WORKER_SOURCES = ("coma_dist/wire/codec.py", "coma_dist/wire/messages.py", "workers/*.py")


def wire_reasons(text: str) -> set[str]:
    return set(re.findall(r'WireError\(\s*"([a-z_]+)"', text))


def test_bad_message_reasons_are_exactly_the_ones_the_code_raises():
    learner, worker = source(*LEARNER_SOURCES), source(*WORKER_SOURCES)
    assert "decode_single" not in source("learner/*.py")  # so "truncated" cannot reach the learner's counter
    statuses = set(re.findall(r'return "([a-z_]+)", None', source("learner/tasks.py"))) - {"late", "ok"}
    assert wire_reasons(learner) - {"truncated"} | statuses == set(metrics_module.LEARNER_BAD_REASONS)
    assert wire_reasons(worker) == set(metrics_module.WORKER_BAD_REASONS)


def test_refusal_reasons_are_the_ones_the_learner_uses():
    text = source("learner/*.py")
    used = set(re.findall(r'refuse\(\s*identity,\s*"([a-z_]+)"', text))
    refusal = inspect.getsource(ControlPlane._refusal)  # the hello's refusals, as (reason, text) pairs
    used |= set(re.findall(r'return\s+"([a-z_]+)",', refusal))
    assert {"spec", "envs", "full"} <= used
    assert used == set(metrics_module.REFUSE_REASONS)


def test_no_exported_drop_reason_that_nothing_counts():
    text = source("learner/*.py")
    counted = set(re.findall(r'episodes_dropped\.labels\(reason="([a-z_]+)"\)', text))
    assert counted == set(metrics_module.DROP_REASONS)
    registry = LearnerMetrics().registry
    for reason in ("intake_full", "shutdown"):
        assert registry.get_sample_value("coma_learner_episodes_dropped_total", {"reason": reason}) is None


def test_auth_failure_reasons_are_the_handshake_classifier_s():
    from coma_dist.wire import handshakes

    assert tuple(handshakes.FAILURE_REASONS) == metrics_module.AUTH_REASONS


def test_de_families_only_for_de_coma():
    coma = set(family_names(LearnerMetrics().registry))
    de = set(family_names(LearnerMetrics(de=True).registry))
    assert not coma & DE_FAMILIES
    assert de - coma == DE_FAMILIES
    assert set(METRIC_NAMES["learner"]) >= DE_FAMILIES  # the dashboard may query them


def test_run_info():
    metrics = LearnerMetrics()
    metrics.set_run_info(run="3m_coma_s0", algo="coma", env="smac_sim", map="3m", version="9.9.9")
    labels = {"run": "3m_coma_s0", "algo": "coma", "env": "smac_sim", "map": "3m", "version": "9.9.9"}
    assert metrics.registry.get_sample_value("coma_learner_run_info", labels) == 1


def test_build_info():
    metrics = WorkerMetrics()
    metrics.set_build_info(protocol=1, version="9.9.9")
    assert metrics.registry.get_sample_value("coma_build_info", {"version": "9.9.9", "protocol": "1"}) == 1


def test_servers_on_free_ports_serve_every_name_and_stop():
    learner, worker = LearnerMetrics(de=True), WorkerMetrics()
    learner.env_steps_trained.inc(42)
    ports = [
        start_metrics_server(0, learner.registry, addr="127.0.0.1"),
        start_metrics_server(0, worker.registry, addr="127.0.0.1"),
    ]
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


# ------------------------------------------------------------------ what the learner daemon exports (in process)


def fake_episodes(info: dict, k: int, seed: int = 0) -> list[dict]:
    """``k`` valid episodes as ``unpack_episodes`` returns them (random obs, every action available)."""
    rng = np.random.default_rng(seed)
    n, a = info["n_agents"], info["n_actions"]
    out = []
    for _ in range(k):
        length = int(rng.integers(5, 20))
        rows = length + 1
        out.append(
            {
                "obs": rng.standard_normal((rows, n, info["obs_shape"])).astype(np.float32),
                "state": rng.standard_normal((rows, info["state_shape"])).astype(np.float32),
                "avail": np.ones((rows, n, a), bool),
                "actions": rng.integers(0, a, (rows, n)).astype(np.int64),
                "probs": np.full((rows, n), 1.0 / a, np.float32),
                "version": np.zeros(rows, np.int64),
                "epsilon": np.zeros(rows, np.float32),
                "reward": rng.standard_normal(length).astype(np.float32),
                "terminated": np.arange(length) == length - 1,
                "truncated": np.zeros(length, bool),
                "length": length,
                "return": 1.0,
                "won": False,
            }
        )
    return out


def learner_service(tmp_path, *overrides: str):
    from coma_dist.learner.service import LearnerService

    cfg = load_config(
        None,
        [
            "env.n_envs=4",
            "learner.batch_episodes=4",
            "eval.interval=0",
            "cluster.metrics_port=0",
            f"run_dir={tmp_path / 'myrun'}",
            *overrides,
        ],
    )
    svc = LearnerService(cfg, quiet=True)
    svc.publish = lambda: None  # no sockets bound: nothing to send the new version to
    return svc


def train_on_fake_episodes(svc, k: int = 4) -> dict:
    svc.intake.add(fake_episodes(svc.info, k))
    return svc.update(svc.next_batch())


def sample(svc, name: str, labels: dict | None = None):
    return svc.metrics.registry.get_sample_value(name, labels or {})


HEALTH = {
    "coma_learner_critic_loss": "critic_loss",
    "coma_learner_actor_loss": "actor_loss",
    "coma_learner_critic_grad_norm": "critic_grad_norm",
    "coma_learner_actor_grad_norm": "actor_grad_norm",
    "coma_learner_policy_entropy": "entropy",
}


def test_learner_health_gauges_follow_the_latest_update(tmp_path):
    svc = learner_service(tmp_path)
    for name in HEALTH:
        assert sample(svc, name) == 0
    record = train_on_fake_episodes(svc)
    for name, key in HEALTH.items():
        assert math.isfinite(record[key]) and record[key] != 0, key
        assert sample(svc, name) == pytest.approx(record[key]), name
    assert sample(svc, "coma_learner_nonfinite_skips_total") == 0


def test_non_finite_updates_are_counted_and_keep_the_last_finite_values(tmp_path):
    svc = learner_service(tmp_path, "learner.max_nonfinite_updates=2")
    first = train_on_fake_episodes(svc)
    bad = fake_episodes(svc.info, 4, seed=1)
    bad[0]["reward"][0] = np.inf  # non-finite TD targets: the whole update is skipped
    svc.intake.add(bad)
    record = svc.update(svc.next_batch())
    assert math.isnan(record["critic_loss"])
    assert sample(svc, "coma_learner_nonfinite_skips_total") == 1
    assert sample(svc, "coma_learner_critic_loss") == pytest.approx(first["critic_loss"])
    svc.intake.add(bad)
    with pytest.raises(NonFiniteError):  # the skip that stops training is counted too
        svc.update(svc.next_batch())
    assert sample(svc, "coma_learner_nonfinite_skips_total") == 2


def test_learner_run_info_and_expected_workers(tmp_path):
    svc = learner_service(tmp_path, "map=3m", "cluster.expected_workers=3")
    labels = {"run": "myrun", "algo": "coma", "env": "smac_sim", "map": "3m", "version": __version__}
    assert sample(svc, "coma_learner_run_info", labels) == 1
    assert sample(svc, "coma_learner_workers_expected") == 3


@pytest.mark.parametrize(("algo", "has_de"), [("coma", False), ("de_coma", True)])
def test_de_families_exported_only_by_a_de_coma_learner(tmp_path, algo, has_de):
    svc = learner_service(tmp_path, f"algo={algo}")
    names = set(family_names(svc.metrics.registry))
    assert (names >= DE_FAMILIES) == has_de and (not DE_FAMILIES & names) == (not has_de)


def test_learner_checkpoint_metrics(tmp_path, monkeypatch):
    svc = learner_service(tmp_path)
    assert sample(svc, "coma_learner_checkpoint_last_success_timestamp_seconds") == 0
    before = time.time()
    svc.save_checkpoint()
    after = time.time()
    written = sample(svc, "coma_learner_checkpoint_last_success_timestamp_seconds")
    assert before <= written <= after
    assert sample(svc, "coma_learner_checkpoint_duration_seconds_count") == 1
    real_replace = os.replace

    def full_disk(src, dst, *args, **kwargs):
        if os.path.basename(str(dst)).startswith("ckpt_"):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real_replace(src, dst, *args, **kwargs)

    monkeypatch.setattr(os, "replace", full_disk)
    svc.t_env = 100
    svc.save_checkpoint()  # counted, not raised
    monkeypatch.undo()
    assert sample(svc, "coma_learner_checkpoint_failures_total", {"reason": "io"}) == 1
    assert sample(svc, "coma_learner_checkpoint_last_success_timestamp_seconds") == written
    assert svc.finish(interrupted=True)["checkpoint_failures"] == 1
    resumed = learner_service(tmp_path)
    resumed.resume()  # the age alert reads the last good write, not the restart
    mtime = resumed.run.latest_checkpoint().stat().st_mtime
    assert sample(resumed, "coma_learner_checkpoint_last_success_timestamp_seconds") == pytest.approx(mtime)
