"""Faults between hosts, without a network: a fault-injecting TCP proxy between the workers and the learner.

``tests/helpers/fault_proxy.py`` sits on the worker's three connections and adds latency,
caps bandwidth, blackholes the link (bytes held, as TCP does through an outage) or resets
every connection. The first tests check the proxy itself against a plain echo server; the
rest run a real learner and real workers through it (``tests/helpers/daemons.py``) and read
what happened from the learner's ``/metrics`` and its log.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import signal
import socket
import sys
import threading
import time

import pytest

from tests.helpers.daemons import (
    Daemons,
    Learner,
    free_port,
    metric_reaches,
    metric_sum,
    metric_value,
    read_jsonl,
    scrape,
    wait_until,
)
from tests.helpers.fault_proxy import FaultProxy

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="POSIX signals, SO_LINGER resets")

# ---------------------------------------------------------------- the proxy itself, on plain sockets


class EchoServer:
    """A loopback TCP server that sends back whatever it reads; it notes how each connection ended."""

    def __init__(self) -> None:
        self.sock = socket.socket()
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.listen(16)
        self.sock.settimeout(0.1)
        self.port = self.sock.getsockname()[1]
        self.endings: list[str] = []  # "eof" or "reset", one per connection that ended
        self.accepted = 0
        self.stopping = False
        self.threads = [threading.Thread(target=self._accept, daemon=True)]
        self.threads[0].start()

    def _accept(self) -> None:
        while not self.stopping:
            try:
                conn, _ = self.sock.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            self.accepted += 1
            t = threading.Thread(target=self._echo, args=(conn,), daemon=True)
            self.threads.append(t)
            t.start()

    def _echo(self, conn: socket.socket) -> None:
        conn.settimeout(0.1)
        with conn:
            while not self.stopping:
                try:
                    data = conn.recv(65536)
                except TimeoutError:
                    continue
                except ConnectionResetError:
                    self.endings.append("reset")
                    return
                if not data:
                    self.endings.append("eof")
                    return
                try:
                    conn.sendall(data)
                except OSError:
                    self.endings.append("reset")
                    return

    def close(self) -> None:
        self.stopping = True
        self.sock.close()
        for t in self.threads:
            t.join(2)


@pytest.fixture
def echo():
    server = EchoServer()
    yield server
    server.close()


@pytest.fixture
def proxy(echo):
    p = FaultProxy([echo.port])
    yield p
    p.close()


def client(proxy: FaultProxy, timeout_s: float = 5.0) -> socket.socket:
    s = socket.create_connection(("127.0.0.1", proxy.ports[0]), timeout=timeout_s)
    s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    return s


def recv_exactly(s: socket.socket, n: int) -> bytes:
    out = bytearray()
    while len(out) < n:
        chunk = s.recv(n - len(out))
        if not chunk:
            raise ConnectionError(f"EOF after {len(out)} of {n} bytes")
        out += chunk
    return bytes(out)


def round_trip(s: socket.socket, payload: bytes) -> float:
    """Seconds for ``payload`` to come back; fails (the 5 s socket timeout of :func:`client`) if the link holds it.

    So a bare ``round_trip(s, ...)`` already proves the link delivers: the tests bound its time only
    where they test a delay, and then from below, or by the fastest of a few tries with room to spare,
    never by how fast a loaded machine happens to answer once.
    """
    t0 = time.monotonic()
    s.sendall(payload)
    assert recv_exactly(s, len(payload)) == payload
    return time.monotonic() - t0


def nothing_arrives(s: socket.socket, wait_s: float) -> bool:
    s.settimeout(wait_s)
    try:
        data = s.recv(65536)
    except TimeoutError:
        return True
    finally:
        s.settimeout(5.0)
    raise AssertionError(f"expected silence, got {data[:40]!r}")


def test_proxy_forwards_bytes_intact_both_ways_and_counts_them(echo, proxy):
    payload = os.urandom(3 << 20)  # more than the socket buffers: exercises partial sends
    with client(proxy) as s:
        sender = threading.Thread(target=s.sendall, args=(payload,))
        sender.start()
        back = recv_exactly(s, len(payload))
        sender.join(5)
    assert back == payload
    wait_until(lambda: proxy.bytes_up == len(payload) and proxy.bytes_down == len(payload), 10, "the counters")
    assert proxy.accepted == 1
    assert proxy.stats()[0]["up"] == len(payload)


def test_latency_is_added_each_way_keeps_order_and_changes_at_run_time(echo, proxy):
    with client(proxy) as s:
        base = min(round_trip(s, b"ping") for _ in range(3))
        proxy.set_latency(100)
        trips = [round_trip(s, b"ping") for _ in range(3)]
        assert min(trips) >= 0.2, f"round trips took {trips}s through 2 x 100 ms"  # out and back, every one
        # not much more than asked either: the fastest of three, so one stall of a loaded machine cannot fail it
        assert min(trips) < 0.2 + base + 0.5, trips
        # chunks sent while the delay falls are not overtaken by later ones
        proxy.set_latency(300)
        s.sendall(b"first-")
        time.sleep(0.05)
        proxy.set_latency(0)
        s.sendall(b"second")
        assert recv_exactly(s, 12) == b"first-second"
        proxy.set_latency(0)
        # the 300 ms just set would make every round trip >= 0.6 s, even 100 ms >= 0.2 s: the fastest of five
        # below that shows the latency is off (a single trip under 0.15 s, as before, flaked on a loaded machine)
        fastest = min(round_trip(s, b"ping") for _ in range(5))
        assert fastest < 0.2, f"the fastest of five round trips took {fastest:.3f}s with the latency set to 0"


def test_bandwidth_cap_limits_the_rate(echo, proxy):
    proxy.set_bandwidth(200_000)  # bytes/s each way
    payload = os.urandom(100_000)
    with client(proxy) as s:
        t0 = time.monotonic()
        sender = threading.Thread(target=s.sendall, args=(payload,))
        sender.start()
        assert recv_exactly(s, len(payload)) == payload
        took = time.monotonic() - t0
        sender.join(5)
    assert took >= 0.4, f"100 kB through a 200 kB/s link took {took:.3f}s"
    # 0.5 s expected; 6x that leaves a loaded machine room, and is still below the 4 s of a cap read as bits/s
    assert took < 3.0, f"100 kB through a 200 kB/s link took {took:.3f}s"


def test_blackhole_holds_bytes_and_heal_delivers_them_on_the_same_connection(echo, proxy):
    with client(proxy) as s:
        round_trip(s, b"before")
        wait_until(lambda: proxy.bytes_down == 6, 10, "the echo counted")  # counted just after the write
        up, down = proxy.bytes_up, proxy.bytes_down
        proxy.blackhole(True)
        s.sendall(b"during-the-outage")
        assert nothing_arrives(s, 0.5)
        assert (proxy.bytes_up, proxy.bytes_down) == (up, down)  # not a byte went either way
        with client(proxy) as late:  # a connection opened during the outage is held too
            late.sendall(b"late")
            assert nothing_arrives(late, 0.2)
            assert echo.accepted == 1  # it has not reached the upstream
            proxy.blackhole(False)
            assert recv_exactly(late, 4) == b"late"
        assert recv_exactly(s, 17) == b"during-the-outage"  # held, in order, not lost
        round_trip(s, b"after")
        assert proxy.stats()[0]["resets"] == 0


def test_blackhole_heal_with_reset_and_a_dropping_blackhole_reset_the_connections(echo, proxy):
    with client(proxy) as s:
        round_trip(s, b"x")
        proxy.blackhole(True)
        proxy.blackhole(False, reset=True)  # an outage longer than TCP's patience
        with pytest.raises(ConnectionResetError):
            s.recv(1)
    with client(proxy) as s:
        round_trip(s, b"y")
        proxy.blackhole(True, drop=True)
        s.sendall(b"thrown away")
        assert nothing_arrives(s, 0.3)
        wait_until(lambda: proxy.stats()[0]["dropped"] == 11, 10, "the dropped bytes counted")
        proxy.blackhole(False)  # the stream has a hole: reset, not resumed
        with pytest.raises(ConnectionResetError):
            s.recv(1)
    with client(proxy) as s:
        round_trip(s, b"fresh")


def test_reset_sends_rst_to_both_sides_and_new_connections_work(echo, proxy):
    with client(proxy) as s, client(proxy) as t:
        round_trip(s, b"a")
        round_trip(t, b"b")
        assert proxy.reset() == 2
        for sock in (s, t):
            with pytest.raises(ConnectionResetError):
                sock.recv(1)
    wait_until(lambda: sorted(echo.endings) == ["reset", "reset"], 10, "the server saw two resets")
    assert proxy.open_connections == 0
    with client(proxy) as s:
        round_trip(s, b"again")


def test_an_upstream_that_is_not_listening_refuses_the_client():
    port = free_port()
    # the reset may come as the answer to connect() itself on a loaded machine, or to the first read
    with (
        FaultProxy([port]) as p,
        contextlib.suppress(ConnectionResetError),
        socket.create_connection(("127.0.0.1", p.ports[0]), timeout=3) as s,
    ):
        assert s.recv(1) == b""  # the proxy closed it (a timeout here would mean a held connection)


def test_close_stops_every_thread_and_frees_the_port(echo):
    p = FaultProxy([echo.port, echo.port])
    socks = [client(p) for _ in range(3)]
    try:
        round_trip(socks[0], b"z")
        p.blackhole(True)
        t0 = time.monotonic()
        p.close()  # its joins share one JOIN_S (1 s) deadline, even with a held (blackholed) connection
        took = time.monotonic() - t0
        # generous: a close that waited on the held connection would never return; 1.2 s flaked on a loaded machine
        assert took < 10, f"close took {took:.1f}s"
        wait_until(lambda: p.alive_threads == 0, 10, "every proxy thread ended")  # a stuck one would stay
        for port in p.ports:
            with pytest.raises(ConnectionRefusedError):
                socket.create_connection(("127.0.0.1", port), timeout=1).close()
            with socket.socket() as again:
                again.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                again.bind(("127.0.0.1", port))  # free for anyone
    finally:
        for s in socks:
            s.close()


# ---------------------------------------------------------------- daemons through the proxy

UPDATES = "coma_learner_updates_total"
CONNECTED = "coma_learner_workers_connected"
TRAINED = "coma_learner_episodes_trained_total"
TIMEOUTS = "coma_learner_worker_heartbeat_timeouts_total"
BAD = "coma_learner_bad_messages_total"
DROPPED = "coma_learner_episodes_dropped_total"
REVOKED = "coma_learner_credit_revocations_total"


def connected_is(learner: Learner, n: int):
    return lambda: learner.metric(CONNECTED) == n


def joins(learner: Learner, name: str) -> int:
    """How often the learner's log says worker ``name`` joined (a hello it welcomed)."""
    return len(re.findall(rf"worker {re.escape(name)} joined", learner.stdout()))


