"""docker/: the compose file, the daemons' command lines, Prometheus and Grafana must agree with each other.

No Docker engine is needed: docker-compose validates the file, the commands are parsed with
the daemons' own argument parsers and config loader, promtool checks the Prometheus config
and the dashboard's PromQL.
"""

from __future__ import annotations

import importlib
import json
import re
import shlex
import subprocess
from dataclasses import dataclass
from pathlib import Path

import pytest
import yaml

from coma_dist.config import ClusterConfig, load_config, split_overrides
from coma_dist.metrics import METRIC_NAMES
from tests.helpers.prometheus import require_binary

REPO = Path(__file__).resolve().parents[2]
DOCKER = REPO / "docker"
COMPOSE = DOCKER / "docker-compose.yml"
PROMETHEUS_YML = DOCKER / "prometheus.yml"
DASHBOARD = DOCKER / "grafana" / "dashboards" / "coma.json"
PARSERS = {"coma-learner": "learner.cli", "coma-worker": "workers.cli"}
NOT_METRICS = {"by", "without", "on", "ignoring", "group_left", "group_right", "bool", "and", "or", "unless",
               "offset", "le", "inf", "nan"}


@dataclass
class Daemon:
    """One coma daemon command line, parsed the way the daemon will parse it."""

    service: str
    args: object
    overrides: list[str]

    def cluster(self) -> ClusterConfig:
        """The cluster section this daemon runs with: its config file (if any) under its overrides."""
        path = getattr(self.args, "config", None)
        return load_config(REPO / path if path else None, self.overrides).cluster

    def port(self, flag: str, cluster: ClusterConfig, key: str | None = None) -> int:
        """A flag's value, else the config's (the daemons' precedence)."""
        value = getattr(self.args, flag)
        return value if value is not None else getattr(cluster, key or flag)


def parse_daemon(service: str, argv: list[str]) -> Daemon:
    """Parse with the daemon's own parser: nothing unknown may remain except ``key=value`` overrides."""
    parser = importlib.import_module(PARSERS[argv[0]]).build_parser()
    args, unknown = parser.parse_known_args(argv[1:])
    more, rest = split_overrides(unknown)
    assert rest == [], f"{service}: unknown arguments"
    overrides = list(getattr(args, "overrides", None) or []) + more
    return Daemon(service, args, overrides)


def command_argv(command: str | list[str] | None) -> list[str]:
    if not command:
        return []
    return shlex.split(command) if isinstance(command, str) else list(command)


def container_ports(spec: str) -> list[int]:
    """``"5555-5557"`` or ``"9100/tcp"`` -> the ports it names."""
    first, _, last = spec.split("/", 1)[0].partition("-")
    return list(range(int(first), int(last or first) + 1))


def published(service: dict) -> dict[int, int]:
    """Short-syntax ``ports`` entries (``[ip:]host:container[/proto]``, ranges too) -> {container: host}."""
    mapping: dict[int, int] = {}
    for entry in service.get("ports", []):
        parts = str(entry).split(":")
        inner = container_ports(parts[-1])
        outer = container_ports(parts[-2]) if len(parts) > 1 else inner
        mapping.update(zip(inner, outer, strict=True))
    return mapping


def exposed(service: dict) -> set[int]:
    return {p for spec in service.get("expose", []) for p in container_ports(str(spec))} | set(published(service))


def mounts(service: dict) -> dict[str, Path]:
    """Bind mounts as {container path: host path}, host paths resolved from the compose file's folder."""
    out = {}
    for volume in service.get("volumes", []):
        source, target = str(volume).split(":")[:2]
        if source.startswith("."):
            out[target] = (COMPOSE.parent / source).resolve()
    return out


@pytest.fixture(scope="module")
def compose() -> dict:
    return yaml.safe_load(COMPOSE.read_text())


@pytest.fixture(scope="module")
def daemons(compose) -> dict[str, Daemon]:
    found = {}
    for name, service in compose["services"].items():
        argv = command_argv(service.get("command"))
        if argv and argv[0] in PARSERS:
            found[argv[0]] = parse_daemon(name, argv)
    assert set(found) == set(PARSERS), "compose must run one learner and one (scalable) worker service"
    return found


