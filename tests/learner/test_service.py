"""The learner and worker daemons as real processes on loopback: training, failures, bad input, CURVE, stalls.

Every daemon is a subprocess (``tests/helpers/daemons.py``) that the test kills at the end
whatever happens; progress is read from the learner's own ``/metrics``.
"""

from __future__ import annotations

import contextlib
import json
import shutil
import signal
import sys
import time
from pathlib import Path

import msgpack
import numpy as np
import pytest
import zmq
from zmq.utils.monitor import recv_monitor_message

from coma_dist.train.run_dir import load_checkpoint
from coma_dist.wire import messages as m
from coma_dist.wire.base import PROTOCOL_VERSION
from coma_dist.wire.codec import decode, encode
from tests.helpers.daemons import (
    SMALL,
    Daemons,
    children,
    free_port,
    metric_reaches,
    metric_sum,
    metric_value,
    pid_alive,
    read_jsonl,
    rss_kb,
    scrape,
    series_key,
    wait_until,
)

UPDATES = "coma_learner_updates_total"
VERSION = "coma_learner_policy_version"
CONNECTED = "coma_learner_workers_connected"
TRAINED = "coma_learner_env_steps_trained_total"
TIMEOUTS = "coma_learner_worker_heartbeat_timeouts_total"
BAD = "coma_learner_bad_messages_total"
DROPPED = "coma_learner_episodes_dropped_total"
REFUSED = "coma_learner_workers_refused_total"
RECEIVED = "coma_learner_episodes_received_total"

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc and sends POSIX signals")


def connected_is(learner, n: int):
    return lambda: learner.metric(CONNECTED) == n


# ---------------------------------------------------------------- 1. a short run, start to finish


@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    """One learner + two workers to t_max=3000; what the tests below look at, gathered while it ran."""
    tmp = tmp_path_factory.mktemp("short_run")
    t_max = 3000
    seen: dict = {"t_max": t_max}
    with Daemons(tmp) as d:
        # a liveness (3 s) well beyond the end-of-run paperwork; the test below uses a short one
        learner = d.learner("logging.checkpoint_interval=1000", "cluster.liveness=15", t_max=t_max)
        workers = [d.worker(learner, name=f"w{i}", seed=i) for i in range(2)]
        wait_until(connected_is(learner, 2), 30, "both workers connected", d, watch=[learner, *workers])
        seen["connected"] = 2
        first = wait_until(lambda: learner.metrics() if learner.metric(UPDATES) >= 1 else None, 30, "a first update", d)
        seen["first"] = first
        last = first
        while learner.alive():  # the last scrape before the learner finishes
            try:
                last = learner.metrics(timeout_s=10)  # an exited learner refuses at once; only a hung one waits
            except OSError:
                break
            time.sleep(0.1)
        seen["last"] = last
        seen["learner_rc"] = learner.wait(60)
        seen["workers_rc"] = []
        deadline = time.monotonic() + 15  # a worker that missed the goodbye would retry, not exit
        for w in workers:
            try:
                seen["workers_rc"].append(w.wait(max(0.1, deadline - time.monotonic())))
            except AssertionError:
                seen["workers_rc"].append(None)
        seen["worker_tails"] = "\n".join(w.tail() for w in workers)
        seen["learner_tail"] = learner.tail()
        seen["run_dir"] = learner.run_dir
    return seen


def test_short_run_trains_and_writes_the_run_dir(short_run):
    assert short_run["learner_rc"] == 0, short_run["learner_tail"]
    first, last = short_run["first"], short_run["last"]
    assert metric_value(last, UPDATES) > metric_value(first, UPDATES) >= 1
    assert metric_value(last, TRAINED) > metric_value(first, TRAINED) > 0
    assert metric_value(last, VERSION) >= metric_value(last, UPDATES) > 1
    assert short_run["connected"] == 2
    run = Path(short_run["run_dir"])
    assert (run / "config.yaml").is_file()
    train = [r for r in read_jsonl(run / "metrics.jsonl") if r.get("kind") == "train"]
    assert train and train[-1]["t_env"] >= short_run["t_max"]
    assert [r["t_env"] for r in train] == sorted(r["t_env"] for r in train)
    assert sorted((run / "checkpoints").glob("ckpt_*.pt"))
    assert (run / "curves.png").stat().st_size > 0
    summary = json.loads((run / "summary.json").read_text())
    assert summary["env_steps"] >= short_run["t_max"]
    assert summary["interrupted"] is False and summary["error"] is None
    assert summary["mode"] == "cluster"


