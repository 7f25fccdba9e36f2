"""BatchedCopies: the protocol over B single envs, in-process and in worker processes."""

from __future__ import annotations

import os

import numpy as np
import pytest

from coma_dist.envs.vector import BatchedCopies, episode_seed, outcome


class CounterCopy:
    """2 agents, 3 actions; obs = the seed's random draw plus the step; ends when both agents pick 0."""

    def __init__(self, limit: int = 4, crash_on: int = -1, exit_on: int = -1) -> None:
        self.limit, self.crash_on, self.exit_on = limit, crash_on, exit_on
        self.rng, self.t = np.random.default_rng(0), 0

    def info(self) -> dict:
        return {"n_agents": 2, "n_actions": 3, "obs_shape": 2, "state_shape": 4, "episode_limit": self.limit}

    def _arrays(self):
        obs = np.stack([[self.rng.random(), self.t], [self.rng.random(), -self.t]]).astype(np.float32)
        return obs, obs.reshape(-1), np.ones((2, 3), bool)

    def reset(self, seed: int):
        self.rng, self.t = np.random.default_rng(seed), 0
        return self._arrays()

    def step(self, actions: np.ndarray):
        if int(actions[0]) == self.crash_on:
            raise RuntimeError("boom")
        if int(actions[0]) == self.exit_on:
            os._exit(3)
        self.t += 1
        return (*self._arrays(), outcome(float(actions.sum()), bool((actions == 0).all()), False))

    def close(self) -> None:
        pass


def make(n_envs: int = 3, seed: int = 0, vector: str = "sync", **copy_args) -> BatchedCopies:
    return BatchedCopies(lambda i: CounterCopy(**copy_args), n_envs, seed, "counter", vector, workers=2)


def test_done_copies_ignore_actions_and_the_time_limit_truncates():
    env = make(n_envs=2)
    env.reset()
    first = env.step(np.array([[0, 0], [1, 1]]))
    assert first.terminated.tolist() == [True, False] and first.reward.tolist() == [0.0, 2.0]
    final_obs = env.get_obs()[0]
    for t in range(2, 5):
        res = env.step(np.array([[2, 2], [1, 0]]))
        assert not res.active[0] and res.reward[0] == 0.0 and not res.terminated[0]
        assert np.array_equal(env.get_obs()[0], final_obs)  # the final observation stays until reset
        assert res.truncated[1] == (t == 4) and not res.terminated[1]


def test_reset_of_single_copies_leaves_the_others():
    env = make(n_envs=2)
    env.reset()
    env.step(np.array([[0, 0], [1, 1]]))
    before = env.get_obs()[1].copy()
    env.reset(np.array([True, False]))
    assert env.get_obs()[0, 0, 1] == 0.0 and np.array_equal(env.get_obs()[1], before)
    assert env.step(np.array([[1, 1], [1, 1]])).active.all()


def play(env: BatchedCopies, steps: int, seed: int = 7) -> list[np.ndarray]:
    rng, seen = np.random.default_rng(seed), []
    env.reset()
    for _ in range(steps):
        seen.append(env.get_obs())
        res = env.step(rng.integers(0, 3, (env.n_envs, 2)))
        seen.append(res.reward)
        if (res.terminated | res.truncated).any():
            env.reset(res.terminated | res.truncated)
    return seen


def test_copy_i_replays_a_single_env_seeded_seed_plus_i():
    batch = make(n_envs=3, seed=10)
    batch.reset()
    alone = make(n_envs=1, seed=12)
    alone.reset()
    assert np.array_equal(batch.get_obs()[2], alone.get_obs()[0])
    assert not np.array_equal(batch.get_obs()[0], batch.get_obs()[2])
    for _ in range(1, 4):  # the k-th episode depends on (seed + i, k) only, whatever the others did
        batch.reset(np.array([False, False, True]))
        alone.reset()
        assert np.array_equal(batch.get_obs()[2], alone.get_obs()[0])
    assert episode_seed(12, 0) != episode_seed(12, 1)


def test_subprocess_equals_sync_step_for_step():
    sync, sub = make(n_envs=5, seed=3), make(n_envs=5, seed=3, vector="subprocess")
    try:
        for a, b in zip(play(sync, 20), play(sub, 20), strict=True):
            assert np.array_equal(a, b)
    finally:
        sub.close()


@pytest.mark.parametrize(
    ("fault", "breaker", "message"),
    [
        ({"crash_on": 2}, (3, 0), r"counter: env copy 3 failed in its worker process: RuntimeError: boom"),
        ({"exit_on": 2}, (0, 0), r"env copies 0\.\.1 died \(exit code 3\)"),
    ],
)
def test_a_failing_copy_or_dead_worker_is_named(fault, breaker, message):
    env = make(n_envs=4, vector="subprocess", **fault)
    env.reset()
    actions = np.ones((4, 2), np.int64)
    actions[breaker] = 2
    with pytest.raises(RuntimeError, match=message):
        env.step(actions)
    env.close()


def test_bad_options_are_named():
    with pytest.raises(ValueError, match="env.args.vector must be one of sync, subprocess"):
        make(vector="threads")
    with pytest.raises(ValueError, match=r"actions must be \[3, 2\]"):
        env = make()
        env.reset()
        env.step(np.zeros((3,), np.int64))


def test_checkpoint_counters_round_trip_and_a_wrong_copy_count_is_refused():
    env = make()
    env.reset()
    env.reset(np.array([True, False, True]))
    saved = env.state_dict()
    fresh = make()
    fresh.load_state_dict(saved)
    assert fresh.episode_index.tolist() == [2, 1, 2] and fresh.done.all() and not fresh.resumes_episodes
    fresh.load_state_dict({})  # a checkpoint from before the counters were saved: nothing to restore
    assert fresh.episode_index.tolist() == [2, 1, 2]
    with pytest.raises(ValueError, match="env.n_envs must match"):
        make(n_envs=2).load_state_dict(saved)