@pytest.fixture(scope="module")
def learner_ports(daemons) -> dict[str, int]:
    learner = daemons["coma-learner"]
    cluster = learner.cluster()
    host = learner.args.bind if learner.args.bind is not None else cluster.host
    assert host in ("0.0.0.0", "*"), "the learner must bind all interfaces to be reachable from other containers"
    return {key: learner.port(key, cluster) for key in ("episode_port", "param_port", "control_port", "metrics_port")}


@pytest.fixture(scope="module")
def worker_ports(daemons) -> dict[str, int]:
    worker = daemons["coma-worker"]
    cluster = worker.cluster()
    ports = {key: worker.port(key, cluster) for key in ("episode_port", "param_port", "control_port")}
    ports["metrics_port"] = worker.port("metrics_port", cluster, "worker_metrics_port")
    return ports


def test_docker_compose_accepts_the_file():
    binary = require_binary("docker-compose")
    run = subprocess.run([binary, "-f", str(COMPOSE), "config", "--quiet"], capture_output=True, text=True,
                         timeout=60, cwd=REPO)
    assert run.returncode == 0, run.stderr


def test_daemon_configs_load(daemons):
    for daemon in daemons.values():
        daemon.cluster()  # raises ConfigError on a bad path, key or value


def test_worker_connects_to_the_learner_service(daemons, learner_ports, worker_ports):
    assert daemons["coma-worker"].args.learner == daemons["coma-learner"].service
    for key in ("episode_port", "param_port", "control_port"):
        assert worker_ports[key] == learner_ports[key], key
    assert learner_ports["metrics_port"] > 0 and worker_ports["metrics_port"] > 0


def test_worker_service_can_scale(compose, daemons, worker_ports):
    worker = compose["services"][daemons["coma-worker"].service]
    assert "container_name" not in worker and "ports" not in worker
    assert worker_ports["metrics_port"] in exposed(worker)


def test_learner_ports_are_exposed_and_published_unchanged(compose, daemons, learner_ports):
    learner = compose["services"][daemons["coma-learner"].service]
    assert set(learner_ports.values()) <= exposed(learner)
    assert {p: p for p in learner_ports.values()} == {p: published(learner).get(p) for p in learner_ports.values()}
    assert "/runs" in {str(v).split(":")[1] for v in learner.get("volumes", [])}


def test_prometheus_scrapes_the_daemons_metrics_ports(compose, daemons, learner_ports, worker_ports):
    config = yaml.safe_load(PROMETHEUS_YML.read_text())
    assert config["global"]["scrape_interval"] == "5s"
    static = {t for job in config["scrape_configs"] for sc in job.get("static_configs", []) for t in sc["targets"]}
    assert f"{daemons['coma-learner'].service}:{learner_ports['metrics_port']}" in static
    dns = [sd for job in config["scrape_configs"] for sd in job.get("dns_sd_configs", [])]
    assert [(sd["names"], sd["type"], sd["port"]) for sd in dns] == [
        ([daemons["coma-worker"].service], "A", worker_ports["metrics_port"])]
    prometheus = compose["services"]["prometheus"]
    assert prometheus["image"].startswith("prom/prometheus")
    assert mounts(prometheus)["/etc/prometheus/prometheus.yml"] == PROMETHEUS_YML
    assert published(prometheus) == {9090: 9090}


def test_promtool_accepts_the_config():
    binary = require_binary("promtool")
    run = subprocess.run([binary, "check", "config", str(PROMETHEUS_YML)], capture_output=True, text=True, timeout=30)
    assert run.returncode == 0, run.stdout + run.stderr


def test_grafana_provisioning_points_at_prometheus_and_the_dashboards(compose):
    grafana = compose["services"]["grafana"]
    assert grafana["image"].startswith("grafana/grafana")
    assert published(grafana) == {3000: 3000}
    bound = mounts(grafana)
    provisioning = bound["/etc/grafana/provisioning"]
    assert provisioning == DOCKER / "grafana" / "provisioning"
    source = yaml.safe_load((provisioning / "datasources" / "prometheus.yml").read_text())["datasources"][0]
    assert source["url"] == "http://prometheus:9090" and source["type"] == "prometheus"
    provider = yaml.safe_load((provisioning / "dashboards" / "dashboards.yml").read_text())["providers"][0]
    assert bound[provider["options"]["path"]] == DASHBOARD.parent
    uids = {t["datasource"]["uid"] for p in dashboard_panels() for t in p["targets"]} | {
        p["datasource"]["uid"] for p in dashboard_panels()}
    assert uids == {source["uid"]}


