"""docker/: the image, the compose files (one host, GPU override, Swarm stack), Prometheus and Grafana.

No Docker engine is needed: docker-compose validates the files, every daemon command line is parsed
with the daemons' own argument parsers and config loader, promtool checks the Prometheus config and
the dashboard's PromQL, and the rest is explicit assertions on what each recipe must (not) do:
no learner ZMQ port published off loopback, CURVE on, `--resume auto`, real health probes, limits.
The helpers at the top (parse_daemon, the learner/worker checks) are shared with test_kubernetes.py
and test_systemd.py.
"""

from __future__ import annotations

import fnmatch
import importlib
import json
import os
import re
import shlex
import subprocess
from argparse import Namespace
from dataclasses import dataclass
from pathlib import Path

import pytest
import tomllib
import yaml

from coma_dist.config import ClusterConfig, Config, resume_argv, split_overrides
from coma_dist.loader import load_config
from coma_dist.metrics import METRIC_NAMES
from tests.helpers.prometheus import require_binary

REPO = Path(__file__).resolve().parents[2]
DOCKER = REPO / "docker"
DOCKERFILE = DOCKER / "Dockerfile"
COMPOSE = DOCKER / "docker-compose.yml"
GPU_COMPOSE = DOCKER / "docker-compose.gpu.yml"
CHECK_COMPOSE = DOCKER / "docker-compose.check.yml"
STACK = DOCKER / "docker-stack.yml"
PROMETHEUS_YML = DOCKER / "prometheus.yml"
ALERTS_YML = DOCKER / "alerts.yml"
DASHBOARD = DOCKER / "grafana" / "dashboards" / "coma.json"
PARSERS = {"coma-learner": "coma_dist.learner.cli", "coma-worker": "coma_dist.workers.cli"}
LEARNER_ZMQ_PORTS = {5555, 5556, 5557}
LOOPBACK = {"127.0.0.1", "localhost", "::1", "[::1]"}
COMA_UID = 10001
COMPOSE_ENV = dict(os.environ)
NOT_METRICS = {
    "by",
    "without",
    "on",
    "ignoring",
    "group_left",
    "group_right",
    "bool",
    "and",
    "or",
    "unless",
    "offset",
    "le",
    "inf",
    "nan",
}


# ------------------------------------------------------------------ daemon command lines (shared)


@dataclass
class Daemon:
    """One coma daemon command line, parsed the way the daemon will parse it."""

    service: str
    program: str  # coma-learner or coma-worker
    args: Namespace
    overrides: list[str]

    def config(self) -> Config:
        """The learner's whole config, built as ``coma_dist.learner.cli.main`` builds it (ConfigError when invalid)."""
        assert self.program == "coma-learner"
        from coma_dist.learner.cli import flag_overrides

        path = self.args.config
        return load_config(REPO / path if path else None, [*self.overrides, *flag_overrides(self.args)])

    def cluster(self) -> ClusterConfig:
        return self.config().cluster


def parse_daemon(service: str, argv: list[str]) -> Daemon:
    """Parse with the daemon's own parser: nothing unknown may remain except ``key=value`` overrides."""
    program = Path(argv[0]).name
    assert program in PARSERS, f"{service}: {argv[0]} is not a coma daemon"
    parser = importlib.import_module(PARSERS[program]).build_parser()
    rest = resume_argv(argv[1:]) if program == "coma-learner" else argv[1:]
    args, unknown = parser.parse_known_args(rest)
    more, left = split_overrides(unknown)
    assert left == [], f"{service}: unknown arguments {left}"
    return Daemon(service, program, args, list(getattr(args, "overrides", None) or []) + more)


def command_argv(command: str | list[str] | None) -> list[str]:
    if not command:
        return []
    return shlex.split(command) if isinstance(command, str) else [str(a) for a in command]


def service_daemons(services: dict) -> dict[str, Daemon]:
    """{program: Daemon} for the services that run a coma daemon; exactly one learner and one worker service."""
    found: dict[str, Daemon] = {}
    for name, service in services.items():
        argv = command_argv(service.get("command"))
        if argv and Path(argv[0]).name in PARSERS:
            daemon = parse_daemon(name, argv)
            assert daemon.program not in found, f"two {daemon.program} services"
            found[daemon.program] = daemon
    assert set(found) == set(PARSERS), "a recipe runs one learner and one (scalable) worker service"
    return found


def check_learner(daemon: Daemon, service: bool = True) -> ClusterConfig:
    """What every recipe's learner must do: resume automatically, CURVE on when reachable, metrics on.

    ``service``: run by a restart policy, so it also names its run directory and sizes its torch threads
    to the container's or unit's CPU share (a learner started by hand may default both).
    """
    assert daemon.args.resume == "auto", f"{daemon.service}: the learner must run with --resume auto"
    cluster = daemon.cluster()
    assert cluster.curve and not cluster.insecure, f"{daemon.service}: CURVE must be on (and --insecure off)"
    assert cluster.keys_dir or (cluster.server_key_file and cluster.allowed_keys)
    assert cluster.metrics_port > 0, f"{daemon.service}: metrics (and /healthz, /readyz) must be on"
    if service:
        assert cluster.learner_threads > 0, f"{daemon.service}: give the learner --threads to match its CPU share"
        assert daemon.args.run_dir, f"{daemon.service}: name the run directory (it must survive restarts)"
    return cluster


