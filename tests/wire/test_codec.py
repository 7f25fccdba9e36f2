"""The envelope: round trips of every message type (zero-copy, read-only), and hostile input refused by reason."""

from __future__ import annotations

import math
import struct
from collections.abc import Callable

import msgpack
import numpy as np
import pytest
import zmq

from coma_dist.wire import messages as m
from coma_dist.wire.base import DTYPES, PROTOCOL_VERSION, Limits, Message, WireError
from coma_dist.wire.codec import decode, decode_single, encode, encode_single

SPEC = {
    "env": "smac_sim",
    "map": "3m",
    "n_agents": 3,
    "n_actions": 9,
    "obs_shape": 30,
    "state_shape": 48,
    "episode_limit": 60,
    "protocol": PROTOCOL_VERSION,
}
BODY = {
    m.HELLO: {"worker": "w1", "pid": 4242, "host": "node-7", "spec": SPEC, "envs": 8, "seed": 11},
    m.WELCOME: {
        "session": "5eed",
        "version": 3,
        "epsilon": 0.25,
        "config": {"t_max": 1000, "env": {"map": "3m"}},
        "spec": SPEC,
        "heartbeat_s": 1.0,
        "liveness": 5,
        "worker_index": 2,
        "seed": 123456,
    },
    m.REFUSE: {"reason": "env spec differs"},
    m.HEARTBEAT: {"version": 7, "session": "5eed", "stats": {"cpu_s": 1.5, "env_steps": 800}},
    "credit": {"episodes": 8, "session": "5eed", "revoke": False},
    m.PARAMS: {"session": "5eed", "version": 8, "epsilon": 0.125},
    m.EPISODES: {"session": "5eed"},
    m.EVAL_TASK: {
        "task": "eval-0.greedy.0",
        "session": "5eed",
        "version": 8,
        "episodes": 32,
        "seed": 99,
        "greedy": True,
    },
    m.EVAL_RESULT: {"task": "eval-0.greedy.0"},
    m.BYE: {"reason": "shutdown"},
}
SAMPLE = {str: "x", int: 3, float: 0.5, bool: True, dict: {"k": [1, 2]}, type(None): None}
SHAPES = {1: (7,), 2: (7, 3), 3: (7, 3, 5)}
DEFAULT = Limits()
GOOD_REASONS = {"truncated", "size", "garbage"}
REASONS = {
    "frames",
    "oversized",
    "garbage",
    "version",
    "fields",
    "type",
    "dtype",
    "shape",
    "size",
    "truncated",
    "values",
}


def arrays_for(type_: str, seed: int = 0) -> dict[str, np.ndarray]:
    """Random arrays with the dtype and rank the schema declares for ``type_``."""
    rng = np.random.default_rng(seed)
    out = {}
    for name, (code, rank) in m.ARRAYS.get(type_, {}).items():
        shape, dtype = SHAPES[rank], DTYPES[code]
        if code == "f4":
            out[name] = rng.standard_normal(shape).astype(dtype)
        elif code == "b1":
            out[name] = rng.random(shape) < 0.5
        else:
            out[name] = rng.integers(-1000, 1000, shape).astype(dtype)
    return out


def body_for(type_: str) -> dict:
    """The example body, or one made from the schema for a type added after these tests were written."""
    return dict(BODY.get(type_) or {name: SAMPLE[types[0]] for name, types in m.BODIES[type_].items()})


def valid(type_: str, seed: int = 0) -> Message:
    return m.make(type_, sender="peer-1", seq=17, arrays=arrays_for(type_, seed), **body_for(type_))


def tamper(msg: Message, edit: Callable[[dict], object]) -> list[bytes]:
    """The message's multipart frames with ``edit`` applied to the unpacked header."""
    frames = [bytes(f) for f in encode(msg)]
    head = msgpack.unpackb(frames[0])
    edit(head)
    return [msgpack.packb(head, use_bin_type=True), *frames[1:]]


def single(header: bytes, arrays: list[bytes]) -> bytes:
    """The single-frame layout built by hand: u32 length, header, pad to 8, each array padded to 8."""
    out = struct.pack("<I", len(header)) + header
    out += b"\0" * (-len(out) % 8)
    for raw in arrays:
        out += raw + b"\0" * (-len(raw) % 8)
    return out


