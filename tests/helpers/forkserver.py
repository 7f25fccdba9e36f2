"""Start the daemons under test by forking a process that has already imported them.

A daemon process spends about 2.5 s of CPU before its first line of work: importing torch,
numba's cached kernels, zmq and the package. The process tests start some 150 of them, which on
a 2-core machine was most of the suite's time. This server imports all of that once and forks a
child per daemon, which then runs ``python -m MODULE ARGS`` exactly as the command line would
(``runpy``, its own argv, environment, working directory, stdout and stderr files), so the
daemons under test are still separate processes that signals reach and that exit with their
own status. Nothing in the server runs a torch operation before forking (an OpenMP pool does
not survive a fork), and the server is single-threaded.

Protocol (JSON lines): the client writes ``{"id", "module", "argv", "env", "cwd", "stdout",
"stderr", "netns"}`` (``netns``: a named network namespace the child joins first, or null); the
server answers ``{"id", "pid"}`` and, when a child ends, ``{"exit": pid, "code"}``
with ``code`` as ``subprocess.Popen.returncode`` would be (``-N`` for a signal).
"""

from __future__ import annotations

import contextlib
import gc
import json
import os
import select
import signal
import subprocess
import sys
import threading
from pathlib import Path

# torch._dynamo: building the first optimizer imports it (torch's _disable_dynamo wrapper), about 1 s per learner
PRELOAD = (
    "torch",
    "torch._dynamo",
    "numpy",
    "zmq",
    "coma_dist.learner.service",
    "coma_dist.workers.worker",
    "coma_dist.cli",
    "coma_dist.train.inline",
)


def _status_code(status: int) -> int:
    return -os.WTERMSIG(status) if os.WIFSIGNALED(status) else os.WEXITSTATUS(status)


CLONE_NEWNET = 0x40000000


def _join_netns(name: str) -> None:
    """Move this (single-threaded) child into ``ip netns``' namespace ``name``, as `ip netns exec` would."""
    import ctypes

    libc = ctypes.CDLL(None, use_errno=True)
    fd = os.open(f"/run/netns/{name}", os.O_RDONLY)
    try:
        if libc.setns(fd, CLONE_NEWNET) != 0:
            raise OSError(ctypes.get_errno(), f"setns into network namespace {name}")
    finally:
        os.close(fd)


