"""Compiled per-battle kernels for the loop-resolution step and reset (``kernels='numba'``, the default).

numpy pays a fixed cost per call, and the loop-resolution step makes a few hundred calls
(the ordered shot queue one round of whole-batch work per kill), so at tens of battles it
was call-bound: about twice the older simultaneous step. These kernels run the same rules
battle by battle in plain loops compiled by numba: ally orders, the loop-0 enemy AI,
movement, the mid-step reaction, separation, the event scan and shot queue, and reset's
spawn placement. They use the same float32 operations in the same order, so they give the
same bits: tests/sim/test_kernels.py pins them to the numpy phases (movement.py,
enemy_ai.py, combat.py, engine.reset), which stay as the reference (``kernels='numpy'``)
and run combat on maps with splash (colossus, baneling: ``ordered_shots`` refuses them).

Every battle's shots go through the sequential queue here: the numpy phase lets battles
where no target can die skip it, which gives the same result, and in a compiled loop the
queue costs no more than the skip.
"""
from __future__ import annotations

from types import SimpleNamespace
from typing import TYPE_CHECKING

import numpy as np

from coma_dist.sim import rng
from coma_dist.sim.combat import MIN_HP_DAMAGE, NONE
from coma_dist.sim.consts import LOOP_DT, LOOPS
from coma_dist.sim.enemy_ai import BIG, FAR
from coma_dist.sim.movement import DIR_X, DIR_Y
from coma_dist.sim.movement import EPS as MOVE_EPS

if TYPE_CHECKING:
    from coma_dist.sim.consts import Consts, Scratch
    from coma_dist.sim.state import SimState

try:
    import numba
except ImportError:  # pragma: no cover - numba is a core dependency
    numba = None

# numba freezes module globals as typed constants: float32 ones keep the arithmetic in float32
_F32 = np.float32
_NONE, _FAR, _BIG, _HALF, _EPS6 = NONE, FAR, BIG, MIN_HP_DAMAGE, MOVE_EPS
_TINY = _F32(1e-9)  # positions_at_loops' floor on t_stop
_ONE, _ZERO = _F32(1.0), _F32(0.0)
_GOLDEN, _M1, _M2 = rng.GOLDEN, rng.M1, rng.M2


def available() -> bool:
    """Whether numba imports here (it is a core dependency; ``kernels='numpy'`` runs without it)."""
    return numba is not None


def _jit(fn):
    return numba.njit(cache=True, nogil=True)(fn) if numba is not None else fn


@_jit
def _at(a0, a1, t_stop, loop_t):
    """One coordinate at a game loop: ``consts.path``'s interpolation (walk at full speed, then stand)."""
    frac = loop_t / (t_stop if t_stop > _TINY else _TINY)
    if not frac < _ONE:
        frac = _ONE
    return frac * (a1 - a0) + a0


@_jit
def _mix(z):
    """rng.splitmix64 on one uint64."""
    z = z + _GOLDEN
    z = (z ^ (z >> np.uint64(30))) * _M1
    z = (z ^ (z >> np.uint64(27))) * _M2
    return z ^ (z >> np.uint64(31))


@_jit
def _battle_hash(seed, episode, step, purpose):
    """rng.step_bits' per-battle hash before the slot round."""
    h = _mix(np.uint64(seed))
    h = _mix(h ^ np.uint64(episode))
    h = _mix(h ^ np.uint64(step))
    return _mix(h ^ np.uint64(purpose))


@_jit
def _hit(d, n_hits, max_hits, armor, shield, health):
    """combat._apply_hits for one attack: (shield, health) after its hits (shield first, armour, 0.5 floor)."""
    for h in range(max_hits):
        on = d if (h == 0 or n_hits > h) else _ZERO
        absorbed = shield if shield < on else on
        rest = on - absorbed
        shield = shield - absorbed
        if rest > _ZERO:  # numpy subtracts 0 otherwise, which leaves every float's bits as they are
            loss = rest - armor
            health = health - (loss if loss > _HALF else _HALF)
    return shield, health


