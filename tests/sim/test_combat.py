"""Tiny worlds for combat: build a sim, place a few units, step once, assert exact numbers."""

from __future__ import annotations

import numpy as np
import pytest

from coma_dist.sim.consts import make_consts
from coma_dist.sim.engine import BatchedSim
from coma_dist.sim.maps import load_map_file
from tests.helpers.sim_worlds import splash_map, world


def act(sim: BatchedSim, *actions: int):
    a = np.ones((1, sim.n_agents), np.int64)
    a[0, : len(actions)] = actions
    a[0, ~sim.state.unit_alive[0, : sim.n_agents]] = 0
    return sim.step(a)


def test_stalker_vs_stalker_shield_then_armour() -> None:
    # 2s3z: allies 0-1 stalkers, enemies 5-6 stalkers; 6 apart (reach 6 + 2 * 0.625)
    sim = world("2s3z", {0: (10, 16), 5: (16, 16)})
    act(sim, 6)
    st = sim.state
    assert st.unit_shield[0, 5] == 80 - 18 and st.unit_health[0, 5] == 80  # 13 + 5 armored, all absorbed
    # 6 away is outside the enemy's scan range (5 + 0.625), but it retaliates against its attacker
    # at once (it sees the order at loop 0)
    assert st.unit_shield[0, 0] == 80 - 18
    st.unit_shield[0, 5] = 10
    st.unit_cooldown[0, [0, 5]] = 0
    act(sim, 6)
    assert st.unit_shield[0, 0] == 80 - 18 * 2
    assert st.unit_shield[0, 5] == 0 and st.unit_health[0, 5] == 80 - (18 - 10 - 1)  # rest 8, armour 1


def test_two_attackers_share_one_shield_in_slot_order() -> None:
    sim = world("2s3z", {0: (10, 15.5), 1: (10, 16.5), 5: (15, 16)})
    st = sim.state
    st.unit_shield[0, 5] = 10
    act(sim, 6, 6)
    # slot 0: 10 absorbed, 8 - 1 = 7 hp; slot 1: no shield left, 18 - 1 = 17 hp
    assert st.unit_shield[0, 5] == 0 and st.unit_health[0, 5] == 80 - 24


def test_zealot_two_hits_armour_per_hit() -> None:
    # 2s3z enemy zealot (slot 7) on ally stalker 0, touching (reach 0.1 + 0.5 + 0.625)
    sim = world("2s3z", {0: (10, 16), 7: (11.1, 16)})
    st = sim.state
    st.unit_shield[0, 0] = 5
    act(sim, 1)
    # hit 1: 5 absorbed, 3 - 1 armour = 2 hp; hit 2: 8 - 1 = 7 hp
    assert st.unit_shield[0, 0] == 0 and st.unit_health[0, 0] == 80 - 9


def test_half_point_minimum_after_armour() -> None:
    sim = world("3m", {0: (10, 16), 3: (15, 16)})
    sim.tables.armor[:] = 10.0  # marine 6 damage vs armour 10 still does 0.5
    # the per-pair tables derive from the armour
    sim.k = make_consts(sim.tables, sim.scenario, sim.n_envs, sim.options)
    act(sim, 6)
    assert sim.state.unit_health[0, 3] == 45 - 0.5


def test_marine_fire_rate_matches_sc2_period() -> None:
    sim = world("3m", {0: (10, 16), 3: (15, 16)})
    st = sim.state
    st.unit_health[0, [0, 3]] = 1e6
    shots = 0
    for _ in range(200):
        st.step_count[0] = 0  # stay clear of the episode limit
        act(sim, 6)
        shots += int(st.unit_shot[0, 0] == 3)
    assert shots == pytest.approx(200 * 0.5 / 0.861, abs=1)  # one shot every 1.72 steps
    assert st.unit_health[0, 3] == 1e6 - 6 * shots


