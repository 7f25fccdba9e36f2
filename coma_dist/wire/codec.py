"""The envelope: a msgpack header plus raw array frames, decoded without trusting a byte.

A message on the wire is either

* multipart: ``[header, array_0, array_1, ...]`` (episodes, control), or
* one frame: ``u32 header length | header | pad to 8 | array_0 | pad | array_1 ...``
  (parameters, because a CONFLATE subscriber keeps only single-frame messages).

The header is a msgpack map ``{"p": protocol, "t": type, "s": sender, "q": seq,
"b": body, "a": [[name, dtype, shape], ...]}``. Arrays travel as raw C-order bytes and
decode as read-only ``np.frombuffer`` views of the received frames (no copy). Decoding
checks, before any array is touched: total size, frame count, header size and
structure, protocol version, message type, the body against the type's schema
(``messages.py``), dtype whitelist, rank, and that every frame's length equals its
declared shape. Every failure raises :class:`WireError` with a short ``reason`` used
as a metrics label; nothing is pickled and nothing is evaluated.

The codec does the framing only: the message record, error type, limits and dtypes are
``base.py``'s, the schemas ``messages.py``'s. A body goes out as its typed record's plain
map (``Body.to_dict``) and comes back, once checked, as the type's record.
"""

from __future__ import annotations

import math
import struct

import msgpack
import numpy as np

from coma_dist.wire.base import CODES, DTYPES, PROTOCOL_VERSION, Limits, Message, WireError
from coma_dist.wire.messages import Body, check_message

_LEN = struct.Struct("<I")
_DEFAULT_LIMITS = Limits()


def _header(msg: Message, arrays: list[tuple[str, np.ndarray]]) -> bytes:
    specs = []
    for name, arr in arrays:
        code = CODES.get(arr.dtype.newbyteorder("<") if arr.dtype.byteorder == ">" else arr.dtype)
        if code is None:
            raise TypeError(f"array {name!r}: dtype {arr.dtype} cannot go on the wire (allowed: {sorted(DTYPES)})")
        specs.append([name, code, list(arr.shape)])
    if not isinstance(msg.body, Body):  # a map here was never checked: only make() or decode builds a body
        raise TypeError(
            f"{msg.type!r} message: body must be a typed record (messages.make builds one), "
            f"got {type(msg.body).__name__}"
        )
    head = {"p": PROTOCOL_VERSION, "t": msg.type, "s": msg.sender, "q": msg.seq, "b": msg.body.to_dict(), "a": specs}
    return msgpack.packb(head, use_bin_type=True)


def _contiguous(msg: Message) -> list[tuple[str, np.ndarray]]:
    """C-order, little-endian copies where needed (a big-endian array is byte-swapped, not relabelled)."""
    out = []
    for k, v in msg.arrays.items():
        a = np.asarray(v)
        out.append((k, np.ascontiguousarray(a, dtype=a.dtype.newbyteorder("<"))))
    return out


def encode(msg: Message) -> list:
    """Multipart frames: the header, then each array's buffer (sent without a copy)."""
    arrays = _contiguous(msg)
    return [_header(msg, arrays), *(memoryview(a).cast("B") if a.size else b"" for _, a in arrays)]


def _pad(n: int) -> int:
    return -n % 8


def encode_single(msg: Message) -> bytes:
    """One frame with 8-byte aligned arrays (for CONFLATE sockets)."""
    arrays = _contiguous(msg)
    head = _header(msg, arrays)
    parts = [_LEN.pack(len(head)), head, b"\0" * _pad(4 + len(head))]
    for _, a in arrays:
        raw = a.tobytes()
        parts += [raw, b"\0" * _pad(len(raw))]
    return b"".join(parts)


def _buffer(frame) -> memoryview:
    """bytes, a zmq.Frame (copy=False) or a memoryview -> a flat byte memoryview."""
    buf = getattr(frame, "buffer", frame)
    view = memoryview(buf)
    return view.cast("B") if view.format != "B" or view.ndim != 1 else view


def _parse_header(raw: memoryview, limits: Limits) -> dict:
    if len(raw) > limits.max_header_bytes:
        raise WireError("oversized", f"header of {len(raw)} bytes (limit {limits.max_header_bytes})")
    try:
        head = msgpack.unpackb(
            raw,
            raw=False,
            strict_map_key=True,
            use_list=True,
            max_bin_len=0,
            max_ext_len=0,
            max_str_len=limits.max_header_bytes,
            max_array_len=65536,
            max_map_len=65536,
        )
    except Exception as exc:  # msgpack raises many types on hostile input; all mean the same to us
        raise WireError("garbage", f"header is not msgpack ({type(exc).__name__})") from None
    if not isinstance(head, dict) or not {"p", "t", "s", "q", "b", "a"} <= head.keys():
        raise WireError("garbage", "header is not an envelope map")
    if type(head["p"]) is not int or head["p"] != PROTOCOL_VERSION:
        raise WireError("version", f"protocol {head['p']!r}, expected {PROTOCOL_VERSION}")
    if not isinstance(head["t"], str) or not isinstance(head["s"], str) or len(head["s"]) > 128:
        raise WireError("fields", "type and sender must be short strings")
    if type(head["q"]) is not int or not isinstance(head["b"], dict) or not isinstance(head["a"], list):
        raise WireError("fields", "seq must be an int, body a map, arrays a list")
    if len(head["a"]) > limits.max_arrays:
        raise WireError("frames", f"{len(head['a'])} arrays (limit {limits.max_arrays})")
    return head


