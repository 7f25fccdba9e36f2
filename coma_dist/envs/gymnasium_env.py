"""The ``gymnasium`` env: multi-agent gymnasium envs in the lbforaging / rware convention.

Such an env has a ``Tuple`` observation space and a ``Tuple`` of ``Discrete`` action
spaces, one entry per agent; ``step`` takes a tuple of actions and returns a list or
tuple of per-agent rewards (a scalar is taken as the team's), and ``terminated`` /
``truncated`` as bools or per-agent lists (the episode ends when all agents are).

Mapping (docs/envs.md):

* reward: the sum (``reward: sum``, default) or mean (``reward: mean``) of the agents';
* avail actions (``action_mask: auto``, default): ``info["action_mask"]`` when the env puts one
  there, else the env's ``get_avail_actions()`` / ``action_masks()`` when it has one, else
  lbforaging's own per-player valid actions (it turns an invalid action into NONE: LOAD
  only next to food, no move into a wall or an occupied cell), else, for rware, the actions
  its step does not turn into NOOP (``RwareMask``), else all available;
  ``action_mask: off`` makes every action available (EPyMARL's wrapper); agents with fewer
  actions than the largest get the missing ones masked;
* state: the env's ``get_state()`` / ``state()`` when it has one, else the
  concatenation of the agents' observations;
* time limit: ``time_limit`` when given (the adapter truncates there), else the env's
  (its TimeLimit wrapper, or ``max_episode_steps`` / ``max_steps`` on the env). lbforaging
  and rware report the end at their own step limit as *terminated*; an end exactly at
  that limit is reported as truncated (``limit_is_truncation``, default true);
* won: ``info["battle_won"]`` (or ``info["won"]``) when the env reports one.
"""

from __future__ import annotations

import difflib

import numpy as np

from coma_dist.envs.context import env_call
from coma_dist.envs.vector import (
    EXTRA,
    REWARD_MODES,
    BatchedCopies,
    check_choice,
    import_optional,
    outcome,
    team_reward,
)

PACKAGES = ("lbforaging", "rware")  # importing them registers their ids with gymnasium
ACTION_MASKS = ("auto", "off")  # env.args.action_mask
LIMIT_ATTRS = ("_max_episode_steps", "max_episode_steps", "max_steps", "max_cycles")


def resolve_id(gym, env_id: str) -> None:
    """Make sure ``env_id`` is registered: import the known packages, else list close ids."""
    if ":" in env_id or env_id in gym.envs.registry:
        return
    for package in PACKAGES:
        try:
            __import__(package)
        except ImportError:
            continue
        if env_id in gym.envs.registry:
            return
    near = difflib.get_close_matches(env_id, list(gym.envs.registry), n=5, cutoff=0.6)
    hint = f"; close matches: {', '.join(near)}" if near else ""
    raise ValueError(
        f"env.args.id: gymnasium has no env {env_id!r}{hint} (an id from another package may need "
        f"'package:Id', or `{EXTRA}` for lbforaging / rware)"
    )


def env_time_limit(env) -> int | None:
    """The env's own step limit: its spec (TimeLimit wrapper) or a limit attribute of the raw env."""
    spec = getattr(env, "spec", None)
    if spec is not None and spec.max_episode_steps:
        return int(spec.max_episode_steps)
    for attr in LIMIT_ATTRS:
        value = getattr(env.unwrapped, attr, None)
        if isinstance(value, int | np.integer) and value > 0:
            return int(value)
    return None


def first_method(obj, names: tuple[str, ...]):
    """The first of ``names`` that ``obj`` has as a method (an attribute that is not callable does not count)."""
    for name in names:
        fn = getattr(obj, name, None)
        if callable(fn):
            return fn
    return None


def _per_agent(flag) -> bool:
    """A bool or a per-agent list of bools: the episode is over when every agent is."""
    return bool(np.all(flag)) if isinstance(flag, list | tuple | np.ndarray) else bool(flag)