@_jit
def _first_in_reach(b, i, t, start, r2, x0, y0, x, y, t_stop, loop_t):
    """The first loop >= start at which unit t is within squared reach r2 of unit i (consts.path), LOOPS if none."""
    for lp in range(start, LOOPS):
        lt = loop_t[lp]
        dx = _at(x0[b, t], x[b, t], t_stop[b, t], lt) - _at(x0[b, i], x[b, i], t_stop[b, i], lt)
        dy = _at(y0[b, t], y[b, t], t_stop[b, t], lt) - _at(y0[b, i], y[b, i], t_stop[b, i], lt)
        if dx * dx + dy * dy <= r2:
            return lp
    return LOOPS


@_jit
def _acquisition_key(dist, scan_reach, hittable, attacking_me, healer_key, ally_healers):
    """enemy_ai.acquisition_key for one (enemy, ally) pair: (key, is-candidate), the same float32 sums in order."""
    in_scan = dist < scan_reach
    cand = hittable and (in_scan or attacking_me)
    key = dist if in_scan else _FAR + dist
    key = key + (_ZERO if cand else _BIG)
    if ally_healers:
        key = key + healer_key
    return key, cand


@_jit
def _retarget(b, me, loop, n, u, target, alive, ready, x0, y0, x, y, t_stop, loop_t, reach2_flat, scan_reach_em,
              can_hit_em, all_hit, healer_key, ally_healers):
    """enemy_ai.enemy_retarget for one enemy ``me`` of battle b whose target died on ``loop``: (took, first loop)."""
    e = me - n
    lt = loop_t[loop]
    ox = _at(x0[b, me], x[b, me], t_stop[b, me], lt)
    oy = _at(y0[b, me], y[b, me], t_stop[b, me], lt)
    best, best_key, took = 0, _F32(np.inf), False
    for a in range(n):
        dx = _at(x0[b, a], x[b, a], t_stop[b, a], lt) - ox
        dy = _at(y0[b, a], y[b, a], t_stop[b, a], lt) - oy
        dist = np.sqrt(dx * dx + dy * dy)
        hittable = alive[b, a] and (all_hit or can_hit_em[e, a])
        key, cand = _acquisition_key(dist, scan_reach_em[e, a], hittable, target[b, a] == me, healer_key[a],
                                     ally_healers)
        if a == 0 or key < best_key:
            best, best_key = a, key
        took = took or cand
    if not took:
        return False, LOOPS
    first = _first_in_reach(b, me, best, max(ready[b, me], loop + 1), reach2_flat[me * u + best], x0, y0, x, y,
                            t_stop, loop_t)
    target[b, me] = best
    return True, first