def reason(frames: list, limits: Limits = DEFAULT) -> str:
    with pytest.raises(WireError) as err:
        decode(frames, limits)
    return err.value.reason


def reason_single(frame: bytes, limits: Limits = DEFAULT) -> str:
    with pytest.raises(WireError) as err:
        decode_single(frame, limits)
    return err.value.reason


def assert_same(got: Message, sent: Message) -> None:
    assert (got.type, got.sender, got.seq) == (sent.type, sent.sender, sent.seq)
    assert got.body == sent.body
    assert sorted(got.arrays) == sorted(sent.arrays)
    for name, arr in sent.arrays.items():
        assert got.arrays[name].dtype == arr.dtype and got.arrays[name].shape == arr.shape
        assert np.array_equal(got.arrays[name], arr)
        assert not got.arrays[name].flags.writeable


# -- round trips ------------------------------------------------------------------------------------


def test_examples_match_the_schemas():
    assert set(BODY) <= set(m.BODIES) and len(m.BODIES) >= 9
    assert all(BODY[t].keys() == m.BODIES[t].keys() for t in BODY)


@pytest.mark.parametrize("type_", sorted(m.BODIES))
def test_multipart_round_trip_is_zero_copy(type_):
    msg = valid(type_)
    frames = encode(msg)
    got = decode(frames)
    assert_same(got, msg)
    assert len(frames) == 1 + len(msg.arrays)
    assert got.nbytes == sum(len(f) for f in frames)
    for name, arr in got.arrays.items():  # encode sends the input's memory, decode views the frame
        assert np.shares_memory(arr, msg.arrays[name])


@pytest.mark.parametrize("type_", sorted(m.BODIES))
def test_single_frame_round_trip_is_zero_copy_and_aligned(type_):
    msg = valid(type_)
    frame = encode_single(msg)
    got = decode_single(frame)
    assert_same(got, msg)
    assert got.nbytes == len(frame) and len(frame) % 8 == 0
    start = np.frombuffer(frame, np.uint8).ctypes.data
    for arr in got.arrays.values():
        assert np.shares_memory(arr, np.frombuffer(frame, np.uint8))
        assert (arr.ctypes.data - start) % 8 == 0


def test_single_frame_layout_byte_by_byte():
    msg = m.make(m.PARAMS, arrays={"params": np.arange(3, dtype=np.float32)}, session="s", version=2, epsilon=0.5)
    frame = encode_single(msg)
    (hlen,) = struct.unpack_from("<I", frame)
    head = msgpack.unpackb(frame[4 : 4 + hlen])
    assert head == {
        "p": PROTOCOL_VERSION,
        "t": "params",
        "s": "",
        "q": 0,
        "b": {"session": "s", "version": 2, "epsilon": 0.5},
        "a": [["params", "f4", [3]]],
    }
    data = 4 + hlen + (-(4 + hlen) % 8)
    assert frame[4 + hlen : data] == b"\0" * (data - 4 - hlen)
    assert frame[data : data + 12] == struct.pack("<3f", 0.0, 1.0, 2.0)
    assert len(frame) == data + 16 and frame[-4:] == b"\0" * 4
    assert frame == single(frame[4 : 4 + hlen], [struct.pack("<3f", 0.0, 1.0, 2.0)])


def test_empty_arrays_and_non_contiguous_input_round_trip():
    arrays = {"returns": np.zeros(0, np.float32), "won": np.zeros(0, bool), "lengths": np.zeros(0, np.int32)}
    got = decode(encode(m.make(m.EVAL_RESULT, arrays=arrays, task="t")))
    assert [a.shape for a in got.arrays.values()] == [(0,)] * 3
    strided = np.arange(20, dtype=np.float32)[::2]
    got = decode_single(
        encode_single(m.make(m.PARAMS, arrays={"params": strided}, session="s", version=0, epsilon=0.0))
    )
    assert np.array_equal(got.arrays["params"], np.arange(0, 20, 2, dtype=np.float32))


