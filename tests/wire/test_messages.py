"""Typed bodies: one record per message type, generated from BODIES, read by attribute, sent as the same map."""

from __future__ import annotations

import copy
import dataclasses
import keyword
import math
import pickle

import msgpack
import numpy as np
import pytest

from coma_dist.wire import messages as m
from coma_dist.wire.base import DTYPES, PROTOCOL_VERSION, Message, WireError
from coma_dist.wire.codec import decode, decode_single, encode, encode_single

TYPES = sorted(m.BODIES)
FIELDS = [(t, name) for t in TYPES for name in m.BODIES[t]]


def _value(name: str, types: tuple[type, ...], i: int) -> object:
    """A distinct value per field, so a record that swapped or dropped two same-typed fields shows."""
    return {
        str: f"{name}!",
        int: 100 + i,
        float: i + 0.5,
        bool: i % 2 == 0,
        dict: {"field": name, "i": [i, i]},
        type(None): None,
    }[types[0]]


def body_for(type_: str) -> dict:
    """A valid body made from the schema (so a type added later is covered too), in schema order."""
    return {name: _value(name, types, i) for i, (name, types) in enumerate(m.BODIES[type_].items())}


def arrays_for(type_: str) -> dict[str, np.ndarray]:
    return {name: np.ones((2,) * rank, DTYPES[code]) for name, (code, rank) in m.ARRAYS.get(type_, {}).items()}


def built(type_: str) -> Message:
    return m.make(type_, sender="w1", seq=3, arrays=arrays_for(type_), **body_for(type_))


def attribute(key: str) -> str:
    """The record attribute of wire field ``key`` (a Python keyword gets a trailing underscore)."""
    return f"{key}_" if keyword.iskeyword(key) else key


def fields_error(call) -> str:
    with pytest.raises(WireError) as err:
        call()
    assert err.value.reason == "fields"
    return str(err.value)


# -- the records ------------------------------------------------------------------------------------


def test_one_record_class_per_message_type():
    assert set(m.RECORDS) == set(m.BODIES) and len(m.RECORDS) >= 10
    assert len({cls.__name__ for cls in m.RECORDS.values()}) == len(m.RECORDS)
    assert m.RECORDS[m.HELLO].__name__ == "HelloBody" and m.RECORDS[m.EVAL_TASK].__name__ == "EvalTaskBody"
    assert all(cls.__module__ == m.__name__ and getattr(m, cls.__name__) is cls for cls in m.RECORDS.values())
    assert m.HelloBody is m.RECORDS[m.HELLO]


@pytest.mark.parametrize("type_", TYPES)
def test_each_record_has_exactly_its_schema_fields(type_):
    cls = m.RECORDS[type_]
    assert dataclasses.is_dataclass(cls) and issubclass(cls, m.Body)
    assert [f.name for f in dataclasses.fields(cls)] == [attribute(k) for k in m.BODIES[type_]]
    record = built(type_).body
    assert type(record) is cls
    assert list(record.to_dict()) == list(m.BODIES[type_])  # wire keys, schema order
    assert record.to_dict() == body_for(type_)
    for key, value in body_for(type_).items():
        assert getattr(record, attribute(key)) == value


@pytest.mark.parametrize("type_", TYPES)
def test_a_misspelt_field_raises_attribute_error(type_):
    record = built(type_).body
    for key in m.BODIES[type_]:
        with pytest.raises(AttributeError):
            getattr(record, key + "_typo")
    with pytest.raises(TypeError):  # no string keys any more: they are what hid the typos
        record[next(iter(m.BODIES[type_]))]


def test_the_misspelling_from_the_issue():
    body = built(m.PARAMS).body
    assert body.session == "session!"
    with pytest.raises(AttributeError, match="sesion"):
        _ = body.sesion


def test_records_are_frozen_and_slotted():
    record = built(m.PARAMS).body
    assert not hasattr(record, "__dict__")
    with pytest.raises(dataclasses.FrozenInstanceError):
        record.session = "other"
    with pytest.raises(dataclasses.FrozenInstanceError):
        record.sesion = "other"  # not even a new attribute by mistake
    with pytest.raises(dataclasses.FrozenInstanceError):
        del record.version
    assert (record.session, record.version) == ("session!", 101)
    assert pickle.loads(pickle.dumps(record)) == record and copy.deepcopy(record) == record
    assert dataclasses.replace(record, version=102).version == 102 and record.version == 101


