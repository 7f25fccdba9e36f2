"""The collectors' numpy acting step against the torch reference ``act``: the same numbers, bit for bit."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from coma_dist.config import ActorConfig
from coma_dist.nn.actor import RNNActor
from coma_dist.train.acting import BatchActing, act

B, N, A, O = 5, 3, 9, 30


def make(cfg: ActorConfig, hidden: int = 16, seed: int = 0) -> tuple[RNNActor, BatchActing]:
    torch.manual_seed(seed)
    actor = RNNActor(O + A * cfg.obs_last_action + N * cfg.obs_agent_id, hidden, A)
    return actor, BatchActing(actor, cfg, B, N, A, O, torch.device("cpu"))


def random_step(rng: np.random.Generator, density: float) -> tuple[np.ndarray, np.ndarray]:
    obs = (rng.standard_normal((B, N, O)) * rng.uniform(0.1, 20)).astype(np.float32)
    avail = rng.random((B, N, A)) < density
    avail[..., 0] |= ~avail.any(-1)  # every agent keeps an action
    return obs, avail


@pytest.mark.parametrize(
    "cfg",
    [
        ActorConfig(),
        ActorConfig(obs_last_action=False),
        ActorConfig(obs_agent_id=False),
        ActorConfig(action_selector="epsilon_greedy"),
    ],
)
def test_same_actions_probabilities_hidden_and_generator_as_act(cfg):
    actor, acting = make(cfg)
    rng = np.random.default_rng(0)
    g_ref, g_new = torch.Generator().manual_seed(7), torch.Generator().manual_seed(7)
    h_ref = h_new = actor.init_hidden(B * N)
    last = torch.zeros(B, N, A)
    for step in range(60):
        obs, avail = random_step(rng, density=[0.1, 0.5, 0.9][step % 3])
        epsilon = [0.5, 0.0, 1.0, 0.05, 0.3][step % 5]
        with torch.inference_mode():
            u_ref, p_ref, h_ref = act(
                actor, cfg, torch.from_numpy(obs), torch.from_numpy(avail), last, h_ref, epsilon, g_ref
            )
        u_new, p_new, h_new = acting(obs, avail, h_new, epsilon, g_new)
        np.testing.assert_array_equal(u_new, u_ref.numpy())
        assert u_new.dtype == np.int64 and p_new.dtype == np.float32
        np.testing.assert_array_equal(p_new, p_ref.numpy())  # exact: no tolerance
        assert torch.equal(h_new, h_ref)
        assert torch.equal(g_new.get_state(), g_ref.get_state())
        last = torch.nn.functional.one_hot(u_ref, A).float()
        np.testing.assert_array_equal(acting.last_onehot, last.numpy())
        if step % 7 == 3:  # some battles restart: their last actions are forgotten
            restart = rng.random(B) < 0.5
            acting.forget(restart)
            last[torch.from_numpy(restart)] = 0.0


def test_actor_with_trainable_parameters_is_not_recorded():
    """The inline trainer's actor requires grad: acting must neither record a graph nor fail to convert."""
    cfg = ActorConfig()
    actor, acting = make(cfg)
    assert all(p.requires_grad for p in actor.parameters())
    obs, avail = random_step(np.random.default_rng(1), 0.5)
    _, _, hidden = acting(obs, avail, actor.init_hidden(B * N), 0.2, torch.Generator().manual_seed(0))
    assert not hidden.requires_grad


def test_an_agent_without_available_actions_is_refused_like_the_reference():
    actor, acting = make(ActorConfig())
    obs, avail = random_step(np.random.default_rng(2), 0.5)
    avail[1, 2] = False
    with pytest.raises(ValueError, match="no available action"), torch.inference_mode():
        act(
            actor,
            ActorConfig(),
            torch.from_numpy(obs),
            torch.from_numpy(avail),
            torch.zeros(B, N, A),
            actor.init_hidden(B * N),
            0.2,
            None,
        )
    with pytest.raises(ValueError, match="no available action"), np.errstate(divide="ignore", invalid="ignore"):
        acting(obs, avail, actor.init_hidden(B * N), 0.2, None)


def test_nan_probabilities_are_refused():
    actor, acting = make(ActorConfig())
    with torch.no_grad():
        actor.fc2.bias.fill_(float("nan"))
    obs, avail = random_step(np.random.default_rng(3), 0.5)
    with pytest.raises(RuntimeError):
        acting(obs, avail, actor.init_hidden(B * N), 0.2, None)
