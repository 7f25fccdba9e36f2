"""QTRAN (Son et al. 2019): QMIX's value-based learner with QTRAN's joint networks and losses in place of a mixer.

The agents, replay, double Q, target copies, optimiser, non-finite handling and checkpoint are
``QLearner``'s (``algo/q_learner.py``); the "mixer" is ``nn/qtran.py``'s ``QTranJoint``
(Q_jt(s, u) over the agents' GRU states and actions, and V_jt(s)), built here rather than
through the mixer registry. With Q_a the agent network's outputs, u the taken joint action,
u_bar = (argmax over available u^a of Q_a)_a the online agents' greedy joint action and a hat
marking a value held fixed (no gradient), one gradient step minimises

    L = L_td + value.qtran_opt_loss * L_opt + value.qtran_nopt_min_loss * L_nopt

each a mean over filled rows:

* L_td = (Q_jt(s_t, u_t) - y_t)^2, y_t = r_t + gamma (1 - d_t) Q_jt^-(s_{t+1}, u'_{t+1}) from
  ``td_lambda_targets`` (terminals and time-outs exactly as ``QLearner``), Q_jt^- the target joint
  network on the target agents' GRU states, u' the online greedy joint action with
  ``value.double_q`` (pymarl), else the target agents' greedy joint action.
* L_opt = (sum_a Q_a(u_bar^a) - hat Q_jt(s, u_bar) + V_jt(s))^2: at the greedy joint action the
  transformed sum must equal the joint value (the condition that makes u_bar greedy for Q_jt).
* ``qtran_base``: L_nopt = min(sum_a Q_a(u^a) - hat Q_jt(s, u) + V_jt(s), 0)^2 at the taken action
  (elsewhere the transformed sum may only overestimate Q_jt).
* ``qtran_alt`` (the paper's L_nopt-min; pymarl has no qtran_alt): with
  D^a(u') = sum_{b != a} Q_b(u^b) + Q_a(u') - hat Q_jt(s, (u', u^{-a})) + V_jt(s), the counterfactual
  values from ``QTranJoint.counterfactual`` in one pass,
  L_nopt = (1/N) sum_a (min over agent a's available u' of D^a(u'))^2.

Q_jt's inputs carry the agents' GRU states with their gradient (as pymarl's), so L_td trains the
agent network too; V_jt learns from L_opt and L_nopt only.
"""

from __future__ import annotations

import torch
from torch import nn

from coma_dist.algo.episode import EpisodeBatch
from coma_dist.algo.q_learner import QLearner, agent_inputs, available_or_all
from coma_dist.config import Config
from coma_dist.envs.protocol import EnvInfo
from coma_dist.nn.inputs import actions_onehot
from coma_dist.nn.qtran import QTranJoint

QTRAN_ALGOS = ("qtran_base", "qtran_alt")


def greedy_actions(q: torch.Tensor, avail: torch.Tensor) -> torch.Tensor:
    """Each agent's argmax over its available actions [..., N] (the first on ties); any on padding rows."""
    return q.detach().masked_fill(~available_or_all(avail), float("-inf")).argmax(-1)


