"""The built-in enemy: SMAClite's attack-move approximation of the SC2 AI (smac-reference §7).

At the start of each agent step (loop 0), on the pre-move positions, for every enemy at once:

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

With ``time_resolution='loop'`` the enemy also reacts inside the step (``enemy_ai_midstep``,
after movement): an enemy whose target stops being valid at some game loop, or that has
none, acquires at the first loop where an ally is a candidate, on the positions of that
loop; if the new target is already within weapon reach it stops walking there.

``kernels.py`` runs ``enemy_ai`` and ``enemy_ai_midstep`` (and ``enemy_retarget`` inside its shot
queue) as compiled per-battle loops by default; these whole-array versions are their bit-exact reference.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from coma_dist.sim.consts import LOOP_DT, LOOPS, first_loop, path

if TYPE_CHECKING:
    from coma_dist.sim.consts import Consts, Scratch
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


def acquisition_key(k: Consts, dist: np.ndarray, scan_reach: np.ndarray, attacking_me: np.ndarray,
                    hittable: np.ndarray, healer_key: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The acquisition rule's order over candidate allies, in any layout: (key, is-candidate).

    A candidate is hittable and in scan range or attacking this enemy; the key is the distance,
    +FAR outside scan range (attackers only), +BIG for non-candidates, healers first. Arithmetic
    instead of np.where (several times faster on these small axes); one definition, so loop 0,
    the mid-step reaction and the re-targeting after a kill break ties alike.
    """
    in_scan = dist < scan_reach
    cand = hittable & (in_scan | attacking_me)
    key = FAR * ~in_scan
    key += dist
    key += BIG * ~cand
    if k.ally_healers:
        key += healer_key
    return key, cand


def _candidates(
    k: Consts, xt: np.ndarray, yt: np.ndarray, tgt_t: np.ndarray, live_t: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The acquisition rule on [U, B'] positions: (best [m, B'], has_cand, dist, hittable, attacking_me)."""
    n = k.n
    dist = np.square(xt[n:, None, :] - xt[None, :n, :])
    dist += np.square(yt[n:, None, :] - yt[None, :n, :])
    np.sqrt(dist, out=dist)  # [m, n, B'] enemy -> ally centre distance
    ally_alive = live_t[None, :n]  # [1, n, B']
    attacking_me = tgt_t[None, :n] == k.enemy_slots[:, None, None]  # ally a targets enemy e
    hittable = ally_alive if k.all_hit_ea else ally_alive & k.can_hit_ea
    key, cand = acquisition_key(k, dist, k.scan_reach, attacking_me, hittable, k.healer_key)
    return argmin_first(key, k.index_bits), cand.any(1), dist, hittable, attacking_me


def enemy_ai(k: Consts, st: SimState, sc: Scratch) -> None:
    """Choose enemy targets and goals (writes unit_target and the enemy part of the scratch)."""
    n = k.n
    xt, yt = np.ascontiguousarray(sc.x.T), np.ascontiguousarray(sc.y.T)  # [U, B]
    tgt_t = np.ascontiguousarray(st.unit_target.T)  # [U, B]
    live_t = np.ascontiguousarray(sc.live.T)
    best, has_cand, dist, hittable, attacking_me = _candidates(k, xt, yt, tgt_t, live_t)  # best: [m, B] ally slot
    # who could react inside the step: an ally attacks it or can come within scan range this step
    reachable = (dist < k.scan_reach + k.react_slack) & hittable
    sc.near[:] = (reachable | attacking_me).any(1).T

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


def _loop_dist(own: tuple[np.ndarray, np.ndarray], other: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """[L, K] centre distance at each loop between two sets of tracked units."""
    d2 = np.square(other[0] - own[0])
    d2 += np.square(other[1] - own[1])
    return np.sqrt(d2)


def _best_for(k: Consts, st: SimState, sc: Scratch, b: np.ndarray, e: np.ndarray,
              fe: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``_candidates`` on the end positions for just the enemies e [K] of battles b [K]: (best [K], has_cand).

    Laid out [n, K] (allies first), so the reductions over allies are elementwise over K (numpy
    reduces a short last axis row by row, several times slower).
    """
    n = k.n
    ia = b * k.u + k.ally_col  # [n, K] flat index of each ally of the enemy's battle
    dist = np.square(sc.x.reshape(-1)[fe] - sc.x.reshape(-1)[ia])
    dist += np.square(sc.y.reshape(-1)[fe] - sc.y.reshape(-1)[ia])
    np.sqrt(dist, out=dist)  # [n, K]
    attacking_me = st.unit_target.reshape(-1)[ia] == e + n
    hittable = sc.live.reshape(-1)[ia]
    if not k.all_hit_ea:
        hittable &= k.can_hit_ae[:, e]
    key, cand = acquisition_key(k, dist, k.scan_reach_ae[:, e], attacking_me, hittable, k.healer_key[0])
    mask = np.int32((1 << k.index_bits) - 1)
    packed = (key.view(np.int32) & ~mask) | k.ally_col
    return packed.min(0) & mask, cand.any(0)


