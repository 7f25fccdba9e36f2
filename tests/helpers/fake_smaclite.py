"""A stand-in for SMAClite (github.com/uoe-agents/smaclite) with its documented interface, for the suite.

CI cannot fetch SMAClite, so the adapter tests run against this fake unless ``COMA_REAL_SMACLITE=1``
(``scripts/check_smaclite.sh`` runs them against the real package). What it copies of SMAClite's
interface, and nothing of its code: ``SMACliteEnv(map_info=None, map_file=None, seed=None,
use_cpp_rvo2=False, render_mode='human', **kwargs)`` that swallows unknown keywords; a map from a JSON
file (``num_allied_units``, ``num_enemy_units``, ``groups``, ...) or a ``MapPreset`` member's
``value``; ``n_agents``, ``n_enemies``, ``n_actions`` (6 + enemies), ``obs_size``, ``state_size``;
``reset(seed=None, options=None) -> (obs tuple, info)``; ``step(actions) -> (obs, reward, done,
truncated=False, info)`` asserting a list of ints with only available actions; ``get_state()`` failing
before the first reset; ``get_avail_actions()`` (a dead agent has only the no-op); ``agents`` /
``enemies`` dicts of the living units; no episode limit of its own; a line on stdout per env built.

Its battle: every enemy has 3 hit points and each attack action on it takes one; each step every living
enemy hits a random living ally (5 hit points) with probability 0.3 (the env's seeded generator).
"""

from __future__ import annotations

import json
import sys
import types
from dataclasses import dataclass
from enum import Enum

import numpy as np

ENEMY_HP, ALLY_HP, HIT_P = 3, 5, 0.3


@dataclass
class MapInfo:
    name: str
    num_allied_units: int
    num_enemy_units: int

    @classmethod
    def from_file(cls, filename: str) -> MapInfo:
        with open(filename) as f:
            data = json.load(f)
        data["groups"]  # noqa: B018 - SMAClite reads its groups first: a file without them fails with KeyError
        return cls(data["name"], int(data["num_allied_units"]), int(data["num_enemy_units"]))


class MapPreset(Enum):
    MAP_2S3Z = MapInfo("2s3z", 5, 5)
    MAP_2S_VS_1SC = MapInfo("2s_vs_1sc", 2, 1)


class SMACliteEnv:
    def __init__(
        self,
        map_info: MapInfo | None = None,
        map_file: str | None = None,
        seed=None,
        use_cpp_rvo2: bool = False,
        render_mode: str = "human",
        **kwargs,
    ) -> None:
        if map_info is None and map_file is None:
            raise ValueError("Either map_info or map_file must be provided.")
        if use_cpp_rvo2:
            import rvo2  # noqa: F401 - as SMAClite does: the C++ module must be installed
        print(f"Using the {'C++' if use_cpp_rvo2 else 'numpy'} RVO2 port")  # as SMAClite does, on stdout
        self.map_info = map_info if map_file is None else MapInfo.from_file(map_file)
        self.n_agents, self.n_enemies = self.map_info.num_allied_units, self.map_info.num_enemy_units
        self.n_actions = 6 + self.n_enemies
        self.obs_size = self.n_enemies + 1
        self.state_size = self.n_agents + self.n_enemies
        self.rng = np.random.default_rng(seed)
        self.agents: dict | list = []  # SMAClite's are lists until the first reset
        self.enemies: dict | list = []

    def reset(self, seed=None, options=None):
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        self.agents = {i: ALLY_HP for i in range(self.n_agents)}
        self.enemies = {j: ENEMY_HP for j in range(self.n_enemies)}
        return self.get_obs(), {"battle_won": False}

    def get_obs(self) -> tuple:
        enemy_hp = [self.enemies.get(j, 0) / ENEMY_HP for j in range(self.n_enemies)]
        return tuple(np.array([*enemy_hp, self.agents.get(i, 0) / ALLY_HP], np.float32) for i in range(self.n_agents))

    def get_state(self) -> np.ndarray:
        allies = [v / ALLY_HP for v in self.agents.values()]  # fails before reset: agents is still a list
        return np.array(
            [
                *allies,
                *(0.0 for _ in range(self.n_agents - len(allies))),
                *(self.enemies.get(j, 0) / ENEMY_HP for j in range(self.n_enemies)),
            ]
        )

    def get_avail_actions(self) -> list:
        dead = np.zeros(self.n_actions)
        dead[0] = 1
        alive = np.array([0, 1, 1, 1, 1, 1, *(float(j in self.enemies) for j in range(self.n_enemies))])
        return [alive if i in self.agents else dead for i in range(self.n_agents)]

    def step(self, actions):
        assert len(actions) == self.n_agents
        assert all(type(a) == int for a in actions)  # noqa: E721 - SMAClite's own check
        avail = self.get_avail_actions()
        reward = 0.0
        for i, a in enumerate(actions):
            if not avail[i][a]:
                raise ValueError(f"Invalid action for agent {i}: {a}")
            j = a - 6
            if a >= 6 and j in self.enemies:
                self.enemies[j] -= 1
                reward += 1.0
                if self.enemies[j] == 0:
                    del self.enemies[j]
                    reward += 10.0
        for _ in list(self.enemies):
            if self.agents and self.rng.random() < HIT_P:
                i = int(self.rng.choice(sorted(self.agents)))
                self.agents[i] -= 1
                if self.agents[i] == 0:
                    del self.agents[i]
        won = not self.enemies
        reward += 200.0 if won else 0.0
        return self.get_obs(), reward / 20.0, won or not self.agents, False, {"battle_won": won}

    def close(self) -> None:
        pass


def install(monkeypatch) -> None:
    """Make ``import smaclite.env`` / ``smaclite.env.maps.map`` find this module's classes."""
    env = types.ModuleType("smaclite.env")
    env.SMACliteEnv = SMACliteEnv
    maps = types.ModuleType("smaclite.env.maps.map")
    maps.MapPreset, maps.MapInfo = MapPreset, MapInfo
    for name, module in {
        "smaclite": types.ModuleType("smaclite"),
        "smaclite.env": env,
        "smaclite.env.maps": types.ModuleType("smaclite.env.maps"),
        "smaclite.env.maps.map": maps,
    }.items():
        monkeypatch.setitem(sys.modules, name, module)
