"""Optional CURVE security for the learner's three sockets, with a client-key allow-list.

CURVE encrypts every frame and proves to each worker that it reached the real learner (only the
holder of the server secret key can finish the handshake). It does not, by itself, check who the
*client* is: anyone who knows the server public key could connect, push episodes and read
parameters. So the learner also runs a ZAP handler that accepts only the client public keys found
in ``allowed/`` and denies every other key; plaintext clients already fail the handshake.

Files (made by ``coma keys DIR``, in pyzmq's certificate format)::

    DIR/server.key                server public key (every worker needs it)
    DIR/server.key_secret         server key pair (learner only)
    DIR/clients/NAME.key          client public key
    DIR/clients/NAME.key_secret   client key pair (the worker called NAME only)
    DIR/allowed/NAME.key          copy of the client public key: the learner's allow-list

Containers get single files (Docker and Kubernetes secrets), so each key can also be named on its
own: the server secret certificate, the allow-list as one file of ``public-key = "..."`` lines
(``cat DIR/allowed/*.key``), a worker's client secret certificate and the server public one.

The allow-list is read once, when the authenticator starts; restart the learner after editing it.
Every key it denies is handed to ``on_denied`` (from the authenticator's thread), so the learner can
count and log refusals. Call :func:`start_authenticator` before binding, and :func:`secure_server` /
:func:`secure_client` before ``bind`` / ``connect``: with no ZAP handler running, libzmq lets any
CURVE client in.
"""

from __future__ import annotations

import os
import re
import shutil
import tempfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import zmq
import zmq.auth
from zmq.auth.thread import ThreadAuthenticator

SERVER_NAME = "server"
CLIENTS_DIR = "clients"
ALLOWED_DIR = "allowed"
PUBLIC_SUFFIX = ".key"
SECRET_SUFFIX = ".key_secret"
SECRET_MODE = 0o600
_Z85_KEY_LEN = 40  # a 32-byte Curve25519 key in Z85 text
_CLIENT_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*")
_PUBLIC_LINE = re.compile(r'^\s*public-key\s*=\s*"([^"]*)"', re.MULTILINE)


class AuthError(ValueError):
    """A key file or folder is missing, malformed or would be overwritten."""


@dataclass(frozen=True)
class CurveKeys:
    """Z85 keys for one side; the fields the other side needs are None."""

    server_public: bytes
    server_secret: bytes | None = field(repr=False)  # kept out of logs and tracebacks
    client_public: bytes | None
    client_secret: bytes | None = field(repr=False)
    allowed: frozenset[bytes] | None  # the learner's allow-list of client public keys (Z85)
    allowed_from: str = ""  # where it was read, for messages


# -- making keys ------------------------------------------------------------------------------------


def make_keys(keys_dir: str | Path, clients: list[str], force: bool = False) -> None:
    """Write a server pair, one pair per client and the allow-list of those clients.

    Without ``force`` nothing existing is overwritten. With ``force`` the whole set is replaced:
    old client pairs and allow-list entries are removed too, so no key issued before stays trusted.
    """
    root = Path(keys_dir)
    _check_client_names(clients)
    targets = _planned_files(root, clients)
    if not force:
        existing = [str(p) for p in targets if p.exists()]
        if existing:
            raise AuthError(
                f"refusing to overwrite {', '.join(existing)}; use force=True (coma keys --force) "
                "to replace the whole key set"
            )
    for sub in (CLIENTS_DIR, ALLOWED_DIR):
        (root / sub).mkdir(parents=True, exist_ok=True)
    if force:
        _remove_certificates(root / CLIENTS_DIR, root / ALLOWED_DIR)
    _write_pair(root, SERVER_NAME)
    for name in clients:
        _write_pair(root / CLIENTS_DIR, name)
        shutil.copyfile(root / CLIENTS_DIR / f"{name}{PUBLIC_SUFFIX}", root / ALLOWED_DIR / f"{name}{PUBLIC_SUFFIX}")


def _check_client_names(clients: list[str]) -> None:
    if not clients:
        raise AuthError("at least one client name is needed")
    bad = [c for c in clients if not _CLIENT_NAME.fullmatch(c)]
    if bad:
        raise AuthError(f"bad client name(s) {bad}: use letters, digits, '_', '.', '-' (not starting with '.')")
    if len(set(clients)) != len(clients):
        raise AuthError(f"duplicate client names in {clients}")


def _planned_files(root: Path, clients: list[str]) -> list[Path]:
    files = [root / f"{SERVER_NAME}{PUBLIC_SUFFIX}", root / f"{SERVER_NAME}{SECRET_SUFFIX}"]
    for name in clients:
        files += [
            root / CLIENTS_DIR / f"{name}{PUBLIC_SUFFIX}",
            root / CLIENTS_DIR / f"{name}{SECRET_SUFFIX}",
            root / ALLOWED_DIR / f"{name}{PUBLIC_SUFFIX}",
        ]
    return files


