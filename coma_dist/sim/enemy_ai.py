"""The built-in enemy: SMAClite's attack-move approximation of the SC2 AI (smac-reference §7).

Per agent step, on the pre-move positions, for every enemy at once:

1. keep the current target while it lives and is in weapon range (edge to edge) or is
   attacking this enemy; otherwise drop it;
2. without a target, acquire the best valid ally: alive, hittable (damage > 0) and within
   scan range (centre distance < scan + r_target) or attacking this enemy; healers first,
   then the closest;
3. on maps whose allies include a healer, an enemy whose target is not a healer re-picks
   every step (so a medivac in scan range is preferred);
4. goal: the target (stop at weapon reach), else the attack-move point, else hold;
5. an enemy healer heals the lowest-HP damaged friendly unit in scan range, otherwise it
   follows the attack-move at its team's slowest speed.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from coma_dist.sim.engine import Consts, Scratch
    from coma_dist.sim.state import SimState

FAR = np.float32(1e3)  # distance stand-in for "attacking me but outside scan range"
INF = np.float32(np.inf)
BIG = np.float32(1e8)  # key offset for non-candidates


def argmin_first(key: np.ndarray, bits: int) -> np.ndarray:
    """argmin over axis 1 of a non-negative float32 [m, K, B] key, ties to the lowest index.

    numpy's argmin over a middle axis is slow; the int32 view of a non-negative float
    sorts like the float, so the index is packed into the low mantissa bits and a plain
    (fast) min-reduction finds it. Keys closer than 2**-(23 - bits) relative count as ties.
    """
    mask = np.int32((1 << bits) - 1)
    packed = (key.view(np.int32) & ~mask) | np.arange(key.shape[1], dtype=np.int32)[None, :, None]
    return packed.min(1) & mask


def enemy_ai(k: Consts, st: SimState, sc: Scratch) -> None:
    """Choose enemy targets and goals (writes unit_target and the enemy part of the scratch)."""
    n = k.n
    xt, yt = np.ascontiguousarray(sc.x.T), np.ascontiguousarray(sc.y.T)  # [U, B]
    dist = np.square(xt[n:, None, :] - xt[None, :n, :])
    dist += np.square(yt[n:, None, :] - yt[None, :n, :])
    np.sqrt(dist, out=dist)  # [m, n, B] enemy -> ally centre distance
    tgt_t = np.ascontiguousarray(st.unit_target.T)  # [U, B]
    ally_alive = np.ascontiguousarray(sc.live.T[:n])[None]  # [1, n, B]
    attacking_me = tgt_t[None, :n] == k.enemy_slots[:, None, None]  # ally a targets enemy e
    in_scan = dist < k.scan_reach
    hittable = ally_alive if k.all_hit_ea else ally_alive & k.can_hit_ea
    cand = hittable & (in_scan | attacking_me)
    # key: distance, +FAR outside scan (attackers only), +BIG for non-candidates; healers first
    # (arithmetic instead of np.where, which is several times slower on these small axes)
    key = FAR * ~in_scan
    key += dist
    key += BIG * ~cand
    if k.ally_healers:
        key += k.healer_key
    best = argmin_first(key, k.index_bits)  # [m, B] ally slot
    has_cand = cand.any(1)

    cur = tgt_t[n:]  # [m, B]
    valid = hittable & ((dist <= k.reach_ea) | attacking_me)
    keep = (valid & (cur[:, None, :] == k.ally_slots[None, :, None])).any(1)  # dead / -1 targets never match
    if k.ally_healers:  # re-pick every step unless the kept target is a healer (or nothing else is near)
        keep &= k.healer[np.clip(cur, 0, n - 1)] | ~has_cand
    alt = (best + 1) * has_cand - 1
    tgt = alt + (cur - alt) * keep
    if not k.all_enemies_armed:
        tgt = (tgt + 1) * k.enemy_armed[:, None] - 1
    tgt = tgt.T.astype(np.int32)  # [B, m]
    safe = np.maximum(tgt, 0)
    flat = k.b_off + safe
    has = tgt >= 0
    free = ~has
    sc.gx[:, n:] = sc.x.reshape(-1)[flat] * has + k.attack_point[0] * free
    sc.gy[:, n:] = sc.y.reshape(-1)[flat] * has + k.attack_point[1] * free
    sc.stop[:, n:] = (k.reach_base[n:] + k.radius[safe]) * has
    sc.moving[:, n:] = has | k.has_attack_point
    if k.enemy_healers:
        tgt = _enemy_heal(k, st, sc, tgt)
    st.unit_target[:, n:] = tgt


def _enemy_heal(k: Consts, st: SimState, sc: Scratch, tgt: np.ndarray) -> np.ndarray:
    """Enemy healers pick the lowest-HP damaged friendly unit within scan range."""
    n = k.n
    xt, yt = np.ascontiguousarray(sc.x.T[n:]), np.ascontiguousarray(sc.y.T[n:])
    dist = np.square(xt[:, None, :] - xt[None, :, :])
    dist += np.square(yt[:, None, :] - yt[None, :, :])  # [m, m, B] squared
    hp = np.ascontiguousarray(st.unit_health.T[n:])  # [m, B]
    hurt = np.ascontiguousarray(sc.live.T[n:]) & (hp < k.health_max[n:, None])
    ok = k.heal_mask_ee & hurt[None] & (dist < k.scan_reach_ee**2)
    key = hp[None] + BIG * ~ok
    best = argmin_first(key, k.index_bits).T + n  # [B, m]
    has = ok.any(1).T
    heal_t = (best + 1) * has - 1
    tgt = np.where(k.healer[n:], heal_t, tgt).astype(np.int32)
    safe = np.maximum(tgt, 0)
    flat = k.b_off + safe
    hsel = k.healer[n:] & has
    keep = ~hsel
    sc.gx[:, n:] = sc.x.reshape(-1)[flat] * hsel + sc.gx[:, n:] * keep
    sc.gy[:, n:] = sc.y.reshape(-1)[flat] * hsel + sc.gy[:, n:] * keep
    sc.stop[:, n:] = (k.reach_base[n:] + k.radius[safe]) * hsel + sc.stop[:, n:] * keep
    return tgt
