"""Evaluation: win rate and return of the shared actor over N battles, greedy or sampled."""

from __future__ import annotations

import math

import numpy as np
import torch

from coma_dist.config import ActorConfig, Config, EnvConfig, EvalConfig
from coma_dist.envs.factory import make_env
from coma_dist.envs.protocol import MultiAgentEnv
from coma_dist.nn.actor import RNNActor, load_flat_parameters
from coma_dist.train.acting import act, draw_noise
from coma_dist.train.episodes import EpisodeStats
from coma_dist.train.rollout import RolloutCollector


def eval_modes(ev: EvalConfig) -> list[str]:
    """The evaluation modes a run plays, greedy first: the one rule (``config.validate`` refuses none)."""
    return [mode for mode, on in (("greedy", ev.greedy), ("sampled", ev.sampled)) if on]


def _modes(cfg: Config) -> int:
    return len(eval_modes(cfg.eval))


def evaluation_steps(cfg: Config, episode_limit: int) -> int:
    """The most env steps one scheduled evaluation can play: episodes per mode x modes x the limit."""
    return _modes(cfg) * cfg.eval.episodes * episode_limit


def summarise_battles(returns: np.ndarray, won: np.ndarray, lengths: np.ndarray) -> dict[str, float]:
    """Win rate, mean return and length, battles and env steps of a set of battles (one evaluation mode)."""
    return {
        "win_rate": float(np.mean(won)),
        "mean_return": float(np.mean(np.asarray(returns, np.float64))),
        "mean_length": float(np.mean(lengths)),
        "episodes": int(len(won)),
        "env_steps": int(np.sum(lengths)),
    }


def play_battles(
    env_cfg: EnvConfig,
    actor_cfg: ActorConfig,
    actor: RNNActor,
    params: np.ndarray,
    episodes: int,
    seed: int,
    greedy: bool,
    device: torch.device,
) -> EpisodeStats:
    """``episodes`` battles seeded from ``seed`` played once with the parameter vector ``params`` (epsilon 0).

    What an evaluation task on a worker and a DE fitness job in process both are: ``actor`` is a scratch
    copy of the right shape that the vector is loaded into; the battles and the sampling are seeded with
    ``seed``, so the same vector, seed and count always give the same battles.
    """
    load_flat_parameters(actor, torch.from_numpy(np.array(params)))
    env = make_env(env_cfg, seed=seed, n_envs=episodes)
    collector = RolloutCollector(env, actor, actor_cfg, env.get_env_info(), device, torch.Generator().manual_seed(seed))
    _, stats = collector.collect(epsilon=0.0, record=False, greedy=greedy)
    return stats


def evaluation_cost_note(cfg: Config, episode_limit: int) -> str | None:
    """A warning when scheduled evaluations may play more env steps than the training between them.

    An evaluation plays ``eval.episodes`` per mode (greedy, sampled) of up to ``episode_limit``
    steps each: with the defaults on a 500-step env (rware) that is up to 32,000 steps every
    10,000 training steps, so most of a run's time would go to evaluating.
    """
    ev = cfg.eval
    worst = evaluation_steps(cfg, episode_limit)
    if ev.interval <= 0 or worst <= ev.interval:
        return None
    return (
        f"evaluations may play up to {worst:,} env steps ({_modes(cfg)} mode(s) x {ev.episodes} episodes x an "
        f"episode limit of {episode_limit}) every {ev.interval:,} training steps; raise eval.interval or "
        "lower eval.episodes if training time matters"
    )


def evaluate(collector: RolloutCollector, episodes: int, greedy: bool) -> dict[str, float]:
    """Play at least ``episodes`` battles (whole batches) with epsilon 0 and average the first ``episodes``."""
    rounds = math.ceil(episodes / collector.n_envs)
    returns, lengths, wins = [], [], []
    for _ in range(rounds):
        _, stats = collector.collect(epsilon=0.0, record=False, greedy=greedy)
        returns.append(stats.returns)
        lengths.append(stats.lengths)
        wins.append(stats.won)
    ret, length, won = (np.concatenate(x)[:episodes] for x in (returns, lengths, wins))
    return summarise_battles(ret, won, length)


class ActorPolicy:
    """The trained actor as a simulator policy (``policy(sim) -> actions``), for replays.

    Keeps the GRU state and the last actions between calls; both reset when a
    battle starts (``step_count == 0``).
    """

    def __init__(self, actor: RNNActor, actor_cfg: ActorConfig, env: MultiAgentEnv, greedy: bool, seed: int) -> None:
        info = env.get_env_info()
        self.actor, self.cfg = actor, actor_cfg
        self.n, self.a, self.b = info["n_agents"], info["n_actions"], info["n_envs"]
        self.greedy = greedy
        self.generator = torch.Generator().manual_seed(seed)
        self.hidden = actor.init_hidden(self.b * self.n)
        self.last = torch.zeros(self.b, self.n, self.a)
        self.noise = torch.zeros(self.b, actor_cfg.noise_dim)  # MAVEN's z of each battle, one-hot (else empty)

    @torch.no_grad()
    def __call__(self, env: MultiAgentEnv) -> np.ndarray:
        state = getattr(env, "state", None)
        if state is not None and hasattr(state, "step_count"):
            fresh = torch.from_numpy(state.step_count == 0)
            self.hidden = self.hidden.reshape(self.b, self.n, -1).masked_fill(fresh[:, None, None], 0.0)
            self.hidden = self.hidden.reshape(self.b * self.n, -1)
            self.last = self.last.masked_fill(fresh[:, None, None], 0.0)
            if self.cfg.noise_dim and bool(fresh.any()):
                z = draw_noise(self.actor, env.get_state()[fresh.numpy()], self.generator)
                self.noise[fresh] = torch.eye(self.cfg.noise_dim)[torch.from_numpy(z)]
        actions, _, self.hidden = act(
            self.actor,
            self.cfg,
            torch.from_numpy(env.get_obs()),
            torch.from_numpy(env.get_avail_actions()),
            self.last,
            self.hidden,
            0.0,
            self.generator,
            self.greedy,
            self.noise if self.cfg.noise_dim else None,
        )
        self.last = torch.eye(self.a)[actions]
        return actions.numpy()
