"""BatchedSim: B SMAC-style battles stepped together as whole-array numpy code.

One agent step is 0.5 normal game-seconds (SMAC's step_mul 8). ``step`` runs these
named phases in order, each writing only the fields its name promises:

1. ``validate``  check the actions (shape, dtype, range, availability) or turn
                 unavailable ones into stop / no-op (options.invalid_action='noop');
2. ``enemy_ai``  enemy targets and goals from the pre-move positions (enemy_ai.py);
3. ``movement``  ally orders from actions, then every unit moves at once toward its
                 goal, map bounds and pathing, then separation (movement.py);
4. ``combat``    every ready weapon fires at its target on the post-move positions;
                 damage is summed per target before deaths, so resolution is
                 simultaneous and mutual kills (draws) happen (combat.py);
5. ``regen``     shields (2/s after 10 s unhurt), energy, zerg HP;
6. ``reward``    outcome, truncation at the episode limit and the team reward (reward.py).

Battles that are already done ignore their actions, keep their state and return zero
reward; the caller resets them (``reset(env_mask)``). Randomness (spawn jitter) is a
counter-based hash of (seed + i, episode, slot), so battle i of a batch equals the
same battle run alone with seed + i.
"""

from __future__ import annotations

import ctypes
import math
import sys
import time
from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np

from coma_dist.envs.protocol import EnvInfo, StepResult
from coma_dist.sim import rng
from coma_dist.sim.combat import combat
from coma_dist.sim.enemy_ai import enemy_ai
from coma_dist.sim.maps import Scenario, get_scenario
from coma_dist.sim.movement import ally_orders, move_units, separate
from coma_dist.sim.options import SimOptions, make_options
from coma_dist.sim.reward import outcome, team_reward
from coma_dist.sim.state import SimState
from coma_dist.sim.tables import UnitTables, build_tables

DT = 0.5  # normal game-seconds per agent step
SHIELD_DELAY, SHIELD_RATE = 10.0, 2.0  # seconds unhurt before regeneration; shield per second
ENERGY_RATE = 0.5625  # energy per second
SPAWN_GAP = 0.05  # SMAClite spawn grid gap between neighbours


_MALLOC_TUNED = False


def tune_malloc() -> None:
    """Keep freed step temporaries in the heap instead of returning them to the OS.

    glibc serves arrays over its mmap threshold with fresh pages, so every large
    temporary costs page faults; on 27m_vs_30m that tripled the pairwise phases. Raising
    the mmap and trim thresholds (process-wide, once, glibc only) removes that cost.
    """
    global _MALLOC_TUNED
    if _MALLOC_TUNED or not sys.platform.startswith("linux"):
        return
    _MALLOC_TUNED = True
    try:
        libc = ctypes.CDLL("libc.so.6")
        libc.mallopt(-3, 32 << 20)  # M_MMAP_THRESHOLD
        libc.mallopt(-1, 256 << 20)  # M_TRIM_THRESHOLD
    except (OSError, AttributeError):
        pass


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


