"""The worker's session rules without a learner process: back-off, give-up, liveness, credit and the handshake.

The clock is the test's (``tests/helpers/clock.py``), so nothing here sleeps for seconds: the back-off
"waits" by moving it. Where messages must cross a socket, a fake learner (a ROUTER, a PUB and a
PULL bound on loopback in this process) plays the other side.
"""

from __future__ import annotations

import socket
import threading
import time

import numpy as np
import pytest
import zmq
from coma_dist.workers.options import Refused, WorkerOptions
from coma_dist.workers.session import MAX_BACKOFF_S, Backoff, LearnerSession, Liveness

from coma_dist.metrics import WorkerMetrics
from coma_dist.service.http import Health
from coma_dist.service.process import StopFlag
from coma_dist.wire import messages as m
from coma_dist.wire.base import Message, WireError
from coma_dist.wire.codec import decode, encode, encode_single
from tests.helpers.clock import Clock
from tests.helpers.daemons import free_port, wait_until


class SleepyClock(Clock):
    """A test clock whose ``sleep`` moves it instead of waiting."""

    def sleep(self, seconds: float) -> None:
        self.t += seconds


_made: list[LearnerSession] = []


def session(ports: tuple[int, int, int] | None = None, **opts) -> LearnerSession:
    """A session named 't' on a test clock, towards ``ports`` (default: three ports nobody listens on)."""
    clock = SleepyClock()
    ep, par, ctl = ports or (free_port(), free_port(), free_port())
    o = WorkerOptions(learner="127.0.0.1", episode_port=ep, param_port=par, control_port=ctl, name="t", **opts)
    made = LearnerSession(o, "t", WorkerMetrics(), Health(), StopFlag(), clock=clock, sleep=clock.sleep)
    _made.append(made)
    return made


@pytest.fixture(autouse=True)
def _close_sessions():
    yield
    while _made:
        made = _made.pop()
        made.disconnect()
        if not made.ctx.closed:
            made.close()


def retries(out: str) -> list[float]:
    return [float(line.rsplit("retrying in ", 1)[1].rstrip("s")) for line in out.splitlines() if "retrying in" in line]


# ---------------------------------------------------------------- the rules alone


def test_backoff_doubles_from_one_second_to_32_and_starts_over_after_a_session():
    b = Backoff(clock=Clock())
    assert [b.next() for _ in range(8)] == [1, 2, 4, 8, 16, 32, 32, 32]
    assert MAX_BACKOFF_S == 32
    b.reset()
    assert b.next() == 1


def test_give_up_counts_the_time_alone_since_the_start_or_the_last_session():
    clock = Clock(100.0)
    b = Backoff(10.0, clock)
    clock.t = 110.0
    assert not b.gave_up()  # "more than" give_up_s
    clock.t = 110.5
    assert b.gave_up()
    b.reset()
    assert not b.gave_up()
    clock.t = 121.0
    assert b.gave_up()
    clock.t = 1e9
    assert not Backoff(0.0, clock).gave_up()  # 0: keep trying for ever


def test_liveness_the_learner_is_lost_after_the_window_without_a_word_and_heartbeats_go_every_interval():
    live = Liveness(0.25, 8, now=10.0)  # a 2 s window
    assert live.beat_due(10.0)  # the first heartbeat at once
    live.beat(10.0)
    assert not live.beat_due(10.2) and live.beat_due(10.25)
    assert not live.lost(12.0) and live.lost(12.01)
    live.heard(12.0)
    assert not live.lost(14.0) and live.lost(14.5)


# ---------------------------------------------------------------- connection after connection (no learner)


def test_silence_is_retried_with_the_back_off_until_give_up_s_then_exit_3(capsys):
    s = session(give_up_s=20.0)
    connections = []

    def serve() -> str:
        connections.append(s.identity)
        assert s.credit == 0 and s.sockets is not None
        return "silent"

    assert s.run(serve) == 3
    out = capsys.readouterr().out
    # alone from t=0: waits of 1, 2, 4, 8 and 16 s take it to 31 s > 20 s, and the next failure gives up
    assert retries(out) == [1, 2, 4, 8, 16]
    assert f"no answer from the learner at 127.0.0.1:{s.opts.control_port} within 5s; giving up after 20s" in out
    assert len(connections) == 6 and len(set(connections)) == 6  # a fresh identity every time
    assert s.metrics.reconnects._value.get() == 6
    assert s.sockets is None and s.metrics.learner_connected._value.get() == 0


