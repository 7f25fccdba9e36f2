"""The ``pettingzoo`` env: PettingZoo Parallel API envs, e.g. ``id: mpe2.simple_spread_v3``.

``id`` is a module with a ``parallel_env(**kwargs)`` factory (``package.module``) or an
import path to any factory (``package.module:factory``). Mapping (docs/envs.md):

* agents: ``possible_agents`` in the env's order, fixed for the run; an agent that has
  left the episode (no longer in ``env.agents``) gets a zero observation and only
  action 0 available, and its action is not sent;
* reward: the sum (default) or mean over all agents (absent agents count 0);
* end of episode: when every agent is terminated or truncated, or none is left; it is
  a truncation when any agent was truncated at that step, else a termination;
* avail actions: ``obs[agent]["action_mask"]`` (PettingZoo's dict observations) or
  ``info[agent]["action_mask"]`` when given, else all of the agent's actions;
* state: ``env.state()`` when the env implements it, else the agents' observations
  concatenated;
* time limit: ``time_limit``, else the env's ``max_cycles`` / ``max_steps``.
"""

from __future__ import annotations

import importlib

import numpy as np

from coma_dist.envs.context import env_call
from coma_dist.envs.gymnasium_env import LIMIT_ATTRS
from coma_dist.envs.vector import REWARD_MODES, BatchedCopies, check_choice, import_optional, outcome, team_reward
from coma_dist.registry import import_object


def resolve_factory(env_id: str):
    """``package.module`` -> its ``parallel_env``; ``package.module:factory`` -> that factory."""
    import_optional("pettingzoo", "env.name=pettingzoo")
    if ":" in env_id:
        return import_object(env_id)
    try:
        module = importlib.import_module(env_id)
    except ImportError as exc:
        raise ValueError(
            f"env.args.id: cannot import PettingZoo env module {env_id!r} ({exc}); "
            "`pip install coma-dist[envs]` installs mpe2"
        ) from exc
    if not callable(getattr(module, "parallel_env", None)):
        raise ValueError(f"env.args.id: module {env_id!r} has no parallel_env(); give 'package.module:factory'")
    return module.parallel_env


def _limit(env) -> int | None:
    for obj in (env, getattr(env, "unwrapped", env), getattr(env, "aec_env", env)):
        for attr in LIMIT_ATTRS:
            value = getattr(obj, attr, None)
            if isinstance(value, int | np.integer) and value > 0:
                return int(value)
    return None


class PettingZooCopy:
    """One Parallel API env as an :class:`~coma_dist.envs.vector.EnvCopy`."""

    def __init__(self, env_id: str, kwargs: dict, reward: str, time_limit: int) -> None:
        factory = resolve_factory(env_id)
        self.env = env_call("pettingzoo", factory, "", factory, **kwargs)
        self.agents = list(self.env.possible_agents)
        self.n_agents = len(self.agents)
        spaces = [self.env.action_space(a) for a in self.agents]
        if not all(hasattr(s, "n") for s in spaces):
            raise ValueError(f"PettingZoo env {env_id!r}: every agent's action space must be Discrete, got {spaces}")
        self.agent_actions = [int(s.n) for s in spaces]
        self.n_actions = max(self.agent_actions)
        self.obs_sizes = [int(np.prod(self._obs_space(a).shape)) for a in self.agents]
        self.obs_size = max(self.obs_sizes)
        self.reward = reward
        self.time_limit = time_limit or _limit(self.env)
        if not self.time_limit:
            raise ValueError(f"PettingZoo env {env_id!r} has no step limit: set env.args.time_limit")
        self.has_state = self._has_state()
        self.state_size = int(np.prod(self.env.state_space.shape)) if self.has_state else self.n_agents * self.obs_size

    def _obs_space(self, agent: str):
        space = self.env.observation_space(agent)
        return space["observation"] if hasattr(space, "spaces") and "observation" in space.spaces else space

    def _has_state(self) -> bool:
        if not callable(getattr(self.env, "state", None)) or not hasattr(self.env, "state_space"):
            return False
        try:
            self.env.reset(seed=0)
            self.env.state()
        except NotImplementedError:
            return False
        return True

    def info(self) -> dict:
        return {
            "n_agents": self.n_agents,
            "n_actions": self.n_actions,
            "obs_shape": self.obs_size,
            "state_shape": self.state_size,
            "episode_limit": self.time_limit,
        }

    def _arrays(self, raw_obs: dict, infos: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        obs = np.zeros((self.n_agents, self.obs_size), np.float32)
        avail = np.zeros((self.n_agents, self.n_actions), bool)
        for a, agent in enumerate(self.agents):
            if agent not in raw_obs:
                avail[a, 0] = True  # gone: a no-op that is never sent
                continue
            o, mask = raw_obs[agent], (infos.get(agent) or {}).get("action_mask")
            if isinstance(o, dict):
                o, mask = o["observation"], o.get("action_mask", mask)
            obs[a, : self.obs_sizes[a]] = np.asarray(o, dtype=np.float32).reshape(-1)
            if mask is None:
                avail[a, : self.agent_actions[a]] = True
            else:
                m = np.asarray(mask).reshape(-1)
                avail[a, : len(m)] = m > 0
        state = np.asarray(self.env.state(), np.float32).reshape(-1) if self.has_state else obs.reshape(-1)
        return obs, state, avail

    def reset(self, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        raw_obs, infos = self.env.reset(seed=seed)
        return self._arrays(raw_obs, infos or {})

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        live = set(self.env.agents)
        sent = {agent: int(actions[a]) for a, agent in enumerate(self.agents) if agent in live}
        raw_obs, rewards, terms, truncs, infos = self.env.step(sent)
        over = not self.env.agents or all(terms.get(a, False) or truncs.get(a, False) for a in live)
        truncated = over and any(truncs.get(a, False) for a in live)
        won = any(bool((infos.get(a) or {}).get("battle_won", False)) for a in live)
        obs, state, avail = self._arrays(raw_obs, infos or {})
        team = team_reward([rewards.get(a, 0.0) for a in self.agents], self.reward)
        return obs, state, avail, outcome(team, over and not truncated, truncated, won)

    def close(self) -> None:
        self.env.close()


class PettingZooEnv(BatchedCopies):
    """``env.name: pettingzoo``: B copies of a Parallel API env.

    Keys under ``env.args``: ``id`` (required), ``kwargs`` (for the factory), ``reward``
    (sum | mean), ``time_limit`` (0: the env's), ``vector`` (sync | subprocess), ``workers``.
    """

    def __init__(
        self,
        n_envs: int,
        seed: int,
        id: str = "",
        kwargs: dict | None = None,
        reward: str = "sum",
        time_limit: int = 0,
        vector: str = "sync",
        workers: int = 0,
    ) -> None:
        if not id:
            raise ValueError("env.name=pettingzoo needs env.args.id, e.g. env.args.id=mpe2.simple_spread_v3")
        check_choice("reward", reward, REWARD_MODES)
        resolve_factory(id)  # here, not in a worker: a clear error
        kwargs = dict(kwargs or {})

        def make_copy(i: int) -> PettingZooCopy:
            return PettingZooCopy(id, kwargs, reward, time_limit)

        name = id.split(":")[-1] if ":" in id else id.rsplit(".", 1)[-1]
        super().__init__(make_copy, n_envs, seed, f"pettingzoo_{name}", vector, workers)
