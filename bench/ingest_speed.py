"""The learner's episode-ingest ceiling: its own receive path, fed by senders that do no simulation.

    .venv/bin/python bench/ingest_speed.py [MAP] [--senders 1,4,16] [--seconds 5] [--episodes-per-message 4] [--json]

Real episodes are made once with the ``StreamingCollector`` (the learner's initial actor,
epsilon 0.5, 32 battles) and pre-encoded as ``episodes`` messages (``pack_episodes`` +
``encode``, the learner's session). For each sender count M, M sender *processes* (spawned,
so they do not share the receiver's GIL) blast those frames through PUSH sockets at the
episode PULL socket of a real ``LearnerService`` (``bind()`` on free ports). The receiver,
this process with 1 torch thread, does what the learner's ``pump`` does: poll, drain with
``recv_multipart(copy=False)``, ``service.endpoint.on_episodes(frames)`` (decode with every check,
session check, ``unpack_episodes`` against the spec, intake, counters) and empties the
intake as it goes so it never fills. Counted from the service's own Prometheus counters over
``--seconds`` after a warm-up: messages, episodes, env steps and bytes accepted per second,
plus the receiver's CPU use (its main thread and libzmq's I/O thread). The in-process row
calls ``on_episodes`` on the same frames with no socket at all: the decode-and-validate
ceiling the socket rows are compared with. Target: >= 200k env steps/s of 3m on one core.

Senders use the worker's high-water mark (``cluster.send_hwm``; ``--sndhwm`` to change it).
Unless ``--pin`` is given, senders and receiver share all the cores of the machine; with it,
the receiver (and its I/O thread) runs on CPU 0 and the senders on the other CPUs.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import sys
import tempfile
import time
from pathlib import Path

import zmq

ROOT = Path(__file__).resolve().parent.parent
TARGET_STEPS_PER_S = 200_000
WARMUP_S = 0.5
SENDER = "bench-sender"  # the name in every message's header, admitted to the learner's roster


# ---------------------------------------------------------------- sender processes (kept light: zmq only)
def sender(url: str, messages: list[list[bytes]], hwm: int, cpus: list[int] | None, ready, stop) -> None:
    if cpus:
        os.sched_setaffinity(0, cpus)
    ctx = zmq.Context()
    sock = ctx.socket(zmq.PUSH)
    sock.setsockopt(zmq.LINGER, 0)
    sock.setsockopt(zmq.SNDHWM, hwm)
    sock.connect(url)
    ready.put(os.getpid())
    i, n = 0, len(messages)
    try:
        while not stop.is_set():
            if not sock.poll(100, zmq.POLLOUT):
                continue
            try:
                sock.send_multipart(messages[i % n], flags=zmq.NOBLOCK, copy=False)
            except zmq.Again:
                continue
            i += 1
    finally:
        sock.close(linger=0)
        ctx.term()


# ---------------------------------------------------------------- the receiver
def say(text: str) -> None:
    print(f"ingest_speed: {text}", file=sys.stderr, flush=True)


def build_service(map_name: str, run_dir: str, overrides: list[str]):
    if str(ROOT) not in sys.path:
        sys.path.insert(0, str(ROOT))
    from coma_dist.learner.service import LearnerService

    from coma_dist.loader import load_config

    cfg = load_config(
        None,
        [
            f"map={map_name}",
            "device=cpu",
            f"run_dir={run_dir}",
            "cluster.host=127.0.0.1",
            "cluster.episode_port=0",
            "cluster.param_port=0",
            "cluster.control_port=0",
            "cluster.metrics_port=0",
            *overrides,
        ],
    )
    return LearnerService(cfg, quiet=True)


def admit_sender(service, name: str) -> None:
    """A roster entry for the senders, with credit that never runs out.

    The learner accepts episodes only from a worker that said hello and only within the
    send credit it granted; here one entry stands for every sender process, so the credit
    check runs per message as it does in the learner, but the senders never wait for a grant.
    """
    entry = service.roster.join(name.encode(), name, 0)
    entry.credit = 1 << 60


def make_messages(service, n_messages: int, per_message: int, seed: int) -> tuple[list[list[bytes]], dict]:
    import torch

    from coma_dist.envs.factory import make_env
    from coma_dist.train.streaming import StreamingCollector
    from coma_dist.wire.codec import encode
    from coma_dist.wire.episodes import pack_episodes

    cfg = service.cfg
    admit_sender(service, SENDER)
    env = make_env(cfg.env, seed=seed, n_envs=cfg.env.n_envs)
    info = env.get_env_info()
    collector = StreamingCollector(
        env,
        service.learner.actor,
        cfg.actor,
        info,
        torch.device("cpu"),
        torch.Generator().manual_seed(seed),
        batch_episodes=1,
    )
    collector.policy_version = service.version
    want = n_messages * per_message
    while len(collector.finished) < want:
        collector.step(0.5)
    episodes = collector.pop_finished(want)
    messages = []
    for j in range(n_messages):
        chunk = episodes[j * per_message : (j + 1) * per_message]
        frames = encode(pack_episodes(chunk, service.session, sender=SENDER, seq=j))
        messages.append([bytes(f) for f in frames])
    steps = sum(e["length"] for e in episodes)
    nbytes = sum(len(f) for msg in messages for f in msg)
    return messages, {
        "episodes": want,
        "env_steps": steps,
        "mean_episode_length": steps / want,
        "bytes_per_message": nbytes / n_messages,
        "bytes_per_step": nbytes / steps,
    }


class Counts:
    """The service's own counters (what it accepted), read before and after a window."""

    def __init__(self, service) -> None:
        self.reg = service.metrics.registry

    def read(self) -> dict:
        get = self.reg.get_sample_value
        return {
            "episodes": get("coma_learner_episodes_received_total") or 0.0,
            "env_steps": get("coma_learner_env_steps_received_total") or 0.0,
            "bytes": get("coma_learner_wire_received_bytes_total", {"socket": "episodes"}) or 0.0,
            "bad": self._total("coma_learner_bad_messages"),
            "dropped": self._total("coma_learner_episodes_dropped"),
            "cpu_s": time.process_time(),
            "wall": time.perf_counter(),
        }

    def _total(self, family: str) -> float:
        """A counter family summed over its labels (bad messages by reason, dropped episodes by reason)."""
        return sum(
            s.value for f in self.reg.collect() if f.name == family for s in f.samples if s.name.endswith("_total")
        )


