"""Input builders for the actor and the critics (pymarl's block order).

Actor, per agent a at time t:   o^a_t || u^a_{t-1} (one-hot, zeros at t=0) || id(a) [|| z, MAVEN's latent one-hot]
COMA critic, per agent a:       s_t || o^a_t || u^{-a}_t || u_{t-1} || id(a)
    u^{-a}_t is the joint action one-hot (N*|U|) with agent a's own block zeroed, so
    one forward pass gives Q^a(s, u^{-a}, .) for all of a's actions; u_{t-1} is every
    agent's previous action (own included), zeros at t=0.
Central-V critic, per agent a:  s_t || o^a_t || u_{t-1} || id(a)   (no current actions)

The o^a and u_{t-1} blocks follow ``cfg.critic.obs_individual_obs`` and
``cfg.critic.obs_last_action``; the actor's last action and id follow
``cfg.actor.obs_last_action`` / ``cfg.actor.obs_agent_id``. All builders are pure
and work on any leading dims so the rollout ([B, N, ...]) and the learner
([B, T+1, N, ...]) share them.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from coma_dist.config import ActorConfig, CriticConfig
from coma_dist.envs.protocol import EnvInfo
from coma_dist.nn.actor import RNNActor
from coma_dist.nn.noise_actor import NoiseRNNActor


def actions_onehot(actions: torch.Tensor, n_actions: int) -> torch.Tensor:
    """actions [...] int64 -> [..., A] float32."""
    return F.one_hot(actions.long(), n_actions).float()


def shift_in_time(x: torch.Tensor) -> torch.Tensor:
    """x [B, T, ...] -> x_{t-1} [B, T, ...] with zeros at t=0 (the previous-action block)."""
    return torch.cat([torch.zeros_like(x[:, :1]), x[:, :-1]], dim=1)


def agent_ids(lead: tuple[int, ...], n_agents: int, device: torch.device) -> torch.Tensor:
    """One-hot agent ids [*lead, N, N]."""
    return torch.eye(n_agents, device=device).expand(*lead, n_agents, n_agents)


def actor_input_dim(env_info: EnvInfo, actor_cfg: ActorConfig) -> int:
    n, a = env_info["n_agents"], env_info["n_actions"]
    return env_info["obs_shape"] + a * actor_cfg.obs_last_action + n * actor_cfg.obs_agent_id + actor_cfg.noise_dim


def build_actor_inputs(
    obs: torch.Tensor,
    last_actions_onehot: torch.Tensor,
    n_agents: int,
    cfg: ActorConfig,
    noise: torch.Tensor | None = None,
) -> torch.Tensor:
    """obs [..., N, O], last_actions_onehot [..., N, A] -> [..., N, in] (o || u_{t-1} || id || z).

    ``noise``: MAVEN's z of each episode, one-hot [..., Z] (no agent dim: every agent of a battle shares
    it), required when ``cfg.noise_dim`` > 0.
    """
    blocks = [obs]
    if cfg.obs_last_action:
        blocks.append(last_actions_onehot)
    if cfg.obs_agent_id:
        blocks.append(agent_ids(tuple(obs.shape[:-2]), n_agents, obs.device))
    if cfg.noise_dim:
        if noise is None or noise.shape[-1] != cfg.noise_dim:
            raise ValueError(
                f"the actor reads a {cfg.noise_dim}-value latent z: pass its one-hot [..., {cfg.noise_dim}]"
            )
        blocks.append(noise.unsqueeze(-2).expand(*obs.shape[:-1], cfg.noise_dim).to(obs.dtype))
    return torch.cat(blocks, dim=-1)


def noise_onehot(z: torch.Tensor, rows: int, noise_dim: int) -> torch.Tensor | None:
    """Episodes' z [B] -> the one-hot of every row [B, rows, Z] (None for the plain agent, noise_dim 0)."""
    if not noise_dim:
        return None
    return F.one_hot(z.long(), noise_dim).float().unsqueeze(1).expand(-1, rows, -1)


def critic_input_dim(env_info: EnvInfo, critic_cfg: CriticConfig, with_actions: bool = True) -> int:
    """COMA critic input size (``with_actions``) or the central-V input size (without u^{-a})."""
    n, a = env_info["n_agents"], env_info["n_actions"]
    return (
        env_info["state_shape"]
        + env_info["obs_shape"] * critic_cfg.obs_individual_obs
        + n * a * with_actions
        + n * a * critic_cfg.obs_last_action
        + n
    )


def others_actions(actions_onehot: torch.Tensor) -> torch.Tensor:
    """[B, T1, N, A] -> u^{-a} [B, T1, N, N*A]: joint one-hot with row a's own block zeroed."""
    b, t1, n, a = actions_onehot.shape
    joint = actions_onehot.reshape(b, t1, 1, n * a).expand(b, t1, n, n * a)
    not_self = (1.0 - torch.eye(n, device=actions_onehot.device)).repeat_interleave(a, dim=1)  # [N, N*A]
    return joint * not_self


def _critic_blocks(state, obs, actions_onehot, cfg: CriticConfig, with_actions: bool) -> torch.Tensor:
    b, t1, n, a = actions_onehot.shape
    blocks = [state.unsqueeze(2).expand(b, t1, n, state.shape[-1])]
    if cfg.obs_individual_obs:
        blocks.append(obs)
    if with_actions:
        blocks.append(others_actions(actions_onehot))
    if cfg.obs_last_action:
        last = shift_in_time(actions_onehot).reshape(b, t1, 1, n * a).expand(b, t1, n, n * a)
        blocks.append(last)
    blocks.append(agent_ids((b, t1), n, state.device))
    return torch.cat(blocks, dim=-1)


def build_coma_critic_inputs(
    state: torch.Tensor, obs: torch.Tensor, actions_onehot: torch.Tensor, cfg: CriticConfig
) -> torch.Tensor:
    """state [B,T1,S], obs [B,T1,N,O], actions_onehot [B,T1,N,A] -> [B,T1,N,in]."""
    return _critic_blocks(state, obs, actions_onehot, cfg, with_actions=True)


def build_central_v_inputs(
    state: torch.Tensor, obs: torch.Tensor, actions_onehot: torch.Tensor, cfg: CriticConfig
) -> torch.Tensor:
    """Same blocks without u^{-a}: s || o^a? || u_{t-1}? || id -> [B,T1,N,in]."""
    return _critic_blocks(state, obs, actions_onehot, cfg, with_actions=False)


def make_actor(env_info: EnvInfo, actor_cfg: ActorConfig) -> RNNActor:
    """The shared actor for an env and an actor config: the one place its sizes are worked out
    (MAVEN's latent-conditioned agent when ``actor_cfg.noise_dim`` > 0)."""
    dims = (actor_input_dim(env_info, actor_cfg), actor_cfg.hidden_dim, env_info["n_actions"])
    if not actor_cfg.noise_dim:
        return RNNActor(*dims)
    id_dim = env_info["n_agents"] * actor_cfg.obs_agent_id
    learned = actor_cfg.noise_policy == "learned"
    return NoiseRNNActor(*dims, actor_cfg.noise_dim, id_dim, env_info["state_shape"], learned)