def enemy_ai_midstep(k: Consts, st: SimState, sc: Scratch) -> None:
    """React at game-loop resolution after movement (writes unit_target, from_loop, and stopping enemies' moves).

    An enemy's step-start target stops being valid at the first loop where it is out of
    weapon reach and not attacking this enemy (or at loop 0 without a target). Unless the
    enemy fired at it before that loop, it takes the best candidate on the end-of-step
    positions, from the first loop (at or after that one) where that ally is a candidate;
    an enemy that had no target and finds the new one within weapon reach stops there.
    Only the enemies that may react are tracked over the loops ([L, K] on gathered paths).
    """
    n, u = k.n, k.u
    tgt_all = st.unit_target[:, n:]  # [B, m]
    safe_all = np.maximum(tgt_all, 0)
    flat_all = k.b_off + safe_all
    target_ok = tgt_all >= 0
    target_ok &= sc.live.reshape(-1)[flat_all]
    attacked = target_ok & (st.unit_target.reshape(-1)[flat_all] == k.enemy_slots)
    reach2 = k.reach2_flat[k.slot_off[n:] + safe_all]
    near_start = np.square(sc.x0.reshape(-1)[flat_all] - sc.x0[:, n:]) + np.square(
        sc.y0.reshape(-1)[flat_all] - sc.y0[:, n:]) <= reach2
    near_end = np.square(sc.x.reshape(-1)[flat_all] - sc.x[:, n:]) + np.square(
        sc.y.reshape(-1)[flat_all] - sc.y[:, n:]) <= reach2
    near_start &= near_end
    near_start |= attacked
    near_start &= target_ok  # steady: valid all step (straight paths)
    maybe = sc.near & sc.live[:, n:]
    if not k.all_enemies_armed:
        maybe &= k.enemy_armed
    maybe &= ~near_start
    if k.enemy_healers:
        maybe &= ~k.healer[n:]
    p = maybe.ravel().nonzero()[0]  # only the enemies that may react: flat [B * m] indices
    if p.size == 0:
        return
    b, e = np.divmod(p, k.m)
    fe = b * u + n + e
    tgt = tgt_all.reshape(-1)[p]
    # only an enemy whose best end-of-step candidate is another ally can switch: most chasers' best
    # is their own target, so they leave before any [L, K] work
    best, has_cand = _best_for(k, st, sc, b, e, fe)
    switch = has_cand & (best != tgt)
    if not switch.any():
        return
    p, b, e, fe, tgt, best = p[switch], b[switch], e[switch], fe[switch], tgt[switch], best[switch]
    safe = np.maximum(tgt, 0)
    xs, ys = path(k, sc, np.concatenate([fe, b * u + safe]))  # [L, 2K]: these enemies, then their targets
    kk = p.size
    mine = (xs[:, :kk], ys[:, :kk])
    dist = _loop_dist(mine, (xs[:, kk:], ys[:, kk:]))  # [L, K] to the current target
    in_reach = (dist <= k.reach_flat[(n + e) * u + safe]) & target_ok.reshape(-1)[p]
    t_free = first_loop(~(in_reach | attacked.reshape(-1)[p]))  # [K]
    ready = sc.ready.reshape(-1)[fe]
    fired_first = (in_reach & (k.loop_col >= ready) & (k.loop_col < t_free)).any(0)
    need = (t_free < LOOPS) & ~fired_first
    if not need.any():
        return
    b, e, tgt, t_free, best = b[need], e[need], tgt[need], t_free[need], best[need]
    mine = (mine[0][:, need], mine[1][:, need])
    a_flat = b * u + best
    d_new = _loop_dist(mine, path(k, sc, a_flat))  # [L, K]
    attacked_new = st.unit_target.reshape(-1)[a_flat] == e + n
    cand = (d_new < k.scan_reach[e, best, 0]) | attacked_new
    acq = first_loop(cand & (k.loop_col >= t_free))
    take = acq < LOOPS
    if not take.any():
        return
    i = take.nonzero()[0]
    bi, ui, acq_i = b[i], e[i] + n, acq[i]
    st.unit_target[bi, ui] = best[i]
    sc.from_loop[bi, ui] = acq_i
    # an enemy that was walking to the attack-move point stands where it acquires a target in reach
    at = acq_i % LOOPS
    d_acq = d_new[at, i]
    stand = (tgt[i] < 0) & (d_acq <= k.reach_flat[ui * u + best[i]])
    if stand.any():
        j = i[stand]
        bs, us, at = bi[stand], ui[stand], at[stand]
        sc.x[bs, us] = mine[0][at, j]
        sc.y[bs, us] = mine[1][at, j]
        t_acq = acq_i[stand].astype(np.float32) * np.float32(LOOP_DT)
        sc.t_stop[bs, us] = np.minimum(sc.t_stop[bs, us], t_acq)
        sc.anchored[bs, us] = True