def test_big_endian_input_is_byte_swapped_not_relabelled():
    arrays = {"params": np.arange(4, dtype=">f4")}
    msg = Message(m.PARAMS, m.check_body(m.PARAMS, body_for(m.PARAMS)), arrays)
    for got in (decode(encode(msg)), decode_single(encode_single(msg))):
        assert got.arrays["params"].dtype == np.dtype("<f4")
        assert got.arrays["params"].tolist() == [0.0, 1.0, 2.0, 3.0]


def test_decoded_arrays_cannot_be_written():
    got = decode(encode(valid(m.PARAMS)))
    with pytest.raises(ValueError):
        got.arrays["params"][0] = 1.0
    assert np.array(got.arrays["params"]).flags.writeable  # a copy can be edited


@pytest.mark.parametrize("arrays", [{"params": np.zeros(3)}, {"params": np.array([object()] * 3)}])
def test_encode_refuses_float64_and_object_arrays(arrays):
    msg = Message(m.PARAMS, m.check_body(m.PARAMS, body_for(m.PARAMS)), arrays)
    with pytest.raises(TypeError):
        encode(msg)
    with pytest.raises(TypeError):
        encode_single(msg)


def test_make_checks_our_own_messages():
    with pytest.raises(WireError) as err:
        m.make(m.PARAMS, arrays={"params": np.zeros(3, np.float32)}, session="s", version=1)
    assert err.value.reason == "fields"


# -- real sockets -----------------------------------------------------------------------------------


@pytest.fixture
def pair():
    ctx = zmq.Context()
    push, pull = ctx.socket(zmq.PUSH), ctx.socket(zmq.PULL)
    for sock in (push, pull):
        sock.setsockopt(zmq.LINGER, 0)
        sock.setsockopt(zmq.RCVTIMEO, 5000)
    yield ctx, push, pull
    ctx.destroy(linger=0)


@pytest.mark.parametrize("transport", ["inproc", "tcp"])
def test_decode_zmq_frames_received_without_copy(pair, transport):
    _, push, pull = pair
    if transport == "inproc":
        pull.bind("inproc://codec")
        push.connect("inproc://codec")
    else:
        port = pull.bind_to_random_port("tcp://127.0.0.1")
        push.connect(f"tcp://127.0.0.1:{port}")
    episodes, params = valid(m.EPISODES), valid(m.PARAMS, seed=1)
    push.send_multipart(encode(episodes), copy=False)
    push.send(encode_single(params), copy=False)
    frames = pull.recv_multipart(copy=False)
    frame = pull.recv(copy=False)
    assert all(isinstance(f, zmq.Frame) for f in [*frames, frame])
    got = decode(frames)
    assert_same(got, episodes)
    for name, arr in got.arrays.items():
        index = list(episodes.arrays).index(name) + 1
        assert np.shares_memory(arr, np.frombuffer(frames[index].buffer, np.uint8))
    got = decode_single(frame)
    assert_same(got, params)
    assert np.shares_memory(got.arrays["params"], np.frombuffer(frame.buffer, np.uint8))


# -- hostile input: the envelope --------------------------------------------------------------------


def test_empty_message():
    assert reason([]) == "frames"
    assert reason([b""]) == "garbage"
    assert reason_single(b"") == "truncated"


def test_random_header_bytes_never_escape_as_anything_but_wire_errors():
    rng = np.random.default_rng(1234)
    reasons = []
    for _ in range(400):
        raw = rng.integers(0, 256, int(rng.integers(0, 96)), dtype=np.uint8).tobytes()
        reasons.append(reason([raw]))
        reasons.append(reason_single(raw))
    assert len(reasons) == 800
    assert set(reasons) <= {"garbage", "truncated", "frames", "fields", "version"}
    assert reasons[::2].count("garbage") == 400


def _outcome(call: Callable[[], Message]) -> str:
    try:
        call()
    except WireError as err:
        return err.reason
    return "ok"


def _mutate(raw: bytes, rng: np.random.Generator) -> bytes:
    """``raw`` with one to three bytes replaced at random."""
    out = bytearray(raw)
    for pos in rng.integers(0, len(out), int(rng.integers(1, 4))):
        out[pos] = int(rng.integers(0, 256))
    return bytes(out)