def stepping(*workers) -> bool:
    """Every worker has had a welcome and built its battles (so the roster's 30 s join grace is over)."""
    return all("connected to" in w.stdout() for w in workers)


def last_metrics_while_alive(learner: Learner, timeout_s: float = 180) -> dict[str, float]:
    """Scrape until the learner exits; the last scrape it answered. A learner still running after ``timeout_s``
    (generous: the run it ends takes seconds) fails the test instead of hanging it."""
    last: dict[str, float] = {}
    deadline = time.monotonic() + timeout_s
    while learner.alive():
        if time.monotonic() > deadline:
            raise AssertionError(f"the learner did not finish within {timeout_s}s\n{learner.tail()}")
        try:
            last = learner.metrics(timeout_s=10)  # an exited learner refuses at once; only a hung one waits
        except OSError:
            break
        time.sleep(0.1)
    return last


def test_training_completes_through_50ms_of_latency(tmp_path):
    """Two workers, each behind its own 50 ms link (100 ms round trip), train a short run to the end."""
    with Daemons(tmp_path) as d:
        learner = d.learner(t_max=800, quiet=False)
        with FaultProxy(learner.ports, latency_ms=50) as p0, FaultProxy(learner.ports, latency_ms=50) as p1:
            workers = [d.worker(p.ports, name=f"w{i}", seed=i) for i, p in enumerate((p0, p1))]
            wait_until(
                connected_is(learner, 2), 30, "both workers connected through the proxies", d, watch=[learner, *workers]
            )
            last = last_metrics_while_alive(learner)
            assert learner.wait(60) == 0, learner.tail()
            codes = [w.wait(15) for w in workers]
        assert codes == [0, 0], d.tails()  # the goodbye reached them through the link
        summary = json.loads((learner.run_dir / "summary.json").read_text())
        assert summary["env_steps"] >= 800 and summary["interrupted"] is False and summary["error"] is None
        assert metric_value(last, TRAINED) > 0 and metric_value(last, UPDATES) >= 3
        assert metric_value(last, TIMEOUTS) == 0  # 100 ms round trips are far inside the 2 s liveness
        assert metric_sum(last, BAD) == 0
        finals = [r for r in read_jsonl(learner.run_dir / "metrics.jsonl") if r.get("kind") == "eval" and r["final"]]
        assert finals, "the final evaluation (tasks and results over the slow links) did not complete"
        for p in (p0, p1):  # every byte went through the links: all three sockets, both ways
            for port in p.stats():
                assert port["up"] > 0 and port["down"] > 0, p.stats()
        assert joins(learner, "w0") == joins(learner, "w1") == 1  # nobody had to reconnect


