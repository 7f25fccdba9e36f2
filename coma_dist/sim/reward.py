"""Episode outcome (smac-reference §6) and the per-step team reward.

The rules (SMAC's outcome order, truncation apart from termination, the ``smac`` and ``coma``
rewards and their scaling) are in docs/simulator.md, "Outcome and reward". Both rewards come from
health + shield at the start and end of the step; dead units count 0, so a death yields its
previous health + shield.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from coma_dist.sim.consts import Consts, Scratch
    from coma_dist.sim.options import SimOptions
    from coma_dist.sim.state import SimState


def outcome(k: Consts, st: SimState) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """([B] won, [B] lost, [B] draw: both sides dead and not already counted as lost)."""
    alive = st.unit_alive.astype(np.float32)
    allies = alive @ k.ally_w > 0
    enemies = alive @ k.enemy_w > 0
    if k.any_healer:
        lost = alive @ k.ally_fighter_w == 0
        enemy_fighters = alive @ k.enemy_fighter_w > 0
        won = ~lost & (~enemies | ~enemy_fighters)
    else:
        lost = ~allies & enemies
        won = allies & ~enemies
    return won, lost, ~allies & ~enemies & ~lost


def team_reward(
    k: Consts, opts: SimOptions, st: SimState, sc: Scratch, won: np.ndarray, lost: np.ndarray
) -> np.ndarray:
    """[B] float32 reward of this step (zero for battles that were already done)."""
    sparse = opts.reward_sparse
    r = won.astype(np.float32) - lost.astype(np.float32) if sparse else _shaped(k, opts, st, sc, won, lost)
    if opts.reward_scale:  # SMAC scales the sparse reward too
        scale = k.max_reward_coma if opts.reward_kind == "coma" else k.max_reward
        r = r / np.float32(scale / opts.reward_scale_rate)
    return (r * sc.active).astype(np.float32)


def _shaped(k: Consts, opts: SimOptions, st: SimState, sc: Scratch, won: np.ndarray, lost: np.ndarray) -> np.ndarray:
    """[B] unscaled shaped reward of this step (SMAC's or the COMA paper's), end bonus included."""
    now = st.unit_health + st.unit_shield
    loss = (st.prev_hp_shield - now) * sc.alive0
    died = (sc.alive0 & ~st.unit_alive).astype(np.float32)
    dealt = loss @ k.enemy_w
    taken = loss @ k.ally_w
    kills = died @ k.enemy_w
    if opts.reward_kind == "coma":
        r = dealt - opts.reward_negative_scale * taken + opts.reward_death_value * kills
        return r + won * (now @ k.ally_w + opts.reward_win)
    r = dealt + opts.reward_death_value * kills
    if opts.reward_only_positive:
        r = np.abs(r)
    else:
        deaths = died @ k.ally_w
        r = r - opts.reward_negative_scale * (taken + opts.reward_death_value * deaths)
    return r + won * opts.reward_win + lost * opts.reward_defeat
