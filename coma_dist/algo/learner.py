"""The actor-critic learner shared by COMA and its ablations (pymarl's ``COMALearner``, as a plain class).

One ``train(batch, t_env, episode)`` call:

1. **Targets.** The target critic scores every row of the batch, including the
   bootstrap row (the +1 row holds the final observation and a bootstrap action), and
   ``td_lambda_targets`` turns Qhat of the taken actions into G^lambda [B, T, N].
2. **Critic.** ``critic_train_mode='batched'``: ``cfg.learner.critic_updates`` gradient
   steps on the whole batch. The actor's advantage uses the critic output of the
   *first* of those forward passes, i.e. from before this batch's critic update (as
   epymarl): it costs no extra forward pass and is the critic the targets were
   computed against. ``'sequential'``: pymarl's sweep, t from the last row to 0, one
   optimiser step per timestep, recording each row's output just before its own step
   (so it reflects the updates at t' > t). Recurrent critics (iac_*) support only
   'batched'.
3. **Actor.** The actor is unrolled over the batch with the same epsilon-floored masked
   policy the behaviour used, with the epsilon each row was acted with (``batch.epsilon``,
   recorded by the collector, never the schedule at training time: in the distributed
   learner the schedule has moved on by the time a batch is trained); the advantage the
   critic's ``advantage`` attribute names is formed and detached; masked mean loss, step.
   The V-only critics (iac_v, central_v) follow ``learner.value_advantage``: 'td_error' (default,
   the paper's ablations) A = r + gamma V(s') - V(s), cut at a terminal and at an unbootstrapped
   time-out as the targets are, with both V from the online critic *before* this batch's update
   (the function the other advantages read, in its pre-update state; one extra no-grad forward
   over all T+1 rows, so a time-out's s_L is there); 'lambda_return' A = G^lambda - V.

Cost (measured on 3m-shaped batches, bench/learner_speed.py): the batch is cut after its
longest episode (``trim_padding``); the feed-forward critics, the target critic included, run
only on the rows their outputs are read from; everything after the actor's unroll (policy,
advantages, losses, statistics) works on the filled rows packed as [M, N, ...], so padding
costs nothing there; the statistics come back in one ``tolist``.

Non-finite handling: a batch whose TD targets are not finite (e.g. a NaN reward) is
skipped whole; any optimiser step whose loss or gradient norm is not finite is
skipped (no step, no parameter change). Each skip is counted; after
``cfg.learner.max_nonfinite_updates`` consecutive skips ``NonFiniteError`` is raised.
"""

from __future__ import annotations

import copy
import math
from dataclasses import fields, replace

import torch
import torch.nn.functional as F
from torch import nn

from coma_dist.algo.action_selection import entropy, masked_policy_and_log
from coma_dist.algo.baseline import coma_advantages, counterfactual_baseline
from coma_dist.algo.episode import EpisodeBatch
from coma_dist.algo.errors import count_nonfinite
from coma_dist.algo.losses import coma_actor_loss, critic_td_loss, expected_actor_loss
from coma_dist.algo.maven_learner import MavenLearner
from coma_dist.algo.normalise import RunningMeanStd
from coma_dist.algo.off_policy import importance_ratios, truncated_importance_weights
from coma_dist.algo.optim import make_optimizer, soft_update
from coma_dist.algo.q_learner import QLearner
from coma_dist.algo.qtran_learner import QTRAN_ALGOS, QTranLearner
from coma_dist.algo.returns import nstep_targets, td_lambda_targets
from coma_dist.config import ALGOS, BASE_ALGO, VALUE_ALGOS, Config
from coma_dist.envs.protocol import EnvInfo
from coma_dist.nn.critics import CriticOutput, make_critic
from coma_dist.nn.inputs import build_actor_inputs, make_actor, shift_in_time
from coma_dist.registry import Registry

NAN = float("nan")


