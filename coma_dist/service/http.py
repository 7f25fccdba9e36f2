"""A daemon's HTTP port: ``/metrics`` for Prometheus, ``/healthz`` and ``/readyz`` for supervisors.

``/healthz`` (liveness) answers 200 while the daemon's main loop keeps turning and 503 once it
has not turned for ``timeout_s``: a wedged process is restarted by compose, Kubernetes or
systemd instead of sitting there holding its workers' credit. ``/readyz`` answers 200 while the
daemon can do its job (the learner: bound and serving; a worker: in a session with the learner).
All three are unauthenticated and read-only, so bind them to loopback or a private network.
"""

from __future__ import annotations

import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

from prometheus_client import CONTENT_TYPE_LATEST, CollectorRegistry, generate_latest


class Health:
    """What the probes read: when the main loop last turned and whether the daemon is ready."""

    def __init__(self, timeout_s: float = 120.0) -> None:
        self.timeout_s = timeout_s
        self.last_tick = time.monotonic()
        self.ready = False
        self.why_not_ready = "starting"

    def tick(self) -> None:
        self.last_tick = time.monotonic()

    def set_ready(self, ready: bool, why_not: str = "") -> None:
        self.ready, self.why_not_ready = ready, why_not

    def live(self) -> tuple[bool, str]:
        idle = time.monotonic() - self.last_tick
        if idle > self.timeout_s:
            return False, f"main loop stalled for {idle:.0f}s (limit {self.timeout_s:.0f}s)"
        return True, "ok"

    def readiness(self) -> tuple[bool, str]:
        live, why = self.live()
        if not live:
            return False, why
        return (True, "ready") if self.ready else (False, self.why_not_ready or "not ready")


def _handler(registry: CollectorRegistry, health: Health | None) -> type[BaseHTTPRequestHandler]:
    class Handler(BaseHTTPRequestHandler):
        def do_GET(self) -> None:  # noqa: N802 - http.server's name
            path = self.path.split("?", 1)[0]
            if path == "/metrics":
                self._answer(200, generate_latest(registry), CONTENT_TYPE_LATEST)
            elif path in ("/healthz", "/readyz"):
                ok, why = (
                    (True, "ok") if health is None else (health.live() if path == "/healthz" else health.readiness())
                )
                self._answer(200 if ok else 503, (why + "\n").encode(), "text/plain; charset=utf-8")
            else:
                self._answer(404, b"not found: try /metrics, /healthz or /readyz\n", "text/plain; charset=utf-8")

        def _answer(self, status: int, body: bytes, content_type: str) -> None:
            self.send_response(status)
            self.send_header("Content-Type", content_type)
            self.send_header("Content-Length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)

        def log_message(self, *args: object) -> None:  # scrapes every few seconds: no access log
            pass

    return Handler


class DaemonHTTPServer:
    """``/metrics``, ``/healthz`` and ``/readyz`` on ``addr:port`` (0: a free port) in a daemon thread."""

    def __init__(
        self, port: int, registry: CollectorRegistry, addr: str = "127.0.0.1", health: Health | None = None
    ) -> None:
        try:
            self._httpd = ThreadingHTTPServer((addr, port), _handler(registry, health))
        except OSError as exc:
            raise OSError(f"cannot serve /metrics on {addr}:{port}: {exc.strerror or exc}") from None
        self._httpd.daemon_threads = True
        self.port: int = self._httpd.server_port
        self._thread = threading.Thread(target=self._httpd.serve_forever, name=f"http-{self.port}", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._httpd.shutdown()
        self._httpd.server_close()
        self._thread.join(timeout=5)


def probe(host: str, port: int, ready: bool = False, timeout_s: float = 3.0) -> tuple[bool, str]:
    """GET /healthz (or /readyz) of a daemon: (answered 200, one line saying what it answered)."""
    import urllib.error
    import urllib.request

    host_part = f"[{host}]" if ":" in host else host
    url = f"http://{host_part}:{port}/{'readyz' if ready else 'healthz'}"
    try:
        with urllib.request.urlopen(url, timeout=timeout_s) as reply:
            return True, f"{url}: {reply.read().decode(errors='replace').strip()}"
    except urllib.error.HTTPError as exc:
        return False, f"{url}: {exc.code} {exc.read().decode(errors='replace').strip()}"
    except (OSError, ValueError) as exc:
        return False, f"{url}: no answer ({getattr(exc, 'reason', exc)})"