def check_worker(daemon: Daemon) -> None:
    """What every recipe's worker must do: CURVE on, metrics on, no fixed seed, valid flag combinations."""
    args = daemon.args
    assert args.keys_dir or (args.client_key and args.server_key), f"{daemon.service}: the worker needs CURVE keys"
    assert not (args.client_name and args.client_key)
    assert not args.client_name or args.keys_dir
    assert args.metrics_port > 0, f"{daemon.service}: metrics (and /healthz, /readyz) must be on"
    assert args.seed is None, f"{daemon.service}: leave --seed out; the learner hands out distinct seeds"
    assert args.threads >= 1 and args.envs >= 0


def worker_ports(daemon: Daemon) -> dict[str, int]:
    return {key: getattr(daemon.args, key) for key in ("episode_port", "param_port", "control_port")}


def learner_ports(cluster: ClusterConfig) -> dict[str, int]:
    return {key: getattr(cluster, key) for key in ("episode_port", "param_port", "control_port")}


def parse_health(argv: list[str]) -> Namespace:
    """``coma health ...`` parsed with the `coma` command's own parser."""
    from coma_dist.cli import build_parser

    assert Path(argv[0]).name == "coma" and argv[1] == "health", argv
    return build_parser().parse_args(argv[1:])


def is_loopback(host: str | None) -> bool:
    return host in LOOPBACK or bool(host and host.startswith("127."))


# ------------------------------------------------------------------ compose helpers


def container_ports(spec: str) -> list[int]:
    """``"5555-5557"`` or ``"9100/tcp"`` -> the ports it names."""
    first, _, last = spec.split("/", 1)[0].partition("-")
    return list(range(int(first), int(last or first) + 1))


def published(service: dict) -> dict[int, tuple[str | None, int]]:
    """``ports`` entries, short (``[ip:]host:container[/proto]``, ranges too) or long -> {container: (ip, host)}."""
    mapping: dict[int, tuple[str | None, int]] = {}
    for entry in service.get("ports", []):
        if isinstance(entry, dict):
            mapping[int(entry["target"])] = (entry.get("host_ip"), int(entry.get("published", entry["target"])))
            continue
        parts = str(entry).split(":")
        inner = container_ports(parts[-1])
        outer = container_ports(parts[-2]) if len(parts) > 1 else inner
        ip = parts[0] if len(parts) == 3 else None
        mapping.update({c: (ip, h) for c, h in zip(inner, outer, strict=True)})
    return mapping


def exposed(service: dict) -> set[int]:
    return {p for spec in service.get("expose", []) for p in container_ports(str(spec))} | set(published(service))


def mounts(service: dict) -> dict[str, tuple[str, str]]:
    """Short-syntax volumes as {container path: (source, mode)}."""
    out = {}
    for volume in service.get("volumes", []):
        source, target, *mode = str(volume).split(":")
        out[target] = (source, mode[0] if mode else "rw")
    return out


def bind_mounts(service: dict, base: Path) -> dict[str, Path]:
    return {
        target: (base / source).resolve() for target, (source, _) in mounts(service).items() if source.startswith(".")
    }


def compose_config(*files: Path, env: dict | None = None) -> subprocess.CompletedProcess:
    binary = require_binary("docker-compose")
    argv = [binary]
    for path in files:
        argv += ["-f", str(path)]
    return subprocess.run(
        [*argv, "config"], capture_output=True, text=True, timeout=60, cwd=REPO, env=COMPOSE_ENV if env is None else env
    )


@pytest.fixture(scope="module")
def compose() -> dict:
    return yaml.safe_load(COMPOSE.read_text())


@pytest.fixture(scope="module")
def gpu_merged() -> dict:
    """docker-compose.yml with the GPU override, merged by docker-compose itself."""
    run = compose_config(COMPOSE, GPU_COMPOSE)
    assert run.returncode == 0, run.stderr
    return yaml.safe_load(run.stdout)


@pytest.fixture(scope="module")
def stack() -> dict:
    return yaml.safe_load(STACK.read_text())


@pytest.fixture(scope="module")
def daemons(compose) -> dict[str, Daemon]:
    return service_daemons(compose["services"])


@pytest.fixture(scope="module")
def stack_daemons(stack) -> dict[str, Daemon]:
    return service_daemons(stack["services"])


# ------------------------------------------------------------------ every compose file


@pytest.mark.parametrize(
    "files",
    [(COMPOSE,), (COMPOSE, GPU_COMPOSE), (COMPOSE, CHECK_COMPOSE), (STACK,)],
    ids=["compose", "compose+gpu", "compose+check", "stack"],
)
def test_docker_compose_accepts_the_file(files):
    run = compose_config(*files)
    assert run.returncode == 0, run.stderr


