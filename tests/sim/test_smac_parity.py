"""SMAC parity: a plain, per-unit float64 port of SMAC's starcraft2.py formulas against BatchedSim.

``SmacPort`` is written from SMAC's definitions (smac-reference §3-§6: get_obs_agent, get_state,
get_avail_agent_actions, reward_battle and the end codes of update_units), independently of
features.py and reward.py. It reads the sim's raw battle state only (positions, health, shield,
energy, weapon cooldown) and its static facts from the map file and the roster (types, maxima,
grids), not from ``UnitTables``. It keeps SMAC's own bookkeeping: the last actions (zeros at reset,
then the one-hot of the actions sent), the episode step counter and the end code. Every map of
``coma sim maps`` runs a few battles of random available actions (biased toward attacks so that
battles end), and obs, state, avail, reward and the end of each episode must agree at 1e-6.

Differences kept on purpose (docs/simulator.md, "SMAC parity"): ``obs_timestep_number`` is
appended once (SMAC also counts it in the own features, a zero slot); the weapon cooldown SC2
reports in game loops is the sim's seconds x 16.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest

from coma_dist.sim.engine import BatchedSim
from coma_dist.sim.maps import Scenario, get_scenario, list_maps
from coma_dist.sim.state import SimState

MOVE_AMOUNT = 2  # SMAC's move_amount
N_NO_ATTACK = 6
LOOPS_PER_SECOND = 16
ATOL = 1e-6


@dataclass
class Unit:
    """One unit as SMAC sees it in SC2's raw observation."""

    name: str
    x: float
    y: float
    health: float
    health_max: float
    shield: float
    shield_max: float
    energy: float
    weapon_cooldown: float  # game loops
    max_cd: float  # SMAC's unit_max_cooldown


