"""Real ``coma-learner`` / ``coma-worker`` processes for tests, on loopback, always cleaned up.

``with Daemons(tmp_path) as d: learner = d.learner(...); d.worker(learner)`` starts the
daemons as subprocesses (stdout and stderr go to files under ``tmp_path/logs``, so a
chatty daemon never blocks on a full pipe) and SIGKILLs whatever is still alive when the
block ends. Every wait is bounded: :func:`wait_until` fails with what it waited for, the
last value seen and the tail of every daemon's output.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from collections.abc import Callable, Iterable
from pathlib import Path

from prometheus_client.parser import text_string_to_metric_families

from tests.helpers.forkserver import ForkServer

REPO = Path(__file__).resolve().parents[2]
CONFIG = "configs/3m.yaml"

# Small enough for a 2-core machine: few battles, tiny batches, no periodic evaluation, and a
# liveness window the harness owns: a silent peer is dead after LIVENESS x HEARTBEAT_S (2 s), short for
# quick tests, long enough that a loaded machine (the suite runs tests in parallel) kills no live session.
HEARTBEAT_S, LIVENESS = 0.2, 10
LIVENESS_S = HEARTBEAT_S * LIVENESS
SMALL = [
    "env.n_envs=4",
    "learner.batch_episodes=4",
    "eval.interval=0",
    "eval.final_episodes=4",
    "eval.episodes=4",
    "cluster.metrics_port=0",
    "cluster.worker_metrics_port=0",
    f"cluster.heartbeat_interval_s={HEARTBEAT_S}",
    f"cluster.liveness={LIVENESS}",
]

START_TIMEOUT_S = 60.0


def daemon_env(threads: int = 1) -> dict[str, str]:
    """The environment of a daemon: one BLAS/OpenMP thread, this checkout importable."""
    env = dict(os.environ)
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        env[var] = str(threads)
    env["PYTHONPATH"] = str(REPO) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


def free_port() -> int:
    """A loopback port that was free a moment ago (for a daemon that cannot pick its own)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# ---------------------------------------------------------------- processes

# Commands started by forking a server that has imported them (tests/helpers/forkserver.py), not by a
# fresh interpreter: the same processes, without 2.5 s of imports each. COMA_TEST_FORK=0 turns it off.
FORKED = {"coma_dist.learner.cli", "coma_dist.workers.cli", "coma_dist.cli"}
_fork_server: ForkServer | None = None


def fork_server() -> ForkServer:
    global _fork_server
    if _fork_server is None or _fork_server.dead:
        _fork_server = ForkServer(REPO, daemon_env())
    return _fork_server


class Daemon:
    """One subprocess with its output in files."""

    def __init__(
        self, name: str, argv: list[str], log_dir: Path, env: dict[str, str] | None = None, netns: str | None = None
    ) -> None:
        """``netns``: run inside that named network namespace (forked into it, else through `ip netns exec`)."""
        self.name, self.argv = name, argv
        log_dir.mkdir(parents=True, exist_ok=True)
        n = 0
        while (log_dir / f"{name}.{n}.out").exists():
            n += 1
        self.out_path, self.err_path = log_dir / f"{name}.{n}.out", log_dir / f"{name}.{n}.err"
        module = argv[2] if argv[:2] == [sys.executable, "-m"] and len(argv) > 2 else None
        if module in FORKED and env is None and os.environ.get("COMA_TEST_FORK", "1") != "0":
            server = fork_server()
            self.proc = server.start(module, argv[3:], daemon_env(), REPO, self.out_path, self.err_path, netns=netns)
            return
        if netns:
            argv = ["ip", "netns", "exec", netns, *argv]
        with open(self.out_path, "wb") as out, open(self.err_path, "wb") as err:
            self.proc = subprocess.Popen(
                argv, cwd=REPO, env=env or daemon_env(), stdout=out, stderr=err, stdin=subprocess.DEVNULL
            )

    @property
    def pid(self) -> int:
        return self.proc.pid

    def alive(self) -> bool:
        return self.proc.poll() is None

    def returncode(self) -> int | None:
        return self.proc.poll()

    def send(self, sig: int) -> None:
        if self.alive():
            self.proc.send_signal(sig)

    def kill(self) -> None:
        if self.alive():
            self.proc.kill()
        with contextlib.suppress(subprocess.TimeoutExpired):  # a process SIGKILL cannot stop (in D state)
            self.proc.wait(timeout=10)

    def wait(self, timeout_s: float) -> int:
        """The exit status, or an AssertionError (with the output tail) after ``timeout_s``."""
        try:
            return self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            raise AssertionError(
                f"{self.name} (pid {self.pid}) still running after {timeout_s}s\n{self.tail()}"
            ) from None

    def stdout(self) -> str:
        return self.out_path.read_text(errors="replace") if self.out_path.exists() else ""

    def stderr(self) -> str:
        return self.err_path.read_text(errors="replace") if self.err_path.exists() else ""

    def tail(self, chars: int = 2000) -> str:
        state = "running" if self.alive() else f"exited {self.returncode()}"
        return (
            f"--- {self.name} pid {self.pid} ({state}) stdout tail:\n{self.stdout()[-chars:]}\n"
            f"--- {self.name} stderr tail:\n{self.stderr()[-chars:]}"
        )