def test_a_blackholed_worker_is_declared_dead_and_rejoins_when_the_link_heals(tmp_path):
    with Daemons(tmp_path) as d:
        learner = d.learner(t_max=10**7, quiet=False)
        with FaultProxy(learner.ports) as link:
            direct = d.worker(learner, name="direct", seed=0)
            linked_port = free_port()
            linked = d.worker(link.ports, name="linked", seed=1, metrics_port=linked_port)
            everyone = [learner, direct, linked]
            wait_until(connected_is(learner, 2), 30, "two workers connected", d, watch=everyone)
            wait_until(lambda: stepping(direct, linked), 30, "both workers stepping", d, watch=everyone)
            wait_until(metric_reaches(learner, UPDATES, 2), 30, "training under way", d, watch=everyone)
            assert learner.metric(TIMEOUTS) == 0

            link.blackhole(True)
            cut = link.bytes_up, link.bytes_down
            wait_until(metric_reaches(learner, TIMEOUTS, 1), 10, "the blackholed worker timed out", d, watch=everyone)
            assert learner.metric(CONNECTED) == 1
            wait_until(lambda: "worker linked timed out" in learner.stdout(), 15, "the timeout in the log", d)
            # its credit went back to the budget: the direct worker alone keeps the learner training
            before = learner.metric(UPDATES)
            wait_until(
                metric_reaches(learner, UPDATES, before + 3),
                20,
                "training on without the linked worker",
                d,
                watch=everyone,
            )
            assert (link.bytes_up, link.bytes_down) == cut  # the outage let nothing through
            assert joins(learner, "linked") == 1

            link.blackhole(False)
            wait_until(connected_is(learner, 2), 20, "the linked worker rejoined after the heal", d, watch=everyone)
            assert joins(learner, "linked") == 2  # a new hello, a new welcome
            assert learner.metric(TIMEOUTS) == 1
            wait_until(
                lambda: "connected to" in linked.stdout().split("lost the learner", 1)[-1],
                10,
                "the linked worker's new session",
                d,
                watch=everyone,
            )
            # with the direct worker gone (a clean goodbye), only the linked worker's episodes can train
            direct.send(signal.SIGTERM)
            assert direct.wait(20) == 143, direct.tail()  # 128 + SIGTERM: stopped, not finished
            wait_until(connected_is(learner, 1), 10, "the direct worker left", d, watch=[learner, linked])
            dropped = metric_sum(learner.metrics(), DROPPED, reason="no_credit")
            before = learner.metric(UPDATES)
            wait_until(
                metric_reaches(learner, UPDATES, before + 3),
                20,
                "training on the rejoined worker's episodes",
                d,
                watch=[learner, linked],
            )
            now = learner.metrics()
            assert metric_sum(now, DROPPED, reason="no_credit") == dropped  # its new episodes are all accepted
            assert metric_sum(now, BAD) == 0  # the held streams resumed intact: not one malformed message
            worker = scrape(linked_port)
            assert metric_sum(worker, "coma_worker_bad_messages_total") == 0
            assert metric_value(worker, "coma_worker_learner_connected") == 1
            assert learner.alive() and linked.alive()


