"""SMAX-style tiny worlds on a real map: only the placed units alive, everything else removed."""

from __future__ import annotations

import numpy as np

from coma_dist.sim.engine import BatchedSim


def world(map_name: str, place: dict[int, tuple[float, float]], **options) -> BatchedSim:
    """One battle with only the units in ``place`` alive, at those positions."""
    sim = BatchedSim(map_name, n_envs=1, seed=0, **options)
    st = sim.state
    for u in range(sim.k.u):
        if u in place:
            st.unit_pos[0, u] = place[u]
        else:
            st.unit_alive[0, u] = False
            st.unit_health[0, u] = st.unit_shield[0, u] = 0.0
            st.unit_pos[0, u] = (1.0 + u, 9.0)
    return sim


def step(sim: BatchedSim, *actions: int) -> None:
    """Step with the given actions for the first agents; the rest, and dead agents, no-op."""
    a = np.zeros((1, sim.n_agents), np.int64)
    a[0, : len(actions)] = actions
    a[0, : len(actions)][~sim.state.unit_alive[0, : len(actions)]] = 0
    sim.step(a)


def map_text(name: str, allies: list, enemies: list, episode_limit: int, attack_point=None) -> str:
    """A map file on the sc2 roster: open 32 x 32, no type ids, sight = shoot = 9; groups are (unit, count, (x, y))."""
    groups = lambda side: "".join(f"  - {{unit: {u}, count: {c}, at: {list(at)}}}\n" for u, c, at in side)  # noqa: E731
    return f"""name: {name}
roster: sc2
allies:
{groups(allies)}enemies:
{groups(enemies)}episode_limit: {episode_limit}
attack_point: {"null" if attack_point is None else list(attack_point)}
unit_type_bits: 0
unit_type_order: [colossus]
map_size: [32, 32]
walkable: [[0, 32, 0, 32]]
sight_range: 9
shoot_range: 9
"""


def splash_map(tmp_path, enemy: str) -> str:
    """A map file with an ally colossus (beam splash) and baneling (burst, suicide) against three ``enemy``."""
    path = tmp_path / "splash.yaml"
    allies = [("colossus", 1, (9, 16)), ("baneling", 1, (9, 12))]
    path.write_text(map_text("splash", allies, [(enemy, 3, (23, 16))], episode_limit=10))
    return str(path)