class Learner(Daemon):
    """A ``coma-learner`` and what its endpoints file says (ports, pid, session)."""

    def __init__(
        self, name: str, argv: list[str], log_dir: Path, endpoints_file: Path, run_dir: Path, netns: str | None = None
    ) -> None:
        self.endpoints_file, self.run_dir = endpoints_file, run_dir
        self.endpoints: dict = {}
        super().__init__(name, argv, log_dir, netns=netns)

    def wait_listening(self, timeout_s: float = START_TIMEOUT_S) -> dict:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.endpoints_file.exists():
                try:
                    data = json.loads(self.endpoints_file.read_text())
                except json.JSONDecodeError:  # being written
                    data = None
                if data and data.get("pid") == self.pid:
                    self.endpoints = data
                    return data
            if not self.alive():
                raise AssertionError(f"{self.name} exited with {self.returncode()} before listening\n{self.tail()}")
            time.sleep(0.05)
        raise AssertionError(f"{self.name} wrote no endpoints file in {timeout_s}s\n{self.tail()}")

    @property
    def ports(self) -> tuple[int, int, int]:
        e = self.endpoints
        return e["episode_port"], e["param_port"], e["control_port"]

    def url(self, which: str) -> str:
        return f"tcp://127.0.0.1:{self.endpoints[which + '_port']}"

    def metrics(self, timeout_s: float = 3.0) -> dict[str, float]:
        return scrape(self.endpoints["metrics_port"], timeout_s)

    def metric(self, name: str, labels: dict | None = None, default: float = 0.0) -> float:
        return metric_value(self.metrics(), name, labels, default)


class Daemons:
    """Starts daemons and, on exit, SIGKILLs every one still alive (no leaked processes)."""

    def __init__(self, tmp_path: Path) -> None:
        self.tmp = Path(tmp_path)
        self.logs = self.tmp / "logs"
        self.started: list[Daemon] = []

    def __enter__(self) -> Daemons:
        return self

    def __exit__(self, *exc: object) -> None:
        self.kill_all()

    def kill_all(self) -> None:
        """SIGKILL every daemon still alive and whatever it started (``coma train`` has children)."""
        for d in self.started:
            if d.alive():
                family = descendants(d.pid)
                d.send(signal.SIGCONT)  # a stopped process dies of SIGKILL too, but be explicit
                d.kill()
                for pid in family:
                    with contextlib.suppress(ProcessLookupError):
                        os.kill(pid, signal.SIGKILL)
            else:
                d.proc.wait()

    def track(self, daemon: Daemon) -> Daemon:
        self.started.append(daemon)
        return daemon

    def tails(self) -> str:
        return "\n".join(d.tail() for d in self.started)

    def learner(
        self,
        *overrides: str,
        name: str = "learner",
        run_dir: Path | None = None,
        t_max: int = 3000,
        ports: tuple[int, int, int] = (0, 0, 0),
        extra: Iterable[str] = (),
        small: bool = True,
        wait: bool = True,
        config: str = CONFIG,
        quiet: bool = True,
        netns: str | None = None,
    ) -> Learner:
        """``coma-learner`` on loopback; ports 0 pick free ones (read them from ``.endpoints``).

        ``quiet=False`` keeps its log lines (workers joining, timing out, leaving) in its stdout; ``netns`` runs
        it inside that network namespace (tests/helpers/netns.py).
        """
        run_dir = Path(run_dir) if run_dir is not None else self.tmp / "run"
        ends = self.tmp / f"{name}.endpoints.json"
        ends.unlink(missing_ok=True)
        argv = [
            sys.executable,
            "-m",
            "coma_dist.learner.cli",
            config,
            *(SMALL if small else []),
            f"t_max={t_max}",
            f"run_dir={run_dir}",
            *overrides,
            "--episode-port",
            str(ports[0]),
            "--param-port",
            str(ports[1]),
            "--control-port",
            str(ports[2]),
            "--endpoints-file",
            str(ends),
            "--threads",
            "1",
            *(["--quiet"] if quiet else []),
            *extra,
        ]
        learner = Learner(name, argv, self.logs, ends, run_dir, netns=netns)
        self.track(learner)
        if wait:
            learner.wait_listening()
        return learner

    def worker(
        self,
        learner: Learner | tuple[int, int, int],
        *extra: str,
        name: str = "worker",
        seed: int | None = 0,
        envs: int = 4,
        metrics_port: int = 0,
        quiet: bool = False,
        host: str = "127.0.0.1",
        netns: str | None = None,
    ) -> Daemon:
        """``coma-worker`` against a learner (or explicit episode/param/control ports) at ``host``."""
        ports = learner.ports if isinstance(learner, Learner) else learner
        argv = [
            sys.executable,
            "-m",
            "coma_dist.workers.cli",
            "--learner",
            host,
            "--episode-port",
            str(ports[0]),
            "--param-port",
            str(ports[1]),
            "--control-port",
            str(ports[2]),
            "--envs",
            str(envs),
            *([] if seed is None else ["--seed", str(seed)]),
            "--threads",
            "1",
            "--id",
            name,
            *extra,
        ]
        if metrics_port:
            argv += ["--metrics-port", str(metrics_port)]
        if quiet:
            argv.append("--quiet")
        return self.track(Daemon(name, argv, self.logs, netns=netns))

    def process(self, name: str, argv: list[str], env: dict[str, str] | None = None) -> Daemon:
        """Any other command (e.g. ``coma train``), tracked like the daemons."""
        return self.track(Daemon(name, argv, self.logs, env))


