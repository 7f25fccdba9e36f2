"""Masked bounded-softmax policy, sampling and greedy selection (used by rollouts and the learner).

pi(u) = (1 - eps) softmax(z masked)_u + eps / |avail| on available actions, exactly 0 on
unavailable ones. Masking happens on the logits (-inf) BEFORE the softmax, so the
policy never depends on the logits of unavailable actions and an available action can
never lose all its mass to an unavailable one (pymarl's mask-after-softmax with an
underflowing softmax picked the unavailable no-op, coma-reference.md §6.1). The floor
divides by the number of available actions, so the result sums to 1 without a
renormalisation step.

``epsilon`` is a float, or a tensor that broadcasts against ``[..., 1]`` (the learner
passes each row's recorded behaviour epsilon, ``EpisodeBatch.epsilon``).
"""

from __future__ import annotations

import torch


def _check_avail(avail: torch.Tensor) -> torch.Tensor:
    avail = avail.bool()
    if not bool(avail.any(dim=-1).all()):
        raise ValueError("a row has no available action; every agent needs at least one (e.g. no-op)")
    return avail


Epsilon = float | torch.Tensor


def _is_zero(epsilon: Epsilon) -> bool:
    return not isinstance(epsilon, torch.Tensor) and epsilon == 0


def masked_policy(logits: torch.Tensor, avail: torch.Tensor, epsilon: Epsilon) -> torch.Tensor:
    """logits [..., A], avail [..., A] bool -> probs [..., A]; exactly 0 where unavailable."""
    avail = _check_avail(avail)
    soft = torch.softmax(logits.masked_fill(~avail, float("-inf")), dim=-1)
    if _is_zero(epsilon):
        return soft
    if isinstance(epsilon, torch.Tensor):
        epsilon = epsilon.to(soft.dtype)
    n_avail = avail.sum(dim=-1, keepdim=True).to(soft.dtype)
    return (1 - epsilon) * soft + epsilon * avail.to(soft.dtype) / n_avail


def masked_log_policy(logits: torch.Tensor, avail: torch.Tensor, epsilon: Epsilon) -> torch.Tensor:
    """log of ``masked_policy`` [..., A], computed stably (-inf where unavailable, NaN-free grads).

    log pi = logaddexp(log(1 - eps) + log_softmax(z), log(eps / |avail|)), so a hugely negative
    available logit gives log(eps / |avail|) rather than log(0).
    """
    avail = _check_avail(avail)
    log_soft = torch.log_softmax(logits.masked_fill(~avail, float("-inf")), dim=-1)
    if isinstance(epsilon, torch.Tensor):
        log_soft = _floored_log(log_soft, avail, epsilon.to(log_soft.dtype))
    elif epsilon > 0:
        log_soft = _floored_log(log_soft, avail, torch.tensor(float(epsilon), dtype=log_soft.dtype))
    return log_soft.masked_fill(~avail, float("-inf"))


def masked_policy_and_log(
    logits: torch.Tensor, avail: torch.Tensor, epsilon: Epsilon
) -> tuple[torch.Tensor, torch.Tensor]:
    """(``masked_policy``, ``masked_log_policy``) from one masked log-softmax (the learner needs both).

    softmax(z) is taken as exp(log_softmax(z)), equal up to float rounding, and the log-softmax is
    written out (max-shifted exp, sum, log): torch's fused softmax kernels are slow on a last
    dimension as short as |U| (measured on [2880, 9]: 1.5x this forward and backward, and the
    separate softmax was as much again). The max is detached: log-softmax does not depend on it.
    """
    avail = _check_avail(avail)
    masked = logits.masked_fill(~avail, float("-inf"))
    shifted = masked - masked.detach().amax(dim=-1, keepdim=True)
    log_soft = shifted - shifted.exp().sum(dim=-1, keepdim=True).log()
    soft = log_soft.exp()
    if _is_zero(epsilon):
        return soft, log_soft
    eps = (
        epsilon.to(log_soft.dtype)
        if isinstance(epsilon, torch.Tensor)
        else torch.tensor(float(epsilon), dtype=log_soft.dtype, device=log_soft.device)
    )
    n_avail = avail.sum(dim=-1, keepdim=True).to(soft.dtype)
    pi = (1 - eps) * soft + eps * avail.to(soft.dtype) / n_avail
    return pi, _floored_log(log_soft, avail, eps).masked_fill(~avail, float("-inf"))


def _floored_log(log_soft: torch.Tensor, avail: torch.Tensor, epsilon: torch.Tensor) -> torch.Tensor:
    """logaddexp(log(1 - eps) + log_soft, log(eps / |avail|)); eps = 0 or 1 give -inf terms, not NaN."""
    n_avail = avail.sum(dim=-1, keepdim=True).to(log_soft.dtype)
    safe = log_soft.masked_fill(~avail, 0.0)  # keep -inf out of logaddexp's backward
    floor = torch.log(epsilon / n_avail).expand_as(safe)
    return torch.logaddexp(safe + torch.log1p(-epsilon), floor)


def sample_actions(probs: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
    """probs [..., A] -> actions [...] int64; a zero-probability action is never drawn."""
    flat = probs.reshape(-1, probs.shape[-1])
    actions = torch.multinomial(flat, 1, generator=generator).squeeze(-1)
    if not bool((flat.gather(1, actions.unsqueeze(1)) > 0).all()):  # defensive: torch guarantees this
        raise RuntimeError("sampled a zero-probability action")
    return actions.reshape(probs.shape[:-1])


def greedy_actions(scores: torch.Tensor, avail: torch.Tensor) -> torch.Tensor:
    """scores (probs or logits) [..., A], avail [..., A] -> argmax over available actions [...]."""
    avail = _check_avail(avail)
    return scores.masked_fill(~avail, float("-inf")).argmax(dim=-1)


def entropy(pi: torch.Tensor, log_pi: torch.Tensor) -> torch.Tensor:
    """H(pi) [...] = -sum_u pi log pi over available actions (0 log 0 := 0, NaN-free grads)."""
    return -(pi * log_pi.masked_fill(pi == 0, 0.0)).sum(dim=-1)


def epsilon_greedy_policy(q: torch.Tensor, avail: torch.Tensor, epsilon: Epsilon) -> torch.Tensor:
    """q [..., A], avail [..., A] -> pi [..., A]: 1 - eps on the best available action (the first of ties),
    eps spread evenly over the available ones (pymarl's epsilon-greedy: a uniform pick may be the best too)."""
    avail = _check_avail(avail)
    best = torch.zeros_like(q).scatter_(-1, greedy_actions(q, avail).unsqueeze(-1), 1.0)
    if _is_zero(epsilon):
        return best
    if isinstance(epsilon, torch.Tensor):
        epsilon = epsilon.to(best.dtype)
    n_avail = avail.sum(dim=-1, keepdim=True).to(best.dtype)
    return (1 - epsilon) * best + epsilon * avail.to(best.dtype) / n_avail


def behaviour_policy(outputs: torch.Tensor, avail: torch.Tensor, epsilon: Epsilon, selector: str) -> torch.Tensor:
    """The acting distribution of the network's outputs: ``softmax`` logits or ``epsilon_greedy`` Q values."""
    if selector == "epsilon_greedy":
        return epsilon_greedy_policy(outputs, avail, epsilon)
    return masked_policy(outputs, avail, epsilon)
