"""Environment registry: short names for built-in envs, import paths for user envs.

Entries are import paths, resolved only when used, so importing this package pulls
in no simulator code.
"""

from __future__ import annotations

from coma_dist.config import EnvConfig
from coma_dist.envs.protocol import EnvInfo, MultiAgentEnv, StepResult
from coma_dist.registry import Registry, import_object

__all__ = ["ENVS", "EnvInfo", "MultiAgentEnv", "StepResult", "make_env"]

ENVS: Registry[str] = Registry("env")
ENVS.add("smac_sim", "coma_dist.envs.smac_sim:make_smac_sim")
ENVS.add("matrix_game", "coma_dist.envs.matrix_game:MatrixGame")

_NEEDS_MAP = {"smac_sim"}


def make_env(env_cfg: EnvConfig, seed: int, n_envs: int | None = None) -> MultiAgentEnv:
    """Build the configured env: ``Class(n_envs=..., seed=..., **args)`` (smac_sim also gets the map)."""
    n = env_cfg.n_envs if n_envs is None else n_envs
    target = env_cfg.name if ":" in env_cfg.name else ENVS.get(env_cfg.name)
    factory = import_object(target)
    kwargs = dict(env_cfg.args)
    if env_cfg.name in _NEEDS_MAP:
        kwargs["map_name"] = env_cfg.map
    try:
        env = factory(n_envs=n, seed=seed, **kwargs)
    except TypeError as exc:
        raise ValueError(f"cannot build env {env_cfg.name!r} with args {kwargs}: {exc}") from exc
    missing = [m for m in ("get_env_info", "reset", "step", "get_obs", "get_state", "get_avail_actions")
               if not callable(getattr(env, m, None))]
    if missing:
        raise ValueError(f"env {env_cfg.name!r} does not implement the MultiAgentEnv protocol: missing {missing}")
    return env