class QTranLearner(QLearner):
    STATS = ("loss", "td_loss", "opt_loss", "nopt_loss", "q_taken_mean", "target_mean", "v_mean", "grad_norm")

    def __init__(self, cfg: Config, env_info: EnvInfo, device: torch.device | str = "cpu") -> None:
        if cfg.algo not in QTRAN_ALGOS:
            raise ValueError(f"QTranLearner trains {', '.join(QTRAN_ALGOS)}, not {cfg.algo}")
        self.alt = cfg.algo == "qtran_alt"
        super().__init__(cfg, env_info, device)

    def make_mixer(self, env_info: EnvInfo) -> nn.Module:
        """QTRAN's joint networks in the mixer's place: Q_jt(s, h, u) and V_jt(s) (``config.validate`` checked
        their sizes and weights)."""
        n_agents, state_dim, hidden = env_info["n_agents"], env_info["state_shape"], self.cfg.actor.hidden_dim
        return QTranJoint(n_agents, self.n_actions, state_dim, hidden, self.v.qtran_embed)

    def losses(self, b: EpisodeBatch) -> dict[str, torch.Tensor]:
        """The three losses and their total (with grad), Q_jt of the taken actions, y and V_jt ([B, T]), the mask."""
        n_act = self.n_actions
        inputs = agent_inputs(b, self.cfg.actor, n_act)  # built once for both networks
        q, hidden = self.actor.unroll_with_hidden(inputs)  # [B, T+1, N, A], [B, T+1, N, H]
        greedy = greedy_actions(q, b.avail_actions)  # [B, T+1, N]: u_bar, online
        with torch.no_grad():
            q_target, hidden_target = self.target_actor.unroll_with_hidden(inputs)
            nxt = greedy if self.v.double_q else greedy_actions(q_target, b.avail_actions)
            target_jt = self.target_mixer(b.state, hidden_target, actions_onehot(nxt, n_act))  # [B, T+1, 1]
            y = self.td_targets(b, target_jt)
        state, h, q_now = b.state[:, :-1], hidden[:, :-1], q[:, :-1]
        taken_onehot = actions_onehot(b.actions[:, :-1], n_act)
        q_jt = self.mixer(state, h, taken_onehot).squeeze(-1)  # [B, T]
        v_jt = self.mixer.value(state).squeeze(-1)  # [B, T]
        q_taken = q_now.gather(-1, b.actions[:, :-1].unsqueeze(-1)).squeeze(-1)  # [B, T, N]
        u_bar = greedy[:, :-1]
        q_max = q_now.gather(-1, u_bar.unsqueeze(-1)).squeeze(-1)  # [B, T, N]: max over available actions
        with torch.no_grad():
            q_jt_bar = self.mixer(state, h, actions_onehot(u_bar, n_act)).squeeze(-1)
        mask = b.filled.to(q_jt.dtype)
        n = mask.sum().clamp_min(1.0)
        td_loss = (((q_jt - y) * mask) ** 2).sum() / n
        opt_loss = (((q_max.sum(-1) - q_jt_bar + v_jt) * mask) ** 2).sum() / n
        if self.alt:
            with torch.no_grad():
                swapped_jt = self.mixer.counterfactual(state, h, taken_onehot)  # [B, T, N, A]
            others = q_taken.sum(-1, keepdim=True) - q_taken  # sum over the other agents' taken Q [B, T, N]
            d = others.unsqueeze(-1) + q_now - swapped_jt + v_jt[..., None, None]  # [B, T, N, A]
            d_min = d.masked_fill(~available_or_all(b.avail_actions[:, :-1]), float("inf")).amin(-1)
            nopt_loss = ((d_min * mask.unsqueeze(-1)) ** 2).mean(-1).sum() / n
        else:
            nopt = (q_taken.sum(-1) - q_jt.detach() + v_jt).clamp(max=0.0)
            nopt_loss = ((nopt * mask) ** 2).sum() / n
        loss = td_loss + self.v.qtran_opt_loss * opt_loss + self.v.qtran_nopt_min_loss * nopt_loss
        return {
            "loss": loss,
            "td_loss": td_loss,
            "opt_loss": opt_loss,
            "nopt_loss": nopt_loss,
            "q_jt": q_jt,
            "y": y,
            "v": v_jt,
            "mask": mask,
        }

    def targets(self, b: EpisodeBatch) -> tuple[torch.Tensor, torch.Tensor]:
        """(Q_jt of the taken actions [B, T] with grad, TD targets y [B, T] without), as ``QLearner.targets``."""
        out = self.losses(b)
        return out["q_jt"], out["y"]

    def loss(self, b: EpisodeBatch) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        out = self.losses(b)
        mask = out["mask"]
        n = mask.sum().clamp_min(1.0)
        figures = {k: out[k] for k in ("loss", "td_loss", "opt_loss", "nopt_loss")}
        figures.update(
            q_taken_mean=(out["q_jt"] * mask).sum() / n,
            target_mean=(out["y"] * mask).sum() / n,
            v_mean=(out["v"] * mask).sum() / n,
        )
        return out["loss"], figures
