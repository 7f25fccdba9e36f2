"""A fault-injecting TCP proxy on loopback: the network between a worker and the learner, made to misbehave.

``FaultProxy(upstream_ports)`` listens on one loopback port per upstream port
(``proxy.ports``, same order) and forwards every connection it accepts to
``127.0.0.1:<upstream port>``, so a worker given ``proxy.ports`` instead of the
learner's talks to the learner through it. One proxy is one *link*: give each worker its
own proxy to break one worker's link and not the others'. What the link does can be
changed at any time from the test:

* ``latency_ms`` (and ``jitter_ms``: each chunk's delay drawn uniformly within +- that much):
  one-way delay added to every byte, in both directions. Chunks are held
  in a FIFO with the time they may leave, so byte order is kept (lowering the delay
  never lets a later chunk overtake an earlier one).
* ``bandwidth``: bytes per second, per direction, shared by every connection of the
  link (``None``: unlimited).
* ``blackhole(True)`` / ``blackhole(False)``: a link outage (below); ``blackhole(True)`` returns
  once every connection has stopped, so the byte counters read right after it are final.
* ``reset()``: every open connection is closed with a TCP RST (``SO_LINGER`` 0) on both
  sides, like a NAT box or firewall forgetting the connection; new connections work.
* counters: ``bytes_up`` (client to upstream) and ``bytes_down`` forwarded so far,
  ``accepted`` connections, ``open_connections``, per port in ``stats()``.
* ``close()`` (or leaving the ``with`` block): every connection reset, the listening
  ports closed, every thread joined within a second.

**The outage model.** A cut cable, a dead switch or a firewall that starts dropping
packets does not lose bytes *of a TCP stream*: the sender keeps retransmitting what is
not acknowledged, its send buffer fills, its writes stall (``EAGAIN`` for ZeroMQ), and
if the link comes back before TCP gives up (minutes, ``tcp_retries2``) everything
arrives, in order, and the connection lives on. Neither end hears anything meanwhile,
and neither is told the link is down. So ``blackhole(True)`` *holds*: the proxy stops
reading and writing on every connection of the link, leaving what is in flight in its
own queue and the kernels' socket buffers; TCP flow control then stalls the senders,
just like unacknowledged data. Connections stay open. A connection accepted during the
outage is held the same way and reaches the upstream only when the link heals (a real
SYN would not get through either). ``blackhole(False)`` lets the held bytes flow on
and the streams, still intact, resume: a ZMTP peer sees a long pause, not corruption.

An outage that outlasts TCP ends with the connection dead; model that as
``blackhole(False, reset=True)`` (heal, then RST every connection that lived through
the outage). ``blackhole(True, drop=True)`` instead reads and throws away every byte
(closer to a middlebox that acknowledges and discards, and it keeps the senders' buffers
empty); since a stream with a hole is garbage to ZMTP, healing a dropping outage always
resets the connections that lost bytes, so both ends reconnect cleanly.

``listen_host`` and ``upstream_host`` (both 127.0.0.1 by default) let one run as the router between
network namespaces (tests/helpers/netns.py starts ``python -m tests.helpers.fault_proxy`` there).

Everything is plain threads and ``select`` on 127.0.0.1: one acceptor thread for the
listening ports and one thread per proxied connection (both directions), each woken by
its own socket pair when a setting changes.
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import random
import select
import signal
import socket
import struct
import threading
import time
from collections import deque
from collections.abc import Sequence

HOST = "127.0.0.1"
READ_BYTES = 65536
QUEUE_BYTES = 4 << 20  # most bytes a direction holds in its latency queue before it stops reading
JOIN_S = 1.0
IDLE_WAKE_S = 0.5  # a connection thread looks at its flags at least this often


def _rst_close(sock: socket.socket) -> None:
    """Close with a TCP RST instead of a FIN (SO_LINGER on, 0 seconds)."""
    with contextlib.suppress(OSError):
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
    with contextlib.suppress(OSError):
        sock.close()


class _Pacer:
    """A bandwidth cap shared by the connections of a link, one per direction: when may the next bytes go."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.free_at = 0.0

    def wait_s(self, rate: float | None, now: float) -> float:
        if not rate:
            return 0.0
        with self.lock:
            return max(0.0, self.free_at - now)

    def spend(self, rate: float | None, n: int, now: float) -> None:
        if rate:
            with self.lock:
                self.free_at = max(self.free_at, now) + n / rate


