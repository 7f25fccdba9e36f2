"""Input builders: block order, the zeroed own-action block, previous actions, ids, sizes."""

from __future__ import annotations

import torch

from coma_dist.config import ActorConfig, CriticConfig
from coma_dist.nn.inputs import (
    actions_onehot,
    actor_input_dim,
    build_actor_inputs,
    build_central_v_inputs,
    build_coma_critic_inputs,
    critic_input_dim,
)

B, T1, N, A, O, S = 2, 3, 3, 4, 5, 6
ENV_INFO = dict(n_agents=N, n_actions=A, obs_shape=O, state_shape=S, episode_limit=2, n_envs=B)


def data(seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    state = torch.randn(B, T1, S, generator=g)
    obs = torch.randn(B, T1, N, O, generator=g)
    actions = torch.randint(0, A, (B, T1, N), generator=g)
    return state, obs, actions, actions_onehot(actions, A)


def test_actor_inputs_layout_and_flags() -> None:
    _, obs, actions, u = data()
    x = build_actor_inputs(obs, u, N, ActorConfig())
    assert x.shape == (B, T1, N, actor_input_dim(ENV_INFO, ActorConfig()))
    torch.testing.assert_close(x[..., :O], obs)
    torch.testing.assert_close(x[..., O : O + A], u)
    torch.testing.assert_close(x[0, 1, :, O + A :], torch.eye(N))
    bare = build_actor_inputs(obs, u, N, ActorConfig(obs_last_action=False, obs_agent_id=False))
    torch.testing.assert_close(bare, obs)
    assert actor_input_dim(ENV_INFO, ActorConfig(obs_last_action=False)) == O + N


def test_coma_critic_inputs_by_hand() -> None:
    state, obs, actions, u = data()
    cfg = CriticConfig()
    x = build_coma_critic_inputs(state, obs, u, cfg)
    assert x.shape == (B, T1, N, critic_input_dim(ENV_INFO, cfg))
    for b in range(B):
        for t in range(T1):
            for a in range(N):
                others = torch.cat([torch.zeros(A) if j == a else u[b, t, j] for j in range(N)])
                prev = u[b, t - 1].reshape(-1) if t > 0 else torch.zeros(N * A)
                want = torch.cat([state[b, t], obs[b, t, a], others, prev, torch.eye(N)[a]])
                torch.testing.assert_close(x[b, t, a], want)


def test_critic_flags_and_central_v() -> None:
    state, obs, _, u = data()
    cfg = CriticConfig(obs_individual_obs=False, obs_last_action=False)
    x = build_coma_critic_inputs(state, obs, u, cfg)
    assert x.shape[-1] == S + N * A + N == critic_input_dim(ENV_INFO, cfg)
    v = build_central_v_inputs(state, obs, u, CriticConfig())
    assert v.shape[-1] == S + O + N * A + N == critic_input_dim(ENV_INFO, CriticConfig(), with_actions=False)
    torch.testing.assert_close(v[:, 0, :, S + O : S + O + N * A], torch.zeros(B, N, N * A))  # u_{-1} = 0
    torch.testing.assert_close(v[:, 2, 1, S + O : S + O + N * A], u[:, 1].reshape(B, -1))