def enemy_retarget(k: Consts, target: np.ndarray, ready: np.ndarray, alive: np.ndarray, xl: np.ndarray,
                   yl: np.ndarray, b: np.ndarray, e: np.ndarray, loop: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Enemies e [K] (0-based) of rows b [K] whose target died on ``loop`` [K] acquire on that loop's positions.

    Works on combat's queue sub-batch: ``target`` / ``ready`` (``ready_loop``) / ``alive`` [R, U] and ``xl`` / ``yl``
    [L, R, U]. The same rule as at loop 0 (candidates in scan range or attacking it; healers
    first, then the closest), for just these K enemies. Rewrites their ``target``; returns ([K]
    who took a new target, [K] the first loop after the kill at which it is ready and in reach
    of it, LOOPS if none this step).
    """
    n = k.n
    me = e + n
    xa, ya = xl[loop, b, :n], yl[loop, b, :n]  # [K, n] the allies on the kill's loop (always < LOOPS)
    ox, oy = xl[loop, b, me][:, None], yl[loop, b, me][:, None]
    dist = np.sqrt(np.square(xa - ox) + np.square(ya - oy))
    attacking_me = target[b, :n] == me[:, None]
    hittable = alive[b, :n] if k.all_hit_ea else alive[b, :n] & k.can_hit_ea[e, :, 0]
    key, cand = acquisition_key(k, dist, k.scan_reach[e, :, 0], attacking_me, hittable, k.healer_key[0, :, 0])
    best = key.argmin(1)
    took = cand.any(1)
    d2 = np.square(xl[:, b, best] - xl[:, b, me]) + np.square(yl[:, b, best] - yl[:, b, me])  # [L, K]
    start = np.maximum(ready[b, me], loop + 1)
    first = first_loop((d2 <= k.reach2_flat[me * k.u + best]) & (k.loop_col >= start))
    target[b[took], me[took]] = best[took]
    return took, first
