"""Env registry and factory: short names for built-in envs and adapters, import paths for user envs.

Entries are import paths, resolved only when used, so importing this module pulls
in no simulator code and no third-party package (the adapters' packages are the
optional ``envs`` extra). ``make_env`` wraps every env but our verified built-ins in
the output checks of ``checks.py`` (``env.check``); ``check_env`` is the loader's
check that the configured env exists (``coma_dist/loader.py``).
"""

from __future__ import annotations

import inspect

from coma_dist.config import EnvConfig
from coma_dist.envs.context import EnvError, env_call
from coma_dist.envs.protocol import MultiAgentEnv
from coma_dist.registry import Registry, import_object

__all__ = ["ENVS", "MAP_ENVS", "VERIFIED", "check_env", "make_env"]

ENVS: Registry[str] = Registry("env")
ENVS.add("smac_sim", "coma_dist.envs.smac_sim:make_smac_sim")
ENVS.add("matrix_game", "coma_dist.envs.matrix_game:MatrixGame")
ENVS.add("gymnasium", "coma_dist.envs.gymnasium_env:GymnasiumEnv")
ENVS.add("pettingzoo", "coma_dist.envs.pettingzoo_env:PettingZooEnv")
ENVS.add("smac_api", "coma_dist.envs.smac_api:SmacApiEnv")
ENVS.add("smaclite", "coma_dist.envs.smaclite_env:SMACliteEnv")

MAP_ENVS = {"smac_sim", "smaclite"}  # the envs that take env.map (the others ignore it)
VERIFIED = {"smac_sim", "matrix_game"}  # tested against the protocol: checked only with env.check=always


def check_env(env: EnvConfig) -> list[str]:
    """The env must exist before any work starts: a known map, an importable class, valid options."""
    if ":" in env.name:
        try:
            import_object(env.name)
        except ValueError as exc:
            return [f"env.name: {exc}"]
        return []
    if env.name == "smac_sim":
        from coma_dist.sim.maps import get_scenario
        from coma_dist.sim.options import make_options

        try:
            get_scenario(env.map)
            make_options(**env.args)
        except (KeyError, ValueError) as exc:
            return [f"env: {exc}"]
        return []
    if env.name not in ENVS:
        return [
            f"env.name {env.name!r} is not one of {', '.join(ENVS.names())} and not an import path "
            "'package.module:Class'"
        ]
    problems = unknown_args(env.name, import_object(ENVS.get(env.name)), env.args)
    if not problems and env.name == "smaclite":
        from coma_dist.envs.smaclite_env import resolve_map

        try:
            resolve_map(env.map)
        except (ImportError, ValueError) as exc:
            problems.append(str(exc))
    return problems


def unknown_args(name: str, factory, args: dict) -> list[str]:
    """env.args keys the adapter's constructor does not take, as one line listing the ones it does."""
    params = inspect.signature(factory).parameters
    if any(p.kind is p.VAR_KEYWORD for p in params.values()):
        return []
    valid = [p for p in params if p not in ("n_envs", "seed", "map_name")]
    bad = [key for key in args if key not in valid]
    if not bad:
        return []
    return [
        f"env.args: {', '.join(map(repr, bad))} {'is' if len(bad) == 1 else 'are'} not an option of env "
        f"{name!r}; its options: {', '.join(valid) or '(none)'}"
    ]


def make_env(env_cfg: EnvConfig, seed: int, n_envs: int | None = None) -> MultiAgentEnv:
    """Build the configured env: ``Class(n_envs=..., seed=..., **args)`` (smac_sim also gets the map)."""
    from coma_dist.envs.checks import CheckedEnv

    n = env_cfg.n_envs if n_envs is None else n_envs
    target = env_cfg.name if ":" in env_cfg.name else ENVS.get(env_cfg.name)
    factory = import_object(target)
    kwargs = dict(env_cfg.args)
    if env_cfg.name in MAP_ENVS:
        kwargs["map_name"] = env_cfg.map
    if problems := unknown_args(env_cfg.name, factory, env_cfg.args):
        raise EnvError(problems[0])
    if ":" in env_cfg.name:  # a user class: any failure of its constructor, with its context
        env = env_call(env_cfg.name, factory, "__init__", factory, n_envs=n, seed=seed, **kwargs)
    else:
        env = factory(n_envs=n, seed=seed, **kwargs)
    missing = [
        m
        for m in ("get_env_info", "reset", "step", "get_obs", "get_state", "get_avail_actions")
        if not callable(getattr(env, m, None))
    ]
    if missing:
        raise ValueError(f"env {env_cfg.name!r} does not implement the MultiAgentEnv protocol: missing {missing}")
    if not hasattr(env, "n_envs"):
        raise ValueError(f"env {env_cfg.name!r} ({type(env).__name__}) has no n_envs attribute (the protocol's)")
    if env_cfg.check == "always" or (env_cfg.check == "first" and env_cfg.name not in VERIFIED):
        env = CheckedEnv(env, "always" if env_cfg.check == "always" else "first", name=env_cfg.name)
    if env_cfg.latency_ms or env_cfg.latency_jitter_ms:
        from coma_dist.envs.latency import LatencyEnv

        env = LatencyEnv(env, env_cfg.latency_ms, env_cfg.latency_jitter_ms, seed=seed)
    return env
