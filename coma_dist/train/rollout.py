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

import numpy as np
import torch

from coma_dist.algo.episode import EpisodeBatch
from coma_dist.config import ActorConfig
from coma_dist.envs.protocol import EnvInfo, MultiAgentEnv
from coma_dist.nn.actor import RNNActor
from coma_dist.train.acting import act, draw_noise
from coma_dist.train.episodes import ROW_FIELDS, STEP_FIELDS, EpisodeStats, episode_buffers, episodes_to_batch


class RolloutCollector:
    """Plays B battles at a time with a shared actor; optionally records the batch."""

    def __init__(
        self,
        env: MultiAgentEnv,
        actor: RNNActor,
        actor_cfg: ActorConfig,
        env_info: EnvInfo,
        device: torch.device,
        generator: torch.Generator,
    ) -> None:
        self.env, self.actor, self.actor_cfg = env, actor, actor_cfg
        self.info = env_info
        self.device = device
        self.generator = generator
        self.n_envs = env_info["n_envs"]

    @torch.no_grad()
    def collect(
        self, epsilon: float, record: bool = True, greedy: bool = False
    ) -> tuple[EpisodeBatch | None, EpisodeStats]:
        env, info, dev = self.env, self.info, self.device
        b, n, a, limit = self.n_envs, info["n_agents"], info["n_actions"], info["episode_limit"]
        env.reset()
        rows = limit + 1
        bufs = episode_buffers(info, b) if record else {}
        returns = np.zeros(b, np.float64)
        lengths = np.zeros(b, np.int64)
        won = np.zeros(b, bool)
        live = np.ones(b, bool)
        hidden = self.actor.init_hidden(b * n).to(dev)
        last_onehot = torch.zeros(b, n, a, device=dev)
        eye = torch.eye(a, device=dev)
        z, noise = self._draw_noise(env.get_state())
        for t in range(rows):
            obs, avail = env.get_obs(), env.get_avail_actions()
            actions_t, chosen_p, hidden = act(
                self.actor,
                self.actor_cfg,
                torch.from_numpy(obs).to(dev),
                torch.from_numpy(avail).to(dev),
                last_onehot,
                hidden,
                epsilon,
                self.generator,
                greedy,
                noise,
            )
            actions = actions_t.cpu().numpy()
            if record:
                bufs["obs"][:, t], bufs["avail"][:, t], bufs["actions"][:, t] = obs, avail, actions
                bufs["state"][:, t] = env.get_state()
                bufs["probs"][:, t] = chosen_p.cpu().numpy()
                bufs["epsilon"][:, t] = epsilon
            if not live.any() or t == limit:
                break
            result = env.step(actions)
            step_live = live.copy()
            returns += np.where(step_live, result.reward, 0.0)
            lengths += step_live
            won |= step_live & result.battle_won
            if record:
                bufs["reward"][:, t] = np.where(step_live, result.reward, 0.0)
                bufs["terminated"][:, t] = step_live & result.terminated
                bufs["truncated"][:, t] = step_live & result.truncated
            live &= ~(result.terminated | result.truncated)
            last_onehot = eye[actions_t]
        stats = EpisodeStats(returns=returns, lengths=lengths, won=won)
        if not record:
            return None, stats
        episodes = []
        for i, length in enumerate(lengths.tolist()):
            episode = {k: bufs[k][i, : length + 1] for k in ROW_FIELDS + ("epsilon",)}
            episode.update({k: bufs[k][i, :length] for k in STEP_FIELDS})
            episode["length"] = length
            episode["noise"] = int(z[i])
            episodes.append(episode)
        return episodes_to_batch(episodes), stats

    def _draw_noise(self, state: np.ndarray) -> tuple[np.ndarray, torch.Tensor | None]:
        """MAVEN's z of each battle from its initial state, and its one-hot for the actor (none: zeros, None)."""
        z_dim = self.actor_cfg.noise_dim
        if not z_dim:
            return np.zeros(self.n_envs, np.int64), None
        z = draw_noise(self.actor, state, self.generator)
        return z, torch.eye(z_dim, device=self.device)[torch.from_numpy(z).to(self.device)]
