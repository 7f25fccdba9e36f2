"""The gymnasium adapter on a fake env (the mapping, pinned) and on lbforaging / rware (the real thing)."""

from __future__ import annotations

import copy as copy_module
import itertools
import sys

import numpy as np
import pytest

from coma_dist.config import EnvConfig
from coma_dist.envs.factory import make_env
from coma_dist.envs.vector import episode_seed
from coma_dist.loader import load_config
from tests.helpers.optional import need

gym = need("gymnasium")
FAKE_ID = "CoMaFakeTeam-v0"


class FakeTeamEnv(gym.Env):
    """2 agents (3 and 4 actions), lbforaging-style: the step limit ends the episode as 'terminated'.

    rewards [u0, 2 u1]; both agents choosing 0 ends the episode (a real termination);
    info["action_mask"] forbids agent 1's action 3 on odd steps; obs draw from np_random.
    """

    def __init__(self, max_episode_steps: int = 5) -> None:
        self.observation_space = gym.spaces.Tuple([gym.spaces.Box(0, 1, (3,)), gym.spaces.Box(0, 1, (3,))])
        self.action_space = gym.spaces.Tuple([gym.spaces.Discrete(3), gym.spaces.Discrete(4)])
        self._max_episode_steps, self.t = max_episode_steps, 0

    def _obs(self):
        return tuple(self.np_random.random(3).astype(np.float64) for _ in range(2))  # float64: the adapter casts

    def _info(self) -> dict:
        return {"action_mask": ([1, 1, 1], [1, 1, 1, int(self.t % 2 == 0)])}

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self._obs(), self._info()

    def step(self, actions):
        self.t += 1
        done = (actions[0] == 0 and actions[1] == 0) or self.t >= self._max_episode_steps
        return self._obs(), [float(actions[0]), 2.0 * actions[1]], done, False, self._info()


if FAKE_ID not in gym.envs.registry:
    gym.register(id=FAKE_ID, entry_point=FakeTeamEnv)


def fake(n_envs: int = 2, seed: int = 0, **args):
    return make_env(EnvConfig(name="gymnasium", n_envs=n_envs, args={"id": FAKE_ID, **args}), seed=seed)


def test_env_info_state_and_label():
    env = fake()
    assert env.get_env_info() == {
        "n_agents": 2,
        "n_actions": 4,
        "obs_shape": 3,
        "state_shape": 6,
        "episode_limit": 5,
        "n_envs": 2,
    }
    assert env.label == "gymnasium_CoMaFakeTeam-v0"
    env.reset()
    obs, state = env.get_obs(), env.get_state()
    assert obs.dtype == np.float32 and np.array_equal(state, obs.reshape(2, -1))


@pytest.mark.parametrize(("mode", "expected"), [("sum", 1.0 + 4.0), ("mean", 2.5)])
def test_team_reward_is_the_sum_or_mean(mode, expected):
    env = fake(reward=mode)
    env.reset()
    assert env.step(np.array([[1, 2], [1, 2]])).reward.tolist() == [expected, expected]


def test_termination_and_the_env_limit_as_truncation():
    env = fake()
    env.reset()
    res = env.step(np.array([[0, 0], [1, 1]]))
    assert res.terminated.tolist() == [True, False] and not res.truncated.any()
    for t in range(2, 6):
        res = env.step(np.array([[1, 1], [1, 1]]))
        assert res.truncated[1] == (t == 5) and not res.terminated[1]
    as_env = fake(limit_is_truncation=False)
    as_env.reset()
    for _ in range(5):
        res = as_env.step(np.ones((2, 2), np.int64))
    assert res.terminated.all() and not res.truncated.any()


def test_the_time_limit_option_truncates_earlier():
    env = fake(time_limit=3)
    assert env.get_env_info()["episode_limit"] == 3
    env.reset()
    ends = [env.step(np.ones((2, 2), np.int64)).truncated.all() for _ in range(3)]
    assert ends == [False, False, True]