class SmacPort:
    """SMAC's formulas, one unit at a time, for one map and one set of options."""

    def __init__(self, sc: Scenario, options) -> None:
        self.sc, self.o = sc, options
        self.n, self.m = sc.n_agents, sc.n_enemies
        self.n_actions = N_NO_ATTACK + self.m
        self.bits = sc.unit_type_bits
        self.map_x, self.map_y = sc.map_size
        x0, y0, x1, y1 = sc.playable_area or (0.0, 0.0, *sc.map_size)
        self.max_distance_x, self.max_distance_y = x1 - x0, y1 - y0
        grid = sc.pathable_grid()  # [y, x]
        self.pathing = lambda x, y: bool(grid[y, x])  # SMAC's pathing_grid[x, y]
        self.shield_bits_ally = int(any(sc.units[u].race == "protoss" for u in sc.ally_units))
        self.shield_bits_enemy = int(any(sc.units[u].race == "protoss" for u in sc.enemy_units))
        self.obs_own_health = options.obs_own_health or options.obs_all_health
        enemies = sum(sc.units[u].hp + sc.units[u].shield for u in sc.enemy_units)
        self.max_reward = self.m * options.reward_death_value + options.reward_win + enemies

    # ------------------------------------------------------------------ raw units
    def units(self, st: SimState, b: int) -> tuple[list[Unit], list[Unit]]:
        """(agents, enemies) of battle b: slots in the sim's order, dead units with health 0."""
        out = []
        for j, name in enumerate(self.sc.ally_units + self.sc.enemy_units):
            t = self.sc.units[name]
            x, y = (float(v) for v in st.unit_pos[b, j])
            alive = bool(st.unit_alive[b, j])
            cd = max(float(st.unit_cooldown[b, j]), 0.0) * LOOPS_PER_SECOND
            out.append(
                Unit(
                    name,
                    x,
                    y,
                    float(st.unit_health[b, j]) * alive,
                    t.hp,
                    float(st.unit_shield[b, j]),
                    t.shield,
                    float(st.unit_energy[b, j]),
                    cd,
                    t.max_cd,
                )
            )
        return out[: self.n], out[self.n :]

    def type_id(self, unit: Unit, ally: bool) -> int:
        """SMAC's get_unit_type_id: allies by the map's type order, enemies by SMAC's enemy order."""
        order = self.sc.unit_type_order if ally else self.sc.enemy_unit_type_order
        return order.index(unit.name)

    def is_medivac(self, unit: Unit) -> bool:
        return self.sc.map_type == "MMM" and self.sc.units[unit.name].healer

    # ------------------------------------------------------------------ avail
    def can_move(self, unit: Unit, dx: float, dy: float) -> bool:
        m = MOVE_AMOUNT / 2
        x, y = int(unit.x + dx * m), int(unit.y + dy * m)
        return self.check_bounds(x, y) and self.pathing(x, y)

    def check_bounds(self, x: int, y: int) -> bool:
        return 0 <= x < self.map_x and 0 <= y < self.map_y

    def avail_agent(self, agents: list[Unit], enemies: list[Unit], i: int) -> list[int]:
        unit = agents[i]
        if unit.health <= 0:
            return [1] + [0] * (self.n_actions - 1)
        avail = [0] * self.n_actions
        avail[1] = 1
        for k, (dx, dy) in enumerate([(0, 1), (0, -1), (1, 0), (-1, 0)]):  # N, S, E, W
            avail[2 + k] = int(self.can_move(unit, dx, dy))
        targets = list(enumerate(enemies))
        if self.is_medivac(unit):
            targets = [(t, a) for t, a in enumerate(agents) if not self.is_medivac(a)]
        for t_id, target in targets:
            dist = math.hypot(target.x - unit.x, target.y - unit.y)
            if target.health > 0 and dist <= self.sc.shoot_range and t_id < self.m:
                avail[N_NO_ATTACK + t_id] = 1
        return avail

    # ------------------------------------------------------------------ obs
    def surrounding(self, unit: Unit, include_self: bool, value) -> list[float]:
        x, y, ma = int(unit.x), int(unit.y), MOVE_AMOUNT
        pts = [
            (x, y + 2 * ma),
            (x, y - 2 * ma),
            (x + 2 * ma, y),
            (x - 2 * ma, y),
            (x + ma, y + ma),
            (x - ma, y - ma),
            (x + ma, y - ma),
            (x - ma, y + ma),
        ]
        pts += [(x, y)] if include_self else []
        return [float(value(px, py)) if self.check_bounds(px, py) else 1.0 for px, py in pts]

    def row_sizes(self) -> tuple[int, int, int, int]:
        """(move, enemy row, ally row, own) feature counts."""
        o = self.o
        move = 4 + 8 * o.obs_pathing_grid + 9 * o.obs_terrain_height
        nf_en = 4 + self.bits + (1 + self.shield_bits_enemy) * o.obs_all_health
        nf_al = 4 + self.bits + (1 + self.shield_bits_ally) * o.obs_all_health + self.n_actions * o.obs_last_action
        own = self.bits + (1 + self.shield_bits_ally) * self.obs_own_health
        return move, nf_en, nf_al, own

    def obs_agent(self, agents, enemies, i: int, last_action: np.ndarray, steps: int) -> np.ndarray:
        o, unit = self.o, agents[i]
        move_n, nf_en, nf_al, own_n = self.row_sizes()
        move = np.zeros(move_n)
        enemy = np.zeros((self.m, nf_en))
        ally = np.zeros((self.n - 1, nf_al))
        own = np.zeros(own_n)
        if unit.health > 0:
            sight = self.sc.sight_range
            avail = self.avail_agent(agents, enemies, i)
            move[:4] = avail[2:6]
            ind = 4
            if o.obs_pathing_grid:
                move[ind : ind + 8] = self.surrounding(unit, False, self.pathing)
                ind += 8
            if o.obs_terrain_height:
                move[ind:] = self.surrounding(unit, True, lambda x, y: self.sc.terrain_height)
            for e_id, e in enumerate(enemies):
                dist = math.hypot(e.x - unit.x, e.y - unit.y)
                if dist < sight and e.health > 0:
                    enemy[e_id, :4] = [
                        avail[N_NO_ATTACK + e_id],
                        dist / sight,
                        (e.x - unit.x) / sight,
                        (e.y - unit.y) / sight,
                    ]
                    ind = self.health_feats(enemy[e_id], 4, e, self.shield_bits_enemy) if o.obs_all_health else 4
                    if self.bits:
                        enemy[e_id, ind + self.type_id(e, False)] = 1
            others = [j for j in range(self.n) if j != i]
            for k, j in enumerate(others):
                a = agents[j]
                dist = math.hypot(a.x - unit.x, a.y - unit.y)
                if dist < sight and a.health > 0:
                    ally[k, :4] = [1, dist / sight, (a.x - unit.x) / sight, (a.y - unit.y) / sight]
                    ind = self.health_feats(ally[k], 4, a, self.shield_bits_ally) if o.obs_all_health else 4
                    if self.bits:
                        ally[k, ind + self.type_id(a, True)] = 1
                        ind += self.bits
                    if o.obs_last_action:
                        ally[k, ind:] = last_action[j]
            ind = self.health_feats(own, 0, unit, self.shield_bits_ally) if self.obs_own_health else 0
            if self.bits:
                own[ind + self.type_id(unit, True)] = 1
        out = np.concatenate([move, enemy.ravel(), ally.ravel(), own])
        return np.append(out, steps / self.sc.episode_limit) if o.obs_timestep_number else out

    @staticmethod
    def health_feats(row: np.ndarray, ind: int, unit: Unit, shield_bits: int) -> int:
        row[ind] = unit.health / unit.health_max
        if shield_bits:
            row[ind + 1] = unit.shield / unit.shield_max
        return ind + 1 + shield_bits

    # ------------------------------------------------------------------ state
    def state(self, agents, enemies, last_action: np.ndarray, steps: int) -> np.ndarray:
        o = self.o
        if o.obs_instead_of_state:
            return np.concatenate([self.obs_agent(agents, enemies, i, last_action, steps) for i in range(self.n)])
        ally = np.zeros((self.n, 4 + self.shield_bits_ally + self.bits))
        enemy = np.zeros((self.m, 3 + self.shield_bits_enemy + self.bits))
        cx, cy = self.map_x / 2, self.map_y / 2
        for al_id, a in enumerate(agents):
            if a.health > 0:
                cd = a.energy if self.is_medivac(a) else a.weapon_cooldown
                ally[al_id, :4] = [
                    a.health / a.health_max,
                    cd / a.max_cd,
                    (a.x - cx) / self.max_distance_x,
                    (a.y - cy) / self.max_distance_y,
                ]
                if self.shield_bits_ally:
                    ally[al_id, 4] = a.shield / a.shield_max
                if self.bits:
                    ally[al_id, self.type_id(a, True) - self.bits] = 1
        for e_id, e in enumerate(enemies):
            if e.health > 0:
                enemy[e_id, :3] = [
                    e.health / e.health_max,
                    (e.x - cx) / self.max_distance_x,
                    (e.y - cy) / self.max_distance_y,
                ]
                if self.shield_bits_enemy:
                    enemy[e_id, 3] = e.shield / e.shield_max
                if self.bits:
                    enemy[e_id, self.type_id(e, False) - self.bits] = 1
        out = np.concatenate([ally.ravel(), enemy.ravel()])
        out = np.append(out, last_action.ravel()) if o.state_last_action else out
        return np.append(out, steps / self.sc.episode_limit) if o.state_timestep_number else out

    # ------------------------------------------------------------------ reward and end
    def end_code(self, agents: list[Unit], enemies: list[Unit]) -> int | None:
        """update_units: -1 lost, 1 won, 0 both sides dead, None still going (MMM medivac rules)."""
        n_ally = sum(a.health > 0 for a in agents)
        n_enemy = sum(e.health > 0 for e in enemies)
        mmm = self.sc.map_type == "MMM"
        ally_fighters = [a for a in agents if a.health > 0 and not self.is_medivac(a)]
        enemy_left = [e for e in enemies if e.health > 0]
        only_enemy_medivac = mmm and len(enemy_left) == 1 and self.sc.units[enemy_left[0].name].healer
        if n_ally == 0 and n_enemy > 0 or mmm and not ally_fighters:
            return -1
        if n_ally > 0 and n_enemy == 0 or only_enemy_medivac:
            return 1
        return 0 if n_ally == 0 and n_enemy == 0 else None

    def reward_battle(self, prev: tuple[list[Unit], list[Unit]], now: tuple[list[Unit], list[Unit]]) -> float:
        o, neg = self.o, self.o.reward_negative_scale
        delta_deaths = delta_ally = delta_enemy = 0.0
        for p, u in zip(prev[0], now[0], strict=True):
            if p.health > 0:  # not dead so far
                if u.health == 0:
                    delta_deaths -= 0.0 if o.reward_only_positive else o.reward_death_value * neg
                    delta_ally += (p.health + p.shield) * neg
                else:
                    delta_ally += neg * (p.health + p.shield - u.health - u.shield)
        for p, u in zip(prev[1], now[1], strict=True):
            if p.health > 0:
                if u.health == 0:
                    delta_deaths += o.reward_death_value
                    delta_enemy += p.health + p.shield
                else:
                    delta_enemy += p.health + p.shield - u.health - u.shield
        if o.reward_only_positive:
            return abs(delta_enemy + delta_deaths)
        return delta_enemy + delta_deaths - delta_ally

    def step_reward(self, prev, now, code: int | None) -> float:
        """SMAC's step(): reward_battle (0 when sparse), the end bonus, then the scaling (sparse too)."""
        o = self.o
        reward = 0.0 if o.reward_sparse else self.reward_battle(prev, now)
        if code == 1:
            reward = 1.0 if o.reward_sparse else reward + o.reward_win
        elif code == -1:
            reward = -1.0 if o.reward_sparse else reward + o.reward_defeat
        if o.reward_scale:
            reward /= self.max_reward / o.reward_scale_rate
        return reward