def test_compose_config_shows_no_grafana_password():
    """Before: GF_SECURITY_ADMIN_PASSWORD from the environment, printed by `docker-compose config`."""
    run = compose_config(COMPOSE, env={**COMPOSE_ENV, "GRAFANA_ADMIN_PASSWORD": "a-password-nobody-sees"})
    assert run.returncode == 0 and "a-password-nobody-sees" not in run.stdout
    assert "GF_SECURITY_ADMIN_PASSWORD:" not in run.stdout


def recipes(compose: dict, gpu_merged: dict, stack: dict) -> dict[str, dict]:
    return {"compose": compose, "compose+gpu": gpu_merged, "stack": stack}


def test_every_daemon_command_parses_and_is_safe(compose, gpu_merged, stack):
    for name, recipe in recipes(compose, gpu_merged, stack).items():
        found = service_daemons(recipe["services"])
        cluster = check_learner(found["coma-learner"])
        check_worker(found["coma-worker"])
        assert cluster.host in ("0.0.0.0", "*"), f"{name}: the learner must be reachable from the workers"
        assert cluster.metrics_host == "0.0.0.0", f"{name}: Prometheus scrapes the learner from another container"
        assert found["coma-worker"].args.metrics_bind == "0.0.0.0", name


def test_the_gpu_override_runs_the_learner_on_a_cuda_image_with_a_gpu(gpu_merged, compose):
    learner = gpu_merged["services"]["learner"]
    assert service_daemons(gpu_merged["services"])["coma-learner"].config().device == "cuda"
    assert learner["image"] != compose["services"]["learner"]["image"], "the CUDA image needs a tag of its own"
    assert learner["build"]["args"]["TORCH_INDEX"] != dockerfile_args()["TORCH_INDEX"]
    devices = learner["deploy"]["resources"]["reservations"]["devices"]
    assert devices == [{"driver": "nvidia", "count": 1, "capabilities": ["gpu"]}]
    assert gpu_merged["services"]["worker"]["image"] == compose["services"]["worker"]["image"]  # workers stay CPU


def test_worker_connects_to_the_learner_service(compose, gpu_merged, stack):
    for name, recipe in recipes(compose, gpu_merged, stack).items():
        found = service_daemons(recipe["services"])
        learner, worker = found["coma-learner"], found["coma-worker"]
        assert worker.args.learner == learner.service, name
        assert worker_ports(worker) == learner_ports(learner.cluster()), name


def test_no_recipe_publishes_a_learner_zmq_port_off_loopback(compose, gpu_merged, stack):
    for name, recipe in recipes(compose, gpu_merged, stack).items():
        for service_name, service in recipe["services"].items():
            for port, (ip, _) in published(service).items():
                if port in LEARNER_ZMQ_PORTS:
                    assert name != "stack" and is_loopback(ip), f"{name}/{service_name} publishes {port} on {ip}"
    # one host: nothing at all leaves loopback
    for service_name, service in compose["services"].items():
        for port, (ip, _) in published(service).items():
            assert is_loopback(ip), f"compose/{service_name} publishes {port} off loopback"


def merged_services(*files: Path) -> dict:
    run = compose_config(*files)
    assert run.returncode == 0, run.stderr
    return yaml.safe_load(run.stdout)["services"]


def test_the_deploy_check_changes_only_the_images_and_the_learners_size():
    """scripts/check_deploy.sh runs this very stack: its override may swap what no registry gives, nothing else."""
    base, check = merged_services(COMPOSE), merged_services(COMPOSE, CHECK_COMPOSE)
    assert set(check) == set(base)
    allowed = {"learner": {"image", "command", "cpus"}, "worker": {"image", "command"}, "prometheus": {"image"}}
    for name, service in check.items():
        for merged in (service, base[name]):
            merged["volumes"] = sorted(merged.get("volumes", []))  # docker-compose merges them in another order
        changed = {key for key in service.keys() | base[name].keys() if service.get(key) != base[name].get(key)}
        assert changed <= allowed.get(name, {"image"}), f"{name}: {changed}"
    assert check["prometheus"]["image"] != base["prometheus"]["image"]
    assert len({check[name]["image"] for name in ("keys", "learner", "worker")}) == 1
    learner, base_learner = (service_daemons(s)["coma-learner"] for s in (check, base))
    cluster = check_learner(learner)
    assert float(check["learner"]["cpus"]) == cluster.learner_threads == 1, "one thread beside two 1-core workers"
    assert {o.partition("=")[0] for o in learner.overrides} == {"t_max"}
    assert learner.config().t_max == base_learner.config().t_max == 1_000_000, "the default trains 3m to its end"
    assert learner.config().run_dir == base_learner.config().run_dir and learner.args.resume == "auto"
    worker, base_worker = (service_daemons(s)["coma-worker"] for s in (check, base))
    check_worker(worker)
    assert worker.args.envs * 2 == learner.config().env.n_envs and base_worker.args.envs == 0
    assert {**vars(worker.args), "envs": 0} == vars(base_worker.args), "only the battles per worker differ"


# ------------------------------------------------------------------ docker-compose.yml (one host)


