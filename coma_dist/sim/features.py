"""SMAC's observation, state and action-mask builders, vectorised over battles.

Layouts follow smac-reference §3-§5 exactly (sizes match SMAC's published ones).
One feature table drives everything: ``enemy_row()``, ``ally_row()``, ``own_row()``
and ``state_*_row()`` list the (name, width) features of one row, ``layout_obs()`` /
``layout_state()`` list the blocks, and ``__init__`` turns those lists into flat
gather indices. There are no literal offsets: every position comes from the tables.

Speed: everything inside is batch-last ([K, Bp]: elementwise ops run over long contiguous
rows and the gathers into the layouts are row copies): the pairwise geometry is a set of
[P, Bp] arrays over the P = n_agents x U (agent, unit) pairs, the per-pair features are
written into one source table, ``obs`` is a single row gather from it in layout order and
one transpose back to [B, ...]; ``state`` works the same way over units. Large work arrays
persist between calls (``_buf``); returned arrays are always new.

Pairwise geometry and the action mask depend only on positions and alive flags, so
they are cached keyed on a copy of those two arrays (obs and avail of one step share
a single computation; a changed state is always detected, also in-place edits).

SMAC's behaviours kept on purpose (a medivac's enemy-row "available", attack availability, the last
action before the first step, the timestep feature, terrain height, state x / y) are listed under "SMAC
parity" in docs/simulator.md; the move probes and the surrounding points follow SMAC where they are built.
"""

from __future__ import annotations

import numpy as np

from coma_dist.sim.consts import LOOP_DT, MOVE_AMOUNT
from coma_dist.sim.options import SimOptions
from coma_dist.sim.state import SimState
from coma_dist.sim.tables import UnitTables

N_NO_ATTACK = 6  # no-op, stop, north, south, east, west
MOVE_DIRS = np.array([[0, 1], [0, -1], [1, 0], [-1, 0]], dtype=np.float32)  # N, S, E, W
# SMAC's surrounding points (x, y offsets in move amounts): pathing uses the first 8, terrain all 9
SURROUND = np.array([[0, 2], [0, -2], [2, 0], [-2, 0], [1, 1], [-1, -1], [1, -1], [-1, 1], [0, 0]])
GATHER_TILE = 256  # rows per gather-and-transpose tile

Layout = list[tuple[str, int]]


def offsets(layout: Layout) -> dict[str, slice]:
    """name -> slice of each block of a layout."""
    out, start = {}, 0
    for name, width in layout:
        out[name] = slice(start, start + width)
        start += width
    return out


