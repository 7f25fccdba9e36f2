"""Ally orders from actions, then movement, map bounds, pathing and separation.

Every unit ends the order phase with a goal point, a stop distance (0 for a point,
the edge-to-edge weapon reach for a chased target) and a moving flag; this module
turns those into positions. Movement uses the pre-move positions of everyone
(simultaneous), a ground unit that would enter an unpathable cell slides along the
free axis or stays, and overlapping units of the same plane are pushed apart once
per step (ground among ground, flyers among flyers). Static units and units standing
at their weapon reach to attack hold their ground: the others take the whole overlap.

Inside the step a unit walks in a straight line at its full speed until it stops
(``t_stop`` seconds in), so its position at any game loop is an interpolation between
the start and end of the step (``consts.positions_at_loops``); the enemy AI and combat
read those positions to act at loop resolution without moving everyone eight times.

Coordinates are kept as separate contiguous x / y arrays [B, U] in the scratch
(numpy is many times slower on the strided [..., 2] views). With loop resolution ``kernels.py``
runs these phases as compiled per-battle loops by default; the functions here are their reference.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from coma_dist.sim.consts import Consts, Scratch
    from coma_dist.sim.state import SimState

MOVE_AMOUNT = 2.0  # SMAC: a move order targets a point 2 away
# offsets of each action index 0..5 (no-op, stop, north, south, east, west)
DIR_X = np.array([0, 0, 0, 0, 1, -1], dtype=np.float32) * MOVE_AMOUNT
DIR_Y = np.array([0, 0, 1, -1, 0, 0], dtype=np.float32) * MOVE_AMOUNT
EPS = np.float32(1e-6)


def ally_orders(k: Consts, st: SimState, actions: np.ndarray, sc: Scratch) -> None:
    """Decode validated actions into ally targets and goals (writes the ally part of the scratch)."""
    n = k.n
    attack = actions >= 6
    tgt = ((actions - 5 + k.attack_offset) * attack - 1).astype(np.int32)  # -1 unless attacking
    safe = np.maximum(tgt, 0)
    flat = k.b_off + safe
    move = np.minimum(actions, 5)
    walk = ~attack  # products instead of np.where (much faster here, and exact for finite values)
    sc.gx[:, :n] = sc.x.reshape(-1)[flat] * attack + (sc.x[:, :n] + DIR_X[move]) * walk
    sc.gy[:, :n] = sc.y.reshape(-1)[flat] * attack + (sc.y[:, :n] + DIR_Y[move]) * walk
    sc.stop[:, :n] = (k.reach_base[:n] + k.radius[safe]) * attack
    sc.moving[:, :n] = actions >= 2
    st.unit_target[:, :n] = tgt


def _settle(k: Consts, ox: np.ndarray, oy: np.ndarray, nx: np.ndarray, ny: np.ndarray) -> None:
    """Clamp to the map and keep ground units off unpathable cells (slide along x, then y, else stay)."""
    np.minimum(np.maximum(nx, 0.0, out=nx), k.x_max, out=nx)  # np.clip's wrapper costs more than the work
    np.minimum(np.maximum(ny, 0.0, out=ny), k.y_max, out=ny)
    if not k.any_blocked:
        return
    cx, cy = nx.astype(np.int32), ny.astype(np.int32)
    grid = k.pathable_flat
    bad = ~grid[cy * k.width + cx] & k.ground
    if bad.any():
        ocx, ocy = ox.astype(np.int32), oy.astype(np.int32)
        free_x = grid[ocy * k.width + cx]  # keep the old y
        free_y = grid[cy * k.width + ocx]  # keep the old x
        keep_y = bad & ~free_x  # x-slide blocked: revert x
        keep_x = bad & (free_x | ~free_y)  # use old y when sliding along x, or when stuck
        np.copyto(ny, oy, where=keep_x)
        np.copyto(nx, ox, where=keep_y)


def move_units(k: Consts, st: SimState, sc: Scratch) -> None:
    """Step every moving unit toward its goal by at most speed*dt, stopping at its stop distance."""
    dx = sc.gx - sc.x
    dy = sc.gy - sc.y
    dist = np.sqrt(dx * dx + dy * dy)
    gap = dist - sc.stop
    go = sc.moving & sc.live
    travel = np.minimum(np.maximum(gap, 0.0), k.step_len) * go
    # a unit that reaches (or holds) its weapon reach stands its ground: separation does not push it
    np.logical_and(go & (sc.stop > 0), gap <= k.step_len, out=sc.anchored)
    scale = travel / np.maximum(dist, EPS)
    nx = sc.x + dx * scale
    ny = sc.y + dy * scale
    _settle(k, sc.x, sc.y, nx, ny)
    sc.x0, sc.y0 = sc.x, sc.y  # the phases replace sc.x / sc.y, never write into them
    sc.t_stop = travel * k.inv_speed_s
    sc.x, sc.y = nx, ny


def separate(k: Consts, st: SimState, sc: Scratch) -> None:
    """Push overlapping same-plane units apart (one pass over the pairs i < j that overlap).

    Dense work is only the culling test on the [P, B] same-plane pairs; the few
    overlapping pairs are then resolved sparsely and scattered back with bincount.
    """
    if k.any_sep:
        xt, yt = np.ascontiguousarray(sc.x.T), np.ascontiguousarray(sc.y.T)
        dx = xt[k.pair_i]  # [P, B], in place to keep the peak memory low
        dx -= xt[k.pair_j]
        dy = yt[k.pair_i]
        dy -= yt[k.pair_j]
        d2 = dx * dx
        d2 += np.square(dy)
        near = (d2 < k.pair_rs2).ravel().nonzero()[0]
        if near.size:
            _push(k, sc, near, dx, dy, d2)
    st.unit_pos[..., 0] = sc.x
    st.unit_pos[..., 1] = sc.y


def _push(k: Consts, sc: Scratch, near: np.ndarray, dx: np.ndarray, dy: np.ndarray, d2: np.ndarray) -> None:
    p, b = np.divmod(near, dx.shape[1])
    fi, fj = b * k.u + k.pair_i[p], b * k.u + k.pair_j[p]
    live = sc.live.reshape(-1)
    anch = sc.anchored.reshape(-1)
    ai, aj = anch[fi], anch[fj]
    # share of the overlap each side takes: anchored/static units none, their partner all of it
    ok = live[fi] & live[fj]
    wi = (k.pair_wi[p] * ~aj + k.pair_full_i[p] * aj) * (ok & ~ai)
    wj = (k.pair_wj[p] * ~ai + k.pair_full_j[p] * ai) * (ok & ~aj)
    dist = np.sqrt(d2.reshape(-1)[near])
    over = k.pair_rs[p] - dist
    tie = dist < EPS  # coincident units: a fixed direction along x
    inv = over / np.maximum(dist, EPS) * ~tie
    ux = dx.reshape(-1)[near] * inv + over * tie
    uy = dy.reshape(-1)[near] * inv
    size = sc.x.size
    index = np.concatenate([fi, fj, fi + size, fj + size])
    weight = np.concatenate([ux * wi, -ux * wj, uy * wi, -uy * wj])
    push = np.bincount(index, weight, minlength=2 * size).astype(np.float32)
    nx = sc.x + push[:size].reshape(sc.x.shape)
    ny = sc.y + push[size:].reshape(sc.y.shape)
    _settle(k, sc.x, sc.y, nx, ny)
    sc.x, sc.y = nx, ny