def test_compose_learner_ports_are_exposed_not_published(compose, daemons):
    learner = compose["services"][daemons["coma-learner"].service]
    cluster = daemons["coma-learner"].cluster()
    assert {*learner_ports(cluster).values(), cluster.metrics_port} <= exposed(learner)
    assert not set(published(learner)) & LEARNER_ZMQ_PORTS
    assert mounts(learner)["/runs"] == ("runs", "rw")
    assert daemons["coma-learner"].config().run_dir.startswith("/runs/"), "the run directory is on the volume"


def test_compose_worker_service_can_scale(compose, daemons):
    worker = compose["services"][daemons["coma-worker"].service]
    assert "container_name" not in worker and "ports" not in worker
    assert daemons["coma-worker"].args.metrics_port in exposed(worker)


KEY_STEPS = [
    "(test -f /keys/server.key_secret || coma keys /keys --clients worker)",
    "mkdir -p /worker-keys/clients",
    "cp -p /keys/server.key /worker-keys/",
    "cp -p /keys/clients/worker.key /keys/clients/worker.key_secret /worker-keys/clients/",
]


def test_compose_makes_the_keys_once_as_the_container_user_and_gives_workers_no_server_secret(compose, daemons):
    from coma_dist.cli import build_parser

    keys = compose["services"]["keys"]
    assert keys["user"] == f"{COMA_UID}:{COMA_UID}"
    script = command_argv(keys["command"])
    assert keys["entrypoint"] == ["/bin/sh", "-c"] and len(script) == 1
    steps = script[0].split(" && ")
    assert steps[:4] == KEY_STEPS, "make keys only when there are none, then copy a worker's share"
    make = steps[0].strip("()").partition("||")[2]
    made = build_parser().parse_args(shlex.split(make)[1:])
    assert shlex.split(make)[0] == "coma" and made.command == "keys" and not made.force
    assert mounts(keys)[made.dir] == ("keys", "rw") and mounts(keys)["/worker-keys"] == ("worker-keys", "rw")
    learner, worker = daemons["coma-learner"], daemons["coma-worker"]
    learner_mounts = mounts(compose["services"][learner.service])
    worker_mounts = mounts(compose["services"][worker.service])
    assert learner_mounts[learner.args.keys_dir] == ("keys", "ro"), "the learner reads the key set read-only"
    assert worker_mounts[worker.args.keys_dir] == ("worker-keys", "ro")
    assert "keys" not in {source for source, _ in worker_mounts.values()}, "no worker mounts the server secret"
    for daemon in (learner, worker):
        assert compose["services"][daemon.service]["depends_on"]["keys"] == {
            "condition": "service_completed_successfully"
        }
    assert learner.args.keys_dir == made.dir and worker.args.client_name in made.clients
    assert {"keys", "worker-keys", "grafana-secret"} <= set(compose["volumes"])
    # the image makes the volumes' mount points the container user's, so new volumes are too
    assert re.search(r"mkdir -p /runs /keys /worker-keys /grafana-secret", DOCKERFILE.read_text())


def test_compose_healthchecks_use_coma_health_on_the_metrics_ports(compose, daemons):
    learner, worker = daemons["coma-learner"], daemons["coma-worker"]
    for daemon, port, ready in (
        (learner, learner.cluster().metrics_port, True),
        (worker, worker.args.metrics_port, False),
    ):
        service = compose["services"][daemon.service]
        test = service["healthcheck"]["test"]
        assert test[0] == "CMD"
        probe = parse_health(test[1:])
        assert probe.port == port and probe.host == "127.0.0.1" and probe.ready is ready, daemon.service
        assert service["environment"]["COMA_HEALTH_PORT"] == str(port)  # the image's own HEALTHCHECK agrees
    # the workers wait for a ready learner
    assert compose["services"][worker.service]["depends_on"][learner.service] == {"condition": "service_healthy"}


# Both restart after a failure only: exit 0 is a finished run (or a clean stop of the learner). A worker waits
# through learner stops and restarts by itself (workers/worker.py exits 0 only on the goodbye of a finished run).
RESTART = {"coma-learner": "on-failure", "coma-worker": "on-failure"}
SWARM_RESTART = {"coma-learner": "on-failure", "coma-worker": "on-failure"}


def test_compose_restart_policies_and_limits(compose, daemons):
    for daemon in daemons.values():
        service = compose["services"][daemon.service]
        assert service["restart"] == RESTART[daemon.program], daemon.service
        threads = daemon.cluster().learner_threads if daemon.program == "coma-learner" else daemon.args.threads
        assert float(service["cpus"]) == threads, f"{daemon.service}: --threads must match the CPU limit"
        assert service["mem_limit"]
    for name, service in compose["services"].items():
        if name != "keys":
            assert service.get("cpus") and service.get("mem_limit"), name
            assert "healthcheck" in service, name


