"""Critics: registry, shapes, and what each one may (not) depend on."""

from __future__ import annotations

import pytest
import torch

from coma_dist.config import ALGOS, BASE_ALGO, Q_ALGOS, VALUE_ALGOS, Config
from coma_dist.nn.critics import CRITICS, make_critic
from coma_dist.nn.inputs import actions_onehot
from coma_dist.registry import UnknownNameError

B, T1, N, A, O, S = 2, 4, 3, 5, 6, 7
ENV_INFO = dict(n_agents=N, n_actions=A, obs_shape=O, state_shape=S, episode_limit=T1 - 1, n_envs=B)


def run(critic, state, obs, actions):
    return critic(critic.build_inputs(state, obs, actions_onehot(actions, A)))


def data():
    torch.manual_seed(0)
    return torch.randn(B, T1, S), torch.randn(B, T1, N, O), torch.randint(0, A, (B, T1, N))


def test_registry_names_and_unknown() -> None:
    assert CRITICS.names() == ["central_qv", "central_v", "coma", "iac_q", "iac_v"]
    with pytest.raises(UnknownNameError, match="coma"):
        make_critic("comaa", ENV_INFO, Config())


@pytest.mark.parametrize(
    "name,q,v",
    [
        ("coma", True, False),
        ("central_v", False, True),
        ("central_qv", True, True),
        ("iac_v", False, True),
        ("iac_q", True, False),
    ],
)
def test_output_shapes(name: str, q: bool, v: bool) -> None:
    out = run(make_critic(name, ENV_INFO, Config()), *data())
    assert (out.q is not None) == q and (out.v is not None) == v
    if q:
        assert out.q.shape == (B, T1, N, A)
    if v:
        assert out.v.shape == (B, T1, N)


def test_config_names_the_critics_with_q_for_every_action() -> None:
    """config.Q_ALGOS (which validates actor_gradient=expected without importing torch) agrees with the critics."""
    with_q = {
        a
        for a in ALGOS
        if a not in VALUE_ALGOS and run(make_critic(BASE_ALGO.get(a, a), ENV_INFO, Config()), *data()).q is not None
    }
    assert with_q == set(Q_ALGOS)


def test_coma_q_ignores_own_action_but_not_others() -> None:
    critic = make_critic("coma", ENV_INFO, Config())
    state, obs, actions = data()
    base = run(critic, state, obs, actions).q
    own = actions.clone()
    own[:, 1, 0] = (own[:, 1, 0] + 1) % A
    changed = run(critic, state, obs, own).q
    torch.testing.assert_close(changed[:, 1, 0], base[:, 1, 0])  # agent 0's own action is masked
    assert not torch.allclose(changed[:, 1, 1], base[:, 1, 1])  # agent 1 sees agent 0's action


def test_central_v_ignores_current_actions() -> None:
    critic = make_critic("central_v", ENV_INFO, Config())
    state, obs, actions = data()
    other = actions.clone()
    other[:, 2] = (other[:, 2] + 1) % A
    a, b = run(critic, state, obs, actions).v, run(critic, state, obs, other).v
    torch.testing.assert_close(a[:, :3], b[:, :3])  # rows <= 2 do not see u_2
    assert not torch.allclose(a[:, 3], b[:, 3])  # row 3 sees it as u_{t-1}


def assert_differs(changed: torch.Tensor, base: torch.Tensor) -> None:
    """Every batch row of ``changed`` differs from ``base`` (not just one of them)."""
    gap = (changed - base).abs().reshape(changed.shape[0], -1).amax(-1)
    assert bool((gap > 1e-5).all()), f"output did not change where it must: max |diff| per row {gap.tolist()}"


@pytest.mark.parametrize("name", ["iac_v", "iac_q"])
def test_independent_critics_are_causal_and_local(name: str) -> None:
    """Agent 1's output at t sees its own o_<=t and u_<t, and nothing of the future, the state or other agents.

    Both halves are checked: what must not change (causal, local) and what must (so a critic that
    ignores its inputs, e.g. returns zeros or only a bias, or forgets its history, fails).
    """
    torch.manual_seed(0)  # the critic's weights, so a dead-ReLU coincidence cannot come and go with test order
    critic = make_critic(name, ENV_INFO, Config())
    state, obs, actions = data()
    key = "q" if name == "iac_q" else "v"

    def out(s: torch.Tensor, o: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        return getattr(run(critic, s, o, u), key)

    base = out(state, obs, actions)
    others = [0, 2]

    later = obs.clone()
    later[:, 2, 1] += 5.0  # agent 1's observation at t=2
    changed = out(state, later, actions)
    torch.testing.assert_close(changed[:, :2], base[:, :2])  # causal: rows t<2 do not see o_2
    torch.testing.assert_close(changed[:, :, others], base[:, :, others])  # local: other agents do not see it
    assert_differs(changed[:, 2, 1], base[:, 2, 1])  # agent 1 sees o_2 at t=2 ...
    assert_differs(changed[:, 3, 1], base[:, 3, 1])  # ... and remembers it at t=3 (the GRU's history)

    acted = actions.clone()
    acted[:, 1, 1] = (acted[:, 1, 1] + 1) % A  # agent 1's action at t=1, its u_{t-1} at t=2
    changed = out(state, obs, acted)
    torch.testing.assert_close(changed[:, :2], base[:, :2])  # u_1 is not an input before t=2
    torch.testing.assert_close(changed[:, :, others], base[:, :, others])
    assert_differs(changed[:, 2, 1], base[:, 2, 1])

    other_agent = obs.clone()
    other_agent[:, :, 1] += 5.0
    local = out(torch.randn_like(state), other_agent, actions)  # state and agent 1 changed
    torch.testing.assert_close(local[:, :, 0], base[:, :, 0])
    assert_differs(local[:, 0, 1], base[:, 0, 1])  # agent 1 itself sees its own change from t=0