def test_action_masks_from_info_and_unequal_action_counts():
    env = fake()
    env.reset()
    assert env.get_avail_actions()[0].tolist() == [[True, True, True, False], [True, True, True, True]]
    env.step(np.ones((2, 2), np.int64))
    assert env.get_avail_actions()[0, 1].tolist() == [True, True, True, False]


def test_copy_i_equals_a_single_env_seeded_seed_plus_i():
    batch, alone = fake(n_envs=3, seed=4), fake(n_envs=1, seed=6)
    raw = gym.make(FAKE_ID, disable_env_checker=True)
    raw_obs, _ = raw.reset(seed=episode_seed(6, 0))
    batch.reset()
    alone.reset()
    assert np.allclose(batch.get_obs()[2], np.stack(raw_obs))
    for _ in range(3):
        batch.step(np.ones((3, 2), np.int64))
        alone.step(np.ones((1, 2), np.int64))
        assert np.array_equal(batch.get_obs()[2], alone.get_obs()[0])


def test_subprocess_mode_equals_sync_mode():
    sync, sub = fake(n_envs=3, seed=1), fake(n_envs=3, seed=1, vector="subprocess", workers=2)
    rng = np.random.default_rng(0)
    try:
        sync.reset()
        sub.reset()
        for _ in range(12):
            actions = rng.integers(0, 3, (3, 2))
            a, b = sync.step(actions), sub.step(actions)
            assert np.array_equal(a.reward, b.reward) and np.array_equal(a.truncated, b.truncated)
            assert np.array_equal(sync.get_obs(), sub.get_obs())
            done = a.terminated | a.truncated
            sync.reset(done)
            sub.reset(done)
    finally:
        sub.close()


def test_unknown_id_lists_close_matches():
    need("lbforaging")
    with pytest.raises(ValueError, match="close matches: .*Foraging-10x10-3p-3f-v3"):
        fake(id="Foraging-10x10-3p-3f-v9")


def test_missing_package_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "gymnasium", None)  # makes `import gymnasium` fail
    with pytest.raises(ImportError, match=r"pip install coma-dist\[envs\]"):
        fake()


def test_lbforaging_through_the_adapter():
    need("lbforaging")
    env = make_env(EnvConfig(name="gymnasium", n_envs=2, args={"id": "Foraging-8x8-2p-1f-v3"}), seed=0)
    info = env.get_env_info()
    assert (info["n_agents"], info["n_actions"], info["episode_limit"]) == (2, 6, 50)
    raw = gym.make("Foraging-8x8-2p-1f-v3", disable_env_checker=True)
    raw_obs, _ = raw.reset(seed=episode_seed(1, 0))
    env.reset()
    assert np.array_equal(env.get_obs()[1], np.stack(raw_obs))
    rng, ends = np.random.default_rng(0), 0
    for _ in range(60):
        res = env.step((rng.random((2, 2, 6)) * env.get_avail_actions()).argmax(-1))
        ends += int((res.terminated | res.truncated).sum())
        assert np.isfinite(res.reward).all()
    assert ends >= 2  # every episode ends by the 50-step limit


def test_lbforaging_masks_are_its_valid_actions():
    """LOAD only next to food, no move off the grid or into an occupied cell (lbforaging turns those into NONE)."""
    need("lbforaging")
    from coma_dist.envs.gymnasium_env import GymnasiumCopy

    copy = GymnasiumCopy("Foraging-8x8-2p-3f-v3", {}, "sum", 0, True)
    raw, rng, loads = copy.env.unwrapped, np.random.default_rng(0), 0
    _, _, avail = copy.reset(seed=3)
    for _ in range(200):
        for a, player in enumerate(raw.players):
            r, c = player.position
            free = [
                r > 0 and raw.field[r - 1, c] == 0,
                r < raw.rows - 1 and raw.field[r + 1, c] == 0,
                c > 0 and raw.field[r, c - 1] == 0,
                c < raw.cols - 1 and raw.field[r, c + 1] == 0,
            ]
            assert avail[a].tolist() == [True, *free, raw.adjacent_food(r, c) > 0]
            loads += int(avail[a, 5])
        _, _, avail, out = copy.step((rng.random(avail.shape) * avail).argmax(-1))
        if out[1] or out[2]:  # terminated or truncated
            _, _, avail = copy.reset(seed=int(rng.integers(1 << 30)))
    assert loads > 0  # the walk met food


