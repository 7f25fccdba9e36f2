"""``load_config``: the configuration layers resolved, checked, and the configured env known to exist.

One layer above ``config`` (a leaf: schema, YAML layers, value checks) and the env
factory: whether ``env.name`` / ``env.map`` / ``env.args`` name a real env needs the
env and map registries, which the config module must not import.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from coma_dist.config import CONFIG_DIR, Config, ConfigError, resolve_config, validate
from coma_dist.envs.factory import MAP_ENVS, check_env

__all__ = ["check_config", "load_config"]


def _env_exists(cfg: Config) -> Config:
    problems = check_env(cfg.env)
    if problems:
        raise ConfigError("invalid config:\n  " + "\n  ".join(problems))
    return _own_map(cfg)


def _own_map(cfg: Config) -> Config:
    """``env.map`` as the env's own: the map of the envs that take one, smac_api's ``kwargs.map_name``, else ''.

    So a saved config.yaml, the summary and the run name never show the simulator's default map for an env
    that has none (or its map under another key).
    """
    if cfg.env.name in MAP_ENVS:
        return cfg
    kwargs = cfg.env.args.get("kwargs") if isinstance(cfg.env.args.get("kwargs"), dict) else {}
    own = str(kwargs.get("map_name", "")) if cfg.env.name == "smac_api" else ""
    return dataclasses.replace(cfg, env=dataclasses.replace(cfg.env, map=own))


def check_config(cfg: Config) -> Config:
    """``config.validate`` plus the env's existence (a config that came over the wire); raises ConfigError."""
    return _env_exists(validate(cfg))


def load_config(
    path: str | Path | None = None, overrides: list[str] | None = None, config_dir: Path = CONFIG_DIR
) -> Config:
    """Resolve defaults <- algorithm <- env family <- map <- file <- overrides into a checked Config."""
    return _env_exists(resolve_config(path, overrides, config_dir))