class FeatureBuilder:
    """obs / state / avail for one scenario; index arrays are built once here."""

    def __init__(self, tables: UnitTables, scenario, options: SimOptions) -> None:
        self.tables, self.scenario, self.options = tables, scenario, options
        t = tables
        self.n, self.m = t.n_agents, t.n_enemies
        self.u = self.n + self.m
        self.bits = t.unit_type_bits
        self.n_actions = N_NO_ATTACK + self.m
        self.episode_limit = float(scenario.episode_limit)
        self.obs_own_health = options.obs_own_health or options.obs_all_health
        self._static_tables()
        self.obs_size = sum(w for _, w in self.layout_obs())
        self.state_size = sum(w for _, w in self.layout_state())
        self._obs_index = self._build_obs_index()
        self._state_index = self._build_state_index()
        self._key: tuple[np.ndarray, np.ndarray] | None = None
        self._bufs: dict[str, np.ndarray] = {}
        self._cache: tuple[np.ndarray, ...] | None = None

    # ------------------------------------------------------------------ tables
    def _type(self) -> Layout:
        return [("type", self.bits)] if self.bits else []

    def _shield(self, shields: bool) -> Layout:
        return [("shield", 1)] if shields else []

    def enemy_row(self) -> Layout:
        """Features of one enemy row of an observation (SMAC §3)."""
        health = [("health", 1), *self._shield(self.tables.enemy_shields)] if self.options.obs_all_health else []
        return [("available", 1), ("dist", 1), ("dx", 1), ("dy", 1), *health, *self._type()]

    def ally_row(self) -> Layout:
        """Features of one other-ally row of an observation (SMAC §3)."""
        health = [("health", 1), *self._shield(self.tables.ally_shields)] if self.options.obs_all_health else []
        last = [("last_action", self.n_actions)] if self.options.obs_last_action else []
        return [("visible", 1), ("dist", 1), ("dx", 1), ("dy", 1), *health, *self._type(), *last]

    def own_row(self) -> Layout:
        health = [("health", 1), *self._shield(self.tables.ally_shields)] if self.obs_own_health else []
        return health + self._type()

    def state_ally_row(self) -> Layout:
        """Features of one ally row of the state (SMAC §4)."""
        base = [("health", 1), ("cooldown", 1), ("x", 1), ("y", 1)]
        return base + self._shield(self.tables.ally_shields) + self._type()

    def state_enemy_row(self) -> Layout:
        return [("health", 1), ("x", 1), ("y", 1), *self._shield(self.tables.enemy_shields), *self._type()]

    def layout_obs(self) -> Layout:
        """Ordered (name, width) blocks of one agent's observation."""
        o = self.options
        out: Layout = [("move", 4)]
        out += [("pathing", 8)] if o.obs_pathing_grid else []
        out += [("terrain", 9)] if o.obs_terrain_height else []
        ne, na, no = (sum(w for _, w in r) for r in (self.enemy_row(), self.ally_row(), self.own_row()))
        out += [(f"enemy_{e}", ne) for e in range(self.m)]
        out += [(f"ally_{k}", na) for k in range(self.n - 1)]
        out += [("own", no)]
        return out + ([("timestep", 1)] if o.obs_timestep_number else [])

    def layout_state(self) -> Layout:
        """Ordered (name, width) blocks of the global state."""
        o = self.options
        if o.obs_instead_of_state:
            return [(f"obs_{i}", self.obs_size) for i in range(self.n)]
        na, ne = (sum(w for _, w in r) for r in (self.state_ally_row(), self.state_enemy_row()))
        out: Layout = [(f"ally_{i}", na) for i in range(self.n)] + [(f"enemy_{e}", ne) for e in range(self.m)]
        out += [("last_actions", self.n * self.n_actions)] if o.state_last_action else []
        return out + ([("timestep", 1)] if o.state_timestep_number else [])

    # ------------------------------------------------------------------ static index arrays
    def _pair_feats(self) -> Layout:
        """Columns of the pairwise source (one [P, Bp] block each; the type one-hot is ``bits`` blocks)."""
        return [("flag", 1), ("dist", 1), ("dx", 1), ("dy", 1), ("health", 1), ("shield", 1), ("type", self.bits)]

    def _unit_feats(self) -> Layout:
        """Columns of the per-unit state source (one [U, Bp] block each)."""
        return [("health", 1), ("cooldown", 1), ("x", 1), ("y", 1), ("shield", 1), ("type", self.bits)]

    def _static_tables(self) -> None:
        t, n, m, u = self.tables, self.n, self.m, self.u
        self.inv_health = np.where(t.health_max > 0, 1.0 / np.maximum(t.health_max, 1e-9), 0.0).astype(np.float32)
        self.inv_shield = np.where(t.shield_max > 0, 1.0 / np.maximum(t.shield_max, 1e-9), 0.0).astype(np.float32)
        self.inv_cd = (1.0 / np.maximum(t.max_cd_norm, 1e-9)).astype(np.float32)
        self.type_onehot = np.eye(max(self.bits, 1), dtype=np.float32)[t.type_id][:, : self.bits]  # [U, bits]
        self.healer_units = np.asarray(t.healer, dtype=bool)
        healer = self.healer_units[:n]
        self.any_healer = bool(healer.any())
        # pairs p = i * U + j (agent i, unit j), the unit of the flat geometry arrays [B, P]
        self.pi, self.pj = np.divmod(np.arange(n * u), u)
        # attack column (i, k), k < m: its enemy pair, and whether i may target enemy k (healers never)
        ik_i, ik_k = np.divmod(np.arange(n * m), m)
        self.enemy_pair = ik_i * u + n + ik_k
        can_damage = t.damage[:n, n:] > 0 if self.options.attack_avail == "can_damage" else np.ones((n, m), bool)
        self.can_hit = (can_damage & ~healer[:, None]).ravel()
        # a healer's action 6 + k heals ally k (k < min(n, m)) that is not a healer (SMAC indexing)
        self.heal_pair = ik_i * u + np.minimum(ik_k, n - 1)
        self.heal_ok = (healer[ik_i] & (ik_k < n) & ~self.healer_units[np.minimum(ik_k, n - 1)]).ravel()
        # move probes (i, d): agent of each probe and its unit offset
        self.probe_i = np.repeat(np.arange(n), 4)
        self.probe_d = np.tile(MOVE_DIRS * (MOVE_AMOUNT / 2), (n, 1)).astype(np.float32)  # [4n, 2]
        self.grid = np.ascontiguousarray(t.pathable, dtype=bool)
        self.grid_flat = self.grid.ravel()
        self.width, self.height = float(t.map_size[0]), float(t.map_size[1])
        x0, y0, x1, y1 = t.playable_area or (0.0, 0.0, self.width, self.height)
        self.inv_play = (np.float32(1.0 / (x1 - x0)), np.float32(1.0 / (y1 - y0)))
        heights = t.terrain_height if t.terrain_height.size else np.ones(t.pathable.shape, np.float32)
        self.heights = np.ascontiguousarray(heights, dtype=np.float32)
        flat = self.heights.min() == self.heights.max()
        self.flat_height = float(self.heights.flat[0]) if flat else None  # one value: no gather needed
        # last action + 1 -> its one-hot; row 0 (action -1: none yet, after reset) is all zero
        self.last_onehot = np.eye(self.n_actions + 1, self.n_actions, -1, dtype=np.float32)
        gh, gw = self.grid.shape
        self.cell_scale = (np.float32(gw / self.width), np.float32(gh / self.height))
        # avail source blocks (agent-major inside each) -> per-agent [no-op, stop, N, S, E, W, targets]
        self._av_src = offsets([("noop", n), ("stop", n), ("move", 4 * n), ("target", n * m)])
        self._av_size = (6 + m) * n
        src, av = self._av_src, []
        for i in range(n):
            av += [src["noop"].start + i, src["stop"].start + i]
            av += range(src["move"].start + 4 * i, src["move"].start + 4 * i + 4)
            av += range(src["target"].start + i * m, src["target"].start + (i + 1) * m)
        self._avail_index = np.asarray(av, dtype=np.intp)

    def _obs_sources(self) -> Layout:
        """Blocks of the obs source [K, Bp] the observation gathers from (in this order)."""
        o, p = self.options, self.n * self.u
        src: Layout = [("move", 4 * self.n)]
        src += [("pathing", 8 * self.n)] if o.obs_pathing_grid else []
        src += [("terrain", 9 * self.n)] if o.obs_terrain_height else []
        src += [(f"pair_{name}", width * p) for name, width in self._pair_feats() if width]
        src += [("last_action", self.n * (self.n - 1) * self.n_actions)] if o.obs_last_action else []
        return src + ([("timestep", 1)] if o.obs_timestep_number else [])

    def _build_obs_index(self) -> np.ndarray:
        src = offsets(self._obs_sources())
        self._obs_src = src
        self.obs_src_size = sum(w for _, w in self._obs_sources())
        n, u, p, a = self.n, self.u, self.n * self.u, self.n_actions
        alias = {"available": "flag", "visible": "flag"}

        def row(feats: Layout, i: int, j: int, k: int) -> list[int]:
            """Source positions of the features of unit j seen by agent i (k: ally row index)."""
            idx: list[int] = []
            for name, width in feats:
                if name == "last_action":
                    base = src["last_action"].start + (i * (n - 1) + k) * a
                    idx += range(base, base + width)
                else:
                    base = src[f"pair_{alias.get(name, name)}"].start + i * u + j
                    idx += [base + b * p for b in range(width)]
            return idx

        idx: list[int] = []
        for i in range(n):
            for name, width in self.layout_obs():
                if name in ("move", "pathing", "terrain"):
                    idx += range(src[name].start + i * width, src[name].start + (i + 1) * width)
                elif name == "timestep":
                    idx.append(src["timestep"].start)
                elif name.startswith("enemy_"):
                    idx += row(self.enemy_row(), i, n + int(name[6:]), -1)
                elif name.startswith("ally_"):
                    k = int(name[5:])
                    idx += row(self.ally_row(), i, k if k < i else k + 1, k)
                else:  # own
                    idx += row(self.own_row(), i, i, -1)
        assert len(idx) == n * self.obs_size
        if self.options.obs_last_action:  # (i, k, action) -> pair (i, ally j) and (j, action)
            i, k, act = np.unravel_index(np.arange(n * (n - 1) * a), (n, n - 1, a))
            j = np.where(k < i, k, k + 1)
            self._la_pair, self._la_action = i * u + j, j * a + act
        return np.asarray(idx, dtype=np.intp)

    def _build_state_index(self) -> np.ndarray | None:
        if self.options.obs_instead_of_state:
            return None
        u, n = self.u, self.n
        ufeats = [(name, w) for name, w in self._unit_feats() if w]
        base = offsets([(name, w * u) for name, w in ufeats])
        la_start = sum(w * u for _, w in ufeats)
        ts_start = la_start + n * self.n_actions
        self.state_src_size = ts_start + 1
        self._state_la = slice(la_start, ts_start)
        idx: list[int] = []
        for name, width in self.layout_state():
            if name == "last_actions":
                idx += range(la_start, la_start + width)
            elif name == "timestep":
                idx.append(ts_start)
            else:
                enemy = name.startswith("enemy_")
                unit = int(name.split("_")[1]) + (n if enemy else 0)
                for fname, fw in self.state_enemy_row() if enemy else self.state_ally_row():
                    idx += [base[fname].start + b * u + unit for b in range(fw)]
        assert len(idx) == self.state_size
        return np.asarray(idx, dtype=np.intp)

    # ------------------------------------------------------------------ geometry + avail
    # Bp pads B so that a row stride is no multiple of 512 bytes (otherwise the final
    # transposes to [B, ...] thrash the cache: 8x slower at B = 1024).
    @staticmethod
    def _padded(b: int) -> int:
        bp = b + (-b % 16)
        return bp + 16 if bp % 128 == 0 else bp

    def _buf(self, name: str, shape: tuple[int, ...], dtype=np.float32) -> np.ndarray:
        """A persistent internal work array: no allocation (and no page faults) per call."""
        a = self._bufs.get(name)
        if a is None or a.shape != shape or a.dtype != dtype:
            a = self._bufs[name] = np.empty(shape, dtype=dtype)
        return a

    def _cols(self, name: str, a: np.ndarray, bp: int, dtype=np.float32) -> np.ndarray:
        """[B, ...] -> batch-last [..., Bp] (a work array) with a zero tail."""
        b = a.shape[0]
        out = self._buf(name, a.shape[1:][::-1] + (bp,), dtype)
        out[..., :b] = a.T
        out[..., b:] = 0
        return out

    @staticmethod
    def _gather_rows(src: np.ndarray, index: np.ndarray, b: int) -> np.ndarray:
        """A new contiguous [B, L] = src[index, :B].T, gathered and transposed in tiles of rows.

        Tiling keeps each transpose's working set in cache (2x faster for the 27m_vs_30m obs).
        """
        out = np.empty((b, len(index)), dtype=src.dtype)
        for k in range(0, len(index), GATHER_TILE):
            out[:, k : k + GATHER_TILE] = src[index[k : k + GATHER_TILE]][:, :b].T
        return out

    def _geometry(self, s: SimState) -> tuple[np.ndarray, ...]:
        """(dx, dy, dist, visible [P, Bp], avail source [Ka, Bp], avail [B, n, A]), cached on (pos, alive).

        The first five are work arrays, valid until the next geometry computation.
        """
        key = self._key
        if (
            key is not None
            and key[0].shape == s.unit_pos.shape
            and np.array_equal(key[0], s.unit_pos)
            and np.array_equal(key[1], s.unit_alive)
        ):
            return self._cache  # type: ignore[return-value]
        t, n, buf = self.tables, self.n, self._buf
        b = s.unit_pos.shape[0]
        bp = self._padded(b)
        p = len(self.pj)
        pos = self._cols("pos", s.unit_pos, bp)  # [2, U, Bp]
        alive = self._cols("alive", s.unit_alive, bp, bool)  # [U, Bp]
        x, y = pos[0], pos[1]
        tmp = buf("geo_tmp", (p, bp))
        dx, dy, dist = buf("dx", (p, bp)), buf("dy", (p, bp)), buf("dist", (p, bp))
        np.subtract(np.take(x, self.pj, 0, out=dx), np.take(x, self.pi, 0, out=tmp), out=dx)
        np.subtract(np.take(y, self.pj, 0, out=dy), np.take(y, self.pi, 0, out=tmp), out=dy)
        np.multiply(dx, dx, out=dist)
        np.multiply(dy, dy, out=tmp)
        np.sqrt(np.add(dist, tmp, out=dist), out=dist)
        both, btmp = buf("both", (p, bp), bool), buf("both_tmp", (p, bp), bool)
        np.logical_and(np.take(alive, self.pj, 0, out=both), np.take(alive, self.pi, 0, out=btmp), out=both)
        visible, ok = buf("visible", (p, bp), bool), btmp
        np.logical_and(np.less(dist, t.sight_range, out=visible), both, out=visible)
        np.logical_and(np.less_equal(dist, t.shoot_range, out=ok), both, out=ok)
        av, asrc = buf("av", (self._av_size, bp), bool), self._av_src
        me = alive[:n]
        np.logical_not(me, out=av[asrc["noop"]])
        av[asrc["stop"]] = me
        px = x[self.probe_i] + self.probe_d[:, :1]
        py = y[self.probe_i] + self.probe_d[:, 1:]
        # SMAC: the probe cell is (int(x), int(y)) truncated toward zero, then bounds checked (x < 1 may move west)
        gh, gw = self.grid.shape
        cx = (px * self.cell_scale[0]).astype(np.intp)
        cy = (py * self.cell_scale[1]).astype(np.intp)
        inb = (cx >= 0) & (cx < gw) & (cy >= 0) & (cy < gh)
        cell = np.clip(cy, 0, gh - 1) * gw + np.clip(cx, 0, gw - 1)
        np.logical_and(inb & self.grid_flat[cell], me[self.probe_i], out=av[asrc["move"]])
        attack = av[asrc["target"]]
        np.logical_and(ok[self.enemy_pair], self.can_hit[:, None], out=attack)
        if self.any_healer:
            attack |= ok[self.heal_pair] & self.heal_ok[:, None]
        avail = self._gather_rows(av, self._avail_index, b).reshape(b, n, self.n_actions)
        self._key = (s.unit_pos.copy(), s.unit_alive.copy())
        self._cache = (dx, dy, dist, visible, av, avail)
        return self._cache

    # ------------------------------------------------------------------ public
    def avail(self, s: SimState) -> np.ndarray:
        """[B, n_agents, n_actions] bool action mask (SMAC §5)."""
        return self._geometry(s)[5].copy()

    def obs(self, s: SimState) -> np.ndarray:
        """[B, n_agents, obs_size] float32 observations (SMAC §3); dead agents all zero."""
        dx, dy, dist, visible, av, _ = self._geometry(s)
        n, o, t, src, buf = self.n, self.options, self.tables, self._obs_src, self._buf
        p, bp = dist.shape
        b = s.unit_pos.shape[0]
        out = buf("obs_src", (self.obs_src_size, bp))
        vis, tmp = buf("vis", (p, bp)), buf("obs_tmp", (p, bp))
        vis[:] = visible
        out[src["move"]] = av[self._av_src["move"]]
        flag = out[src["pair_flag"]]
        flag[:] = vis
        flag[self.enemy_pair] = av[self._av_src["target"]] & visible[self.enemy_pair]
        np.multiply(vis, np.float32(1.0 / t.sight_range), out=tmp)
        np.multiply(dist, tmp, out=out[src["pair_dist"]])
        np.multiply(dx, tmp, out=out[src["pair_dx"]])
        np.multiply(dy, tmp, out=out[src["pair_dy"]])
        per_unit = (("health", s.unit_health, self.inv_health), ("shield", s.unit_shield, self.inv_shield))
        for name, value, inv in per_unit:
            cols = self._cols("unit_cols", value * inv, bp)
            np.multiply(np.take(cols, self.pj, 0, out=tmp), vis, out=out[src[f"pair_{name}"]])
        if self.bits:
            types = out[src["pair_type"]].reshape(self.bits, p, bp)
            np.multiply(vis[None], self.type_onehot[self.pj].T[:, :, None], out=types)
        if o.obs_pathing_grid or o.obs_terrain_height:
            self._surround(s, out, bp)
        if o.obs_last_action:  # one-hot of each agent's last action; -1 (before the first step) is all zero
            onehot = self._cols("onehot", self.last_onehot[s.last_actions + 1].reshape(b, -1), bp)
            np.multiply(vis[self._la_pair], onehot[self._la_action], out=out[src["last_action"]])
        if o.obs_timestep_number:  # SMAC appends it for dead agents too
            out[src["timestep"]] = self._cols("ts", s.step_count.astype(np.float32) / self.episode_limit, bp)
        return self._gather_rows(out, self._obs_index, b).reshape(b, n, self.obs_size)

    def _surround(self, s: SimState, out: np.ndarray, bp: int) -> None:
        """SMAC's surrounding points at int(x), int(y) + offsets: pathing (8) and height (9), out of bounds 1."""
        n, b, src = self.n, s.unit_pos.shape[0], self._obs_src
        pts = s.unit_pos[:, :n].astype(np.intp)[:, :, None, :] + (SURROUND * int(MOVE_AMOUNT))  # [B, n, 9, 2]
        px, py = pts[..., 0], pts[..., 1]
        gh, gw = self.grid.shape
        inb = (px >= 0) & (px < gw) & (py >= 0) & (py < gh)
        cell = np.clip(py, 0, gh - 1) * gw + np.clip(px, 0, gw - 1)
        alive = s.unit_alive[:, :n, None]
        if "pathing" in src:
            vals = (self.grid_flat[cell[..., :8]] | ~inb[..., :8]) & alive
            out[src["pathing"]] = self._cols("pathing", vals.reshape(b, -1), bp)
        if "terrain" in src:
            height = self.flat_height if self.flat_height is not None else self.heights.ravel()[cell]
            vals = np.where(inb, np.float32(height), np.float32(1.0)) * alive
            out[src["terrain"]] = self._cols("terrain", vals.reshape(b, -1), bp)

    def state(self, s: SimState) -> np.ndarray:
        """[B, state_size] float32 global state (SMAC §4); dead units all zero."""
        b = s.unit_pos.shape[0]
        if self.options.obs_instead_of_state:
            return self.obs(s).reshape(b, -1)
        u, bits, a = self.u, self.bits, self.n_actions
        bp = self._padded(b)
        out = self._buf("state_src", (self.state_src_size, bp))
        # per-unit features batch-first [F, B, U] (rows from _unit_feats), then one transposed copy
        rows = {name: sl.start for name, sl in offsets(self._unit_feats()).items()}
        width = sum(w for _, w in self._unit_feats())
        vals = self._buf("state_vals", (width, b, u))
        np.multiply(s.unit_health, self.inv_health, out=vals[rows["health"]])
        cd = np.maximum(s.unit_cooldown, 0.0) * np.float32(1 / LOOP_DT)  # SMAC: cooldown in game loops
        np.multiply(np.where(self.healer_units, s.unit_energy, cd), self.inv_cd, out=vals[rows["cooldown"]])
        np.multiply(s.unit_pos[..., 0] - np.float32(self.width / 2), self.inv_play[0], out=vals[rows["x"]])
        np.multiply(s.unit_pos[..., 1] - np.float32(self.height / 2), self.inv_play[1], out=vals[rows["y"]])
        np.multiply(s.unit_shield, self.inv_shield, out=vals[rows["shield"]])
        vals[rows["type"] : rows["type"] + bits] = self.type_onehot.T[:, None, :]
        vals *= s.unit_alive[None]
        out[: width * u].reshape(width, u, bp)[:, :, :b] = vals.transpose(0, 2, 1)
        onehot = out[self._state_la].reshape(self.n, a, bp)[:, :, :b]
        np.equal(s.last_actions.T[:, None, :], np.arange(a)[None, :, None], out=onehot, casting="unsafe")
        out[self._state_la.stop, :b] = s.step_count / np.float32(self.episode_limit)
        return self._gather_rows(out, self._state_index, b)