def rates(before: dict, after: dict, messages: int) -> dict:
    wall = after["wall"] - before["wall"]
    d = {k: after[k] - before[k] for k in ("episodes", "env_steps", "bytes", "bad", "dropped", "cpu_s")}
    return {
        "seconds": wall,
        "messages_per_s": messages / wall,
        "episodes_per_s": d["episodes"] / wall,
        "env_steps_per_s": d["env_steps"] / wall,
        "mb_per_s": d["bytes"] / wall / 1e6,
        "receiver_cpu": d["cpu_s"] / wall,
        "bad_messages": int(d["bad"]),
        "episodes_dropped": int(d["dropped"]),
    }


def in_process(service, messages: list[list[bytes]], seconds: float) -> dict:
    """``on_episodes`` on the pre-encoded frames with no socket: the decode-and-validate ceiling."""
    counts, queue, n = Counts(service), service.intake.queue, len(messages)
    end = time.perf_counter() + WARMUP_S
    i = 0
    while time.perf_counter() < end:
        service.endpoint.on_episodes(messages[i % n])
        queue.clear()
        i += 1
    before, sent = counts.read(), 0
    end = before["wall"] + seconds
    while time.perf_counter() < end:
        for _ in range(16):
            service.endpoint.on_episodes(messages[(i + sent) % n])
            queue.clear()
            sent += 1
    return rates(before, counts.read(), sent)


def drain(service, until: float) -> int:
    """The learner's pump for the episode socket only, until ``until``; returns the messages handled."""
    sock, queue, handled = service.endpoint.sockets.episodes, service.intake.queue, 0
    poller = zmq.Poller()
    poller.register(sock, zmq.POLLIN)
    while True:
        left = until - time.perf_counter()
        if left <= 0:
            return handled
        if not poller.poll(min(100, max(1, int(left * 1000)))):
            continue
        for _ in range(64):  # DRAIN_PER_PUMP in learner/endpoint.py
            try:
                frames = sock.recv_multipart(flags=zmq.NOBLOCK, copy=False)
            except zmq.Again:
                break
            service.endpoint.on_episodes(frames)
            queue.clear()
            handled += 1


