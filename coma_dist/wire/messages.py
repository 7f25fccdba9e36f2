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

Bodies are typed records. :data:`BODIES` is the one schema; from it each type gets a
frozen, slotted dataclass (:data:`RECORDS`, e.g. ``HelloBody``) with one attribute per
field, so ``msg.body.session`` reads a field and a misspelt ``msg.body.sesion`` raises
AttributeError where it is written, not a KeyError (or a None) far from the cause. The
map is checked first (ints coerced to float where a float is due), then the record is
built: :func:`make` and the codec's decode both hand back messages whose ``body`` is the
record, and the codec sends :meth:`Body.to_dict`, the same msgpack map as before.
Map fields (``config``, ``spec``, ``stats``) stay dicts inside the record.
"""

from __future__ import annotations

import functools
import keyword
import math
import operator
from collections.abc import Mapping
from dataclasses import FrozenInstanceError, make_dataclass
from typing import Any, ClassVar

from coma_dist.wire.base import DTYPES, Message, WireError

HELLO, WELCOME, REFUSE, HEARTBEAT = "hello", "welcome", "refuse", "heartbeat"
PARAMS, EPISODES, EVAL_TASK, EVAL_RESULT, BYE = "params", "episodes", "eval_task", "eval_result", "bye"
CREDIT = "credit"

_INT_BOUND = 1 << 62
_STR_LIMIT = 256

# body field -> accepted python types ("map" fields are plain msgpack maps, checked by their user)
BODIES: dict[str, dict[str, tuple[type, ...]]] = {
    HELLO: {
        "worker": (str,),
        "pid": (int,),
        "host": (str,),
        "spec": (dict, type(None)),
        "envs": (int,),
        "seed": (int, type(None)),
    },
    WELCOME: {
        "session": (str,),
        "version": (int,),
        "epsilon": (float,),
        "config": (dict,),
        "spec": (dict,),
        "heartbeat_s": (float,),
        "liveness": (int,),
        "worker_index": (int,),
        "seed": (int,),
    },
    REFUSE: {"reason": (str,)},
    HEARTBEAT: {"version": (int,), "session": (str,), "stats": (dict,)},
    CREDIT: {"episodes": (int,), "session": (str,), "revoke": (bool,)},
    PARAMS: {"session": (str,), "version": (int,), "epsilon": (float,)},
    EPISODES: {"session": (str,)},
    EVAL_TASK: {
        "task": (str,),
        "session": (str,),
        "version": (int,),
        "episodes": (int,),
        "seed": (int,),
        "greedy": (bool,),
    },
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
        "obs": ("f4", 3),
        "state": ("f4", 2),
        "avail": ("b1", 3),
        "actions": ("i8", 2),
        "probs": ("f4", 2),
        "version": ("i8", 1),
        "epsilon": ("f4", 1),
        "reward": ("f4", 1),
        "terminated": ("b1", 1),
        "truncated": ("b1", 1),
        "lengths": ("i4", 1),
        "won": ("b1", 1),
        "noise": ("i8", 1),
    },
}


class Body:
    """Base of the typed bodies: what the codec sends (:meth:`to_dict`) and what ``isinstance`` recognises."""

    __slots__ = ()
    _wire: ClassVar[tuple[tuple[str, str], ...]] = ()  # (attribute, wire key) per field, in schema order

    def to_dict(self) -> dict[str, Any]:
        """The body as the msgpack map on the wire; shallow, so map fields and values are not copied."""
        return {key: getattr(self, attr) for attr, key in self._wire}

    def __setattr__(self, name: str, value: object) -> None:
        raise FrozenInstanceError(f"{type(self).__name__} is immutable: cannot assign to {name!r}")

    def __delattr__(self, name: str) -> None:
        raise FrozenInstanceError(f"{type(self).__name__} is immutable: cannot delete {name!r}")


_MAKE_ARGS = frozenset({"type_", "sender", "seq", "arrays"})  # make()'s own keywords cannot be field names


def body_class(type_: str, fields: Mapping[str, tuple[type, ...]]) -> type[Body]:
    """A frozen, slotted record with one attribute per field of ``fields`` (a schema entry of :data:`BODIES`).

    A field named like a Python keyword gets a trailing underscore as its attribute (PEP 8), and
    keeps its name on the wire; a name that could never be an attribute or a :func:`make`
    keyword fails here, at import, rather than on the first message.
    """
    wire, specs = [], []
    for key, types in fields.items():
        attr = f"{key}_" if keyword.iskeyword(key) else key
        if not attr.isidentifier() or hasattr(Body, attr) or key in _MAKE_ARGS:
            raise ValueError(f"{type_}: field {key!r} must serve as a record attribute and a make() keyword")
        wire.append((attr, key))
        specs.append((attr, functools.reduce(operator.or_, types)))
    name = "".join(part.capitalize() for part in type_.split("_")) + "Body"
    cls = make_dataclass(name, specs, bases=(Body,), namespace={"_wire": tuple(wire)}, frozen=True, slots=True)
    # Body's own guards instead of the frozen ones: before Python 3.12 those raise TypeError, not
    # FrozenInstanceError, for a name that is not a field on a slotted class (a misspelt assignment)
    del cls.__setattr__, cls.__delattr__
    cls.__module__ = __name__
    cls.__doc__ = f"The body of a {type_!r} message (generated from BODIES[{type_!r}])."
    return cls


# message type -> its record class (HelloBody, WelcomeBody, ...), all generated from BODIES
RECORDS: dict[str, type[Body]] = {type_: body_class(type_, fields) for type_, fields in BODIES.items()}


def _publish(records: Mapping[str, type[Body]]) -> None:
    """Each record also under its own name here (``m.HelloBody``), where isinstance checks, reprs and pickle look."""
    for cls in records.values():
        if cls.__name__ in globals():
            raise ValueError(f"record {cls.__name__} would replace a name of {__name__}")
        globals()[cls.__name__] = cls


_publish(RECORDS)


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


def check_body(type_: str, body: Mapping[str, object]) -> Body:
    """Validate a body map against ``type_``'s schema and build its record (ints coerced where a float is due).

    Missing and unexpected fields are named together, so a misspelt keyword names both the
    field it should have been and the one it was.
    """
    schema = BODIES.get(type_)
    if schema is None:
        raise WireError("type", f"unknown message type {type_[:40]!r}")
    missing = [name for name in schema if name not in body]
    extra = sorted(str(name)[:40] for name in set(body) - set(schema))[:5]
    problems = []
    if missing:
        problems.append(f"missing field{'s' * (len(missing) > 1)} {', '.join(map(repr, missing))}")
    if extra:
        problems.append(f"unexpected fields {extra}")
    if problems:
        raise WireError("fields", f"{type_}: " + "; ".join(problems))
    values = []
    for name, types in schema.items():
        value = body[name]
        _check_value(f"{type_}.{name}", value, types)
        if float in types and isinstance(value, int):
            value = float(value)
        values.append(value)
    return RECORDS[type_](*values)


def check_message(msg: Message) -> None:
    """Raise WireError unless ``msg`` matches its type's body and array schema; then ``msg.body`` is the record.

    The body may be a map (decoded, or :func:`make`'s keywords) or a record already (checked
    again through its map, so a record of another type is refused like any wrong field).
    """
    body = msg.body.to_dict() if isinstance(msg.body, Body) else msg.body
    if msg.type not in BODIES:
        raise WireError("type", f"unknown message type {msg.type[:40]!r}")
    if not isinstance(body, Mapping):
        raise WireError("fields", f"{msg.type}: body must be a map, got {type(body).__name__}")
    record = check_body(msg.type, body)
    declared = ARRAYS.get(msg.type, {})
    if set(msg.arrays) != set(declared):
        raise WireError("frames", f"{msg.type}: arrays {sorted(msg.arrays)} != {sorted(declared)}")
    for name, (code, rank) in declared.items():
        arr = msg.arrays[name]
        if arr.dtype != DTYPES[code] or arr.ndim != rank:
            raise WireError("dtype", f"{msg.type}.{name}: {arr.dtype} rank {arr.ndim}, expected {code} rank {rank}")
    msg.body = record


def make(type_: str, sender: str = "", seq: int = 0, arrays: dict | None = None, **body) -> Message:
    """Build a message and check it against its schema (a bug on our side fails loudly, here).

    The returned message's ``body`` is the type's record: ``make(PARAMS, ..., session="s").body.session``.
    """
    msg = Message(type=type_, body=body, arrays=dict(arrays or {}), sender=sender, seq=seq)
    check_message(msg)
    return msg