# ---------------------------------------------------------------- metrics


def scrape(port: int, timeout_s: float = 3.0) -> dict[str, float]:
    """``/metrics`` on loopback as {'name{label="v",...}': value} (labels sorted; none: just the name)."""
    with urllib.request.urlopen(f"http://127.0.0.1:{port}/metrics", timeout=timeout_s) as reply:
        text = reply.read().decode()
    out: dict[str, float] = {}
    for family in text_string_to_metric_families(text):
        for sample in family.samples:
            out[series_key(sample.name, sample.labels)] = float(sample.value)
    return out


def series_key(name: str, labels: dict | None = None) -> str:
    if not labels:
        return name
    return name + "{" + ",".join(f'{k}="{v}"' for k, v in sorted(labels.items())) + "}"


def metric_value(metrics: dict[str, float], name: str, labels: dict | None = None, default: float = 0.0) -> float:
    """One series' value; a series that does not exist yet reads as ``default``."""
    return metrics.get(series_key(name, labels), default)


def metric_sum(metrics: dict[str, float], name: str, **labels: str) -> float:
    """The sum over every series of ``name`` whose labels include ``labels`` (e.g. all reasons of a socket)."""
    total = 0.0
    pattern = re.compile(re.escape(name) + r"(\{.*\})?$")
    for key, value in metrics.items():
        if pattern.match(key) and all(f'{k}="{v}"' in key for k, v in labels.items()):
            total += value
    return total


# ---------------------------------------------------------------- waiting


def wait_until(
    predicate: Callable[[], object],
    timeout_s: float,
    what: str,
    daemons: Daemons | None = None,
    interval_s: float = 0.1,
    watch: Iterable[Daemon] = (),
) -> object:
    """Poll ``predicate`` until it returns something truthy (returned); else fail naming ``what``.

    A predicate that raises ``OSError`` (a daemon not listening yet) counts as false. A daemon
    in ``watch`` that exits ends the wait at once.
    """
    deadline = time.monotonic() + timeout_s
    last: object = None
    watch = list(watch)
    while True:
        try:
            last = predicate()
        except OSError as exc:
            last = exc
        else:
            if last:
                return last
        dead = [d for d in watch if not d.alive()]
        if dead or time.monotonic() >= deadline:
            why = f"{dead[0].name} exited with {dead[0].returncode()}" if dead else f"not within {timeout_s}s"
            tails = daemons.tails() if daemons is not None else "\n".join(d.tail() for d in watch)
            raise AssertionError(f"waiting for {what}: {why} (last value {last!r})\n{tails}")
        time.sleep(interval_s)


def metric_reaches(
    target: Learner | int, name: str, at_least: float, labels: dict | None = None
) -> Callable[[], float | bool]:
    """A predicate for :func:`wait_until`: the series' value once it is >= ``at_least``, else False."""

    def check() -> float | bool:
        values = target.metrics() if isinstance(target, Learner) else scrape(target)
        value = metric_value(values, name, labels)
        return value if value >= at_least else False

    return check


def rss_kb(pid: int) -> int:
    """Resident memory of a process, from /proc (kB)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    raise AssertionError(f"no VmRSS for pid {pid}")


def pid_alive(pid: int) -> bool:
    """True while ``pid`` exists and is not a zombie."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state != "Z"


def read_jsonl(path: Path) -> list[dict]:
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def children(pid: int) -> list[int]:
    """The direct child processes of ``pid`` (from /proc; empty once it is gone)."""
    found: list[int] = []
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            found += [int(c) for c in (task / "children").read_text().split()]
        except OSError:
            continue
    return sorted(set(found))


def descendants(pid: int) -> list[int]:
    """Children, grandchildren, ... of ``pid``."""
    found, todo = [], children(pid)
    while todo:
        child = todo.pop()
        found.append(child)
        todo += children(child)
    return found