@_jit
def _ordered_shots(n, u, simple, max_hits, live, target, ready, from_loop, x0, y0, x, y, t_stop, health, shield,
                   seed, episode, step, purpose, loop_t, armed_flat, reach2_flat, damage_flat, loss_flat, hits, armor,
                   scan_reach_em, can_hit_em, all_hit, healer_key, ally_healers, alive, fire_loop, damaged):
    """combat_ordered's shots for every battle: who fires when, then the shots one by one in time order."""
    n_b = live.shape[0]
    pending = np.empty(u, np.int64)
    tie = np.empty(u, np.int64)
    for b in range(n_b):
        n_events = 0
        for i in range(u):  # combat._fire_events
            pending[i] = _NONE
            t = target[b, i]
            if not live[b, i] or t < 0 or not live[b, t] or not armed_flat[i * u + t]:
                continue
            lp = _first_in_reach(b, i, t, max(ready[b, i], from_loop[b, i]), reach2_flat[i * u + t], x0, y0, x, y,
                                 t_stop, loop_t)
            if lp < LOOPS:
                pending[i] = np.int64(lp) << np.int64(24)
                n_events += 1
        if n_events == 0:
            continue
        h = _battle_hash(seed[b], episode[b], step[b], purpose)
        for i in range(u):  # same-loop ties: rng.step_bits' slot round, top 24 bits
            tie[i] = np.int64(_mix(h ^ np.uint64(i)) >> np.uint64(40))
            if pending[i] < _NONE:
                pending[i] |= tie[i]
        while True:  # combat._resolve: the next shot in time, lost if its shooter or target died
            s, key = -1, _NONE
            for i in range(u):
                if pending[i] < key:
                    s, key = i, pending[i]
            if s < 0:
                break
            pending[s] = _NONE
            t = max(target[b, s], 0)
            if not (alive[b, s] and alive[b, t]):
                continue
            loop = np.int32(key >> np.int64(24))
            if simple:
                health[b, t] = health[b, t] - loss_flat[s * u + t]
            else:
                shield[b, t], health[b, t] = _hit(damage_flat[s * u + t], hits[s], max_hits, armor[t], shield[b, t],
                                                  health[b, t])
            fire_loop[b, s] = loop
            damaged[b, t] = True
            if not health[b, t] <= _ZERO:
                continue
            alive[b, t] = False
            if t >= n:
                continue
            for me in range(n, u):  # combat._after_kill: enemies that lost their target and have not fired
                tm = target[b, me]
                if tm < 0 or alive[b, tm] or not alive[b, me] or fire_loop[b, me] != LOOPS:
                    continue
                took, first = _retarget(b, me, loop, n, u, target, alive, ready, x0, y0, x, y, t_stop, loop_t,
                                        reach2_flat, scan_reach_em, can_hit_em, all_hit, healer_key, ally_healers)
                if took:
                    pending[me] = (np.int64(first) << np.int64(24)) | tie[me]


def ordered_shots(k: Consts, st: SimState, sc: Scratch, fire_loop: np.ndarray) -> np.ndarray:
    """The kernel behind ``combat.combat_ordered``: writes health, shield, target, ``fire_loop`` and sc.damaged.

    Returns the [B, U] alive flags after the step's shots (a copy of sc.live; the caller applies the deaths).
    """
    if k.any_splash:
        raise ValueError("ordered_shots has no splash rule: maps with colossi or banelings use the numpy queue")
    alive = sc.live.copy()
    _ordered_shots(k.n, k.u, k.simple_hits, k.max_hits, sc.live, st.unit_target, sc.ready, sc.from_loop, sc.x0,
                   sc.y0, sc.x, sc.y, sc.t_stop, st.unit_health, st.unit_shield, st.env_seed, st.episode_index,
                   st.step_count, np.uint64(rng.LOOP_TIES), k.loop_t_flat, k.armed_flat, k.reach2_flat,
                   k.damage_flat, k.loss_flat, k.hits, k.armor, k.scan_reach_em, k.can_hit_em, k.all_hit_ea,
                   k.healer_key_flat, k.ally_healers, alive, fire_loop, sc.damaged)
    return alive


@_jit
def _packed(key_buf, key_bits, key, index, mask):
    """enemy_ai.argmin_first's packing of one non-negative float32 key: its bits with the index in the low ones."""
    key_buf[0] = key
    return (key_bits[0] & ~mask) | np.int32(index)


