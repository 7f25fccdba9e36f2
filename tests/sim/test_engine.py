"""BatchedSim end to end: outcomes, rewards, time limits, batching, determinism and bad input."""

from __future__ import annotations

import numpy as np
import pytest

from coma_dist.envs.smac_sim import make_smac_sim
from coma_dist.sim.engine import BatchedSim


def focus_fire(sim: BatchedSim) -> np.ndarray:
    """Attack the lowest-index available enemy, else move east, else stop / no-op."""
    av = sim.get_avail_actions()
    a = np.where(av[..., 4], 4, np.where(av[..., 1], 1, 0))
    att = av[..., 6:]
    return np.where(att.any(-1), 6 + att.argmax(-1), a).astype(np.int64)


def random_actions(sim: BatchedSim, rngs: list[np.random.Generator]) -> np.ndarray:
    av = sim.get_avail_actions()
    return np.stack([(av[b] * rngs[b].random(av[b].shape)).argmax(-1) for b in range(sim.n_envs)])


def kill(sim: BatchedSim, b: int, slots: list[int]) -> None:
    st = sim.state
    st.unit_alive[b, slots] = False
    st.unit_health[b, slots] = 0
    st.unit_shield[b, slots] = 0


def test_env_info_and_factory() -> None:
    sim = make_smac_sim("3m", n_envs=2, seed=3, state_last_action=True)  # SMAC's state
    assert sim.get_env_info() == {
        "n_agents": 3,
        "n_actions": 9,
        "obs_shape": 30,
        "state_shape": 48,
        "episode_limit": 60,
        "n_envs": 2,
    }
    assert sim.state.env_seed.tolist() == [3, 4]
    assert sim.get_obs().shape == (2, 3, 30) and sim.get_state().shape == (2, 48)
    # for training the factory leaves the last actions (3 x 9) out: the critics add u_{t-1} themselves
    assert make_smac_sim("3m").get_env_info()["state_shape"] == 48 - 27
    assert BatchedSim("3m").get_env_info()["state_shape"] == 48


def test_unknown_option_is_rejected() -> None:
    with pytest.raises(ValueError, match="did you mean 'spawn_jitter'"):
        BatchedSim("3m", spawn_jiter=1.0)


def test_perfect_win_returns_20() -> None:
    sim = BatchedSim("3m")
    sim.state.unit_health[0, :3] = 1e6  # allies cannot die: a scripted certain win
    total = 0.0
    for _ in range(60):
        res = sim.step(focus_fire(sim))
        total += float(res.reward[0])
        if res.terminated[0]:
            break
    assert res.terminated[0] and res.battle_won[0] and not res.truncated[0]
    assert total == pytest.approx(20.0, abs=1e-4)
    assert res.dead_enemies[0] == 3 and res.dead_allies[0] == 0


def test_coma_reward_flawless_win_returns_20() -> None:
    sim = BatchedSim("bw_3m")  # the map file defaults reward_kind to 'coma'
    assert sim.options.reward_kind == "coma"
    st = sim.state
    kill(sim, 0, [4, 5])
    st.unit_health[0, 3] = 6
    st.unit_cooldown[0, 3] = 5.0  # the enemy cannot shoot back: a flawless win
    st.unit_pos[0, 3] = st.unit_pos[0, 0] + (4.0, 0.0)
    st.prev_hp_shield[:] = st.unit_health + st.unit_shield
    res = sim.step(np.array([[6, 1, 1]]))
    # 6 damage + 10 kill + (3 * 40 remaining + 200) over max_reward_coma / 20
    assert res.battle_won[0]
    assert res.reward[0] == pytest.approx((6 + 10 + 120 + 200) / (sim.tables.max_reward_coma / 20))
    assert sim.tables.max_reward_coma == 3 * 40 + 30 + 200 + 3 * 40


def test_smac_reward_step_and_negative_variant() -> None:
    for only_positive in (True, False):
        sim = BatchedSim("3m", reward_only_positive=only_positive)
        st = sim.state
        kill(sim, 0, [1, 2, 4, 5])
        st.unit_pos[0, 3] = st.unit_pos[0, 0] + (5.0, 0.0)
        st.unit_target[0, 3] = 0
        res = sim.step(np.array([[6, 0, 0]]))
        scale = 365 / 20
        expect = 6 / scale if only_positive else (6 - 0.5 * 6) / scale
        assert res.reward[0] == pytest.approx(expect)


def test_loss_and_win_and_draw() -> None:
    sim = BatchedSim("3m", n_envs=3)
    st = sim.state
    for b in range(3):
        kill(sim, b, [1, 2, 4, 5])
        st.unit_pos[b, 3] = st.unit_pos[b, 0] + (5.0, 0.0)
        st.unit_target[b, 3] = 0
    st.unit_health[0, 0] = 3  # battle 0: the ally dies
    st.unit_health[1, 3] = 3  # battle 1: the enemy dies
    kill(sim, 2, [0, 3])  # battle 2: both sides dead (shots land one at a time: no mutual kill here)
    res = sim.step(np.array([[1, 0, 0], [6, 0, 0], [0, 0, 0]]))
    assert res.terminated.tolist() == [True, True, True] and not res.truncated.any()
    assert res.battle_won.tolist() == [False, True, False]
    assert res.reward[1] == pytest.approx((3 + 10 + 200) / (365 / 20))
    assert res.reward[0] == 0


