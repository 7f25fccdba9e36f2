"""Slow, obvious numpy statements of some simulator rules, to test the compiled kernels against.

Each returns what the kernel must produce bit for bit (the same float32 operations), written as
whole-array code that reads like the rule rather than like a per-battle loop.
"""

from __future__ import annotations

import numpy as np

from coma_dist.sim import rng


def uniform(seed: np.ndarray, episode: np.ndarray, slot: np.ndarray, purpose: int) -> np.ndarray:
    """rng.uniform over broadcast counters: a splitmix64 round per counter, the top 24 bits as a float32."""

    def mix(z: np.ndarray) -> np.ndarray:
        z = z + rng.GOLDEN
        z = (z ^ (z >> np.uint64(30))) * rng.M1
        z = (z ^ (z >> np.uint64(27))) * rng.M2
        return z ^ (z >> np.uint64(31))

    with np.errstate(over="ignore"):
        h = mix(np.asarray(seed).astype(np.uint64))
        for c in (episode, slot, purpose):
            h = mix(h ^ np.asarray(c).astype(np.uint64))
    return ((h >> np.uint64(40)).astype(np.float32) * np.float32(1.0 / (1 << 24))).astype(np.float32)


def settle(k, ox: np.ndarray, oy: np.ndarray, nx: np.ndarray, ny: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Clamp to the map; a ground unit entering a blocked cell slides along x (old y), else along y, else stays."""
    nx, ny = np.clip(nx, 0.0, k.x_max).astype(np.float32), np.clip(ny, 0.0, k.y_max).astype(np.float32)
    if not k.any_blocked:
        return nx, ny
    grid = k.pathable.reshape(-1, k.width)
    cx, cy, ocx, ocy = (a.astype(np.int32) for a in (nx, ny, ox, oy))
    bad = ~grid[cy, cx] & k.ground
    free_x, free_y = grid[ocy, cx], grid[cy, ocx]
    return np.where(bad & ~free_x, ox, nx), np.where(bad & (free_x | ~free_y), oy, ny)


def separate(k, x: np.ndarray, y: np.ndarray, live: np.ndarray, anchored: np.ndarray) -> tuple[np.ndarray, ...]:
    """[B, U] positions after one separation pass: overlapping same-plane pairs pushed apart.

    A pair's overlap is shared by its weights (static units and units anchored at their weapon reach
    take none, their partner all of it); coincident units part along x. A unit's pushes are summed in
    float64, first those as the first unit of its pairs, then as the second, each in pair order.
    """
    i, j = k.pair_i, k.pair_j
    dx, dy = x[:, i] - x[:, j], y[:, i] - y[:, j]  # [B, P]
    d2 = dx * dx + dy * dy
    hit = d2 < k.pair_rs * k.pair_rs
    ai, aj = anchored[:, i], anchored[:, j]
    ok = live[:, i] & live[:, j]
    wi = (k.pair_wi * ~aj + k.pair_full_i * aj) * (ok & ~ai) * hit
    wj = (k.pair_wj * ~ai + k.pair_full_j * ai) * (ok & ~aj) * hit
    dist = np.sqrt(d2)
    over = k.pair_rs - dist
    tie = dist < np.float32(1e-6)
    inv = over / np.maximum(dist, np.float32(1e-6)) * ~tie
    ux, uy = dx * inv + over * tie, dy * inv
    push_x, push_y = np.zeros(x.shape), np.zeros(y.shape)
    for b in range(x.shape[0]):
        for p in range(i.size):
            push_x[b, i[p]] += np.float64(ux[b, p] * wi[b, p])
            push_y[b, i[p]] += np.float64(uy[b, p] * wi[b, p])
        for p in range(i.size):
            push_x[b, j[p]] += np.float64(-ux[b, p] * wj[b, p])
            push_y[b, j[p]] += np.float64(-uy[b, p] * wj[b, p])
    return settle(k, x, y, x + push_x.astype(np.float32), y + push_y.astype(np.float32))


def spawn_positions(
    k, layout: np.ndarray, seed: np.ndarray, episode: np.ndarray, jitter: float, order_keys: np.ndarray
) -> np.ndarray:
    """[K, U, 2]: the layout moved by a uniform +-jitter per (seed, episode, slot) where it lands on a walkable
    cell (flyers anywhere), then same-type ally slots sorted by (x, y) when ``order_keys`` is given."""
    pos = np.broadcast_to(layout, (seed.size, k.u, 2)).copy()
    if jitter > 0:
        slot = np.arange(k.u)[None]
        jx = (2 * uniform(seed[:, None], episode[:, None], slot, rng.SPAWN_X) - 1) * np.float32(jitter)
        jy = (2 * uniform(seed[:, None], episode[:, None], slot, rng.SPAWN_Y) - 1) * np.float32(jitter)
        moved = pos + np.stack([jx, jy], -1).astype(np.float32)
        moved[..., 0] = np.clip(moved[..., 0], 0, k.x_max)
        moved[..., 1] = np.clip(moved[..., 1], 0, k.y_max)
        cell = k.pathable.reshape(-1, k.width)[moved[..., 1].astype(int), moved[..., 0].astype(int)] | k.flying
        pos = np.where(cell[..., None], moved, pos)
    if order_keys.size:
        n = k.n
        order = np.lexsort((pos[:, :n, 1], pos[:, :n, 0], np.broadcast_to(order_keys, (seed.size, n))), axis=-1)
        pos[:, :n] = np.take_along_axis(pos[:, :n], order[..., None], axis=1)
    return pos