def test_compose_grafana_reads_a_generated_password_from_a_file_and_has_no_anonymous_admin(compose):
    grafana, keys = compose["services"]["grafana"], compose["services"]["keys"]
    env = grafana["environment"]
    assert env["GF_SECURITY_ADMIN_PASSWORD__FILE"] == "/grafana-secret/admin_password"
    assert "GF_SECURITY_ADMIN_PASSWORD" not in env
    assert mounts(grafana)["/grafana-secret"] == ("grafana-secret", "ro")
    made = command_argv(keys["command"])[0].split(" && ")[-1]
    assert made.startswith("(test -f /grafana-secret/admin_password") and "secrets.token_urlsafe" in made
    assert grafana["depends_on"]["keys"] == {"condition": "service_completed_successfully"}
    check_grafana_env(env)


def check_grafana_env(env: dict) -> None:
    """Anonymous access off, or Viewer only; never an admin role or a default password."""
    anonymous = str(env.get("GF_AUTH_ANONYMOUS_ENABLED", "false")).lower() == "true"
    assert not anonymous or env.get("GF_AUTH_ANONYMOUS_ORG_ROLE") == "Viewer"
    assert str(env.get("GF_AUTH_ANONYMOUS_ORG_ROLE", "Viewer")) != "Admin"
    assert env.get("GF_SECURITY_ADMIN_PASSWORD") not in ("admin", "")
    assert str(env.get("GF_USERS_ALLOW_SIGN_UP", "false")).lower() == "false"


# ------------------------------------------------------------------ docker-stack.yml (Swarm)


def test_stack_uses_encrypted_overlay_networks_only(stack, stack_daemons):
    for name, network in stack["networks"].items():
        assert network["driver"] == "overlay" and network["driver_opts"]["encrypted"] == "true", name
    for daemon in stack_daemons.values():
        assert stack["services"][daemon.service]["networks"] == ["coma"]


def test_stack_publishes_only_grafana(stack):
    text = STACK.read_text()
    assert "127.0.0.1:" not in text, "Swarm ignores host IPs in published ports"
    ports = {name: published(service) for name, service in stack["services"].items() if "ports" in service}
    assert ports == {"grafana": {3000: (None, 3000)}}


def secret_files(service: dict, uid: str) -> dict[str, str]:
    """{path in the container: secret name}, checking the long syntax: owned by ``uid``, mode 0400."""
    out = {}
    for entry in service["secrets"]:
        assert isinstance(entry, dict), "long syntax: uid, gid and mode"
        assert entry["uid"] == uid and entry["mode"] == 0o400, entry
        out[f"/run/secrets/{entry.get('target', entry['source'])}"] = entry["source"]
    return out


def test_stack_turns_curve_on_with_docker_secrets(stack, stack_daemons):
    learner, worker = stack_daemons["coma-learner"], stack_daemons["coma-worker"]
    cluster = learner.cluster()
    learner_secrets = secret_files(stack["services"][learner.service], str(COMA_UID))
    assert learner_secrets == {
        cluster.server_key_file: "coma_server_key_secret",
        cluster.allowed_keys: "coma_allowed_keys",
    }
    worker_secrets = secret_files(stack["services"][worker.service], str(COMA_UID))
    assert worker_secrets == {worker.args.server_key: "coma_server_key", worker.args.client_key: "coma_client_key"}
    assert not cluster.keys_dir and not worker.args.keys_dir
    for name in (*learner_secrets.values(), *worker_secrets.values(), "grafana_admin_password"):
        assert stack["secrets"][name] == {"external": True}, "secrets are made with `docker secret create`"


def test_stack_deploy_settings(stack, stack_daemons):
    learner, worker = stack_daemons["coma-learner"], stack_daemons["coma-worker"]
    for daemon in (learner, worker):
        service = stack["services"][daemon.service]
        assert "build" not in service and not service["image"].endswith(":latest")
        deploy = service["deploy"]
        assert deploy["restart_policy"]["condition"] == SWARM_RESTART[daemon.program], daemon.service
        threads = daemon.cluster().learner_threads if daemon is learner else daemon.args.threads
        assert float(deploy["resources"]["limits"]["cpus"]) == threads, daemon.service
        assert deploy["resources"]["limits"]["memory"]
        probe = parse_health(service["healthcheck"]["test"][1:])
        port = learner.cluster().metrics_port if daemon is learner else worker.args.metrics_port
        assert probe.port == port and not probe.ready, "Swarm replaces unhealthy tasks: liveness only"
        assert service["environment"]["COMA_HEALTH_PORT"] == str(port)
    deploy = stack["services"][learner.service]["deploy"]
    assert deploy["replicas"] == 1 and deploy["placement"]["constraints"]
    assert stack["services"][worker.service]["deploy"]["replicas"] >= 1


def test_stack_grafana_password_comes_from_a_secret(stack):
    grafana = stack["services"]["grafana"]
    env = grafana["environment"]
    assert "GF_SECURITY_ADMIN_PASSWORD" not in env
    assert env["GF_SECURITY_ADMIN_PASSWORD__FILE"] == "/run/secrets/grafana_admin_password"
    assert [s["source"] for s in grafana["secrets"]] == ["grafana_admin_password"]
    check_grafana_env(env)


