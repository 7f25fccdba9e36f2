"""Refused CURVE handshakes are named on both ends, and the allow-list hands over every key it denies."""

from __future__ import annotations

import queue
import socket
import threading
import time

import pytest
import zmq

from coma_dist.wire.auth import CurveKeys, load_client_keys, load_server_keys, make_keys, secure_client, secure_server
from coma_dist.wire.auth import start_authenticator as start_zap
from coma_dist.wire.handshakes import HandshakeWatch, classify, refusal_hint

HOST = "tcp://127.0.0.1"


@pytest.fixture
def keys(tmp_path):
    make_keys(tmp_path / "keys", ["worker"])
    return load_server_keys(tmp_path / "keys"), load_client_keys(tmp_path / "keys")


def _outcomes(watch: HandshakeWatch, want: str, timeout_s: float = 5.0) -> list[str]:
    seen: list[str] = []
    deadline = time.monotonic() + timeout_s
    while want not in seen and time.monotonic() < deadline:
        seen += [outcome for _, outcome in watch.poll()]
        time.sleep(0.02)
    return seen


def _client_keys(kind: str, client: CurveKeys) -> CurveKeys | None:
    if kind == "stranger":
        public, secret = zmq.curve_keypair()
        return CurveKeys(client.server_public, None, public, secret, None)
    if kind == "wrong_server":
        return CurveKeys(zmq.curve_keypair()[0], None, client.client_public, client.client_secret, None)
    return None if kind == "plaintext" else client


@pytest.mark.parametrize(
    "kind, server_sees, client_sees",
    [
        ("allowed", "ok", "ok"),
        ("stranger", "unknown_key", "unknown_key"),
        ("plaintext", "plaintext", "plaintext"),
        ("wrong_server", "wrong_server_key", "wrong_server_key"),
    ],
)
def test_each_refusal_is_classified_on_both_ends(ctx, keys, kind, server_sees, client_sees):
    server_keys, client = keys
    denied: queue.SimpleQueue[bytes] = queue.SimpleQueue()
    auth = start_zap(ctx, server_keys, on_denied=denied.put)
    try:
        server = ctx.socket(zmq.ROUTER)
        server.linger = 0
        secure_server(server, server_keys)
        port = server.bind_to_random_port(HOST)
        server_watch = HandshakeWatch({"control": server})
        dealer = ctx.socket(zmq.DEALER)
        dealer.linger = 0
        ck = _client_keys(kind, client)
        if ck is not None:
            secure_client(dealer, ck)
        client_watch = HandshakeWatch({"control": dealer})
        dealer.connect(f"{HOST}:{port}")
        assert server_sees in _outcomes(server_watch, server_sees)
        assert client_sees in _outcomes(client_watch, client_sees)
        if kind == "stranger":  # the allow-list handed the refused key over, and only that one
            assert denied.get(timeout=2) == ck.client_public
        else:
            assert denied.empty()
        client_watch.close()
        server_watch.close()
        dealer.close()
        server.close()
    finally:
        auth.stop()


def test_unknown_events_are_other_and_hints_say_what_to_change():
    assert classify(zmq.EVENT_HANDSHAKE_FAILED_PROTOCOL, zmq.PROTOCOL_ERROR_ZMTP_UNEXPECTED_COMMAND) == "other"
    assert classify(zmq.EVENT_CONNECTED, 0) == "other"
    assert "allow-list" in refusal_hint("unknown_key", b"K" * 40) and "K" * 40 in refusal_hint("unknown_key", b"K" * 40)
    assert "server.key" in refusal_hint("wrong_server_key", None)
    assert "CURVE" in refusal_hint("plaintext", None)


def test_a_connection_closed_during_the_handshake_reads_as_a_wrong_server_key_so_the_hint_names_both(ctx, keys):
    """A proxy whose learner is down accepts the TCP connection and closes it: the worker sees FAILED_NO_DETAIL,
    the event of a wrong server key. Before, its line named only the key, with confidence."""
    _, client = keys
    with socket.socket() as listener:
        listener.bind(("127.0.0.1", 0))
        listener.listen(8)

        def accept_and_close() -> None:
            while True:
                try:
                    conn, _ = listener.accept()
                except OSError:
                    return
                conn.close()

        threading.Thread(target=accept_and_close, daemon=True).start()
        worker = ctx.socket(zmq.DEALER)
        worker.linger = 0
        secure_client(worker, client)
        watch = HandshakeWatch({"control": worker})
        worker.connect(f"{HOST}:{listener.getsockname()[1]}")
        try:
            assert "wrong_server_key" in _outcomes(watch, "wrong_server_key")
        finally:
            watch.close()
            worker.close()
    hint = refusal_hint("wrong_server_key", None)
    assert "server.key" in hint and "closed during the handshake" in hint
