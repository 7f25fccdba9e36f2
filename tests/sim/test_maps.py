"""Maps as data: SMAC's registry facts, spawns, grids, and errors naming the file and the field."""

from __future__ import annotations

import numpy as np
import pytest

from coma_dist.registry import UnknownNameError
from coma_dist.sim.maps import get_scenario, list_maps, load_map_file
from coma_dist.sim.spawn import spawn_layout
from coma_dist.sim.tables import build_tables
from coma_dist.sim.units import DataError

# map: (agents, enemies, limit, bits, n_actions, max_reward)  smac-reference §1a
SMAC = {
    "3m": (3, 3, 60, 0, 9, 365),
    "8m": (8, 8, 120, 0, 14, 640),
    "2s3z": (5, 5, 120, 2, 11, 1020),
    "3s5z": (8, 8, 150, 2, 14, 1510),
    "2s_vs_1sc": (2, 1, 300, 0, 7, 510),
    "3s_vs_5z": (3, 5, 250, 0, 11, 1000),
    "MMM": (10, 10, 150, 3, 16, 1015),
    "5m_vs_6m": (5, 6, 70, 0, 12, 530),
    "8m_vs_9m": (8, 9, 120, 0, 15, 695),
    "27m_vs_30m": (27, 30, 180, 0, 36, None),
}
SIZES = {
    "3m": (30, 48),
    "8m": (80, 168),
    "2s3z": (80, 120),
    "3s5z": (128, 216),
    "2s_vs_1sc": (17, 27),
    "3s_vs_5z": (48, 68),
    "MMM": (160, 290),
    "5m_vs_6m": (55, 98),
    "8m_vs_9m": (85, 179),
}
BW = {"bw_3m": 4.8, "bw_5m": 4.8, "bw_5w": 6.3, "bw_2d_3z": 5.2}  # the first ally's range + 2 radii + 0.1


def test_every_map_is_listed() -> None:
    assert sorted(list_maps()) == sorted([*SMAC, *BW])


@pytest.mark.parametrize("name", sorted(SMAC))
def test_smac_registry_facts(name: str) -> None:
    n, m, limit, bits, n_actions, max_reward = SMAC[name]
    sc = get_scenario(name)
    assert (sc.n_agents, sc.n_enemies, sc.episode_limit, sc.unit_type_bits) == (n, m, limit, bits)
    assert 6 + sc.n_enemies == n_actions
    assert (sc.sight_range, sc.shoot_range, sc.map_size) == (9, 6, (32.0, 32.0))
    t = build_tables(sc)
    if max_reward is not None:
        assert t.max_reward == max_reward
    if name != "2s_vs_1sc":
        assert sc.attack_point == (9.0, 16.0)


@pytest.mark.parametrize("name", sorted(SIZES))
def test_obs_and_state_sizes_match_smac(name: str) -> None:
    from coma_dist.sim import features

    sc = get_scenario(name)
    from coma_dist.sim.options import make_options

    fb = features.FeatureBuilder(build_tables(sc), sc, make_options())
    assert (fb.obs_size, fb.state_size) == SIZES[name]


def test_type_ids_follow_smac() -> None:
    t = build_tables(get_scenario("2s3z"))
    assert t.type_id.tolist() == [0, 0, 1, 1, 1, 1, 1, 0, 0, 0]  # SMAC enemies: zealot 0, stalker 1
    t = build_tables(get_scenario("MMM"))
    assert t.type_id.tolist() == [0, 0, 1, 1, 1, 1, 1, 1, 1, 2] * 2


@pytest.mark.parametrize("name", sorted(BW))
def test_coma_maps(name: str) -> None:
    sc = get_scenario(name)
    assert sc.roster == "bw" and sc.default_options == {"reward_kind": "coma"}
    assert sc.sight_range == sc.shoot_range == BW[name]
    t = build_tables(sc)  # field of view = weapon reach between two of the map's first unit type (edge to edge)
    assert float(t.attack_range[0] + 2 * t.radius[0]) + 0.1 == pytest.approx(BW[name])
    assert sc.notes


def test_unknown_map_lists_names_and_closest() -> None:
    with pytest.raises(UnknownNameError, match=r"unknown map '3n' \(did you mean '3m'\?\); valid: .*MMM"):
        get_scenario("3n")


def test_spawns_are_packed_and_mirrored() -> None:
    sc = get_scenario("3m")
    pos = spawn_layout(sc)
    ally, enemy = pos[:3], pos[3:]
    np.testing.assert_allclose(ally - np.array([9, 16]), -(enemy - np.array([23, 16])), atol=1e-6)
    gap = np.linalg.norm(ally[0] - ally[1])
    assert gap == pytest.approx(0.8)  # 2 * 0.375 + 0.05
    pos = spawn_layout(get_scenario("27m_vs_30m"))
    d = np.linalg.norm(pos[:, None] - pos[None], axis=-1) + np.eye(57) * 9
    assert d.min() >= 0.8 - 1e-5  # nobody overlaps at spawn


