"""Attacks, splash, healing and deaths, in game-loop order (a compiled per-battle shot queue).

The rules (fire time, shot order with hashed ties, lost shots, re-acquisition after a kill, damage
per hit through shields and armour with the 0.5 minimum, the colossus beam, the baneling burst,
healing) are in docs/simulator.md, "Combat" and "Time inside a step". Here each battle's shots are
keyed by (loop, tie) and applied one by one; a re-acquiring enemy's shot moves to the new
target's first loop in reach (``enemy_ai.retarget``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from coma_dist.sim import rng
from coma_dist.sim.consts import EPS6, F32, HALF, LOOP_DT, LOOPS, ZERO, at, jit
from coma_dist.sim.enemy_ai import first_in_reach, retarget

if TYPE_CHECKING:
    from coma_dist.sim.consts import Consts, Scratch
    from coma_dist.sim.state import SimState

EPS = np.float32(1e-4)
NONE = np.int64(LOOPS) << np.int64(24)  # event key of a unit that does not fire this step
TWO = F32(2.0)


@jit
def hit(d, n_hits, max_hits, armor, shield, health):
    """(shield, health) after one attack's hits of d each: shield first, then armour with the 0.5 minimum."""
    for h in range(max_hits):
        on = d if (h == 0 or n_hits > h) else ZERO
        absorbed = shield if shield < on else on
        rest = on - absorbed
        shield = shield - absorbed
        if rest > ZERO:
            loss = rest - armor
            health = health - (loss if loss > HALF else HALF)
    return shield, health


@jit
def _land(simple, u, b, s, t, loss_flat, damage_flat, hits, max_hits, armor, shield, health):
    """Shot s -> t of battle b lands (any shield and armour rule): its new shield and health."""
    if simple:
        health[b, t] = health[b, t] - loss_flat[s * u + t]
    else:
        shield[b, t], health[b, t] = hit(
            damage_flat[s * u + t], hits[s], max_hits, armor[t], shield[b, t], health[b, t]
        )


@jit
def _splash(k, b, s, t, lt, alive, x0, y0, x, y, t_stop, shield, health, damaged):
    """The units battle b's shot of s at t on loop time lt hits besides t (beam or burst); True if an ally died."""
    u, armed_flat, radius, splash_kind, splash_radius = k.u, k.armed_flat, k.radius, k.splash_kind, k.splash_radius
    splash_width, splash_length, simple, loss_flat = k.splash_width, k.splash_length, k.simple_hits, k.loss_flat
    damage_flat, hits, max_hits, armor, n = k.damage_flat, k.hits, k.max_hits, k.armor, k.n
    sx, sy = at(x0[b, s], x[b, s], t_stop[b, s], lt), at(y0[b, s], y[b, s], t_stop[b, s], lt)
    tx, ty = at(x0[b, t], x[b, t], t_stop[b, t], lt), at(y0[b, t], y[b, t], t_stop[b, t], lt)
    ux, uy = tx - sx, ty - sy
    norm = np.sqrt(ux * ux + uy * uy)
    norm = norm if norm > EPS6 else EPS6
    ux, uy = ux / norm, uy / norm
    ally_died = False
    for j in range(u):
        if j == t or not alive[b, j] or not armed_flat[s * u + j]:
            continue
        px, py = at(x0[b, j], x[b, j], t_stop[b, j], lt), at(y0[b, j], y[b, j], t_stop[b, j], lt)
        r = radius[j]
        if splash_kind[s] == 2:
            dx, dy = px - sx, py - sy
            reach = splash_radius[s] + r
            inside = dx * dx + dy * dy <= reach * reach
        else:
            rx, ry = px - tx, py - ty
            inside = (
                abs(rx * ux + ry * uy) <= splash_width[s] / TWO + r
                and abs(rx * uy - ry * ux) <= splash_length[s] / TWO + r
            )
        if inside:
            _land(simple, u, b, s, j, loss_flat, damage_flat, hits, max_hits, armor, shield, health)
            damaged[b, j] = True
            if health[b, j] <= ZERO:
                alive[b, j] = False
                ally_died = ally_died or j < n
    return ally_died


