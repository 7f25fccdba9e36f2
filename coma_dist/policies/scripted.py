"""Scripted ally policies for baselines, benchmarks and replays, vectorised over battles.

A policy is built by ``make_policy(name, sim, seed)`` and called as ``policy(sim)``; it
reads ``sim.state``, ``sim.tables`` and ``sim.get_avail_actions()`` and returns
[B, n_agents] int64 actions that are always available. Each policy owns its numpy
Generator and its sticky-target memory [B, n_agents], which it clears for battles whose
``state.step_count`` is 0 (a fresh episode).

* ``random``          uniform over the available actions.
* ``attack_nearest``  SMAC's ``heuristic_ai`` (+ ``heuristic_rest``): attack the closest
                      living enemy and keep it until it dies (marauders skip medivacs); a
                      medivac heals the closest damaged non-medivac ally; out of range, step
                      along the larger axis toward the target.
* ``focus_fire``      the COMA paper's heuristic: every agent attacks the same enemy, the
                      living one with the lowest health + shield among those in range of any
                      agent (kept while it stays in range); agents out of range step toward
                      it, and with nothing in range everyone steps toward the enemy centroid.
* ``alternate``       focus fire plus SMAC's "alternating fire" micro (2s_vs_1sc): an agent an
                      enemy is shooting at steps straight away from it once its health + shield
                      falls to a fifth of its maximum while a team-mate has more, so the enemy
                      switches to the team-mate; no longer targeted, it comes back and fires.
* ``rnn:PATH[?opts]`` an RNN agent trained elsewhere (pymarl / MARL-Algorithms state dict), see
                      ``rnn_agent.py``; not in ``POLICIES``, ``make_policy`` reads the prefix.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from coma_dist.registry import Registry, UnknownNameError
from coma_dist.sim.consts import DT
from coma_dist.sim.features import MOVE_DIRS, N_NO_ATTACK

NORTH, SOUTH, EAST, WEST = 2, 3, 4, 5  # MOVE_DIRS are their unit steps

Policy = Callable[[object], np.ndarray]
POLICIES: Registry[Callable[[object, int], Policy]] = Registry("policy")


FILE_POLICY_HELP = "or rnn:PATH[?greedy=1&last_action=1&agent_id=1] to replay an agent file"


def make_policy(name: str, sim, seed: int = 0) -> Policy:
    """The registered policy ``name`` (or ``pkg.mod:attr``, or ``rnn:PATH[?options]``) for ``sim``.

    ``rnn:PATH`` replays an agent trained elsewhere (``coma_dist/policies/rnn_agent.py``); unknown
    names list the valid ones.
    """
    if name.startswith("rnn:"):
        from coma_dist.policies.rnn_agent import rnn_policy

        return rnn_policy(name[len("rnn:") :], sim, seed)
    try:
        return POLICIES.resolve(name)(sim, seed)
    except UnknownNameError as exc:
        raise UnknownNameError(f"{exc}; {FILE_POLICY_HELP}") from None


def _pick(avail: np.ndarray, action: np.ndarray) -> np.ndarray:
    """[B, n] whether each action index is available."""
    return np.take_along_axis(avail, action[..., None], 2)[..., 0]


def ensure_available(avail: np.ndarray, actions: np.ndarray) -> np.ndarray:
    """Replace any unavailable action by the first available one (a safety net, normally a no-op)."""
    ok = _pick(avail, actions)
    return actions if ok.all() else np.where(ok, actions, avail.argmax(2)).astype(np.int64)


def sq_dist(pos: np.ndarray, rows: np.ndarray | slice, cols: np.ndarray | slice) -> np.ndarray:
    """[B, R, C] squared distances between units ``rows`` and ``cols`` (x and y apart: long inner loops)."""
    x, y = pos[..., 0], pos[..., 1]
    dx = x[:, None, cols] - x[:, rows, None]
    dy = y[:, None, cols] - y[:, rows, None]
    return dx * dx + dy * dy


def move_toward(pos: np.ndarray, target: np.ndarray, avail: np.ndarray) -> np.ndarray:
    """[B, n] one step along the larger axis of target - pos; the other axis if blocked; else stop."""
    d = target - pos
    horizontal = np.abs(d[..., 0]) > np.abs(d[..., 1])
    ew = np.where(d[..., 0] > 0, EAST, WEST)
    ns = np.where(d[..., 1] > 0, NORTH, SOUTH)
    first, second = np.where(horizontal, ew, ns), np.where(horizontal, ns, ew)
    act = np.where(_pick(avail, first), first, np.where(_pick(avail, second), second, 1))
    return np.where(avail[..., 0], 0, act).astype(np.int64)  # dead agents: no-op


class _Base:
    """Shared set-up: table-derived masks, the Generator and the sticky memory."""

    def __init__(self, sim, seed: int) -> None:
        t = sim.tables
        self.n, self.m = t.n_agents, t.n_enemies
        self.rng = np.random.default_rng(seed)
        self.healer = np.asarray(t.healer[: self.n], dtype=bool)
        self.any_healer = bool(self.healer.any())
        names = np.asarray(t.unit_names)
        skip = (names[: self.n, None] == "marauder") & (names[None, self.n :] == "medivac")
        self.eligible = (t.damage[: self.n, self.n :] > 0) & ~skip & ~self.healer[:, None]  # [n, m]
        self.n_heal = min(self.n, self.m)  # heal action 6 + k targets ally k < m (SMAC indexing)
        self.heal_target_ok = ~np.asarray(t.healer[: self.n_heal], dtype=bool)
        self.health_max = np.asarray(t.health_max, dtype=np.float32)
        b = sim.state.step_count.shape[0]
        self.memory = np.full((b, self.n), -1, dtype=np.int64)  # per-agent sticky target
        self.focus = np.full(b, -1, dtype=np.int64)  # per-battle shared target (focus_fire)

    def _refresh(self, sim) -> None:
        fresh = sim.state.step_count == 0
        if fresh.any():
            self.memory[fresh] = -1
            self.focus[fresh] = -1

    def __call__(self, sim) -> np.ndarray:
        """Scripted choice for the fighters (``_choose``), then the healers, then a final availability check."""
        self._refresh(sim)
        avail = sim.get_avail_actions()
        pos = sim.state.unit_pos
        actions = self._choose(sim, avail, pos, sim.state.unit_alive[:, self.n :])
        if self.any_healer:
            actions = self._heal(sim, avail, actions)
        return ensure_available(avail, actions)

    def _choose(self, sim, avail: np.ndarray, pos: np.ndarray, alive_e: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def _heal(self, sim, avail: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """Healer agents: keep a living damaged target, else the closest damaged non-healer ally."""
        st, k = sim.state, self.n_heal
        pos = st.unit_pos
        hp = st.unit_health[:, :k]
        damaged = st.unit_alive[:, :k] & (hp < self.health_max[:k]) & (hp > 0) & self.heal_target_ok
        rows = np.flatnonzero(self.healer)
        mem = self.memory[:, rows]
        keep = (mem >= 0) & np.take_along_axis(damaged, np.maximum(mem, 0), 1)
        dist = np.where(damaged[:, None, :], sq_dist(pos, rows, slice(0, k)), np.inf)  # [B, healers, k]
        best = np.where(np.isfinite(dist.min(2)), dist.argmin(2), -1)
        self.memory[:, rows] = np.where(keep, mem, best)
        heal_act = self._attack_or_move(pos, pos[:, :k], np.where(self.healer, self.memory, -1), avail)
        return np.where(self.healer, heal_act, actions)

    def _attack_or_move(self, pos: np.ndarray, tpos: np.ndarray, target: np.ndarray, avail: np.ndarray) -> np.ndarray:
        """Action 6 + target if available, else a step toward the target; stop with no target."""
        safe = np.maximum(target, 0)
        act = N_NO_ATTACK + safe
        there = np.take_along_axis(tpos, safe[..., None].repeat(2, -1), 1)  # [B, n, 2]
        step = move_toward(pos[:, : self.n], there, avail)
        out = np.where(_pick(avail, act), act, step)
        out = np.where(target >= 0, out, 1)
        return np.where(avail[..., 0], 0, out).astype(np.int64)


@POLICIES.register("random")
class RandomPolicy(_Base):
    """Uniform over the available actions (a random key per action, argmax over the mask)."""

    def __call__(self, sim) -> np.ndarray:
        avail = sim.get_avail_actions()
        keys = self.rng.random(avail.shape, dtype=np.float32)
        return np.where(avail, keys + 1.0, 0.0).argmax(2).astype(np.int64)


@POLICIES.register("attack_nearest")
class AttackNearestPolicy(_Base):
    """SMAC's heuristic_ai with heuristic_rest: closest living enemy, sticky until it dies."""

    def _choose(self, sim, avail: np.ndarray, pos: np.ndarray, alive_e: np.ndarray) -> np.ndarray:
        n, mem = self.n, self.memory
        keep = (mem >= 0) & np.take_along_axis(alive_e, np.maximum(mem, 0), 1)
        dist = sq_dist(pos, slice(0, n), slice(n, None))  # [B, n, m]
        dist = np.where(alive_e[:, None, :] & self.eligible, dist, np.inf)
        best = np.where(np.isfinite(dist.min(2)), dist.argmin(2), -1)
        self.memory = np.where(self.healer, mem, np.where(keep, mem, best))  # healers: see _heal
        return self._attack_or_move(pos, pos[:, n:], self.memory, avail)