def value_taken(out: CriticOutput, actions: torch.Tensor) -> torch.Tensor:
    """The critic's value of the taken actions [B, T, N]: Q(u) when it has a Q head, else V."""
    if out.q is not None:
        return out.q.gather(-1, actions.unsqueeze(-1)).squeeze(-1)
    return out.v


def pack(out: CriticOutput, rows: torch.Tensor) -> CriticOutput:
    """The outputs [B, T, N, ...] on the rows where ``rows`` [B, T] is true: [M, N, ...]."""
    return CriticOutput(*(x[rows] if x is not None else None for x in (out.q, out.v)))


def spread(x: torch.Tensor, rows: torch.Tensor) -> torch.Tensor:
    """Packed values [M, ...] back to [B, T, ...] on the rows where ``rows`` [B, T] is true, zeros elsewhere."""
    full = x.new_zeros(rows.shape + x.shape[1:])
    full[rows] = x
    return full


def trim_padding(batch: EpisodeBatch) -> EpisodeBatch:
    """``batch`` cut after its longest episode (rows ``:L+1`` / ``:L``), or itself when nothing is cut.

    Rows after every episode's end are padding: no target, loss, gradient or statistic reads
    them (the recurrences run forward in time and every mean is over filled rows), so a batch
    padded beyond its longest episode only costs time.
    """
    used = batch.filled.any(0).nonzero()
    if used.numel() == 0:
        return batch
    length = int(used[-1]) + 1
    if length == batch.max_t:
        return batch
    cut = {f.name: getattr(batch, f.name) for f in fields(batch)}
    cut = {k: v for k, v in cut.items() if torch.is_tensor(v) and v.dim() > 1}  # the time-indexed fields
    return replace(batch, **{k: v[:, : length + (v.shape[1] > batch.max_t)] for k, v in cut.items()})


def advantages_for(kind: str, out: CriticOutput, pi, actions, returns) -> tuple[torch.Tensor, torch.Tensor]:
    """(advantage, baseline) [B, T, N], both detached, for an advantage kind.

    ``kind`` is the critic's ``advantage``, with ``'value'`` resolved to ``learner.value_advantage``;
    ``returns`` is what V is subtracted from: G^lambda for 'lambda_return', r + gamma V(s') for 'td_error'.
    """
    if kind == "counterfactual":
        return coma_advantages(out.q, pi, actions), counterfactual_baseline(out.q, pi).detach()
    if kind == "q_minus_v":
        return (value_taken(out, actions) - out.v).detach(), out.v.detach()
    if kind in ("lambda_return", "td_error"):
        return (returns - out.v).detach(), out.v.detach()
    raise ValueError(f"unknown advantage kind {kind!r}")