@jit
def _shots(
    k,
    ai,
    live,
    target,
    ready,
    from_loop,
    x0,
    y0,
    x,
    y,
    t_stop,
    health,
    shield,
    seed,
    episode,
    step,
    alive,
    fire_loop,
    damaged,
):
    u, n, armed_flat, loop_t, reach2_flat, purpose = k.u, k.n, k.armed_flat, k.loop_t, k.reach2_flat, k.purpose
    simple, loss_flat, damage_flat, hits, max_hits = k.simple_hits, k.loss_flat, k.damage_flat, k.hits, k.max_hits
    armor, splash_kind = k.armor, k.splash_kind
    pending = np.empty(u, np.int64)
    tie = np.empty(u, np.int64)
    for b in range(live.shape[0]):
        n_events = 0
        for i in range(u):  # who fires when: the first loop ready, allowed and in reach
            pending[i] = NONE
            t = target[b, i]
            if not live[b, i] or t < 0 or not live[b, t] or not armed_flat[i * u + t]:
                continue
            lp = first_in_reach(
                loop_t, b, i, t, max(ready[b, i], from_loop[b, i]), reach2_flat[i * u + t], x0, y0, x, y, t_stop
            )
            if lp < LOOPS:
                pending[i] = np.int64(lp) << np.int64(24)
                n_events += 1
        if n_events == 0:
            continue
        h = rng.fold(seed[b], episode[b], step[b], purpose)
        for i in range(u):  # same-loop ties: a hash round per slot, top 24 bits
            tie[i] = np.int64(rng.mix(h ^ np.uint64(i)) >> np.uint64(40))
            if pending[i] < NONE:
                pending[i] |= tie[i]
        while True:  # the next shot in time (ties to the lower slot), lost if its shooter or target died
            s, key = -1, NONE
            for i in range(u):
                if pending[i] < key:
                    s, key = i, pending[i]
            if s < 0:
                break
            pending[s] = NONE
            t = max(target[b, s], 0)
            if not (alive[b, s] and alive[b, t]):
                continue
            loop = np.int32(key >> np.int64(24))
            _land(simple, u, b, s, t, loss_flat, damage_flat, hits, max_hits, armor, shield, health)
            fire_loop[b, s] = loop
            damaged[b, t] = True
            ally_died = False
            if splash_kind[s] > 0:
                ally_died = _splash(k, b, s, t, loop_t[loop], alive, x0, y0, x, y, t_stop, shield, health, damaged)
            if health[b, t] <= ZERO:
                alive[b, t] = False
                ally_died = ally_died or t < n
            if splash_kind[s] == 2:  # the burst spends the baneling
                alive[b, s] = False
                ally_died = ally_died or s < n
            if not ally_died:
                continue
            for me in range(n, u):  # enemies that lost their target and have not fired re-acquire
                tm = target[b, me]
                if tm < 0 or alive[b, tm] or not alive[b, me] or fire_loop[b, me] != LOOPS:
                    continue
                took, first = retarget(ai, b, me, loop, target, alive, ready, x0, y0, x, y, t_stop)
                if took:
                    pending[me] = (np.int64(first) << np.int64(24)) | tie[me]


def combat(k: Consts, st: SimState, sc: Scratch) -> None:
    """Fire in game-loop order, then heal (writes health, shield, energy, cooldown, alive, shot, damaged, target)."""
    cd = st.unit_cooldown
    ready = sc.ready  # the engine's ready_loop of this step's cooldowns (shared with the mid-step reaction)
    sc.damaged[:] = False
    fire_loop = np.full(cd.shape, LOOPS, np.int32)  # the loop each unit fired on
    alive = sc.live.copy()
    _shots(
        k.combat,
        k.enemy,
        sc.live,
        st.unit_target,
        ready,
        sc.from_loop,
        sc.x0,
        sc.y0,
        sc.x,
        sc.y,
        sc.t_stop,
        st.unit_health,
        st.unit_shield,
        st.env_seed,
        st.episode_index,
        st.step_count,
        alive,
        fire_loop,
        sc.damaged,
    )
    # a weapon that became ready after the last loop (cooldown in (7/16, 1/2]) fires at the next step's
    # loop 0 and keeps its negative remainder; a weapon ready earlier and not fired simply stays ready
    fired = fire_loop < LOOPS
    t_fire = np.where(fire_loop == ready, cd, fire_loop.astype(np.float32) * np.float32(LOOP_DT))
    left = cd - k.dt
    left *= left > -np.float32(LOOP_DT)
    st.unit_cooldown[:] = np.where(fired, t_fire + k.cooldown - k.dt, left)
    shot = fired
    tgt = st.unit_target
    if k.any_healer:
        shot = fired | _heal(k, st, sc, alive, k.b_off + np.maximum(tgt, 0))
    if sc.active.all():
        st.unit_shot[:] = (tgt + 1) * shot - 1
    else:  # done battles keep their last record
        np.copyto(st.unit_shot, (tgt + 1) * shot - 1, where=sc.active[:, None])
    died = sc.live & ~alive
    if died.any():
        st.unit_health[died] = 0.0
        st.unit_shield[died] = 0.0
        st.unit_alive &= ~died
        st.unit_target[died] = -1
        sc.live &= ~died


def _heal(k: Consts, st: SimState, sc: Scratch, alive: np.ndarray, flat: np.ndarray) -> np.ndarray:
    """Healers with energy heal a living target within reach on the end positions; [B, U] who healed."""
    safe = np.maximum(st.unit_target, 0)
    tx, ty = sc.x.reshape(-1)[flat], sc.y.reshape(-1)[flat]
    reach = k.reach_base + k.radius[safe] + EPS
    near = np.square(tx - sc.x) + np.square(ty - sc.y) <= reach * reach
    healing = alive & (st.unit_target >= 0) & alive.reshape(-1)[flat] & near & k.healer & (st.unit_energy > 0)
    if not healing.any():
        return healing
    room = k.health_max[safe] - st.unit_health.reshape(-1)[flat]
    amount = np.minimum(np.minimum(k.heal_step, st.unit_energy * k.heal_per_energy), room)
    amount = np.maximum(amount, 0.0) * healing
    st.unit_energy -= amount / np.maximum(k.heal_per_energy, np.float32(1e-6))
    got = np.bincount(flat.ravel(), amount.ravel(), minlength=flat.size).astype(np.float32)
    np.minimum(st.unit_health + got.reshape(st.unit_health.shape), k.health_max, out=st.unit_health)
    return healing
