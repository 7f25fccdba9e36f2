"""Real worker processes without ``--seed`` against the real control plane: their episodes differ.

The test plays the learner's socket loop itself (the service's own control plane and
episode checks, no training), so it can keep every episode each worker sends.
"""

from __future__ import annotations

import time

import numpy as np
import zmq
from coma_dist.learner.service import LearnerService

from coma_dist.loader import load_config
from coma_dist.wire import messages as m
from coma_dist.wire.codec import decode
from coma_dist.wire.episodes import unpack_episodes
from tests.helpers.daemons import SMALL, Daemons


def collect(svc: LearnerService, want: int, timeout_s: float) -> dict[str, list[dict]]:
    """Run the control plane and keep the episodes each worker sends until every one sent ``want``."""
    got: dict[str, list[dict]] = {}
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and not (len(got) == 2 and min(map(len, got.values())) >= want):
        svc.serve_control(20)
        while True:
            try:
                frames = svc.endpoint.sockets.episodes.recv_multipart(flags=zmq.NOBLOCK, copy=False)
            except zmq.Again:
                break
            msg = decode(frames, svc.endpoint.limits)
            assert msg.type == m.EPISODES
            assert svc.control.accept_episodes(msg.sender, len(msg.arrays["lengths"]))
            name = msg.sender.rsplit("-", 1)[0]
            got.setdefault(name, []).extend(unpack_episodes(msg, svc.spec, svc.version, 256))
    return got


def test_two_workers_started_without_a_seed_play_different_battles(tmp_path):
    cfg = load_config(
        None,
        [
            *SMALL,
            f"run_dir={tmp_path / 'run'}",
            "cluster.episode_port=0",
            "cluster.param_port=0",
            "cluster.control_port=0",
        ],
    )
    svc = LearnerService(cfg, quiet=True)
    svc.bind()
    ends = svc.endpoint.sockets.endpoints
    try:
        with Daemons(tmp_path) as d:
            for name in ("w0", "w1"):
                d.worker((ends.episode_port, ends.param_port, ends.control_port), name=name, seed=None)
            got = collect(svc, want=8, timeout_s=60)
        assert sorted(got) == ["w0", "w1"], d.tails()
        seeds = sorted(w.seed for w in svc.roster.workers.values())
        assert len(set(seeds)) == 2  # both derived by the learner, and distinct
        first, second = got["w0"][:8], got["w1"][:8]
        same = sum(
            np.array_equal(a["obs"], b["obs"]) and np.array_equal(a["actions"], b["actions"])
            for a in first
            for b in second
        )
        assert same == 0  # with the old default (both seeded 0) every episode had a twin
    finally:
        svc.close()
