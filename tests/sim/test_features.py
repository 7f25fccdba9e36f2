"""FeatureBuilder: SMAC layouts, exact values, masks and option flags (smac-reference §3-§5)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from coma_dist.sim.features import FeatureBuilder, offsets
from coma_dist.sim.options import make_options
from tests.helpers.tiny_worlds import make_state, make_tables, marines, mmm, random_state, scenario, stalkers_zealots

# map -> (hand-built tables, SMAC obs size, SMAC state size), §1a with SMAC default flags
MAPS = {
    "3m": (lambda: marines(3), 30, 48),
    "8m": (lambda: marines(8), 80, 168),
    "2s3z": (lambda: stalkers_zealots(2, 3), 80, 120),
    "3s5z": (lambda: stalkers_zealots(3, 5), 128, 216),
    "2s_vs_1sc": (lambda: make_tables(["stalker"] * 2, ["spine_crawler"]), 17, 27),
    "3s_vs_5z": (lambda: make_tables(["stalker"] * 3, ["zealot"] * 5), 48, 68),
    "MMM": (mmm, 160, 290),
    "5m_vs_6m": (lambda: marines(5, 6), 55, 98),
    "8m_vs_9m": (lambda: marines(8, 9), 85, 179),
    # 27m_vs_30m from the §3/§4 formulas: move 4 + 30 enemies x 5 + 26 allies x 5 + own 1; 27x4 + 30x3 + 27x36
    "27m_vs_30m": (lambda: marines(27, 30), 4 + 30 * 5 + 26 * 5 + 1, 27 * 4 + 30 * 3 + 27 * 36),
}


def builder(tables, limit: int = 60, **options) -> FeatureBuilder:
    return FeatureBuilder(tables, scenario(episode_limit=limit, tables=tables), make_options(**options))


# --------------------------------------------------------------------------- slow reference (§3-§5)
def last_onehot(fb: FeatureBuilder, action: int) -> list[float]:
    """One-hot of a last action; -1 (no action yet, after reset) is all zero as in SMAC."""
    return [float(action == a) for a in range(fb.n_actions)]


def ref_avail(fb: FeatureBuilder, s, b: int, i: int) -> np.ndarray:
    t, n, m = fb.tables, fb.n, fb.m
    out = np.zeros(6 + m, bool)
    if not s.unit_alive[b, i]:
        out[0] = True
        return out
    out[1] = True
    x, y = (float(v) for v in s.unit_pos[b, i])
    for d, (dx, dy) in enumerate([(0, 1), (0, -1), (1, 0), (-1, 0)]):
        cx, cy = int(x + dx), int(y + dy)  # SMAC truncates first, then checks bounds
        out[2 + d] = 0 <= cx < 32 and 0 <= cy < 32 and bool(t.pathable[cy, cx])
    for k in range(m):
        j = k if t.healer[i] else n + k
        if j >= n + m or (t.healer[i] and (j >= n or t.healer[j])):
            continue
        d = math.dist(s.unit_pos[b, i], s.unit_pos[b, j])
        ok = t.healer[i] or fb.options.attack_avail == "smac" or t.damage[i, j] > 0
        out[6 + k] = bool(s.unit_alive[b, j]) and d <= t.shoot_range and ok
    return out


def ref_obs(fb: FeatureBuilder, s, b: int, i: int) -> np.ndarray:
    t, n, m, o, bits = fb.tables, fb.n, fb.m, fb.options, fb.bits
    if not s.unit_alive[b, i]:  # all zero but SMAC's timestep
        dead = np.zeros(fb.obs_size, np.float32)
        if o.obs_timestep_number:
            dead[-1] = s.step_count[b] / fb.episode_limit
        return dead
    avail = ref_avail(fb, s, b, i)
    feats = list(avail[2:6].astype(float))
    x, y = (int(v) for v in s.unit_pos[b, i])
    offs = [(0, 4), (0, -4), (4, 0), (-4, 0), (2, 2), (-2, -2), (2, -2), (-2, 2)]
    pts = [(x + ox, y + oy) for ox, oy in offs]
    if o.obs_pathing_grid:
        feats += [float(t.pathable[py, px]) if 0 <= px < 32 and 0 <= py < 32 else 1.0 for px, py in pts]
    if o.obs_terrain_height:
        feats += [1.0] * 9

    def health(j: int, shields: bool) -> list[float]:
        return [s.unit_health[b, j] / t.health_max[j]] + ([s.unit_shield[b, j] / t.shield_max[j]] if shields else [])

    def unit(j: int, first: float, shields: bool, last: bool) -> list[float]:
        d = math.dist(s.unit_pos[b, i], s.unit_pos[b, j])
        width = 4 + (1 + shields) * o.obs_all_health + bits + last * fb.n_actions
        if not (d < 9 and s.unit_alive[b, j]):
            return [0.0] * width
        dx, dy = s.unit_pos[b, j] - s.unit_pos[b, i]
        row = [first, d / 9, dx / 9, dy / 9]
        if o.obs_all_health:
            row += health(j, shields)
        row += list(np.eye(bits)[t.type_id[j]]) if bits else []
        return row + (last_onehot(fb, s.last_actions[b, j]) if last else [])

    for e in range(m):
        feats += unit(n + e, float(avail[6 + e]), t.enemy_shields, False)
    for j in [j for j in range(n) if j != i]:
        feats += unit(j, 1.0, t.ally_shields, o.obs_last_action)
    feats += health(i, t.ally_shields)
    feats += list(np.eye(bits)[t.type_id[i]]) if bits else []
    feats += [s.step_count[b] / fb.episode_limit] if o.obs_timestep_number else []
    return np.asarray(feats, np.float32)


def ref_state(fb: FeatureBuilder, s, b: int) -> np.ndarray:
    t, n, bits = fb.tables, fb.n, fb.bits
    rows: list[float] = []
    for j in range(fb.u):
        ally = j < n
        shields = t.ally_shields if ally else t.enemy_shields
        width = (4 if ally else 3) + shields + bits
        if not s.unit_alive[b, j]:
            rows += [0.0] * width
            continue
        row = [s.unit_health[b, j] / t.health_max[j]]
        if ally:
            cd = s.unit_energy[b, j] if t.healer[j] else max(s.unit_cooldown[b, j], 0) * 16
            row.append(cd / t.max_cd_norm[j])
        row += [(s.unit_pos[b, j, 0] - 16) / 32, (s.unit_pos[b, j, 1] - 16) / 32]
        row += [s.unit_shield[b, j] / t.shield_max[j]] if shields else []
        rows += row + (list(np.eye(bits)[t.type_id[j]]) if bits else [])
    if fb.options.state_last_action:
        rows += [v for j in range(n) for v in last_onehot(fb, s.last_actions[b, j])]
    if fb.options.state_timestep_number:
        rows.append(s.step_count[b] / fb.episode_limit)
    return np.asarray(rows, np.float32)


# --------------------------------------------------------------------------- sizes
@pytest.mark.parametrize("name", list(MAPS))
def test_sizes_match_smac_reference(name):
    make, obs, state = MAPS[name]
    fb = builder(make())
    assert (fb.obs_size, fb.state_size, fb.n_actions) == (obs, state, 6 + fb.m)
    assert sum(w for _, w in fb.layout_obs()) == obs and sum(w for _, w in fb.layout_state()) == state


@pytest.mark.parametrize("name", list(MAPS))
def test_sizes_on_real_maps(name):
    from coma_dist.sim import engine

    sim = engine.BatchedSim(name, n_envs=2)
    _, obs, state = MAPS[name]
    assert (sim.features.obs_size, sim.features.state_size) == (obs, state)
    assert sim.get_obs().shape == (2, sim.n_agents, obs) and sim.get_state().shape == (2, state)
    assert sim.get_avail_actions().shape == (2, sim.n_agents, 6 + sim.n_enemies)


@pytest.mark.parametrize(
    "flags, d_obs, d_state",
    [
        ({"obs_last_action": True}, lambda n, a: (n - 1) * a, lambda n, a: 0),
        ({"obs_pathing_grid": True}, lambda n, a: 8, lambda n, a: 0),
        ({"obs_terrain_height": True}, lambda n, a: 9, lambda n, a: 0),
        ({"obs_timestep_number": True}, lambda n, a: 1, lambda n, a: 0),
        ({"state_last_action": False}, lambda n, a: 0, lambda n, a: -n * a),
        ({"state_timestep_number": True}, lambda n, a: 0, lambda n, a: 1),
    ],
)
def test_option_flags_change_sizes(flags, d_obs, d_state):
    t = stalkers_zealots()
    base, fb = builder(t), builder(t, **flags)
    assert fb.obs_size - base.obs_size == d_obs(t.n_agents, base.n_actions)
    assert fb.state_size - base.state_size == d_state(t.n_agents, base.n_actions)
    s = random_state(t, 8)
    assert fb.obs(s).shape == (8, t.n_agents, fb.obs_size) and fb.state(s).shape == (8, fb.state_size)


def test_obs_all_health_off_and_obs_instead_of_state():
    t = stalkers_zealots()
    fb = builder(t, obs_all_health=False, obs_own_health=False)
    assert fb.obs_size == 4 + 5 * (4 + 2) + 4 * (4 + 2) + 2  # no health/shield in rows or own feats
    fb = builder(t, obs_instead_of_state=True)
    s = random_state(t, 4)
    assert fb.state_size == t.n_agents * fb.obs_size
    np.testing.assert_array_equal(fb.state(s), fb.obs(s).reshape(4, -1))


# --------------------------------------------------------------------------- exact values
FLAG_SETS = [
    {},
    {
        "obs_last_action": True,
        "obs_pathing_grid": True,
        "obs_terrain_height": True,
        "obs_timestep_number": True,
        "state_timestep_number": True,
        "state_last_action": False,
    },
]


@pytest.mark.parametrize("make", [lambda: marines(3), stalkers_zealots, mmm, lambda: mmm(2), lambda: marines(5, 6)])
@pytest.mark.parametrize("flags", FLAG_SETS)
def test_matches_slow_reference(make, flags):
    t = make()
    fb = builder(t, limit=50, **flags)
    s = random_state(t, 24, seed=3)
    s.last_actions[::3, 0] = -1  # before the first step: no last action
    obs, state, avail = fb.obs(s), fb.state(s), fb.avail(s)
    assert obs.dtype == np.float32 and state.dtype == np.float32 and avail.dtype == bool
    for b in range(24):
        np.testing.assert_allclose(state[b], ref_state(fb, s, b), atol=1e-6)
        for i in range(t.n_agents):
            np.testing.assert_array_equal(avail[b, i], ref_avail(fb, s, b, i))
            np.testing.assert_allclose(obs[b, i], ref_obs(fb, s, b, i), atol=1e-6)


def test_hand_placed_marines_slot_values():
    t = marines(3)
    pos = [(10, 16), (12, 16), (10, 20), (13, 19), (15, 16), (18.5, 16)]
    s = make_state(t, pos)
    s.unit_health[0, 4] = 22.5
    fb = builder(t)
    o = fb.obs(s)[0, 0]
    blocks, en, al = offsets(fb.layout_obs()), offsets(fb.enemy_row()), offsets(fb.ally_row())

    def get(block: str, row: dict, feat: str) -> float:
        return float(o[blocks[block]][row[feat]][0])

    assert get("enemy_0", en, "available") == 1 and get("enemy_0", en, "dist") == pytest.approx(math.sqrt(18) / 9)
    assert (get("enemy_0", en, "dx"), get("enemy_0", en, "dy")) == (pytest.approx(3 / 9), pytest.approx(3 / 9))
    assert get("enemy_1", en, "available") == 1 and get("enemy_1", en, "health") == pytest.approx(0.5)
    assert get("enemy_2", en, "available") == 0 and get("enemy_2", en, "dist") == pytest.approx(8.5 / 9)
    assert get("ally_0", al, "visible") == 1 and get("ally_0", al, "dx") == pytest.approx(2 / 9)  # agent 1
    assert get("ally_1", al, "dy") == pytest.approx(4 / 9)  # agent 2
    assert float(o[blocks["own"]][0]) == 1.0
    st = fb.state(s)[0]
    sb = offsets(fb.layout_state())
    assert st[sb["ally_1"]][2] == pytest.approx((12 - 16) / 32) and st[sb["enemy_1"]][0] == pytest.approx(0.5)


def test_shields_and_type_bits_in_the_right_slots():
    t = stalkers_zealots(2, 3)  # allies stalker 0 / zealot 1, enemies swapped as in SMAC
    pos = [(10, 16), (11, 16), (10, 17), (10, 15), (9, 16), (12, 16), (13, 16), (12, 17), (12, 15), (11, 17)]
    s = make_state(t, pos)
    s.unit_shield[0, 5] = 20.0  # enemy 0, a stalker (shield max 80)
    fb = builder(t)
    o = fb.obs(s)[0, 0]
    blocks, en, al, own = (offsets(x) for x in (fb.layout_obs(), fb.enemy_row(), fb.ally_row(), fb.own_row()))
    e0, e3 = o[blocks["enemy_0"]], o[blocks["enemy_3"]]
    assert e0[en["shield"]][0] == pytest.approx(0.25)
    np.testing.assert_array_equal(e0[en["type"]], [0, 1])  # enemy stalker has SMAC id 1
    np.testing.assert_array_equal(e3[en["type"]], [1, 0])  # enemy zealot has SMAC id 0
    np.testing.assert_array_equal(o[blocks["ally_1"]][al["type"]], [0, 1])  # agent 2 is a zealot
    np.testing.assert_array_equal(o[blocks["own"]][own["type"]], [1, 0])
    assert o[blocks["own"]][own["shield"]][0] == 1.0


def test_sight_is_strict_and_dead_units_are_zero():
    t = marines(3)
    s = make_state(t, [(10, 16), (19, 16), (10, 10), (18.99, 16), (19, 17), (25, 16)])
    fb = builder(t)
    o = fb.obs(s)[0, 0]
    blocks = offsets(fb.layout_obs())
    assert not o[blocks["ally_0"]].any()  # agent 1 at exactly 9: not visible
    assert o[blocks["enemy_0"]][1] == pytest.approx(8.99 / 9)
    s.unit_alive[0, [2, 3]] = False
    s.unit_health[0, [2, 3]] = 0
    o, st = fb.obs(s), fb.state(s)[0]  # positions unchanged but alive changed: the cache must notice
    assert not o[0, 2].any() and not o[0, 0][blocks["enemy_0"]].any()
    sb = offsets(fb.layout_state())
    assert not st[sb["ally_2"]].any() and not st[sb["enemy_0"]].any()


def test_values_in_range_and_batch_rows_independent():
    t = mmm()
    fb = builder(t)
    s = random_state(t, 64, seed=1)
    obs, state = fb.obs(s), fb.state(s)
    assert np.isfinite(obs).all() and obs.min() >= -1 and obs.max() <= 1
    sb = offsets(fb.layout_state())
    pos_cols = [sb[f"ally_{i}"].start + k for i in range(t.n_agents) for k in (2, 3)]
    assert np.abs(state[:, pos_cols]).max() <= 0.5
    one = fb.obs(s.take(5))
    np.testing.assert_array_equal(one[0], obs[5])


# --------------------------------------------------------------------------- masks
def test_masks_dead_range_bounds_and_pathing():
    t = marines(3)
    # agent 0 in the open, agent 1 at the east edge, agent 2 on the band's south edge (y 8.5: south blocked)
    pos = [(10, 16), (31.5, 12), (20, 8.5), (16, 16), (10, 22.01), (26, 8.5)]
    s = make_state(t, pos)
    fb = builder(t)
    a = fb.avail(s)[0]
    assert a[0].tolist() == [0, 1, 1, 1, 1, 1, 1, 0, 0]  # enemy 0 at exactly 6: available (<=)
    assert a[1, 4] == 0 and a[1, [2, 3, 5]].all()  # east probe cell x = 32 is out of bounds
    s.unit_pos[0, 1] = (0.5, 12)
    assert fb.avail(s)[0, 1, 5]  # SMAC quirk: int(-0.5) = 0 is in bounds, so west stays available
    assert a[2, 3] == 0 and a[2, 2] == 1 and a[2, 8] == 1  # south probe at y 7.5 is unpathable
    s.unit_alive[0, 0] = False
    s.unit_alive[0, 5] = False
    a = fb.avail(s)[0]
    assert a[0].tolist() == [1] + [0] * 8
    assert a[2, 8] == 0  # dead enemy cannot be attacked
    np.testing.assert_array_equal(fb.obs(s)[0, 1, :4], a[1, 2:6])  # move feats are the move mask


def test_mask_healer_targets_and_cannot_hit():
    t = mmm()  # slot 0 medivac, 1-2 marauders, 3-9 marines; enemies the same from slot 10
    pos = np.zeros((20, 2), np.float32)
    pos[:10] = [(10 + 0.5 * k, 16) for k in range(10)]
    pos[9] = (25, 16)  # ally 9 out of heal range
    pos[10:] = [(13 + 0.3 * k, 17) for k in range(10)]
    s = make_state(t, pos)
    s.unit_alive[0, 3] = False
    a = builder(t).avail(s)[0]
    heal = a[0, 6:]
    assert heal.tolist() == [0, 1, 1, 0, 1, 1, 1, 1, 1, 0]  # not itself (healer), not dead 3, not far 9
    assert a[1, 6] == 1 and a[1, 7] == 1  # SMAC: a marauder may target the enemy medivac it cannot damage
    assert a[4, 6] == 1  # a marine can
    a = builder(t, attack_avail="can_damage").avail(s)[0]
    assert a[1, 6] == 0 and a[1, 7] == 1 and a[4, 6] == 1  # the option keeps only targets it can damage
    assert a[0, 6:].tolist() == heal.tolist()  # heal targets do not depend on it


def test_avail_is_a_copy():
    t = marines(3)
    fb = builder(t)
    s = random_state(t, 4)
    a = fb.avail(s)
    a[:] = False
    assert fb.avail(s).any()


@pytest.mark.parametrize("name", ["2s3z", "MMM", "2s_vs_1sc", "3s_vs_5z"])
def test_matches_slow_reference_on_real_maps(name):
    from coma_dist.policies.scripted import make_policy
    from coma_dist.sim import engine

    sim = engine.BatchedSim(name, n_envs=8, seed=1, spawn_jitter=1.0, obs_pathing_grid=True)
    policy = make_policy("attack_nearest", sim, seed=0)
    fb = sim.features
    for _ in range(12):
        sim.step(policy(sim))
    s = sim.state
    obs, state, avail = sim.get_obs(), sim.get_state(), sim.get_avail_actions()
    for b in range(8):
        np.testing.assert_allclose(state[b], ref_state(fb, s, b), atol=1e-6)
        for i in range(sim.n_agents):
            np.testing.assert_array_equal(avail[b, i], ref_avail(fb, s, b, i))
            np.testing.assert_allclose(obs[b, i], ref_obs(fb, s, b, i), atol=1e-6)


def test_state_positions_use_the_playable_area_and_heights_the_map():
    import dataclasses

    base = marines(3)
    t = dataclasses.replace(
        base, playable_area=(0.0, 8.0, 32.0, 24.0), terrain_height=np.full((32, 32), 0.25, np.float32)
    )
    pos = [(10, 16), (12, 20), (1, 16), (16, 16), (20, 12), (24, 8)]
    s = make_state(t, pos)
    sb = offsets(builder(t).layout_state())
    st = builder(t).state(s)[0]
    # SMAC: (x - map_x / 2) / playable width, (y - map_y / 2) / playable height
    assert st[sb["ally_1"]][2:4].tolist() == pytest.approx([(12 - 16) / 32, (20 - 16) / 16])
    assert st[sb["enemy_2"]][1:3].tolist() == pytest.approx([(24 - 16) / 32, (8 - 16) / 16])
    fb = builder(t, obs_terrain_height=True)
    terrain = fb.obs(s)[0, :, offsets(fb.layout_obs())["terrain"]]
    assert terrain[0].tolist() == [0.25] * 9  # inside the map: the map's height
    assert terrain[2].tolist() == [0.25, 0.25, 0.25, 1.0, 0.25, 1.0, 0.25, 1.0, 0.25]  # x - 4, x - 2 < 0 read 1


def test_last_action_before_the_first_step_is_all_zero():
    t = marines(3)
    fb = builder(t, obs_last_action=True)
    s = make_state(t, [(10, 16), (11, 16), (12, 16), (30, 16), (30, 17), (30, 18)])
    s.last_actions[:] = [[-1, 1, 7]]
    o, st = fb.obs(s)[0, 0], fb.state(s)[0]
    blocks, al = offsets(fb.layout_obs()), offsets(fb.ally_row())
    np.testing.assert_array_equal(o[blocks["ally_0"]][al["last_action"]], np.eye(9)[1])  # agent 1: stop
    np.testing.assert_array_equal(o[blocks["ally_1"]][al["last_action"]], np.eye(9)[7])
    assert not fb.obs(s)[0, 1][blocks["ally_0"]][al["last_action"]].any()  # agent 0 has no action yet
    la = st[offsets(fb.layout_state())["last_actions"]].reshape(3, 9)
    np.testing.assert_array_equal(la, [np.zeros(9), np.eye(9)[1], np.eye(9)[7]])