def test_workers_exit_by_themselves_after_the_learners_goodbye(short_run):
    assert short_run["workers_rc"] == [0, 0], short_run["worker_tails"]


def test_goodbye_is_not_held_back_by_the_end_of_run_paperwork(tmp_path):
    """With a liveness shorter than plotting curves.png and actions.png (~0.6-1 s), the goodbye must still reach the
    workers. 0.5 s, not less: a shorter one lets a busy last update or checkpoint fsync on a loaded 2-core CI machine
    make a worker judge the learner lost just before the goodbye (seen once at 0.3 s)."""
    with Daemons(tmp_path) as d:
        learner = d.learner(
            "cluster.heartbeat_interval_s=0.1", "cluster.liveness=5", "eval.final_episodes=1", t_max=600
        )
        workers = [d.worker(learner, name=f"w{i}", seed=i) for i in range(2)]
        assert learner.wait(60) == 0, learner.tail()
        # generous (4 s flaked on a loaded machine): a worker that missed the goodbye retries, it never exits 0
        deadline = time.monotonic() + 15
        codes = []
        for w in workers:
            try:
                codes.append(w.wait(max(0.1, deadline - time.monotonic())))
            except AssertionError:
                codes.append(None)
        assert codes == [0, 0], "\n".join(w.tail() for w in workers)


# ---------------------------------------------------------------- 2. a worker dies and another takes its place


def test_killed_worker_is_declared_dead_and_a_new_one_rejoins(tmp_path):
    with Daemons(tmp_path) as d:
        learner = d.learner(t_max=10**7)
        w0 = d.worker(learner, name="w0", seed=0)
        w1 = d.worker(learner, name="w1", seed=1)
        wait_until(connected_is(learner, 2), 30, "two workers connected", d, watch=[learner, w0, w1])
        # both have built their battles (until then a worker has the 30 s join grace, learner/roster.py)
        wait_until(
            lambda: all("connected to" in w.stdout() for w in (w0, w1)), 30, "both workers stepping", d, watch=[w0, w1]
        )
        wait_until(metric_reaches(learner, UPDATES, 2), 30, "training under way", d, watch=[learner])
        assert learner.metric(TIMEOUTS) == 0

        w1.send(signal.SIGKILL)
        assert w1.wait(10) == -signal.SIGKILL
        wait_until(metric_reaches(learner, TIMEOUTS, 1), 10, "the killed worker timed out", d, watch=[learner])
        assert learner.metric(CONNECTED) == 1
        before = learner.metric(UPDATES)
        wait_until(
            metric_reaches(learner, UPDATES, before + 3), 20, "training on with one worker", d, watch=[learner, w0]
        )

        w2 = d.worker(learner, name="w1", seed=2)  # the same name, a new process (and a new identity)
        wait_until(connected_is(learner, 2), 30, "the new worker connected", d, watch=[learner, w0, w2])
        before = learner.metric(UPDATES)
        wait_until(
            metric_reaches(learner, UPDATES, before + 3), 20, "training on with two workers", d, watch=[learner, w0, w2]
        )
        assert learner.metric(TIMEOUTS) == 1  # nobody else was lost on the way

        learner.send(signal.SIGTERM)
        assert learner.wait(30) == 0, learner.tail()


# ---------------------------------------------------------------- 3. the learner stops (or dies) and resumes


def checkpoint_steps(run_dir: Path) -> list[int]:
    return sorted(int(p.stem.split("_")[1]) for p in (run_dir / "checkpoints").glob("ckpt_*.pt"))


def train_records(run_dir: Path) -> list[dict]:
    return [r for r in read_jsonl(run_dir / "metrics.jsonl") if r.get("kind") == "train"]


