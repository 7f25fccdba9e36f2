"""Message types of the learner <-> worker protocol and the schema each one must satisfy.

Who sends what (docs/protocol.md has the sequence diagrams):

=============  =====================  ========  ============================================
type           direction              socket    carries
=============  =====================  ========  ============================================
hello          worker -> learner      control   worker id, env spec (or null), battles, seed (or null)
welcome        learner -> worker      control   session, version, epsilon, config, spec, params, index, seed
refuse         learner -> worker      control   why the hello was refused
heartbeat      both ways              control   liveness (+ the sender's version; a worker's CPU counters)
credit         learner -> worker      control   how many more episodes the worker may send (or: revoked)
params         learner -> workers     params    session, version, epsilon, params (one frame)
episodes       worker -> learner      episodes  finished episodes, packed (``wire/episodes.py``)
eval_task      learner -> worker      control   task id, params, battles, seed, greedy
eval_result    worker -> learner      control   task id, per-battle return, win, length
bye            both ways              control   a clean goodbye (reason)
=============  =====================  ========  ============================================

:func:`check_message` is called by the codec on every decoded message: the type must be
known, every body field present with the right type and bounded size, and exactly the
declared arrays present with the declared dtype and rank. Semantic checks that need the
env spec (episode shapes, action ranges) live in ``wire/episodes.py``.
"""

from __future__ import annotations

import math

from coma_dist.wire.base import DTYPES, Message, WireError

HELLO, WELCOME, REFUSE, HEARTBEAT = "hello", "welcome", "refuse", "heartbeat"
PARAMS, EPISODES, EVAL_TASK, EVAL_RESULT, BYE = "params", "episodes", "eval_task", "eval_result", "bye"
CREDIT = "credit"

_INT_BOUND = 1 << 62
_STR_LIMIT = 256

# body field -> accepted python types ("map" fields are plain msgpack maps, checked by their user)
BODIES: dict[str, dict[str, tuple[type, ...]]] = {
    HELLO: {"worker": (str,), "pid": (int,), "host": (str,), "spec": (dict, type(None)), "envs": (int,),
            "seed": (int, type(None))},
    WELCOME: {"session": (str,), "version": (int,), "epsilon": (float,), "config": (dict,), "spec": (dict,),
              "heartbeat_s": (float,), "liveness": (int,), "worker_index": (int,), "seed": (int,)},
    REFUSE: {"reason": (str,)},
    HEARTBEAT: {"version": (int,), "session": (str,), "stats": (dict,)},
    CREDIT: {"episodes": (int,), "session": (str,), "revoke": (bool,)},
    PARAMS: {"session": (str,), "version": (int,), "epsilon": (float,)},
    EPISODES: {"session": (str,)},
    EVAL_TASK: {"task": (str,), "session": (str,), "version": (int,), "episodes": (int,), "seed": (int,),
                "greedy": (bool,)},
    EVAL_RESULT: {"task": (str,)},
    BYE: {"reason": (str,)},
}

# arrays each type carries: name -> (dtype code, rank)
ARRAYS: dict[str, dict[str, tuple[str, int]]] = {
    WELCOME: {"params": ("f4", 1)},
    PARAMS: {"params": ("f4", 1)},
    EVAL_TASK: {"params": ("f4", 1)},
    EVAL_RESULT: {"returns": ("f4", 1), "won": ("b1", 1), "lengths": ("i4", 1)},
    EPISODES: {
        "obs": ("f4", 3), "state": ("f4", 2), "avail": ("b1", 3), "actions": ("i8", 2), "probs": ("f4", 2),
        "version": ("i8", 1), "epsilon": ("f4", 1), "reward": ("f4", 1), "terminated": ("b1", 1),
        "truncated": ("b1", 1), "lengths": ("i4", 1), "won": ("b1", 1),
    },
}


def _check_value(where: str, value: object, types: tuple[type, ...]) -> None:
    if isinstance(value, bool) and bool not in types:
        raise WireError("fields", f"{where} must be {types[0].__name__}, got bool")
    if float in types and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    if not isinstance(value, types):
        raise WireError("fields", f"{where} must be {types[0].__name__}, got {type(value).__name__}")
    if isinstance(value, int) and not -_INT_BOUND < value < _INT_BOUND:
        raise WireError("fields", f"{where} out of range")
    if isinstance(value, float) and not math.isfinite(value):
        raise WireError("fields", f"{where} is not finite")
    if isinstance(value, str) and len(value) > _STR_LIMIT:
        raise WireError("fields", f"{where} longer than {_STR_LIMIT} characters")


def check_message(msg: Message) -> None:
    """Raise WireError unless ``msg`` matches its type's body and array schema."""
    schema = BODIES.get(msg.type)
    if schema is None:
        raise WireError("type", f"unknown message type {msg.type[:40]!r}")
    for name, types in schema.items():
        if name not in msg.body:
            raise WireError("fields", f"{msg.type}: missing field {name!r}")
        _check_value(f"{msg.type}.{name}", msg.body[name], types)
        if float in types and isinstance(msg.body[name], int):
            msg.body[name] = float(msg.body[name])
    extra = set(msg.body) - set(schema)
    if extra:
        raise WireError("fields", f"{msg.type}: unexpected fields {sorted(extra)[:5]}")
    declared = ARRAYS.get(msg.type, {})
    if set(msg.arrays) != set(declared):
        raise WireError("frames", f"{msg.type}: arrays {sorted(msg.arrays)} != {sorted(declared)}")
    for name, (code, rank) in declared.items():
        arr = msg.arrays[name]
        if arr.dtype != DTYPES[code] or arr.ndim != rank:
            raise WireError("dtype", f"{msg.type}.{name}: {arr.dtype} rank {arr.ndim}, expected {code} rank {rank}")


def make(type_: str, sender: str = "", seq: int = 0, arrays: dict | None = None, **body) -> Message:
    """Build a message and check it against its schema (a bug on our side fails loudly, here)."""
    msg = Message(type=type_, body=body, arrays=dict(arrays or {}), sender=sender, seq=seq)
    check_message(msg)
    return msg
