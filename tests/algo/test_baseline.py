"""The counterfactual baseline: single-pass vs |U| substituted critic calls, and its zero expected gradient."""

from __future__ import annotations

import itertools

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


def test_baseline_has_zero_expected_gradient() -> None:
    """sum_u pi(u) b grad log pi(u) = 0 exactly, so the COMA gradient equals the Q-only gradient."""
    torch.manual_seed(1)
    logits = torch.randn(A, dtype=torch.float64, requires_grad=True)
    q = torch.randn(A, dtype=torch.float64)
    pi = torch.softmax(logits, -1)
    b = counterfactual_baseline(q, pi.detach())
    log_pi = torch.log_softmax(logits, -1)
    # exact enumeration over the agent's action instead of sampling
    g_baseline = torch.autograd.grad((pi.detach() * b * log_pi).sum(), logits, retain_graph=True)[0]
    torch.testing.assert_close(g_baseline, torch.zeros(A, dtype=torch.float64), atol=1e-12, rtol=0)
    adv = q - b
    g_coma = torch.autograd.grad((pi.detach() * adv * log_pi).sum(), logits, retain_graph=True)[0]
    g_q = torch.autograd.grad((pi.detach() * q * log_pi).sum(), logits, retain_graph=True)[0]
    torch.testing.assert_close(g_coma, g_q, atol=1e-12, rtol=0)
    g_true = torch.autograd.grad((pi * q).sum(), logits)[0]  # d/dz E_pi[Q]
    torch.testing.assert_close(g_coma, g_true, atol=1e-12, rtol=0)


def test_two_agent_expected_gradient_by_enumeration() -> None:
    """Over the joint action space, COMA's expected per-agent gradient is the true policy gradient."""
    torch.manual_seed(2)
    n, a = 2, 3
    logits = torch.randn(n, a, dtype=torch.float64, requires_grad=True)
    payoff = torch.randn(a, a, dtype=torch.float64)  # shared reward Q(u1, u2)
    pi = torch.softmax(logits, -1)
    expected = 0.0
    for u in itertools.product(range(a), repeat=n):
        p_joint = pi[0, u[0]].detach() * pi[1, u[1]].detach()
        for ag in range(n):
            q_cf = payoff[:, u[1]] if ag == 0 else payoff[u[0], :]  # Q with agent ag's action varied
            adv = q_cf[u[ag]] - counterfactual_baseline(q_cf, pi[ag].detach())
            expected = expected + p_joint * adv * torch.log_softmax(logits[ag], -1)[u[ag]]
    g = torch.autograd.grad(expected, logits, retain_graph=True)[0]
    j = torch.einsum("i,j,ij->", pi[0], pi[1], payoff)
    g_true = torch.autograd.grad(j, logits)[0]
    torch.testing.assert_close(g, g_true, atol=1e-12, rtol=0)
