"""docker/systemd/: the units verify, their ExecStart lines parse with the daemons' own parsers, and they
run the daemons as `coma`, restart them, resume, take the CURVE keys as credentials and are hardened.

ExecStart is expanded as systemd would (the unit's Environment= defaults, %d, %i, %H) before parsing.
`systemd-analyze verify` runs on copies whose binaries point at this checkout's .venv (it checks that
they exist); without systemd-analyze it skips locally and fails under CI.
"""

from __future__ import annotations

import re
import shlex
import subprocess
from pathlib import Path

import pytest

from tests.docker.test_compose import (
    DOCKER,
    REPO,
    check_learner,
    check_worker,
    is_loopback,
    parse_daemon,
)
from tests.helpers.prometheus import require_binary

UNITS = DOCKER / "systemd"
LEARNER = UNITS / "coma-learner.service"
WORKER = UNITS / "coma-worker@.service"
INSTALL_BIN = "/opt/coma-dist/.venv/bin/"
INSTANCE = "9101"
WORKER_ENV = {"COMA_LEARNER": "gpu-box"}  # what /etc/coma/worker.env must set
HARDENING = {
    "NoNewPrivileges": "yes",
    "ProtectSystem": "strict",
    "ProtectHome": "yes",
    "PrivateTmp": "yes",
    "PrivateDevices": "yes",
    "ProtectKernelTunables": "yes",
    "ProtectKernelModules": "yes",
    "ProtectControlGroups": "yes",
    "RestrictSUIDSGID": "yes",
    "LockPersonality": "yes",
    "CapabilityBoundingSet": "",
    "UMask": "0077",
}


def read_unit(path: Path) -> dict[str, list[tuple[str, str]]]:
    """{section: [(key, value), ...]}: keys may repeat (Environment=, LoadCredential=); continuations joined."""
    sections: dict[str, list[tuple[str, str]]] = {}
    current, pending = None, ""
    for raw in path.read_text().splitlines():
        line = pending + raw.strip() if pending else raw.strip()
        if line.endswith("\\"):
            pending = line[:-1] + " "
            continue
        pending = ""
        if not line or line.startswith(("#", ";")):
            continue
        if line.startswith("["):
            current = line.strip("[]")
            sections[current] = []
            continue
        key, _, value = line.partition("=")
        sections[current].append((key.strip(), value.strip()))
    return sections


def values(unit: dict, section: str, key: str) -> list[str]:
    return [v for k, v in unit[section] if k == key]


def single(unit: dict, section: str, key: str) -> str:
    (value,) = values(unit, section, key)
    return value


def credentials(unit: dict) -> dict[str, str]:
    """LoadCredential=ID:PATH -> {ID: PATH}."""
    return dict(v.split(":", 1) for v in values(unit, "Service", "LoadCredential"))


def exec_argv(unit: dict, unit_name: str, extra_env: dict | None = None) -> list[str]:
    """ExecStart expanded as systemd does: ${VAR} from Environment= (and the env file), then specifiers."""
    env = dict(v.split("=", 1) for v in values(unit, "Service", "Environment"))
    env.update(extra_env or {})
    line = single(unit, "Service", "ExecStart")
    missing = [name for name in re.findall(r"\$\{(\w+)\}", line) if name not in env]
    assert not missing, f"{unit_name}: ExecStart uses {missing}, set nowhere"
    line = re.sub(r"\$\{(\w+)\}", lambda m: env[m.group(1)], line)
    specifiers = {"d": f"/run/credentials/{unit_name}", "i": INSTANCE, "H": "rack1", "%": "%"}
    line = re.sub(r"%(.)", lambda m: specifiers[m.group(1)], line)
    return shlex.split(line)


@pytest.fixture(scope="module")
def learner_unit() -> dict:
    return read_unit(LEARNER)


@pytest.fixture(scope="module")
def worker_unit() -> dict:
    return read_unit(WORKER)