def test_stack_ships_the_same_prometheus_and_grafana_files(stack, compose):
    configs = {name: (DOCKER / spec["file"]).resolve() for name, spec in stack["configs"].items()}
    for name in ("prometheus", "grafana"):
        targets = {c["target"]: configs[c["source"]] for c in stack["services"][name]["configs"]}
        assert all(path.is_file() for path in targets.values()), targets
        for target, source in bind_mounts(compose["services"][name], COMPOSE.parent).items():
            if source.is_file():
                assert targets[target] == source, target
            else:  # a folder in compose: each of its files is a config in the stack
                for path in source.rglob("*"):
                    if path.is_file():
                        assert targets[f"{target}/{path.relative_to(source)}"] == path


# ------------------------------------------------------------------ Prometheus and Grafana


def test_prometheus_scrapes_the_daemons_metrics_ports(compose, daemons, stack, stack_daemons):
    config = yaml.safe_load(PROMETHEUS_YML.read_text())
    assert config["global"]["scrape_interval"] == "5s"
    static = {t for job in config["scrape_configs"] for sc in job.get("static_configs", []) for t in sc["targets"]}
    dns = [sd for job in config["scrape_configs"] for sd in job.get("dns_sd_configs", [])]
    for found in (daemons, stack_daemons):
        learner, worker = found["coma-learner"], found["coma-worker"]
        assert static == {f"{learner.service}:{learner.cluster().metrics_port}"}
        # Swarm names a service's tasks tasks.NAME; compose gives its worker containers the same alias
        assert [(sd["names"], sd["type"], sd["port"]) for sd in dns] == [
            ([f"tasks.{worker.service}"], "A", worker.args.metrics_port)
        ]
    worker = compose["services"][daemons["coma-worker"].service]
    assert f"tasks.{daemons['coma-worker'].service}" in worker["networks"]["default"]["aliases"]


def test_prometheus_loads_the_alert_rules(compose):
    config = yaml.safe_load(PROMETHEUS_YML.read_text())
    assert config["rule_files"] == ["alerts.yml"]  # beside prometheus.yml, here and in the containers
    prometheus = compose["services"]["prometheus"]
    assert prometheus["image"].startswith("prom/prometheus")
    bound = bind_mounts(prometheus, COMPOSE.parent)
    assert bound["/etc/prometheus/prometheus.yml"] == PROMETHEUS_YML
    assert bound["/etc/prometheus/alerts.yml"] == ALERTS_YML
    assert published(prometheus) == {9090: ("127.0.0.1", 9090)}


def test_promtool_accepts_the_config():
    binary = require_binary("promtool")
    run = subprocess.run([binary, "check", "config", str(PROMETHEUS_YML)], capture_output=True, text=True, timeout=30)
    assert run.returncode == 0, run.stdout + run.stderr


def test_grafana_provisioning_points_at_prometheus_and_the_dashboards(compose):
    grafana = compose["services"]["grafana"]
    assert grafana["image"].startswith("grafana/grafana")
    assert published(grafana) == {3000: ("127.0.0.1", 3000)}
    bound = bind_mounts(grafana, COMPOSE.parent)
    provisioning = bound["/etc/grafana/provisioning"]
    assert provisioning == DOCKER / "grafana" / "provisioning"
    source = yaml.safe_load((provisioning / "datasources" / "prometheus.yml").read_text())["datasources"][0]
    assert source["url"] == "http://prometheus:9090" and source["type"] == "prometheus"
    provider = yaml.safe_load((provisioning / "dashboards" / "dashboards.yml").read_text())["providers"][0]
    assert bound[provider["options"]["path"]] == DASHBOARD.parent
    uids = {t["datasource"]["uid"] for p in dashboard_panels() for t in p["targets"]} | {
        p["datasource"]["uid"] for p in dashboard_panels()
    }
    assert uids == {source["uid"]}


# ------------------------------------------------------------------ the image


def dockerfile_instructions() -> list[tuple[str, str]]:
    """(INSTRUCTION, arguments) in order, continuation lines joined, comments dropped."""
    lines, current = [], ""
    for raw in DOCKERFILE.read_text().splitlines():
        if not current and (not raw.strip() or raw.lstrip().startswith("#")):
            continue
        current += raw.rstrip()
        if current.endswith("\\"):
            current = current[:-1] + " "
            continue
        word, _, rest = current.strip().partition(" ")
        lines.append((word.upper(), rest.strip()))
        current = ""
    return lines


def dockerfile_args() -> dict[str, str]:
    return dict(arg.split("=", 1) for word, arg in dockerfile_instructions() if word == "ARG")


def first(word: str, needle: str = "") -> int:
    for i, (w, rest) in enumerate(dockerfile_instructions()):
        if w == word and needle in rest:
            return i
    raise AssertionError(f"no {word} {needle!r} in the Dockerfile")


def test_dockerfile_installs_cpu_torch_by_default_and_can_build_cuda():
    assert dockerfile_args()["TORCH_INDEX"] == "https://download.pytorch.org/whl/cpu"
    install = dockerfile_instructions()[first("RUN", "torch==")][1]
    assert install == 'pip install --index-url "${TORCH_INDEX}" "torch==2.13.0"'


