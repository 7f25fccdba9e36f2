"""What happened to a socket's CURVE handshakes, from libzmq's monitor events.

A refused handshake never reaches Python as a message: libzmq drops the connection and
retries. Its monitor events say why, on both ends, so the learner can count refusals by
reason and a worker can say it was refused instead of "no answer from the learner":

=====================  ===========================================  =====================
reason                 learner sees                                 worker sees
=====================  ===========================================  =====================
``unknown_key``        ZAP denied the client key (the allow-list)   FAILED_AUTH (400)
``plaintext``          a peer without CURVE (mechanism mismatch)    the same
``wrong_server_key``   a client encrypting for another server key   FAILED_NO_DETAIL
=====================  ===========================================  =====================

The learner's side cannot always tell the last two apart: libzmq reports some plaintext peers
with a cryptographic protocol error rather than a mechanism mismatch, so the learner's line for
``wrong_server_key`` names both causes. Nor can a worker be sure of its FAILED_NO_DETAIL: libzmq
reports the same event for a connection closed during the handshake, which is what a TCP proxy or
load balancer in front of a learner that is down or restarting does (accept, then close), so the
worker's line names both causes too.
"""

from __future__ import annotations

import contextlib

import zmq
from zmq.utils.monitor import parse_monitor_message

WATCHED = (
    zmq.EVENT_HANDSHAKE_FAILED_PROTOCOL
    | zmq.EVENT_HANDSHAKE_FAILED_AUTH
    | zmq.EVENT_HANDSHAKE_FAILED_NO_DETAIL
    | zmq.EVENT_HANDSHAKE_SUCCEEDED
)
FAILURE_REASONS = ("unknown_key", "plaintext", "wrong_server_key", "other")
# the learner's log line for each failure it sees (an unknown key is named with the key itself)
LEARNER_HINTS = {
    "plaintext": "a peer without CURVE keys (a worker started without --keys-dir / --client-key?)",
    "wrong_server_key": (
        "the handshake failed in its cryptography: a client that encrypted for another server key (a stale "
        "server.key on that worker?) or, as libzmq reports some of them, a peer without CURVE keys (a worker "
        "started without --keys-dir / --client-key?)"
    ),
    "other": "a malformed or unexpected handshake",
}

_CRYPTO = (zmq.PROTOCOL_ERROR_ZMTP_CRYPTOGRAPHIC, zmq.PROTOCOL_ERROR_ZMTP_KEY_EXCHANGE)


def classify(event: int, value: int) -> str:
    """``ok``, ``disconnected`` or one of :data:`FAILURE_REASONS` for a monitor event."""
    if event == zmq.EVENT_DISCONNECTED:  # only seen by a watch asked for it (the worker's)
        return "disconnected"
    if event == zmq.EVENT_HANDSHAKE_SUCCEEDED:
        return "ok"
    if event == zmq.EVENT_HANDSHAKE_FAILED_AUTH:
        return "unknown_key"
    if event == zmq.EVENT_HANDSHAKE_FAILED_PROTOCOL:
        if value == zmq.PROTOCOL_ERROR_ZMTP_MECHANISM_MISMATCH:
            return "plaintext"
        return "wrong_server_key" if value in _CRYPTO else "other"
    if event == zmq.EVENT_HANDSHAKE_FAILED_NO_DETAIL:  # a client whose server key is not the learner's
        return "wrong_server_key"
    return "other"


class HandshakeWatch:
    """Monitor sockets (set up before bind/connect) and hand back their handshake outcomes."""

    def __init__(self, sockets: dict[str, zmq.Socket], events: int = WATCHED) -> None:
        self._monitors = {name: (sock, sock.get_monitor_socket(events)) for name, sock in sockets.items()}

    def poll(self) -> list[tuple[str, str]]:
        """(socket name, outcome) for every event waiting; never blocks."""
        seen = []
        for name, (_, monitor) in self._monitors.items():
            while monitor.poll(0, zmq.POLLIN):
                event = parse_monitor_message(monitor.recv_multipart())
                seen.append((name, classify(int(event["event"]), int(event["value"]))))
        return seen

    def close(self) -> None:
        for sock, monitor in self._monitors.values():
            with contextlib.suppress(zmq.ZMQError):  # the socket is already closed
                sock.disable_monitor()
            monitor.close(linger=0)
        self._monitors = {}


def refusal_hint(reason: str, client_public: bytes | None) -> str:
    """The worker's line for a refused handshake: what the learner did and what to change."""
    key = client_public.decode() if client_public else "?"
    if reason == "unknown_key":
        return (
            f"refused by the learner: this worker's public key {key} is not in its allow-list (add the "
            "client's .key to the learner's allowed keys and restart it with --resume auto)"
        )
    if reason == "wrong_server_key":
        return (
            "CURVE handshake failed: this worker's server public key is not the learner's (copy its server.key), "
            "or the connection closed during the handshake (a proxy or load balancer whose learner is down or "
            "restarting; that passes by itself)"
        )
    if reason == "plaintext":
        return (
            "CURVE handshake failed: one side uses CURVE and the other does not (give both keys, or neither "
            "on loopback)"
        )
    return "CURVE handshake with the learner failed"