class ActorCriticLearner:
    def __init__(self, cfg: Config, env_info: EnvInfo, device: torch.device | str = "cpu") -> None:
        self.cfg, self.lcfg, self.env_info = cfg, cfg.learner, env_info
        self.device = torch.device(device)
        self.n_agents, self.n_actions = env_info["n_agents"], env_info["n_actions"]
        self.actor = make_actor(env_info, cfg.actor)
        self.actor.to(self.device)
        self.critic = make_critic(BASE_ALGO.get(cfg.algo, cfg.algo), env_info, cfg).to(self.device)
        self.target_critic = copy.deepcopy(self.critic)
        self.target_critic.requires_grad_(False)
        if self.lcfg.critic_train_mode not in ("batched", "sequential"):
            mode = self.lcfg.critic_train_mode
            raise ValueError(f"critic_train_mode must be 'batched' or 'sequential', got {mode!r}")
        if self.lcfg.critic_train_mode == "sequential" and self.critic.recurrent:
            raise ValueError(f"critic {cfg.algo!r} is recurrent; use learner.critic_train_mode='batched'")
        kind = self.critic.advantage
        self.advantage_kind = self.lcfg.value_advantage if kind == "value" else kind
        self.actor_opt = make_optimizer(self.actor.parameters(), self.lcfg.actor_lr, self.lcfg)
        self.critic_opt = make_optimizer(self.critic.parameters(), self.lcfg.critic_lr, self.lcfg)
        self.reward_norm = RunningMeanStd()
        self.counters = {
            "critic_steps": 0,
            "actor_steps": 0,
            "last_target_update": 0,
            "target_updates": 0,
            "nonfinite_skips": 0,
            "consecutive_nonfinite": 0,
            "train_calls": 0,
        }

    # ---------------------------------------------------------------- bookkeeping
    def _anneal_learning_rates(self, t_env: int) -> None:
        """lr = base * max(lr_final_fraction, 1 - t_env / t_max) when lr_anneal is on (calmer late updates)."""
        if not self.lcfg.lr_anneal:
            return
        frac = max(self.lcfg.lr_final_fraction, 1.0 - t_env / self.cfg.t_max)
        for opt, base in ((self.actor_opt, self.lcfg.actor_lr), (self.critic_opt, self.lcfg.critic_lr)):
            for group in opt.param_groups:
                group["lr"] = base * frac

    def _nonfinite(self) -> None:
        count_nonfinite(self.counters, self.lcfg.max_nonfinite_updates)

    def _step(self, opt: torch.optim.Optimizer, loss: torch.Tensor, params: list[nn.Parameter]) -> float:
        """Backward, clip, step; returns the pre-clip grad norm, or NaN when skipped as non-finite.

        Clipping is ``clip_grad_norm_`` split in two so that the gradients are only rescaled when
        the scale min(1, clip / (norm + 1e-6)) is below 1 (a multiplication by 1 changes nothing).
        """
        if not torch.isfinite(loss):
            self._nonfinite()
            return NAN
        opt.zero_grad(set_to_none=True)
        loss.backward()
        total = nn.utils.get_total_norm([p.grad for p in params if p.grad is not None])
        norm = float(total)
        if not math.isfinite(norm):
            opt.zero_grad(set_to_none=True)
            self._nonfinite()
            return NAN
        if self.lcfg.grad_norm_clip / (norm + 1e-6) < 1.0:
            nn.utils.clip_grads_with_norm_(params, self.lcfg.grad_norm_clip, total)
        opt.step()
        self.counters["consecutive_nonfinite"] = 0
        return norm

    def _after_critic_step(self) -> None:
        c = self.counters
        c["critic_steps"] += 1
        if self.lcfg.target_tau > 0:
            soft_update(self.target_critic, self.critic, self.lcfg.target_tau)
            c["target_updates"] += 1
        elif c["critic_steps"] - c["last_target_update"] >= self.lcfg.target_update_interval:
            self.target_critic.load_state_dict(self.critic.state_dict())
            c["last_target_update"] = c["critic_steps"]
            c["target_updates"] += 1

    # ---------------------------------------------------------------- critic
    def _critic_loss(self, out: CriticOutput, actions, targets, mask) -> tuple[torch.Tensor, torch.Tensor]:
        taken = value_taken(out, actions)
        loss = critic_td_loss(taken, targets, mask)
        if out.q is not None and out.v is not None:  # central_qv: the V head regresses on the same targets
            loss = loss + critic_td_loss(out.v, targets, mask)
        return loss, taken

    def _critic_on_rows(self, critic: nn.Module, inputs: tuple[torch.Tensor, ...], rows: torch.Tensor) -> CriticOutput:
        """``critic``'s output [B, T+1, N, ...] where only the rows ``rows`` [B, T+1] are read afterwards.

        A feed-forward critic sees each row on its own, so it runs on those rows only (zeros
        elsewhere); a recurrent one needs the whole sequence.
        """
        if critic.recurrent:
            return critic(inputs)
        n = inputs[0].shape[2]
        out = critic(tuple(x[rows].view(-1, x.shape[-1]) for x in inputs))  # 2-D rows: no copies in the Linears
        return CriticOutput(
            *(spread(x.view(-1, n, *x.shape[1:]), rows) if x is not None else None for x in (out.q, out.v))
        )

    def _train_critic(self, inputs, actions, targets, mask, filled) -> tuple[CriticOutput, dict[str, float]]:
        """inputs: tuple of [B, T+1, N, in]; actions, targets, mask [B, T, N]; filled [B, T] bool.

        Returns the recorded critic output on the filled rows, packed [M, N, ...] (see ``train``).
        """
        t_len = actions.shape[1]
        params = list(self.critic.parameters())
        losses, norms = [], []
        if self.lcfg.critic_train_mode == "batched":
            rows = tuple(x[:, :t_len] for x in inputs)
            # a feed-forward critic sees each row on its own: train it on the filled rows only, packed as
            # 2-D [M * N, in] (a Linear on 3-D input copies in its backward)
            recurrent = self.critic.recurrent
            if not recurrent:
                valid = mask.bool()
                rows, actions, targets, mask = (
                    tuple(x[valid] for x in rows),
                    actions[valid],
                    targets[valid],
                    mask[valid],
                )
            recorded = None
            for _ in range(self.lcfg.critic_updates):
                out = self.critic(rows)
                loss, _ = self._critic_loss(out, actions, targets, mask)
                recorded = out.detach() if recorded is None else recorded
                norm = self._step(self.critic_opt, loss, params)
                losses.append(float(loss.detach()))
                norms.append(norm)
                if math.isfinite(norm):
                    self._after_critic_step()
            if recurrent:
                recorded = pack(recorded, filled)
            else:  # [M * N, ...] -> [M, N, ...]: the same row order as packing [B, T, N] by ``filled``
                n = self.n_agents
                recorded = CriticOutput(
                    *(x.view(-1, n, *x.shape[1:]) if x is not None else None for x in (recorded.q, recorded.v))
                )
            return recorded, {"critic_loss": _mean(losses), "critic_grad_norm": _mean(norms)}
        q_rows, v_rows = [None] * t_len, [None] * t_len
        for t in reversed(range(t_len)):
            out = self.critic(tuple(x[:, t : t + 1] for x in inputs))
            q_rows[t] = out.q.detach() if out.q is not None else None
            v_rows[t] = out.v.detach() if out.v is not None else None
            m = mask[:, t : t + 1]
            if m.sum() == 0:
                continue
            loss, _ = self._critic_loss(out, actions[:, t : t + 1], targets[:, t : t + 1], m)
            norm = self._step(self.critic_opt, loss, params)
            losses.append(float(loss.detach()))
            norms.append(norm)
            if math.isfinite(norm):
                self._after_critic_step()
        cat = lambda xs: torch.cat(xs, dim=1) if xs[0] is not None else None  # noqa: E731
        return pack(CriticOutput(q=cat(q_rows), v=cat(v_rows)), filled), {
            "critic_loss": _mean(losses),
            "critic_grad_norm": _mean(norms),
        }

    # ---------------------------------------------------------------- actor
    def _train_actor(self, batch: EpisodeBatch, u_onehot, out: CriticOutput, returns) -> dict[str, float]:
        """One actor step; ``out`` and ``returns`` are what the advantage is formed from (see ``train``).

        The actor unrolls over the whole [B, T, N] batch; from its logits on, everything is on
        the filled rows only, packed [M, N, ...] as ``out`` and ``returns`` are, so every mask
        is all true (the losses' means are over the same entries as with a [B, T, N] mask).
        """
        t_len = batch.max_t
        filled = batch.filled.bool()
        eps = batch.epsilon[:, :t_len][filled][:, None, None].to(self.device)  # the behaviour's floor [M, 1, 1]
        actions = batch.actions[:, :t_len][filled]
        last_u = shift_in_time(u_onehot)[:, :t_len]
        inputs = build_actor_inputs(batch.obs[:, :t_len], last_u, self.n_agents, self.cfg.actor)
        logits = self.actor.unroll(inputs)[filled]  # [M, N, A]
        avail = batch.avail_actions[:, :t_len][filled].bool()
        mask = torch.ones(actions.shape, dtype=logits.dtype, device=logits.device)
        pi, log_pi = masked_policy_and_log(logits, avail, eps)
        log_pi_taken = log_pi.gather(-1, actions.unsqueeze(-1)).squeeze(-1)
        adv, baseline = advantages_for(self.advantage_kind, out, pi.detach(), actions, returns)
        behaviour = batch.behaviour_probs[:, :t_len][filled].float()
        rho = importance_ratios(log_pi_taken.detach().exp(), behaviour)
        if self.lcfg.off_policy_correction == "truncated_is":
            adv = adv * truncated_importance_weights(log_pi_taken.exp(), behaviour, self.lcfg.is_rho_bar)
        ent = entropy(pi, log_pi)
        if self.lcfg.actor_gradient == "expected":  # every own action, weighted by pi: Q row minus the baseline
            action_adv = torch.where(avail, out.q - baseline.unsqueeze(-1), torch.zeros_like(out.q))
            loss = expected_actor_loss(pi, action_adv, mask, ent, self.lcfg.entropy_coef)
        else:
            loss = coma_actor_loss(log_pi_taken, adv, mask, ent, self.lcfg.entropy_coef)
        norm = self._step(self.actor_opt, loss, list(self.actor.parameters()))
        if math.isfinite(norm):
            self.counters["actor_steps"] += 1
        with torch.no_grad():  # one host transfer for all of them
            values = torch.stack(
                [
                    loss.detach(),
                    baseline.mean(),
                    adv.mean(),
                    adv.std() if adv.numel() > 1 else adv.new_zeros(()),
                    pi.detach().max(-1).values.mean(),
                    ent.detach().mean(),
                    rho.mean(),
                    (rho > self.lcfg.is_rho_bar).to(rho.dtype).mean(),
                    ((rho - 1).abs() > 0.2).to(rho.dtype).mean(),
                ]
            ).tolist()
        names = (
            "actor_loss",
            "baseline_mean",
            "advantage_mean",
            "advantage_std",
            "pi_max",
            "entropy",
            "is_ratio_mean",
            "is_ratio_truncated",
            "is_ratio_far",
        )
        return {**dict(zip(names, values, strict=True)), "actor_grad_norm": norm}

    # ---------------------------------------------------------------- public
    @torch.enable_grad()  # a caller's no_grad() must not silently turn training off
    def train(self, batch: EpisodeBatch, t_env: int, episode: int) -> dict[str, float]:
        """One critic phase and one actor step on ``batch``; returns stats (never logs).

        A skipped (non-finite) batch returns NaN for the loss/diagnostic stats; the counters
        (``critic_steps``, ``target_updates``, ``nonfinite_skips``) are cumulative over the learner's life.
        ``batch.behaviour_probs`` gives the importance ratios pi/mu: always reported (``is_ratio_*``), and
        applied, truncated at ``is_rho_bar``, when ``learner.off_policy_correction='truncated_is'``.
        """
        b = trim_padding(batch.to(self.device))
        self.counters["train_calls"] += 1
        self._anneal_learning_rates(t_env)
        t_len = b.max_t
        filled = b.filled.bool()
        mask = b.filled.float().unsqueeze(-1).expand(-1, -1, self.n_agents)  # [B, T, N]
        rewards = b.reward.float()
        if self.lcfg.standardise_rewards and bool(torch.isfinite(rewards).all()):
            self.reward_norm.update(rewards[filled])
            rewards = self.reward_norm.normalise(rewards) * b.filled.float()
        u_onehot = F.one_hot(b.actions.long(), self.n_actions).float()  # [B, T+1, N, A]
        inputs = self.critic.build_inputs(b.state, b.obs, u_onehot)
        none = torch.zeros_like(filled[:, :1])
        next_rows = torch.cat([none, filled], 1)  # [B, T+1]: rows 1..L, the Qhat_{t+1} the targets read
        with torch.no_grad():
            target_out = self._critic_on_rows(self.target_critic, inputs, next_rows)
            target_taken = value_taken(target_out, b.actions.long())  # [B, T+1, N]
            targets = td_lambda_targets(
                rewards,
                target_taken,
                b.terminated,
                b.truncated,
                b.filled,
                self.lcfg.gamma,
                self.lcfg.td_lambda,
                self.lcfg.timeout_bootstrap,
            )
        stats = dict.fromkeys(STAT_NAMES, NAN)
        if not bool(torch.isfinite(targets).all()):
            self._nonfinite()
            return self._with_counters(stats)
        actions = b.actions[:, :t_len].long()
        if self.advantage_kind == "td_error":  # the critic before this batch's update, on rows 0..L incl. s_L
            with torch.no_grad():
                v_pre = self._critic_on_rows(self.critic, inputs, torch.cat([filled, none], 1) | next_rows).v
            one_step = nstep_targets(
                rewards, v_pre, b.terminated, b.truncated, b.filled, self.lcfg.gamma, 1, self.lcfg.timeout_bootstrap
            )
        out, critic_stats = self._train_critic(inputs, actions, targets, mask, filled)  # out: filled rows [M, N, ...]
        stats.update(critic_stats)
        packed_targets = targets[filled]
        taken = value_taken(out, actions[filled])
        stats["td_error_abs"], stats["q_taken_mean"] = torch.stack(
            [(taken - packed_targets).abs().mean(), taken.mean()]
        ).tolist()
        if self.advantage_kind == "td_error":
            stats.update(self._train_actor(b, u_onehot, CriticOutput(v=v_pre[:, :t_len][filled]), one_step[filled]))
        else:
            stats.update(self._train_actor(b, u_onehot, out, packed_targets))
        return self._with_counters(stats)

    def _with_counters(self, stats: dict[str, float]) -> dict[str, float]:
        for k in ("target_updates", "critic_steps", "nonfinite_skips"):
            stats[k] = float(self.counters[k])
        return stats

    def state_dict(self) -> dict:
        return {
            "actor": self.actor.state_dict(),
            "critic": self.critic.state_dict(),
            "target_critic": self.target_critic.state_dict(),
            "actor_opt": self.actor_opt.state_dict(),
            "critic_opt": self.critic_opt.state_dict(),
            "counters": dict(self.counters),
            "reward_norm": self.reward_norm.state_dict(),
        }

    def load_state_dict(self, sd: dict) -> None:
        self.actor.load_state_dict(sd["actor"])
        self.critic.load_state_dict(sd["critic"])
        self.target_critic.load_state_dict(sd["target_critic"])
        self.actor_opt.load_state_dict(sd["actor_opt"])
        self.critic_opt.load_state_dict(sd["critic_opt"])
        self.counters = dict(sd["counters"])
        self.reward_norm.load_state_dict(sd["reward_norm"])


STAT_NAMES = (
    "critic_loss",
    "actor_loss",
    "td_error_abs",
    "q_taken_mean",
    "baseline_mean",
    "advantage_mean",
    "advantage_std",
    "pi_max",
    "entropy",
    "critic_grad_norm",
    "actor_grad_norm",
    "is_ratio_mean",
    "is_ratio_truncated",
    "is_ratio_far",
)


def _mean(xs: list[float]) -> float:
    finite = [x for x in xs if math.isfinite(x)]
    return sum(finite) / len(finite) if finite else NAN


LEARNERS: Registry = Registry("algorithm")
for _name in ALGOS:
    _value = QTranLearner if _name in QTRAN_ALGOS else MavenLearner if _name == "maven" else QLearner
    LEARNERS.add(_name, _value if _name in VALUE_ALGOS else ActorCriticLearner)


def make_learner(cfg: Config, env_info: EnvInfo, device: torch.device | str = "cpu") -> ActorCriticLearner | QLearner:
    """The learner for ``cfg.algo``; an unknown name raises an error listing the valid ones."""
    return LEARNERS.get(cfg.algo)(cfg, env_info, device)