def test_learner_resumes_on_the_same_ports_after_sigterm_and_sigkill(tmp_path):
    ckpt = "logging.checkpoint_interval=400"
    with Daemons(tmp_path) as d:
        learner = d.learner(ckpt, t_max=10**7)
        ports, run = learner.ports, learner.run_dir
        first = [d.worker(learner, name=f"w{i}", seed=i) for i in range(2)]
        wait_until(connected_is(learner, 2), 30, "two workers connected", d, watch=[learner, *first])
        wait_until(metric_reaches(learner, UPDATES, 6), 30, "training under way", d, watch=[learner])

        # SIGTERM: a checkpoint at the current step, an interrupted summary, status 0
        learner.send(signal.SIGTERM)
        assert learner.wait(30) == 0, learner.tail()
        steps = checkpoint_steps(run)
        records = train_records(run)
        assert steps and steps[-1] == records[-1]["t_env"] > 0
        before_version = records[-1]["version"]
        summary = json.loads((run / "summary.json").read_text())
        assert summary["interrupted"] is True and summary["env_steps"] == steps[-1]

        resumed = d.learner(ckpt, name="resumed", t_max=10**7, ports=ports, extra=["--resume"])
        assert resumed.ports == ports
        # the SIGTERM'd learner's goodbye told its workers to wait for a resumed learner: they stay;
        # two new ones join too
        assert all(w.alive() for w in first)
        workers = [*first, *(d.worker(resumed, name=f"n{i}", seed=10 + i) for i in range(2))]
        wait_until(
            connected_is(resumed, len(workers)),
            60,
            "all four workers on the resumed learner",
            d,
            watch=[resumed, *workers],
        )
        wait_until(
            metric_reaches(resumed, VERSION, before_version + 3), 30, "training after the resume", d, watch=[resumed]
        )
        records = train_records(run)
        t_envs = [r["t_env"] for r in records]
        assert t_envs == sorted(t_envs) and t_envs[-1] > steps[-1]  # continued, not restarted from zero
        assert t_envs[0] < steps[-1]  # the lines from before the stop are kept
        assert next(r for r in records if r["t_env"] > steps[-1])["version"] == before_version + 1

        # SIGKILL: no goodbye and no last checkpoint; the resume loses at most what followed the newest one
        wait_until(
            lambda: checkpoint_steps(run)[-1] >= steps[-1] + 400,
            60,
            "a checkpoint after the resume",
            d,
            watch=[resumed],
        )
        n_workers = len(workers)
        resumed.send(signal.SIGKILL)
        assert resumed.wait(10) == -signal.SIGKILL
        kept = checkpoint_steps(run)[-1]
        version_kept = max(r["version"] for r in train_records(run) if r["t_env"] <= kept)
        again = d.learner(ckpt, name="again", t_max=10**7, ports=ports, extra=["--resume"])
        # nobody told the workers anything: they notice the silence and reconnect by themselves
        wait_until(
            connected_is(again, n_workers), 30, "the same workers rejoined after SIGKILL", d, watch=[again, *workers]
        )
        wait_until(metric_reaches(again, UPDATES, 2), 30, "training after the second resume", d, watch=[again])
        again.send(signal.SIGTERM)
        assert again.wait(30) == 0, again.tail()
        summary = json.loads((run / "summary.json").read_text())
        assert summary["env_steps"] > kept
        records = train_records(run)
        t_envs = [r["t_env"] for r in records]
        assert t_envs == sorted(t_envs)
        assert next(r for r in records if r["t_env"] > kept)["version"] == version_kept + 1


def test_workers_stay_up_through_a_learner_sigterm_and_rejoin_the_resumed_learner(tmp_path):
    # liveness 15 x 0.2 s: the worker cannot give up on the learner before the learner's goodbye arrives
    # (with 1 s it sometimes does, during the checkpoint and curves.png, and then rejoins by luck)
    with Daemons(tmp_path) as d:
        learner = d.learner("cluster.liveness=15", t_max=10**7)
        worker = d.worker(learner)
        wait_until(metric_reaches(learner, UPDATES, 2), 30, "training under way", d, watch=[learner, worker])
        learner.send(signal.SIGTERM)
        assert learner.wait(30) == 0, learner.tail()
        resumed = d.learner("cluster.liveness=15", name="resumed", t_max=10**7, ports=learner.ports, extra=["--resume"])
        wait_until(connected_is(resumed, 1), 20, "the worker rejoined", d, watch=[resumed, worker])


# ---------------------------------------------------------------- 4. hostile or broken input on every socket