def test_mutated_valid_messages_decode_or_raise_wire_errors():
    rng = np.random.default_rng(99)
    messages = [valid(t) for t in sorted(m.BODIES)]
    outcomes = []
    for i in range(300):
        msg = messages[i % len(messages)]
        frames = [bytes(f) for f in encode(msg)]
        head, frame = _mutate(frames[0], rng), _mutate(encode_single(msg), rng)
        outcomes.append(_outcome(lambda h=head, f=frames: decode([h, *f[1:]])))
        outcomes.append(_outcome(lambda f=frame: decode_single(f)))
    assert len(outcomes) == 600
    assert set(outcomes) <= REASONS | {"ok"}
    assert len(set(outcomes)) >= 8 and outcomes.count("ok") < 100  # mostly refused, for many reasons


@pytest.mark.parametrize("header", [[1, 2, 3], 5, "hello", None, {"p": 1}])
def test_header_that_is_not_an_envelope_map(header):
    assert reason([msgpack.packb(header)]) == "garbage"


@pytest.mark.parametrize("key", ["p", "t", "s", "q", "b", "a"])
def test_missing_envelope_key(key):
    assert reason(tamper(valid(m.BYE), lambda h: h.pop(key))) == "garbage"


@pytest.mark.parametrize(
    "raw",
    [
        b"\x81\xa1p\xc4\x01x",  # bin value (refused: max_bin_len 0)
        b"\x81\xa1p\xd4\x01\x00",  # ext value (refused: max_ext_len 0)
        b"\x81\x01\x01",  # int map key
        b"\x81\xa2\xff\xfe\x01",  # key that is not UTF-8
        msgpack.packb({"p": 1}) + b"\x00",  # trailing bytes after the header
    ],
)
def test_header_msgpack_that_we_do_not_accept(raw):
    assert reason([raw]) == "garbage"


@pytest.mark.parametrize(
    "p", [0, PROTOCOL_VERSION - 1, PROTOCOL_VERSION + 1, str(PROTOCOL_VERSION), None, True, float(PROTOCOL_VERSION)]
)
def test_wrong_protocol_version(p):
    assert reason(tamper(valid(m.HEARTBEAT), lambda h: h.update(p=p))) == "version"
    assert reason_single(single(tamper(valid(m.HEARTBEAT), lambda h: h.update(p=p))[0], [])) == "version"


def test_unknown_type():
    assert reason(tamper(valid(m.BYE), lambda h: h.update(t="pickle"))) == "type"
    assert reason_single(single(tamper(valid(m.BYE), lambda h: h.update(t="x" * 200))[0], [])) == "type"


@pytest.mark.parametrize(
    "edit",
    [
        lambda h: h.update(t=5),
        lambda h: h.update(s=None),
        lambda h: h.update(s="w" * 129),
        lambda h: h.update(q="1"),
        lambda h: h.update(q=True),
        lambda h: h.update(b=[]),
        lambda h: h.update(a={}),
    ],
)
def test_envelope_field_types(edit):
    assert reason(tamper(valid(m.BYE), edit)) == "fields"


@pytest.mark.parametrize("spec", [["params", "f4"], [1, "f4", [7]], ["params", "f4", 7], "params", None])
def test_array_spec_must_be_name_dtype_shape(spec):
    frames = tamper(valid(m.PARAMS), lambda h: h["a"].__setitem__(0, spec))
    assert reason(frames) == "fields"
    assert reason_single(single(frames[0], frames[1:])) == "fields"


