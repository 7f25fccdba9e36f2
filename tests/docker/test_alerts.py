"""docker/alerts.yml: valid rules on real metric names, each alert shown firing and quiet by promtool's unit tests."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest
import yaml

from coma_dist.metrics import METRIC_NAMES
from tests.docker.test_compose import family, metric_names
from tests.helpers.prometheus import require_binary

DOCKER = Path(__file__).resolve().parents[2] / "docker"
ALERTS = DOCKER / "alerts.yml"
ALERTS_TEST = DOCKER / "alerts_test.yml"
NOT_COMA = {"up", "process_start_time_seconds"}  # Prometheus' own, and the client library's process_* metrics
JOBS = {"coma-learner", "coma-worker"}  # docker/prometheus.yml's job names
SEVERITIES = {"critical", "warning"}


def rules() -> list[dict]:
    return [rule for group in yaml.safe_load(ALERTS.read_text())["groups"] for rule in group["rules"]]


def promtool(*args: str) -> subprocess.CompletedProcess:
    binary = require_binary("promtool")
    return subprocess.run([binary, *args], capture_output=True, text=True, timeout=60, cwd=DOCKER)


def test_promtool_accepts_the_rules():
    run = promtool("check", "rules", str(ALERTS))
    assert run.returncode == 0, run.stdout + run.stderr


def test_promtool_unit_tests_pass():
    run = promtool("test", "rules", str(ALERTS_TEST))
    assert run.returncode == 0, run.stdout + run.stderr


def test_rules_query_only_real_metrics_and_jobs():
    known = set(METRIC_NAMES["learner"]) | set(METRIC_NAMES["worker"])
    for rule in rules():
        names = {family(n, known) for n in metric_names(rule["expr"])}
        assert names, rule["alert"]
        assert names <= known | NOT_COMA, f"{rule['alert']}: unknown {sorted(names - known - NOT_COMA)}"
        for job in re.findall(r'job="([^"]+)"', rule["expr"]):
            assert job in JOBS, f"{rule['alert']}: job {job!r} is not scraped by docker/prometheus.yml"


def test_every_alert_has_a_severity_and_says_what_to_do():
    seen = set()
    for rule in rules():
        name = rule["alert"]
        assert name not in seen, f"{name} twice"
        seen.add(name)
        assert rule["labels"]["severity"] in SEVERITIES, name
        assert {"summary", "description"} <= set(rule["annotations"]), name


def test_the_brief_s_alerts_are_there():
    exprs = {rule["alert"]: rule["expr"] for rule in rules()}
    for needle in (
        'up{job="coma-learner"} == 0',
        'absent(up{job="coma-learner"})',
        "coma_learner_episodes_trained_total",
        'coma_learner_episodes_dropped_total{reason="stale"}',
        "coma_learner_checkpoint_last_success_timestamp_seconds",
        "coma_learner_checkpoint_failures_total",
        "coma_learner_workers_expected",
        "coma_learner_auth_failures_total",
        "coma_learner_nonfinite_skips_total",
    ):
        assert any(needle in expr for expr in exprs.values()), needle


def test_every_alert_is_unit_tested_firing_and_quiet():
    names = {rule["alert"] for rule in rules()}
    tests = yaml.safe_load(ALERTS_TEST.read_text())["tests"]
    cases = [case for test in tests for case in test["alert_rule_test"]]
    fired = {case["alertname"] for case in cases if case["exp_alerts"]}
    quiet = {case["alertname"] for case in cases if not case["exp_alerts"]}
    assert fired == names, f"never shown firing: {sorted(names - fired)}"
    assert quiet == names, f"never shown quiet: {sorted(names - quiet)}"
    healthy = next(test for test in tests if "healthy" in test["name"])
    assert {case["alertname"] for case in healthy["alert_rule_test"] if not case["exp_alerts"]} == names


@pytest.mark.parametrize("path", [ALERTS, ALERTS_TEST], ids=lambda p: p.name)
def test_files_are_plain_yaml(path):
    assert isinstance(yaml.safe_load(path.read_text()), dict)


def test_docs_list_exactly_the_alerts():
    doc = (DOCKER.parent / "docs" / "metrics.md").read_text().split("\n## Alerts\n", 1)[1].split("\n## ", 1)[0]
    listed = re.findall(r"^\| `(Coma[A-Za-z]+)` \|", doc, flags=re.MULTILINE)
    assert sorted(listed) == sorted(rule["alert"] for rule in rules())
