"""What an operator relies on when the service runs unattended across hosts, with real daemons on loopback.

Secure by default (a plaintext learner will not listen beyond loopback), refusals that are
counted and named on both ends, health probes, a learner that a restart policy brings back
with ``--resume auto``, summaries that never pass an unfinished run off as finished, and a
local cluster that exits instead of idling when no worker is left.
"""

from __future__ import annotations

import json
import shutil
import signal
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

import pytest

from coma_dist.wire.auth import load_client_keys, make_keys
from tests.helpers.daemons import SMALL, Daemons, metric_reaches, read_jsonl, wait_until

UPDATES = "coma_learner_updates_total"
CONNECTED = "coma_learner_workers_connected"
AUTH_FAILURES = "coma_learner_auth_failures_total"

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="sends POSIX signals")


def http_status(port: int, path: str) -> int:
    try:
        with urllib.request.urlopen(f"http://127.0.0.1:{port}{path}", timeout=3) as reply:
            return reply.status
    except urllib.error.HTTPError as exc:
        return exc.code


def learner_cli(d: Daemons, name: str, run_dir: Path, *args: str):
    argv = [
        sys.executable,
        "-m",
        "coma_dist.learner.cli",
        "configs/3m.yaml",
        *SMALL,
        f"run_dir={run_dir}",
        "--episode-port",
        "0",
        "--param-port",
        "0",
        "--control-port",
        "0",
        *args,
    ]
    return d.process(name, argv)


# ---------------------------------------------------------------- secure by default


def test_a_plaintext_learner_refuses_to_listen_beyond_loopback(tmp_path):
    with Daemons(tmp_path) as d:
        refused = learner_cli(d, "exposed", tmp_path / "run", "--bind", "0.0.0.0")
        assert refused.wait(60) == 2, refused.tail()
        err = refused.stderr()
        assert "refusing to bind 0.0.0.0 without CURVE" in err and "--insecure" in err and "Traceback" not in err
        assert not (tmp_path / "run" / "checkpoints").exists()  # refused before anything was written
        said_so = d.learner(name="insecure", extra=["--bind", "0.0.0.0", "--insecure"], t_max=10**7)
        assert said_so.alive() and said_so.endpoints["host"] == "0.0.0.0"


def test_metrics_and_probes_listen_on_loopback_by_default(tmp_path):
    with Daemons(tmp_path) as d:
        learner = d.learner(t_max=10**7)
        worker = d.worker(learner, metrics_port=(port := _free()))
        wait_until(
            lambda: http_status(port, "/readyz") == 200,
            60,
            "the worker in a session (ready)",
            d,
            watch=[learner, worker],
        )
        for daemon_port in (learner.endpoints["metrics_port"], port):
            assert _listeners(daemon_port) == {"127.0.0.1"}, daemon_port
            assert http_status(daemon_port, "/healthz") == 200
            assert http_status(daemon_port, "/readyz") == 200
            assert http_status(daemon_port, "/nothing") == 404
        probe = d.process("probe", [sys.executable, "-m", "coma_dist.cli", "health", "--port", str(port), "--ready"])
        assert probe.wait(30) == 0, probe.tail()
        learner.send(signal.SIGKILL)
        learner.wait(10)
        # the worker notices the silence (LIVENESS_S) and is no longer ready; still alive (healthz 200)
        wait_until(lambda: http_status(port, "/readyz") == 503, 20, "the worker unready without its learner", d)
        assert http_status(port, "/healthz") == 200
        probe = d.process("probe2", [sys.executable, "-m", "coma_dist.cli", "health", "--port", str(port), "--ready"])
        assert probe.wait(30) == 1 and "503" in probe.stderr()


def _free() -> int:
    from tests.helpers.daemons import free_port

    return free_port()


