"""What the step phases share: time constants, the static arrays (``Consts``) and the per-step scratch.

The engine imports the phases and this module; the phases import only this module and
``state``, so the engine sits above its phases and nothing imports it back.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np

from coma_dist.sim.maps import Scenario
from coma_dist.sim.tables import UnitTables

DT = 0.5  # normal game-seconds per agent step (SMAC step_mul 8 at 16 loops per second)
LOOPS = 8  # game loops per agent step
LOOP_DT = DT / LOOPS  # seconds per game loop (1/16)
SHIELD_DELAY, SHIELD_RATE = 10.0, 2.0  # seconds unhurt before regeneration; shield per second
ENERGY_RATE = 0.5625  # energy per second


def positions_at_loops(
    k: SimpleNamespace, sc: Scratch, rows: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """[L, B, U] x and y at each game loop of the step (straight walk at full speed, then standing).

    ``rows``: only these battles ([L, R, U]). A unit that does not walk (t_stop 0) but was
    pushed by separation is at its end position from loop 1 on.
    """
    pick = (lambda a: a) if rows is None else (lambda a: a[rows])
    x0, y0 = pick(sc.x0), pick(sc.y0)
    frac = k.loop_t / np.maximum(pick(sc.t_stop), np.float32(1e-9))
    np.minimum(frac, 1.0, out=frac)
    xl = pick(sc.x) - x0
    xl = xl * frac
    xl += x0
    yl = pick(sc.y) - y0
    yl = yl * frac
    yl += y0
    return xl, yl


def track(k: SimpleNamespace, start: np.ndarray, end: np.ndarray, t_stop: np.ndarray) -> np.ndarray:
    """[L, ...] one coordinate at each loop for gathered units: ``positions_at_loops`` without the [L] gathers."""
    loop_t = k.loop_t_col if start.ndim == 1 else k.loop_t.reshape(-1, *([1] * start.ndim))
    frac = loop_t / np.maximum(t_stop, np.float32(1e-9))
    np.minimum(frac, 1.0, out=frac)
    frac *= end - start
    frac += start
    return frac


def path(k: SimpleNamespace, sc: Scratch, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """[L, K] x and y at each loop of the flat unit indices ``f`` [K] (``positions_at_loops`` for a few units).

    ``track``'s arithmetic with the walked fraction computed once for both coordinates.
    """
    frac = k.loop_t_col / np.maximum(sc.t_stop.reshape(-1)[f], np.float32(1e-9))
    np.minimum(frac, 1.0, out=frac)
    x0, y0 = sc.x0.reshape(-1)[f], sc.y0.reshape(-1)[f]
    xs = frac * (sc.x.reshape(-1)[f] - x0)
    xs += x0
    frac *= sc.y.reshape(-1)[f] - y0
    frac += y0
    return xs, frac


def ready_loop(cooldown: np.ndarray) -> np.ndarray:
    """int32 first game loop of the step at which a weapon with this many seconds of cooldown left is ready."""
    return np.ceil(np.maximum(cooldown, 0.0) * np.float32(1 / LOOP_DT) - np.float32(1e-3)).astype(np.int32)


_LOOP_IDX = np.arange(LOOPS, dtype=np.int32)


def first_loop(ok: np.ndarray) -> np.ndarray:
    """[...] int32 index of the first loop where ``ok`` [L, ...] holds, LOOPS where it never does."""
    return np.where(ok, _LOOP_IDX.reshape(-1, *([1] * (ok.ndim - 1))), np.int32(LOOPS)).min(0)



@dataclass
class Scratch:
    """Per-step working arrays shared by the phases (contiguous x / y: see movement.py)."""

    active: np.ndarray  # [B] battle was live at the start of the step
    alive0: np.ndarray  # [B, U] alive at the start of the step
    live: np.ndarray  # [B, U] alive and in a live battle (updated on deaths)
    x: np.ndarray  # [B, U] current x
    y: np.ndarray  # [B, U] current y
    gx: np.ndarray  # [B, U] goal x
    gy: np.ndarray  # [B, U] goal y
    stop: np.ndarray  # [B, U] stop this far from the goal (weapon reach for a target)
    moving: np.ndarray  # [B, U] the unit moves this step
    anchored: np.ndarray  # [B, U] stands at its weapon reach this step (not pushed by separation)
    damaged: np.ndarray  # [B, U] took damage this step (resets the shield delay)
    # time inside the step ('loop' resolution; movement.py, enemy_ai.py, combat.py)
    x0: np.ndarray  # [B, U] x at the start of the step
    y0: np.ndarray  # [B, U] y at the start of the step
    t_stop: np.ndarray  # [B, U] seconds into the step at which the unit stops moving (0: it does not move)
    from_loop: np.ndarray  # [B, U] int32, first loop at which the unit may fire at its target
    near: np.ndarray  # [B, m] bool, the enemy may react inside the step (an ally attacks it or may come in scan)
    ready: np.ndarray | None = None  # [B, U] int32 ``ready_loop`` of the step's cooldowns (midstep and combat share it)


def make_consts(t: UnitTables, sc: Scenario, n_envs: int) -> SimpleNamespace:
    """Static arrays the phases read: gathered once so the step never branches on unit type."""
    n, m, u = t.n_agents, t.n_enemies, t.n_agents + t.n_enemies
    f32 = np.float32
    ground = ~t.flying
    mobile = t.speed > 0
    same_plane = (ground[:, None] == ground[None, :]) & ~np.eye(u, dtype=bool)
    sep_w = same_plane * mobile[:, None] * np.where(mobile[None, :], 0.5, 1.0)
    step_len = np.minimum(t.speed * DT, 2.0).astype(f32)
    healer = t.healer
    for e in range(n, u):  # an enemy healer keeps pace with its slowest team-mate
        mates = [j for j in range(n, u) if not healer[j] and j != e]
        if healer[e] and mates:
            step_len[e] = min(step_len[e], min(t.speed[j] for j in mates) * DT)
    pi, pj = np.nonzero(np.triu(sep_w + sep_w.T > 0, 1))  # same-plane pairs i < j with a mobile unit
    rs = (t.radius[pi] + t.radius[pj]).astype(f32)
    matrix = bool((t.shield_max > 0).any() or (t.splash_kind > 0).any())
    grid = t.pathable
    armed = t.damage.max(1) > 0
    # shots that land identically on any target (same damage row and hits): such shots commute
    sig_key = [tuple(t.damage[i].tolist()) + (int(t.hits[i]),) for i in range(u)]
    shot_sig = np.array([sig_key.index(key) for key in sig_key], dtype=np.int64)
    if (t.cooldown[armed] < DT).any():  # the loop resolution fires each weapon at most once per step
        fast = sorted({t.unit_names[i] for i in np.flatnonzero(armed & (t.cooldown < DT))})
        raise ValueError(f"weapon cooldown must be >= {DT} s (one agent step); too fast: {', '.join(fast)}")
    # (enemy, ally) and (enemy, enemy) tables: the kernels read the [m, n] arrays, numpy phases broadcast views of them
    loop_t = np.arange(LOOPS, dtype=f32) * f32(LOOP_DT)  # [L] seconds into the step
    reach_em = (t.attack_range[n:, None] + t.radius[n:, None] + t.radius[None, :n]).astype(f32)
    scan_em = (t.scan_range[n:, None] + t.radius[None, :n]).astype(f32)
    scan_ee = (t.scan_range[n:, None] + t.radius[None, n:]).astype(f32)
    can_hit_em = t.damage[n:, :n] > 0
    healer_key = np.where(healer[:n], 0.0, 1e4).astype(f32)  # [n] healers first in the acquisition order
    heal_mask_em = np.ascontiguousarray(t.heal_mask[n:, n:])
    k = SimpleNamespace(
        n=n, m=m, u=u, dt=f32(DT),
        loop_t=loop_t[:, None, None], loop_t_flat=loop_t,  # [L, 1, 1] and [L] seconds
        loop_idx=np.arange(LOOPS, dtype=np.int32)[:, None, None],
        loop_col=np.arange(LOOPS, dtype=np.int32)[:, None],  # [L, 1] for flat [L, K] work
        loop_t_col=loop_t[:, None],
        slot_of=np.tile(np.arange(u, dtype=np.int64), n_envs),  # [B * U] slot of a flat unit index
        shot_sig=shot_sig, uniform_shots=len(set(shot_sig[armed].tolist())) <= 1,
        # no shields and single hits: a shot's HP loss is max(damage - armour, 0.5), no per-hit shield rule
        simple_hits=bool(not (t.shield_max > 0).any() and int(t.hits.max()) <= 1),
        react_slack=f32(step_len[n:].max(initial=0) + step_len[:n].max(initial=0) + 1e-3),  # closing speed per step
        inv_speed_s=np.where(step_len > 0, f32(DT) / np.maximum(step_len, f32(1e-9)), 0).astype(f32),  # s per unit
        b_off=(np.arange(n_envs, dtype=np.int64) * u)[:, None],
        slots=np.arange(u),
        enemy_slots=np.arange(n, u, dtype=np.int32),
        radius=t.radius, health_max=t.health_max, armor=t.armor, cooldown=t.cooldown, healer=healer,
        damage=t.damage, hits=t.hits, hits_f=t.hits.astype(f32), max_hits=int(t.hits.max()),
        reach_base=(t.attack_range + t.radius).astype(f32),
        reach_ea=reach_em[:, :, None], reach_ea_em=reach_em,
        scan_reach=scan_em[:, :, None], scan_reach_em=scan_em,
        scan_reach_ae=np.ascontiguousarray(scan_em.T),  # [n, m]
        can_hit_ae=np.ascontiguousarray(can_hit_em.T), ally_col=np.arange(n, dtype=np.int32)[:, None],
        scan_reach_ee=scan_ee[:, :, None], scan_reach_ee2=np.square(scan_ee),
        can_hit_ea=can_hit_em[:, :, None], can_hit_em=can_hit_em, can_hit=t.damage > 0,
        all_hit_ea=bool(can_hit_em.all()), ally_slots=np.arange(n, dtype=np.int32),
        all_enemies_armed=bool((t.damage[n:].max(1) > 0).all()),
        damage_flat=t.damage.reshape(-1), slot_off=np.arange(u) * u,
        healer_key=healer_key[None, :, None], healer_key_flat=healer_key,
        heal_mask_ee=heal_mask_em[:, :, None], heal_mask_em=heal_mask_em,
        index_bits=max(1, math.ceil(math.log2(max(n, m, 2)))),
        ally_w=(np.arange(u) < n).astype(f32), enemy_w=(np.arange(u) >= n).astype(f32),
        ally_fighter_w=((np.arange(u) < n) & ~healer).astype(f32),
        enemy_fighter_w=((np.arange(u) >= n) & ~healer).astype(f32),
        enemy_armed=t.damage[n:].max(1) > 0,
        ally_healers=bool(healer[:n].any()), enemy_healers=bool(healer[n:].any()),
        any_healer=bool(healer.any()), healer_rules=bool(healer.any()),
        heal_step=(t.heal_rate * DT).astype(f32), heal_per_energy=t.heal_per_energy,
        attack_offset=np.where(healer[:n], 0, n).astype(np.int64),
        attack_point=np.array(sc.attack_point or (0.0, 0.0), dtype=f32),
        has_attack_point=sc.attack_point is not None,
        step_len=step_len, ground=ground,
        width=grid.shape[1], x_max=f32(t.map_size[0] - 1e-3), y_max=f32(t.map_size[1] - 1e-3),
        pathable_flat=grid.reshape(-1), any_blocked=bool((~grid).any()) and bool(ground.any()),
        pair_i=pi, pair_j=pj, n_pairs=len(pi), pair_rs=rs, pair_rs2=(rs * rs)[:, None],
        pair_wi=sep_w[pi, pj].astype(f32), pair_wj=sep_w[pj, pi].astype(f32),
        pair_full_i=mobile[pi].astype(f32), pair_full_j=mobile[pj].astype(f32), any_sep=len(pi) > 0,
        matrix_damage=matrix, any_splash=bool((t.splash_kind > 0).any()),
        any_suicide=bool((t.splash_kind == 2).any()),
        splash_kind=t.splash_kind, splash_radius=t.splash_radius,
        splash_length=t.splash_length, splash_width=t.splash_width,
        shield_max=t.shield_max, energy_max=t.energy_max, hp_regen_step=(t.hp_regen * DT).astype(f32),
        any_shield=bool((t.shield_max > 0).any()), any_energy=bool((t.energy_max > 0).any()),
        any_regen=bool((t.hp_regen > 0).any()),
        max_reward=t.max_reward, max_reward_coma=t.max_reward_coma,
    )
    refresh_pair_tables(k)
    return k


def refresh_pair_tables(k: SimpleNamespace) -> None:
    """[U * U] per (attacker, target) tables, flat at attacker * U + target: per-shot arithmetic as lookups.

    The same float32 operations as computing them per shot, so the same bits. Built once by
    ``make_consts``; whoever replaces a stat array they come from calls this again.
    """
    u = k.u
    reach = k.reach_base[:, None] + k.radius[None, :] + np.float32(1e-4)  # weapon reach + EPS (combat, enemy_ai)
    damage = k.damage_flat.reshape(u, u)
    loss = np.maximum(damage - k.armor[None, :], np.float32(0.5))  # HP loss of one hit without shields
    k.reach_flat, k.reach2_flat = reach.reshape(-1), (reach * reach).reshape(-1)
    k.loss_flat, k.worst_flat = loss.reshape(-1), (k.hits_f[:, None] * loss).reshape(-1)
    k.armed_flat = (damage > 0).reshape(-1)


Consts = SimpleNamespace  # the type the phase modules annotate against