@pytest.mark.parametrize(("gap", "moved"), [(5.74, 0.0), (5.9, 0.15)])
def test_ranges_edge_to_edge(gap: float, moved: float) -> None:
    # marine reach = 5 + 0.375 + 0.375 = 5.75; beyond it the attacker walks to the edge and fires
    sim = world("3m", {0: (10, 16), 3: (10 + gap, 16)})
    act(sim, 6)
    st = sim.state
    assert st.unit_pos[0, 0, 0] == pytest.approx(10 + moved, abs=1e-5)
    assert st.unit_health[0, 3] == 45 - 6


def _duel(cooldowns: tuple[float, float], seed: int = 0, n_envs: int = 1) -> BatchedSim:
    """Ally marine 0 and enemy marine 3, 5 apart (in reach 5.75), 3 HP each, shooting each other."""
    sim = BatchedSim("3m", n_envs=n_envs, seed=seed)
    st = sim.state
    for b in range(n_envs):
        st.unit_alive[b, [1, 2, 4, 5]] = False
        st.unit_health[b, [1, 2, 4, 5]] = 0
        st.unit_pos[b, 0], st.unit_pos[b, 3] = (10, 16), (15, 16)
        st.unit_pos[b, [1, 2, 4, 5]] = [(1, 2), (1, 4), (30, 2), (30, 4)]
    st.unit_health[:, [0, 3]] = 3
    st.unit_cooldown[:, [0, 3]] = cooldowns
    st.unit_target[:, 3] = 0
    return sim


def test_unit_killed_earlier_in_the_step_does_not_fire() -> None:
    sim = _duel((0.1, 0.3))  # the ally is ready at loop 2 (0.125 s), the enemy at loop 5 (0.3125 s)
    res = sim.step(np.array([[6, 0, 0]]))
    st = sim.state
    assert res.battle_won[0] and st.unit_health[0, 0] == 3  # the dead enemy never fired
    assert not st.unit_alive[0, 3] and st.unit_shot[0, 0] == 3 and st.unit_shot[0, 3] == -1
    # the ally reloads from the moment its weapon was ready (0.1 s): 0.1 + 0.861 - 0.5 left
    assert st.unit_cooldown[0, 0] == pytest.approx(0.1 + 0.861 - 0.5)
    sim = _duel((0.3, 0.1))  # reversed: the enemy shoots first and the ally's shot is lost
    res = sim.step(np.array([[6, 0, 0]]))
    assert res.terminated[0] and not res.battle_won[0] and sim.state.unit_health[0, 3] == 3


def test_same_loop_ties_are_random_and_reproducible() -> None:
    # both ready at loop 1 (0.02 and 0.06 s fall in the same loop): one survives, chosen per battle
    runs = []
    for _ in range(2):
        sim = _duel((0.02, 0.06), seed=5, n_envs=64)
        res = sim.step(np.tile([6, 0, 0], (64, 1)))
        runs.append(res.battle_won.copy())
        assert res.terminated.all()
        assert (sim.state.unit_alive[:, [0, 3]].sum(1) == 1).all()  # never a mutual kill
    np.testing.assert_array_equal(runs[0], runs[1])
    assert 10 < runs[0].sum() < 54  # both orders happen
    for i in (0, 7):  # battle i of the batch equals the same battle alone with seed + i
        alone = _duel((0.02, 0.06), seed=5 + i)
        assert alone.step(np.array([[6, 0, 0]])).battle_won[0] == runs[0][i]


def test_walking_into_reach_fires_on_arrival_and_reloads_from_it() -> None:
    # 5.9 apart, reach 5.75: alone, the marine would walk 0.15 (0.067 s) and fire at loop 2 (0.125 s);
    # the enemy answers the attack order and walks toward it too, so they close 0.28 by loop 1
    sim = world("3m", {0: (10, 16), 3: (15.9, 16)})
    sim.state.unit_cooldown[0, 3] = 5.0  # the enemy holds its fire
    act(sim, 6)
    assert sim.state.unit_health[0, 3] == 45 - 6
    assert sim.state.unit_cooldown[0, 0] == pytest.approx(1 / 16 + 0.861 - 0.5)
    sim = world("3m", {0: (10, 16), 3: (15.9, 16)})
    step_len = sim.k.move.step_len * np.array([1, 1, 1, 0, 1, 1], np.float32)  # the enemy cannot walk
    sim.k.move = sim.k.move._replace(step_len=step_len)
    sim.state.unit_cooldown[0, 3] = 5.0
    act(sim, 6)
    assert sim.state.unit_cooldown[0, 0] == pytest.approx(2 / 16 + 0.861 - 0.5)