# --------------------------------------------------------------------------- the run
def choose(avail: list[int], rng: np.random.Generator) -> int:
    """A random available action, biased so that battles end both ways: mostly focus fire on the lowest
    available target, else mostly a step east (toward the enemy spawn on most maps)."""
    ids = [a for a, ok in enumerate(avail) if ok]
    attacks = [a for a in ids if a >= N_NO_ATTACK]
    if attacks and rng.random() < 0.9:
        return attacks[0]
    if not attacks and avail[4] and rng.random() < 0.5:
        return 4
    return int(rng.choice(ids))


def check_smac_order(port: SmacPort, agents: list[Unit]) -> None:
    """At reset SMAC numbers agents by (unit type, x, y)."""
    keys = [(port.type_id(a, True) if port.bits else 0, a.x, a.y) for a in agents]
    assert keys == sorted(keys), keys


def run_parity(name: str, steps: int, n_envs: int = 2, seed: int = 0, **options) -> dict[str, int]:
    """Step ``name`` for ``steps`` steps, comparing every output with the port; returns event counts."""
    sc = get_scenario(name)
    sim = BatchedSim(name, n_envs=n_envs, seed=seed, **options)
    port = SmacPort(sc, sim.options)
    rng = np.random.default_rng(seed)
    last = np.zeros((n_envs, port.n, port.n_actions))  # SMAC's last_action, zeros at reset
    steps_taken = np.zeros(n_envs, int)
    counts = {"won": 0, "lost": 0, "draw": 0, "timeout": 0, "reward": 0}
    for b in range(n_envs):
        check_smac_order(port, port.units(sim.state, b)[0])
    for _ in range(steps):
        raw = sim.state.copy()
        obs, state, avail = sim.get_obs(), sim.get_state(), sim.get_avail_actions()
        actions = np.zeros((n_envs, port.n), np.int64)
        prev = [port.units(raw, b) for b in range(n_envs)]
        for b, (agents, enemies) in enumerate(prev):
            np.testing.assert_allclose(
                state[b],
                port.state(agents, enemies, last[b], steps_taken[b]),
                atol=ATOL,
                rtol=0,
                err_msg=f"{name} battle {b} state",
            )
            for i in range(port.n):
                want = port.avail_agent(agents, enemies, i)
                np.testing.assert_array_equal(avail[b, i], np.asarray(want, bool), err_msg=f"{name} {b}/{i} avail")
                np.testing.assert_allclose(
                    obs[b, i],
                    port.obs_agent(agents, enemies, i, last[b], steps_taken[b]),
                    atol=ATOL,
                    rtol=0,
                    err_msg=f"{name} battle {b} agent {i} obs",
                )
                actions[b, i] = choose(want, rng)
        res = sim.step(actions)
        last = np.eye(port.n_actions)[actions]
        steps_taken += 1
        for b in range(n_envs):
            now = port.units(sim.state, b)
            code = port.end_code(*now)
            reward = port.step_reward(prev[b], now, code)
            assert res.reward[b] == pytest.approx(reward, abs=ATOL, rel=1e-6), (name, b, code)
            timeout = code is None and steps_taken[b] >= sc.episode_limit
            assert (res.terminated[b], res.truncated[b], res.battle_won[b]) == (code is not None, timeout, code == 1)
            counts["reward"] += reward != 0
            counts[{1: "won", -1: "lost", 0: "draw", None: "timeout"}[code]] += code is not None or timeout
        done = res.terminated | res.truncated
        if done.any():
            sim.reset(done)
            last[done], steps_taken[done] = 0, 0
            for b in np.flatnonzero(done):
                check_smac_order(port, port.units(sim.state, b)[0])
    return counts