def check_common(unit: dict, restart: str) -> None:
    service = dict(unit["Service"])
    assert service["User"] == "coma" and service["Group"] == "coma"
    assert service["Restart"] == restart and service["RestartSec"]
    assert service["RestartPreventExitStatus"] == "2", "a bad config or key (exit 2) is not retried forever"
    assert service["MemoryMax"] and service["MemoryHigh"] and int(service["TasksMax"]) > 0, "no unit runs unbounded"
    for key, value in HARDENING.items():
        assert service.get(key) == value, key
    assert "network-online.target" in single(unit, "Unit", "After")
    assert single(unit, "Install", "WantedBy") == "multi-user.target"
    assert single(unit, "Service", "ExecStart").startswith(INSTALL_BIN)
    env = dict(v.split("=", 1) for v in values(unit, "Service", "Environment"))
    cache = "/var/cache/" + service["CacheDirectory"]
    assert env["NUMBA_CACHE_DIR"].startswith(cache + "/"), "numba needs a writable cache (ProtectSystem=strict)"
    assert is_loopback(env["COMA_METRICS_BIND"]), "metrics are unauthenticated: loopback unless told otherwise"
    for source in credentials(unit).values():
        assert source.startswith("/etc/coma/keys/"), source


def test_learner_unit(learner_unit):
    check_common(learner_unit, "on-failure")  # exit 0: the run finished, or a clean stop
    daemon = parse_daemon("coma-learner.service", exec_argv(learner_unit, "coma-learner.service"))
    cluster = check_learner(daemon)
    credential_dir = "/run/credentials/coma-learner.service"
    assert {cluster.server_key_file, cluster.allowed_keys} == {
        f"{credential_dir}/{name}" for name in credentials(learner_unit)
    }
    run_dir = daemon.config().run_dir
    service = dict(learner_unit["Service"])
    writable = ["/var/lib/" + service["StateDirectory"], *service["ReadWritePaths"].split()]
    assert any(run_dir.startswith(path + "/") for path in writable), "the run directory must be writable"
    assert (REPO / daemon.args.config).is_file()  # read from WorkingDirectory, a checkout
    assert service["WorkingDirectory"] == "/opt/coma-dist"
    assert int(service["TimeoutStopSec"].rstrip("s")) >= 60, "time to checkpoint on SIGTERM"


def test_worker_unit(worker_unit):
    check_common(worker_unit, "always")  # after a finished run (exit 0) a worker waits for the next one
    assert dict(worker_unit["Service"])["SuccessExitStatus"] == "143"  # systemctl stop: SIGTERM, exit 143, no failure
    daemon = parse_daemon("coma-worker@.service", exec_argv(worker_unit, f"coma-worker@{INSTANCE}.service", WORKER_ENV))
    check_worker(daemon)
    credential_dir = f"/run/credentials/coma-worker@{INSTANCE}.service"
    assert {daemon.args.server_key, daemon.args.client_key} == {
        f"{credential_dir}/{name}" for name in credentials(worker_unit)
    }
    assert daemon.args.metrics_port == int(INSTANCE), "the instance is the worker's metrics port"
    assert daemon.args.learner == WORKER_ENV["COMA_LEARNER"] and daemon.args.threads == 1
    assert "/etc/coma/worker.env" in values(worker_unit, "Service", "EnvironmentFile")


def test_systemd_analyze_verifies_the_units(tmp_path):
    binary = require_binary("systemd-analyze")
    bin_dir = REPO / ".venv" / "bin"
    names = []
    for unit in (LEARNER, WORKER):
        text = unit.read_text().replace(INSTALL_BIN, f"{bin_dir}/")
        (tmp_path / unit.name).write_text(text)
        names.append(unit.name.replace("@.", f"@{INSTANCE}."))
    run = subprocess.run(
        [binary, "verify", *(str(tmp_path / n) for n in names)],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=tmp_path,
    )
    ours = [
        line
        for line in (run.stdout + run.stderr).splitlines()
        if str(tmp_path) in line or any(n.split("@")[0] in line for n in names)
    ]
    assert run.returncode == 0 and ours == [], run.stdout + run.stderr
