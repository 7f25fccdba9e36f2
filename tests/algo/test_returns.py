"""TD(lambda) against a brute-force lambda-return built from explicit n-step returns (starry-sky style)."""

from __future__ import annotations

import pytest
import torch

from coma_dist.algo.returns import nstep_targets, td_lambda_targets


def make_episodes(lengths: list[int], t_max: int, ends: list[str], n_agents: int = 2, seed: int = 0):
    """Random rewards/Q with episodes of the given lengths ending 'term' or 'trunc', padded to t_max."""
    g = torch.Generator().manual_seed(seed)
    b = len(lengths)
    rewards = torch.randn(b, t_max, generator=g)
    target_q = torch.randn(b, t_max + 1, n_agents, generator=g)
    filled = torch.zeros(b, t_max, dtype=torch.bool)
    term = torch.zeros_like(filled)
    trunc = torch.zeros_like(filled)
    for i, (length, end) in enumerate(zip(lengths, ends, strict=True)):
        filled[i, :length] = True
        (term if end == "term" else trunc)[i, length - 1] = True
        rewards[i, length:] = 0.0
    return rewards, target_q, term, trunc, filled


def brute_lambda_return(rewards, target_q, term, trunc, filled, gamma, lam, bootstrap):
    """O(T^2) forward view: (1-lam) sum_n lam^(n-1) G^(n) + lam^(L-t-1) G^(L-t), per episode."""
    b, t_max = rewards.shape
    out = torch.zeros(b, t_max, target_q.shape[-1], dtype=torch.float64)
    r, q = rewards.double(), target_q.double()
    for i in range(b):
        length = int(filled[i].sum())
        boot_end = bool(trunc[i, length - 1]) and bootstrap and not bool(term[i, length - 1])
        for t in range(length):
            horizon = length - t
            g_n = []
            for n in range(1, horizon + 1):
                ret = sum(gamma**k * r[i, t + k] for k in range(n))
                if t + n < length or boot_end:  # bootstrap inside the episode, or at a bootstrapped time-out
                    ret = ret + gamma**n * q[i, t + n]
                g_n.append(ret)
            lam_ret = sum((1 - lam) * lam ** (n - 1) * g_n[n - 1] for n in range(1, horizon))
            out[i, t] = lam_ret + lam ** (horizon - 1) * g_n[-1]
    return out


CASES = [
    ([5, 3, 1], 5, ["term", "term", "term"]),
    ([6, 6], 6, ["trunc", "term"]),
    ([4, 7, 2, 7], 7, ["trunc", "trunc", "term", "term"]),
]


@pytest.mark.parametrize("lengths,t_max,ends", CASES)
@pytest.mark.parametrize("bootstrap", [True, False])
@pytest.mark.parametrize("lam", [0.0, 0.8, 1.0])
def test_td_lambda_matches_brute_force(lengths, t_max, ends, bootstrap, lam) -> None:
    data = make_episodes(lengths, t_max, ends, seed=len(lengths) + t_max)
    gamma = 0.9
    got = td_lambda_targets(*data, gamma=gamma, td_lambda=lam, timeout_bootstrap=bootstrap)
    want = brute_lambda_return(*data, gamma, lam, bootstrap)
    torch.testing.assert_close(got.double(), want, rtol=1e-5, atol=1e-5)
    assert (got[~data[4]] == 0).all()  # padding rows are exactly zero


def test_timeout_bootstrap_changes_only_truncated_episodes() -> None:
    data = make_episodes([4, 4], 4, ["trunc", "term"])
    on = td_lambda_targets(*data, gamma=0.99, td_lambda=0.8, timeout_bootstrap=True)
    off = td_lambda_targets(*data, gamma=0.99, td_lambda=0.8, timeout_bootstrap=False)
    assert not torch.allclose(on[0], off[0])
    torch.testing.assert_close(on[1], off[1])
    rewards, target_q = data[0], data[1]
    torch.testing.assert_close(off[0, 3], rewards[0, 3].expand(2))  # time-out as terminal: G = r
    torch.testing.assert_close(on[0, 3], rewards[0, 3] + 0.99 * target_q[0, 4])  # bootstrap from Qhat_L


@pytest.mark.parametrize("n_step", [1, 3])
@pytest.mark.parametrize("bootstrap", [True, False])
def test_nstep_matches_brute_force(n_step: int, bootstrap: bool) -> None:
    rewards, target_q, term, trunc, filled = make_episodes([5, 2, 5], 5, ["term", "trunc", "trunc"], seed=3)
    got = nstep_targets(rewards, target_q, term, trunc, filled, 0.9, n_step, bootstrap)
    want = torch.zeros_like(got)
    for i in range(3):
        length = int(filled[i].sum())
        boot_end = bool(trunc[i, length - 1]) and bootstrap
        for t in range(length):
            n = min(n_step, length - t)
            ret = sum(0.9**k * rewards[i, t + k] for k in range(n))
            if t + n < length or boot_end:
                ret = ret + 0.9**n * target_q[i, t + n]
            want[i, t] = ret
    torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-6)
    # TD(0) is the lambda = 0 return
    if n_step == 1:
        lam0 = td_lambda_targets(rewards, target_q, term, trunc, filled, 0.9, 0.0, bootstrap)
        torch.testing.assert_close(got, lam0)


def stepwise_lambda_return(rewards, target_q, term, trunc, filled, gamma, lam, bootstrap):
    """The backward blend one step at a time (the form td_lambda_targets had before its linear-recurrence rewrite)."""
    cont = (~(term.bool() | (trunc.bool() & (not bootstrap)))).double()
    mask, q, r = filled.double(), target_q.double(), rewards.double()
    next_valid = torch.cat([mask[:, 1:], torch.zeros_like(mask[:, :1])], dim=1)
    g_next, out = torch.zeros_like(q[:, 0]), []
    for t in reversed(range(rewards.shape[1])):
        nv = next_valid[:, t : t + 1]
        blend = nv * ((1 - lam) * q[:, t + 1] + lam * g_next) + (1 - nv) * q[:, t + 1]
        g_next = mask[:, t : t + 1] * (r[:, t : t + 1] + gamma * cont[:, t : t + 1] * blend)
        out.append(g_next)
    return torch.stack(out[::-1], dim=1)


@pytest.mark.parametrize("bootstrap", [True, False])
@pytest.mark.parametrize("lam", [0.0, 0.8, 1.0])
def test_td_lambda_equals_the_stepwise_blend_in_float64(bootstrap: bool, lam: float) -> None:
    """Long, padded episodes: the same values as the step-by-step recurrence to float64 rounding."""
    rewards, target_q, term, trunc, filled = make_episodes(
        [60, 27, 1, 45], 64, ["trunc", "term", "term", "trunc"], n_agents=3, seed=7
    )
    rewards, target_q = rewards.double(), target_q.double()
    got = td_lambda_targets(rewards, target_q, term, trunc, filled, 0.99, lam, bootstrap)
    want = stepwise_lambda_return(rewards, target_q, term, trunc, filled, 0.99, lam, bootstrap)
    assert got.dtype == torch.float64
    torch.testing.assert_close(got, want, rtol=1e-12, atol=1e-12)