def test_a_worker_frozen_past_the_liveness_window_rejoins_cleanly_after_sigcont(tmp_path):
    with Daemons(tmp_path) as d:
        learner = d.learner(t_max=10**7, quiet=False)
        direct = d.worker(learner, name="direct", seed=0)
        frozen_port = free_port()
        frozen = d.worker(learner, name="frozen", seed=1, metrics_port=frozen_port)
        everyone = [learner, direct, frozen]
        wait_until(connected_is(learner, 2), 30, "two workers connected", d, watch=everyone)
        wait_until(lambda: stepping(direct, frozen), 30, "both workers stepping", d, watch=everyone)
        wait_until(metric_reaches(learner, UPDATES, 2), 30, "training under way", d, watch=everyone)
        before_freeze = learner.metrics()

        frozen.send(signal.SIGSTOP)
        try:
            wait_until(
                metric_reaches(learner, TIMEOUTS, 1), 10, "the frozen worker timed out", d, watch=[learner, direct]
            )
            assert learner.metric(CONNECTED) == 1
            before = learner.metric(UPDATES)
            wait_until(
                metric_reaches(learner, UPDATES, before + 2), 20, "training on without it", d, watch=[learner, direct]
            )
        finally:
            frozen.send(signal.SIGCONT)
        assert "worker frozen timed out" in learner.stdout()

        wait_until(connected_is(learner, 2), 20, "the frozen worker rejoined", d, watch=everyone)
        assert joins(learner, "frozen") == 2
        direct.send(signal.SIGTERM)
        assert direct.wait(20) == 143, direct.tail()  # 128 + SIGTERM: stopped, not finished
        wait_until(connected_is(learner, 1), 10, "the direct worker left", d, watch=[learner, frozen])
        before = learner.metric(UPDATES)
        wait_until(
            metric_reaches(learner, UPDATES, before + 3),
            20,
            "training on the thawed worker's episodes",
            d,
            watch=[learner, frozen],
        )
        now = learner.metrics()
        assert metric_value(now, TIMEOUTS) == 1
        assert metric_sum(now, BAD) == metric_sum(before_freeze, BAD) == 0
        worker = scrape(frozen_port)
        assert metric_sum(worker, "coma_worker_bad_messages_total") == 0
        assert metric_value(worker, "coma_worker_reconnects_total") >= 1
        assert frozen.alive() and learner.alive()