@_jit
def _midstep(n, u, index_bits, live, target, near, ready, x0, y0, x, y, t_stop, anchored, from_loop, loop_t,
             reach_flat, reach2_flat, scan_reach_ae, can_hit_ae, scan_reach_em, all_hit, healer_key, ally_healers,
             enemy_armed, all_armed, healer, enemy_healers):
    """enemy_ai.enemy_ai_midstep for every enemy of every battle, one at a time."""
    n_b = live.shape[0]
    mask = np.int32((1 << index_bits) - 1)
    key_buf = np.empty(1, np.float32)
    key_bits = key_buf.view(np.int32)
    for b in range(n_b):
        for e in range(u - n):
            me = n + e
            if not near[b, e] or not live[b, me] or not (all_armed or enemy_armed[e]):
                continue
            if enemy_healers and healer[me]:
                continue
            tgt = target[b, me]
            safe = max(tgt, 0)
            target_ok = tgt >= 0 and live[b, safe]
            attacked = target_ok and target[b, safe] == me
            r2 = reach2_flat[me * u + safe]
            dx, dy = x0[b, safe] - x0[b, me], y0[b, safe] - y0[b, me]
            near_start = dx * dx + dy * dy <= r2
            dx, dy = x[b, safe] - x[b, me], y[b, safe] - y[b, me]
            near_end = dx * dx + dy * dy <= r2
            if ((near_start and near_end) or attacked) and target_ok:
                continue  # steady: its target stays valid all step
            best_packed, has_cand = np.int32(0), False  # enemy_ai._best_for on the end positions
            for a in range(n):
                dx, dy = x[b, me] - x[b, a], y[b, me] - y[b, a]
                dist = np.sqrt(dx * dx + dy * dy)
                hittable = live[b, a] and (all_hit or can_hit_ae[a, e])
                key, cand = _acquisition_key(dist, scan_reach_ae[a, e], hittable, target[b, a] == me,
                                             healer_key[a], ally_healers)
                packed = _packed(key_buf, key_bits, key, a, mask)
                if a == 0 or packed < best_packed:
                    best_packed = packed
                has_cand = has_cand or cand
            best = best_packed & mask
            if not has_cand or best == tgt:
                continue
            t_free, fired_first = LOOPS, False
            rdy, rf = ready[b, me], reach_flat[me * u + safe]
            for lp in range(LOOPS):
                lt = loop_t[lp]
                dx = _at(x0[b, safe], x[b, safe], t_stop[b, safe], lt) - _at(x0[b, me], x[b, me], t_stop[b, me], lt)
                dy = _at(y0[b, safe], y[b, safe], t_stop[b, safe], lt) - _at(y0[b, me], y[b, me], t_stop[b, me], lt)
                in_reach = np.sqrt(dx * dx + dy * dy) <= rf and target_ok
                if not (in_reach or attacked):
                    t_free = lp
                    break
                if in_reach and lp >= rdy:
                    fired_first = True
            if t_free >= LOOPS or fired_first:
                continue
            attacked_new = target[b, best] == me
            sr = scan_reach_em[e, best]
            acq, d_acq, mx, my = LOOPS, _ZERO, _ZERO, _ZERO
            for lp in range(t_free, LOOPS):
                lt = loop_t[lp]
                mx = _at(x0[b, me], x[b, me], t_stop[b, me], lt)
                my = _at(y0[b, me], y[b, me], t_stop[b, me], lt)
                dx = _at(x0[b, best], x[b, best], t_stop[b, best], lt) - mx
                dy = _at(y0[b, best], y[b, best], t_stop[b, best], lt) - my
                d = np.sqrt(dx * dx + dy * dy)
                if d < sr or attacked_new:
                    acq, d_acq = lp, d
                    break
            if acq >= LOOPS:
                continue
            target[b, me] = best
            from_loop[b, me] = acq
            if tgt < 0 and d_acq <= reach_flat[me * u + best]:  # walking to the attack-move point: stand here
                x[b, me], y[b, me] = mx, my
                t_acq = np.float32(acq) * np.float32(LOOP_DT)
                if t_acq < t_stop[b, me]:
                    t_stop[b, me] = t_acq
                anchored[b, me] = True


def enemy_midstep(k: Consts, st: SimState, sc: Scratch) -> None:
    """The kernel behind ``enemy_ai.enemy_ai_midstep`` (writes the same fields)."""
    _midstep(k.n, k.u, k.index_bits, sc.live, st.unit_target, sc.near, sc.ready, sc.x0, sc.y0, sc.x, sc.y, sc.t_stop,
             sc.anchored, sc.from_loop, k.loop_t_flat, k.reach_flat, k.reach2_flat, k.scan_reach_ae, k.can_hit_ae,
             k.scan_reach_em, k.all_hit_ea, k.healer_key_flat, k.ally_healers, k.enemy_armed, k.all_enemies_armed,
             k.healer, k.enemy_healers)


