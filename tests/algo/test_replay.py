"""The episode replay: what a slot holds after the ring wraps, how a sample is cut, and what a resume restores."""

from __future__ import annotations

import pytest
import torch

from coma_dist.algo.episode import EpisodeBatch
from coma_dist.algo.replay import EpisodeReplay

LIMIT, N, A = 6, 2, 3


def episodes(lengths: list[int], rows: int, fill: float, noise: list[int] | None = None) -> EpisodeBatch:
    """Episodes of the given lengths, padded to ``rows`` steps; every real value is ``fill`` (padding zeros)."""
    b = len(lengths)
    filled = torch.arange(rows)[None, :] < torch.tensor(lengths)[:, None]
    live = torch.arange(rows + 1)[None, :] <= torch.tensor(lengths)[:, None]
    zeros = torch.zeros(b, rows + 1)
    return EpisodeBatch(
        obs=torch.full((b, rows + 1, N, 4), fill) * live[:, :, None, None],
        state=torch.full((b, rows + 1, 5), fill) * live[:, :, None],
        avail_actions=live[:, :, None, None].expand(b, rows + 1, N, A).clone(),
        actions=torch.ones(b, rows + 1, N, dtype=torch.int64) * live[:, :, None],
        behaviour_probs=zeros[:, :, None].expand(b, rows + 1, N).clone(),
        reward=torch.full((b, rows), fill) * filled,
        terminated=filled & ~torch.roll(filled, -1, 1) & (torch.arange(rows) < rows - 1),
        truncated=torch.zeros(b, rows, dtype=torch.bool),
        filled=filled,
        epsilon=zeros,
        noise=None if noise is None else torch.tensor(noise),
    )


def test_a_shorter_episode_overwriting_a_longer_one_leaves_no_rows_of_it_and_samples_are_cut_after_the_longest():
    replay = EpisodeReplay(capacity=2, episode_limit=LIMIT, seed=0)
    replay.add(episodes([6, 5], LIMIT, 1.0, noise=[3, 4]))
    replay.add(episodes([2, 3], 3, 2.0, noise=[1, 2]))  # a shorter batch: both slots overwritten
    assert (replay.size, replay.next) == (2, 0) and replay.data["noise"].tolist() == [1, 2]
    assert replay.data["obs"][:, 4:].abs().sum() == 0 and replay.data["reward"][0, 2:].abs().sum() == 0
    assert replay.data["filled"].sum(1).tolist() == [2, 3]
    sample = replay.sample(2)
    assert sample.max_t == 3 and sample.obs.shape[1] == 4  # cut after the longest episode, with its +1 row
    assert sorted(sample.noise.tolist()) == [1, 2] and sorted(sample.filled.sum(1).tolist()) == [2, 3]
    with pytest.raises(ValueError, match="episodes of 7 steps do not fit a buffer for 6-step episodes"):
        replay.add(episodes([7], 7, 1.0))


def test_a_resume_restores_the_episodes_the_ring_position_and_the_sampling_stream():
    replay = EpisodeReplay(capacity=4, episode_limit=LIMIT, seed=5)
    replay.add(episodes([3, 4, 5], LIMIT, 1.0, noise=[0, 1, 2]))
    saved = replay.state_dict()
    assert saved["data"]["obs"].shape[0] == 3  # only the filled slots are saved
    again = EpisodeReplay(capacity=4, episode_limit=LIMIT, seed=99)
    again.load_state_dict(saved)
    assert (again.size, again.next, again.data["obs"].shape[0]) == (3, 3, 4)
    assert torch.equal(again.sample(3).reward, replay.sample(3).reward)  # the same stream after the resume
    old = {**saved, "data": {k: v for k, v in saved["data"].items() if k != "noise"}}  # before MAVEN's z
    older = EpisodeReplay(capacity=4, episode_limit=LIMIT, seed=0)
    older.load_state_dict(old)
    assert older.data["noise"].dtype == torch.int64 and older.data["noise"].tolist() == [0, 0, 0, 0]
    empty = EpisodeReplay(capacity=4, episode_limit=LIMIT, seed=0)
    empty.load_state_dict(EpisodeReplay(capacity=4, episode_limit=LIMIT, seed=0).state_dict())
    assert len(empty) == 0 and empty.data == {}
