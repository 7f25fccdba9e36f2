"""The compiled kernels (kernels.py) against the numpy phases they replace: the same bits, every field, every step."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from coma_dist.sim import engine, kernels
from coma_dist.sim.engine import BatchedSim
from coma_dist.sim.maps import list_maps, load_map_file
from coma_dist.sim.policies import make_policy
from tests.helpers.sim_worlds import splash_map

FIELDS = ("unit_pos", "unit_health", "unit_shield", "unit_energy", "unit_cooldown", "unit_since_hit", "unit_alive",
          "unit_target", "unit_shot", "step_count", "done", "won")
POLICY = {"2s_vs_1sc": "alternate"}  # the map's own micro: late swaps, so kills and re-targets mid-step


class Counts:
    """What the numpy run went through, so a parity run that never reached a rule fails instead of passing."""

    def __init__(self) -> None:
        self.acquired = self.retargeted = self.kills = self.pushed = 0


def _counting(monkeypatch: pytest.MonkeyPatch, counts: Counts) -> None:
    """Wrap the numpy phases the engine binds, counting the events each kernel must reproduce."""
    midstep, separate, retarget = engine.NUMPY_PHASES.midstep, engine.NUMPY_PHASES.separate, engine.enemy_retarget

    def counted_midstep(k, st, sc):
        before = st.unit_target.copy()
        midstep(k, st, sc)
        counts.acquired += int(((sc.from_loop > 0) & (st.unit_target != before)).sum())

    def counted_retarget(*args):
        took, first = retarget(*args)
        counts.retargeted += int(took.sum())
        return took, first

    def counted_separate(k, st, sc):
        x = sc.x.copy()
        separate(k, st, sc)
        counts.pushed += int((sc.x != x).sum())

    counted = dataclasses.replace(engine.NUMPY_PHASES, midstep=counted_midstep, separate=counted_separate)
    monkeypatch.setattr(engine, "NUMPY_PHASES", counted)
    monkeypatch.setattr(engine, "enemy_retarget", counted_retarget)


def _run_pair(map_name: str, policy: str, steps: int, n_envs: int = 12, seed: int = 5) -> Counts:
    """Step a numba and a numpy sim with the same actions; assert equal state and results after every step."""
    fast = BatchedSim(map_name, n_envs=n_envs, seed=seed, kernels="numba")
    counts = Counts()
    with pytest.MonkeyPatch.context() as mp:
        _counting(mp, counts)
        ref = BatchedSim(map_name, n_envs=n_envs, seed=seed, kernels="numpy")
        act = make_policy(policy, ref, seed=seed)
        for t in range(steps):
            actions = act(ref)
            alive = ref.state.unit_alive.sum()
            a, b = fast.step(actions), ref.step(actions)
            counts.kills += int(alive - ref.state.unit_alive.sum())
            for name in FIELDS:
                assert np.array_equal(getattr(fast.state, name), getattr(ref.state, name)), (map_name, t, name)
            for name in ("reward", "terminated", "truncated", "battle_won"):
                assert np.array_equal(getattr(a, name), getattr(b, name)), (map_name, t, name)
            done = ref.state.done.copy()
            if done.any():
                fast.reset(done)
                ref.reset(done)
    return counts


@pytest.mark.parametrize("map_name", list_maps())
def test_kernels_equal_the_numpy_phases_on_every_map(map_name: str) -> None:
    counts = Counts()
    for policy in ("random", POLICY.get(map_name, "focus_fire")):
        c = _run_pair(map_name, policy, steps=120)
        for name in vars(counts):
            setattr(counts, name, getattr(counts, name) + getattr(c, name))
    assert counts.kills > 0 and counts.pushed > 0, vars(counts)
    assert counts.acquired > 0, vars(counts)  # the mid-step reaction took a new target at some loop


def test_retargets_after_a_kill_are_reproduced() -> None:
    """Enemies re-acquire inside the queue when their ally target dies: 2s3z's zealots do it often."""
    counts = Counts()
    for seed in range(3):
        c = _run_pair("2s3z", "focus_fire", steps=150, seed=seed)
        counts.retargeted += c.retargeted
    assert counts.retargeted > 0


def test_splash_maps_keep_the_numpy_queue(tmp_path) -> None:
    scenario = load_map_file(splash_map(tmp_path, "marine"))
    sim = BatchedSim(scenario, kernels="numba")
    assert sim._phases.shots is None and sim._phases.midstep is kernels.enemy_midstep
    with pytest.raises(ValueError, match="splash"):
        kernels.ordered_shots(sim.k, sim.state, sim._sc, np.zeros((1, sim.k.u), np.int32))
    ref = BatchedSim(scenario, kernels="numpy")
    start = ref.state.unit_health.copy()
    for _ in range(scenario.episode_limit):
        actions = make_policy("attack_nearest", ref)(ref)
        fast_result, ref_result = sim.step(actions), ref.step(actions)
        for name in FIELDS:
            assert np.array_equal(getattr(sim.state, name), getattr(ref.state, name)), name
        assert np.array_equal(fast_result.reward, ref_result.reward)
    assert (ref.state.unit_health < start).sum() >= 2  # the splash shots landed


def test_a_step_compiles_nothing_after_the_warm_up() -> None:
    """warm_up passes the engine's dtypes and layouts: a step with others would compile mid-run (seconds)."""
    sim = BatchedSim("MMM", n_envs=4, kernels="numba")
    jitted = (kernels._ordered_shots, kernels._midstep, kernels._enemy_ai, kernels._separate, kernels._orders,
              kernels._move, kernels._spawn)
    before = [len(f.signatures) for f in jitted]
    act = make_policy("attack_nearest", sim)
    for _ in range(40):
        sim.step(act(sim))
        sim.reset(sim.state.done)
    assert [len(f.signatures) for f in jitted] == before == [1] * len(jitted)