def test_a_session_that_was_had_starts_the_back_off_over(capsys):
    outcomes = iter(["silent", "silent", "lost", "silent", "dropped", "shutdown"])
    s = session()
    assert s.run(lambda: next(outcomes)) == 0  # the learner's goodbye: a clean exit
    assert retries(capsys.readouterr().out) == [1, 2, 1, 2, 1]


def test_a_refusal_ends_the_worker_with_2_and_says_why(capsys):
    s = session()

    def serve() -> str:
        raise Refused("the learner is full")

    assert s.run(serve) == 2
    assert "coma-worker t: refused: the learner is full" in capsys.readouterr().out
    assert s.sockets is None


def test_a_stop_while_waiting_to_retry_ends_the_worker_with_128_plus_the_signal():
    """Not 0: a worker stopped mid-run did not finish, and a restart policy on failure must bring it back
    (before: exit 0, and a local cluster or an on-failure unit left the run without it)."""
    s = session()

    def serve() -> str:
        s.stop.signal = 15
        return "silent"

    assert s.run(serve) == 143
    assert s.clock.t < 0.5  # the wait ended at the stop


def test_a_stop_during_a_connection_ends_the_worker_with_128_plus_the_signal():
    s = session()

    def serve() -> str:
        s.stop.signal = 2  # Ctrl-C
        return "stop"

    assert s.run(serve) == 130


def test_a_host_name_that_does_not_resolve_yet_is_retried_like_silence(monkeypatch, capsys):
    real, failures = socket.getaddrinfo, [2]

    def getaddrinfo(host, *args, **kwargs):
        if host == "learner.example" and failures[0]:
            failures[0] -= 1
            raise socket.gaierror(socket.EAI_NONAME, "Name or service not known")
        return real("127.0.0.1", *args, **kwargs)

    monkeypatch.setattr(socket, "getaddrinfo", getaddrinfo)
    s = session()
    s.opts.learner = "learner.example"
    served = []
    assert s.run(lambda: served.append(1) or "shutdown") == 0
    out = capsys.readouterr().out
    assert out.count("cannot resolve learner host 'learner.example' (Name or service not known); retrying") == 2
    assert retries(out) == [1, 2] and served == [1]  # no connection until the name resolved


# ---------------------------------------------------------------- against a fake learner


class FakeLearner:
    """The learner's three sockets on loopback, driven by hand."""

    def __init__(self) -> None:
        self.ctx = zmq.Context()
        self.episodes, self.params, self.control = (self.ctx.socket(t) for t in (zmq.PULL, zmq.PUB, zmq.ROUTER))
        self.ports = tuple(s.bind_to_random_port("tcp://127.0.0.1") for s in (self.episodes, self.params, self.control))
        self.worker = b""

    def recv(self, timeout_s: float = 5.0) -> Message:
        assert self.control.poll(int(timeout_s * 1000)), "the worker sent nothing"
        self.worker, *frames = self.control.recv_multipart()
        return decode(frames)

    def send(self, type_: str, arrays: dict | None = None, **body) -> None:
        self.control.send_multipart([self.worker, *encode(m.make(type_, sender="learner", arrays=arrays, **body))])

    def close(self) -> None:
        for sock in (self.episodes, self.params, self.control):
            sock.close(linger=0)
        self.ctx.term()


class Role:
    """The worker's side of a connection, recorded."""

    def __init__(self) -> None:
        self.params: list[Message] = []
        self.tasks: list[Message] = []

    def on_params(self, msg: Message) -> None:
        self.params.append(msg)

    def on_eval_task(self, msg: Message) -> Message:
        self.tasks.append(msg)
        if msg.body.episodes > 8:
            raise WireError("fields", "too many")
        return m.make(
            m.EVAL_RESULT,
            sender="t",
            task=msg.body.task,
            arrays={"returns": np.zeros(1, np.float32), "won": np.zeros(1, bool), "lengths": np.ones(1, np.int32)},
        )

    def heartbeat(self) -> tuple[int, dict]:
        return 7, {"env_steps": 3}


@pytest.fixture
def learner():
    fake = FakeLearner()
    yield fake
    fake.close()


@pytest.fixture
def connected(learner):
    """A session connected to the fake learner, welcomed into session 's1' (0.25 s heartbeats, 2 s window)."""
    s = session(ports=learner.ports)
    s.connect()
    s.welcomed("s1", 0.25, 8)
    s.established(7)
    yield s
    s.disconnect()
    s.close()


def pump_until(s: LearnerSession, role: Role, done, what: str) -> None:
    def turn():
        assert s.pump(role) is None
        return done()

    wait_until(turn, 5, what, interval_s=0.01)


