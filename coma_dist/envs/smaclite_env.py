"""``env.name: smaclite``: SMAClite (github.com/uoe-agents/smaclite), a Python re-implementation of SMAC.

SMAClite looks like SMAC but is a gymnasium env: ``reset(seed=) -> (obs, info)``, a 5-tuple ``step``,
no ``get_env_info``, no episode limit, ``get_state()`` only after ``reset()``, and a constructor whose
``**kwargs`` swallows any other keyword (``map_name`` included) without a word. This adapter speaks that
interface directly:

* the map is ``env.map``: one of SMAClite's maps (its ``MapPreset`` names: 2s3z, MMM, ...), one shipped
  here (``3m``: SMAClite has none, ``coma_dist/envs/data/smaclite/``), or a path to a SMAClite map JSON;
* the episode limit is SMAC's for that map name (``SMAC_LIMITS``), or ``env.args.time_limit``; a battle
  that reaches it is truncated (SMAClite itself never ends one);
* ``use_cpp_rvo2``: ``auto`` (default) uses the C++ RVO2 module when it is installed, else the numpy port;
* the options are these keys only (an unknown one is an error listing them, never swallowed); obs and
  state are read after ``reset``, the avail masks from ``get_avail_actions``, ``battle_won`` from the
  step's info, the dead counts from SMAClite's unit tables; its reward is SMAC's scaled team reward.
"""

from __future__ import annotations

import contextlib
import importlib
import importlib.util
import io
from pathlib import Path

import numpy as np

from coma_dist.envs.context import EnvError, env_call
from coma_dist.envs.vector import BatchedCopies, outcome

ENV_CLASS = "smaclite.env:SMACliteEnv"
SHIPPED_MAPS = Path(__file__).parent / "data" / "smaclite"
# SMAC's episode limits (smac/env/starcraft2/maps/smac_maps.py) for SMAClite's maps and ours
SMAC_LIMITS = {
    "3m": 60,
    "8m": 120,
    "2s3z": 120,
    "3s5z": 150,
    "MMM": 150,
    "MMM2": 180,
    "10m_vs_11m": 150,
    "27m_vs_30m": 180,
    "3s5z_vs_3s6z": 170,
    "2c_vs_64zg": 400,
    "bane_vs_bane": 200,
    "corridor": 400,
    "2s_vs_1sc": 300,
    "3s_vs_5z": 250,
}
RVO2_CHOICES = ("auto", True, False)
INSTALL = (
    "pip install 'smaclite @ git+https://github.com/uoe-agents/smaclite' (needs the system library "
    "libspatialindex; scripts/check_smaclite.sh does both)"
)


def _smaclite(module: str = "smaclite.env.maps.map"):
    """A module of the smaclite package, or an ImportError saying how to install it."""
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise ImportError(
            f"env.name=smaclite needs SMAClite, which is not installed ({exc}); it is not on PyPI: {INSTALL}"
        ) from None


def map_names() -> list[str]:
    """SMAClite's own maps, then the ones shipped here."""
    presets = [p.value.name for p in _smaclite().MapPreset]
    return presets + sorted(p.stem for p in SHIPPED_MAPS.glob("*.json") if p.stem not in presets)


def resolve_map(map_name: str) -> tuple[dict, str]:
    """(constructor keywords for the map, its name): a SMAClite preset, a shipped map or a map JSON path."""
    maps = _smaclite()
    presets = {p.value.name: p.value for p in maps.MapPreset}
    if map_name in presets:
        return {"map_info": presets[map_name]}, map_name
    shipped = SHIPPED_MAPS / f"{map_name}.json"
    path = shipped if shipped.is_file() else Path(map_name)
    if path.suffix == ".json" and path.is_file():
        return {"map_file": str(path)}, path.stem
    if path.suffix == ".json":
        raise EnvError(f"env smaclite: env.map {map_name!r}: no such map file")
    raise EnvError(
        f"env smaclite: env.map {map_name!r} is not a SMAClite map; expected one of "
        f"{', '.join(map_names())} or a path to a SMAClite map .json"
    )