def _listeners(port: int) -> set[str]:
    """The local addresses listening on TCP ``port`` (from /proc/net/tcp, IPv4)."""
    found = set()
    for line in Path("/proc/net/tcp").read_text().splitlines()[1:]:
        local, state = line.split()[1], line.split()[3]
        addr, p = local.split(":")
        if state == "0A" and int(p, 16) == port:  # LISTEN
            found.add(".".join(str(int(addr[i : i + 2], 16)) for i in (6, 4, 2, 0)))
    return found


# ---------------------------------------------------------------- keys and refusals


@pytest.fixture
def keys(tmp_path) -> Path:
    root = tmp_path / "keys"
    make_keys(root, ["good", "revoked"])
    (root / "allowed" / "revoked.key").unlink()  # issued, then taken off the allow-list
    return root


def test_a_refused_worker_is_counted_and_named_on_both_sides(tmp_path, keys):
    revoked_key = load_client_keys(keys, "revoked").client_public.decode()
    with Daemons(tmp_path) as d:
        learner = d.learner(t_max=10**7, quiet=False, extra=["--keys-dir", str(keys)])
        before = learner.metrics()
        for reason in ("unknown_key", "plaintext", "wrong_server_key"):  # the series exist before any refusal
            assert before[f'{AUTH_FAILURES}{{reason="{reason}"}}'] == 0
        stranger = d.worker(learner, "--keys-dir", str(keys), "--client-name", "revoked", name="revoked")
        plain = d.worker(learner, name="plain")
        wait_until(
            metric_reaches(learner, AUTH_FAILURES, 1, {"reason": "unknown_key"}),
            30,
            "the revoked key counted",
            d,
            watch=[learner, stranger],
        )
        # libzmq reports a plaintext peer as a mechanism mismatch, now and then as a failed decryption
        wait_until(
            lambda: sum(learner.metric(AUTH_FAILURES, {"reason": r}) for r in ("plaintext", "wrong_server_key")) >= 1,
            30,
            "the plaintext worker counted",
            d,
            watch=[learner, plain],
        )
        wait_until(lambda: revoked_key in learner.stderr(), 10, "the learner naming the refused key", d)
        for w in (stranger, plain):
            wait_until(
                lambda w=w: "retrying" in w.stdout() + w.stderr(), 30, "a worker saying why it retries", d, watch=[w]
            )
        assert "not in its allow-list" in stranger.stdout() + stranger.stderr()
        assert revoked_key in stranger.stdout() + stranger.stderr()
        assert learner.metric(CONNECTED) == 0
        assert "CURVE handshake failed" in plain.stdout() + plain.stderr()
        lines = [line for line in learner.stderr().splitlines() if revoked_key in line]
        assert 1 <= len(lines) <= 3, lines  # rate-limited: the worker retries many times a second
        good = d.worker(learner, "--keys-dir", str(keys), "--client-name", "good", name="good")
        wait_until(
            metric_reaches(learner, UPDATES, 2), 60, "training with the allowed worker", d, watch=[learner, good]
        )


def test_a_worker_given_several_client_keys_and_no_name_exits_2_naming_the_flag(tmp_path, keys):
    with Daemons(tmp_path) as d:
        w = d.worker((1, 2, 3), "--keys-dir", str(keys), name="unsure")
        assert w.wait(30) == 2
        assert "--client-name" in w.stderr() and "good, revoked" in w.stderr() and "Traceback" not in w.stderr()


def test_keys_given_as_single_secret_files(tmp_path, keys):
    secrets = tmp_path / "run-secrets"
    secrets.mkdir()
    shutil.copy(keys / "server.key_secret", secrets / "coma_server_key_secret")
    (secrets / "coma_allowed_keys").write_text("".join(p.read_text() for p in (keys / "allowed").iterdir()))
    shutil.copy(keys / "server.key", secrets / "coma_server_key")
    shutil.copy(keys / "clients" / "good.key_secret", secrets / "coma_client_key")
    with Daemons(tmp_path) as d:
        learner = d.learner(
            t_max=10**7,
            extra=[
                "--bind",
                "127.0.0.1",
                "--server-key",
                str(secrets / "coma_server_key_secret"),
                "--allowed",
                str(secrets / "coma_allowed_keys"),
            ],
        )
        w = d.worker(
            learner, "--client-key", str(secrets / "coma_client_key"), "--server-key", str(secrets / "coma_server_key")
        )
        wait_until(
            metric_reaches(learner, UPDATES, 2), 60, "training with keys from secret files", d, watch=[learner, w]
        )


