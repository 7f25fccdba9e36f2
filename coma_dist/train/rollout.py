"""Batched rollouts: B battles stepped together with one actor forward per step.

Each step: obs/avail for B x N agents -> one batched actor forward -> the
epsilon-floored masked policy -> sampled (or greedy) actions -> one batched env
step. The collector keeps stepping until every battle of the batch has ended,
then returns one :class:`EpisodeBatch` (B episodes, padded to the longest) and
per-episode statistics. At the row after an episode's last step it stores the
final observation and a bootstrap action drawn from the same policy but never
executed (see ``coma_dist/algo/episode.py``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from coma_dist.algo.action_selection import greedy_actions, masked_policy, sample_actions
from coma_dist.algo.episode import EpisodeBatch
from coma_dist.config import ActorConfig
from coma_dist.envs.protocol import EnvInfo, MultiAgentEnv
from coma_dist.nn.actor import RNNActor
from coma_dist.nn.inputs import build_actor_inputs


@dataclass
class EpisodeStats:
    returns: np.ndarray  # [B] float, undiscounted episode return
    lengths: np.ndarray  # [B] int, steps per episode
    won: np.ndarray  # [B] bool

    @property
    def env_steps(self) -> int:
        return int(self.lengths.sum())


class RolloutCollector:
    """Plays B battles at a time with a shared actor; optionally records the batch."""

    def __init__(self, env: MultiAgentEnv, actor: RNNActor, actor_cfg: ActorConfig, env_info: EnvInfo,
                 device: torch.device, generator: torch.Generator) -> None:
        self.env, self.actor, self.actor_cfg = env, actor, actor_cfg
        self.info = env_info
        self.device = device
        self.generator = generator
        self.n_envs = env_info["n_envs"]

    @torch.no_grad()
    def collect(self, epsilon: float, record: bool = True, greedy: bool = False
                ) -> tuple[EpisodeBatch | None, EpisodeStats]:
        env, info, dev = self.env, self.info, self.device
        b, n, a, limit = self.n_envs, info["n_agents"], info["n_actions"], info["episode_limit"]
        env.reset()
        rows = limit + 1
        if record:
            obs_buf = np.zeros((b, rows, n, info["obs_shape"]), np.float32)
            state_buf = np.zeros((b, rows, info["state_shape"]), np.float32)
            avail_buf = np.zeros((b, rows, n, a), bool)
            act_buf = np.zeros((b, rows, n), np.int64)
            prob_buf = np.ones((b, rows, n), np.float32)
            rew_buf = np.zeros((b, limit), np.float32)
            term_buf = np.zeros((b, limit), bool)
            trunc_buf = np.zeros((b, limit), bool)
            fill_buf = np.zeros((b, limit), bool)
        returns = np.zeros(b, np.float64)
        lengths = np.zeros(b, np.int64)
        won = np.zeros(b, bool)
        live = np.ones(b, bool)
        hidden = self.actor.init_hidden(b * n).to(dev)
        last_onehot = torch.zeros(b, n, a, device=dev)
        eye = torch.eye(a, device=dev)
        for t in range(rows):
            obs, avail = env.get_obs(), env.get_avail_actions()
            obs_t = torch.from_numpy(obs).to(dev)
            avail_t = torch.from_numpy(avail).to(dev)
            inputs = build_actor_inputs(obs_t, last_onehot, n, self.actor_cfg)
            logits, hidden = self.actor(inputs.reshape(b * n, -1), hidden)
            probs = masked_policy(logits.reshape(b, n, a), avail_t, epsilon)
            actions_t = greedy_actions(probs, avail_t) if greedy else sample_actions(probs, self.generator)
            actions = actions_t.cpu().numpy()
            if record:
                obs_buf[:, t], avail_buf[:, t], act_buf[:, t] = obs, avail, actions
                state_buf[:, t] = env.get_state()
                prob_buf[:, t] = probs.gather(-1, actions_t.unsqueeze(-1)).squeeze(-1).cpu().numpy()
            if not live.any() or t == limit:
                break
            result = env.step(actions)
            step_live = live.copy()
            returns += np.where(step_live, result.reward, 0.0)
            lengths += step_live
            won |= step_live & result.battle_won
            if record:
                rew_buf[:, t] = np.where(step_live, result.reward, 0.0)
                term_buf[:, t] = step_live & result.terminated
                trunc_buf[:, t] = step_live & result.truncated
                fill_buf[:, t] = step_live
            live &= ~(result.terminated | result.truncated)
            last_onehot = eye[actions_t]
        stats = EpisodeStats(returns=returns, lengths=lengths, won=won)
        if not record:
            return None, stats
        batch = self._to_batch(lengths, obs_buf, state_buf, avail_buf, act_buf, prob_buf,
                               rew_buf, term_buf, trunc_buf, fill_buf)
        return batch, stats

    def _to_batch(self, lengths: np.ndarray, obs, state, avail, actions, probs, reward, term, trunc, filled
                  ) -> EpisodeBatch:
        """Trim to the longest episode and reset every row after each episode's bootstrap row.

        Padding rows get zeros, probability 1 and a no-op-only availability mask, so a
        learner can run the policy over them without an all-unavailable row.
        """
        t_max = int(lengths.max())
        kept = np.arange(t_max + 1)[None, :] <= lengths[:, None]  # [B, T+1]; row L is the final row
        noop_only = np.zeros(avail.shape[-1], bool)
        noop_only[0] = True

        def pad_rows(x: np.ndarray, fill) -> torch.Tensor:
            x = x[:, : t_max + 1]
            mask = kept.reshape(kept.shape + (1,) * (x.ndim - 2))
            return torch.from_numpy(np.ascontiguousarray(np.where(mask, x, fill)))

        def step_rows(x: np.ndarray) -> torch.Tensor:
            return torch.from_numpy(np.ascontiguousarray(x[:, :t_max]))

        return EpisodeBatch(
            obs=pad_rows(obs, np.float32(0)), state=pad_rows(state, np.float32(0)),
            avail_actions=pad_rows(avail, noop_only), actions=pad_rows(actions, np.int64(0)),
            behaviour_probs=pad_rows(probs, np.float32(1)), reward=step_rows(reward),
            terminated=step_rows(term), truncated=step_rows(trunc), filled=step_rows(filled),
        )