def raw_socket(ctx: zmq.Context, kind: int, url: str, identity: bytes | None = None) -> zmq.Socket:
    sock = ctx.socket(kind)
    sock.setsockopt(zmq.LINGER, 0)
    if identity is not None:
        sock.setsockopt(zmq.IDENTITY, identity)
    sock.connect(url)
    return sock


def recv_message(sock: zmq.Socket, timeout_s: float, skip: tuple[str, ...] = ()) -> m.Message | None:
    """The next decoded message (those of a type in ``skip`` are passed over), or None after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while (left := deadline - time.monotonic()) > 0:
        if not sock.poll(int(left * 1000) + 1, zmq.POLLIN):
            return None
        msg = decode(sock.recv_multipart())
        if msg.type not in skip:
            return msg
    return None


def with_protocol(frames: list, protocol: int) -> list:
    """The same message with another protocol number in its header."""
    head = msgpack.unpackb(bytes(frames[0]), raw=False)
    head["p"] = protocol
    return [msgpack.packb(head, use_bin_type=True), *frames[1:]]


def episodes_message(
    spec: dict, session: str, sender: str, k: int = 2, length: int = 3, obs_extra: int = 0
) -> m.Message:
    """K episodes of ``length`` steps shaped for ``spec`` (``obs_extra`` > 0 widens obs: a wrong shape)."""
    n, o, s, u = spec["n_agents"], spec["obs_shape"], spec["state_shape"], spec["n_actions"]
    steps, rows = k * length, k * (length + 1)
    done = np.zeros(steps, bool)
    done[length - 1 :: length] = True
    arrays = {
        "obs": np.zeros((rows, n, o + obs_extra), np.float32),
        "state": np.zeros((rows, s), np.float32),
        "avail": np.ones((rows, n, u), bool),
        "actions": np.zeros((rows, n), np.int64),
        "probs": np.full((rows, n), 0.5, np.float32),
        "version": np.zeros(rows, np.int64),
        "epsilon": np.full(rows, 0.1, np.float32),
        "reward": np.zeros(steps, np.float32),
        "terminated": done,
        "truncated": np.zeros(steps, bool),
        "lengths": np.full(k, length, np.int32),
        "won": np.zeros(k, bool),
        "noise": np.zeros(k, np.int64),
    }
    return m.make(m.EPISODES, sender=sender, arrays=arrays, session=session)


def hello(spec: dict | None, name: str = "probe") -> m.Message:
    return m.make(m.HELLO, sender=name, worker=name, pid=1, host="test", spec=spec, envs=0, seed=0)


def wait_for_increments(
    learner, before: dict[str, float], expected: dict[str, float], d: Daemons, timeout_s: float = 10, tick=lambda: None
) -> None:
    """Every series in ``expected`` has grown by at least that much since ``before`` (``tick()`` each poll)."""
    short: list[str] = []

    def all_risen() -> bool:
        tick()
        now = learner.metrics()
        short[:] = [
            f"{key}: {metric_value(before, key)} -> {metric_value(now, key)} (expected +{delta})"
            for key, delta in expected.items()
            if metric_value(now, key) - metric_value(before, key) < delta
        ]
        return not short

    try:
        wait_until(all_risen, timeout_s, "counters to rise", d, watch=[learner])
    except AssertionError as exc:
        raise AssertionError(f"these did not rise: {short}\n{exc}") from None


def test_bad_input_on_every_socket_is_counted_and_training_goes_on(tmp_path):
    with Daemons(tmp_path) as d:
        learner = d.learner("cluster.max_message_bytes=1048576", t_max=10**7)
        worker = d.worker(learner)
        wait_until(metric_reaches(learner, UPDATES, 2), 30, "training under way", d, watch=[learner, worker])
        session = learner.endpoints["session"]
        ctx = zmq.Context()
        try:
            # a well-behaved probe learns the env spec from its welcome and holds some send credit
            probe_id = b"probe-0001"
            probe = raw_socket(ctx, zmq.DEALER, learner.url("control"), probe_id)
            probe.send_multipart(encode(hello(None)))
            welcome = recv_message(probe, 10, skip=(m.HEARTBEAT, m.CREDIT))
            assert welcome is not None and welcome.type == m.WELCOME and welcome.body.session == session
            spec = welcome.body.spec
            credit = recv_message(probe, 10, skip=(m.HEARTBEAT,))
            assert credit is not None and credit.type == m.CREDIT and credit.body.episodes >= 2
            before = learner.metrics()

            # the episode PULL socket
            push = raw_socket(ctx, zmq.PUSH, learner.url("episode"))
            good = encode(episodes_message(spec, session, probe_id.decode()))
            push.send(b"\xc1 this is not msgpack")
            push.send_multipart(good[:-1])  # a frame short
            push.send_multipart([good[0], bytes(good[1])[:-8], *good[2:]])  # an array frame cut short
            push.send_multipart(with_protocol(good, PROTOCOL_VERSION + 1))
            push.send_multipart(encode(episodes_message(spec, "not-the-session", probe_id.decode())))
            beat = encode(m.make(m.HEARTBEAT, sender="probe", version=0, session=session, stats={}))
            probe.send_multipart(beat)  # the probe must stay alive until its message is read
            push.send_multipart(encode(episodes_message(spec, session, probe_id.decode(), obs_extra=1)))
            big = ctx.socket(zmq.PUSH)
            big.setsockopt(zmq.LINGER, 0)
            monitor = big.get_monitor_socket(zmq.EVENT_DISCONNECTED)
            big.connect(learner.url("episode"))
            big.send(b"\0" * (2 * 1048576))  # over ZMQ_MAXMSGSIZE: libzmq drops this peer
            wait_for_increments(
                learner,
                before,
                {
                    **{
                        series_key(BAD, {"socket": "episodes", "reason": reason}): 1
                        for reason in ("garbage", "frames", "size", "version", "shape")
                    },
                    series_key(DROPPED, {"reason": "session"}): 2,
                },
                d,
                tick=lambda: probe.send_multipart(beat),
            )
            probe.send_multipart(encode(m.make(m.BYE, sender="probe", reason="done")))  # its credit was needed
            assert monitor.poll(5000, zmq.POLLIN), "the learner kept the peer that sent an oversized message"
            assert recv_monitor_message(monitor)["event"] == zmq.EVENT_DISCONNECTED
            big.disable_monitor()

            # the control ROUTER socket
            junk = raw_socket(ctx, zmq.DEALER, learner.url("control"), b"junk-0001")
            junk.send(b"\xc1 garbage")
            stranger = raw_socket(ctx, zmq.DEALER, learner.url("control"), b"stranger-0001")
            stranger.send_multipart(
                encode(m.make(m.HEARTBEAT, sender="stranger", version=0, session=session, stats={}))
            )
            bye = recv_message(stranger, 10)
            assert bye is not None and bye.type == m.BYE and "unknown" in bye.body.reason
            wrong = dict(spec, n_agents=spec["n_agents"] + 1, map="8m")
            mismatched = raw_socket(ctx, zmq.DEALER, learner.url("control"), b"mismatched-0001")
            mismatched.send_multipart(encode(hello(wrong, "mismatched")))
            refuse = recv_message(mismatched, 10)
            assert refuse is not None and refuse.type == m.REFUSE
            assert "n_agents" in refuse.body.reason and "map" in refuse.body.reason
            assert "obs_shape" not in refuse.body.reason  # only the fields that differ
            old = raw_socket(ctx, zmq.DEALER, learner.url("control"), b"old-0001")
            old.send_multipart(with_protocol(encode(hello(None, "old")), PROTOCOL_VERSION + 1))
            refuse = recv_message(old, 10)
            assert refuse is not None and refuse.type == m.REFUSE and "protocol" in refuse.body.reason
            wait_for_increments(
                learner,
                before,
                {
                    series_key(BAD, {"socket": "control", "reason": "garbage"}): 1,
                    series_key(BAD, {"socket": "control", "reason": "version"}): 1,
                    series_key(REFUSED, {"reason": "spec"}): 1,
                    series_key(REFUSED, {"reason": "protocol"}): 1,
                },
                d,
            )
            now = learner.metrics()
            assert metric_sum(now, BAD, socket="episodes", reason="internal") == 0
            assert metric_sum(now, BAD, socket="control", reason="internal") == 0
        finally:
            ctx.destroy(linger=0)

        # the daemon is still up, still has its worker and still trains
        before = learner.metric(UPDATES)
        wait_until(
            metric_reaches(learner, UPDATES, before + 3), 20, "training after the bad input", d, watch=[learner, worker]
        )
        assert learner.metric(CONNECTED) >= 1

        # a worker with another map's config is refused at hello: status 2 and the reason on its output
        other = d.worker(learner, "--config", "configs/8m.yaml", name="other-map")
        assert other.wait(60) == 2, other.tail()
        out = other.stdout() + other.stderr()
        assert "refused" in out and "n_agents" in out, other.tail()
        assert "Traceback" not in out
        assert learner.metric(REFUSED, {"reason": "spec"}) >= 2


# ---------------------------------------------------------------- 5. CURVE: only allow-listed workers get in


FAKE_SPEC = {"n_agents": 3, "obs_shape": 4, "state_shape": 5, "n_actions": 6}


@pytest.fixture
def curve_keys(tmp_path) -> dict[str, Path]:
    """A key set for 'worker' and 'intruder' with the intruder taken off the allow-list; one folder per client."""
    from coma_dist.wire.auth import make_keys

    keys = tmp_path / "keys"
    make_keys(keys, ["worker", "intruder"])
    (keys / "allowed" / "intruder.key").unlink()  # issued, but not (or no longer) trusted
    out = {"learner": keys}
    for name in ("worker", "intruder"):
        folder = tmp_path / f"{name}-keys"
        (folder / "clients").mkdir(parents=True)
        shutil.copy(keys / "server.key", folder / "server.key")
        shutil.copy(keys / "clients" / f"{name}.key_secret", folder / "clients" / f"{name}.key_secret")
        out[name] = folder
    return out


class Intruder:
    """SUB, PUSH and DEALER sockets to a learner, with the intruder's CURVE pair and in plaintext."""

    def __init__(self, ctx: zmq.Context, learner, keys_dir: Path) -> None:
        from coma_dist.wire.auth import load_client_keys, secure_client

        keys = load_client_keys(keys_dir)
        self.sockets: list[dict[str, zmq.Socket]] = []
        for curve in (True, False):
            socks = {}
            for kind, port in ((zmq.SUB, "param"), (zmq.PUSH, "episode"), (zmq.DEALER, "control")):
                sock = ctx.socket(kind)
                sock.setsockopt(zmq.LINGER, 0)
                if curve:
                    secure_client(sock, keys)
                if kind == zmq.SUB:
                    sock.setsockopt(zmq.SUBSCRIBE, b"")
                sock.connect(learner.url(port))
                socks[port] = sock
            self.sockets.append(socks)

    def attempt(self) -> None:
        """A hello, junk and an episodes message of another session (each would be counted if it were read)."""
        attempts = [
            ("control", encode(hello(None, "intruder"))),
            ("episode", [b"\xc1 junk"]),
            ("episode", encode(episodes_message(FAKE_SPEC, "x", "intruder"))),
        ]
        for socks in self.sockets:
            for name, frames in attempts:
                with contextlib.suppress(zmq.Again):  # no handshake, no pipe: nothing to queue on
                    socks[name].send_multipart(frames, flags=zmq.NOBLOCK)

    def heard(self) -> list[str]:
        return [name for socks in self.sockets for name, sock in socks.items() if sock.poll(0, zmq.POLLIN)]

    def keep_trying(self, seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.attempt()
            assert not self.heard(), "the intruder received something from the learner"
            time.sleep(0.2)


def assert_nothing_read(metrics: dict[str, float]) -> None:
    assert metric_sum(metrics, BAD) == 0  # not one of the intruder's messages was even decoded
    assert metric_value(metrics, DROPPED, {"reason": "session"}) == 0
    assert metric_sum(metrics, REFUSED) == 0


def test_curve_shuts_out_a_client_that_is_not_on_the_allow_list(tmp_path, curve_keys):
    with Daemons(tmp_path) as d:
        learner = d.learner(t_max=10**7, extra=["--keys-dir", str(curve_keys["learner"])])
        ctx = zmq.Context()
        try:
            intruder = Intruder(ctx, learner, curve_keys["intruder"])
            intruder.keep_trying(3)
            alone = learner.metrics()
        finally:
            ctx.destroy(linger=0)
        assert metric_value(alone, UPDATES) == 0 and metric_value(alone, RECEIVED) == 0
        assert metric_value(alone, CONNECTED) == 0
        for socket_name in ("episodes", "control"):  # no byte of theirs reached the learner's code
            assert metric_value(alone, "coma_learner_wire_received_bytes_total", {"socket": socket_name}) == 0
        assert_nothing_read(alone)


def test_curve_worker_trains_while_the_intruder_still_gets_nothing(tmp_path, curve_keys):
    with Daemons(tmp_path) as d:
        learner = d.learner(t_max=10**7, extra=["--keys-dir", str(curve_keys["learner"])])
        ctx = zmq.Context()
        try:
            intruder = Intruder(ctx, learner, curve_keys["intruder"])
            intruder.attempt()
            worker = d.worker(learner, "--keys-dir", str(curve_keys["worker"]))
            wait_until(connected_is(learner, 1), 30, "the CURVE worker connected", d, watch=[learner, worker])
            wait_until(
                metric_reaches(learner, "coma_learner_wire_received_bytes_total", 1, {"socket": "episodes"}),
                8,
                "episodes from the CURVE worker",
                d,
                watch=[learner, worker],
            )
            wait_until(
                metric_reaches(learner, UPDATES, 3), 30, "training with the CURVE worker", d, watch=[learner, worker]
            )
            intruder.keep_trying(1.5)  # parameters are being published all the while
            now = learner.metrics()
        finally:
            ctx.destroy(linger=0)
        assert metric_value(now, VERSION) >= 3
        assert metric_value(now, CONNECTED) == 1
        assert_nothing_read(now)


# ---------------------------------------------------------------- 6. a stalled learner: backpressure, not memory


def test_a_stalled_learner_holds_the_worker_back_without_growing_its_memory(tmp_path):
    # liveness 10 x 0.5 s outlasts the 3 s stall, so the worker stays in its session and waits on credit
    # (with the harness's 2 s default (LIVENESS_S) it would reconnect instead, which is also fine)
    with Daemons(tmp_path) as d:
        learner = d.learner("cluster.heartbeat_interval_s=0.5", "cluster.liveness=10", t_max=10**7)
        port = free_port()
        worker = d.worker(learner, metrics_port=port)
        wait_until(metric_reaches(learner, UPDATES, 3), 30, "training under way", d, watch=[learner, worker])
        before = scrape(port)
        rss_before = rss_kb(worker.pid)

        learner.send(signal.SIGSTOP)
        try:
            rss_max, deadline = rss_before, time.monotonic() + 3
            while time.monotonic() < deadline:
                rss_max = max(rss_max, rss_kb(worker.pid))
                time.sleep(0.1)
            during = scrape(port)
        finally:
            learner.send(signal.SIGCONT)

        blocked = "coma_worker_send_blocked_seconds_total"
        assert metric_value(during, blocked) - metric_value(before, blocked) > 1.0
        assert (rss_max - rss_before) < 50 * 1024, f"worker RSS grew from {rss_before} kB to {rss_max} kB"
        steps = "coma_worker_env_steps_total"
        assert metric_value(during, steps) - metric_value(before, steps) < 2000  # it waited rather than stepped
        assert worker.alive()

        updates = learner.metric(UPDATES)
        wait_until(
            metric_reaches(learner, UPDATES, updates + 3), 20, "training after SIGCONT", d, watch=[learner, worker]
        )
        after = scrape(port)
        assert metric_value(after, "coma_worker_reconnects_total") == 0
        assert metric_value(after, "coma_worker_learner_connected") == 1


# ---------------------------------------------------------------- 7. `coma train` without --inline


def coma_train(d: Daemons, run_dir: Path, *overrides: str, name: str = "coma-train"):
    # liveness 3 s: the workers never give up on the learner before its goodbye
    argv = [
        sys.executable,
        "-m",
        "coma_dist.cli",
        "train",
        "configs/3m.yaml",
        "workers=2",
        *SMALL,
        "cluster.liveness=15",
        f"run_dir={run_dir}",
        *overrides,
        "--quiet",
    ]
    return d.process(name, argv)


def test_coma_train_runs_a_local_cluster_to_the_end(tmp_path):
    with Daemons(tmp_path) as d:
        run = tmp_path / "run"
        proc = coma_train(d, run, "t_max=1500")
        assert proc.wait(90) == 0, proc.tail()
        summary = json.loads((run / "summary.json").read_text())
        assert summary["env_steps"] >= 1500 and summary["mode"] == "cluster" and summary["interrupted"] is False
        assert "Traceback" not in proc.stderr()


def test_coma_train_with_a_bad_override_exits_2_with_a_short_message(tmp_path):
    with Daemons(tmp_path) as d:
        proc = coma_train(d, tmp_path / "run", "t_max=1500", "learner.td_lambda=2")
        assert proc.wait(60) == 2, proc.tail()
        err = proc.stderr()
        assert "Traceback" not in err and "td_lambda" in err
        lines = [line for line in err.splitlines() if line.strip()]
        # coma_dist/config.py lists every problem under an "invalid config:" heading: one problem, one line
        assert lines[0].startswith("error: ") and len(lines) <= 2, lines
        assert len([line for line in lines if "td_lambda" in line]) == 1, lines
        assert not (tmp_path / "run" / "endpoints.json").exists()  # nothing was started


def test_ctrl_c_on_coma_train_stops_every_process_and_leaves_a_checkpoint(tmp_path):
    with Daemons(tmp_path) as d:
        run = tmp_path / "run"
        proc = coma_train(d, run, "t_max=10000000")
        ends = run / "endpoints.json"
        wait_until(
            lambda: ends.exists() and json.loads(ends.read_text() or "{}").get("metrics_port"),
            60,
            "the local cluster's learner listening",
            watch=[proc],
        )
        info = json.loads(ends.read_text())
        wait_until(metric_reaches(info["metrics_port"], UPDATES, 2), 60, "training under way", watch=[proc])
        kids = children(proc.pid)
        assert info["pid"] in kids and len(kids) == 3, f"expected a learner and two workers, got {kids}"

        proc.send(signal.SIGINT)
        assert proc.wait(60) == 130, proc.tail()
        left = [pid for pid in kids if pid_alive(pid)]
        assert not left, f"still running after Ctrl-C: {left}"
        assert checkpoint_steps(run), "no checkpoint after Ctrl-C"
        assert json.loads((run / "summary.json").read_text())["interrupted"] is True


# ---------------------------------------------------------------- 8. a value-based learner through the service


def test_a_value_learner_trains_through_the_learner_and_a_worker_from_every_episode(tmp_path):
    """MAVEN: QMIX's learner, epsilon-greedy workers and replay, plus its latent z drawn on the worker, sent with
    each episode and read back by the learner (the noise policy's figures come from those episodes)."""
    with Daemons(tmp_path) as d:
        learner = d.learner(
            "algo=maven",
            "value.batch_size=8",
            "value.buffer_size=64",
            "value.updates_per_batch=1",
            "cluster.liveness=15",
            t_max=2000,
        )
        d.worker(learner, name="w0", seed=0)
        assert learner.wait(120) == 0, learner.tail()
        run = Path(learner.run_dir)
    rows = read_jsonl(run / "metrics.jsonl")
    train = [r for r in rows if r["kind"] == "train"]
    assert train[-1]["q_updates"] > 0 and train[-1]["replay_episodes"] >= 8
    assert train[-1]["mi_loss"] > 0 and train[-1]["noise_entropy"] > 0  # the noise policy learned from them
    ckpt = load_checkpoint(sorted((run / "checkpoints").glob("ckpt_*.pt"))[-1])
    z = ckpt["learner"]["replay"]["data"]["noise"]
    assert sorted(set(z.tolist())) == [0, 1]  # both values of z came over the wire with the episodes
    assert train[0]["epsilon"] > 0.9  # the epsilon-greedy schedule (1.0 -> 0.05 over 50k steps), not COMA's
    final = [r for r in rows if r["kind"] == "eval"][-1]
    assert final["final"] and "greedy_win_rate" in final and "sampled_win_rate" not in final
    summary = json.loads((run / "summary.json").read_text())
    assert summary["algo"] == "maven" and not summary["interrupted"]
    assert summary["episodes_dropped_stale"] == 0  # off-policy: lag is measured, never a reason to drop