def linked_worker_training(d: Daemons, learner, link: FaultProxy):
    """One worker through ``link``, joined and training: (worker, its metrics port, both daemons)."""
    port = free_port()
    worker = d.worker(link.ports, name="linked", seed=0, metrics_port=port)
    everyone = [learner, worker]
    wait_until(connected_is(learner, 1), 30, "the worker connected", d, watch=everyone)
    wait_until(metric_reaches(learner, UPDATES, 3), 30, "training under way", d, watch=everyone)
    return worker, port, everyone


def test_a_connection_reset_mid_run_is_survived_without_an_operator(tmp_path):
    """Every TCP connection of the link RST at once: libzmq reconnects both daemons; training goes on."""
    with Daemons(tmp_path) as d:
        learner = d.learner(t_max=10**7, quiet=False)
        with FaultProxy(learner.ports) as link:
            worker, port, everyone = linked_worker_training(d, learner, link)
            accepted = link.accepted
            before = learner.metric(UPDATES)
            assert link.reset() == 3  # its episodes, params and control connections
            wait_until(lambda: link.accepted >= accepted + 3, 15, "the three sockets reconnected", d, watch=everyone)
            wait_until(metric_reaches(learner, UPDATES, before + 5), 15, "training after the reset", d, watch=everyone)
            # (whether the worker kept its session over libzmq's reconnection or started a new one)
            wait_until(
                lambda: (
                    learner.metric(CONNECTED) == 1 and metric_value(scrape(port), "coma_worker_learner_connected") == 1
                ),
                10,
                "the worker in a session again",
                d,
                watch=everyone,
            )
            before = learner.metric(UPDATES)
            wait_until(metric_reaches(learner, UPDATES, before + 3), 15, "training on", d, watch=everyone)
            now, mine = learner.metrics(), scrape(port)
            assert metric_sum(now, BAD) == 0 and metric_sum(mine, "coma_worker_bad_messages_total") == 0
            assert link.stats()[0]["up"] > 0 and all(s["resets"] == 1 for s in link.stats())
            assert learner.alive() and worker.alive()


def test_a_reset_that_loses_messages_in_flight_does_not_stall_training(tmp_path):
    """The link goes dark (bytes held), the worker spends all its credit into it, then the link resets.

    Everything it sent meanwhile is gone. The learner must not go on believing that the worker
    holds that credit: training has to resume well before the 30 s credit revocation.
    """
    with Daemons(tmp_path) as d:
        # a 5 s liveness: the 3 s outage kills no session, so only the credit accounting is tested
        learner = d.learner("cluster.liveness=25", t_max=10**7, quiet=False)
        with FaultProxy(learner.ports) as link:
            worker, port, everyone = linked_worker_training(d, learner, link)
            blocked = "coma_worker_send_blocked_seconds_total"
            link.blackhole(True)
            held_from = metric_value(scrape(port), blocked)
            # it has spent its credit (into the dark link) and now waits for more
            wait_until(
                lambda: metric_value(scrape(port), blocked) > held_from + 1.0,
                10,
                "the worker out of credit behind the outage",
                d,
                watch=everyone,
            )
            sent = metric_value(scrape(port), "coma_worker_messages_sent_total")
            link.reset()  # what was held is lost; both sides reconnect
            link.blackhole(False)
            before = learner.metric(UPDATES)
            wait_until(
                metric_reaches(learner, UPDATES, before + 3), 10, "training after the lossy reset", d, watch=everyone
            )
            now = learner.metrics()
            assert metric_value(now, TIMEOUTS) == 0  # no session was lost: the outage was inside the liveness
            assert metric_value(now, REVOKED) == 0  # nor was it the 30 s credit revocation that got it going
            assert metric_value(scrape(port), "coma_worker_messages_sent_total") > sent
            assert learner.alive() and worker.alive()