# -- make ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize(("type_", "key"), FIELDS)
def test_make_names_a_missing_field(type_, key):
    body = body_for(type_)
    del body[key]
    text = fields_error(lambda: m.make(type_, arrays=arrays_for(type_), **body))
    assert f"{type_}: missing field {key!r}" in text


@pytest.mark.parametrize("type_", TYPES)
def test_make_names_an_unknown_field(type_):
    text = fields_error(lambda: m.make(type_, arrays=arrays_for(type_), **body_for(type_), stray_field=1))
    assert f"{type_}: unexpected fields ['stray_field']" in text


def test_make_names_both_sides_of_a_misspelt_keyword():
    text = fields_error(lambda: m.make(m.PARAMS, arrays=arrays_for(m.PARAMS), sesion="s", version=1, epsilon=0.5))
    assert text == "fields: params: missing field 'session'; unexpected fields ['sesion']"
    text = fields_error(lambda: m.make(m.CREDIT, session="s"))
    assert "credit: missing fields 'episodes', 'revoke'" in text


def test_make_coerces_ints_where_a_float_is_due_without_touching_the_callers_map():
    msg = m.make(m.PARAMS, arrays=arrays_for(m.PARAMS), session="s", version=1, epsilon=1)
    assert msg.body.epsilon == 1.0 and type(msg.body.epsilon) is float
    body = {"session": "s", "version": 1, "epsilon": 0}
    record = m.check_body(m.PARAMS, body)
    assert type(record.epsilon) is float and type(body["epsilon"]) is int
    assert type(record.version) is int  # only floats are coerced


def test_map_fields_stay_the_callers_dicts_and_to_dict_is_shallow():
    config = {"t_max": 10, "env": {"map": "3m"}}
    msg = m.make(m.WELCOME, arrays=arrays_for(m.WELCOME), **{**body_for(m.WELCOME), "config": config})
    assert msg.body.config is config and msg.body.to_dict()["config"] is config
    params = np.arange(3, dtype=np.float32)
    assert m.make(m.PARAMS, arrays={"params": params}, **body_for(m.PARAMS)).arrays["params"] is params
    out = msg.body.to_dict()
    out["session"] = "changed"  # a fresh map each call: editing it leaves the record alone
    assert msg.body.session == "session!"


# -- the codec ----------------------------------------------------------------------------------------


@pytest.mark.parametrize("type_", TYPES)
def test_round_trip_gives_an_equal_record(type_):
    msg = built(type_)
    for got in (decode(encode(msg)), decode_single(encode_single(msg))):
        assert type(got.body) is m.RECORDS[type_]
        assert got.body == msg.body and got.body.to_dict() == body_for(type_)
        assert (got.type, got.sender, got.seq) == (type_, "w1", 3)


@pytest.mark.parametrize("type_", TYPES)
def test_the_wire_map_is_the_same_as_before(type_):
    head = msgpack.unpackb(bytes(encode(built(type_))[0]))
    assert head["b"] == body_for(type_) and list(head["b"]) == list(m.BODIES[type_])
    assert head["p"] == PROTOCOL_VERSION == 3  # 3: episodes carry MAVEN's latent z (the "noise" array)


def test_header_bytes_equal_a_plain_dict_body_packed():
    """Byte for byte what the codec sent when bodies were dicts: the record is invisible on the wire."""
    msg = m.make(m.CREDIT, sender="learner", seq=9, episodes=4, session="s1", revoke=False)
    expected = {
        "p": PROTOCOL_VERSION,
        "t": "credit",
        "s": "learner",
        "q": 9,
        "b": {"episodes": 4, "session": "s1", "revoke": False},
        "a": [],
    }
    assert encode(msg) == [msgpack.packb(expected, use_bin_type=True)]
    assert encode_single(msg)[4:].rstrip(b"\0") == msgpack.packb(expected, use_bin_type=True)