def test_the_image_installs_exact_versions_that_meet_pyproject_on_a_fixed_base():
    """Before: the >= ranges of pyproject.toml on a floating base tag, so a rebuild of a release was another image."""
    from packaging.requirements import Requirement

    assert re.fullmatch(r"python:3\.11\.\d+-slim-bookworm", dockerfile_args()["BASE_IMAGE"])
    assert dockerfile_instructions()[0] == ("ARG", f"BASE_IMAGE={dockerfile_args()['BASE_IMAGE']}")
    install = dockerfile_instructions()[first("RUN", "requirements.txt")][1]
    assert "pip install -c /tmp/src/constraints.txt -r /tmp/requirements.txt" in install
    lines = (DOCKER / "constraints.txt").read_text().splitlines()
    pins = dict(line.split("==") for line in lines if line and not line.startswith("#"))
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    for text in project["dependencies"] + project["optional-dependencies"]["viz"]:
        req = Requirement(text)
        if req.name == "torch":
            continue  # pinned in the Dockerfile, from its own index
        assert req.name in pins and req.specifier.contains(pins[req.name]), f"{req} not pinned in constraints.txt"


def test_dockerfile_layers_dependencies_before_the_code():
    deps = first("RUN", "/tmp/requirements.txt")
    assert first("COPY", "pyproject.toml") < deps < first("COPY", "coma_dist")
    install = first("RUN", "pip install --no-deps /tmp/src")
    assert install > first("COPY", "learner") and "rm -rf /tmp/src" in dockerfile_instructions()[install][1]
    for word, rest in dockerfile_instructions()[: first("COPY", "coma_dist")]:
        assert not (word == "COPY" and rest.split()[0] in ("coma_dist", "workers", "learner", "."))


def test_dockerfile_compiles_the_numba_cache_as_the_runtime_user():
    steps = dockerfile_instructions()
    useradd = first("RUN", "useradd")
    assert f"--uid {COMA_UID}" in steps[useradd][1] and f"--gid {COMA_UID}" in steps[useradd][1]
    cache = re.search(r"NUMBA_CACHE_DIR=(\S+)", steps[first("ENV", "NUMBA_CACHE_DIR")][1]).group(1)
    assert "chown coma:coma" in steps[useradd][1] and "${NUMBA_CACHE_DIR}" in steps[useradd][1]
    assert cache.startswith("/var/cache/")
    precompile = first("RUN", "BatchedSim")
    users = [(i, rest) for i, (w, rest) in enumerate(steps) if w == "USER"]
    assert useradd < users[0][0] < precompile and users[-1][1] == "coma", "compile as `coma`, run as `coma`"


def test_dockerfile_healthcheck_uses_coma_health():
    steps = dockerfile_instructions()
    check = steps[first("HEALTHCHECK")][1]
    command = check.split(" CMD ", 1)[1]
    argv = [a.replace('"${COMA_HEALTH_PORT}"', "9100") for a in command.split()]
    assert parse_health(argv).port == 9100
    env = steps[first("ENV", "COMA_HEALTH_PORT")][1]
    assert "COMA_HEALTH_PORT=9100" in env


def test_dockerfile_default_command_is_a_safe_learner():
    steps = dockerfile_instructions()
    daemon = parse_daemon("Dockerfile", json.loads(steps[first("CMD")][1]))
    cluster = daemon.cluster()  # no --threads: the learner sizes itself to the container's cores
    assert daemon.args.resume == "auto" and cluster.curve and not cluster.insecure and cluster.keys_dir
    assert cluster.metrics_host == "0.0.0.0" and cluster.metrics_port == 9100 and daemon.args.run_dir
    exposed_ports = {int(p) for w, rest in steps if w == "EXPOSE" for p in rest.split()}
    assert {*learner_ports(cluster).values(), cluster.metrics_port, 9101} <= exposed_ports


def test_dockerignore_keeps_secrets_and_local_state_out_but_not_the_sources():
    patterns = [
        line.strip()
        for line in (REPO / ".dockerignore").read_text().splitlines()
        if line.strip() and not line.startswith("#")
    ]
    for needed in (
        ".git",
        ".venv*",
        "runs/",
        "**/__pycache__",
        "*.egg-info",
        "docs/",
        "bench/",
        "keys/",
        "**/*.key_secret",
    ):
        assert needed in patterns, needed

    def matches(path: str, pattern: str) -> bool:
        bare = pattern.rstrip("/")
        if fnmatch.fnmatch(path, bare) or path.startswith(bare + "/"):
            return True
        return bare.startswith("**/") and fnmatch.fnmatch(Path(path).name, bare[3:])

    def ignored(path: str) -> bool:
        """Docker's rule: the last pattern that matches decides; a '!' pattern lets a path back in."""
        verdict = False
        for pattern in patterns:
            if matches(path, pattern.removeprefix("!")):
                verdict = not pattern.startswith("!")
        return verdict

    assert ignored("docker/prometheus.yml") and not ignored("docker/constraints.txt")

    for word, rest in dockerfile_instructions():
        if word == "COPY":
            for source in rest.split()[:-1]:
                assert not ignored(source), f"COPY {source} is excluded by .dockerignore"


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
        calls = expr[match.end() :].lstrip().startswith("(")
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
    for needle in (
        "rate(coma_learner_env_steps_trained_total",
        "rate(coma_learner_env_steps_received_total",
        "coma_learner_test_win_ratio",
        "coma_learner_rolling_win_ratio",
        "histogram_quantile(0.5, sum by (le) (rate(coma_learner_policy_lag_versions_bucket",
        "histogram_quantile(0.95, sum by (le) (rate(coma_learner_policy_lag_versions_bucket",
        "coma_learner_intake_episodes",
        "coma_learner_workers_connected",
        "rate(coma_learner_busy_seconds_total",
        "rate(coma_learner_bad_messages_total",
    ):
        assert needle in used, needle


