"""Send credit: how many episodes each worker may ship, so every worker keeps stepping and none outruns the learner.

The rule (``docs/training.md``, "Flow control"):

* **Window.** Each live worker adds ``window`` episodes to the budget:
  ``cluster.worker_window_episodes``, by default two messages' worth, so a worker keeps
  stepping while one message is on the wire.
* **Budget.** Queued plus granted-but-unsent episodes stay within
  ``budget = clamp(take + workers * window, intake_episodes, take * lag_updates)``, where
  ``take`` is what the next update waits for (``batch_target`` below: ``learner.batch_episodes``,
  or more with ``learner.max_batch_episodes`` as the workers' battles grow) and
  ``lag_updates = max(1, max_policy_lag // 2)``. The lower clamp keeps the old floor; the
  upper clamp is the policy-lag bound: an episode queued behind a full budget is trained
  within ``lag_updates`` updates, half the staleness that drops it, so stale drops stay rare
  even when the learner is the bottleneck.
* **Share.** A worker holds at most an equal part of the budget, in whole messages and never
  less than one, so credit is spread over all workers rather than parked with the first few
  (the old fixed 24-episode intake in chunks of 4 let only six workers hold credit at all),
  and a lone worker may still fill the budget (a two-message cap throttled one worker into
  lockstep with the learner).
* **Grants.** Free budget goes out one message (``chunk``) at a time to the worker holding
  the least credit, first joined first, up to its share.
* **Batch.** The learner trains on exactly ``batch_target`` episodes (below): more workers, more
  battles, a larger batch, up to ``learner.max_batch_episodes``. Not "whatever is waiting": on
  3m over 1M steps that took 36 episodes an update with 4 workers on 2 cores (the learner busy, the
  queue filling meanwhile), a third of inline's updates, and the curve mean fell from 0.91 to 0.67.
* **Revocation.** A worker that has held credit for ``timeout_s`` without sending anything
  (a hung process, a blackholed link that still heartbeats, a very slow env) loses it: the
  credit returns to the budget and the worker is put on *probation*, one message of credit
  at a time, until it sends again. What it might still have in flight from the revoked
  grant is accepted once (``grace``), so a revocation loses no episode it raced.

Everything here is plain Python on ``WorkerEntry`` records and a clock: no sockets, so
the rule is unit-tested with many simulated workers (``tests/learner/test_credit.py``).
"""

from __future__ import annotations

from dataclasses import dataclass

from coma_dist.learner.roster import WorkerEntry


@dataclass(frozen=True)
class CreditRule:
    chunk: int  # episodes per message (cluster.episodes_per_message)
    window: int  # episodes each live worker adds to the budget
    floor: int  # cluster.intake_episodes
    lag_updates: int  # updates an episode may wait behind a full budget
    timeout_s: float  # credit held this long without a send is revoked

    @classmethod
    def from_config(cls, cfg) -> CreditRule:
        c, lr = cfg.cluster, cfg.learner
        chunk = c.episodes_per_message
        return cls(
            chunk=chunk,
            window=c.worker_window_episodes or 2 * chunk,
            floor=max(c.intake_episodes, lr.batch_episodes + chunk),
            lag_updates=max(1, c.max_policy_lag // 2),
            timeout_s=c.credit_timeout_s,
        )

    def budget(self, workers: int, take: int) -> int:
        """Queued + outstanding episodes allowed with ``workers`` live workers and updates of ``take`` episodes."""
        ceiling = max(self.floor, take * self.lag_updates)
        return min(max(self.floor, take + workers * self.window), ceiling)

    def share(self, workers: int, take: int) -> int:
        """Most credit one worker holds: an equal part of the budget, whole messages, at least one."""
        equal = self.budget(workers, take) // max(1, workers)
        return max(self.chunk, equal - equal % self.chunk)


def batch_target(batch_episodes: int, max_batch_episodes: int, n_envs: int, battles: int) -> int:
    """Episodes the next update waits for.

    Fixed (``max_batch_episodes`` 0): ``batch_episodes``. Growing: the inline trainer's ratio of
    batch to battles in flight (``batch_episodes / env.n_envs``, 16 / 32) applied to the battles
    all workers step, within [batch_episodes, max_batch_episodes]. An episode spans about
    ``battles / batch`` updates, so keeping that ratio keeps the in-episode policy lag of the
    inline trainer however many workers join; a fixed batch with 16 workers of a slow env made
    an episode span 8 versions and drop as stale.
    """
    if max_batch_episodes <= batch_episodes:
        return batch_episodes
    want = round(battles * batch_episodes / max(n_envs, 1))
    return max(batch_episodes, min(max_batch_episodes, want))


def revoke_stalled(rule: CreditRule, workers: list[WorkerEntry], now: float) -> list[WorkerEntry]:
    """Take back credit from workers that sat on it for ``timeout_s``; returns them (to tell them)."""
    revoked = []
    for w in workers:
        if w.credit > 0 and now - max(w.last_sent, w.last_grant) > rule.timeout_s:
            w.grace, w.credit, w.probation = w.grace + w.credit, 0, True
            revoked.append(w)
    return revoked


def plan_grants(rule: CreditRule, workers: list[WorkerEntry], queued: int, take: int, now: float) -> dict[bytes, int]:
    """Credit to hand out now (identity -> episodes), applied to the entries; the caller sends it."""
    if not workers:
        return {}
    share = rule.share(len(workers), take)
    free = rule.budget(len(workers), take) - queued - sum(w.credit for w in workers)
    grants: dict[bytes, int] = {}
    while free >= rule.chunk:
        open_ = [w for w in workers if w.credit + rule.chunk <= (rule.chunk if w.probation else share)]
        if not open_:
            break
        entry = min(open_, key=lambda w: (w.credit, w.joined))
        entry.credit += rule.chunk
        entry.last_grant = now
        grants[entry.identity] = grants.get(entry.identity, 0) + rule.chunk
        free -= rule.chunk
    return grants


def spend(entry: WorkerEntry | None, episodes: int, now: float) -> bool:
    """Charge an incoming message to its sender's credit; False (drop it) when it has none for it."""
    if entry is None or episodes <= 0:
        return False
    if entry.credit >= episodes:
        entry.credit -= episodes
    elif entry.grace >= episodes:  # sent before it heard of a revocation
        entry.grace -= episodes
    else:
        return False
    entry.last_sent, entry.probation = now, False
    return True
