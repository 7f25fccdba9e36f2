"""Masked bounded softmax: exact zeros, the epsilon floor, sampling, greedy, gradients."""

from __future__ import annotations

import pytest
import torch

from coma_dist.algo.action_selection import (
    entropy,
    greedy_actions,
    masked_log_policy,
    masked_policy,
    masked_policy_and_log,
    sample_actions,
)
from coma_dist.algo.losses import coma_actor_loss, critic_td_loss
from coma_dist.algo.schedules import LinearSchedule, epsilon_at
from coma_dist.config import ExplorationConfig

AVAIL = torch.tensor([[True, False, True, True, False], [False, False, False, True, False]])


@pytest.mark.parametrize("eps", [0.0, 0.1, 0.5, 1.0])
def test_floor_arithmetic_and_exact_zeros(eps: float) -> None:
    logits = torch.tensor([[0.5, 9.0, -1.0, 2.0, 30.0], [1.0, 2.0, 3.0, 4.0, 5.0]])
    p = masked_policy(logits, AVAIL, eps)
    assert (p[~AVAIL] == 0).all()
    soft = torch.softmax(torch.tensor([0.5, -1.0, 2.0]), -1)
    torch.testing.assert_close(p[0, [0, 2, 3]], (1 - eps) * soft + eps / 3)
    torch.testing.assert_close(p[1, 3], torch.tensor(1.0))
    torch.testing.assert_close(p.sum(-1), torch.ones(2))
    log_p = masked_log_policy(logits, AVAIL, eps)
    torch.testing.assert_close(log_p.exp(), p)
    assert torch.isneginf(log_p[~AVAIL]).all()


def test_hugely_negative_available_logits() -> None:
    logits = torch.full((2, 5), -1e30)
    logits[0, 1] = 50.0  # unavailable and large: must not take the mass
    for eps in (0.0, 0.05):
        p = masked_policy(logits, AVAIL, eps)
        assert torch.isfinite(p).all() and (p[~AVAIL] == 0).all()
        torch.testing.assert_close(p[0, [0, 2, 3]], torch.full((3,), 1 / 3))
        assert torch.isfinite(masked_log_policy(logits, AVAIL, eps)[AVAIL]).all()
    # an available logit 1e30 below the others still gets the floor in log space (no log 0)
    z = torch.tensor([[0.0, 0.0, -1e30, 0.0, 0.0]])
    log_p = masked_log_policy(z, AVAIL[:1], 0.1)
    torch.testing.assert_close(log_p[0, 2], torch.log(torch.tensor(0.1 / 3)))


def test_unavailable_never_sampled() -> None:
    g = torch.Generator().manual_seed(0)
    avail = AVAIL.repeat(2000, 1)
    for logits in (torch.randn(4000, 5, generator=g) * 5, torch.full((4000, 5), -1e30)):
        p = masked_policy(logits, avail, 0.02)
        u = sample_actions(p, g)
        assert avail.gather(1, u[:, None]).all()
    counts = torch.bincount(u[::2], minlength=5).float() / 2000  # uniform over the 3 available actions
    torch.testing.assert_close(counts[[0, 2, 3]], torch.full((3,), 1 / 3), atol=0.05, rtol=0)


def test_sampling_is_deterministic_with_generator() -> None:
    p = masked_policy(torch.randn(64, 5), torch.ones(64, 5, dtype=torch.bool), 0.1)
    a = sample_actions(p, torch.Generator().manual_seed(7))
    b = sample_actions(p, torch.Generator().manual_seed(7))
    assert torch.equal(a, b)


def test_greedy_ignores_unavailable_and_all_unavailable_errors() -> None:
    logits = torch.tensor([[0.0, 10.0, 1.0, 0.5, 99.0], [1.0, 2.0, 3.0, 0.0, 5.0]])
    assert greedy_actions(logits, AVAIL).tolist() == [2, 3]
    zero_probs = torch.zeros(2, 5)  # underflowed probabilities: still an available action (pymarl bug)
    assert AVAIL.gather(1, greedy_actions(zero_probs, AVAIL)[:, None]).all()
    bad = AVAIL.clone()
    bad[1] = False
    with pytest.raises(ValueError, match="no available action"):
        masked_policy(logits, bad, 0.1)


def test_gradcheck_actor_loss_wrt_logits() -> None:
    torch.manual_seed(0)
    avail = torch.tensor([[True, True, False, True], [True, False, True, True], [False, True, True, True]])
    logits = torch.randn(3, 4, dtype=torch.float64, requires_grad=True)
    actions = torch.tensor([0, 2, 3])
    adv = torch.randn(3, dtype=torch.float64)
    mask = torch.tensor([1.0, 1.0, 0.0], dtype=torch.float64)

    def loss(z):
        log_p = masked_log_policy(z, avail, 0.1)
        p = masked_policy(z, avail, 0.1)
        return coma_actor_loss(log_p.gather(1, actions[:, None]).squeeze(1), adv, mask, entropy(p, log_p), 0.01)

    assert torch.autograd.gradcheck(loss, (logits,))
    loss(logits).backward()
    assert torch.isfinite(logits.grad).all() and (logits.grad[~avail] == 0).all()


