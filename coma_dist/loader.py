"""``load_config``: the configuration layers resolved, checked, and the configured env known to exist.

One layer above ``config`` (a leaf: schema, YAML layers, value checks) and the env
factory: whether ``env.name`` / ``env.map`` / ``env.args`` name a real env needs the
env and map registries, which the config module must not import.
"""

from __future__ import annotations

from pathlib import Path

from coma_dist.config import CONFIG_DIR, Config, ConfigError, resolve_config, validate
from coma_dist.envs.factory import check_env

__all__ = ["check_config", "load_config"]


def _env_exists(cfg: Config) -> Config:
    problems = check_env(cfg.env)
    if problems:
        raise ConfigError("invalid config:\n  " + "\n  ".join(problems))
    return cfg


def check_config(cfg: Config) -> Config:
    """``config.validate`` plus the env's existence (a config that came over the wire); raises ConfigError."""
    return _env_exists(validate(cfg))


def load_config(path: str | Path | None = None, overrides: list[str] | None = None,
                config_dir: Path = CONFIG_DIR) -> Config:
    """Resolve defaults <- algorithm <- env family <- map <- file <- overrides into a checked Config."""
    return _env_exists(resolve_config(path, overrides, config_dir))