def test_shield_regen_after_ten_seconds() -> None:
    sim = world("2s3z", {0: (10, 16), 5: (28, 16)})
    st = sim.state
    st.unit_shield[0, 0] = 10
    st.unit_since_hit[0, 0] = 9.8
    act(sim, 1)
    assert st.unit_shield[0, 0] == pytest.approx(10 + 2 * 0.3)  # 10.3 s unhurt: 0.3 s of 2/s
    act(sim, 1)
    assert st.unit_shield[0, 0] == pytest.approx(10.6 + 1.0)


def test_zerg_regen_and_static_spine() -> None:
    sim = world("2s_vs_1sc", {0: (13.9, 11.0), 2: (13.92, 20.04)})
    st = sim.state
    st.unit_health[0, 2] = 100
    act(sim, 1)
    assert st.unit_health[0, 2] == pytest.approx(100 + 0.2734 * 0.5)
    np.testing.assert_allclose(st.unit_pos[0, 2], (13.92, 20.04), atol=1e-5)


def test_spine_crawler_reach() -> None:
    # spine reach 7 + 1.125 + 0.625 = 8.75 centre to centre; scan 10
    sim = world("2s_vs_1sc", {0: (13.92, 20.04 - 8.7), 2: (13.92, 20.04)})
    act(sim, 1)
    assert sim.state.unit_health[0, 0] == 80 and sim.state.unit_shield[0, 0] == 80 - 30


def test_medivac_heals_with_energy() -> None:
    # MMM: ally 2 marine, ally 9 medivac (heal ally j = action 6 + j)
    sim = world("MMM", {2: (10, 16), 9: (11, 16), 12: (28, 16)})
    st = sim.state
    st.unit_health[0, 2] = 20
    act(sim, 0, 0, 1, 0, 0, 0, 0, 0, 0, 6 + 2)
    assert st.unit_health[0, 2] == pytest.approx(20 + 9 * 0.5)
    assert st.unit_energy[0, 9] == pytest.approx(50 - 4.5 / 3 + 0.5625 * 0.5)


def test_colossus_line_splash(tmp_path) -> None:
    sc = load_map_file(splash_map(tmp_path, "zergling"))
    # colossus at x 10 shoots east at ling 2 (x 17); lings 3 and 4 sit on the beam (perpendicular) / off it
    sim = world(sc, {0: (10, 16), 2: (17, 16), 3: (17, 17.2), 4: (17.9, 16)})
    act(sim, 6, 0)
    hp = sim.state.unit_health[0]
    regen = 0.2734 * 0.5
    # 2 hits x 15 (10 + 5 vs light) on the target and on the ling 1.2 to its side (beam 2.8 long)
    assert hp[2] == pytest.approx(35 - 30 + regen) and hp[3] == pytest.approx(35 - 30 + regen)
    assert hp[4] == 35  # 0.9 along the shot: outside the 0.3 wide beam


def test_baneling_burst_and_suicide(tmp_path) -> None:
    sc = load_map_file(splash_map(tmp_path, "marine"))
    sim = world(sc, {1: (10, 16), 2: (10.9, 16), 3: (12.0, 16), 4: (13.5, 16)})
    act(sim, 0, 6)
    st = sim.state
    assert not st.unit_alive[0, 1]  # the baneling is spent
    assert st.unit_shot[0, 1] == 2
    # burst radius 2.2 + 0.375 around the baneling: marines at 0.9 and 2.0 are hit (16 + 19 light)
    assert st.unit_health[0, 2:5].tolist() == [10, 10, 45]