def test_gradcheck_critic_loss() -> None:
    q = torch.randn(2, 3, 2, dtype=torch.float64, requires_grad=True)
    y = torch.randn(2, 3, 2, dtype=torch.float64)
    mask = (torch.rand(2, 3, 2) > 0.3).double()
    assert torch.autograd.gradcheck(lambda x: critic_td_loss(x, y, mask), (q,))
    torch.testing.assert_close(critic_td_loss(q, y, mask), ((q - y) ** 2 * mask).sum() / mask.sum())


def test_schedules() -> None:
    s = LinearSchedule(0.5, 0.02, 750)
    assert s.value(0) == 0.5 and s.value(750) == pytest.approx(0.02) and s.value(10_000) == pytest.approx(0.02)
    assert s.value(375) == pytest.approx(0.26)
    cfg = ExplorationConfig(epsilon_anneal_unit="steps", epsilon_anneal_time=100)
    assert epsilon_at(cfg, t_env=50, episodes=0) == pytest.approx((0.5 + 0.02) / 2)
    cfg = ExplorationConfig(epsilon_anneal_unit="episodes", epsilon_anneal_time=100)
    assert epsilon_at(cfg, t_env=50, episodes=100) == pytest.approx(0.02)
    with pytest.raises(ValueError, match="epsilon_anneal_unit must be 'episodes' or 'steps', got 'hours'"):
        epsilon_at(ExplorationConfig(epsilon_anneal_unit="hours"), 0, 0)


def test_schedule_edges() -> None:
    """duration 0 is 'finish at once' (no division by zero); duration 1 still starts at ``start``."""
    assert LinearSchedule(0.5, 0.1, 0).value(0) == 0.1
    assert LinearSchedule(0.5, 0.1, 1).value(0) == 0.5 and LinearSchedule(0.5, 0.1, 1).value(1) == pytest.approx(0.1)
    assert LinearSchedule(0.5, 0.1, 4).value(-3) == 0.5  # before the start: clamped


def test_loss_edges() -> None:
    """One valid entry is its own mean; the entropy bonus is off by default and scales with its coefficient."""
    log_pi, adv, ent = torch.tensor([[-1.0, -2.0]]), torch.tensor([[3.0, 5.0]]), torch.tensor([[0.5, 0.7]])
    one = torch.tensor([[1.0, 0.0]])
    torch.testing.assert_close(
        critic_td_loss(torch.tensor([[2.0, 9.0]]), torch.tensor([[0.5, 0.0]]), one), torch.tensor(2.25)
    )
    torch.testing.assert_close(coma_actor_loss(log_pi, adv, one, ent), torch.tensor(3.0))
    torch.testing.assert_close(coma_actor_loss(log_pi, adv, one, ent, entropy_coef=1.0), torch.tensor(2.5))


@pytest.mark.parametrize("eps", [0.0, 0.05, 1.0, "rows"])
def test_policy_and_log_together_equal_the_two_functions(eps) -> None:
    """The learner's one-pass (pi, log pi): the same values and gradients as masked_policy / masked_log_policy."""
    g = torch.Generator().manual_seed(0)
    logits = (torch.randn(6, 3, 9, generator=g, dtype=torch.float64) * 4).requires_grad_(True)
    avail = torch.rand(6, 3, 9, generator=g) > 0.4
    avail[..., 2] = True
    if eps == "rows":  # a per-row tensor, as the learner passes the behaviour's epsilon
        eps = torch.rand(6, 1, 1, generator=g, dtype=torch.float64) * 0.5
    pi, log_pi = masked_policy_and_log(logits, avail, eps)
    want_pi, want_log = masked_policy(logits, avail, eps), masked_log_policy(logits, avail, eps)
    torch.testing.assert_close(pi, want_pi, rtol=1e-12, atol=1e-14)
    torch.testing.assert_close(log_pi, want_log, rtol=1e-12, atol=1e-14)  # -inf in the same places
    weights = torch.randn(6, 3, 9, generator=g, dtype=torch.float64)

    def objective(p, lp):
        return (p * weights).sum() + (entropy(p, lp) * weights[..., 0]).sum() + lp[avail].sum()

    got = torch.autograd.grad(objective(pi, log_pi), logits)[0]
    want = torch.autograd.grad(objective(want_pi, want_log), logits)[0]
    assert torch.isfinite(got).all()
    torch.testing.assert_close(got, want, rtol=1e-10, atol=1e-12)