@_jit
def _settle(x_old, y_old, nx, ny, x_max, y_max, ground, any_blocked, grid, width):
    """movement._settle for one unit: clamp to the map, then slide along x, along y, or stay."""
    nx = nx if nx > _ZERO else _ZERO
    nx = nx if nx < x_max else x_max
    ny = ny if ny > _ZERO else _ZERO
    ny = ny if ny < y_max else y_max
    if any_blocked and ground:
        cx, cy = np.int32(nx), np.int32(ny)
        if not grid[cy * width + cx]:
            ocx, ocy = np.int32(x_old), np.int32(y_old)
            free_x, free_y = grid[ocy * width + cx], grid[cy * width + ocx]
            if free_x or not free_y:
                ny = y_old
            if not free_x:
                nx = x_old
    return nx, ny


@_jit
def _separate(u, live, anchored, x, y, pair_i, pair_j, pair_rs, pair_wi, pair_wj, pair_full_i,
              pair_full_j, x_max, y_max, ground, any_blocked, grid, width):
    """movement.separate's push for every battle (in place on x / y), each unit's pushes summed in float64.

    The order of the sums is bincount's in the numpy phase: a unit's pushes as the first unit of
    its pairs, then as the second, each in pair order.
    """
    n_p = pair_i.size
    ux, uy = np.empty(n_p, np.float32), np.empty(n_p, np.float32)
    wi, wj = np.empty(n_p, np.float32), np.empty(n_p, np.float32)
    hit = np.empty(n_p, np.bool_)
    push_x, push_y = np.empty(u, np.float64), np.empty(u, np.float64)
    for b in range(live.shape[0]):
        any_near = False
        for p in range(n_p):
            i, j = pair_i[p], pair_j[p]
            dx, dy = x[b, i] - x[b, j], y[b, i] - y[b, j]
            d2 = dx * dx + dy * dy
            hit[p] = d2 < pair_rs[p] * pair_rs[p]  # consts.pair_rs2, the same float32 product
            if not hit[p]:
                continue
            any_near = True
            ai, aj = anchored[b, i], anchored[b, j]
            ok = live[b, i] and live[b, j]
            wi[p] = (pair_wi[p] * (_ZERO if aj else _ONE) + pair_full_i[p] * (_ONE if aj else _ZERO)) * (
                _ONE if ok and not ai else _ZERO)
            wj[p] = (pair_wj[p] * (_ZERO if ai else _ONE) + pair_full_j[p] * (_ONE if ai else _ZERO)) * (
                _ONE if ok and not aj else _ZERO)
            dist = np.sqrt(d2)
            over = pair_rs[p] - dist
            tie = dist < _EPS6
            inv = over / (dist if dist > _EPS6 else _EPS6) * (_ZERO if tie else _ONE)
            ux[p] = dx * inv + over * (_ONE if tie else _ZERO)
            uy[p] = dy * inv
        if not any_near:
            continue
        push_x[:] = 0.0
        push_y[:] = 0.0
        for p in range(n_p):
            if hit[p]:
                push_x[pair_i[p]] += np.float64(ux[p] * wi[p])
                push_y[pair_i[p]] += np.float64(uy[p] * wi[p])
        for p in range(n_p):
            if hit[p]:
                push_x[pair_j[p]] += np.float64(-ux[p] * wj[p])
                push_y[pair_j[p]] += np.float64(-uy[p] * wj[p])
        for s in range(u):
            nx = x[b, s] + np.float32(push_x[s])
            ny = y[b, s] + np.float32(push_y[s])
            x[b, s], y[b, s] = _settle(x[b, s], y[b, s], nx, ny, x_max, y_max, ground[s], any_blocked, grid, width)


def separate(k: Consts, st: SimState, sc: Scratch) -> None:
    """The kernel behind ``movement.separate``: pushes sc.x / sc.y in place and writes unit_pos."""
    if k.any_sep:
        _separate(k.u, sc.live, sc.anchored, sc.x, sc.y, k.pair_i, k.pair_j, k.pair_rs, k.pair_wi,
                  k.pair_wj, k.pair_full_i, k.pair_full_j, k.x_max, k.y_max, k.ground, k.any_blocked,
                  k.pathable_flat, k.width)
    st.unit_pos[..., 0] = sc.x
    st.unit_pos[..., 1] = sc.y