def test_kernels_without_numba_name_the_way_out(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(kernels, "numba", None)
    with pytest.raises(ValueError, match=r"needs the numba package.*kernels='numpy'"):
        BatchedSim("3m")
    assert BatchedSim("3m", kernels="numpy").n_envs == 1
    assert BatchedSim("3m", time_resolution="step")._phases is engine.NUMPY_PHASES  # 'step' has no kernels


def test_kernels_option_is_validated() -> None:
    with pytest.raises(ValueError, match=r"kernels must be one of 'numba', 'numpy', got 'jit'"):
        BatchedSim("3m", kernels="jit")
    assert BatchedSim("3m").options.kernels == "numba"
    assert BatchedSim("3m", kernels="numpy")._phases is engine.NUMPY_PHASES



def _wall_map(tmp_path) -> str:
    """3m with an L of blocked cells (10, 15), (11, 15), (10, 16): walls across x and y, and an inner corner."""
    text = (Path(__file__).parents[2] / "coma_dist/sim/data/maps/3m.yaml").read_text()
    walkable = "walkable: [[0, 32, 8, 15], [0, 10, 15, 17], [12, 32, 15, 16], [11, 32, 16, 17], [0, 32, 17, 24]]"
    path = tmp_path / "wall.yaml"
    path.write_text(text.replace("name: 3m", "name: wall").replace("walkable: [[0, 32, 8, 24]]", walkable))
    return str(path)


def _pushed(scenario, xy: np.ndarray, kernels: str, walls: bool = True) -> np.ndarray:
    """[B, 3, 2] marine positions after one step of stop orders from ``xy``: only separation moves them."""
    sim = BatchedSim(scenario, n_envs=xy.shape[0], seed=0, kernels=kernels, spawn_jitter=0.0)
    sim.k.any_blocked = walls
    sim.state.unit_pos[:, :3] = xy
    sim.step(np.ones((xy.shape[0], 3), np.int64))
    return sim.state.unit_pos[:, :3]


def test_separation_against_walls_slides_or_stays_like_numpy(tmp_path) -> None:
    """Marines packed around an L-shaped wall: pushes into it slide along x, along y, or stay, alike."""
    rng = np.random.default_rng(0)
    scenario = load_map_file(_wall_map(tmp_path))
    grid = BatchedSim(scenario).k.pathable_flat.reshape(32, 32)
    corners = np.array([[10.0, 15.0], [12.0, 15.0], [11.0, 16.0], [10.0, 17.0], [11.0, 17.0]], np.float32)
    corner = corners[rng.integers(0, len(corners), 512)][:, None]
    xy = np.empty((512, 3, 2), np.float32)
    todo = np.ones((512, 3), bool)
    while todo.any():  # rejection: start every marine on a walkable cell
        xy[todo] = (corner + rng.uniform(-0.35, 0.35, (512, 3, 2)).astype(np.float32))[todo]
        todo = ~grid[xy[..., 1].astype(int), xy[..., 0].astype(int)]
    ref = _pushed(scenario, xy, "numpy")
    assert np.array_equal(_pushed(scenario, xy, "numba"), ref)
    assert grid[ref[..., 1].astype(int), ref[..., 0].astype(int)].all()  # nobody was pushed into the wall
    free = _pushed(scenario, xy, "numpy", walls=False)  # the same pushes without walls: who was held back, how
    held_x, held_y = (ref[..., i] != free[..., i] for i in (0, 1))
    assert (held_x & ~held_y).any() and (~held_x & held_y).any() and (held_x & held_y).any()


def _spawns(scenario, kernels: str, **options) -> np.ndarray:
    """[B, U, 2] start positions of 64 battles over three episodes each."""
    sim = BatchedSim(scenario, n_envs=64, seed=3, kernels=kernels, **options)
    out = [sim.state.unit_pos.copy()]
    for _ in range(2):
        sim.reset()
        out.append(sim.state.unit_pos.copy())
    return np.stack(out)


@pytest.mark.parametrize("options", [{}, {"spawn_jitter": 0.0}, {"ally_order": "spawn"}, {"spawn_jitter": 2.0}])
def test_spawn_placement_equals_numpy(options: dict) -> None:
    """Jitter, the walkable check and SMAC's (type, x, y) ally order; without jitter x ties and y decides."""
    for name in ("8m", "MMM", "2s3z"):
        assert np.array_equal(_spawns(name, "numba", **options), _spawns(name, "numpy", **options)), (name, options)


def test_flying_spawns_keep_their_jitter_off_the_walkable_band(tmp_path) -> None:
    text = (Path(__file__).parents[2] / "coma_dist/sim/data/maps/MMM.yaml").read_text()
    path = tmp_path / "edge.yaml"  # MMM's allies at the band's edge: jitter often lands on unwalkable cells
    path.write_text(text.replace("name: MMM", "name: edge").replace("at: [9, 16]}", "at: [9, 8.2]}"))
    scenario = load_map_file(str(path))
    fast, ref = _spawns(scenario, "numba"), _spawns(scenario, "numpy")
    assert np.array_equal(fast, ref)
    grid_spot = BatchedSim(scenario, spawn_jitter=0.0).spawn
    assert (ref[:, :, 9, 1] < 8).any()  # the ally medivac (flying) keeps jitter over the unwalkable strip
    assert (ref[:, :, :9] == grid_spot[:9]).all(-1).any()  # a ground unit jittered off the band stayed on its spot
