"""Evaluation scheduling: the note on what evaluations cost against the training between them."""

from __future__ import annotations

from coma_dist.loader import load_config
from coma_dist.train.evaluate import evaluation_cost_note


def test_evaluation_cost_note_warns_only_when_evaluations_can_outweigh_training():
    cfg = load_config(None, [])  # 2 modes x 32 episodes every 10,000 steps
    assert evaluation_cost_note(cfg, 60) is None  # 3m: at most 3,840 steps
    note = evaluation_cost_note(cfg, 500)  # rware: up to 32,000
    assert note is not None and "32,000" in note and "eval.interval" in note
    assert evaluation_cost_note(load_config(None, ["eval.sampled=false"]), 300) is None  # 9,600
    assert evaluation_cost_note(load_config(None, ["eval.interval=0"]), 500) is None  # evaluations off