# -- hostile input: bodies --------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("type_", "edit"),
    [
        (m.HEARTBEAT, lambda b: b.pop("version")),  # missing
        (m.HEARTBEAT, lambda b: b.update(extra=1)),  # extra
        (m.HEARTBEAT, lambda b: b.update(version="7")),  # str for int
        (m.HEARTBEAT, lambda b: b.update(version=True)),  # bool for int
        (m.HEARTBEAT, lambda b: b.update(version=7.0)),  # float for int
        (m.HEARTBEAT, lambda b: b.update(session=None)),  # nil for str
        (m.EVAL_TASK, lambda b: b.update(greedy=1)),  # int for bool
        (m.PARAMS, lambda b: b.update(epsilon=math.nan)),
        (m.PARAMS, lambda b: b.update(epsilon=math.inf)),
        (m.WELCOME, lambda b: b.update(heartbeat_s=-math.inf)),
        (m.WELCOME, lambda b: b.update(config=[1, 2])),  # list for map
        (m.HELLO, lambda b: b.update(spec="3m")),  # str for map-or-nil
        (m.REFUSE, lambda b: b.update(reason="r" * 257)),  # oversized string
        (m.HELLO, lambda b: b.update(seed=2**63)),  # huge ints
        (m.HELLO, lambda b: b.update(seed=-(2**62))),
        (m.HELLO, lambda b: b.update(index=3)),  # a worker cannot claim an index: the learner hands them out
        (m.WELCOME, lambda b: b.update(seed=None)),  # the welcome always names the seed to use
        (m.CREDIT, lambda b: b.update(revoke=0)),  # int for bool
        (m.HEARTBEAT, lambda b: b.update(stats=[1.0])),  # list for map
        (m.EVAL_TASK, lambda b: b.update(episodes=2**64 - 1)),
    ],
)
def test_bad_body_fields(type_, edit):
    assert reason(tamper(valid(type_), lambda h: edit(h["b"]))) == "fields"


def test_body_boundaries_that_are_accepted():
    assert decode(tamper(valid(m.REFUSE), lambda h: h["b"].update(reason="r" * 256))).body.reason == "r" * 256
    assert decode(tamper(valid(m.HELLO), lambda h: h["b"].update(seed=2**62 - 1))).body.seed == 2**62 - 1
    got = decode(tamper(valid(m.PARAMS), lambda h: h["b"].update(epsilon=1)))
    assert got.body.epsilon == 1.0 and isinstance(got.body.epsilon, float)
    assert decode(tamper(valid(m.HELLO), lambda h: h["b"].update(spec=None))).body.spec is None
    assert decode(tamper(valid(m.HELLO), lambda h: h["b"].update(seed=None))).body.seed is None  # learner picks


def _nested_header(depth: int) -> bytes:
    """A bye whose reason is ``depth`` nested one-element arrays (msgpack's packer would refuse to write it)."""
    marker = "@" * 8
    head = msgpack.packb({"p": PROTOCOL_VERSION, "t": "bye", "s": "", "q": 0, "b": {"reason": marker}, "a": []})
    return head.replace(msgpack.packb(marker), b"\x91" * depth + b"\xc0")


def test_deeply_nested_body():
    assert reason([_nested_header(100)]) == "fields"  # parses, then is not a string
    assert reason([_nested_header(100_000)]) == "garbage"  # msgpack's own depth limit, no RecursionError
    assert reason_single(single(_nested_header(100_000), [])) == "garbage"


# -- hostile input: arrays --------------------------------------------------------------------------


def test_array_count_mismatch():
    frames = tamper(valid(m.EVAL_RESULT), lambda h: None)
    assert reason(frames[:-1]) == "frames"  # a frame missing
    assert reason([*frames, b"\0" * 4]) == "frames"  # a frame too many
    assert reason(tamper(valid(m.BYE), lambda h: h["a"].extend([["x", "u1", [0]]] * 17))) == "frames"  # > max
    # consistent header and frames, but not the arrays the type declares
    dropped = tamper(valid(m.EVAL_RESULT), lambda h: h["a"].pop())[:-1]
    assert reason(dropped) == "frames"
    extra = [*tamper(valid(m.PARAMS), lambda h: h["a"].append(["spare", "u1", [2]])), b"\1\1"]
    assert reason(extra) == "frames"
    assert reason(tamper(valid(m.BYE), lambda h: h["a"].append(["params", "f4", [0]])) + [b""]) == "frames"


@pytest.mark.parametrize("code", ["O", "V8", "c8", "<f8", "f8", "f2", "U4", ">f4", "", None, 4, [1], {"f4": 1}])
def test_disallowed_dtype(code):
    frames = tamper(valid(m.PARAMS), lambda h: h["a"][0].__setitem__(1, code))
    assert reason(frames) == "dtype"
    assert reason_single(single(frames[0], frames[1:])) == "dtype"


