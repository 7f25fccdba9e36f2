"""Scripted policies: always-available actions, registry errors, and focus fire beating random."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from coma_dist.policies.scripted import POLICIES, make_policy
from coma_dist.registry import UnknownNameError
from coma_dist.sim.engine import BatchedSim
from coma_dist.sim.features import FeatureBuilder
from coma_dist.sim.options import make_options
from tests.helpers.tiny_worlds import marines, mmm, random_state, scenario, stalkers_zealots


def fake_sim(tables, batch: int, seed: int):
    """A stand-in sim: random states that policies read through the engine's attribute names."""
    fb = FeatureBuilder(tables, scenario(tables=tables), make_options())
    sim = SimpleNamespace(tables=tables, state=random_state(tables, batch, seed))
    sim.get_avail_actions = lambda: fb.avail(sim.state)
    return sim


@pytest.mark.parametrize("make", [lambda: marines(3), stalkers_zealots, mmm, lambda: mmm(2), lambda: marines(5, 6)])
@pytest.mark.parametrize("name", ["random", "attack_nearest", "focus_fire", "alternate"])
def test_policies_return_available_actions_on_hand_built_states(make, name):
    t = make()
    sim = fake_sim(t, 64, 0)
    policy = make_policy(name, sim, seed=1)
    for k in range(20):
        sim.state = random_state(t, 64, seed=k)
        sim.state.step_count[: 8 * (k % 2)] = 0  # some battles restart: memories must reset
        a = policy(sim)
        assert a.shape == (64, t.n_agents) and a.dtype == np.int64
        assert np.take_along_axis(sim.get_avail_actions(), a[..., None], 2).all()


def test_unknown_policy_lists_valid_names():
    with pytest.raises(UnknownNameError, match="alternate.*attack_nearest.*focus_fire.*random"):
        make_policy("focus", fake_sim(marines(3), 2, 0))
    assert POLICIES.names() == ["alternate", "attack_nearest", "focus_fire", "random"]


def test_random_policy_is_seeded_and_uniform():
    sim = fake_sim(marines(3), 256, 0)
    a = make_policy("random", sim, seed=7)(sim)
    np.testing.assert_array_equal(a, make_policy("random", sim, seed=7)(sim))
    avail = sim.get_avail_actions()
    live = avail[..., 1]
    assert len(np.unique(a[live])) > 4  # spreads over stop, moves and attacks


def test_attack_nearest_keeps_its_target_until_it_dies():
    t = marines(3)
    sim = fake_sim(t, 1, 0)
    st = sim.state
    st.unit_alive[:] = True
    st.unit_pos[0] = [(10, 16), (10, 17), (10, 15), (14, 16), (15, 16), (20, 16)]
    st.step_count[:] = 1
    pol = make_policy("attack_nearest", sim)
    assert pol(sim)[0].tolist() == [6, 6, 6]  # enemy 0 is the closest for everyone
    st.unit_pos[0, 4] = (11, 16)  # enemy 1 comes closer: targets stick
    assert pol(sim)[0].tolist() == [6, 6, 6]
    st.unit_alive[0, 3] = False
    assert pol(sim)[0].tolist() == [7, 7, 7]
    st.unit_alive[0, 4] = False  # enemy 2 out of range (10 away): step east toward it
    assert pol(sim)[0].tolist() == [4, 4, 4]


# --------------------------------------------------------------------------- against the engine
def win_rate(map_name: str, policy: str, n_envs: int = 256, **options) -> float:
    sim = BatchedSim(map_name, n_envs=n_envs, seed=0, **options)
    pol = make_policy(policy, sim, seed=0)
    for _ in range(sim.episode_limit + 1):
        if sim.state.done.all():
            break
        a = pol(sim)
        assert np.take_along_axis(sim.get_avail_actions(), a[..., None], 2)[..., 0][~sim.state.done].all()
        sim.step(a)
    return float(sim.state.won.mean())


@pytest.mark.parametrize("map_name", ["MMM", "2s3z", "2s_vs_1sc"])
@pytest.mark.parametrize("name", ["random", "attack_nearest", "focus_fire", "alternate"])
def test_policies_stay_available_through_real_episodes(map_name, name):
    sim = BatchedSim(map_name, n_envs=16, seed=3, spawn_jitter=1.0)
    policy = make_policy(name, sim, seed=0)
    for _ in range(80):
        if sim.state.done.any():
            sim.reset(sim.state.done)  # restarted battles must clear the sticky memory
        a = policy(sim)
        assert np.take_along_axis(sim.get_avail_actions(), a[..., None], 2).all()
        sim.step(a)


@pytest.mark.parametrize("map_name, options", [("3m", {"spawn_jitter": 1.0}), ("8m", {})])
def test_focus_fire_beats_random(map_name, options):
    # measured (B=256, seed 0, loop resolution): 3m with jitter 1.0 focus 0.56 vs random 0.0; 8m 0.40 vs 0.0.
    # Without jitter 3m is a mirror match that focus fire draws every time, hence the jitter.
    gap = win_rate(map_name, "focus_fire", **options) - win_rate(map_name, "random", **options)
    assert gap >= 0.3


def test_alternate_wins_2s_vs_1sc_where_focus_fire_cannot():
    # measured (B=256, seed 0): alternate 0.86, focus fire 0
    assert win_rate("2s_vs_1sc", "alternate", n_envs=48) >= 0.6
    assert win_rate("2s_vs_1sc", "focus_fire", n_envs=48) == 0.0


def test_alternate_swaps_out_the_hunted_worn_down_agent():
    t = stalkers_zealots()
    sim = fake_sim(t, 1, 0)
    st = sim.state
    st.unit_alive[:] = True
    st.step_count[:] = 1
    n = t.n_agents
    st.unit_pos[0] = [(10, 16 + k) for k in range(n)] + [(14, 16 + k) for k in range(t.n_enemies)]
    st.unit_health[0, :n], st.unit_shield[0, :n] = t.health_max[:n], t.shield_max[:n]
    st.unit_cooldown[:] = 1.0
    st.unit_target[0, n:] = 0  # every enemy shoots agent 0
    pol = make_policy("alternate", sim)
    assert pol(sim)[0, 0] >= 6  # healthy: it fights
    st.unit_health[0, 0], st.unit_shield[0, 0] = 5, 0  # worn down and hunted: it walks away (west)
    assert pol(sim)[0, 0] == 5
    st.unit_target[0, n:] = 1  # no longer hunted: back to the fight
    assert pol(sim)[0, 0] >= 6