class _Direction:
    """One direction of a proxied connection: bytes read from ``src``, held until due, written to ``dst``."""

    def __init__(self, name: str, src: socket.socket | None, dst: socket.socket | None) -> None:
        self.name, self.src, self.dst = name, src, dst
        self.queue: deque[list] = deque()  # [due time, bytes not yet written]
        self.queued = 0
        self.eof = False  # src said FIN
        self.shut = False  # FIN passed on to dst
        self.last_due = 0.0

    def push(self, data: bytes, now: float, latency_s: float) -> None:
        due = max(now + latency_s, self.last_due)  # never ahead of an earlier chunk
        self.last_due = due
        self.queue.append([due, data])
        self.queued += len(data)

    def clear(self) -> None:
        self.queue.clear()
        self.queued = 0

    @property
    def done(self) -> bool:
        return self.shut


class _Connection(threading.Thread):
    """A client connection and its upstream twin, pumped both ways by one thread."""

    def __init__(self, proxy: FaultProxy, port_index: int, client: socket.socket) -> None:
        super().__init__(name=f"fault-proxy-conn-{port_index}", daemon=True)
        self.proxy, self.port_index, self.client = proxy, port_index, client
        self.upstream: socket.socket | None = None
        self.wake_r, self.wake_w = socket.socketpair()
        self.wake_r.setblocking(False)
        self.wake_w.setblocking(False)
        self.reset_requested = False
        self.seen_epoch = -1  # the proxy's settings epoch this thread acts on
        self.lost_bytes = False  # a dropping blackhole threw some of its bytes away
        self.held_through_outage = False  # open while the link was down
        self.up = _Direction("up", client, None)
        self.down = _Direction("down", None, client)
        client.setblocking(False)

    def wake(self) -> None:
        with contextlib.suppress(OSError):
            self.wake_w.send(b"x")

    # ------------------------------------------------------------ the loop
    def run(self) -> None:
        try:
            self._pump()
        finally:
            self._close(rst=self.reset_requested or self.proxy._stopping)
            self.proxy._forget(self)

    def _connect_upstream(self) -> bool:
        port = self.proxy.upstream_ports[self.port_index]
        try:
            up = socket.create_connection((self.proxy.upstream_host, port), timeout=2.0)
        except OSError:
            return False
        up.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        up.setblocking(False)
        self.upstream = up
        self.up.dst, self.down.src = up, up
        return True

    def _pump(self) -> None:
        p = self.proxy
        while True:
            epoch = p._epoch
            outage = p._blackholed  # read before the reset flag: a heal-with-reset sets that flag first
            self.seen_epoch = epoch  # (blackhole(True) waits for this: no byte moves after it returns)
            if p._stopping or self.reset_requested:
                self.reset_requested = True
                return
            now = time.monotonic()
            if outage:
                self.held_through_outage = True
            if self.upstream is None and not outage and not self._connect_upstream():
                self.reset_requested = True  # the upstream is not listening: refuse the client too
                return
            drop = outage and p._drop
            hold = outage and not p._drop
            reads, writes = [self.wake_r], []
            timeout = IDLE_WAKE_S
            for d in (self.up, self.down):
                if d.src is not None and not d.eof and not hold and (drop or d.queued < QUEUE_BYTES):
                    reads.append(d.src)
                if outage or d.dst is None or not d.queue:
                    continue
                wait = max(d.queue[0][0] - now, p._pacers[d.name].wait_s(p.bandwidth, now))
                if wait <= 0:
                    writes.append(d.dst)
                else:
                    timeout = min(timeout, wait)
            try:
                readable, writable, _ = select.select(reads, writes, [], timeout)
            except (OSError, ValueError):  # a socket closed under us
                self.reset_requested = True
                return
            if self.wake_r in readable:
                with contextlib.suppress(OSError):
                    self.wake_r.recv(4096)
            now = time.monotonic()
            for d in (self.up, self.down):
                if d.src is not None and d.src in readable and not self._read(d, now, drop):
                    return
                if d.dst is not None and d.dst in writable and not self._write(d, now):
                    return
                if d.eof and not d.queue and not d.shut and d.dst is not None and not outage:
                    with contextlib.suppress(OSError):
                        d.dst.shutdown(socket.SHUT_WR)
                    d.shut = True
            if self.up.done and self.down.done:
                return

    def _read(self, d: _Direction, now: float, drop: bool) -> bool:
        """False: the peer reset the connection (passed on as a reset of the other side)."""
        try:
            data = d.src.recv(READ_BYTES)
        except (BlockingIOError, InterruptedError):
            return True
        except OSError:
            self.reset_requested = True
            return False
        if not data:
            d.eof = True
            return True
        if drop:
            p = self.proxy
            with p._lock:  # against a heal deciding meanwhile which connections lost bytes
                self.lost_bytes = True
                p._stats[self.port_index]["dropped"] += len(data)
                if not p._blackholed:  # healed since this turn began: this stream has a hole now
                    self.reset_requested = True
                    p._stats[self.port_index]["resets"] += 1
            return not self.reset_requested
        d.push(data, now, self.proxy.delay_s())
        return True

    def _write(self, d: _Direction, now: float) -> bool:
        p = self.proxy
        head = d.queue[0]
        data = head[1]
        if p.bandwidth:
            data = data[: max(512, int(p.bandwidth * 0.02))]  # about 20 ms of the cap at a time
        try:
            n = d.dst.send(data)
        except (BlockingIOError, InterruptedError):
            return True
        except OSError as exc:
            if exc.errno in (errno.EAGAIN, errno.EWOULDBLOCK):
                return True
            self.reset_requested = True
            return False
        p._pacers[d.name].spend(p.bandwidth, n, now)
        p._count(self.port_index, d.name, n)
        d.queued -= n
        if n == len(head[1]):
            d.queue.popleft()
        else:
            head[1] = head[1][n:]
        return True

    def _close(self, rst: bool) -> None:
        for sock in (self.client, self.upstream):
            if sock is None:
                continue
            if rst:
                _rst_close(sock)
            else:
                with contextlib.suppress(OSError):
                    sock.close()
        for sock in (self.wake_r, self.wake_w):
            with contextlib.suppress(OSError):
                sock.close()