# maps whose default reward is the COMA paper's: the port is SMAC's, so they run with SMAC's reward
COMA_DEFAULT = {name for name in list_maps() if get_scenario(name).default_options.get("reward_kind") == "coma"}


@pytest.mark.parametrize("name", list_maps())
def test_default_options_match_smac(name: str) -> None:
    counts = run_parity(name, steps=150, **({"reward_kind": "smac"} if name in COMA_DEFAULT else {}))
    assert counts["reward"] > 0  # damage was dealt: the reward formula was exercised
    assert sum(counts[k] for k in ("won", "lost", "draw", "timeout")) > 0  # an episode ended: reset was exercised


@pytest.mark.parametrize("name", ["3m", "2s3z", "MMM", "2s_vs_1sc"])
def test_every_feature_flag_and_the_negative_reward_match_smac(name: str) -> None:
    flags = {
        "obs_last_action": True,
        "obs_pathing_grid": True,
        "obs_terrain_height": True,
        "obs_timestep_number": True,
        "state_timestep_number": True,
        "reward_only_positive": False,
        "obs_all_health": name != "2s3z",
    }  # 2s3z: own health only
    counts = run_parity(name, steps=100, seed=1, **flags)
    assert counts["reward"] > 0


def test_obs_instead_of_state_matches_smac() -> None:
    run_parity("8m", steps=40, seed=2, obs_instead_of_state=True, state_last_action=False)


