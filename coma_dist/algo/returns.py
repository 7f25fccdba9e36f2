"""Critic targets: TD(lambda) (forward view, computed backwards) and n-step returns.

Masks are explicit. ``filled`` marks real steps; an episode of length L has rows
0..L-1 filled and ``target_q`` row L (the +1 row, or the first padding row) holds
Qhat(s_L, u_L) of the bootstrap action. At the end of an episode the continuation is
cut (G = r) on a true terminal, and also on a time-out when ``timeout_bootstrap`` is
False (pymarl/SMAC behaviour); a time-out with ``timeout_bootstrap`` continues with Qhat_L.
"""

from __future__ import annotations

import torch


def _continues(terminated, truncated, timeout_bootstrap: bool, dtype: torch.dtype) -> torch.Tensor:
    """1 - d_t [B, T] in the values' dtype: d_t is a terminal, or a time-out that is not bootstrapped."""
    cut = terminated.bool() | (truncated.bool() & (not timeout_bootstrap))
    return (~cut).to(dtype)


def td_lambda_targets(
    rewards: torch.Tensor,  # [B, T]
    target_q: torch.Tensor,  # [B, T+1, N] Qhat of the taken (and bootstrap) actions
    terminated: torch.Tensor,  # [B, T] bool
    truncated: torch.Tensor,  # [B, T] bool
    filled: torch.Tensor,  # [B, T] bool
    gamma: float,
    td_lambda: float,
    timeout_bootstrap: bool,
) -> torch.Tensor:  # [B, T, N], zero on padding rows
    """G_t = r_t + gamma (1 - d_t) [(1 - lambda) Qhat_{t+1} + lambda G_{t+1}], G_L := Qhat_L.

    Written as the linear recurrence G_t = a_t + c_t G_{t+1}: with m_t = filled, nv_t = filled_{t+1}
    (after the last valid step G_{t+1} := Qhat_{t+1}, so the mix collapses to Qhat_{t+1}),

        a_t = m_t (r_t + gamma (1 - d_t) (1 - lambda nv_t) Qhat_{t+1}),   c_t = m_t gamma (1 - d_t) lambda nv_t,

    so everything but one fused multiply-add per step is computed for all steps at once
    (the same values as the step-by-step blend up to float rounding).
    """
    t_len = rewards.shape[1]
    cont = _continues(terminated, truncated, timeout_bootstrap, target_q.dtype)
    mask = filled.to(target_q.dtype)
    next_valid = torch.cat([mask[:, 1:], torch.zeros_like(mask[:, :1])], dim=1)  # [B, T]
    discount = mask * gamma * cont  # m_t gamma (1 - d_t) [B, T]
    q_weight = (discount * (1 - td_lambda * next_valid)).unsqueeze(-1)  # [B, T, 1]
    own = (mask * rewards.to(target_q.dtype)).unsqueeze(-1) + q_weight * target_q[:, 1:]  # a_t [B, T, N]
    carry = (discount * td_lambda * next_valid).unsqueeze(-1)  # c_t [B, T, 1]
    # time-major, so that each step reads and writes contiguous rows
    own, carry = own.transpose(0, 1).contiguous(), carry.transpose(0, 1).contiguous()
    out = torch.empty_like(own)
    g_next = torch.zeros_like(own[0])
    for t in reversed(range(t_len)):
        g_next = torch.addcmul(own[t], carry[t], g_next, out=out[t])
    return out.transpose(0, 1)


def nstep_targets(
    rewards: torch.Tensor,  # [B, T]
    target_q: torch.Tensor,  # [B, T+1, N]
    terminated: torch.Tensor,  # [B, T] bool
    truncated: torch.Tensor,  # [B, T] bool
    filled: torch.Tensor,  # [B, T] bool
    gamma: float,
    n_step: int,
    timeout_bootstrap: bool,
) -> torch.Tensor:  # [B, T, N]
    """y_t = sum_{k<n} gamma^k r_{t+k} + gamma^n Qhat_{t+n}, cut at the episode end (n = 1: TD(0)).

    Equal to the lambda-return of the n-step return: a backward pass that keeps the
    running return but restarts the bootstrap every n steps would be subtle, so this
    is a plain loop over k (n is small).
    """
    b, t_len = rewards.shape
    cont = _continues(terminated, truncated, timeout_bootstrap, target_q.dtype)
    mask = filled.to(target_q.dtype)
    pad = torch.zeros(b, n_step, device=rewards.device, dtype=target_q.dtype)
    r_p, m_p, c_p = (torch.cat([x, pad], 1) for x in (rewards, mask, cont))
    q_p = torch.cat([target_q, target_q[:, -1:].expand(b, n_step, target_q.shape[-1])], 1)
    y = torch.zeros_like(target_q[:, :t_len])
    alive = mask.clone()  # 1 while the episode that started the return is still running
    for k in range(n_step):
        idx = slice(k, k + t_len)
        y = y + alive.unsqueeze(-1) * (gamma**k) * r_p[:, idx].unsqueeze(-1)
        ends_here = alive * (1 - m_p[:, k + 1 : k + 1 + t_len]) if k < n_step - 1 else alive
        boot = ends_here * c_p[:, idx]
        y = y + boot.unsqueeze(-1) * gamma ** (k + 1) * q_p[:, k + 1 : k + 1 + t_len]
        alive = alive * c_p[:, idx] * m_p[:, k + 1 : k + 1 + t_len]
    return y * mask.unsqueeze(-1)