def test_dockerfile_default_command_is_a_valid_learner(learner_ports):
    text = (DOCKER / "Dockerfile").read_text()
    cmd = json.loads(re.search(r"^CMD (\[.*\])$", text, flags=re.MULTILINE).group(1))
    assert cmd[0] == "coma-learner"
    parse_daemon("Dockerfile", cmd).cluster()
    exposed_ports = {int(p) for line in re.findall(r"^EXPOSE (.*)$", text, flags=re.MULTILINE) for p in line.split()}
    assert set(learner_ports.values()) <= exposed_ports
    assert 'pip install ${PIP_EXTRA} "torch==2.13.0"' in text


# ------------------------------------------------------------------ the dashboard


def dashboard_panels() -> list[dict]:
    return json.loads(DASHBOARD.read_text())["panels"]


def dashboard_exprs() -> list[str]:
    return [t["expr"] for panel in dashboard_panels() for t in panel["targets"]]


def metric_names(expr: str) -> set[str]:
    """The metric names a PromQL expression selects (strings, matchers, ranges and grouping removed)."""
    expr = re.sub(r'"(?:[^"\\]|\\.)*"', "", expr)
    expr = re.sub(r"\{[^}]*\}|\[[^\]]*\]", "", expr)
    expr = re.sub(r"\b(?:by|without|on|ignoring|group_left|group_right)\s*\([^)]*\)", "", expr)
    names = set()
    for match in re.finditer(r"(?<![\w.])[A-Za-z_:][\w:]*", expr):
        calls = expr[match.end():].lstrip().startswith("(")
        if not calls and match.group().lower() not in NOT_METRICS:
            names.add(match.group())
    return names


def family(name: str, known: set[str]) -> str:
    """A histogram's ``_bucket``/``_sum``/``_count`` series -> its family name."""
    base = re.sub(r"_(?:bucket|sum|count)$", "", name)
    return base if base in known else name


def test_metric_name_extraction():
    expr = 'histogram_quantile(0.95, sum by (le) (rate(coma_learner_policy_lag_versions_bucket{job="x"}[1m])))'
    assert metric_names(expr) == {"coma_learner_policy_lag_versions_bucket"}
    assert metric_names("rate(a_total[5m]) / on (job) b offset 5m") == {"a_total", "b"}


def test_dashboard_queries_only_real_metrics():
    known = set(METRIC_NAMES["learner"]) | set(METRIC_NAMES["worker"])
    panels = dashboard_panels()
    assert len({p["id"] for p in panels}) == len(panels)
    for expr in dashboard_exprs():
        names = {family(n, known) for n in metric_names(expr)}
        assert names and names <= known, f"{expr}: unknown {sorted(names - known)}"


def test_dashboard_covers_the_essentials():
    used = " ".join(dashboard_exprs())
    for needle in ("rate(coma_learner_env_steps_trained_total", "rate(coma_learner_env_steps_received_total",
                   "coma_learner_test_win_ratio", "coma_learner_rolling_win_ratio",
                   "histogram_quantile(0.5, sum by (le) (rate(coma_learner_policy_lag_versions_bucket",
                   "histogram_quantile(0.95, sum by (le) (rate(coma_learner_policy_lag_versions_bucket",
                   "coma_learner_intake_episodes", "coma_learner_workers_connected",
                   "rate(coma_learner_busy_seconds_total", "rate(coma_learner_bad_messages_total"):
        assert needle in used, needle


def test_promtool_parses_the_dashboard_queries(tmp_path):
    binary = require_binary("promtool")
    rules = [{"record": f"coma:dashboard:{i}", "expr": expr} for i, expr in enumerate(dashboard_exprs())]
    path = tmp_path / "rules.yml"
    path.write_text(yaml.safe_dump({"groups": [{"name": "dashboard", "rules": rules}]}))
    run = subprocess.run([binary, "check", "rules", str(path)], capture_output=True, text=True, timeout=30)
    assert run.returncode == 0, run.stdout + run.stderr