def _array_spec(spec, limits: Limits) -> tuple[str, np.dtype, tuple[int, ...], int]:
    if not (isinstance(spec, list) and len(spec) == 3 and isinstance(spec[0], str) and isinstance(spec[2], list)):
        raise WireError("fields", "array spec must be [name, dtype, shape]")
    name, code, shape = spec
    if not isinstance(code, str) or code not in DTYPES:
        raise WireError("dtype", f"array {name!r} has dtype {code!r} (allowed: {sorted(DTYPES)})")
    if len(shape) > limits.max_rank or not all(type(d) is int and 0 <= d < 1 << 31 for d in shape):
        raise WireError("shape", f"array {name!r} has shape {shape!r}")
    dtype = DTYPES[code]
    nbytes = math.prod(shape) * dtype.itemsize  # Python ints: an int64 product can wrap to a small size
    if nbytes > limits.max_message_bytes:
        raise WireError("oversized", f"array {name!r} declares {nbytes} bytes")
    return name, dtype, tuple(shape), nbytes


def _finish(head: dict, buffers: list[memoryview], limits: Limits, nbytes: int) -> Message:
    arrays: dict[str, np.ndarray] = {}
    for spec, buf in zip(head["a"], buffers, strict=True):
        name, dtype, shape, size = _array_spec(spec, limits)
        if len(buf) != size:
            raise WireError("size", f"array {name!r}: {len(buf)} bytes for shape {list(shape)} {dtype}")
        if name in arrays:
            raise WireError("fields", f"array {name!r} appears twice")
        if dtype == np.bool_ and size and int(np.frombuffer(buf, np.uint8).max()) > 1:
            raise WireError("values", f"array {name!r}: bool bytes other than 0 and 1")
        arr = np.frombuffer(buf, dtype=dtype).reshape(shape) if size else np.zeros(shape, dtype)
        arr.flags.writeable = False  # zmq.Frame buffers are writable; a decoded message must not be
        arrays[name] = arr
    msg = Message(type=head["t"], body=head["b"], arrays=arrays, sender=head["s"], seq=head["q"], nbytes=nbytes)
    check_message(msg)
    return msg


def decode(frames: list, limits: Limits = _DEFAULT_LIMITS) -> Message:
    """Multipart frames (bytes or zmq.Frame) -> a validated :class:`Message`."""
    if not frames:
        raise WireError("frames", "empty message")
    buffers = [_buffer(f) for f in frames]
    total = sum(len(b) for b in buffers)
    if total > limits.max_message_bytes:
        raise WireError("oversized", f"{total} bytes (limit {limits.max_message_bytes})")
    head = _parse_header(buffers[0], limits)
    if len(head["a"]) != len(buffers) - 1:
        raise WireError("frames", f"{len(buffers) - 1} array frames for {len(head['a'])} declared arrays")
    return _finish(head, buffers[1:], limits, total)


def decode_single(frame, limits: Limits = _DEFAULT_LIMITS) -> Message:
    """One frame from :func:`encode_single` -> a validated :class:`Message`."""
    buf = _buffer(frame)
    if len(buf) > limits.max_message_bytes:
        raise WireError("oversized", f"{len(buf)} bytes (limit {limits.max_message_bytes})")
    if len(buf) < _LEN.size:
        raise WireError("truncated", f"{len(buf)} bytes")
    (hlen,) = _LEN.unpack_from(buf)
    if _LEN.size + hlen > len(buf):
        raise WireError("truncated", f"header of {hlen} bytes in a {len(buf)}-byte frame")
    head = _parse_header(buf[_LEN.size : _LEN.size + hlen], limits)
    offset = _LEN.size + hlen
    offset += _pad(offset)
    buffers = []
    for spec in head["a"]:
        _, _, _, size = _array_spec(spec, limits)
        if offset + size > len(buf):
            raise WireError("truncated", f"array data runs past the end of the {len(buf)}-byte frame")
        buffers.append(buf[offset : offset + size])
        offset += size + _pad(size)
    if offset != len(buf):
        raise WireError("size", f"{len(buf) - offset} trailing bytes")
    return _finish(head, buffers, limits, len(buf))