class FaultProxy:
    """One link: a loopback listening port per upstream port, and the faults it injects (module docstring)."""

    def __init__(
        self,
        upstream_ports: Sequence[int],
        latency_ms: float = 0.0,
        bandwidth: float | None = None,
        listen_ports: Sequence[int] | None = None,
        listen_host: str = HOST,
        upstream_host: str = HOST,
        jitter_ms: float = 0.0,
        seed: int = 0,
    ) -> None:
        self.upstream_ports = tuple(int(p) for p in upstream_ports)
        self.upstream_host = upstream_host
        self.latency_ms, self.jitter_ms = float(latency_ms), float(jitter_ms)
        self._jitter = random.Random(seed)
        self.bandwidth = bandwidth
        self._blackholed = False
        self._drop = False
        self._epoch = 0  # bumped by every blackhole change
        self._stopping = False
        self._lock = threading.Lock()
        self._conns: set[_Connection] = set()
        self._all_threads: list[threading.Thread] = []
        self._pacers = {"up": _Pacer(), "down": _Pacer()}
        self._stats = [{"up": 0, "down": 0, "dropped": 0, "accepted": 0, "resets": 0} for _ in self.upstream_ports]
        self._listeners: list[socket.socket] = []
        listen_ports = listen_ports or [0] * len(self.upstream_ports)
        try:
            for port in listen_ports:
                s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
                s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                s.bind((listen_host, port))
                s.listen(64)
                s.setblocking(False)
                self._listeners.append(s)
        except OSError:
            for s in self._listeners:
                s.close()
            raise
        self.ports = tuple(s.getsockname()[1] for s in self._listeners)
        self._wake_r, self._wake_w = socket.socketpair()
        self._acceptor = threading.Thread(target=self._accept_loop, name="fault-proxy-accept", daemon=True)
        self._acceptor.start()

    # ------------------------------------------------------------ controls
    def blackhole(self, on: bool, drop: bool = False, reset: bool = False) -> None:
        """Start (``on``) or end a link outage: held bytes by default, thrown away with ``drop`` (docstring).

        Ending it with ``reset`` RSTs every connection that was open during the outage; ending a
        dropping outage always does that for the connections that lost bytes.
        """
        with self._lock:
            conns = list(self._conns)
            if on:
                self._drop = drop
                self._blackholed = True
                self._epoch += 1
                for c in conns:
                    c.held_through_outage = True
            else:
                for c in conns:  # flagged before the outage ends, so not a held byte leaks out first
                    if (reset and c.held_through_outage) or (self._drop and c.lost_bytes):
                        c.reset_requested = True
                        self._stats[c.port_index]["resets"] += 1
                self._blackholed, self._drop = False, False
                self._epoch += 1
            epoch = self._epoch
        for c in conns:
            c.wake()
        if on:  # every connection thread has seen the outage: from now on not a byte moves
            deadline = time.monotonic() + JOIN_S
            while time.monotonic() < deadline and any(c.is_alive() and c.seen_epoch < epoch for c in conns):
                time.sleep(0.001)

    @property
    def blackholed(self) -> bool:
        return self._blackholed

    def delay_s(self) -> float:
        """One chunk's one-way delay: the latency, give or take a uniform jitter (never below 0)."""
        if not self.jitter_ms:
            return self.latency_ms / 1000.0
        return max(0.0, self.latency_ms + self._jitter.uniform(-self.jitter_ms, self.jitter_ms)) / 1000.0

    def set_latency(self, ms: float) -> None:
        self.latency_ms = float(ms)
        self._wake_all()

    def set_bandwidth(self, bytes_per_s: float | None) -> None:
        self.bandwidth = bytes_per_s
        self._wake_all()

    def reset(self) -> int:
        """RST every open connection (both sides); returns how many. New connections are accepted as usual."""
        with self._lock:
            conns = list(self._conns)
            for c in conns:
                c.reset_requested = True
                self._stats[c.port_index]["resets"] += 1
        for c in conns:
            c.wake()
        for c in conns:
            c.join(JOIN_S)
        return len(conns)

    # ------------------------------------------------------------ counters
    @property
    def bytes_up(self) -> int:
        with self._lock:
            return sum(s["up"] for s in self._stats)

    @property
    def bytes_down(self) -> int:
        with self._lock:
            return sum(s["down"] for s in self._stats)

    @property
    def accepted(self) -> int:
        with self._lock:
            return sum(s["accepted"] for s in self._stats)

    @property
    def open_connections(self) -> int:
        with self._lock:
            return len(self._conns)

    def stats(self) -> list[dict]:
        """Per listening port: bytes forwarded ``up``/``down``, ``dropped``, ``accepted``, ``resets``, ``open``."""
        with self._lock:
            opened = [sum(1 for c in self._conns if c.port_index == i) for i in range(len(self._stats))]
            return [{**s, "open": n} for s, n in zip(self._stats, opened, strict=True)]

    def _count(self, port_index: int, key: str, n: int) -> None:
        with self._lock:
            self._stats[port_index][key] += n

    # ------------------------------------------------------------ threads
    def _wake_all(self) -> None:
        with self._lock:
            conns = list(self._conns)
        for c in conns:
            c.wake()

    def _forget(self, conn: _Connection) -> None:
        with self._lock:
            self._conns.discard(conn)

    def _accept_loop(self) -> None:
        while not self._stopping:
            try:
                ready, _, _ = select.select([*self._listeners, self._wake_r], [], [], IDLE_WAKE_S)
            except (OSError, ValueError):
                return
            for s in ready:
                if s is self._wake_r:
                    continue
                try:
                    client, _ = s.accept()
                except OSError:
                    continue
                client.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                conn = _Connection(self, self._listeners.index(s), client)
                with self._lock:
                    conn.held_through_outage = self._blackholed
                    if self._stopping:
                        _rst_close(client)
                        conn._close(rst=True)
                        continue
                    self._conns.add(conn)
                    self._all_threads.append(conn)
                    self._stats[conn.port_index]["accepted"] += 1
                conn.start()

    def close(self) -> None:
        """Reset every connection, free the listening ports, join every thread (within about a second)."""
        if self._stopping:
            return
        with self._lock:
            self._stopping = True
            conns = list(self._conns)
        with contextlib.suppress(OSError):
            self._wake_w.send(b"x")
        for c in conns:
            c.wake()
        deadline = time.monotonic() + JOIN_S
        self._acceptor.join(max(0.0, deadline - time.monotonic()))
        for t in list(self._all_threads):
            t.join(max(0.0, deadline - time.monotonic()))
        for s in (*self._listeners, self._wake_r, self._wake_w):
            with contextlib.suppress(OSError):
                s.close()

    @property
    def alive_threads(self) -> int:
        """Threads of this proxy still running (0 after a clean :meth:`close`)."""
        return sum(t.is_alive() for t in (self._acceptor, *self._all_threads))

    def __enter__(self) -> FaultProxy:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def main(argv: list[str] | None = None) -> None:
    """One link as a process (a router namespace's): prints its ports, forwards until SIGTERM."""
    p = argparse.ArgumentParser(description="a fault-injecting TCP proxy (tests only)")
    p.add_argument("--listen-host", default=HOST)
    p.add_argument("--upstream-host", default=HOST)
    p.add_argument("--ports", required=True, help="upstream ports, comma-separated (listened on the same numbers)")
    p.add_argument("--latency-ms", type=float, default=0.0)
    p.add_argument("--jitter-ms", type=float, default=0.0)
    args = p.parse_args(argv)
    ports = [int(port) for port in args.ports.split(",")]
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    with FaultProxy(
        ports,
        latency_ms=args.latency_ms,
        jitter_ms=args.jitter_ms,
        listen_ports=ports,
        listen_host=args.listen_host,
        upstream_host=args.upstream_host,
    ) as proxy:
        print(f"listening {args.listen_host} {','.join(map(str, proxy.ports))}", flush=True)
        while not stop.wait(0.5):
            pass


if __name__ == "__main__":
    main()