def test_encode_refuses_a_body_that_was_never_checked():
    msg = Message(m.PARAMS, body_for(m.PARAMS), arrays_for(m.PARAMS))
    with pytest.raises(TypeError, match="typed record"):
        encode(msg)
    with pytest.raises(TypeError, match="typed record"):
        encode_single(msg)


def test_check_message_checks_a_record_again():
    good = Message(m.PARAMS, built(m.PARAMS).body, arrays_for(m.PARAMS))
    m.check_message(good)
    assert good.body == built(m.PARAMS).body
    bad_value = Message(m.PARAMS, m.RECORDS[m.PARAMS]("s", 1, math.nan), arrays_for(m.PARAMS))
    assert "params.epsilon is not finite" in fields_error(lambda: m.check_message(bad_value))
    other_type = Message(m.BYE, built(m.REFUSE).body)  # same field names, but a refuse is not a bye
    m.check_message(other_type)
    assert type(other_type.body) is m.RECORDS[m.BYE]
    wrong = Message(m.BYE, built(m.PARAMS).body)
    assert "bye: missing field 'reason'" in fields_error(lambda: m.check_message(wrong))
    assert "body must be a map" in fields_error(lambda: m.check_message(Message(m.BYE, None)))


# -- hostile input ------------------------------------------------------------------------------------


def _tampered(type_: str, edit) -> list[bytes]:
    frames = [bytes(f) for f in encode(built(type_))]
    head = msgpack.unpackb(frames[0])
    edit(head["b"])
    return [msgpack.packb(head, use_bin_type=True), *frames[1:]]


@pytest.mark.parametrize(
    ("type_", "edit", "says"),
    [
        (m.PARAMS, lambda b: b.pop("session"), "params: missing field 'session'"),
        (m.PARAMS, lambda b: b.update(sesion="s"), "params: unexpected fields ['sesion']"),
        (m.PARAMS, lambda b: b.update(epsilon="0.5"), "params.epsilon must be float, got str"),
        (m.PARAMS, lambda b: b.update(epsilon=math.inf), "params.epsilon is not finite"),
        (m.CREDIT, lambda b: b.update(revoke=0), "credit.revoke must be bool, got int"),
        (m.HEARTBEAT, lambda b: b.update(version=True), "heartbeat.version must be int, got bool"),
        (m.HELLO, lambda b: b.update(seed=2**62), "hello.seed out of range"),
        (m.REFUSE, lambda b: b.update(reason="r" * 257), "refuse.reason longer than 256"),
        (m.HELLO, lambda b: b.update(to_dict=1), "hello: unexpected fields ['to_dict']"),  # no way onto the record
        (m.BYE, lambda b: b.update({"x" * 1000: 1}), "bye: unexpected fields ['" + "x" * 40 + "']"),  # names cut short
    ],
)
def test_hostile_bodies_are_refused_and_named(type_, edit, says):
    frames = _tampered(type_, edit)
    assert says in fields_error(lambda: decode(frames))


def test_an_unknown_type_is_still_a_type_error():
    with pytest.raises(WireError) as err:
        m.make("pickle", reason="x")
    assert err.value.reason == "type"
    with pytest.raises(WireError) as err:
        m.check_body("pickle", {})
    assert err.value.reason == "type"


# -- generating a record ------------------------------------------------------------------------------


def test_a_keyword_field_gets_a_trailing_underscore_and_keeps_its_wire_name():
    cls = m.body_class("probe_type", {"class": (str,), "from": (int, type(None)), "plain": (float,)})
    assert cls.__name__ == "ProbeTypeBody"
    assert [f.name for f in dataclasses.fields(cls)] == ["class_", "from_", "plain"]
    record = cls("c", None, 0.5)
    assert record.class_ == "c" and record.from_ is None
    assert record.to_dict() == {"class": "c", "from": None, "plain": 0.5}


@pytest.mark.parametrize("key", ["to_dict", "_wire", "sender", "arrays", "heart-beat", "1st"])
def test_a_field_name_no_record_or_make_call_could_carry_fails_at_class_creation(key):
    with pytest.raises(ValueError, match=repr(key)):
        m.body_class("probe", {key: (int,)})
