"""Tiny worlds for movement: speed per step, map bounds, pathing and separation."""

from __future__ import annotations

import numpy as np
import pytest

from coma_dist.sim.engine import BatchedSim
from coma_dist.sim.movement import settle
from tests.helpers.sim_worlds import step, world


@pytest.mark.parametrize(("action", "dx", "dy"), [(2, 0, 1.125), (3, 0, -1.125), (4, 1.125, 0), (5, -1.125, 0)])
def test_marine_moves_1125_per_step(action: int, dx: float, dy: float) -> None:
    sim = world("3m", {0: (10, 16), 3: (30, 16)})
    step(sim, action)
    np.testing.assert_allclose(sim.state.unit_pos[0, 0], (10 + dx, 16 + dy), atol=1e-5)


def test_stalker_speed() -> None:
    sim = world("3s_vs_5z", {0: (10, 16), 3: (30, 16)})
    step(sim, 4)
    assert sim.state.unit_pos[0, 0, 0] == pytest.approx(10 + 2.9531 * 0.5, abs=1e-5)


def test_map_bounds_clamp() -> None:
    sim = world("3s_vs_5z", {0: (1.1, 16), 3: (30, 16)})
    assert sim.get_avail_actions()[0, 0, 5]  # the probe 1 to the west is still on the map
    step(sim, 5)  # a stalker step (1.48) would leave the map
    assert 0.0 <= sim.state.unit_pos[0, 0, 0] < 0.01


def test_pathing_blocks_and_slides() -> None:
    k = BatchedSim("3m").k.move  # band y in [8, 24)
    ox, oy = np.full((1, 6), 10.0, np.float32), np.full((1, 6), 8.5, np.float32)
    nx, ny = ox.copy(), oy.copy()
    nx[0, :3] = (11.0, 10.0, 12.0)
    ny[0, :3] = (7.5, 7.9, 9.0)
    for i in range(6):
        nx[0, i], ny[0, i] = settle(
            ox[0, i], oy[0, i], nx[0, i], ny[0, i], k.x_max, k.y_max, True, k.any_blocked, k.pathable, k.width
        )
    # unit 0 slides along x (keeps y), unit 1 has nowhere to go and stays, unit 2 moves freely
    np.testing.assert_allclose(nx[0, :3], [11.0, 10.0, 12.0])
    np.testing.assert_allclose(ny[0, :3], [8.5, 8.5, 9.0])


def test_separation_pushes_overlapping_units_apart() -> None:
    sim = world("3m", {0: (10, 16), 1: (10.25, 16), 3: (30, 16)})
    step(sim, 1, 1)
    p = sim.state.unit_pos[0]
    assert p[1, 0] - p[0, 0] == pytest.approx(0.75, abs=1e-5)  # 2 * radius, each moved half of 0.5
    assert p[0, 0] == pytest.approx(9.75, abs=1e-5)


def test_coincident_units_separate_deterministically() -> None:
    sim = world("3m", {0: (10, 16), 1: (10, 16), 3: (30, 16)})
    step(sim, 1, 1)
    p = sim.state.unit_pos[0]
    np.testing.assert_allclose(p[[0, 1], 0], (10 + 0.375, 10 - 0.375), atol=1e-5)  # lower slot to +x


def test_flyers_do_not_collide_with_ground() -> None:
    # MMM: ally 2 marine and ally 9 medivac stacked; two marines overlap
    sim = world("MMM", {2: (10, 16), 9: (10, 16), 12: (30, 16)})
    step(sim, 0, 0, 1, 0, 0, 0, 0, 0, 0, 1)
    np.testing.assert_allclose(sim.state.unit_pos[0, [2, 9]], [[10, 16], [10, 16]], atol=1e-6)


def test_static_units_are_not_pushed() -> None:
    sim = world("2s_vs_1sc", {0: (14.5, 20.04), 2: (13.92, 20.04)})
    step(sim, 1)
    p = sim.state.unit_pos[0]
    np.testing.assert_allclose(p[2], (13.92, 20.04), atol=1e-5)  # the spine holds
    assert p[0, 0] - 13.92 == pytest.approx(1.125 + 0.625, abs=1e-4)  # the stalker takes the whole overlap


def test_attacker_at_reach_holds_ground() -> None:
    # ally 0 stands at reach attacking; ally 1 walks into it and is the one pushed
    sim = world("3m", {0: (10, 16), 1: (9.5, 16), 3: (15.5, 16)})
    sim.state.unit_health[0, 3] = 1e4
    step(sim, 6, 4)
    assert sim.state.unit_pos[0, 0, 0] == pytest.approx(10, abs=1e-5)