def mask_reader(raw, n_agents: int, n_actions: int):
    """A function returning the agents' masks from what the raw env exposes, or None (all available)."""
    fn = first_method(raw, ("get_avail_actions", "action_masks"))
    if fn is not None:
        return fn
    module = type(raw).__module__
    if module.startswith("lbforaging.") and hasattr(raw, "_valid_actions"):
        return LbforagingMask(raw, n_agents, n_actions)  # its public get_valid_actions() is the joint product
    if module.startswith("rware.") and n_actions == len(RwareMask.ACTIONS) and hasattr(raw, "highways"):
        return RwareMask(raw, n_agents)
    return None


class LbforagingMask:
    """[n, A] bool from lbforaging's ``_valid_actions`` (player -> valid ``Action`` list, rebuilt every step).

    Each distinct combination of the players' lists becomes a (read-only) mask once, so a step costs
    one dict look-up (0.90-0.93x the raw env, against 0.82-0.86x building each). The cache is shared by the copies of a
    process and emptied when it reaches ``MAX_CACHED`` masks.
    """

    MAX_CACHED = 1 << 14
    masks: dict[tuple, np.ndarray] = {}

    def __init__(self, raw, n_agents: int, n_actions: int) -> None:
        self.raw, self.shape = raw, (n_agents, n_actions)

    def __call__(self) -> np.ndarray:
        valid = self.raw._valid_actions
        key = (self.shape, *(tuple(valid[player]) for player in self.raw.players))
        mask = self.masks.get(key)
        if mask is None:
            if len(self.masks) >= self.MAX_CACHED:
                self.masks.clear()
            mask = np.zeros(self.shape, bool)
            for a, actions in enumerate(key[1:]):
                mask[a, [int(getattr(x, "value", x)) for x in actions]] = True
            mask.flags.writeable = False
            self.masks[key] = mask
        return mask


class RwareMask:
    """[n, 5] bool: rware's actions minus those its ``step`` turns into NOOP whatever the others do.

    FORWARD off the grid's edge, or into a standing shelf while carrying one (rware cancels that
    move before resolving collisions), or into another agent that cannot move on: rware moves an
    agent into an occupied cell only along a chain of FORWARDs that ends in a free cell or closes a
    rotation (four or more agents, on a grid); a head-on pair, a chain into a rotation it is not part of, or one
    ending at an agent that cannot move never commits. TOGGLE_LOAD with nothing to pick up, or to
    put a shelf down on a highway. rware has no mask of its own; NOOP, LEFT and RIGHT are always
    available, and a FORWARD that the others' moves may or may not block stays available.
    """

    ACTIONS = ("NOOP", "FORWARD", "LEFT", "RIGHT", "TOGGLE_LOAD")
    AHEAD = {"UP": (0, -1), "DOWN": (0, 1), "LEFT": (-1, 0), "RIGHT": (1, 0)}  # (dx, dy) per Direction name

    def __init__(self, raw, n_agents: int) -> None:
        self.raw, self.n_agents = raw, n_agents

    def __call__(self) -> np.ndarray:
        raw = self.raw
        agents_layer, shelves_layer = raw.grid[0], raw.grid[1]  # rware's _LAYER_AGENTS, _LAYER_SHELFS
        rows, cols = raw.grid_size
        mask = np.ones((self.n_agents, len(self.ACTIONS)), bool)
        ahead = [-1] * self.n_agents  # the agent standing in each agent's way, -1: none
        for a, agent in enumerate(raw.agents):
            dx, dy = self.AHEAD[agent.dir.name]
            tx, ty = min(max(agent.x + dx, 0), cols - 1), min(max(agent.y + dy, 0), rows - 1)
            carrying = agent.carrying_shelf is not None
            other = int(agents_layer[ty, tx]) - 1
            if (tx, ty) == (agent.x, agent.y):
                mask[a, 1] = False
            else:
                ahead[a] = other
                if carrying and shelves_layer[ty, tx]:
                    mask[a, 1] = other >= 0 and raw.agents[other].carrying_shelf is not None
            if carrying:  # put down anywhere but on a highway
                mask[a, 4] = not raw.highways[agent.y, agent.x]
            else:  # pick up the shelf beneath, if there is one
                mask[a, 4] = bool(shelves_layer[agent.y, agent.x])
        blocked = [a for a in range(self.n_agents) if ahead[a] >= 0 and mask[a, 1]]
        if blocked:  # another agent in the way (rare): whether it can move on decides
            own = mask[:, 1].copy()  # FORWARD possible as far as walls and shelves go
            for a in blocked:
                mask[a, 1] = self._chain_moves(a, own, ahead)
        return mask

    @staticmethod
    def _chain_moves(a: int, own: np.ndarray, ahead: list[int]) -> bool:
        """Whether agent a's FORWARD can commit in some joint step: follow the agents in its way."""
        chain = [a]
        while own[chain[-1]]:
            nxt = ahead[chain[-1]]
            if nxt < 0:
                return True  # a free cell at the end
            if nxt == a:
                return len(chain) >= 3  # a rotation commits; a head-on pair is "physically impossible"
            if nxt in chain:
                return False  # runs into a rotation a is not on: rware commits only the rotation
            chain.append(nxt)
        return False