def test_promtool_parses_the_dashboard_queries(tmp_path):
    binary = require_binary("promtool")
    rules = [{"record": f"coma:dashboard:{i}", "expr": expr} for i, expr in enumerate(dashboard_exprs())]
    path = tmp_path / "rules.yml"
    path.write_text(yaml.safe_dump({"groups": [{"name": "dashboard", "rules": rules}]}))
    run = subprocess.run([binary, "check", "rules", str(path)], capture_output=True, text=True, timeout=30)
    assert run.returncode == 0, run.stdout + run.stderr


# ------------------------------------------------------------------ docs/deploy.md


def doc_commands() -> list[list[str]]:
    """Every shell command in docs/deploy.md's bash blocks, continuations joined, sudo and VAR= prefixes dropped."""
    text = (REPO / "docs" / "deploy.md").read_text()
    commands = []
    for block in re.findall(r"```bash\n(.*?)```", text, flags=re.DOTALL):
        for line in block.replace("\\\n", " ").splitlines():
            for part in re.split(r"\s(?:&&|\|)\s", line.split(" #")[0]):
                argv = shlex.split(part.strip().strip("()"))
                while argv and (argv[0] == "sudo" or re.fullmatch(r"[A-Z_]+=\S*", argv[0])):
                    argv = argv[1:]
                if argv:
                    commands.append(argv)
    return commands


def test_deploy_doc_names_only_files_that_exist():
    text = (REPO / "docs" / "deploy.md").read_text()
    for path in set(re.findall(r"(?<![\w/])((?:docker|configs|bench)/[\w./@-]*[\w@])", text)):
        assert (REPO / path).exists() or (path.startswith("docker/k8s/keys") or "*" in path), path
    assert "../shared" not in text


def test_deploy_doc_commands_match_the_recipes(stack):
    from coma_dist.cli import build_parser

    seen = set()
    for argv in doc_commands():
        program = argv[0]
        seen.add(program)
        if program in PARSERS:
            daemon = parse_daemon("docs/deploy.md", argv)
            if program == "coma-learner":
                assert check_learner(daemon, service=False).host == "0.0.0.0"
            else:
                check_worker(daemon)
        elif program == "coma":
            build_parser().parse_args(argv[1:])
        elif program == "docker-compose":
            files = [argv[i + 1] for i, a in enumerate(argv) if a == "-f"]
            assert files and all((REPO / f).is_file() for f in files), argv
        elif argv[:3] == ["docker", "stack", "deploy"]:
            assert REPO / argv[argv.index("-c") + 1] == STACK
        elif argv[:3] == ["docker", "secret", "create"]:
            assert argv[3] in stack["secrets"], argv
        elif program == "kubectl" and "-k" in argv:
            assert REPO / argv[argv.index("-k") + 1] == DOCKER / "k8s"
        elif program == "docker" and argv[1] == "build":
            assert argv[argv.index("-f") + 1] == "docker/Dockerfile" and argv[-1] == "."
            for i, a in enumerate(argv):
                if a == "--build-arg":
                    assert argv[i + 1].split("=")[0] in dockerfile_args()
    assert {"coma", "coma-learner", "coma-worker", "docker-compose", "docker", "kubectl", "systemctl"} <= seen
    secrets = {argv[3]: argv[4] for argv in doc_commands() if argv[:3] == ["docker", "secret", "create"]}
    assert set(secrets) == set(stack["secrets"]), "the doc creates every secret the stack needs"
    made = {argv[2]: argv[argv.index("--clients") + 1 :] for argv in doc_commands() if argv[:2] == ["coma", "keys"]}
    client = made["keys"][-1]  # the last `coma keys keys` is the Swarm's set: its one pair is coma_client_key
    assert secrets["coma_client_key"] == f"keys/clients/{client}.key_secret"
    generated = yaml.safe_load((DOCKER / "k8s" / "kustomization.yaml").read_text())["secretGenerator"]
    reads = {f.split("=", 1)[1] for g in generated for f in g["files"]}
    assert {f"keys/clients/{name}.key_secret" for name in made["docker/k8s/keys"]} == {
        r for r in reads if r.startswith("keys/clients/")
    }