def spawn_layout(sc: Scenario) -> np.ndarray:
    """[U, 2] SMAClite-like spawns: units sharing a point form a square grid packed by radii.

    Enemy groups are mirrored (offsets negated) so the layout is centre-symmetric.
    """
    names = sc.ally_units + sc.enemy_units
    points = sc.ally_spawn + sc.enemy_spawn
    sign = [1.0] * sc.n_agents + [-1.0] * sc.n_enemies
    out = np.zeros((len(names), 2), dtype=np.float64)
    groups: dict[tuple, list[int]] = {}
    for u, p in enumerate(points):
        groups.setdefault((p, sign[u]), []).append(u)
    for (p, s), slots in groups.items():
        side = math.ceil(math.sqrt(len(slots)))
        rows = math.ceil(len(slots) / side)
        gap = 2 * max(sc.units[names[u]].radius for u in slots) + SPAWN_GAP
        for k, u in enumerate(slots):
            c, r = k % side, k // side
            off = np.array([(c - (side - 1) / 2) * gap, ((rows - 1) / 2 - r) * gap])
            out[u] = np.array(p) + s * off
    return out.astype(np.float32)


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
    return SimpleNamespace(
        n=n, m=m, u=u, dt=f32(DT),
        b_off=(np.arange(n_envs, dtype=np.int64) * u)[:, None],
        slots=np.arange(u),
        enemy_slots=np.arange(n, u, dtype=np.int32),
        radius=t.radius, health_max=t.health_max, armor=t.armor, cooldown=t.cooldown, healer=healer,
        damage=t.damage, hits=t.hits, hits_f=t.hits.astype(f32), max_hits=int(t.hits.max()),
        reach_base=(t.attack_range + t.radius).astype(f32),
        reach_ea=(t.attack_range[n:, None, None] + t.radius[n:, None, None] + t.radius[None, :n, None]).astype(f32),
        scan_reach=(t.scan_range[n:, None, None] + t.radius[None, :n, None]).astype(f32),
        scan_reach_ee=(t.scan_range[n:, None, None] + t.radius[None, n:, None]).astype(f32),
        can_hit_ea=(t.damage[n:, :n] > 0)[:, :, None], can_hit=t.damage > 0,
        all_hit_ea=bool((t.damage[n:, :n] > 0).all()), ally_slots=np.arange(n, dtype=np.int32),
        all_enemies_armed=bool((t.damage[n:].max(1) > 0).all()),
        damage_flat=t.damage.reshape(-1), slot_off=np.arange(u) * u,
        healer_key=np.where(healer[:n], 0.0, 1e4).astype(f32)[None, :, None],
        heal_mask_ee=t.heal_mask[n:, n:, None], index_bits=max(1, math.ceil(math.log2(max(n, m, 2)))),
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


Consts = SimpleNamespace  # the type the phase modules annotate against


def regen(k: Consts, st: SimState, sc: Scratch) -> None:
    """Shield regeneration after 10 s unhurt, energy and zerg HP regeneration (alive, live battles)."""
    live = sc.live
    since = (st.unit_since_hit + k.dt * sc.active[:, None]) * ~sc.damaged
    st.unit_since_hit[:] = since
    if k.any_shield:
        gain = SHIELD_RATE * np.clip(since - SHIELD_DELAY, 0.0, k.dt) * live
        np.minimum(st.unit_shield + gain, k.shield_max, out=st.unit_shield)
    if k.any_energy:
        np.minimum(st.unit_energy + ENERGY_RATE * k.dt * live, k.energy_max, out=st.unit_energy)
    if k.any_regen:
        np.minimum(st.unit_health + k.hp_regen_step * live, k.health_max, out=st.unit_health)


class BatchedSim:
    """B battles of one map; ``step`` advances every live battle by one agent step."""

    PHASES = ("validate", "enemy_ai", "movement", "combat", "regen", "reward")

    def __init__(self, map_name: str | Scenario, n_envs: int = 1, seed: int = 0, **options) -> None:
        if n_envs < 1:
            raise ValueError(f"n_envs must be >= 1, got {n_envs}")
        tune_malloc()
        self.scenario = map_name if isinstance(map_name, Scenario) else get_scenario(map_name)
        self.options: SimOptions = make_options(**{**self.scenario.default_options, **options})
        self.tables = build_tables(self.scenario, self.options.reward_death_value, self.options.reward_win)
        self.n_envs, self.seed = int(n_envs), int(seed)
        self.n_agents, self.n_enemies = self.scenario.n_agents, self.scenario.n_enemies
        self.n_actions = 6 + self.n_enemies
        self.episode_limit = self.scenario.episode_limit
        self.k = make_consts(self.tables, self.scenario, self.n_envs)
        self.spawn = spawn_layout(self.scenario)
        self._avail_off = np.arange(self.n_envs * self.n_agents, dtype=np.int64).reshape(-1, self.n_agents)
        self._avail_off *= self.n_actions
        self._features = None
        b, u = self.n_envs, self.k.u
        self.state = SimState(
            unit_pos=np.zeros((b, u, 2), np.float32),
            unit_health=np.zeros((b, u), np.float32),
            unit_shield=np.zeros((b, u), np.float32),
            unit_energy=np.zeros((b, u), np.float32),
            unit_cooldown=np.zeros((b, u), np.float32),
            unit_since_hit=np.zeros((b, u), np.float32),
            unit_alive=np.zeros((b, u), bool),
            unit_target=np.full((b, u), -1, np.int32),
            unit_shot=np.full((b, u), -1, np.int32),
            last_actions=np.zeros((b, self.n_agents), np.int64),
            prev_hp_shield=np.zeros((b, u), np.float32),
            step_count=np.zeros(b, np.int32),
            done=np.zeros(b, bool),
            won=np.zeros(b, bool),
            env_seed=self.seed + np.arange(b, dtype=np.int64),
            episode_index=np.zeros(b, np.int64),
        )
        zf, zb = (lambda: np.zeros((b, u), np.float32)), (lambda: np.zeros((b, u), bool))
        self._sc = Scratch(active=np.zeros(b, bool), alive0=zb(), live=zb(), x=zf(), y=zf(), gx=zf(), gy=zf(),
                           stop=zf(), moving=zb(), anchored=zb(), damaged=zb())
        self.reset()

    # ----------------------------------------------------------------- features
    @property
    def features(self):
        """The FeatureBuilder (built on first use, so the engine imports without it)."""
        if self._features is None:
            from coma_dist.sim.features import FeatureBuilder

            self._features = FeatureBuilder(self.tables, self.scenario, self.options)
        return self._features

    @features.setter
    def features(self, builder) -> None:
        self._features = builder

    def get_obs(self) -> np.ndarray:
        return self.features.obs(self.state)

    def get_state(self) -> np.ndarray:
        return self.features.state(self.state)

    def get_avail_actions(self) -> np.ndarray:
        """[B, n, A] bool (the feature builder caches it on positions and alive flags)."""
        return self.features.avail(self.state)

    def get_env_info(self) -> EnvInfo:
        f = self.features
        return EnvInfo(n_agents=self.n_agents, n_actions=self.n_actions, obs_shape=f.obs_size,
                       state_shape=f.state_size, episode_limit=self.episode_limit, n_envs=self.n_envs)

    # -------------------------------------------------------------------- reset
    def reset(self, env_mask: np.ndarray | None = None) -> None:
        """New episodes where env_mask is True; battle i's k-th episode depends only on (seed+i, k)."""
        st, t = self.state, self.tables
        mask = np.ones(self.n_envs, bool) if env_mask is None else np.asarray(env_mask, bool).reshape(-1)
        if mask.shape != (self.n_envs,):
            raise ValueError(f"env_mask must have shape ({self.n_envs},), got {np.shape(env_mask)}")
        idx = np.flatnonzero(mask)
        if idx.size == 0:
            return
        pos = np.broadcast_to(self.spawn, (idx.size, self.k.u, 2)).copy()
        jit = self.options.spawn_jitter
        if jit > 0:
            seed, ep = st.env_seed[idx, None], st.episode_index[idx, None]
            slot = np.arange(self.k.u)[None]
            jx = (2 * rng.uniform(seed, ep, slot, rng.SPAWN_X) - 1) * jit
            jy = (2 * rng.uniform(seed, ep, slot, rng.SPAWN_Y) - 1) * jit
            moved = pos + np.stack([jx, jy], -1).astype(np.float32)
            moved[..., 0] = np.clip(moved[..., 0], 0, self.k.x_max)
            moved[..., 1] = np.clip(moved[..., 1], 0, self.k.y_max)
            cell = t.pathable[moved[..., 1].astype(int), moved[..., 0].astype(int)] | t.flying
            pos = np.where(cell[..., None], moved, pos)
        st.unit_pos[idx] = pos
        st.unit_health[idx] = t.health_max
        st.unit_shield[idx] = t.shield_max
        st.unit_energy[idx] = t.energy_start
        st.unit_cooldown[idx] = 0.0
        st.unit_since_hit[idx] = 0.0
        st.unit_alive[idx] = True
        st.unit_target[idx] = -1
        st.unit_shot[idx] = -1
        st.last_actions[idx] = 0
        st.prev_hp_shield[idx] = t.health_max + t.shield_max
        st.step_count[idx] = 0
        st.done[idx] = False
        st.won[idx] = False
        st.episode_index[idx] += 1

    # --------------------------------------------------------------------- step
    def _validate(self, actions: np.ndarray, active: np.ndarray) -> np.ndarray:
        """Checked actions [B, n] int64; errors name the battle, agent, action and the available set."""
        a = np.asarray(actions)
        want = (self.n_envs, self.n_agents)
        if a.shape != want:
            raise ValueError(f"actions must have shape {want} (battles, agents), got {a.shape}")
        if a.dtype.kind not in "iu":
            raise ValueError(f"actions must be integers, got dtype {a.dtype}")
        a = a.astype(np.int64, copy=False)
        if a.min() < 0 or a.max() >= self.n_actions:
            bad = ((a < 0) | (a >= self.n_actions)) & active[:, None]
            if bad.any():
                b, i = map(int, np.argwhere(bad)[0])
                raise ValueError(f"battle {b} agent {i}: action {a[b, i]} out of range [0, {self.n_actions})")
            a = np.where(active[:, None], a, 0)
        avail = self.get_avail_actions()
        ok = avail.reshape(-1)[self._avail_off + a] | ~active[:, None]
        if not ok.all():
            if self.options.invalid_action == "noop":
                alive = self.state.unit_alive[:, : self.n_agents]
                return np.where(ok, a, alive.astype(np.int64))
            b, i = map(int, np.argwhere(~ok)[0])
            allowed = np.flatnonzero(avail[b, i]).tolist()
            raise ValueError(f"battle {b} agent {i}: action {a[b, i]} is not available; available: {allowed}")
        return a

    def step(self, actions: np.ndarray, timings: dict[str, float] | None = None) -> StepResult:
        """Advance every live battle one agent step (0.5 s); done battles ignore actions."""
        st, k, sc = self.state, self.k, self._sc
        clock = time.perf_counter
        t0 = clock()
        np.logical_not(st.done, out=sc.active)
        a = self._validate(actions, sc.active)
        t1 = clock()
        sc.alive0[:] = st.unit_alive
        np.logical_and(st.unit_alive, sc.active[:, None], out=sc.live)
        sc.x, sc.y = st.unit_pos[..., 0].copy(), st.unit_pos[..., 1].copy()
        np.add(st.unit_health, st.unit_shield, out=st.prev_hp_shield)
        enemy_ai(k, st, sc)
        t2 = clock()
        ally_orders(k, st, a, sc)
        move_units(k, st, sc)
        separate(k, st, sc)
        t3 = clock()
        combat(k, st, sc)
        t4 = clock()
        regen(k, st, sc)
        t5 = clock()
        won, lost, draw = outcome(k, st)
        active = sc.active
        won &= active
        lost &= active
        finished = won | lost | draw & active
        reward = team_reward(k, self.options, st, sc, won, lost)
        st.step_count += active
        truncated = active & ~finished & (st.step_count >= self.episode_limit)
        all_live = bool(active.all())
        if all_live:
            st.last_actions[:] = a
        else:
            np.copyto(st.last_actions, a, where=active[:, None])
        st.done |= finished | truncated
        st.won |= won
        t6 = clock()
        if timings is not None:
            for name, dt in zip(self.PHASES, (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4, t6 - t5), strict=True):
                timings[name] = timings.get(name, 0.0) + dt
        return StepResult(
            reward=reward,
            terminated=finished,
            truncated=truncated,
            battle_won=st.won.copy(),
            dead_allies=k.n - (st.unit_alive @ k.ally_w).astype(np.int64),
            dead_enemies=k.m - (st.unit_alive @ k.enemy_w).astype(np.int64),
            active=active.copy(),
        )