def _remove_certificates(*folders: Path) -> None:
    for folder in folders:
        for path in folder.iterdir():
            if path.is_file() and path.name.endswith((PUBLIC_SUFFIX, SECRET_SUFFIX)):
                path.unlink()


def _write_pair(folder: Path, name: str) -> None:
    """Create the pair in a private (0700) scratch folder so the secret is never readable by others."""
    scratch = Path(tempfile.mkdtemp(prefix=".coma-keys-", dir=folder))
    try:
        public, secret = (Path(p) for p in zmq.auth.create_certificates(scratch, name))
        os.chmod(secret, SECRET_MODE)
        os.replace(secret, folder / secret.name)
        os.replace(public, folder / public.name)
    finally:
        shutil.rmtree(scratch, ignore_errors=True)


# -- loading keys -----------------------------------------------------------------------------------


def load_server_keys(
    keys_dir: str | Path = "", server_key_file: str | Path = "", allowed: str | Path = ""
) -> CurveKeys:
    """The learner's keys: the server pair and the allow-list (each from ``keys_dir`` unless named)."""
    root = Path(keys_dir) if keys_dir else None
    if root is None and not (server_key_file and allowed):
        raise AuthError(
            "CURVE needs a keys folder (--keys-dir) or both the server secret key file (--server-key) "
            "and the allow-list (--allowed)"
        )
    secret_path = Path(server_key_file) if server_key_file else root / f"{SERVER_NAME}{SECRET_SUFFIX}"
    public, secret = _read_pair(secret_path, "server secret key")
    allowed_path = Path(allowed) if allowed else root / ALLOWED_DIR
    return CurveKeys(public, secret, None, None, load_allowed_keys(allowed_path), str(allowed_path))


def load_allowed_keys(path: str | Path) -> frozenset[bytes]:
    """Client public keys from a folder of ``*.key`` certificates or from one file of ``public-key`` lines."""
    path = Path(path)
    if path.is_dir():
        keys = [_read_certificate(p)[0] for p in sorted(path.glob(f"*{PUBLIC_SUFFIX}"))]
    elif path.is_file():
        text = _read_text(path, "client allow-list")
        keys = [k.encode() for k in _PUBLIC_LINE.findall(text)]
        bad = [k for k in keys if len(k) != _Z85_KEY_LEN]
        if bad:
            raise AuthError(f"malformed key in {path}: expected {_Z85_KEY_LEN} Z85 characters, got {len(bad[0])}")
    else:
        raise AuthError(
            f"client allow-list not found: {path} (a folder of *{PUBLIC_SUFFIX} files, or one file "
            f"of their public-key lines; make one with `coma keys DIR`)"
        )
    if not keys:
        raise AuthError(
            f"{path} holds no client public keys (*{PUBLIC_SUFFIX} / public-key lines): no worker could connect"
        )
    return frozenset(keys)


def load_client_keys(
    keys_dir: str | Path = "",
    client: str | None = None,
    client_key_file: str | Path = "",
    server_key_file: str | Path = "",
) -> CurveKeys:
    """A worker's keys: the server public key plus one client pair.

    The pair is ``client_key_file``, else ``keys_dir/clients/<client>.key_secret``, else the only
    pair in ``keys_dir/clients/`` (a machine that was given one client file needs no name).
    """
    root = Path(keys_dir) if keys_dir else None
    if root is None and not (client_key_file and server_key_file):
        raise AuthError(
            "CURVE needs a keys folder (--keys-dir) or both the client secret key file (--client-key) "
            "and the server public key file (--server-key)"
        )
    server_path = Path(server_key_file) if server_key_file else root / f"{SERVER_NAME}{PUBLIC_SUFFIX}"
    if not server_path.is_file():
        raise AuthError(f"server public key not found: {server_path} (copy it from the learner's keys folder)")
    server_public, _ = _read_certificate(server_path)
    if client_key_file:
        client_path = Path(client_key_file)
    else:
        name = client if client else _only_client(root / CLIENTS_DIR)
        client_path = root / CLIENTS_DIR / f"{name}{SECRET_SUFFIX}"
        if not client_path.is_file():
            known = ", ".join(_client_names(root / CLIENTS_DIR)) or "none"
            raise AuthError(f"client secret key not found: {client_path} (clients there: {known})")
    public, secret = _read_pair(client_path, "client secret key")
    return CurveKeys(server_public, None, public, secret, None)


def _client_names(folder: Path) -> list[str]:
    if not folder.is_dir():
        return []
    return sorted(p.name[: -len(SECRET_SUFFIX)] for p in folder.glob(f"*{SECRET_SUFFIX}"))