def test_pathable_grids() -> None:
    band = get_scenario("3m").pathable_grid()
    assert band[8:24].all() and not band[:8].any() and not band[24:].any()
    arena = get_scenario("2s_vs_1sc").pathable_grid()
    assert arena[10, 8] and not arena[10, 7] and arena[23, 12] and not arena[23, 16] and not arena[24].any()
    assert get_scenario("3s_vs_5z").pathable_grid().all()


def _map(tmp_path, **changes) -> str:
    with open(get_scenario("3m").source) as f:
        text = f.read()
    for old, new in changes.items():
        text = text.replace(old, new)
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    return str(path)


def test_malformed_map_names_file_and_field(tmp_path) -> None:
    with pytest.raises(DataError, match=r"bad\.yaml: episode_limit: must be a non-negative integer"):
        load_map_file(_map(tmp_path, **{"episode_limit: 60": "episode_limit: sixty"}))
    with pytest.raises(DataError, match=r"bad\.yaml: allies\[0\]\.unit: unknown unit type 'marin'"):
        load_map_file(_map(tmp_path, **{"{unit: marine, count: 3": "{unit: marin, count: 3"}))
    with pytest.raises(DataError, match=r"bad\.yaml: missing field\(s\) episode_limit"):
        load_map_file(_map(tmp_path, **{"episode_limit: 60": ""}))
    with pytest.raises(DataError, match=r"bad\.yaml: spawn_limit: unknown field"):
        load_map_file(_map(tmp_path, **{"episode_limit: 60": "episode_limit: 60\nspawn_limit: 3"}))
    with pytest.raises(DataError, match=r"bad\.yaml: enemies: spawn point \(23.0, 30.0\)"):
        load_map_file(_map(tmp_path, **{"at: [23, 16]": "at: [23, 30]"}))


def _mmm_map(tmp_path, **changes) -> str:
    with open(get_scenario("MMM").source) as f:
        text = f.read()
    for old, new in changes.items():
        assert old in text
        text = text.replace(old, new)
    path = tmp_path / "mmm.yaml"
    path.write_text(text)
    return str(path)


def test_playable_area_and_terrain_height(tmp_path) -> None:
    sc = get_scenario("3m")
    assert (sc.playable_area, sc.terrain_height) == (None, 1.0)  # SMAC maps: the whole 32 x 32 map, flat
    sc = load_map_file(
        _map(tmp_path, **{"sight_range: 9": "sight_range: 9\nplayable_area: [0, 8, 32, 24]\nterrain_height: 0.5"})
    )
    assert (sc.playable_area, sc.terrain_height) == ((0.0, 8.0, 32.0, 24.0), 0.5)
    t = build_tables(sc)
    assert t.playable_area == (0.0, 8.0, 32.0, 24.0) and t.terrain_height.shape == (32, 32)
    assert (t.terrain_height == 0.5).all()
    with pytest.raises(DataError, match=r"bad\.yaml: playable_area: must be \[x0, y0, x1, y1\]"):
        load_map_file(_map(tmp_path, **{"sight_range: 9": "sight_range: 9\nplayable_area: [0, 8, 40, 24]"}))
    with pytest.raises(DataError, match=r"bad\.yaml: playable_area: must be"):
        load_map_file(_map(tmp_path, **{"sight_range: 9": "sight_range: 9\nplayable_area: [0, 8]"}))
    with pytest.raises(DataError, match=r"bad\.yaml: terrain_height: must be a number in \[0, 1\]"):
        load_map_file(_map(tmp_path, **{"sight_range: 9": "sight_range: 9\nterrain_height: 255"}))


def test_ally_groups_must_follow_the_type_order(tmp_path) -> None:
    marauders_first = "  - {unit: marauder, count: 2, at: [9, 16]}\n  - {unit: marine, count: 7, at: [9, 16]}"
    marines_first = "  - {unit: marine, count: 7, at: [9, 16]}\n  - {unit: marauder, count: 2, at: [9, 16]}"
    swapped = {marauders_first: marines_first}
    with pytest.raises(DataError, match=r"mmm\.yaml: allies: groups must follow unit_type_order"):
        load_map_file(_mmm_map(tmp_path, **swapped))
    enemy_marauders_first = "  - {unit: marauder, count: 2, at: [23, 16]}\n  - {unit: marine, count: 7, at: [23, 16]}"
    enemy_marines_first = "  - {unit: marine, count: 7, at: [23, 16]}\n  - {unit: marauder, count: 2, at: [23, 16]}"
    enemies = {enemy_marauders_first: enemy_marines_first}
    assert load_map_file(_mmm_map(tmp_path, **enemies)).enemy_units[0] == "marine"  # enemies keep spawn order