def _rware_outcome(raw, joint: list[int]) -> tuple:
    """The warehouse after one step of ``joint`` (on a deep copy; ``raw`` is untouched)."""
    trial = copy_module.deepcopy(raw)
    rewards = trial.step(list(joint))[1]
    agents = tuple((a.x, a.y, a.dir, a.carrying_shelf.id if a.carrying_shelf else 0) for a in trial.agents)
    return agents, tuple((s.x, s.y) for s in trial.shelfs), tuple(s.id for s in trial.request_queue), list(rewards)


def _rware_effective(raw, agent: int, action: int, stop_at_first: bool, seen: dict) -> bool:
    """Whether ``action`` of ``agent`` changes the step's outcome from NOOP's for some joint action of the others.

    ``seen`` memoises outcomes by joint action for one warehouse state (the NOOP joints recur).
    """

    def outcome(joint: list[int]) -> tuple:
        key = tuple(joint)
        if key not in seen:
            seen[key] = _rware_outcome(raw, joint)
        return seen[key]

    effective = False
    for rest in itertools.product(range(5), repeat=len(raw.agents) - 1):
        if outcome([*rest[:agent], action, *rest[agent:]]) != outcome([*rest[:agent], 0, *rest[agent:]]):
            effective = True
            if stop_at_first:
                break
    return effective


def test_rware_masks_are_exactly_the_actions_its_step_makes_a_noop_whatever_the_others_do():
    """Over a walk, against every action of the other agent: a masked FORWARD / TOGGLE_LOAD never changes the
    step's outcome (positions, shelves, requests, rewards) from what NOOP gives, an available one does for some."""
    need("rware")
    from coma_dist.envs.gymnasium_env import GymnasiumCopy

    copy = GymnasiumCopy("rware-tiny-2ag-v2", {}, "sum", 0, True)
    raw, rng = copy.env.unwrapped, np.random.default_rng(0)
    _, _, avail = copy.reset(seed=5)
    checked, used = np.zeros((2, 5), int), np.zeros(5, int)
    for _ in range(200):
        assert avail[:, [0, 2, 3]].all()  # NOOP, LEFT, RIGHT always do what they say
        seen: dict = {}
        for a in range(len(raw.agents)):
            for u in (1, 4):
                effective = _rware_effective(raw, a, u, bool(avail[a, u]), seen)
                assert effective == avail[a, u], f"agent {a}: action {u} available={avail[a, u]}, effective={effective}"
                checked[int(avail[a, u]), u] += 1
        # walk with a bias toward FORWARD and TOGGLE_LOAD so that shelves get carried
        actions = (rng.random(avail.shape) * avail * [1, 3, 1, 1, 3]).argmax(-1)
        used += np.bincount(actions, minlength=5)
        _, _, avail, out = copy.step(actions)
        if out[1] or out[2]:
            _, _, avail = copy.reset(seed=int(rng.integers(1 << 30)))
    assert (checked[:, [1, 4]] >= 10).all(), checked  # both actions seen masked and available
    assert (used > 0).all()


def _place(raw, spots) -> None:
    """Agents at (x, y, direction name), carrying nothing."""
    kind = type(raw.agents[0].dir)
    for agent, (x, y, facing) in zip(raw.agents, spots, strict=True):
        agent.x, agent.y, agent.dir, agent.carrying_shelf = x, y, kind[facing], None
    raw._recalc_grid()