class GymnasiumCopy:
    """One gymnasium env as an :class:`~coma_dist.envs.vector.EnvCopy`."""

    def __init__(
        self,
        env_id: str,
        kwargs: dict,
        reward: str,
        time_limit: int,
        limit_is_truncation: bool,
        action_mask: str = "auto",
    ) -> None:
        gym = import_optional("gymnasium", "env.name=gymnasium")
        resolve_id(gym, env_id)
        self.env = env_call("gymnasium", gym.make, "", gym.make, env_id, disable_env_checker=True, **kwargs)
        obs_space, act_space = self.env.observation_space, self.env.action_space
        if not isinstance(obs_space, gym.spaces.Tuple) or not isinstance(act_space, gym.spaces.Tuple):
            raise ValueError(
                f"gymnasium env {env_id!r} must have Tuple observation and action spaces (one entry "
                f"per agent), got {type(obs_space).__name__} and {type(act_space).__name__}"
            )
        if not all(isinstance(s, gym.spaces.Discrete) for s in act_space):
            raise ValueError(f"gymnasium env {env_id!r}: every agent's action space must be Discrete, got {act_space}")
        self.n_agents = len(act_space)
        self.agent_actions = [int(s.n) for s in act_space]
        self.n_actions = max(self.agent_actions)
        self.obs_sizes = [int(np.prod(s.shape)) for s in obs_space]
        self.obs_size = max(self.obs_sizes)
        self.reward, self.limit_is_truncation = reward, limit_is_truncation
        self.own_limit = env_time_limit(self.env)
        self.time_limit = time_limit or self.own_limit
        if not self.time_limit:
            raise ValueError(f"gymnasium env {env_id!r} has no step limit: set env.args.time_limit")
        self.base_avail = np.zeros((self.n_agents, self.n_actions), bool)
        for a, n in enumerate(self.agent_actions):
            self.base_avail[a, :n] = True
        self.full_action_sets = bool(self.base_avail.all())
        raw = self.env.unwrapped
        self.use_masks = action_mask == "auto"
        self.avail_fn = mask_reader(raw, self.n_agents, self.n_actions) if self.use_masks else None
        self.state_fn = first_method(raw, ("get_state", "state"))
        if self.state_fn is not None:  # an env's state exists only after a reset (SMAClite's, for one)
            env_call("gymnasium", raw, "reset", self.env.reset, seed=0)
        self.state_size = self._state(np.zeros((self.n_agents, self.obs_size), np.float32)).size
        self.t = 0

    def info(self) -> dict:
        return {
            "n_agents": self.n_agents,
            "n_actions": self.n_actions,
            "obs_shape": self.obs_size,
            "state_shape": self.state_size,
            "episode_limit": self.time_limit,
        }

    def _obs(self, raw_obs) -> np.ndarray:
        if len(set(self.obs_sizes)) == 1:
            return np.asarray(raw_obs, dtype=np.float32).reshape(self.n_agents, self.obs_size)
        out = np.zeros((self.n_agents, self.obs_size), np.float32)  # unequal sizes: zero-padded to the largest
        for a, o in enumerate(raw_obs):
            out[a, : self.obs_sizes[a]] = np.asarray(o, dtype=np.float32).reshape(-1)
        return out

    def _state(self, obs: np.ndarray) -> np.ndarray:
        if self.state_fn is None:
            return obs.reshape(-1)
        return np.asarray(self.state_fn(), dtype=np.float32).reshape(-1)

    def _avail(self, info: dict) -> np.ndarray:
        if not self.use_masks:
            return self.base_avail
        mask = info.get("action_mask") if isinstance(info, dict) else None
        if mask is None and self.avail_fn is not None:
            mask = self.avail_fn()
        if mask is None:
            return self.base_avail
        if isinstance(mask, np.ndarray) and mask.dtype == bool and mask.shape == self.base_avail.shape:
            return mask if self.full_action_sets else mask & self.base_avail
        out = np.zeros_like(self.base_avail)
        for a, m in enumerate(mask):
            m = np.asarray(m).reshape(-1)
            out[a, : len(m)] = m > 0
        return out

    def reset(self, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        raw_obs, info = self.env.reset(seed=seed)
        self.t = 0
        obs = self._obs(raw_obs)
        return obs, self._state(obs), self._avail(info)

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        raw_obs, rewards, terminated, truncated, info = self.env.step(tuple(actions.tolist()))
        self.t += 1
        terminated, truncated = _per_agent(terminated), _per_agent(truncated)
        if terminated and self.limit_is_truncation and self.own_limit and self.t == self.own_limit:
            terminated, truncated = False, True
        won = bool(info.get("battle_won", info.get("won", False))) if isinstance(info, dict) else False
        obs = self._obs(raw_obs)
        return (
            obs,
            self._state(obs),
            self._avail(info),
            outcome(team_reward(rewards, self.reward), terminated, truncated, won),
        )

    def close(self) -> None:
        self.env.close()


class GymnasiumEnv(BatchedCopies):
    """``env.name: gymnasium``: B copies of ``gymnasium.make(id, **kwargs)``.

    Keys under ``env.args``: ``id`` (required), ``kwargs`` (for ``gymnasium.make``),
    ``reward`` (sum | mean), ``time_limit`` (0: the env's), ``limit_is_truncation``,
    ``action_mask`` (auto | off), ``vector`` (sync | subprocess) and ``workers`` (subprocess
    workers; 0: the cores).
    """

    def __init__(
        self,
        n_envs: int,
        seed: int,
        id: str = "",
        kwargs: dict | None = None,
        reward: str = "sum",
        time_limit: int = 0,
        limit_is_truncation: bool = True,
        action_mask: str = "auto",
        vector: str = "sync",
        workers: int = 0,
    ) -> None:
        if not id:
            raise ValueError("env.name=gymnasium needs env.args.id, e.g. env.args.id=Foraging-10x10-3p-3f-v3")
        check_choice("reward", reward, REWARD_MODES)
        check_choice("action_mask", action_mask, ACTION_MASKS)
        resolve_id(import_optional("gymnasium", "env.name=gymnasium"), id)  # here, not in a worker: a clear error
        kwargs = dict(kwargs or {})

        def make_copy(i: int) -> GymnasiumCopy:
            return GymnasiumCopy(id, kwargs, reward, time_limit, limit_is_truncation, action_mask)

        super().__init__(
            make_copy, n_envs, seed, f"gymnasium_{id.replace(':', '_').replace('/', '_')}", vector, workers
        )
