"""Every socket of the service in one place: who binds, who connects, and the limits on each.

====================  ===============  =================  ==========================================
socket                learner          worker             limits
====================  ===============  =================  ==========================================
episodes              PULL bind        PUSH connect       worker SNDHWM ``send_hwm`` (backpressure),
                                                          learner RCVHWM 2 per worker, MAXMSGSIZE
params                PUB bind         SUB connect        CONFLATE on SUB (newest parameters win),
                                                          learner SNDHWM 2 (a slow worker is skipped)
control               ROUTER bind      DEALER connect     ROUTER_MANDATORY (no silent drops),
                                                          MAXMSGSIZE, HWM 64
====================  ===============  =================  ==========================================

Every socket has LINGER 0 so a daemon never hangs on exit, and receiving sockets
carry ZMQ_MAXMSGSIZE: libzmq disconnects a peer that sends a larger frame before a
byte of it reaches Python. With ``cluster.curve`` every socket is CURVE-encrypted and
the learner's ZAP authenticator admits only the client keys in the allow-list
(``coma_dist/wire/auth.py``).
"""

from __future__ import annotations

from dataclasses import dataclass

import zmq


@dataclass(frozen=True)
class Endpoints:
    host: str
    episode_port: int
    param_port: int
    control_port: int

    def url(self, port: int) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"tcp://{host}:{port}"


@dataclass
class LearnerSockets:
    episodes: zmq.Socket  # PULL
    params: zmq.Socket  # PUB
    control: zmq.Socket  # ROUTER
    endpoints: Endpoints  # the ports actually bound

    def close(self) -> None:
        for sock in (self.episodes, self.params, self.control):
            sock.close(linger=0)


@dataclass
class WorkerSockets:
    episodes: zmq.Socket  # PUSH
    params: zmq.Socket  # SUB
    control: zmq.Socket  # DEALER

    def close(self) -> None:
        for sock in (self.episodes, self.params, self.control):
            sock.close(linger=0)


def _bind(sock: zmq.Socket, host: str, port: int) -> int:
    """Bind ``port`` (0: a free one) and return the port bound."""
    if port == 0:
        return sock.bind_to_random_port(Endpoints(host, 0, 0, 0).url(0).rsplit(":", 1)[0])
    sock.bind(Endpoints(host, 0, 0, 0).url(port))
    return port


def bind_learner(ctx: zmq.Context, ends: Endpoints, max_message_bytes: int, keys=None) -> LearnerSockets:
    """The learner's three sockets, bound (port 0 picks a free port; ``endpoints`` says which)."""
    from coma_dist.wire.auth import secure_server

    episodes, params, control = ctx.socket(zmq.PULL), ctx.socket(zmq.PUB), ctx.socket(zmq.ROUTER)
    try:
        return _bind_learner(episodes, params, control, ends, max_message_bytes, keys, secure_server)
    except BaseException:  # a port taken or an address that cannot be bound: no socket left open to block term()
        for sock in (episodes, params, control):
            sock.close(linger=0)
        raise


def _bind_learner(episodes, params, control, ends: Endpoints, max_message_bytes: int, keys, secure) -> LearnerSockets:
    for sock in (episodes, params, control):
        sock.setsockopt(zmq.LINGER, 0)
        sock.setsockopt(zmq.IPV6, 1)  # also binds IPv6 addresses (::1, ::); IPv4 ones work as before
        if keys is not None:
            secure(sock, keys)
    for sock in (episodes, control):
        sock.setsockopt(zmq.MAXMSGSIZE, max_message_bytes)
    episodes.setsockopt(zmq.RCVHWM, 2)  # 1 starves a CURVE PULL in libzmq 4.3.5 (poll says POLLIN, recv EAGAIN)
    params.setsockopt(zmq.SNDHWM, 2)
    control.setsockopt(zmq.ROUTER_MANDATORY, 1)
    control.setsockopt(zmq.SNDHWM, 64)
    control.setsockopt(zmq.RCVHWM, 64)
    bound = Endpoints(
        ends.host,
        _bind(episodes, ends.host, ends.episode_port),
        _bind(params, ends.host, ends.param_port),
        _bind(control, ends.host, ends.control_port),
    )
    return LearnerSockets(episodes, params, control, bound)


def connect_worker(
    ctx: zmq.Context, ends: Endpoints, identity: bytes, send_hwm: int, max_message_bytes: int, keys=None, watch=None
) -> WorkerSockets:
    """A worker's three sockets, connected; subscribe before asking for a snapshot (Clone pattern).

    ``watch(control_socket)`` runs before anything connects (to monitor its handshakes).
    """
    from coma_dist.wire.auth import secure_client

    episodes, params, control = ctx.socket(zmq.PUSH), ctx.socket(zmq.SUB), ctx.socket(zmq.DEALER)
    for sock in (episodes, params, control):
        sock.setsockopt(zmq.LINGER, 0)
        sock.setsockopt(zmq.IPV6, 1)  # a learner at an IPv6 address (--learner ::1)
        if keys is not None:
            secure_client(sock, keys)
    episodes.setsockopt(zmq.SNDHWM, send_hwm)
    params.setsockopt(zmq.CONFLATE, 1)
    params.setsockopt(zmq.SUBSCRIBE, b"")
    for sock in (params, control):
        sock.setsockopt(zmq.MAXMSGSIZE, max_message_bytes)
    control.setsockopt(zmq.IDENTITY, identity)
    control.setsockopt(zmq.SNDHWM, 64)
    control.setsockopt(zmq.RCVHWM, 64)
    if watch is not None:
        watch(control)
    episodes.connect(ends.url(ends.episode_port))
    params.connect(ends.url(ends.param_port))
    control.connect(ends.url(ends.control_port))
    return WorkerSockets(episodes, params, control)


LOOPBACK_HOSTS = ("localhost", "::1")


def is_loopback(host: str) -> bool:
    """Only this machine can reach ``host`` (127.0.0.0/8, ::1, localhost)."""
    return host in LOOPBACK_HOSTS or host.startswith("127.")


def check_exposure(c) -> None:
    """Refuse to listen beyond this machine in plaintext unless the operator said ``--insecure``."""
    if not is_loopback(c.host) and not c.curve and not c.insecure:
        raise ValueError(
            f"refusing to bind {c.host} without CURVE: anyone who can reach ports "
            f"{c.episode_port}-{c.control_port} could join, send episodes and read the policy. "
            "Give keys (--keys-dir DIR from `coma keys DIR`), bind 127.0.0.1, or say --insecure "
            "(cluster.insecure=true) on a network you trust"
        )
