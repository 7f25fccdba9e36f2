"""A real Prometheus scraping a running learner and worker: what the daemons export is what PromQL returns."""

from __future__ import annotations

from tests.helpers.daemons import Daemons, free_port, metric_reaches, wait_until
from tests.helpers.prometheus import PROMETHEUS, PrometheusServer, require_binary


def positive(result: list) -> bool:
    return bool(result) and all(float(series["value"][1]) > 0 for series in result)


def test_prometheus_reads_learner_and_worker_progress(tmp_path):
    binary = require_binary(PROMETHEUS)
    with Daemons(tmp_path) as d:
        learner = d.learner(t_max=10**7)
        port = free_port()
        worker = d.worker(learner, metrics_port=port)
        wait_until(
            metric_reaches(learner, "coma_learner_updates_total", 1),
            30,
            "training under way",
            d,
            watch=[learner, worker],
        )
        targets = {"learner": [f"127.0.0.1:{learner.endpoints['metrics_port']}"], "worker": [f"127.0.0.1:{port}"]}
        with PrometheusServer(targets, binary=binary, scrape_interval="1s") as prom:
            up = prom.wait_for("up", lambda r: len(r) == 2 and all(s["value"][1] == "1" for s in r), 30)
            assert {s["metric"]["job"] for s in up} == {"learner", "worker"}
            trained = prom.wait_for('coma_learner_env_steps_trained_total{job="learner"}', positive, 30)
            assert len(trained) == 1
            stepped = prom.wait_for('coma_worker_env_steps_total{job="worker"}', positive, 30)
            assert len(stepped) == 1
            # both series keep moving while Prometheus watches
            prom.wait_for('increase(coma_learner_env_steps_trained_total{job="learner"}[10s])', positive, 30)