@POLICIES.register("focus_fire")
class FocusFirePolicy(_Base):
    """COMA's focus fire: one shared target per battle, the weakest enemy in anyone's range."""

    def _choose(self, sim, avail: np.ndarray, pos: np.ndarray, alive_e: np.ndarray) -> np.ndarray:
        st, n = sim.state, self.n
        attackers = avail[:, ~self.healer, N_NO_ATTACK:] & self.eligible[~self.healer]
        in_range = attackers.any(1) & alive_e  # [B, m]
        focus = self.focus
        keep = (focus >= 0) & np.take_along_axis(in_range, np.maximum(focus, 0)[:, None], 1)[:, 0]
        hp = st.unit_health[:, n:] + st.unit_shield[:, n:]
        score = np.where(in_range, hp, np.inf)
        best = np.where(in_range.any(1), score.argmin(1), -1)
        focus = np.where(keep, focus, best)
        self.focus = focus
        target = np.broadcast_to(focus[:, None], (focus.shape[0], n))
        actions = self._attack_or_move(pos, pos[:, n:], target, avail)
        # nothing in range: everyone steps toward the living enemies' centroid
        count = np.maximum(alive_e.sum(1, keepdims=True), 1)
        centroid = (pos[:, n:] * alive_e[..., None]).sum(1) / count  # [B, 2]
        approach = move_toward(pos[:, :n], np.broadcast_to(centroid[:, None], (focus.shape[0], n, 2)), avail)
        return np.where((focus < 0)[:, None], approach, actions)