@pytest.mark.parametrize("front, moves", [("RIGHT", True), ("LEFT", False), ("UP", False)])
def test_rware_forward_behind_an_agent_follows_what_that_agent_can_do(front, moves):
    """Behind an agent that can walk on, FORWARD is available (both move); behind one facing back at it (a
    head-on pair) or the grid's edge, it is masked, and rware indeed moves neither."""
    need("rware")
    from coma_dist.envs.gymnasium_env import GymnasiumCopy

    copy = GymnasiumCopy("rware-tiny-2ag-v2", {}, "sum", 0, True)
    raw = copy.env.unwrapped
    copy.reset(seed=1)
    _place(raw, [(3, 0, "RIGHT"), (4, 0, front)])  # row 0: free cells to the right, the edge above
    mask = copy._avail({})
    assert mask[0, 1] == moves and mask[1, 1] == moves
    raw.step([1, 1])
    assert [(a.x, a.y) for a in raw.agents] == ([(4, 0), (5, 0)] if moves else [(3, 0), (4, 0)])


def test_rware_forward_in_a_rotation_of_four_is_available_and_into_a_head_on_pair_is_not():
    """Four agents round a square turn together; turn the last one to face its predecessor and the square
    becomes a chain into a head-on pair: every FORWARD is masked, and rware moves nobody."""
    need("rware")
    from coma_dist.envs.gymnasium_env import GymnasiumCopy

    copy = GymnasiumCopy("rware-tiny-4ag-v2", {}, "sum", 0, True)
    raw = copy.env.unwrapped
    copy.reset(seed=1)
    square = [(3, 0, "RIGHT"), (4, 0, "DOWN"), (4, 1, "LEFT"), (3, 1, "UP")]
    _place(raw, square)
    assert copy._avail({})[:, 1].all()
    raw.step([1, 1, 1, 1])
    assert [(a.x, a.y) for a in raw.agents] == [(4, 0), (4, 1), (3, 1), (3, 0)]
    _place(raw, [*square[:3], (3, 1, "RIGHT")])
    assert not copy._avail({})[:, 1].any()
    raw.step([1, 1, 1, 1])
    assert [(a.x, a.y) for a in raw.agents] == [(3, 0), (4, 0), (4, 1), (3, 1)]


def test_rware_forward_into_a_carrying_agent_stays_available_and_into_a_standing_shelf_does_not():
    """The joint-action cases: behind an agent that carries its shelf away a FORWARD succeeds; into a shelf
    that stands (its agent only walks under it) rware cancels it whatever that agent does."""
    need("rware")
    from coma_dist.envs.gymnasium_env import GymnasiumCopy

    copy = GymnasiumCopy("rware-tiny-2ag-v2", {}, "sum", 0, True)
    raw = copy.env.unwrapped
    copy.reset(seed=1)
    right = type(raw.agents[0].dir).RIGHT
    for carried_ahead, moves in ((True, True), (False, False)):
        copy.reset(seed=1)
        back, front = raw.agents
        for agent, shelf, x in ((back, raw.shelfs[0], 3), (front, raw.shelfs[1], 4)):  # row 0: a highway
            agent.x, agent.y, agent.dir = x, 0, right
            shelf.x, shelf.y = x, 0
            agent.carrying_shelf = shelf if (agent is back or carried_ahead) else None
        raw._recalc_grid()
        mask = copy._avail({})
        assert mask[0, 1] == moves and mask[1, 1]  # FORWARD of the one behind, of the one in front
        assert not mask[0, 4]  # a carried shelf is never put down on a highway
        raw.step([1, 1])
        assert (back.x, front.x) == ((4, 5) if moves else (3, 5))


def test_action_mask_off_makes_every_action_available():
    need("lbforaging")
    args = {"id": "Foraging-8x8-2p-3f-v3", "action_mask": "off"}
    env = make_env(EnvConfig(name="gymnasium", n_envs=2, args=args), seed=0)
    env.reset()
    assert env.get_avail_actions().all()
    with pytest.raises(ValueError, match="env.args.action_mask must be one of auto, off, got 'on'"):
        fake(action_mask="on")


def test_env_family_defaults_layer_by_env_name():
    cfg = load_config(None, ["env.name=gymnasium", "env.args.id=Foraging-10x10-3p-3f-v3"])
    assert cfg.learner.standardise_rewards and cfg.learner.target_tau == 0.01
    sim = load_config(None, ["env.name=smac_sim"]).learner
    assert not sim.standardise_rewards and sim.target_tau == 0.0
