"""The learner bench's value-learner path: what one timed call is, and the FLOPs it is divided by."""

from __future__ import annotations

import torch

from bench.learner_speed import build


def test_a_value_learner_call_is_one_gradient_step_on_a_full_replay_and_set_reaches_the_config():
    learner, batch, about = build("lbforaging", "batched", "qmix", torch.device("cpu"), 4, "full", ["value.lr=0.001"])
    assert batch.batch_size == 1 and len(learner.replay) == 5  # 4 prefilled, 1 from the warm-up call
    assert (learner.v.batch_size, learner.v.updates_per_batch, learner.v.lr) == (4, 1, 0.001)
    before = learner.counters["q_updates"]
    learner.train(batch, 0, 0)
    assert learner.counters["q_updates"] == before + 1
    # per agent-row: fc1 27x64 + GRU 3x64x(64+64) + fc2 64x6 multiply-adds; QMIX's mixer per row: its hypernetworks
    agent_macs, mixer_macs = (
        27 * 64 + 3 * 64 * 128 + 64 * 6,
        (54 * 64 + 64 * 96) + (54 * 64 + 64 * 32) + 54 * 32 + 54 * 32 + 32,
    )
    assert about["flops_per_update"] == 4 * 2 * agent_macs * 4 * 51 * 3 + 2 * mixer_macs * 4 * (4 * 50 + 1)
    assert about["set"] == ["value.lr=0.001"]