# ---------------------------------------------------------------- self-healing learner


def test_a_restart_policy_brings_the_learner_back_with_resume_auto(tmp_path):
    """A supervising loop as compose's ``restart: on-failure`` or systemd's ``Restart=on-failure``."""
    run = tmp_path / "run"
    ends = tmp_path / "ends.json"
    args = [
        "logging.checkpoint_interval=300",
        "t_max=2400",
        "--resume",
        "auto",
        "--endpoints-file",
        str(ends),
        "--quiet",
    ]
    ports = (_free(), _free(), _free())
    port_args = ["--episode-port", str(ports[0]), "--param-port", str(ports[1]), "--control-port", str(ports[2])]
    with Daemons(tmp_path) as d:
        starts, rc = 0, None
        worker = d.worker(ports, name="w")
        while rc != 0 and starts < 4:
            starts += 1
            ends.unlink(missing_ok=True)
            learner = d.process(
                f"learner{starts}",
                [
                    sys.executable,
                    "-m",
                    "coma_dist.learner.cli",
                    "configs/3m.yaml",
                    *SMALL,
                    f"run_dir={run}",
                    *args,
                    *port_args,
                ],
            )
            if starts == 1:  # kill the first one once it has a checkpoint beyond the first
                wait_until(
                    lambda: len(list((run / "checkpoints").glob("ckpt_*.pt"))) >= 1 and _newest(run) >= 600,
                    90,
                    "a checkpoint to resume",
                    d,
                    watch=[learner, worker],
                )
                killed_at = _newest(run)
                learner.send(signal.SIGKILL)
            rc = learner.wait(120)
        assert rc == 0 and starts == 2, (starts, rc)
        summary = json.loads((run / "summary.json").read_text())
        assert summary["interrupted"] is False and summary["final_evaluation"] is True
        assert summary["env_steps"] >= 2400
        trains = [r["t_env"] for r in read_jsonl(run / "metrics.jsonl") if r.get("kind") == "train"]
        assert trains == sorted(trains) and trains[0] < killed_at < trains[-1]  # continued, not from zero
        # and one more restart of a finished run is a no-op that exits 0 at once, keeping its final test
        again = d.process(
            "learner-after",
            [
                sys.executable,
                "-m",
                "coma_dist.learner.cli",
                "configs/3m.yaml",
                *SMALL,
                f"run_dir={run}",
                *args,
                *port_args,
            ],
        )
        assert again.wait(60) == 0, again.tail()
        assert json.loads((run / "summary.json").read_text())["final_win_rate"] == summary["final_win_rate"]


def _newest(run: Path) -> int:
    steps = [int(p.stem.split("_")[1]) for p in (run / "checkpoints").glob("ckpt_*.pt")]
    return max(steps, default=0)


def test_resume_auto_on_an_empty_run_dir_starts_fresh(tmp_path):
    with Daemons(tmp_path) as d:
        learner = d.learner(t_max=10**7, extra=["--resume", "auto"], run_dir=tmp_path / "new")
        assert learner.alive()
        plain = learner_cli(d, "plain-resume", tmp_path / "empty", "--resume")
        assert plain.wait(60) == 2 and "no checkpoint" in plain.stderr()


# ---------------------------------------------------------------- exits and summaries


