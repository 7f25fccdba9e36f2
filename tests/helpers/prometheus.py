"""A real Prometheus server for tests, on loopback, scraping the targets it is given.

It proves the wiring end to end: what a daemon exports is what Prometheus stores and
PromQL returns. Every wait is bounded, and the process is always stopped on exit.
"""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import tempfile
import time
import urllib.error
import urllib.parse
import urllib.request
from collections.abc import Callable
from pathlib import Path

import pytest
import yaml

PROMETHEUS = "/usr/bin/prometheus"
LOOPBACK_HOSTS = ("127.0.0.1", "localhost", "[::1]")


def require_binary(name: str) -> str:
    """The path of an external tool a test needs: skip locally if it is missing, fail under CI."""
    found = shutil.which(name)
    if found:
        return found
    if os.environ.get("CI") == "true":
        pytest.fail(f"{name} is required under CI but is not installed")
    pytest.skip(f"{name} is not installed")


def free_port() -> int:
    """A loopback port that was free a moment ago (Prometheus cannot be told to pick one)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def scrape_config(targets: dict[str, list[str]], scrape_interval: str) -> dict:
    """One static job per name; only loopback targets, so a test never reaches another host."""
    for job, hosts in targets.items():
        for target in hosts:
            if not target.startswith(tuple(h + ":" for h in LOOPBACK_HOSTS)):
                raise ValueError(f"job {job!r}: target {target!r} is not on loopback")
    jobs = [{"job_name": job, "static_configs": [{"targets": list(hosts)}]} for job, hosts in targets.items()]
    return {
        "global": {"scrape_interval": scrape_interval, "evaluation_interval": scrape_interval},
        "scrape_configs": jobs,
    }


class PrometheusServer:
    """``with PrometheusServer({"learner": ["127.0.0.1:9100"]}) as prom: prom.query("up")``."""

    def __init__(
        self,
        targets: dict[str, list[str]],
        binary: str = PROMETHEUS,
        scrape_interval: str = "1s",
        ready_timeout_s: float = 30.0,
    ) -> None:
        self.config = scrape_config(targets, scrape_interval)
        self.binary = binary
        self.ready_timeout_s = ready_timeout_s
        self.port = 0
        self._dir: tempfile.TemporaryDirectory | None = None
        self._proc: subprocess.Popen | None = None

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def __enter__(self) -> PrometheusServer:
        try:
            self.start()
        except BaseException:
            self.stop()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def start(self) -> None:
        self._dir = tempfile.TemporaryDirectory(prefix="coma-prometheus-")
        root = Path(self._dir.name)
        (root / "prometheus.yml").write_text(yaml.safe_dump(self.config))
        self.port = free_port()
        args = [
            self.binary,
            f"--config.file={root / 'prometheus.yml'}",
            f"--storage.tsdb.path={root / 'data'}",
            f"--web.listen-address=127.0.0.1:{self.port}",
            "--log.level=warn",
        ]
        with open(root / "prometheus.log", "wb") as log:
            self._proc = subprocess.Popen(args, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
        self._wait_ready()

    def _wait_ready(self) -> None:
        deadline = time.monotonic() + self.ready_timeout_s
        while time.monotonic() < deadline:
            if self._proc.poll() is not None:
                raise RuntimeError(f"prometheus exited with {self._proc.returncode}:\n{self.log_tail()}")
            try:
                with urllib.request.urlopen(self.url + "/-/ready", timeout=2) as reply:
                    if reply.status == 200:
                        return
            except OSError:  # not listening yet, or 503 while starting
                pass
            time.sleep(0.1)
        raise TimeoutError(f"prometheus not ready after {self.ready_timeout_s}s:\n{self.log_tail()}")

    def log_tail(self, chars: int = 4000) -> str:
        if self._dir is None:
            return ""
        log = Path(self._dir.name) / "prometheus.log"
        return log.read_text(errors="replace")[-chars:] if log.exists() else ""

    def query(self, expr: str) -> list:
        """An instant query: the ``data.result`` list (for a vector, one ``{"metric", "value"}`` per series)."""
        url = f"{self.url}/api/v1/query?{urllib.parse.urlencode({'query': expr})}"
        try:
            with urllib.request.urlopen(url, timeout=5) as reply:
                body = json.load(reply)
        except urllib.error.HTTPError as err:  # a bad expression answers 400 with the reason in the body
            body = json.load(err)
        if body.get("status") != "success":
            raise ValueError(f"query {expr!r} failed: {body.get('errorType')}: {body.get('error')}")
        return body["data"]["result"]

    def wait_for(self, expr: str, predicate: Callable[[list], bool], timeout_s: float = 20.0) -> list:
        """Poll ``expr`` until ``predicate(result)`` holds; return that result, or fail after ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        result: list = []
        while time.monotonic() < deadline:
            result = self.query(expr)
            if predicate(result):
                return result
            time.sleep(0.25)
        raise AssertionError(
            f"{expr!r} did not satisfy the predicate in {timeout_s}s; last result {result!r}\n{self.log_tail()}"
        )

    def stop(self) -> None:
        if self._proc is not None and self._proc.poll() is None:
            self._proc.terminate()
            try:
                self._proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait(timeout=10)
        self._proc = None
        if self._dir is not None:
            self._dir.cleanup()
            self._dir = None