@_jit
def _enemy_ai(n, u, index_bits, live, target, health, x, y, gx, gy, stop, moving, near, scan_reach_em, reach_ea_em,
              react_slack, can_hit_em, all_hit, healer_key, ally_healers, healer, enemy_armed, all_armed,
              attack_point, has_attack_point, reach_base, radius, enemy_healers, heal_mask_ee, scan_reach_ee2,
              health_max):
    """enemy_ai.enemy_ai at loop 0 for every battle: keep or acquire a target, set the goal; healers heal."""
    mask = np.int32((1 << index_bits) - 1)
    key_buf = np.empty(1, np.float32)
    key_bits = key_buf.view(np.int32)
    m = u - n
    new_target = np.empty(m, np.int32)
    for b in range(live.shape[0]):
        for e in range(m):
            me = n + e
            cur = target[b, me]
            best_packed, has_cand, reacts, keep = np.int32(0), False, False, False
            for a in range(n):
                dx, dy = x[b, me] - x[b, a], y[b, me] - y[b, a]
                dist = np.sqrt(dx * dx + dy * dy)
                attacking_me = target[b, a] == me
                hittable = live[b, a] and (all_hit or can_hit_em[e, a])
                key, cand = _acquisition_key(dist, scan_reach_em[e, a], hittable, attacking_me, healer_key[a],
                                             ally_healers)
                packed = _packed(key_buf, key_bits, key, a, mask)
                if a == 0 or packed < best_packed:
                    best_packed = packed
                has_cand = has_cand or cand
                # who could react inside the step: an ally attacks it or can come within scan range
                reacts = reacts or attacking_me or (hittable and dist < scan_reach_em[e, a] + react_slack)
                if a == cur:
                    keep = hittable and (dist <= reach_ea_em[e, a] or attacking_me)
            near[b, e] = reacts
            if ally_healers:  # re-pick every step unless the kept target is a healer (or nothing else is near)
                keep = keep and (healer[min(max(cur, 0), n - 1)] or not has_cand)
            tgt = cur if keep else ((best_packed & mask) if has_cand else np.int32(-1))
            if not (all_armed or enemy_armed[e]):
                tgt = np.int32(-1)
            new_target[e] = tgt
        for e in range(m):
            me = n + e
            tgt = new_target[e]
            safe = max(tgt, 0)
            has = _ONE if tgt >= 0 else _ZERO
            free = _ONE - has
            gx[b, me] = x[b, safe] * has + attack_point[0] * free
            gy[b, me] = y[b, safe] * has + attack_point[1] * free
            stop[b, me] = (reach_base[me] + radius[safe]) * has
            moving[b, me] = tgt >= 0 or has_attack_point
        if enemy_healers:
            for e in range(m):
                me = n + e
                if not healer[me]:
                    continue
                best_packed, has = np.int32(0), False  # enemy_ai._enemy_heal: the lowest-HP damaged friend in scan
                for f in range(m):
                    dx, dy = x[b, me] - x[b, n + f], y[b, me] - y[b, n + f]
                    hp = health[b, n + f]
                    ok = heal_mask_ee[e, f] and live[b, n + f] and hp < health_max[n + f] and (
                        dx * dx + dy * dy < scan_reach_ee2[e, f])
                    packed = _packed(key_buf, key_bits, hp + (_ZERO if ok else _BIG), f, mask)
                    if f == 0 or packed < best_packed:
                        best_packed = packed
                    has = has or ok
                tgt = (best_packed & mask) + np.int32(n) if has else np.int32(-1)
                new_target[e] = tgt
                if has:
                    gx[b, me], gy[b, me] = x[b, tgt], y[b, tgt]
                    stop[b, me] = reach_base[me] + radius[tgt]
        for e in range(m):
            target[b, n + e] = new_target[e]


