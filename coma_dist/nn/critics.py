"""Critics for COMA and the paper's ablations, behind the ``CRITICS`` registry.

Every critic has the same small interface so the learner never branches on names:

* ``build_inputs(state [B,T1,S], obs [B,T1,N,O], actions_onehot [B,T1,N,A]) -> tuple[Tensor, ...]``
  each [B, T1, N, in]; slicing every tensor along dim 1 gives the inputs of those rows
  (the sequential critic sweep relies on this for the feed-forward critics);
* ``forward(inputs) -> CriticOutput(q [B,T,N,A] | None, v [B,T,N] | None)``;
* ``advantage``: which advantage the learner forms from the output (see ``coma_dist.algo.learner``):
  ``'counterfactual'`` A = Q(u^a) - sum_u pi(u) Q(u); ``'q_minus_v'`` A = Q(u^a) - V;
  ``'value'`` (V-only critics) A = y_t - V(s_t), y as ``cfg.learner.value_advantage`` says: the TD
  error r + gamma V(s_{t+1}) (the paper's ablations) or the lambda-return G^lambda_t;
* ``recurrent``: True when the critic unrolls a GRU over time (no per-timestep sweep).

``make_critic(name, env_info, cfg)`` builds one from a ``Config``.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from coma_dist.config import Config
from coma_dist.envs.protocol import EnvInfo
from coma_dist.nn.actor import gru_sequence
from coma_dist.nn.inputs import (
    actor_input_dim,
    build_actor_inputs,
    build_central_v_inputs,
    build_coma_critic_inputs,
    critic_input_dim,
    shift_in_time,
)
from coma_dist.registry import Registry

CRITICS: Registry[type[nn.Module]] = Registry("critic")


@dataclass
class CriticOutput:
    q: torch.Tensor | None = None  # [B, T, N, A] per-action values of agent a
    v: torch.Tensor | None = None  # [B, T, N] state (or history) value for agent a

    def detach(self) -> CriticOutput:
        return CriticOutput(*(x.detach() if x is not None else None for x in (self.q, self.v)))


def mlp(in_dim: int, hidden: int, out_dim: int) -> nn.Sequential:
    """pymarl's critic body: Linear-ReLU-Linear-ReLU-Linear.

    The ReLUs work in place on the Linear outputs (a Linear's backward does not read its output):
    the same values, one [rows, hidden] buffer less per layer (measured: a third off a forward on
    2,880 rows, where the matmuls are the rest).
    """
    return nn.Sequential(
        nn.Linear(in_dim, hidden),
        nn.ReLU(inplace=True),
        nn.Linear(hidden, hidden),
        nn.ReLU(inplace=True),
        nn.Linear(hidden, out_dim),
    )


@CRITICS.register("coma")
class ComaCritic(nn.Module):
    """Q^a(s, u^{-a}, .): input s || o^a || u^{-a} || u_{t-1} || id, |U| outputs in one pass.

    Advantage: counterfactual, A^a = Q(s, u) - sum_u' pi^a(u') Q(s, (u^{-a}, u')).
    """

    advantage = "counterfactual"
    recurrent = False

    def __init__(self, env_info: EnvInfo, cfg: Config) -> None:
        super().__init__()
        self.cfg = cfg.critic
        self.net = mlp(critic_input_dim(env_info, cfg.critic), cfg.critic.hidden_dim, env_info["n_actions"])

    def build_inputs(self, state, obs, actions_onehot) -> tuple[torch.Tensor, ...]:
        return (build_coma_critic_inputs(state, obs, actions_onehot, self.cfg),)

    def forward(self, inputs: tuple[torch.Tensor, ...]) -> CriticOutput:
        return CriticOutput(q=self.net(inputs[0]))


@CRITICS.register("central_v")
class CentralVCritic(nn.Module):
    """V(s): input s || o^a || u_{t-1} || id (no current actions), one output per agent.

    Advantage: the TD error r + gamma V(s_{t+1}) - V(s_t), as the paper's central-V (or the
    lambda-return G^lambda_t - V(s_t) with ``learner.value_advantage=lambda_return``).
    """

    advantage = "value"
    recurrent = False

    def __init__(self, env_info: EnvInfo, cfg: Config) -> None:
        super().__init__()
        self.cfg = cfg.critic
        in_dim = critic_input_dim(env_info, cfg.critic, with_actions=False)
        self.net = mlp(in_dim, cfg.critic.hidden_dim, 1)

    def build_inputs(self, state, obs, actions_onehot) -> tuple[torch.Tensor, ...]:
        return (build_central_v_inputs(state, obs, actions_onehot, self.cfg),)

    def forward(self, inputs: tuple[torch.Tensor, ...]) -> CriticOutput:
        return CriticOutput(v=self.net(inputs[0]).squeeze(-1))


@CRITICS.register("central_qv")
class CentralQVCritic(nn.Module):
    """Two heads: Q(s, u^{-a}, .) on the COMA input and V(s) on the central-V input.

    Both regress on the same TD(lambda) targets (built from the target Q head on the taken
    actions), so V estimates E_pi[Q]. Advantage: A = Q(s, u) - V(s).
    """

    advantage = "q_minus_v"
    recurrent = False

    def __init__(self, env_info: EnvInfo, cfg: Config) -> None:
        super().__init__()
        self.cfg = cfg.critic
        hidden = cfg.critic.hidden_dim
        self.q_net = mlp(critic_input_dim(env_info, cfg.critic), hidden, env_info["n_actions"])
        self.v_net = mlp(critic_input_dim(env_info, cfg.critic, with_actions=False), hidden, 1)

    def build_inputs(self, state, obs, actions_onehot) -> tuple[torch.Tensor, ...]:
        return (
            build_coma_critic_inputs(state, obs, actions_onehot, self.cfg),
            build_central_v_inputs(state, obs, actions_onehot, self.cfg),
        )

    def forward(self, inputs: tuple[torch.Tensor, ...]) -> CriticOutput:
        return CriticOutput(q=self.q_net(inputs[0]), v=self.v_net(inputs[1]).squeeze(-1))


class _IndependentCritic(nn.Module):
    """A per-agent critic on the agent's own history: fc -> ReLU -> GRU over o || u_{t-1} || id.

    Sees only what the actor sees (flags from ``cfg.actor``), so it cannot assign credit.
    """

    recurrent = True
    out_per_action = False

    def __init__(self, env_info: EnvInfo, cfg: Config) -> None:
        super().__init__()
        self.actor_cfg = cfg.actor
        self.n_agents = env_info["n_agents"]
        hidden = cfg.critic.hidden_dim
        self.fc1 = nn.Linear(actor_input_dim(env_info, cfg.actor), hidden)
        self.rnn = nn.GRUCell(hidden, hidden)
        self.fc2 = nn.Linear(hidden, env_info["n_actions"] if self.out_per_action else 1)

    def build_inputs(self, state, obs, actions_onehot) -> tuple[torch.Tensor, ...]:
        last = shift_in_time(actions_onehot)
        return (build_actor_inputs(obs, last, self.n_agents, self.actor_cfg),)

    def _unroll(self, x: torch.Tensor) -> torch.Tensor:
        """x [B, T, N, in] -> fc2 outputs [B, T, N, out], hidden zero at t=0 (the actor's ``gru_sequence``)."""
        b, t_len, n, _ = x.shape
        z = self.fc1(x.transpose(0, 1).reshape(t_len, b * n, -1)).relu_()  # time-major, as the actor's unroll
        h = torch.zeros(b * n, self.rnn.hidden_size, device=x.device, dtype=z.dtype)
        hs = gru_sequence(z, h, self.rnn, training=self.training)
        return self.fc2(hs).view(t_len, b, n, -1).transpose(0, 1)


@CRITICS.register("iac_v")
class IACVCritic(_IndependentCritic):
    """V(tau^a) per agent. Advantage: the TD error r + gamma V(tau^a_{t+1}) - V(tau^a_t) (or G^lambda_t - V)."""

    advantage = "value"

    def forward(self, inputs: tuple[torch.Tensor, ...]) -> CriticOutput:
        return CriticOutput(v=self._unroll(inputs[0]).squeeze(-1))


@CRITICS.register("iac_q")
class IACQCritic(_IndependentCritic):
    """Q(tau^a, .) per agent. Advantage: A = Q(tau^a, u^a) - sum_u pi^a(u) Q(tau^a, u)."""

    advantage = "counterfactual"
    out_per_action = True

    def forward(self, inputs: tuple[torch.Tensor, ...]) -> CriticOutput:
        return CriticOutput(q=self._unroll(inputs[0]))


def make_critic(name: str, env_info: EnvInfo, cfg: Config) -> nn.Module:
    """The critic registered as ``name`` (or a ``package.module:Class`` import path)."""
    return CRITICS.resolve(name)(env_info, cfg)
