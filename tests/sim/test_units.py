"""Unit rosters: stats as data, per-hit damage incl. bonuses, and load-time errors naming file and field."""

from __future__ import annotations

import numpy as np
import pytest

from coma_dist.sim.maps import get_scenario
from coma_dist.sim.tables import build_tables
from coma_dist.sim.units import DataError, get_unit, load_roster, load_roster_file

SC2 = [
    "marine",
    "marauder",
    "medivac",
    "stalker",
    "zealot",
    "colossus",
    "zergling",
    "baneling",
    "hydralisk",
    "spine_crawler",
]


def test_rosters_hold_every_unit() -> None:
    assert sorted(load_roster("sc2")) == sorted(SC2)
    assert sorted(load_roster("bw")) == ["dragoon", "marine", "wraith", "zealot"]


def test_engine_stats_in_normal_seconds() -> None:
    m = get_unit("marine")
    assert (m.hp, m.range, m.cooldown, m.speed, m.radius) == (45, 5, 0.861, 2.25, 0.375)
    z = get_unit("zealot")
    assert (z.hp, z.shield, z.armor, z.damage, z.hits) == (100, 50, 1, 8, 2)
    assert get_unit("medivac").flying and get_unit("medivac").healer
    assert get_unit("spine_crawler").speed == 0 and get_unit("spine_crawler").scan_range == 10
    assert get_unit("zergling").hp_regen == pytest.approx(0.2734)


@pytest.mark.parametrize(
    ("a", "b", "per_hit"),
    [
        ("stalker", "stalker", 18),  # 13 + 5 vs armored
        ("stalker", "zealot", 13),  # zealot is light
        ("marauder", "stalker", 20),  # 10 + 10 vs armored
        ("marauder", "medivac", 0),  # ground-only weapon vs a flyer
        ("marine", "medivac", 6),
        ("colossus", "zergling", 15),  # 10 + 5 vs light
        ("zealot", "medivac", 0),
        ("medivac", "marine", 0),  # healers do no damage
        ("spine_crawler", "stalker", 30),
        ("baneling", "marine", 35),
    ],
)
def test_damage_per_hit_with_bonuses(a: str, b: str, per_hit: float) -> None:
    assert get_unit(a).damage_against(get_unit(b)) == per_hit


def test_bw_air_and_size_rules() -> None:
    bw = load_roster("bw")
    assert bw["wraith"].damage_against(bw["wraith"]) == 20  # air attack vs large
    assert bw["wraith"].damage_against(bw["marine"]) == 8  # ground attack
    assert bw["dragoon"].damage_against(bw["zealot"]) == 10  # explosive vs small: 50 %
    assert bw["zealot"].damage_against(bw["wraith"]) == 0


def test_tables_damage_matrix() -> None:
    t = build_tables(get_scenario("MMM"))
    n = t.n_agents
    names = t.unit_names
    assert names[:3] == ("marauder", "marauder", "marine") and names[n - 1] == "medivac"
    assert (t.damage[:n, :n] == 0).all() and (t.damage[n:, n:] == 0).all()  # no friendly fire
    assert (t.damage[n - 1] == 0).all()  # medivac row
    assert t.damage[0, 2 * n - 1] == 0  # marauder vs enemy medivac
    assert t.damage[0, n] == 20 and t.damage[2, 2 * n - 1] == 6
    assert t.heal_mask[n - 1, : n - 1].all() and not t.heal_mask[n - 1, n - 1] and not t.heal_mask[n - 1, n:].any()
    assert t.damage.dtype == np.float32 and t.hits[2] == 1


def test_unknown_unit_lists_valid_names() -> None:
    with pytest.raises(DataError, match=r"unknown unit type 'marin' \(did you mean 'marine'\?\).*zealot"):
        get_unit("marin")


def _write(tmp_path, text: str):
    path = tmp_path / "roster.yaml"
    path.write_text(text)
    return path


def test_malformed_field_names_file_and_field(tmp_path) -> None:
    path = _write(tmp_path, "units:\n  marine: {race: terran, hp: lots}\n")
    with pytest.raises(DataError, match=r"roster\.yaml: units\.marine\.hp: must be a number"):
        load_roster_file(path)


def test_missing_and_unknown_fields(tmp_path) -> None:
    path = _write(tmp_path, "units:\n  marine: {race: terran, hp: 45}\n")
    with pytest.raises(DataError, match=r"roster\.yaml: units\.marine: missing field\(s\) .*shield"):
        load_roster_file(path)
    path = _write(tmp_path, "units:\n  marine: {race: terran, hpp: 45}\n")
    with pytest.raises(DataError, match=r"units\.marine\.hpp: unknown field"):
        load_roster_file(path)
    path = _write(tmp_path, "units: [1, 2\n")
    with pytest.raises(DataError, match=r"roster\.yaml: not valid YAML"):
        load_roster_file(path)