def test_hello_says_who_it_is_and_a_refuse_raises(learner):
    s = session(ports=learner.ports)
    s.clock = time.monotonic
    s.connect()
    answer = threading.Thread(target=lambda: (learner.recv(), learner.send(m.REFUSE, reason="the learner is full")))
    answer.start()
    try:
        with pytest.raises(Refused, match="the learner is full"):
            s.hello(None, 4, None)
    finally:
        answer.join(5)
        s.disconnect()
        s.close()


def test_hello_returns_the_welcome_or_none_after_the_timeout(learner):
    s = session(ports=learner.ports)
    s.clock, s.hello_timeout_s = time.monotonic, 0.3
    s.connect()
    try:
        assert s.hello({"env": "x"}, 4, 11) is None  # nobody answered
        hello = learner.recv()
        assert hello.type == m.HELLO and hello.body.worker == "t" and hello.body.envs == 4 and hello.body.seed == 11
        assert hello.body.spec == {"env": "x"} and learner.worker == s.identity.encode()
        assert s.why("silent").endswith("within 0s")
        learner.send(
            m.WELCOME,
            session="s1",
            version=3,
            epsilon=0.5,
            config={},
            spec={},
            heartbeat_s=0.25,
            liveness=8,
            worker_index=1,
            seed=5,
            arrays={"params": np.zeros(4, np.float32)},
        )
        s.hello_timeout_s = 5.0
        welcome = s.hello(None, 4, None)
        assert welcome is not None and welcome.body.session == "s1" and welcome.body.version == 3
    finally:
        s.disconnect()
        s.close()


def test_credit_is_granted_bounded_only_by_this_session_and_revoked(learner, connected):
    role = Role()
    assert connected.credit == 0
    connected.pump(role)  # the first heartbeat: the learner learns who we are
    assert learner.recv().type == m.HEARTBEAT
    learner.send(m.CREDIT, episodes=100, session="another", revoke=False)  # ignored: not our learner session
    learner.send(m.CREDIT, episodes=1 << 17, session="s1", revoke=False)  # ignored: beyond any sane grant
    learner.send(m.CREDIT, episodes=5, session="s1", revoke=False)
    pump_until(connected, role, lambda: connected.credit == 5, "the grant")
    learner.send(m.CREDIT, episodes=2, session="s1", revoke=False)
    pump_until(connected, role, lambda: connected.credit == 7, "a second grant adding up")
    learner.send(m.CREDIT, episodes=0, session="s1", revoke=True)
    pump_until(connected, role, lambda: connected.credit == 0, "the revocation")


def test_heartbeats_go_every_interval_and_a_silent_learner_is_lost_after_the_window(learner, connected):
    role, clock = Role(), connected.clock
    assert connected.pump(role) is None
    beat = learner.recv()
    assert beat.type == m.HEARTBEAT and beat.body.session == "s1" and beat.body.version == 7
    assert beat.body.stats == {"env_steps": 3}
    clock.t += 0.125
    assert connected.pump(role) is None
    assert not learner.control.poll(100)  # not yet due
    clock.t += 0.125
    assert connected.pump(role) is None
    assert learner.recv().type == m.HEARTBEAT
    learner.send(m.HEARTBEAT, version=1, session="s1", stats={})
    clock.t += 1.75  # the whole window since the start, but the learner was heard since
    pump_until(connected, role, lambda: connected.alive.last_heard == clock.t, "the learner's heartbeat heard")
    clock.t += 2.01
    assert connected.pump(role) == "lost"
    assert connected.why("lost") == f"lost the learner at 127.0.0.1:{learner.ports[2]}"


def test_goodbyes_refusals_tasks_and_strangers_on_the_control_socket(learner, connected, capsys):
    role = Role()
    connected.pump(role)
    learner.recv()
    learner.send(
        m.EVAL_TASK,
        task="t1",
        session="s1",
        version=1,
        episodes=2,
        seed=3,
        greedy=True,
        arrays={"params": np.zeros(4, np.float32)},
    )
    pump_until(connected, role, lambda: role.tasks, "the task")
    assert learner.recv().type == m.EVAL_RESULT
    learner.send(
        m.EVAL_TASK,
        task="t2",
        session="s1",
        version=1,
        episodes=99,
        seed=3,
        greedy=True,
        arrays={"params": np.zeros(4, np.float32)},
    )  # the role finds it unusable: counted, not answered
    learner.send(m.HELLO, worker="x", pid=1, host="h", spec=None, envs=0, seed=None)  # not sent to a worker
    learner.send(m.BYE, reason="unknown worker")
    wait_until(lambda: connected.pump(role), 5, "the goodbye", interval_s=0.01)
    bad = connected.metrics.bad_messages
    assert bad.labels(reason="fields")._value.get() == 1 and bad.labels(reason="type")._value.get() == 1
    assert not learner.control.poll(100)  # no answer to the bad task
    learner.send(m.BYE, reason="shutdown")
    assert wait_until(lambda: connected.pump(role), 5, "the shutdown", interval_s=0.01) == "shutdown"
    assert "learner finished; stopping" in capsys.readouterr().out
    learner.send(m.REFUSE, reason="go away")
    with pytest.raises(Refused, match="go away"):
        wait_until(lambda: connected.pump(role), 5, "the refusal", interval_s=0.01)


