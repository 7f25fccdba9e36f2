"""What every wire module shares: the protocol version, the dtype whitelist, decoding limits, the
:class:`Message` record and :class:`WireError`.

A leaf (numpy only): ``messages.py`` (the schemas) and ``codec.py`` (the framing) both
build on it, and the codec calls the schemas, never the other way round.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

PROTOCOL_VERSION = 3

# wire dtype code -> numpy dtype; anything else is refused (no object, void or complex arrays)
DTYPES: dict[str, np.dtype] = {
    "f4": np.dtype("<f4"),
    "i4": np.dtype("<i4"),
    "i8": np.dtype("<i8"),
    "u1": np.dtype("u1"),
    "b1": np.dtype("?"),
}
CODES = {dt: code for code, dt in DTYPES.items()}


class WireError(ValueError):
    """A message that failed validation; ``reason`` is a short label (for counters and logs)."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason


@dataclass(frozen=True)
class Limits:
    """Caps applied while decoding (the socket's ZMQ_MAXMSGSIZE caps each frame before this)."""

    max_message_bytes: int = 64 * 1024 * 1024
    max_header_bytes: int = 1024 * 1024
    max_arrays: int = 16
    max_rank: int = 4


@dataclass
class Message:
    """One protocol message; ``body`` is its type's typed record once checked.

    :func:`~coma_dist.wire.messages.make` and the codec's decode both set it to the record
    (``messages.RECORDS``); it is typed ``Any`` here because the records are generated in
    ``messages.py`` and this module stays a leaf.
    """

    type: str
    body: Any = None
    arrays: dict[str, np.ndarray] = field(default_factory=dict)
    sender: str = ""
    seq: int = 0
    nbytes: int = 0  # size on the wire (set by decode)
