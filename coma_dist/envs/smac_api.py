"""The ``smac_api`` env: any env object with SMAC's methods, built from an import path.

``cls: package.module:Class`` and ``kwargs`` build one env per copy (SMAC's
``smac.env:StarCraft2Env`` with ``kwargs: {map_name: 3m}``, SMACv2, SMAClite, or your
own class). The object needs ``reset()``, ``step(actions) -> (reward, terminated, info)``,
``get_obs()``, ``get_state()``, ``get_avail_actions()``, ``get_env_info()`` (SMAC's keys
n_agents, n_actions, obs_shape, state_shape, episode_limit) and optionally ``close()``.

Mapping (docs/envs.md): the reward is the env's team reward as it is (``reward`` does
not apply: SMAC already gives one number); an end with ``info["episode_limit"]`` true is
a truncation, any other end a termination; ``battle_won``, ``dead_allies`` and
``dead_enemies`` come from ``info`` when present (0 / False otherwise). SMAC seeds its
env in the constructor and ``reset()`` takes no seed, so copy i is built with the
constructor keyword ``seed_kwarg`` (default ``seed``; '' passes none) set to
``seed + i`` and reset with ``reset()``: copy i replays a single env built with seed
``seed + i`` given the same actions, as SMAC itself does.
"""

from __future__ import annotations

import numpy as np

from coma_dist.envs.context import EnvError, env_call
from coma_dist.envs.vector import BatchedCopies, outcome
from coma_dist.registry import import_object

METHODS = ("reset", "step", "get_obs", "get_state", "get_avail_actions", "get_env_info")
INFO_KEYS = ("n_agents", "n_actions", "obs_shape", "state_shape", "episode_limit")


class SmacApiCopy:
    """One SMAC-style env as an :class:`~coma_dist.envs.vector.EnvCopy`."""

    def __init__(self, cls_path: str, kwargs: dict, copy_seed: int, seed_kwarg: str) -> None:
        cls = import_object(cls_path)
        args = dict(kwargs)
        if seed_kwarg:
            args[seed_kwarg] = copy_seed
        try:
            self.env = env_call("smac_api", cls, "__init__", cls, **args)
        except EnvError as exc:
            cause = exc.__cause__
            if not (seed_kwarg and isinstance(cause, TypeError) and seed_kwarg in str(cause)):
                raise
            raise EnvError(f"{exc} (set env.args.seed_kwarg='' if the class takes no seed)") from cause
        missing = [m for m in METHODS if not callable(getattr(self.env, m, None))]
        if missing:
            raise ValueError(f"env.args.cls {cls_path}: {type(self.env).__name__} lacks SMAC's methods {missing}")
        info = env_call("smac_api", self.env, "get_env_info", self.env.get_env_info)
        absent = [k for k in INFO_KEYS if k not in info]
        if absent:
            raise ValueError(f"{type(self.env).__name__}.get_env_info() lacks the keys {absent} (has {sorted(info)})")
        self.env_info = {k: int(info[k]) for k in INFO_KEYS}

    def info(self) -> dict:
        return dict(self.env_info)

    def _arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        n, o = self.env_info["n_agents"], self.env_info["obs_shape"]
        obs = np.asarray(self.env.get_obs(), np.float32).reshape(n, o)
        state = np.asarray(self.env.get_state(), np.float32).reshape(-1)
        avail = np.asarray(self.env.get_avail_actions()).reshape(n, -1) > 0
        return obs, state, avail

    def reset(self, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        self.env.reset()  # SMAC seeds in the constructor (see the module docstring)
        return self._arrays()

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        reward, terminated, info = self.env.step([int(a) for a in actions])
        info = info or {}
        truncated = bool(terminated) and bool(info.get("episode_limit", False))
        result = outcome(
            float(reward),
            bool(terminated) and not truncated,
            truncated,
            bool(info.get("battle_won", False)),
            int(info.get("dead_allies", 0)),
            int(info.get("dead_enemies", 0)),
        )
        return (*self._arrays(), result)

    def close(self) -> None:
        close = getattr(self.env, "close", None)
        if callable(close):
            close()


class SmacApiEnv(BatchedCopies):
    """``env.name: smac_api``: B copies of ``Class(**kwargs, seed=seed + i)``.

    Keys under ``env.args``: ``cls`` (required, 'package.module:Class'), ``kwargs``,
    ``seed_kwarg`` (the constructor's seed keyword; '' for none), ``vector``, ``workers``.
    """

    def __init__(
        self,
        n_envs: int,
        seed: int,
        cls: str = "",
        kwargs: dict | None = None,
        seed_kwarg: str = "seed",
        vector: str = "sync",
        workers: int = 0,
    ) -> None:
        if not cls:
            raise ValueError("env.name=smac_api needs env.args.cls, e.g. env.args.cls=smac.env:StarCraft2Env")
        import_object(cls)  # here, not in a worker: a clear error
        kwargs = dict(kwargs or {})

        def make_copy(i: int) -> SmacApiCopy:
            return SmacApiCopy(cls, kwargs, seed + i, seed_kwarg)

        name = cls.rsplit(":", 1)[-1]
        map_name = kwargs.get("map_name")
        super().__init__(
            make_copy, n_envs, seed, f"smac_api_{name}" + (f"_{map_name}" if map_name else ""), vector, workers
        )
