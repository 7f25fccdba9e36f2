"""The streaming collector: complete, correctly padded, deterministic episodes, nothing dropped."""

from __future__ import annotations

import pytest
import torch

from coma_dist.config import ActorConfig, EnvConfig
from coma_dist.envs.factory import make_env
from coma_dist.nn.actor import RNNActor
from coma_dist.nn.inputs import actor_input_dim
from coma_dist.train.streaming import StreamingCollector


def make_collector(n_envs: int = 4, seed: int = 0, map_name: str = "3m") -> StreamingCollector:
    env = make_env(EnvConfig(map=map_name, n_envs=n_envs), seed=seed)
    info = env.get_env_info()
    torch.manual_seed(0)
    actor = RNNActor(actor_input_dim(info, ActorConfig()), 16, info["n_actions"])
    return StreamingCollector(env, actor, ActorConfig(), info, torch.device("cpu"), torch.Generator().manual_seed(seed))


def test_batches_are_complete_and_padded():
    collector = make_collector()
    for _ in range(3):
        batch, stats = collector.collect(epsilon=0.3)
        lengths = batch.filled.sum(1)
        assert torch.equal(lengths, torch.as_tensor(stats.lengths))
        for j, length in enumerate(lengths.tolist()):
            ended = batch.terminated[j] | batch.truncated[j]
            assert ended[length - 1] and not ended[: length - 1].any()  # ends exactly at its last row
            assert float(batch.reward[j, :length].sum()) == pytest.approx(stats.returns[j], rel=1e-5, abs=1e-5)
            # the bootstrap action at row L is one the final state allows
            final_avail = batch.avail_actions[j, length]
            assert final_avail.gather(-1, batch.actions[j, length].unsqueeze(-1)).all()
            # padding rows: zeros, probability 1, only no-op available
            assert not batch.obs[j, length + 1 :].any()
            assert batch.avail_actions[j, length + 1 :, :, 0].all()
            assert not batch.avail_actions[j, length + 1 :, :, 1:].any()
            assert (batch.behaviour_probs[j, length + 1 :] == 1).all()
        taken = batch.avail_actions.gather(-1, batch.actions.unsqueeze(-1)).squeeze(-1)
        assert taken.all()  # every recorded action was available where it was taken
        assert ((batch.behaviour_probs > 0) & (batch.behaviour_probs <= 1)).all()


def test_deterministic_and_resumable():
    a, b = make_collector(seed=3), make_collector(seed=3)
    a.collect(0.2)
    b.collect(0.2)
    saved = b.state_dict()
    env_saved = b.env.state.copy()
    batch_a, _ = a.collect(0.2)
    c = make_collector(seed=3)
    c.load_state_dict(saved)
    c.env.state = env_saved
    c.generator.set_state(b.generator.get_state())
    batch_c, _ = c.collect(0.2)
    for name in ("obs", "state", "actions", "reward", "filled", "behaviour_probs"):
        assert torch.equal(getattr(batch_a, name), getattr(batch_c, name)), name


def test_no_episode_is_dropped():
    collector = make_collector(n_envs=3)
    before = int(collector.env.state.episode_index.sum())
    total = 0
    for _ in range(4):
        _, stats = collector.collect(0.5)
        total += len(stats.lengths)
    in_queue = len(collector.finished)
    started = int(collector.env.state.episode_index.sum()) - before  # episodes begun since
    in_progress = 3  # one per battle slot (an ended one is queued at the next step)
    assert total + in_queue + in_progress == started


def test_fewer_episodes_per_batch_than_battles():
    env = make_env(EnvConfig(map="3m", n_envs=6), seed=1)
    info = env.get_env_info()
    actor = RNNActor(actor_input_dim(info, ActorConfig()), 16, info["n_actions"])
    collector = StreamingCollector(
        env, actor, ActorConfig(), info, torch.device("cpu"), torch.Generator().manual_seed(1), batch_episodes=2
    )
    for _ in range(5):
        batch, stats = collector.collect(0.5)
        assert batch.batch_size == 2 and len(stats.lengths) == 2


def test_rows_carry_the_epsilon_that_chose_them():
    """The batch's epsilon is the behaviour's per row (the learner's pi uses it), even across a change."""
    collector = make_collector()
    collector.step(0.4)
    collector.step(0.4)
    batch, _ = collector.collect(0.1)
    hi, lo = torch.tensor(0.4), torch.tensor(0.1)
    started_early = 0
    for j, length in enumerate(batch.filled.sum(1).tolist()):
        eps = batch.epsilon[j, : length + 1]
        early = int((eps == hi).sum())  # an episode begun at the first step: its first two rows at 0.4
        assert early in (0, 2) and torch.equal(eps[early:], lo.expand(length + 1 - early))
        started_early += early == 2
        assert not batch.epsilon[j, length + 1 :].any()  # padding
    assert started_early > 0