def test_mmm_medivac_rules() -> None:
    sim = BatchedSim("MMM", n_envs=2)
    kill(sim, 0, list(range(9)))  # battle 0: only the ally medivac is left -> lost
    kill(sim, 1, list(range(10, 19)))  # battle 1: only the enemy medivac is left -> won
    sim.state.unit_pos[:, :, 0] += np.where(np.arange(20) < 10, -6, 6)  # keep everyone apart
    res = sim.step(np.array([[0] * 9 + [1], [1] * 10]))
    assert res.terminated.tolist() == [True, True]
    assert res.battle_won.tolist() == [False, True]


def test_time_limit_is_truncation() -> None:
    sim = BatchedSim("2s_vs_1sc")  # the spine crawler is static: stalkers that stop never fight
    for t in range(300):
        res = sim.step(np.ones((1, 2), np.int64))
        assert res.truncated[0] == (t == 299) and not res.terminated[0]
    assert sim.state.done[0] and not sim.state.won[0]


def test_done_battles_ignore_actions() -> None:
    sim = BatchedSim("3m", n_envs=2)
    sim.state.done[1] = True
    before = sim.state.take(1)
    res = sim.step(np.array([[1, 1, 1], [99, -3, 7]]))  # battle 1's garbage is ignored
    assert res.active.tolist() == [True, False] and res.reward[1] == 0
    after = sim.state.take(1)
    np.testing.assert_array_equal(after.unit_pos, before.unit_pos)
    np.testing.assert_array_equal(after.step_count, before.step_count)
    sim.reset(np.array([False, True]))
    assert not sim.state.done[1] and sim.state.episode_index.tolist() == [1, 2]


def _trajectory(sim: BatchedSim, seeds: list[int], steps: int = 80) -> list:
    rngs = [np.random.default_rng(s) for s in seeds]
    out = []
    for _ in range(steps):
        res = sim.step(random_actions(sim, rngs))
        out.append((sim.state.copy(), res.reward.copy()))
        if sim.state.done.any():
            sim.reset(sim.state.done)
    return out


SC2_TIMING = {"attack_windup": "sc2", "missiles": "sc2", "hit_timing": "sc2", "cooldown_delay": "sc2"}


@pytest.mark.parametrize("options", [{}, SC2_TIMING, {"turning": "sc2"}], ids=["rules_before", "sc2_timing", "turning"])
def test_batch_equals_single_with_jitter(options: dict) -> None:
    batch = BatchedSim("2s3z", n_envs=3, seed=10, spawn_jitter=1.0, **options)
    traj = _trajectory(batch, [100, 101, 102])
    for i in range(3):
        alone = BatchedSim("2s3z", n_envs=1, seed=10 + i, spawn_jitter=1.0, **options)
        single = _trajectory(alone, [100 + i])
        for (bs, br), (ss, sr) in zip(traj, single, strict=True):
            np.testing.assert_array_equal(bs.unit_pos[i], ss.unit_pos[0])
            np.testing.assert_array_equal(bs.unit_health[i], ss.unit_health[0])
            np.testing.assert_array_equal(bs.unit_cooldown[i], ss.unit_cooldown[0])
            np.testing.assert_array_equal(bs.unit_effect_loop[i], ss.unit_effect_loop[0])
            np.testing.assert_array_equal(bs.unit_facing[i], ss.unit_facing[0])
            assert br[i] == sr[0]


def test_jitter_differs_per_episode_and_battle() -> None:
    sim = BatchedSim("3m", n_envs=2, seed=0, spawn_jitter=0.5)
    first = sim.state.unit_pos.copy()
    assert not np.array_equal(first[0], first[1])
    assert np.abs(first - BatchedSim("3m", n_envs=2).state.unit_pos).max() <= 0.5
    sim.reset()
    assert not np.array_equal(first, sim.state.unit_pos)


def test_determinism() -> None:
    a = _trajectory(BatchedSim("MMM", n_envs=2, seed=5, spawn_jitter=0.3), [1, 2], steps=40)
    b = _trajectory(BatchedSim("MMM", n_envs=2, seed=5, spawn_jitter=0.3), [1, 2], steps=40)
    for (sa, ra), (sb, rb) in zip(a, b, strict=True):
        np.testing.assert_array_equal(sa.unit_pos, sb.unit_pos)
        np.testing.assert_array_equal(ra, rb)


def test_bad_actions() -> None:
    sim = BatchedSim("3m", n_envs=2)
    with pytest.raises(ValueError, match=r"shape \(2, 3\)"):
        sim.step(np.ones((2, 4), np.int64))
    with pytest.raises(ValueError, match="integers"):
        sim.step(np.ones((2, 3), np.float32))
    with pytest.raises(ValueError, match=r"battle 1 agent 2: action 9 out of range \[0, 9\)"):
        sim.step(np.array([[1, 1, 1], [1, 1, 9]]))
    # attacking an enemy beyond the shoot range is unavailable
    with pytest.raises(ValueError, match=r"battle 0 agent 1: action 6 is not available; available: \[1, 2, 3, 4, 5\]"):
        sim.step(np.array([[1, 6, 1], [1, 1, 1]]))
    kill(sim, 0, [0])
    with pytest.raises(ValueError, match=r"battle 0 agent 0: action 1 is not available; available: \[0\]"):
        sim.step(np.array([[1, 1, 1], [1, 1, 1]]))


def test_invalid_action_noop() -> None:
    sim = BatchedSim("3m", n_envs=1, invalid_action="noop")
    kill(sim, 0, [0])
    sim.step(np.array([[4, 6, 4]]))  # dead agent 0 -> no-op, agent 1's attack -> stop
    assert sim.state.last_actions.tolist() == [[0, 1, 4]]
