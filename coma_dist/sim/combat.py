"""Attacks, healing and deaths, resolved simultaneously on the post-move positions.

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

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from coma_dist.sim.engine import Consts, Scratch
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