def test_sparse_reward_is_scaled_like_smac() -> None:
    counts = run_parity("3m", steps=300, n_envs=4, seed=3, reward_sparse=True)
    assert counts["won"] > 0 and counts["lost"] > 0  # both signs of the sparse reward were compared


# --------------------------------------------------------------------------- the options that turn a rule off
def test_smac_rule_options_are_validated() -> None:
    from coma_dist.sim.options import make_options

    with pytest.raises(ValueError, match=r"attack_avail must be one of 'smac', 'can_damage', got 'damage'"):
        make_options(attack_avail="damage")
    with pytest.raises(ValueError, match=r"ally_order must be one of 'smac', 'spawn', got 'x'"):
        make_options(ally_order="x")
    with pytest.raises(
        ValueError,
        match=r"unknown simulator option 'ally_ordr' \(did you mean 'ally_order'\?\).*"
        r"attack_avail",
    ):
        BatchedSim("3m", ally_ordr="spawn")


def test_ally_order_spawn_keeps_the_spawn_grid() -> None:
    from coma_dist.sim.spawn import spawn_layout

    sc = get_scenario("MMM")
    grid = spawn_layout(sc)
    kept = BatchedSim("MMM", spawn_jitter=0.0, ally_order="spawn").state.unit_pos[0]
    np.testing.assert_array_equal(kept, grid)
    smac = BatchedSim("MMM", spawn_jitter=0.0).state.unit_pos[0]
    np.testing.assert_array_equal(smac[sc.n_agents :], grid[sc.n_agents :])  # enemies in spawn order
    for group in (slice(0, 2), slice(2, 9), slice(9, 10)):  # marauders, marines, medivac: same set, sorted
        want = sorted(map(tuple, grid[group].tolist()))
        assert list(map(tuple, smac[group].tolist())) == want


def test_an_attack_that_cannot_damage_is_harmless() -> None:
    """SMAC lets a marauder target the enemy medivac: it walks into reach and stands, never firing."""
    sim = BatchedSim("MMM", spawn_jitter=0.0)
    st = sim.state
    medivac, marauder = sim.n_agents + 9, 0
    st.unit_pos[0, marauder] = st.unit_pos[0, medivac] - np.array([3.0, 0.0], np.float32)
    health = st.unit_health[0, medivac]
    for _ in range(6):
        avail = sim.get_avail_actions()[0]
        assert avail[marauder, 6 + 9]  # available: alive and within 6
        actions = np.where(avail[:, 1], 1, 0)[None].astype(np.int64)
        actions[0, marauder] = 6 + 9
        sim.step(actions)
        if not st.unit_alive[0, marauder]:
            break
        assert st.unit_health[0, medivac] >= health  # never damaged by the marauder
        assert st.unit_shot[0, marauder] == -1 and st.unit_cooldown[0, marauder] <= 0
    assert sim.get_avail_actions()[0].shape == (sim.n_agents, sim.n_actions)
