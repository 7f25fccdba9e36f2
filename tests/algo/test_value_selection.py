"""Epsilon-greedy acting over Q values: the distribution, against a count by hand."""

from __future__ import annotations

import torch

from coma_dist.algo.action_selection import behaviour_policy, epsilon_greedy_policy, masked_policy


def test_epsilon_greedy_puts_one_minus_epsilon_on_the_best_available_action_and_spreads_the_rest():
    q = torch.tensor([[3.0, 9.0, 1.0, 2.0], [5.0, 5.0, -1.0, 0.0]])
    avail = torch.tensor([[True, False, True, True], [True, True, False, True]])
    pi = epsilon_greedy_policy(q, avail, 0.3)
    # row 0: 9.0 is unavailable, so the best is action 0; three available -> 0.1 each from the floor
    torch.testing.assert_close(pi[0], torch.tensor([0.7 + 0.1, 0.0, 0.1, 0.1]))
    # row 1: a tie between actions 0 and 1 goes to the first
    torch.testing.assert_close(pi[1], torch.tensor([0.7 + 0.1, 0.1, 0.0, 0.1]))
    assert torch.equal(epsilon_greedy_policy(q, avail, 0.0), torch.tensor([[1.0, 0, 0, 0], [1.0, 0, 0, 0]]))
    torch.testing.assert_close(epsilon_greedy_policy(q, avail, 1.0)[0], torch.tensor([1 / 3, 0, 1 / 3, 1 / 3]))


def test_a_per_row_epsilon_and_the_selector_switch():
    q = torch.randn(4, 3, 5)
    avail = torch.rand(4, 3, 5) < 0.6
    avail[..., 2] = True
    eps = torch.tensor([0.0, 0.2, 0.5, 1.0]).view(4, 1, 1)
    pi = behaviour_policy(q, avail, eps, "epsilon_greedy")
    torch.testing.assert_close(pi.sum(-1), torch.ones(4, 3))
    assert bool((pi[~avail] == 0).all())
    best = q.masked_fill(~avail, float("-inf")).argmax(-1)
    on_best = pi.gather(-1, best.unsqueeze(-1)).squeeze(-1)
    n = avail.sum(-1).float()
    torch.testing.assert_close(on_best, (1 - eps.view(4, 1)) + eps.view(4, 1) / n)
    assert torch.equal(behaviour_policy(q, avail, 0.1, "softmax"), masked_policy(q, avail, 0.1))