def _child(req: dict) -> None:
    """In the forked child: become ``python -m module argv`` and exit with its status."""
    import runpy
    import traceback

    code = 1
    try:
        for sig in (signal.SIGCHLD, signal.SIGINT, signal.SIGTERM, signal.SIGPIPE):
            signal.signal(sig, signal.SIG_DFL)
        if req.get("netns"):
            _join_netns(req["netns"])
        stdin = os.open(os.devnull, os.O_RDONLY)
        out = os.open(req["stdout"], os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        err = os.open(req["stderr"], os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        for fd, target in ((stdin, 0), (out, 1), (err, 2)):
            os.dup2(fd, target)
            os.close(fd)
        os.environ.clear()
        os.environ.update(req["env"])
        os.chdir(req["cwd"])
        sys.argv = [req["module"], *req["argv"]]
        sys.modules.pop(req["module"], None)  # runs afresh as __main__, as `python -m` would (no runpy warning)
        try:
            runpy.run_module(req["module"], run_name="__main__", alter_sys=True)
            code = 0
        except SystemExit as exc:
            if exc.code is None:
                code = 0
            elif isinstance(exc.code, int):
                code = exc.code
            else:
                print(exc.code, file=sys.stderr)
                code = 1
    except BaseException:  # noqa: BLE001 - report whatever ended the daemon, as python would
        traceback.print_exc()
    finally:
        for stream in (sys.stdout, sys.stderr):
            with contextlib.suppress(OSError, ValueError):
                stream.flush()
        os._exit(code)


def serve() -> None:
    """The server's loop: fork on request, report exits; ends when the client closes stdin."""
    for name in PRELOAD:
        __import__(name)
    from coma_dist.sim.engine import BatchedSim

    BatchedSim("3m")  # numba's kernels loaded from its cache once, here, not in every daemon
    # the ~290k objects imported so far: out of every child's garbage collections (a full one walked them all,
    # 0.16 s, and copied the pages its bookkeeping wrote to) and so shared between the children for good
    gc.freeze()
    out = os.fdopen(os.dup(1), "w", buffering=1)
    running: set[int] = set()
    stdin = sys.stdin.buffer
    pending = b""
    while True:
        ready, _, _ = select.select([stdin], [], [], 0.05)
        for pid in list(running):
            done, status = os.waitpid(pid, os.WNOHANG)
            if done:
                running.discard(pid)
                out.write(json.dumps({"exit": pid, "code": _status_code(status)}) + "\n")
        if not ready:
            continue
        chunk = os.read(stdin.fileno(), 65536)
        if not chunk:
            return
        pending += chunk
        while b"\n" in pending:
            line, pending = pending.split(b"\n", 1)
            req = json.loads(line)
            out.flush()
            pid = os.fork()
            if pid == 0:
                out.close()
                _child(req)
            running.add(pid)
            out.write(json.dumps({"id": req["id"], "pid": pid}) + "\n")


class ForkedProcess:
    """A forked daemon with the part of ``subprocess.Popen``'s interface the tests use."""

    def __init__(self, server: ForkServer, pid: int) -> None:
        self.server, self.pid = server, pid

    def poll(self) -> int | None:
        return self.server.exits.get(self.pid)

    @property
    def returncode(self) -> int | None:
        return self.poll()

    def wait(self, timeout: float | None = None) -> int:
        with self.server.changed:
            if not self.server.changed.wait_for(lambda: self.pid in self.server.exits or self.server.dead, timeout):
                raise subprocess.TimeoutExpired(str(self.pid), timeout)
        if self.pid not in self.server.exits:
            raise RuntimeError("the fork server died; the daemon's status is unknown")
        return self.server.exits[self.pid]

    def send_signal(self, sig: int) -> None:
        if self.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(self.pid, sig)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)


class ForkServer:
    """The client end: one server per test process, started on first use."""

    def __init__(self, repo: Path, env: dict[str, str]) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "tests.helpers.forkserver"],
            cwd=repo,
            env=env,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=None,
        )
        self.exits: dict[int, int] = {}
        self.pids: dict[int, int] = {}
        self.dead = False
        self.changed = threading.Condition()
        self.next_id = 0
        self.lock = threading.Lock()
        threading.Thread(target=self._read, name="forkserver-reader", daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            msg = json.loads(line)
            with self.changed:
                if "exit" in msg:
                    self.exits[msg["exit"]] = msg["code"]
                else:
                    self.pids[msg["id"]] = msg["pid"]
                self.changed.notify_all()
        with self.changed:
            self.dead = True
            self.changed.notify_all()

    def start(
        self,
        module: str,
        argv: list[str],
        env: dict[str, str],
        cwd: Path,
        stdout: Path,
        stderr: Path,
        timeout_s: float = 30.0,
        netns: str | None = None,
    ) -> ForkedProcess:
        with self.lock:
            self.next_id += 1
            rid = self.next_id
            req = {
                "id": rid,
                "module": module,
                "argv": argv,
                "env": env,
                "cwd": str(cwd),
                "stdout": str(stdout),
                "stderr": str(stderr),
                "netns": netns,
            }
            self.proc.stdin.write((json.dumps(req) + "\n").encode())
            self.proc.stdin.flush()
        with self.changed:
            if not self.changed.wait_for(lambda: rid in self.pids or self.dead, timeout_s):
                raise RuntimeError(f"the fork server did not start {module} within {timeout_s}s")
        if rid not in self.pids:
            raise RuntimeError("the fork server died")
        return ForkedProcess(self, self.pids[rid])


if __name__ == "__main__":
    serve()