@POLICIES.register("alternate")
class AlternatePolicy(FocusFirePolicy):
    """Focus fire, but the hunted, worn-down agent walks out of reach so the enemy turns to a fresher one.

    Agents approach so that they stop just inside the shoot range (the move whose end
    point is the farthest one still inside it), which keeps the walk out of the enemy's
    reach and back short; an agent swaps out only when a team-mate has at least a fifth of
    the maximum more health + shield, so two worn-down agents do not trade places.
    """

    LOW = 0.2  # retreat at or below this fraction of max health + shield ...
    MARGIN = 0.2  # ... while a team-mate has at least this fraction of it more
    INSIDE = 0.05  # stop this far inside the shoot range ...
    BAND = 1.0  # ... and at most this much deeper, if a move or two can do it

    def __init__(self, sim, seed: int) -> None:
        super().__init__(sim, seed)
        t = sim.tables
        full = np.asarray(t.health_max[: self.n]) + np.asarray(t.shield_max[: self.n])
        self.low, self.margin = self.LOW * full, self.MARGIN * full
        self.step_len = np.minimum(np.asarray(t.speed[: self.n], np.float32) * DT, 2.0)
        self.shoot = float(t.shoot_range) - self.INSIDE
        self.deep = self.shoot - self.BAND
        rad = np.asarray(t.radius)
        self.reach_ea = np.asarray(t.attack_range)[self.n :, None] + rad[self.n :, None] + rad[None, : self.n]  # [m, n]

    def _choose(self, sim, avail: np.ndarray, pos: np.ndarray, alive_e: np.ndarray) -> np.ndarray:
        actions = super()._choose(sim, avail, pos, alive_e)
        st, n = sim.state, self.n
        alive_n = np.maximum(alive_e.sum(1, keepdims=True), 1)
        actions = self._approach(pos, avail, actions, (pos[:, n:] * alive_e[..., None]).sum(1) / alive_n)
        hp = np.where(st.unit_alive[:, :n], st.unit_health[:, :n] + st.unit_shield[:, :n], 0.0)
        hunted = (st.unit_target[:, n:, None] == np.arange(n)) & alive_e[..., None]  # [B, m, n] enemy e shoots me
        others = np.where(np.eye(n, dtype=bool), -1.0, hp[:, None, :]).max(2)  # [B, n] best team-mate
        retreat = hunted.any(1) & (hp <= self.low) & (others >= hp + self.margin) & ~self.healer
        if not retreat.any():
            return actions
        e = hunted.argmax(1)  # [B, n] the first enemy shooting at me
        hunter = np.take_along_axis(pos[:, n:], e[..., None].repeat(2, -1), 1)  # [B, n, 2]
        # fire first when my weapon is ready and the enemy's next shot comes after I could still walk out
        gap = self.reach_ea[e, np.arange(n)] - np.linalg.norm(pos[:, :n] - hunter, axis=-1)
        walk_s = np.ceil(np.maximum(gap, 0.0) / self.step_len) * DT
        their_cd = np.take_along_axis(st.unit_cooldown[:, n:], e, 1)
        shoot_first = (st.unit_cooldown[:, :n] <= DT) & (their_cd > walk_s + DT) & (actions >= N_NO_ATTACK)
        retreat &= ~shoot_first
        away = move_toward(pos[:, :n], 2 * pos[:, :n] - hunter, avail)
        return np.where(retreat, away, actions)

    def _approach(self, pos: np.ndarray, avail: np.ndarray, actions: np.ndarray, centroid: np.ndarray) -> np.ndarray:
        """Replace moves toward the focus target by a plan that stops in the outer band of the shoot range.

        One move ending in [DEEP, shoot) wins; else the first of two moves ending there (the
        first one still outside); else the move ending farthest inside; else the default step.
        """
        n, focus = self.n, self.focus
        walking = (actions >= NORTH) & (actions <= WEST)
        if not walking.any():
            return actions
        there = np.take_along_axis(pos[:, n:], np.maximum(focus, 0)[:, None, None].repeat(2, -1), 1)  # [B, 1, 2]
        there = np.where((focus >= 0)[:, None, None], there, centroid[:, None])  # nothing in range: the centroid
        step = MOVE_DIRS[None, None] * self.step_len[None, :, None, None]  # [1, n, 4, 2]
        ends1 = pos[:, :n, None] + step  # [B, n, 4, 2]
        ends2 = ends1[:, :, :, None] + step[:, :, None]  # [B, n, 4, 4, 2]
        d1 = np.linalg.norm(ends1 - there[:, :, None], axis=-1)  # [B, n, 4]
        d2 = np.linalg.norm(ends2 - there[:, :, None, None], axis=-1)  # [B, n, 4, 4]
        ok = avail[:, :, NORTH : WEST + 1]
        inside1 = ok & (d1 < self.shoot)
        band1 = inside1 & (d1 >= self.deep)
        band2 = ok & (d1 >= self.shoot) & ((d2 >= self.deep) & (d2 < self.shoot)).any(3)
        pick = np.where(band1.any(2, keepdims=True), band1, np.where(band2.any(2, keepdims=True), band2, inside1))
        best = np.where(pick, np.where(inside1, d1, 0.0), -1.0).argmax(2) + NORTH
        return np.where(walking & pick.any(2), best, actions).astype(np.int64)