def test_dtype_or_rank_other_than_the_schema():
    params = valid(m.PARAMS)
    assert reason(tamper(params, lambda h: h["a"][0].__setitem__(1, "i4"))) == "dtype"  # same size, wrong type
    assert reason(tamper(params, lambda h: h["a"][0].__setitem__(2, [1, 7]))) == "dtype"  # right size, rank 2


def test_frame_length_must_equal_the_declared_shape():
    frames = tamper(valid(m.PARAMS), lambda h: None)
    assert len(frames[1]) == 28
    assert reason([frames[0], frames[1][:-1]]) == "size"
    assert reason([frames[0], frames[1] + b"\0"]) == "size"
    assert reason([frames[0], b""]) == "size"
    assert reason(tamper(valid(m.PARAMS), lambda h: h["a"][0].__setitem__(2, [8]))) == "size"


@pytest.mark.parametrize(
    "shape", [[-1], [-(2**63)], [1 << 31], [2**64 - 1], [1.5], ["7"], [None], [True], [1, False], [1, 1, 1, 1, 7]]
)
def test_negative_absurd_or_mistyped_dims(shape):
    frames = tamper(valid(m.PARAMS), lambda h: h["a"][0].__setitem__(2, shape))
    assert reason(frames) == "shape"
    assert reason_single(single(frames[0], frames[1:])) == "shape"


def test_oversized_declarations_and_messages():
    small = Limits(max_message_bytes=4096)
    assert reason(tamper(valid(m.PARAMS), lambda h: h["a"][0].__setitem__(2, [2000])), small) == "oversized"
    assert (
        reason_single(single(tamper(valid(m.PARAMS), lambda h: h["a"][0].__setitem__(2, [2000]))[0], []), small)
        == "oversized"
    )
    big = m.make(m.PARAMS, arrays={"params": np.zeros(1100, np.float32)}, **body_for(m.PARAMS))
    assert reason(encode(big), small) == "oversized"
    assert reason_single(encode_single(big), small) == "oversized"
    assert reason(encode(valid(m.HELLO)), Limits(max_header_bytes=64)) == "oversized"


def test_dims_whose_product_overflows_int64_are_oversized():
    # 2**30 ** 4 wraps to 0 in int64: it must not pass as an empty array
    frames = tamper(valid(m.PARAMS), lambda h: h["a"][0].__setitem__(2, [1 << 30] * 4))
    assert reason([frames[0], b""]) == "oversized"
    assert reason_single(single(frames[0], [])) == "oversized"


@pytest.mark.parametrize("type_", [m.PARAMS, m.EVAL_RESULT, m.HEARTBEAT])
def test_truncated_single_frames_at_every_cut(type_):
    frame = encode_single(valid(type_))
    reasons = [reason_single(frame[:cut]) for cut in range(len(frame))]
    assert len(reasons) == len(frame)
    assert set(reasons) <= GOOD_REASONS
    assert reasons[:4] == ["truncated"] * 4
    assert reason_single(frame + b"\0" * 8) == "size"


def test_single_frame_length_prefix_lies():
    frame = bytearray(encode_single(valid(m.PARAMS)))
    frame[:4] = struct.pack("<I", 0xFFFFFFFF)
    assert reason_single(bytes(frame)) == "truncated"
    frame[:4] = struct.pack("<I", 0)
    assert reason_single(bytes(frame)) == "garbage"


def test_bool_arrays_hold_only_zero_and_one():
    frames = tamper(valid(m.EVAL_RESULT), lambda h: None)
    names = [spec[0] for spec in msgpack.unpackb(frames[0])["a"]]
    won = names.index("won") + 1
    bad = bytearray(frames[won])
    bad[3] = 2
    frames[won] = bytes(bad)
    assert reason(frames) == "values"
    assert reason_single(single(frames[0], frames[1:])) == "values"
    frames[won] = b"\x01" * len(bad)
    assert decode(frames).arrays["won"].sum() == 7


def test_duplicate_array_names():
    frames = tamper(valid(m.PARAMS), lambda h: h["a"].append(list(h["a"][0])))
    frames.append(frames[1])
    assert reason(frames) == "fields"
    assert reason_single(single(frames[0], frames[1:])) == "fields"