def _only_client(folder: Path) -> str:
    names = _client_names(folder)
    if len(names) == 1:
        return names[0]
    if not names:
        raise AuthError(f"no client secret key (*{SECRET_SUFFIX}) found in {folder}")
    raise AuthError(
        f"{folder} holds several client keys ({', '.join(names)}); name the one to use with "
        f"--client-name NAME (or --client-key FILE)"
    )


def _read_pair(path: Path, what: str) -> tuple[bytes, bytes]:
    if not path.is_file():
        raise AuthError(f"{what} not found: {path} (make one with `coma keys {path.parent}`)")
    public, secret = _read_certificate(path)
    if secret is None:  # before the mode: a public key (0644 by design) is the wrong file, not a loose one
        raise AuthError(f"{path} holds no secret-key line; is it the public {PUBLIC_SUFFIX} file?")
    _check_private(path, what)
    return public, secret


def _check_private(path: Path, what: str) -> None:
    """A secret key every user of the machine may read (or write) is refused, as ssh refuses such a key: group
    access stays allowed (Kubernetes hands a secret to the pod's fsGroup as 0440)."""
    mode = path.stat().st_mode & 0o777
    if mode & 0o007:
        raise AuthError(
            f"{what} {path} is open to every user (mode {mode:04o}): anyone on this machine could read the key and "
            f"join or impersonate the learner; chmod 600 {path} (0640 / 0440 where a group must read it)"
        )


def _read_text(path: Path, what: str) -> str:
    try:
        return path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise AuthError(f"cannot read {what} {path}: {exc}") from exc


def _read_certificate(path: Path) -> tuple[bytes, bytes | None]:
    _read_text(path, "CURVE certificate")  # an unreadable file is named as such, not as a parse error
    try:
        public, secret = zmq.auth.load_certificate(path)
    except (OSError, ValueError) as exc:
        raise AuthError(f"cannot read CURVE certificate {path}: {exc}") from exc
    if public is None:
        raise AuthError(f"{path} holds no public-key line: not a CURVE certificate")
    for key in (public, secret):
        if key is not None and len(key) != _Z85_KEY_LEN:
            raise AuthError(f"malformed key in {path}: expected {_Z85_KEY_LEN} Z85 characters, got {len(key)}")
    return public, secret


# -- sockets ----------------------------------------------------------------------------------------


class AllowList:
    """pyzmq's credentials provider: admit the listed client keys, hand each denied one to ``on_denied``."""

    def __init__(self, keys: frozenset[bytes], on_denied: Callable[[bytes], None] | None = None) -> None:
        self.keys, self.on_denied = keys, on_denied

    def callback(self, _domain: str, key: bytes) -> bool:
        allowed = key in self.keys
        if not allowed and self.on_denied is not None:
            self.on_denied(key)
        return allowed


def start_authenticator(
    context: zmq.Context, keys: CurveKeys, on_denied: Callable[[bytes], None] | None = None
) -> ThreadAuthenticator:
    """Start a ZAP handler on ``context`` that admits only the client keys in ``keys.allowed``.

    ``on_denied(z85_public_key)`` runs in the handler's thread for every refused handshake. The
    caller stops it (``auth.stop()``) before terminating the context. One per context.
    """
    if not keys.allowed:
        raise AuthError(f"no client public keys in the allow-list {keys.allowed_from or '(none given)'}")
    auth = ThreadAuthenticator(context)
    try:
        auth.start()
    except zmq.ZMQError as exc:
        raise AuthError(f"cannot start the ZAP authenticator (one already runs on this context?): {exc}") from exc
    auth.configure_curve_callback(domain="*", credentials_provider=AllowList(keys.allowed, on_denied))
    return auth


def secure_server(sock: zmq.Socket, keys: CurveKeys) -> None:
    """Make ``sock`` a CURVE server with the learner's pair."""
    _check_unused(sock, "secure_server", "bind")
    if keys.server_secret is None:
        raise AuthError("secure_server needs the server secret key (use load_server_keys)")
    sock.curve_secretkey = keys.server_secret
    sock.curve_publickey = keys.server_public
    sock.curve_server = True


def secure_client(sock: zmq.Socket, keys: CurveKeys) -> None:
    """Make ``sock`` a CURVE client that trusts only the learner's public key."""
    _check_unused(sock, "secure_client", "connect")
    if keys.client_public is None or keys.client_secret is None:
        raise AuthError("secure_client needs a client key pair (use load_client_keys)")
    sock.curve_secretkey = keys.client_secret
    sock.curve_publickey = keys.client_public
    sock.curve_serverkey = keys.server_public


def _check_unused(sock: zmq.Socket, caller: str, verb: str) -> None:
    """Security options set after bind/connect do not apply to that endpoint; fail loudly instead."""
    if sock.get(zmq.LAST_ENDPOINT):
        raise AuthError(f"{caller} must be called before {verb}")