def over_sockets(service, messages: list[list[bytes]], m: int, seconds: float, hwm: int, pin: bool) -> dict:
    ctx = mp.get_context("spawn")
    ready, stop = ctx.Queue(), ctx.Event()
    url = f"tcp://127.0.0.1:{service.endpoint.sockets.endpoints.episode_port}"
    others = sorted(os.sched_getaffinity(0) - {0}) if pin else None
    procs = [ctx.Process(target=sender, args=(url, messages, hwm, others, ready, stop), daemon=True) for _ in range(m)]
    for p in procs:
        p.start()
    try:
        for _ in procs:
            ready.get(timeout=60)
        drain(service, time.perf_counter() + WARMUP_S)
        counts = Counts(service)
        before = counts.read()
        handled = drain(service, before["wall"] + seconds)
        result = rates(before, counts.read(), handled)
    finally:
        stop.set()
        for p in procs:
            p.join(timeout=10)
            if p.is_alive():
                p.terminate()
                p.join()
    # what is still queued in the socket is left behind: the next run starts with a fresh set of senders
    drain(service, time.perf_counter() + 0.2)
    return result


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("map", nargs="?", default="3m")
    ap.add_argument("--senders", default="1,4,16", help="sender process counts, comma-separated")
    ap.add_argument("--seconds", type=float, default=5.0, help="measured seconds per sender count")
    ap.add_argument("--episodes-per-message", type=int, default=4)
    ap.add_argument("--messages", type=int, default=16, help="distinct pre-encoded messages each sender cycles")
    ap.add_argument("--sndhwm", type=int, default=0, help="sender SNDHWM (0: the config's cluster.send_hwm)")
    ap.add_argument("--pin", action="store_true", help="receiver on CPU 0, senders on the other CPUs")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    ap.add_argument("overrides", nargs="*", help="key=value config overrides for the learner service")
    args = ap.parse_args()
    if str(ROOT) not in sys.path:
        sys.path.insert(0, str(ROOT))
    from coma_dist.service.process import cores, set_threads

    set_threads(1)  # the receiver: one torch thread (spawned senders inherit the env vars; they use no torch)
    cpus, n_cores = sorted(os.sched_getaffinity(0)), cores()
    pin = args.pin and len(cpus) > 1
    if pin:
        os.sched_setaffinity(0, {0})  # before bind(): libzmq's I/O thread inherits it
    senders = [int(s) for s in args.senders.split(",") if s]
    with tempfile.TemporaryDirectory(prefix="bench_ingest_") as tmp:
        service = build_service(args.map, tmp, args.overrides)
        try:
            service.bind()
            hwm = args.sndhwm or service.cfg.cluster.send_hwm
            say(f"making {args.messages * args.episodes_per_message} {args.map} episodes with the streaming collector")
            messages, made = make_messages(service, args.messages, args.episodes_per_message, args.seed)
            rows = [{"senders": 0, **in_process(service, messages, args.seconds)}]
            for m in senders:
                say(f"{m} sender process(es), {args.seconds:g}s")
                rows.append({"senders": m, **over_sockets(service, messages, m, args.seconds, hwm, pin)})
        finally:
            service.close()
    base = rows[0]["env_steps_per_s"]
    for r in rows:
        r["x_in_process"] = r["env_steps_per_s"] / base if base else float("nan")
        r["meets_target"] = r["env_steps_per_s"] >= TARGET_STEPS_PER_S
    layout = (
        f"pinned: receiver on CPU 0, senders on CPUs {cpus[1:]}"
        if pin
        else f"senders and receiver share the {n_cores} cores of this machine (not pinned)"
    )
    if args.json:
        print(
            json.dumps(
                {
                    "map": args.map,
                    "episodes_per_message": args.episodes_per_message,
                    "sndhwm": hwm,
                    "cores": n_cores,
                    "pinned": pin,
                    "layout": layout,
                    "messages": made,
                    "target_env_steps_per_s": TARGET_STEPS_PER_S,
                    "results": rows,
                }
            )
        )
        return 0
    print(
        f"ingest_speed  map={args.map}  {args.episodes_per_message} episodes/message "
        f"({made['bytes_per_message'] / 1e3:,.1f} kB, mean episode length {made['mean_episode_length']:.1f}, "
        f"{made['bytes_per_step']:.0f} bytes/env step)  sender SNDHWM {hwm}  {args.seconds:g}s per row"
    )
    print(f"receiver: LearnerService.on_episodes, 1 torch thread; {layout}")
    print(
        f"{'senders':<12}{'msgs/s':>9}{'episodes/s':>12}{'env steps/s':>13}{'MB/s':>8}{'x in-proc':>10}"
        f"{'recv CPU':>10}{'rejected':>9}{'>= 200k':>8}"
    )
    for r in rows:
        name = "in-process" if r["senders"] == 0 else str(r["senders"])
        print(
            f"{name:<12}{r['messages_per_s']:>9,.0f}{r['episodes_per_s']:>12,.0f}{r['env_steps_per_s']:>13,.0f}"
            f"{r['mb_per_s']:>8,.1f}{r['x_in_process']:>10.2f}{r['receiver_cpu']:>10.2f}"
            f"{r['bad_messages'] + r['episodes_dropped']:>9}{'yes' if r['meets_target'] else 'no':>8}"
        )
    print(
        "recv CPU: the receiver process's CPU seconds per second (main thread + libzmq I/O thread). "
        "in-process: on_episodes on the same frames with no socket. rejected: bad messages + episodes dropped "
        "(session, credit). "
        "Senders ignore the learner's send credit (one roster entry with unlimited credit): this is the ceiling."
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
