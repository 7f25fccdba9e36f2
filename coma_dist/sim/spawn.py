"""Reset's placement: SMAClite's spawn grid, per-episode jitter and SMAC's ally slot order."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from coma_dist.sim import rng
from coma_dist.sim.consts import ONE, ZERO, jit

if TYPE_CHECKING:
    from coma_dist.sim.consts import Consts
    from coma_dist.sim.maps import Scenario

SPAWN_GAP = 0.05  # SMAClite spawn grid gap between neighbours


def spawn_layout(scenario: Scenario) -> np.ndarray:
    """[U, 2] SMAClite-like spawns: units sharing a point form a square grid packed by radii.

    Enemy groups are mirrored (offsets negated) so the layout is centre-symmetric.
    """
    names = scenario.ally_units + scenario.enemy_units
    points = scenario.ally_spawn + scenario.enemy_spawn
    sign = [1.0] * scenario.n_agents + [-1.0] * scenario.n_enemies
    out = np.zeros((len(names), 2), dtype=np.float64)
    groups: dict[tuple, list[int]] = {}
    for u, p in enumerate(points):
        groups.setdefault((p, sign[u]), []).append(u)
    for (p, s), slots in groups.items():
        side = math.ceil(math.sqrt(len(slots)))
        rows = math.ceil(len(slots) / side)
        gap = 2 * max(scenario.units[names[u]].radius for u in slots) + SPAWN_GAP
        for k, u in enumerate(slots):
            c, r = k % side, k // side
            off = np.array([(c - (side - 1) / 2) * gap, ((rows - 1) / 2 - r) * gap])
            out[u] = np.array(p) + s * off
    return out.astype(np.float32)


@jit
def _after(g0, x0, y0, g1, x1, y1):
    """(g0, x0, y0) sorts after (g1, x1, y1): the order over (group, x, y)."""
    if g0 != g1:
        return g0 > g1
    if x0 != x1:
        return x0 > x1
    return y0 > y1


@jit
def _spawn(k, layout, seed, episode, jitter, group, out):
    u, x_max, y_max, flying, grid, width, n = k.u, k.x_max, k.y_max, k.flying, k.pathable, k.width, k.n
    for r in range(out.shape[0]):
        for i in range(u):
            px, py = layout[i, 0], layout[i, 1]
            if jitter > ZERO:
                ux = rng.uniform(seed[r], episode[r], i, rng.SPAWN_X)
                uy = rng.uniform(seed[r], episode[r], i, rng.SPAWN_Y)
                mx = px + (np.float32(2) * ux - ONE) * jitter
                my = py + (np.float32(2) * uy - ONE) * jitter
                mx = min(max(mx, ZERO), x_max)
                my = min(max(my, ZERO), y_max)
                if flying[i] or grid[np.int64(my) * width + np.int64(mx)]:  # kept on walkable cells
                    px, py = mx, my
            out[r, i, 0], out[r, i, 1] = px, py
        if group.size:  # SMAC's slot order: by type group, then x, then y (a stable insertion sort)
            for i in range(1, n):
                gi, xi, yi = group[i], out[r, i, 0], out[r, i, 1]
                j = i - 1
                while j >= 0 and _after(group[j], out[r, j, 0], out[r, j, 1], gi, xi, yi):
                    out[r, j + 1, 0], out[r, j + 1, 1] = out[r, j, 0], out[r, j, 1]
                    j -= 1
                out[r, j + 1, 0], out[r, j + 1, 1] = xi, yi


def spawn_positions(
    k: Consts, layout: np.ndarray, seed: np.ndarray, episode: np.ndarray, jitter: float, group: np.ndarray
) -> np.ndarray:
    """[K, U, 2] start positions of K battles: the layout + jitter; ``group``: SMAC order keys, or [] for none."""
    out = np.empty((seed.size, k.u, 2), np.float32)
    _spawn(k.move, layout, seed, episode, np.float32(jitter), group, out)
    return out
