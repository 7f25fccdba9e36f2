"""Attacks, healing and deaths: in game-loop order (``combat_ordered``) or all at once (``combat``).

Time-ordered (``time_resolution='loop'``, the default). Each armed unit fires at most once
per step (every cooldown is >= 0.5 s), at the first game loop (of 8) at which its weapon
is ready, it may act (``from_loop``: the enemy's mid-step acquisition) and its live target
is within reach on that loop's positions (``consts.positions_at_loops``). The shots of a
battle are then applied one by one in loop order, ties in an order drawn from the
counter-based hash of (seed + i, episode, step, unit); a shot is lost when its shooter or
its target died earlier in the step, so a unit killed earlier does not fire and two units
only trade kills if the shot order says so. A unit that fires reloads from the moment its
weapon was ready (or from the loop it came into reach), keeping the long-run rate exact.
Battles where the order cannot matter (no target can die this step, every shot on a target
lands alike, nothing splashes) skip the queue and apply their shots per target: the same bits,
without the per-round work, which only the remaining battles pay (on a compacted sub-batch).
By default (``kernels='numba'``) the event scan and the queue run as one compiled per-battle
loop (``kernels.ordered_shots``) on maps without splash; this code is its bit-exact reference.

Simultaneous (``time_resolution='step'``), the older rule, on the post-move positions:

A unit fires when it is alive, has a live target within its weapon reach (range +
both radii, edge to edge) and its weapon is ready. The cooldown is kept in seconds
and carries its fractional remainder: a weapon that became ready part-way through
the previous step fires now and reloads from that moment, so the long-run rate is
one attack per SC2 period even though we resolve once per 0.5 s step.

Damage per hit: d = base + attribute bonuses (tables.damage). Shields absorb first
(min(d, shield)); the rest loses armour with a 0.5 minimum: hp -= max(rest - armor,
0.5). Multi-hit weapons repeat this per hit. Hits on one target are applied in
attacker-slot order (exclusive cumulative sum), all against the start-of-step
shield, then summed; deaths are applied after every attack has landed, so two
units can kill each other in the same step.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from coma_dist.sim.consts import LOOP_DT, LOOPS, first_loop, path, positions_at_loops

if TYPE_CHECKING:
    from coma_dist.sim.consts import Consts, Scratch
    from coma_dist.sim.state import SimState

MIN_HP_DAMAGE = np.float32(0.5)  # SC2's minimum HP damage per hit after armour [U]
EPS = np.float32(1e-4)


def _exclusive_cumsum0(a: np.ndarray) -> np.ndarray:
    """Exclusive cumulative sum over axis 0 (numpy's cumsum on axis 0 is ~20x slower here)."""
    out = np.empty_like(a)
    out[0] = 0
    for i in range(1, a.shape[0]):
        np.add(out[i - 1], a[i - 1], out=out[i])
    return out


def _splash(k: Consts, sc: Scratch, fire_t: np.ndarray, tx: np.ndarray, ty: np.ndarray) -> np.ndarray:
    """[U, U, B] extra units each attack lands on: colossus beams and baneling bursts."""
    xt, yt = sc.x.T, sc.y.T  # [U, B]
    hittable = k.can_hit[:, :, None] & sc.live.T[None] & fire_t[:, None]
    r = k.radius[None, :, None]
    # suicide: everything within the burst radius of the attacker
    dx = xt[None] - xt[:, None]
    dy = yt[None] - yt[:, None]
    burst = dx * dx + dy * dy <= (k.splash_radius[:, None, None] + r) ** 2
    # line: a beam of length L (perpendicular to the shot) and width W centred on the target
    ux, uy = tx.T - xt, ty.T - yt
    norm = np.maximum(np.sqrt(ux * ux + uy * uy), np.float32(1e-6))
    ux, uy = (ux / norm)[:, None], (uy / norm)[:, None]
    rx = xt[None] - tx.T[:, None]
    ry = yt[None] - ty.T[:, None]
    along = np.abs(rx * ux + ry * uy)
    perp = np.abs(rx * uy - ry * ux)
    beam = (along <= k.splash_width[:, None, None] / 2 + r) & (perp <= k.splash_length[:, None, None] / 2 + r)
    kind = k.splash_kind[:, None, None]
    return ((kind == 1) & beam | (kind == 2) & burst) & hittable


def _matrix_damage(k: Consts, st: SimState, hitm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact per-hit shield/armour arithmetic for splash, hits ordered by attacker slot: (hp, shield loss)."""
    d = k.damage[:, :, None] * hitm  # [U(attacker), U(target), B] damage per hit
    raw = d * k.hits_f[:, None, None]
    before = _exclusive_cumsum0(raw)
    shield = np.ascontiguousarray(st.unit_shield.T)[None]
    armor = k.armor[None, :, None]
    hp_loss = np.zeros(shield.shape[1:], np.float32)
    for h in range(k.max_hits):
        absorbed = np.clip(shield - (before + h * d), 0.0, d)
        rest = d - absorbed
        hit = np.maximum(rest - armor, MIN_HP_DAMAGE) * (rest > 0)
        if h:
            hit *= (k.hits > h)[:, None, None]
        hp_loss += hit.sum(0)
    return hp_loss.T, np.minimum(st.unit_shield, raw.sum(0).T)


def _single_target_damage(
    k: Consts, st: SimState, fire: np.ndarray, safe: np.ndarray, flat: np.ndarray, dmg: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The same arithmetic when every attack has one target: pairwise work only for the ordering."""
    raw = dmg * k.hits_f * fire  # [B, U] raw damage of each attack
    onehot = (np.ascontiguousarray(safe.T)[:, None] == k.slots[None, :, None]) & np.ascontiguousarray(fire.T)[:, None]
    landed = onehot * np.ascontiguousarray(raw.T)[:, None]  # [U(attacker), U(target), B]
    before_t = _exclusive_cumsum0(landed)
    before = (before_t * onehot).sum(1).T  # raw damage on my target from lower slots
    shield = st.unit_shield.reshape(-1)[flat]  # the target's start-of-step shield
    armor = k.armor[safe]
    per = np.zeros_like(raw)
    for h in range(k.max_hits):
        absorbed = np.minimum(np.maximum(shield - (before + h * dmg), 0.0), dmg)
        rest = dmg - absorbed
        hit = np.maximum(rest - armor, MIN_HP_DAMAGE) * (rest > 0)
        per += hit * (k.hits > h) if h else hit
    per *= fire
    size = flat.size
    loss = np.bincount(flat.ravel(), per.ravel(), minlength=size).astype(np.float32).reshape(flat.shape)
    total = np.bincount(flat.ravel(), raw.ravel(), minlength=size).astype(np.float32).reshape(flat.shape)
    return loss, np.minimum(st.unit_shield, total)


def combat(k: Consts, st: SimState, sc: Scratch) -> None:
    """Fire ready weapons, heal, apply damage and deaths (writes health, shield, energy, cooldown, alive)."""
    tgt = st.unit_target
    safe = np.maximum(tgt, 0)
    flat = k.b_off + safe
    tx, ty = sc.x.reshape(-1)[flat], sc.y.reshape(-1)[flat]
    dx, dy = tx - sc.x, ty - sc.y
    reach = k.reach_base + k.radius[safe] + EPS
    engaged = sc.live & (tgt >= 0) & sc.live.reshape(-1)[flat] & (dx * dx + dy * dy <= reach * reach)
    cd = np.maximum(st.unit_cooldown, 0.0) - k.dt
    dmg = k.damage_flat[k.slot_off + safe]  # [B, U] damage per hit against the own target
    fire = engaged & (cd <= EPS) & (dmg > 0)
    st.unit_cooldown[:] = (cd + k.cooldown) * fire + np.maximum(cd, 0.0) * ~fire

    if k.any_splash:
        fire_t = np.ascontiguousarray(fire.T)
        hitm = (np.ascontiguousarray(safe.T)[:, None] == k.slots[None, :, None]) & fire_t[:, None]
        hitm |= _splash(k, sc, fire_t, tx, ty)
        hp_loss, sh_loss = _matrix_damage(k, st, hitm)
        st.unit_shield -= sh_loss
        sc.damaged[:] = (hp_loss + sh_loss) > 0
    elif k.matrix_damage:
        hp_loss, sh_loss = _single_target_damage(k, st, fire, safe, flat, dmg)
        st.unit_shield -= sh_loss
        sc.damaged[:] = (hp_loss + sh_loss) > 0
    else:  # no shields and no splash: order does not matter, scatter-add per target
        per = (k.hits_f * np.maximum(dmg - k.armor[safe], MIN_HP_DAMAGE)) * fire
        hp_loss = np.bincount(flat.ravel(), per.ravel(), minlength=flat.size).astype(np.float32)
        hp_loss = hp_loss.reshape(flat.shape)
        sc.damaged[:] = hp_loss > 0

    health = st.unit_health - hp_loss
    died = sc.live & (health <= 0)
    if k.any_suicide:
        died |= fire & (k.splash_kind == 2)
    shot = fire
    if k.any_healer:
        healing = engaged & k.healer & (st.unit_energy > 0)
        if healing.any():
            room = k.health_max[safe] - st.unit_health.reshape(-1)[flat]
            amount = np.minimum(np.minimum(k.heal_step, st.unit_energy * k.heal_per_energy), room)
            amount = np.maximum(amount, 0.0) * healing
            st.unit_energy -= amount / np.maximum(k.heal_per_energy, np.float32(1e-6))
            got = np.bincount(flat.ravel(), amount.ravel(), minlength=flat.size).astype(np.float32)
            health = np.minimum(health + got.reshape(health.shape), k.health_max)
            shot = fire | healing
    st.unit_health[:] = health * ~died
    if sc.active.all():
        st.unit_shot[:] = (tgt + 1) * shot - 1
    else:  # done battles keep their last record
        np.copyto(st.unit_shot, (tgt + 1) * shot - 1, where=sc.active[:, None])
    if died.any():
        st.unit_shield[died] = 0.0
        st.unit_alive &= ~died
        st.unit_target[died] = -1
        sc.live &= ~died


Retarget = Callable[..., tuple[np.ndarray, np.ndarray]]
TieBits = Callable[[np.ndarray], np.ndarray]
Shots = Callable[..., np.ndarray]
NONE = np.int64(LOOPS) << np.int64(24)  # event key of a unit that does not fire this step


def _fire_events(k: Consts, st: SimState, sc: Scratch, ready: np.ndarray) -> tuple[np.ndarray, ...]:
    """Who fires this step: flat unit indices [E], their targets' flat indices [E], first fire loops [E], pairs [E].

    Only units with a live, damageable target and a weapon ready inside the step are tracked over
    the loops ([L, K] work on gathered paths), so idle and reloading units cost nothing.
    """
    tgt = st.unit_target
    safe = np.maximum(tgt, 0)
    flat = k.b_off + safe
    pair = k.slot_off + safe  # (shooter, target) pair index of the per-pair tables
    start = np.maximum(ready, sc.from_loop)
    armed = sc.live & (tgt >= 0)
    armed &= sc.live.reshape(-1)[flat]
    armed &= k.armed_flat[pair]
    armed &= start < LOOPS
    f = armed.ravel().nonzero()[0]
    if f.size == 0:
        return f, f, f.astype(np.int32), f
    ft = flat.reshape(-1)[f]
    pf = pair.reshape(-1)[f]
    xs, ys = path(k, sc, np.concatenate([f, ft]))  # [L, 2K]: shooters, then their targets
    e = f.size
    d2 = np.square(xs[:, e:] - xs[:, :e])
    d2 += np.square(ys[:, e:] - ys[:, :e])
    loop = first_loop((d2 <= k.reach2_flat[pf]) & (k.loop_col >= start.reshape(-1)[f]))
    now = loop < LOOPS
    return f[now], ft[now], loop[now], pf[now]


def _hard_battles(k: Consts, st: SimState, f: np.ndarray, ft: np.ndarray, pf: np.ndarray) -> np.ndarray:
    """[B] battles whose shots must land one by one in time order.

    Order matters only where a target may die (the shots after it are lost, enemies re-target),
    where one target takes shots that land differently (shield / rounding order) or a shot
    splashes; elsewhere every shot lands and the order of equal hits cannot change the result.
    """
    size = st.unit_health.size
    bound = np.bincount(ft, k.worst_flat[pf], minlength=size)  # most HP each target can lose this step (float64)
    risky = bound[ft] * (1 + 1e-5) + 1e-2 >= st.unit_health.reshape(-1)[ft]
    if not k.uniform_shots:  # same-target shots must share one signature (damage row and hits)
        s = k.slot_of[f]
        sig = k.shot_sig[s]
        risky |= sig * np.bincount(ft, minlength=size)[ft] != np.bincount(ft, sig, minlength=size)[ft]
    if k.any_splash:
        risky |= k.splash_kind[k.slot_of[f]] > 0
    hard = np.zeros(st.unit_health.shape[0], bool)
    hard[f[risky] // k.u] = True
    return hard


def _land(k: Consts, st: SimState, sc: Scratch, f: np.ndarray, ft: np.ndarray, pf: np.ndarray) -> None:
    """Shots that commute (no target dies, equal hits per target): each target takes its hits in a few rounds."""
    size = st.unit_health.size
    count = np.bincount(ft, minlength=size)
    t = count.nonzero()[0]
    c = count[t]
    shot = np.empty(size, np.int64)
    shot[ft] = pf  # any one of the target's shots (its pair): they all land alike
    pair = shot[t]
    if not k.simple_hits:
        d, hits, armor = k.damage_flat[pair], k.hits[pair // k.u], k.armor[k.slot_of[t]]
    health, shield = st.unit_health.reshape(-1), st.unit_shield.reshape(-1)
    if k.simple_hits:
        loss = k.loss_flat[pair]
        for r in range(int(c.max())):
            if r:
                more = c > r
                t, loss, c = t[more], loss[more], c[more]
            health[t] = health[t] - loss
    else:
        for r in range(int(c.max())):
            if r:
                more = c > r
                t, d, hits, armor, c = t[more], d[more], hits[more], armor[more], c[more]
            shield[t], health[t] = _apply_hits(k, d, hits, armor, shield[t], health[t])
    sc.damaged.reshape(-1)[ft] = True


def _apply_hits(k: Consts, d: np.ndarray, hits: np.ndarray, armor: np.ndarray, shield: np.ndarray,
                health: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One attack's per-hit arithmetic (shield first, then armour with the 0.5 minimum): new (shield, health)."""
    for h in range(k.max_hits):
        on = d if h == 0 else d * (hits > h)
        absorbed = np.minimum(shield, on)
        rest = on - absorbed
        shield = shield - absorbed
        health = health - np.maximum(rest - armor, MIN_HP_DAMAGE) * (rest > 0)
    return shield, health


def combat_ordered(k: Consts, st: SimState, sc: Scratch, tie_bits: TieBits, retarget: Retarget,
                   shots: Shots | None = None) -> None:
    """Fire in game-loop order, then heal (writes health, shield, energy, cooldown, alive, shot, damaged, target).

    ``tie_bits(rows)`` gives the [R, U] same-loop tie bits of battles ``rows`` (drawn only for the
    battles that need the ordered queue). ``retarget`` is the enemy AI's re-acquisition after a kill
    (enemy_ai.enemy_retarget bound to the consts), called on the queue's sub-batch. ``shots``, when
    given (kernels.ordered_shots), does the event scan and the queue in one compiled pass instead.
    """
    cd = st.unit_cooldown
    ready = sc.ready  # the engine's ready_loop of this step's cooldowns (shared with the mid-step reaction)
    sc.damaged[:] = False
    fire_loop = np.full(cd.shape, LOOPS, np.int32)  # the loop each unit fired on
    alive = (shots(k, st, sc, fire_loop) if shots is not None
             else _numpy_shots(k, st, sc, fire_loop, tie_bits, retarget))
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
    if alive is not sc.live:
        died = sc.live & ~alive
        if died.any():
            st.unit_health[died] = 0.0
            st.unit_shield[died] = 0.0
            st.unit_alive &= ~died
            st.unit_target[died] = -1
            sc.live &= ~died


def _numpy_shots(k: Consts, st: SimState, sc: Scratch, fire_loop: np.ndarray, tie_bits: TieBits,
                 retarget: Retarget) -> np.ndarray:
    """The step's shots as whole-array work: events, the commuting battles in bulk, the rest through the queue.

    Writes health, shield, target, ``fire_loop`` and sc.damaged; returns the alive flags after the
    shots (sc.live itself when nobody can have died).
    """
    ready = sc.ready
    f, ft, loop, pf = _fire_events(k, st, sc, ready)
    alive = sc.live
    if f.size:
        hard = _hard_battles(k, st, f, ft, pf)
        ordered = hard[f // k.u]
        if not ordered.any():
            _land(k, st, sc, f, ft, pf)
            fire_loop.reshape(-1)[f] = loop
        else:
            easy = ~ordered
            if easy.any():
                _land(k, st, sc, f[easy], ft[easy], pf[easy])
                fire_loop.reshape(-1)[f[easy]] = loop[easy]
            alive = sc.live.copy()
            _queue(k, st, sc, hard.nonzero()[0], f[ordered], loop[ordered], tie_bits, retarget, alive, fire_loop,
                   ready)
    return alive


class _Queue:
    """The sub-batch of battles whose shots are applied one by one: copies of their [R, U] state."""

    def __init__(self, k: Consts, st: SimState, sc: Scratch, rows: np.ndarray, alive: np.ndarray,
                 ready: np.ndarray) -> None:
        self.k, self.sc, self.rows = k, sc, rows
        self.health, self.shield = st.unit_health[rows], st.unit_shield[rows]
        self.target, self.ready, self.alive = st.unit_target[rows], ready[rows], alive[rows]
        self.damaged = np.zeros(self.alive.shape, bool)  # splash hits (a shot's own target is marked at the end)
        self.fire_loop = np.full(self.alive.shape, LOOPS, np.int32)
        self.boff = np.arange(rows.size, dtype=np.int64) * k.u
        self._xy: tuple[np.ndarray, np.ndarray] | None = None

    def loops_xy(self) -> tuple[np.ndarray, np.ndarray]:
        """[L, R, U] positions at each loop, built on first use (only splash and re-targeting need them)."""
        if self._xy is None:
            self._xy = positions_at_loops(self.k, self.sc, self.rows)
        return self._xy


def _queue(k: Consts, st: SimState, sc: Scratch, rows: np.ndarray, f: np.ndarray, loop: np.ndarray,
           tie_bits: TieBits, retarget: Retarget, alive: np.ndarray, fire_loop: np.ndarray, ready: np.ndarray) -> None:
    """Run battles ``rows``' shots (flat f, loops) through the ordered queue and write their results back."""
    u = k.u
    local = np.zeros(st.unit_health.shape[0], np.int64)
    local[rows] = np.arange(rows.size)
    lf = local[f // u] * u + k.slot_of[f]
    tie = (tie_bits(rows) >> np.uint64(40)).astype(np.int64)
    pending = np.full((rows.size, u), NONE, np.int64)
    pending.reshape(-1)[lf] = (loop.astype(np.int64) << np.int64(24)) | tie.reshape(-1)[lf]
    q = _Queue(k, st, sc, rows, alive, ready)
    (_resolve if k.any_splash else _resolve_bulk)(k, q, pending, tie, retarget)
    fired = q.fire_loop < LOOPS  # every landed shot damages its target (targets of fired units do not change)
    q.damaged.reshape(-1)[(q.boff[:, None] + np.maximum(q.target, 0))[fired]] = True
    st.unit_health[rows], st.unit_shield[rows], st.unit_target[rows] = q.health, q.shield, q.target
    sc.damaged[rows], alive[rows], fire_loop[rows] = q.damaged, q.alive, q.fire_loop


def _resolve(k: Consts, q: _Queue, pending: np.ndarray, tie: np.ndarray, retarget: Retarget) -> None:
    """Apply each battle's next shot in time, one per battle per round, until none is left.

    ``pending`` [R, U] = loop << 24 | tie bits, so the smallest pending key is the next shot.
    When an ally dies, the enemies that were shooting it and have not fired re-acquire and
    their pending keys move to the new target's fire loop (after the kill's loop), before
    the next round, so the queue stays in time order.
    """
    pend_f = pending.reshape(-1)
    while True:
        s = pending.argmin(1)
        fs = q.boff + s
        kb = pend_f[fs]
        now = kb < NONE
        if not now.any():
            return
        pend_f[fs] = NONE
        loop = (kb >> np.int64(24)).astype(np.int32)
        ally_died = _shoot(k, q, s, fs, now, loop)
        if ally_died.any():
            _after_kill(k, q, ally_died.nonzero()[0], loop, tie, pending, retarget)


_NO_KILL = np.int64(1) << np.int64(62)  # order key above every shot's: the battle has no kill this round


def _resolve_bulk(k: Consts, q: _Queue, pending: np.ndarray, tie: np.ndarray, retarget: Retarget) -> None:
    """``_resolve`` without splash: each round applies every battle's shots up to its first kill at once.

    Between two kills nothing dies, so every shot lands and shots on different targets do not
    interact; only each target's own hits must be applied in time order. A round sorts the
    pending shots by (target, time), runs each target's hits in that order (the same float32
    arithmetic as one shot at a time), finds each battle's first kill and applies the shots up
    to it; the kill then re-targets enemies as in ``_resolve``. Rounds: kills + 1, not shots.
    """
    u = k.u
    pend_f, alive_f, target_f = pending.reshape(-1), q.alive.reshape(-1), q.target.reshape(-1)
    health, shield, fire_f = q.health.reshape(-1), q.shield.reshape(-1), q.fire_loop.reshape(-1)
    n_rows = q.boff.size
    while True:
        idx = (pend_f < NONE).nonzero()[0]
        if idx.size == 0:
            return
        slot = k.slot_of[idx]
        order = pend_f[idx] * u + slot  # argmin's order: time, then the lower slot
        tf = idx - slot + np.maximum(target_f[idx], 0)
        go = alive_f[idx] & alive_f[tf]  # shooter and target live (nothing dies before the first kill)
        g = go.nonzero()[0]
        if g.size == 0:
            pend_f[idx] = NONE  # only lost shots are left, and no kill can re-target anyone
            return
        gi, gt, go_key = idx[g], tf[g], order[g]
        by = (gt * (np.int64(1) << np.int64(34)) + go_key).argsort()  # by target, then in time order
        gi, gt, go_key = gi[by], gt[by], go_key[by]
        first = np.empty(gi.size, bool)
        first[0] = False
        np.not_equal(gt[1:], gt[:-1], out=first[1:])
        seg = np.add.accumulate(first, dtype=np.intp)  # each shot's target row
        first[0] = True
        starts = first.nonzero()[0]
        pos = np.arange(gi.size) - starts[seg]  # its place in that target's time order
        n_t = starts.size
        depth = int(pos.max()) + 1  # most hits on one target
        s, ts = k.slot_of[gi], k.slot_of[gt]
        if k.simple_hits:  # health after each of a target's hits: one sequential subtract along a row
            run = np.zeros((n_t, depth + 1), np.float32)
            run[:, 0] = health[gt[starts]]
            run[seg, pos + 1] = k.loss_flat[s * u + ts]
            np.subtract.accumulate(run, axis=1, out=run)
            run_sh = None
        else:  # per-hit shield arithmetic, one column of every target's hits at a time (zero pads are no-ops)
            d = np.zeros((n_t, depth), np.float32)
            hits = np.zeros((n_t, depth), k.hits.dtype)
            d[seg, pos] = k.damage_flat[k.slot_off[s] + ts]
            hits[seg, pos] = k.hits[s]
            armor = k.armor[ts[starts]]
            run = np.empty((n_t, depth + 1), np.float32)
            run_sh = np.empty((n_t, depth + 1), np.float32)
            run[:, 0], run_sh[:, 0] = health[gt[starts]], shield[gt[starts]]
            for j in range(depth):
                run_sh[:, j + 1], run[:, j + 1] = _apply_hits(k, d[:, j], hits[:, j], armor, run_sh[:, j], run[:, j])
        after = run[seg, pos + 1]
        kill = after <= 0
        kill &= (pos == 0) | (run[seg, pos] > 0)  # the target's first fatal hit (health never rises)
        kills = kill.nonzero()[0]
        cut = np.full(n_rows, _NO_KILL, np.int64)  # each battle's first kill: its shots up to it land
        if kills.size:
            np.minimum.at(cut, gi[kills] // u, go_key[kills])
        land = go_key <= cut[gi // u]
        n_land = np.bincount(seg, land, minlength=n_t).astype(np.int64)
        health[gt[starts]] = run[np.arange(n_t), n_land]
        if run_sh is not None:
            shield[gt[starts]] = run_sh[np.arange(n_t), n_land]
        fire_f[gi[land]] = ((go_key[land] // u) >> np.int64(24)).astype(np.int32)
        pend_f[idx[order <= cut[idx // u]]] = NONE
        if not kills.size:
            return  # every pending shot landed
        fatal = kills[go_key[kills] == cut[gi[kills] // u]]  # one per battle with a kill
        dead = gt[fatal]
        alive_f[dead] = False
        ally = k.slot_of[dead] < k.n  # enemies re-acquire only when an ally dies
        if ally.any():
            rows = gi[fatal[ally]] // u
            loop = np.zeros(n_rows, np.int32)
            loop[rows] = (cut[rows] // u) >> np.int64(24)
            _after_kill(k, q, rows, loop, tie, pending, retarget)


def _shoot(k: Consts, q: _Queue, s: np.ndarray, fs: np.ndarray, now: np.ndarray, loop: np.ndarray) -> np.ndarray:
    """One shot per battle where ``now``: shooter s[b] at its target, if both still live; [R] an ally died."""
    health, shield = q.health.reshape(-1), q.shield.reshape(-1)
    alive = q.alive
    alive_f = alive.reshape(-1)
    t = np.maximum(q.target.reshape(-1)[fs], 0)
    ft = q.boff + t
    go = now & alive_f[fs] & alive_f[ft]
    if k.any_splash and (go & (k.splash_kind[s] > 0)).any():
        xl, yl = q.loops_xy()
        hit = _splash_hits(k, xl, yl, s, t, loop % LOOPS, alive) & go[:, None]
        d = k.damage[s] * hit  # [R, U]
        new_shield, new_health = _apply_hits(k, d, k.hits[s][:, None], k.armor[None], q.shield, q.health)
        q.shield[:], q.health[:] = new_shield, new_health
        q.damaged |= d > 0
        killed = alive & (new_health <= 0)
        ally_died = killed[:, : k.n].any(1)
        alive &= ~killed
    else:
        if k.simple_hits:
            new_health = health[ft] - np.maximum(k.damage_flat[k.slot_off[s] + t] - k.armor[t], MIN_HP_DAMAGE) * go
        else:
            new_shield, new_health = _apply_hits(k, k.damage[s, t] * go, k.hits[s], k.armor[t], shield[ft], health[ft])
            shield[ft] = new_shield
        health[ft] = new_health
        dead = go & (new_health <= 0)
        alive_f[ft[dead]] = False
        ally_died = dead & (t < k.n)  # enemies re-acquire only when an ally dies
    if k.any_suicide:
        spent = go & (k.splash_kind[s] == 2)
        alive_f[fs] &= ~spent
        ally_died |= spent & (s < k.n)
    q.fire_loop.reshape(-1)[fs[go]] = loop[go]
    return ally_died


def _after_kill(k: Consts, q: _Queue, rows: np.ndarray, loop: np.ndarray, tie: np.ndarray, pending: np.ndarray,
                retarget: Retarget) -> None:
    """Enemies in ``rows`` whose target just died and that have not fired re-acquire; their shots move."""
    tgt = q.target[rows, k.n :]
    gone = ~q.alive.reshape(-1)[q.boff[rows, None] + np.maximum(tgt, 0)]
    lost = (tgt >= 0) & gone & q.alive[rows, k.n :] & (q.fire_loop[rows, k.n :] == LOOPS)
    ri, e = np.nonzero(lost)
    if ri.size == 0:
        return
    b = rows[ri]
    xl, yl = q.loops_xy()
    took, first = retarget(q.target, q.ready, q.alive, xl, yl, b, e, loop[b])
    b, u = b[took], e[took] + k.n
    pending[b, u] = (first[took].astype(np.int64) << np.int64(24)) | tie[b, u]


def _splash_hits(k: Consts, xl: np.ndarray, yl: np.ndarray, s: np.ndarray, t: np.ndarray, at: np.ndarray,
                 alive: np.ndarray) -> np.ndarray:
    """[B, U] units hit by battle b's attack of unit s[b] on t[b] at loop at[b] (the target and its splash)."""
    b = np.arange(s.size)
    x, y = xl[at, b], yl[at, b]  # [B, U] everyone's position on the shot's loop
    sx, sy, tx, ty = x[b, s], y[b, s], x[b, t], y[b, t]
    r = k.radius[None]
    kind = k.splash_kind[s][:, None]
    burst = np.square(x - sx[:, None]) + np.square(y - sy[:, None]) <= np.square(k.splash_radius[s][:, None] + r)
    ux, uy = tx - sx, ty - sy
    norm = np.maximum(np.sqrt(ux * ux + uy * uy), np.float32(1e-6))
    ux, uy = (ux / norm)[:, None], (uy / norm)[:, None]
    rx, ry = x - tx[:, None], y - ty[:, None]
    along, perp = np.abs(rx * ux + ry * uy), np.abs(rx * uy - ry * ux)
    beam = (along <= k.splash_width[s][:, None] / 2 + r) & (perp <= k.splash_length[s][:, None] / 2 + r)
    hit = ((kind == 1) & beam | (kind == 2) & burst) & k.can_hit[s] & alive
    hit[b, t] = True
    return hit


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