def test_a_finished_run_resumed_without_workers_keeps_its_final_test(tmp_path):
    run = tmp_path / "run"
    with Daemons(tmp_path) as d:
        learner = d.learner("eval.final_episodes=8", t_max=1200, run_dir=run, wait=True)
        w = d.worker(learner)
        assert learner.wait(90) == 0, learner.tail()
        w.wait(30)
        first = json.loads((run / "summary.json").read_text())
        assert first["interrupted"] is False and first["final_evaluation"] is True
        resumed = d.learner(
            "eval.final_episodes=8",
            "cluster.eval_task_timeout_s=1",
            t_max=1200,
            run_dir=run,
            name="resumed",
            extra=["--resume"],
        )
        assert resumed.wait(60) == 0, resumed.tail()
        after = json.loads((run / "summary.json").read_text())
        assert after["final_win_rate"] == first["final_win_rate"] and after["interrupted"] is False
        finals = [r for r in read_jsonl(run / "metrics.jsonl") if r.get("final")]
        assert len(finals) == 1 and finals[0]["greedy_episodes"] == 8


def test_sigterm_during_the_final_evaluation_marks_the_run_interrupted(tmp_path):
    run = tmp_path / "run"
    with Daemons(tmp_path) as d:
        learner = d.learner("logging.checkpoint_interval=0", t_max=10**7, run_dir=run)
        w = d.worker(learner)
        wait_until(metric_reaches(learner, UPDATES, 2), 60, "training under way", d, watch=[learner, w])
        learner.send(signal.SIGTERM)
        assert learner.wait(30) == 0, learner.tail()
        w.send(signal.SIGKILL)
        steps = _newest(run)
        # resumed with t_max at the checkpoint: straight to the final evaluation, which waits for a worker
        resumed = d.learner(t_max=steps, run_dir=run, name="resumed", extra=["--resume"], quiet=False)
        time.sleep(1.0)
        resumed.send(signal.SIGTERM)
        assert resumed.wait(30) == 0, resumed.tail()
        assert "stopped during the final evaluation" in resumed.stdout()
        summary = json.loads((run / "summary.json").read_text())
        assert summary["interrupted"] is True and summary["final_evaluation"] is False
        assert not [r for r in read_jsonl(run / "metrics.jsonl") if r.get("final")]


def test_a_local_cluster_with_no_worker_left_exits_non_zero(tmp_path, keys):
    run = tmp_path / "run"
    with Daemons(tmp_path) as d:
        # every worker is given the key folder with two client pairs and no name: each exits 2 at once
        proc = d.process(
            "coma-train",
            [
                sys.executable,
                "-m",
                "coma_dist.cli",
                "train",
                "configs/3m.yaml",
                "workers=2",
                *SMALL,
                f"run_dir={run}",
                "t_max=1000000",
                "cluster.curve=true",
                f"cluster.keys_dir={keys}",
                "--quiet",
            ],
        )
        assert proc.wait(120) == 1, proc.tail()
        assert "every worker is gone for good" in proc.stderr()
        summary = json.loads((run / "summary.json").read_text())
        assert summary["interrupted"] is True


# ---------------------------------------------------------------- bad input: one clear line, exit 2, nothing written


def test_a_port_in_use_or_an_unwritable_run_dir_is_one_line_and_exit_2(tmp_path):
    import socket

    with Daemons(tmp_path) as d, socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        busy = learner_cli(d, "busy", tmp_path / "run", "--metrics-port", str(port))
        assert busy.wait(60) == 2
        err = [line for line in busy.stderr().splitlines() if line.strip()]
        assert len(err) == 1 and f"127.0.0.1:{port}" in err[0] and "Traceback" not in busy.stderr(), err
        assert not list((tmp_path / "run").rglob("*.*"))  # no file written (config, metrics, checkpoint)
        blocker = tmp_path / "a-file"
        blocker.write_text("not a folder")
        bad_dir = learner_cli(d, "bad-dir", blocker / "run")
        assert bad_dir.wait(60) == 2
        err = [line for line in bad_dir.stderr().splitlines() if line.strip()]
        assert len(err) == 1 and str(blocker) in err[0] and "Traceback" not in bad_dir.stderr(), err