def use_cpp(option) -> bool:
    if option not in RVO2_CHOICES:
        raise EnvError(f"env smaclite: env.args.use_cpp_rvo2 must be auto, true or false, got {option!r}")
    return importlib.util.find_spec("rvo2") is not None if option == "auto" else bool(option)


class SMACliteCopy:
    """One SMAClite env as an :class:`~coma_dist.envs.vector.EnvCopy`."""

    def __init__(self, map_kwargs: dict, copy_seed: int, cpp_rvo2: bool, time_limit: int) -> None:
        module, _, name = ENV_CLASS.partition(":")
        cls = getattr(_smaclite(module), name)
        with contextlib.redirect_stdout(io.StringIO()):  # it prints its RVO2 choice per env: not on our stdout
            self.env = env_call("smaclite", cls, "__init__", cls, **map_kwargs, seed=copy_seed, use_cpp_rvo2=cpp_rvo2)
        e = self.env
        self.n_agents, self.n_enemies, self.n_actions = int(e.n_agents), int(e.n_enemies), int(e.n_actions)
        self.sizes = {"obs_shape": int(e.obs_size), "state_shape": int(e.state_size)}
        self.time_limit = time_limit

    def info(self) -> dict:
        return {"n_agents": self.n_agents, "n_actions": self.n_actions, **self.sizes, "episode_limit": self.time_limit}

    def _arrays(self, obs) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        state = env_call("smaclite", self.env, "get_state", self.env.get_state)
        avail = env_call("smaclite", self.env, "get_avail_actions", self.env.get_avail_actions)
        return (
            np.asarray(obs, np.float32).reshape(self.n_agents, self.sizes["obs_shape"]),
            np.asarray(state, np.float32).reshape(-1),
            np.asarray(avail).reshape(self.n_agents, -1) > 0,
        )

    def reset(self, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        obs, _ = env_call("smaclite", self.env, "reset", self.env.reset, seed=seed)
        return self._arrays(obs)

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        obs, reward, terminated, truncated, info = env_call(
            "smaclite", self.env, "step", self.env.step, [int(a) for a in actions]
        )
        info = info if isinstance(info, dict) else {}
        result = outcome(
            float(reward),
            bool(terminated) and not truncated,
            bool(truncated),
            bool(info.get("battle_won", False)),
            self.n_agents - len(self.env.agents),
            self.n_enemies - len(self.env.enemies),
        )
        return (*self._arrays(obs), result)

    def close(self) -> None:
        self.env.close()


class SMACliteEnv(BatchedCopies):
    """``env.name: smaclite``: B copies of SMAClite on ``env.map``, copy i seeded ``seed + i``.

    Keys under ``env.args``: ``time_limit`` (0: SMAC's for the map), ``use_cpp_rvo2`` (auto | true | false),
    ``vector`` (sync | subprocess), ``workers``.
    """

    def __init__(
        self,
        n_envs: int,
        seed: int,
        map_name: str = "3m",
        time_limit: int = 0,
        use_cpp_rvo2="auto",
        vector: str = "sync",
        workers: int = 0,
    ) -> None:
        if isinstance(time_limit, bool) or not isinstance(time_limit, int) or time_limit < 0:
            raise EnvError(
                f"env smaclite: env.args.time_limit must be an integer >= 0 (0: SMAC's limit for the "
                f"map), got {time_limit!r}"
            )
        map_kwargs, name = resolve_map(map_name)
        limit = time_limit or SMAC_LIMITS.get(name, 0)
        if limit <= 0:
            raise EnvError(f"env smaclite: map {name!r} has no SMAC episode limit; set env.args.time_limit")
        cpp = use_cpp(use_cpp_rvo2)

        def make_copy(i: int) -> SMACliteCopy:
            return SMACliteCopy(map_kwargs, seed + i, cpp, limit)

        super().__init__(make_copy, n_envs, seed, f"smaclite_{name}", vector, workers)
