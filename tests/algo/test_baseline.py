"""The counterfactual baseline: its value pinned by brute force, single-pass vs |U| substituted critic calls."""

from __future__ import annotations

import itertools

import pytest
import torch

from coma_dist.algo.baseline import coma_advantages, counterfactual_baseline
from coma_dist.config import Config
from coma_dist.nn.critics import make_critic

N, A, S, O = 3, 4, 5, 6


def hand_input(state, obs, joint, prev, a):
    """s || o^a || u^{-a} (own block zero) || u_{t-1} || id, built without the library builders."""
    others = []
    for b in range(N):
        others.append(torch.zeros(A) if b == a else torch.nn.functional.one_hot(joint[b], A).float())
    prev_1h = [torch.nn.functional.one_hot(prev[b], A).float() for b in range(N)]
    return torch.cat([state, obs[a], *others, *prev_1h, torch.eye(N)[a]])


def test_single_pass_baseline_equals_substituted_calls() -> None:
    torch.manual_seed(0)
    env_info = dict(n_agents=N, n_actions=A, obs_shape=O, state_shape=S, episode_limit=2, n_envs=1)
    critic = make_critic("coma", env_info, Config())
    state, obs = torch.randn(2, S), torch.randn(2, N, O)
    actions = torch.randint(0, A, (2, N))
    onehot = torch.nn.functional.one_hot(actions, A).float()
    q_all = critic(critic.build_inputs(state[None], obs[None], onehot[None])).q[0, 1]  # t = 1: [N, A]
    pi = torch.softmax(torch.randn(N, A), -1)
    b_fast = counterfactual_baseline(q_all, pi)
    for a in range(N):
        q_sub = []
        for u in range(A):
            joint = actions[1].clone()
            joint[a] = u  # own block is zeroed anyway: the input must not depend on u
            x = hand_input(state[1], obs[1], joint, actions[0], a)
            q_sub.append(critic.net(x)[u])  # the critic's value of agent a taking u, others fixed
        q_sub = torch.stack(q_sub)
        torch.testing.assert_close(q_all[a], q_sub)
        torch.testing.assert_close(b_fast[a], (pi[a] * q_sub).sum())
    adv = coma_advantages(q_all, pi, actions[1])
    torch.testing.assert_close(adv, q_all.gather(1, actions[1][:, None]).squeeze(1) - b_fast)
    assert not adv.requires_grad


def brute_force_baseline(payoff: torch.Tensor, pi: torch.Tensor, joint: tuple[int, ...], agent: int) -> float:
    """b^a = sum_u pi^a(u) Q(s, (u^-a, u)): agent a's action replaced by each u in turn, the others kept."""
    total = 0.0
    for u in range(payoff.shape[agent]):
        swapped = list(joint)
        swapped[agent] = u
        total += float(pi[agent, u]) * float(payoff[tuple(swapped)])
    return total


def test_baseline_and_advantage_pin_the_counterfactual_value() -> None:
    """On a joint payoff Q(u1, u2, u3), every agent's b and A equal the brute-force sum, for every joint action.

    Non-uniform pi, distinct payoffs: a zero, max-Q, mean-Q or Q(taken) baseline gives other values.
    """
    g = torch.Generator().manual_seed(5)
    payoff = torch.randn(A, A, A, generator=g, dtype=torch.float64)  # N = 3 agents
    pi = torch.softmax(3 * torch.randn(N, A, generator=g, dtype=torch.float64), -1)
    wrong = {"zero": [], "max": [], "mean": [], "taken": []}  # |b - a wrong baseline| over all cases
    for joint in itertools.product(range(A), repeat=N):
        # the critic's per-agent output: Q with agent a's action varied, the others at the joint action
        q_all = torch.stack(
            [payoff[(slice(None), *joint[1:])], payoff[joint[0], :, joint[2]], payoff[(*joint[:2], slice(None))]]
        )
        b = counterfactual_baseline(q_all, pi)
        adv = coma_advantages(q_all, pi, torch.tensor(joint))
        for a in range(N):
            want = brute_force_baseline(payoff, pi, joint, a)
            assert float(b[a]) == pytest.approx(want, rel=1e-12, abs=1e-12)
            assert float(adv[a]) == pytest.approx(float(payoff[joint]) - want, rel=1e-12, abs=1e-12)
            for key, x in zip(wrong, (0.0, q_all[a].max(), q_all[a].mean(), payoff[joint]), strict=True):
                wrong[key].append(abs(want - float(x)))
    assert all(max(gaps) > 0.1 for gaps in wrong.values())  # the data tells those baselines apart


def test_baseline_broadcasts_over_leading_dims() -> None:
    """[B, T, N, A] inputs give [B, T, N] outputs, each the dot product of its own row."""
    g = torch.Generator().manual_seed(6)
    q, logits = torch.randn(2, 3, N, A, generator=g), torch.randn(2, 3, N, A, generator=g)
    pi = torch.softmax(logits, -1)
    actions = torch.randint(0, A, (2, 3, N), generator=g)
    b = counterfactual_baseline(q, pi)
    adv = coma_advantages(q, pi, actions)
    assert b.shape == adv.shape == (2, 3, N)
    for idx in itertools.product(range(2), range(3), range(N)):
        want = sum(float(pi[idx][u]) * float(q[idx][u]) for u in range(A))
        assert float(b[idx]) == pytest.approx(want, rel=1e-5, abs=1e-6)
        assert float(adv[idx]) == pytest.approx(float(q[idx][actions[idx]]) - want, rel=1e-5, abs=1e-6)


def test_baseline_has_zero_expected_gradient() -> None:
    """sum_u pi(u) b grad log pi(u) = 0, so the COMA gradient equals the true gradient of E_pi[Q]."""
    torch.manual_seed(1)
    logits = torch.randn(A, dtype=torch.float64, requires_grad=True)
    q = torch.randn(A, dtype=torch.float64)
    pi = torch.softmax(logits, -1)
    log_pi = torch.log_softmax(logits, -1)
    adv = coma_advantages(q.expand(A, A), pi.detach().expand(A, A), torch.arange(A))  # each action in turn
    g_coma = torch.autograd.grad((pi.detach() * adv * log_pi).sum(), logits, retain_graph=True)[0]
    g_true = torch.autograd.grad((pi * q).sum(), logits)[0]  # d/dz E_pi[Q]
    torch.testing.assert_close(g_coma, g_true, atol=1e-12, rtol=0)
