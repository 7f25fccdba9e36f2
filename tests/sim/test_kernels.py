"""The compiled kernels against the numpy oracles of tests/sim/oracles.py, and their compilation.

The battles as a whole are pinned by the golden traces (test_golden.py). To debug a kernel in
plain Python: ``NUMBA_DISABLE_JIT=1 .venv/bin/python -m pytest tests/sim`` (docs/simulator.md).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from coma_dist.policies.scripted import make_policy
from coma_dist.sim import combat, enemy_ai, movement, spawn
from coma_dist.sim.engine import BatchedSim
from coma_dist.sim.maps import load_map_file
from tests.sim import oracles


def test_a_step_compiles_nothing_after_the_warm_up() -> None:
    """warm_up passes the engine's dtypes and layouts: a step with others would compile mid-run (seconds)."""
    sim = BatchedSim("MMM", n_envs=4)
    jitted = (
        combat._shots,
        enemy_ai._midstep,
        enemy_ai._enemy_ai,
        movement._separate,
        movement._orders,
        movement._move,
        spawn._spawn,
    )
    if not hasattr(jitted[0], "signatures"):
        pytest.skip("NUMBA_DISABLE_JIT=1: nothing is compiled")
    before = [len(f.signatures) for f in jitted]
    act = make_policy("attack_nearest", sim)
    for _ in range(40):
        sim.step(act(sim))
        sim.reset(sim.state.done)
    assert [len(f.signatures) for f in jitted] == before == [1] * len(jitted)


def test_removed_options_are_rejected() -> None:
    for key in ("time_resolution", "kernels"):
        with pytest.raises(ValueError, match=f"unknown simulator option '{key}'"):
            BatchedSim("3m", **{key: "numpy"})


def _wall_map(tmp_path) -> str:
    """3m with an L of blocked cells (10, 15), (11, 15), (10, 16): walls across x and y, and an inner corner."""
    text = (Path(__file__).parents[2] / "coma_dist/sim/data/maps/3m.yaml").read_text()
    walkable = "walkable: [[0, 32, 8, 15], [0, 10, 15, 17], [12, 32, 15, 16], [11, 32, 16, 17], [0, 32, 17, 24]]"
    path = tmp_path / "wall.yaml"
    path.write_text(text.replace("name: 3m", "name: wall").replace("walkable: [[0, 32, 8, 24]]", walkable))
    return str(path)


def _pushed(scenario, xy: np.ndarray, walls: bool = True) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray]]:
    """[B, 3, 2] marine positions after one step of stop orders from ``xy`` (only separation moves them),
    and the oracle's [B, U] x and y for the same start."""
    sim = BatchedSim(scenario, n_envs=xy.shape[0], seed=0, spawn_jitter=0.0)
    sim.k.move = sim.k.move._replace(any_blocked=walls)
    sim.state.unit_pos[:, :3] = xy
    st = sim.state
    live = st.unit_alive.copy()
    want = oracles.separate(
        sim.k.move, st.unit_pos[..., 0].copy(), st.unit_pos[..., 1].copy(), live, np.zeros_like(live)
    )
    sim.step(np.ones((xy.shape[0], 3), np.int64))
    return sim.state.unit_pos[:, :3], want


def test_separation_against_walls_slides_or_stays_like_the_oracle(tmp_path) -> None:
    """Marines packed around an L-shaped wall: pushes into it slide along x, along y, or stay, alike."""
    rng = np.random.default_rng(0)
    scenario = load_map_file(_wall_map(tmp_path))
    grid = BatchedSim(scenario).k.move.pathable.reshape(32, 32)
    corners = np.array([[10.0, 15.0], [12.0, 15.0], [11.0, 16.0], [10.0, 17.0], [11.0, 17.0]], np.float32)
    corner = corners[rng.integers(0, len(corners), 256)][:, None]
    xy = np.empty((256, 3, 2), np.float32)
    todo = np.ones((256, 3), bool)
    while todo.any():  # rejection: start every marine on a walkable cell
        xy[todo] = (corner + rng.uniform(-0.35, 0.35, (256, 3, 2)).astype(np.float32))[todo]
        todo = ~grid[xy[..., 1].astype(int), xy[..., 0].astype(int)]
    got, (wx, wy) = _pushed(scenario, xy)
    assert np.array_equal(got[..., 0], wx[:, :3]) and np.array_equal(got[..., 1], wy[:, :3])
    assert grid[got[..., 1].astype(int), got[..., 0].astype(int)].all()  # nobody was pushed into the wall
    free, _ = _pushed(scenario, xy, walls=False)  # the same pushes without walls: who was held back, how
    held_x, held_y = (got[..., i] != free[..., i] for i in (0, 1))
    assert (held_x & ~held_y).any() and (~held_x & held_y).any() and (held_x & held_y).any()


def _spawns(scenario, **options) -> tuple[np.ndarray, np.ndarray]:
    """[3, B, U, 2] start positions of 64 battles over three episodes each: the engine's and the oracle's."""
    sim = BatchedSim(scenario, n_envs=64, seed=3, **options)
    got, want = [], []
    for _ in range(3):
        st = sim.state
        want.append(
            oracles.spawn_positions(
                sim.k.move, sim.spawn, st.env_seed, st.episode_index - 1, sim.options.spawn_jitter, sim._order_keys
            )
        )
        got.append(st.unit_pos.copy())
        sim.reset()
    return np.stack(got), np.stack(want)


@pytest.mark.parametrize("options", [{}, {"spawn_jitter": 0.0}, {"ally_order": "spawn"}, {"spawn_jitter": 2.0}])
def test_spawn_placement_equals_the_oracle(options: dict) -> None:
    """Jitter, the walkable check and SMAC's (type, x, y) ally order; without jitter x ties and y decides."""
    for name in ("8m", "MMM", "2s3z"):
        got, want = _spawns(name, **options)
        assert np.array_equal(got, want), (name, options)


def test_flying_spawns_keep_their_jitter_off_the_walkable_band(tmp_path) -> None:
    text = (Path(__file__).parents[2] / "coma_dist/sim/data/maps/MMM.yaml").read_text()
    path = tmp_path / "edge.yaml"  # MMM's allies at the band's edge: jitter often lands on unwalkable cells
    path.write_text(text.replace("name: MMM", "name: edge").replace("at: [9, 16]}", "at: [9, 8.2]}"))
    scenario = load_map_file(str(path))
    got, want = _spawns(scenario)
    assert np.array_equal(got, want)
    grid_spot = BatchedSim(scenario, spawn_jitter=0.0).spawn
    assert (got[:, :, 9, 1] < 8).any()  # the ally medivac (flying) keeps jitter over the unwalkable strip
    assert (got[:, :, :9] == grid_spot[:9]).all(-1).any()  # a ground unit jittered off the band stayed on its spot