def enemy_ai(k: Consts, st: SimState, sc: Scratch) -> None:
    """The kernel behind ``enemy_ai.enemy_ai`` (writes the same fields)."""
    _enemy_ai(k.n, k.u, k.index_bits, sc.live, st.unit_target, st.unit_health, sc.x, sc.y, sc.gx, sc.gy, sc.stop,
              sc.moving, sc.near, k.scan_reach_em, k.reach_ea_em, k.react_slack, k.can_hit_em, k.all_hit_ea,
              k.healer_key_flat, k.ally_healers, k.healer, k.enemy_armed, k.all_enemies_armed, k.attack_point,
              k.has_attack_point, k.reach_base, k.radius, k.enemy_healers, k.heal_mask_em, k.scan_reach_ee2,
              k.health_max)


@_jit
def _orders(n, actions, attack_offset, x, y, gx, gy, stop, moving, target, reach_base, radius, dir_x, dir_y):
    """movement.ally_orders for every battle: attack orders chase a target, moves aim 2 away, stop / no-op stay."""
    for b in range(actions.shape[0]):
        for i in range(n):
            a = actions[b, i]
            attack = a >= 6
            on, off = (_ONE, _ZERO) if attack else (_ZERO, _ONE)
            tgt = np.int32(a - 5 + attack_offset[i] - 1) if attack else np.int32(-1)
            safe, move = max(tgt, 0), min(a, 5)
            gx[b, i] = x[b, safe] * on + (x[b, i] + dir_x[move]) * off
            gy[b, i] = y[b, safe] * on + (y[b, i] + dir_y[move]) * off
            stop[b, i] = (reach_base[i] + radius[safe]) * on
            moving[b, i] = a >= 2
            target[b, i] = tgt


@_jit
def _move(live, moving, x, y, gx, gy, stop, step_len, inv_speed_s, x0, y0, t_stop, anchored, x_max, y_max, ground,
          any_blocked, grid, width):
    """movement.move_units for every unit: toward its goal by at most step_len, held at its stop distance.

    Writes the start positions into x0 / y0 and the end positions into x / y (in place).
    """
    for b in range(x.shape[0]):
        for i in range(x.shape[1]):
            dx, dy = gx[b, i] - x[b, i], gy[b, i] - y[b, i]
            dist = np.sqrt(dx * dx + dy * dy)
            gap = dist - stop[b, i]
            go = moving[b, i] and live[b, i]
            travel = gap if gap > _ZERO else _ZERO
            travel = (travel if travel < step_len[i] else step_len[i]) * (_ONE if go else _ZERO)
            anchored[b, i] = go and stop[b, i] > _ZERO and gap <= step_len[i]
            scale = travel / (dist if dist > _EPS6 else _EPS6)
            x0[b, i], y0[b, i] = x[b, i], y[b, i]
            t_stop[b, i] = travel * inv_speed_s[i]
            x[b, i], y[b, i] = _settle(x[b, i], y[b, i], x[b, i] + dx * scale, y[b, i] + dy * scale, x_max, y_max,
                                       ground[i], any_blocked, grid, width)


def ally_orders(k: Consts, st: SimState, actions: np.ndarray, sc: Scratch) -> None:
    """The kernel behind ``movement.ally_orders`` (writes the same fields)."""
    _orders(k.n, actions, k.attack_offset, sc.x, sc.y, sc.gx, sc.gy, sc.stop, sc.moving, st.unit_target,
            k.reach_base, k.radius, DIR_X, DIR_Y)


def move_units(k: Consts, st: SimState, sc: Scratch) -> None:
    """The kernel behind ``movement.move_units``: the same fields, written in place (x0 / y0 / t_stop included)."""
    _move(sc.live, sc.moving, sc.x, sc.y, sc.gx, sc.gy, sc.stop, k.step_len, k.inv_speed_s, sc.x0, sc.y0, sc.t_stop,
          sc.anchored, k.x_max, k.y_max, k.ground, k.any_blocked, k.pathable_flat, k.width)


@_jit
def _after(g0, x0, y0, g1, x1, y1):
    """(g0, x0, y0) sorts after (g1, x1, y1): np.lexsort's order over (group, x, y)."""
    if g0 != g1:
        return g0 > g1
    if x0 != x1:
        return x0 > x1
    return y0 > y1