def test_only_the_newest_broadcast_of_our_learner_session_is_adopted(connected):
    def frame(session_id: str, version: int) -> bytes:
        return encode_single(
            m.make(
                m.PARAMS, session=session_id, version=version, epsilon=0.1, arrays={"params": np.zeros(4, np.float32)}
            )
        )

    newest = connected._newest(None, frame("s1", 3))
    assert newest.body.version == 3
    assert connected._newest(newest, frame("s1", 2)) is newest
    assert connected._newest(newest, frame("another", 9)) is newest
    assert connected._newest(newest, frame("s1", 4)).body.version == 4
    assert connected._newest(newest, b"garbage") is newest
    assert connected.metrics.bad_messages.labels(reason="truncated")._value.get() == 1


def test_broadcasts_reach_the_role_and_one_it_cannot_use_is_counted(learner, connected):
    class Picky(Role):
        def on_params(self, msg: Message) -> None:
            super().on_params(msg)
            if msg.body.version == 2:
                raise WireError("shape", "a vector of the wrong length")

    role = Picky()
    for version in (1, 2):

        def adopted(version=version):
            learner.params.send(
                encode_single(
                    m.make(
                        m.PARAMS, session="s1", version=version, epsilon=0.1, arrays={"params": np.zeros(4, np.float32)}
                    )
                )
            )
            assert connected.pump(role) is None
            return role.params and role.params[-1].body.version == version

        wait_until(adopted, 5, f"broadcast {version} handed over", interval_s=0.01)  # (a SUB joins late: resent)
    assert connected.metrics.bad_messages.labels(reason="shape")._value.get() >= 1


def test_a_connection_a_proxy_closes_before_its_handshake_is_not_a_drop():
    """A proxy in front of a learner that is not listening yet accepts TCP and closes it: nothing was carried,
    so the session goes on. Before, each such close ended it ('dropped'): after every learner restart behind a
    proxy, the workers started their sessions twice (and one that was between sessions missed the goodbye)."""
    listeners = []
    for _ in range(3):
        listener = socket.socket()
        listener.bind(("127.0.0.1", 0))
        listener.listen(16)
        listener.settimeout(0.05)
        listeners.append(listener)
    stop = threading.Event()

    def accept_and_close() -> None:
        while not stop.is_set():
            for listener in listeners:
                try:
                    conn, _ = listener.accept()
                except OSError:
                    continue
                conn.close()

    closer = threading.Thread(target=accept_and_close, daemon=True)
    closer.start()
    s = session(ports=tuple(listener.getsockname()[1] for listener in listeners))
    s.connect()
    s.welcomed("s1", 0.25, 1000)
    s.established(0)
    try:
        for _ in range(40):
            s.clock.t += 0.25
            assert s.pump(Role()) is None
            time.sleep(0.01)
    finally:
        stop.set()
        closer.join(2)
        s.disconnect()
        s.close()
        for listener in listeners:
            listener.close()


def test_a_dropped_connection_ends_the_connection_at_the_next_heartbeat():
    learner = FakeLearner()
    s = session(ports=learner.ports)
    s.connect()
    s.welcomed("s1", 0.25, 1000)  # a long window: only the drop can end it
    s.established(0)
    role = Role()
    try:
        assert s.pump(role) is None
        learner.recv()  # connected, and heard
        learner.close()  # the learner's end goes away: its TCP connections drop
        outcome = None
        for _ in range(200):
            s.clock.t += 0.25
            outcome = s.pump(role)
            if outcome:
                break
            time.sleep(0.01)
        assert outcome == "dropped"
        assert "dropped (what was in flight is lost): a new session" in s.why("dropped")
    finally:
        s.disconnect()
        s.close()
