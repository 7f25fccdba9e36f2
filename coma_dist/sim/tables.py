"""Static per-unit tables for one scenario, gathered once from the unit stats.

The engine and the feature builders never look up a unit type in the hot loop:
every stat they need is an array indexed by unit slot (allies first, then
enemies), and pairwise quantities (damage per hit including attribute bonuses,
whether i can target j) are precomputed [U, U] matrices.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class UnitTables:
    n_agents: int
    n_enemies: int
    unit_names: tuple[str, ...]  # [U] unit type name per slot
    team: np.ndarray  # [U] int8, 0 ally, 1 enemy
    type_id: np.ndarray  # [U] int64, index into the map's unit-type one-hot (same for both teams)
    unit_type_bits: int  # length of the type one-hot in obs/state (0: no type features)
    ally_shields: bool  # ally race has shields (adds a shield feature to ally/own rows)
    enemy_shields: bool  # enemy race has shields (adds a shield feature to enemy rows)
    health_max: np.ndarray  # [U] float32
    shield_max: np.ndarray  # [U] float32
    energy_max: np.ndarray  # [U] float32 (0 for units without energy)
    armor: np.ndarray  # [U] float32
    damage: np.ndarray  # [U, U] float32, damage per hit of i against j incl. bonuses; 0 if i cannot hit j
    hits: np.ndarray  # [U] int32, hits per attack (zealot 2)
    attack_range: np.ndarray  # [U] float32, weapon range, edge to edge
    cooldown: np.ndarray  # [U] float32, seconds between attacks
    speed: np.ndarray  # [U] float32, distance per second
    radius: np.ndarray  # [U] float32
    flying: np.ndarray  # [U] bool
    healer: np.ndarray  # [U] bool
    max_cd_norm: np.ndarray  # [U] float32, SMAC's cooldown normaliser (loops) for the state feature
    sight_range: float  # observation radius (SMAC: 9 for every agent)
    shoot_range: float  # attack/heal availability radius (SMAC: 6 for every agent)
    map_size: tuple[float, float]  # (width, height), 32 x 32 for SMAC maps
    pathable: np.ndarray  # [H, W] bool grid, pathable[y, x]