@_jit
def _spawn(spawn, seed, episode, jitter, x_max, y_max, flying, grid, width, purpose_x, purpose_y, group, n, out):
    """reset's placement for K battles: jittered spawns (kept on walkable cells), same-type allies sorted by (x, y)."""
    u = spawn.shape[0]
    scale = np.float32(1.0 / (1 << 24))
    for r in range(out.shape[0]):
        for i in range(u):
            px, py = spawn[i, 0], spawn[i, 1]
            if jitter > _ZERO:  # rng.uniform of (seed, episode, slot, purpose), as in engine.reset
                h = _mix(_mix(_mix(np.uint64(seed[r])) ^ np.uint64(episode[r])) ^ np.uint64(i))
                ux = np.float32(_mix(h ^ purpose_x) >> np.uint64(40)) * scale
                uy = np.float32(_mix(h ^ purpose_y) >> np.uint64(40)) * scale
                mx = px + (np.float32(2) * ux - _ONE) * jitter
                my = py + (np.float32(2) * uy - _ONE) * jitter
                mx = min(max(mx, _ZERO), x_max)
                my = min(max(my, _ZERO), y_max)
                if flying[i] or grid[np.int64(my) * width + np.int64(mx)]:
                    px, py = mx, my
            out[r, i, 0], out[r, i, 1] = px, py
        if group.size:  # SMAC's slot order: by type group, then x, then y (a stable insertion sort, like lexsort)
            for i in range(1, n):
                gi, xi, yi = group[i], out[r, i, 0], out[r, i, 1]
                j = i - 1
                while j >= 0 and _after(group[j], out[r, j, 0], out[r, j, 1], gi, xi, yi):
                    out[r, j + 1, 0], out[r, j + 1, 1] = out[r, j, 0], out[r, j, 1]
                    j -= 1
                out[r, j + 1, 0], out[r, j + 1, 1] = xi, yi


def spawn_positions(k: Consts, spawn: np.ndarray, seed: np.ndarray, episode: np.ndarray, jitter: float,
                    flying: np.ndarray, group: np.ndarray) -> np.ndarray:
    """The kernel behind ``BatchedSim.reset``'s placement: [K, U, 2] positions (``group``: SMAC order keys or [])."""
    out = np.empty((seed.size, k.u, 2), np.float32)
    _spawn(spawn, seed, episode, np.float32(jitter), k.x_max, k.y_max, flying, k.pathable_flat, k.width,
           np.uint64(rng.SPAWN_X), np.uint64(rng.SPAWN_Y), group, k.n, out)
    return out


def warm_up(k: Consts) -> None:
    """Load (or compile) every kernel now, on zero battles, so that no step or reset pays for it.

    The arrays have the dtypes and layout the engine passes; a step with any other would compile a
    second specialisation (a test checks that stepping adds none).
    """
    u = k.u
    f32, i32, flag = (np.zeros((0, u), d) for d in (np.float32, np.int32, bool))
    per_b = np.zeros(0, np.int64)
    st = SimpleNamespace(unit_target=i32, unit_health=f32, unit_shield=f32, env_seed=per_b, episode_index=per_b,
                         step_count=np.zeros(0, np.int32), unit_pos=np.zeros((0, u, 2), np.float32))
    sc = SimpleNamespace(live=flag, ready=i32, from_loop=i32, x0=f32, y0=f32, x=f32, y=f32, t_stop=f32, gx=f32,
                         gy=f32, stop=f32, moving=flag, damaged=flag, anchored=flag, near=np.zeros((0, k.m), bool))
    ally_orders(k, st, np.zeros((0, k.n), np.int64), sc)
    enemy_ai(k, st, sc)
    move_units(k, st, sc)
    enemy_midstep(k, st, sc)
    separate(k, st, sc)
    if not k.any_splash:
        ordered_shots(k, st, sc, i32)
    spawn_positions(k, np.zeros((u, 2), np.float32), per_b, per_b, 0.5, np.zeros(u, bool), np.zeros(k.n, np.int64))
