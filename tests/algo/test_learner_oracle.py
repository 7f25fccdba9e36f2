"""Oracle tests: one ``ActorCriticLearner.train()`` per algorithm against an independent float64 re-derivation.

The reference below shares no code with the learner: inputs are built per (episode, t, agent) by
hand, the networks run as functional formulas on copies of the learner's parameters (the GRU
from its gate equations), TD(lambda) comes from its forward-view definition (a weighted sum of
n-step returns), the policy from the epsilon-floor formula with the behaviour's per-row
epsilon, and the optimiser step from RMSprop's update rule. Gradients come from
``torch.autograd`` on those hand-written losses, are clipped as ``clip_grad_norm_`` clips, and the
learner's parameters after ``train()`` must match to 1e-9 relative (both run in float64).

The batch: two episodes, two agents, three actions; one truncated after 4 steps (row 4 its final
observation and bootstrap action), one terminated after 2 (rows 3-4 padding with no action
available); some actions unavailable; the epsilon changes mid-episode and differs from the
schedule's value, and the target critic differs from the online one.
"""

from __future__ import annotations

import copy
import math
from dataclasses import replace

import pytest
import torch
import torch.nn.functional as F

from coma_dist.algo.episode import EpisodeBatch
from coma_dist.algo.learner import make_learner
from coma_dist.config import Config
from coma_dist.train.acting import act

B, T, N, A, O, S = 2, 4, 2, 3, 2, 3
LENGTHS = (4, 2)
ENV_INFO = dict(n_agents=N, n_actions=A, obs_shape=O, state_shape=S, episode_limit=T, n_envs=B)
GAMMA, LAMBDA, ENTROPY = 0.9, 0.7, 0.05
ALPHA, OPT_EPS = 0.9, 0.5  # a large RMSprop eps keeps the first step proportional to the gradient
F64 = torch.float64


@pytest.fixture(autouse=True)
def float64_default():
    """The learner runs in float64 here so that agreement can be asserted at 1e-9."""
    old = torch.get_default_dtype()
    torch.set_default_dtype(F64)
    yield
    torch.set_default_dtype(old)


def tiny_batch() -> EpisodeBatch:
    g = torch.Generator().manual_seed(3)
    filled = torch.zeros(B, T, dtype=torch.bool)
    filled[0, :4], filled[1, :2] = True, True
    terminated, truncated = torch.zeros_like(filled), torch.zeros_like(filled)
    truncated[0, 3], terminated[1, 1] = True, True
    live = torch.zeros(B, T + 1, dtype=torch.bool)
    live[0, :5], live[1, :3] = True, True  # filled rows + the final (bootstrap) row
    avail = torch.ones(B, T + 1, N, A, dtype=torch.bool)
    avail[0, 1, 0, 2] = avail[0, 2, 1, 0] = avail[1, 0, 1, 1] = avail[0, 4, 0, 1] = False
    avail &= live[:, :, None, None]  # padding rows: nothing available
    actions = torch.tensor([[[0, 1], [1, 2], [2, 1], [0, 0], [2, 2]], [[1, 0], [2, 2], [0, 1], [0, 0], [0, 0]]])
    assert avail.gather(-1, actions[..., None]).squeeze(-1)[live].all()
    obs = torch.randn(B, T + 1, N, O, generator=g, dtype=F64) * live[:, :, None, None]
    state = torch.randn(B, T + 1, S, generator=g, dtype=F64) * live[:, :, None]
    reward = torch.tensor([[0.5, -0.25, 1.0, 0.75], [1.5, 2.0, 0.0, 0.0]])  # exact in float32
    epsilon = torch.tensor([[0.3, 0.3, 0.2, 0.2, 0.2], [0.15, 0.15, 0.15, 0.0, 0.0]], dtype=F64)
    return EpisodeBatch(
        obs=obs,
        state=state,
        avail_actions=avail,
        actions=actions,
        behaviour_probs=torch.full((B, T + 1, N), 0.5),
        reward=reward,
        terminated=terminated,
        truncated=truncated,
        filled=filled,
        epsilon=epsilon,
    )


def config(algo: str, **learner) -> Config:
    cfg = Config(algo=algo)
    plain = dict(
        gamma=GAMMA,
        td_lambda=LAMBDA,
        entropy_coef=ENTROPY,
        optimizer="rmsprop",
        optim_alpha=ALPHA,
        optim_eps=OPT_EPS,
        actor_lr=0.2,
        critic_lr=0.1,
        critic_updates=2,
        target_update_interval=10**6,
        grad_norm_clip=1.0,
        standardise_rewards=False,
    )
    return replace(
        cfg,
        actor=replace(cfg.actor, hidden_dim=4),
        critic=replace(cfg.critic, hidden_dim=5),
        learner=replace(cfg.learner, **{**plain, **learner}),
    )


# ---------------------------------------------------------------- the reference's networks (functional)


def linear(p: dict, name: str, x: torch.Tensor) -> torch.Tensor:
    return x @ p[f"{name}.weight"].T + p[f"{name}.bias"]


def mlp(p: dict, prefix: str, x: torch.Tensor) -> torch.Tensor:
    h = torch.relu(linear(p, f"{prefix}0", x))
    return linear(p, f"{prefix}4", torch.relu(linear(p, f"{prefix}2", h)))


def gru_cell(p: dict, x: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
    """PyTorch's GRUCell from its equations (gates stacked reset | update | new)."""
    gi = x @ p["rnn.weight_ih"].T + p["rnn.bias_ih"]
    gh = h @ p["rnn.weight_hh"].T + p["rnn.bias_hh"]
    (ir, iz, i_n), (hr, hz, hn) = gi.chunk(3, -1), gh.chunk(3, -1)
    r, z = torch.sigmoid(ir + hr), torch.sigmoid(iz + hz)
    n = torch.tanh(i_n + r * hn)
    return (1 - z) * n + z * h


def recurrent(p: dict, x: torch.Tensor) -> torch.Tensor:
    """x [B, T1, N, in] -> fc2 outputs [B, T1, N, out]: fc1 -> ReLU -> GRU from zero -> fc2, per row in order."""
    h = torch.zeros(x.shape[0], x.shape[2], p["rnn.weight_hh"].shape[1], dtype=F64)
    outs = []
    for t in range(x.shape[1]):
        h = gru_cell(p, torch.relu(linear(p, "fc1", x[:, t])), h)
        outs.append(linear(p, "fc2", h))
    return torch.stack(outs, 1)


def onehot(u: torch.Tensor) -> torch.Tensor:
    return F.one_hot(u.long(), A).to(F64)


def actor_inputs(batch: EpisodeBatch) -> torch.Tensor:
    """o^a_t || u^a_{t-1} (zeros at t = 0) || id(a), per (b, t, a): [B, T+1, N, O+A+N]."""
    rows = [
        [
            [
                torch.cat(
                    [batch.obs[b, t, a], onehot(batch.actions[b, t - 1, a]) if t else torch.zeros(A), torch.eye(N)[a]]
                )
                for a in range(N)
            ]
            for t in range(T + 1)
        ]
        for b in range(B)
    ]
    return torch.stack([torch.stack([torch.stack(r) for r in ep]) for ep in rows])


def critic_inputs(batch: EpisodeBatch, with_actions: bool) -> torch.Tensor:
    """s_t || o^a_t || u^{-a}_t (own block zero) || u_{t-1} (all agents) || id(a): [B, T+1, N, in]."""

    def one(b: int, t: int, a: int) -> torch.Tensor:
        blocks = [batch.state[b, t], batch.obs[b, t, a]]
        if with_actions:
            blocks += [torch.zeros(A) if j == a else onehot(batch.actions[b, t, j]) for j in range(N)]
        blocks += [onehot(batch.actions[b, t - 1, j]) if t else torch.zeros(A) for j in range(N)]
        return torch.cat(blocks + [torch.eye(N)[a]])

    return torch.stack(
        [torch.stack([torch.stack([one(b, t, a) for a in range(N)]) for t in range(T + 1)]) for b in range(B)]
    )


def critic_forward(algo: str, p: dict, batch: EpisodeBatch) -> tuple[torch.Tensor | None, torch.Tensor | None]:
    """(Q [B, T+1, N, A] | None, V [B, T+1, N] | None) of every row."""
    if algo == "coma":
        return mlp(p, "net.", critic_inputs(batch, True)), None
    if algo == "central_v":
        return None, mlp(p, "net.", critic_inputs(batch, False)).squeeze(-1)
    if algo == "central_qv":
        return mlp(p, "q_net.", critic_inputs(batch, True)), mlp(p, "v_net.", critic_inputs(batch, False)).squeeze(-1)
    out = recurrent(p, actor_inputs(batch))
    return (out, None) if algo == "iac_q" else (None, out.squeeze(-1))


# ---------------------------------------------------------------- the reference's maths


def lambda_returns(rewards, q_hat, bootstrap: bool) -> torch.Tensor:
    """G^lambda_t = (1 - lambda) sum_{n < N_t} lambda^{n-1} G^(n)_t + lambda^{N_t - 1} G^(N_t)_t, N_t = L - t."""
    g = torch.zeros(B, T, N, dtype=F64)
    for b, length in enumerate(LENGTHS):
        boot = bootstrap and b == 0  # episode 0 timed out, episode 1 terminated
        for t in range(length):

            def nstep(n: int, b=b, t=t, length=length, boot=boot) -> torch.Tensor:
                ret = sum(GAMMA**k * float(rewards[b, t + k]) for k in range(n))
                end = t + n == length
                return ret + (0.0 if end and not boot else GAMMA**n * q_hat[b, t + n])

            steps = length - t
            mix = sum((1 - LAMBDA) * LAMBDA ** (n - 1) * nstep(n) for n in range(1, steps))
            g[b, t] = mix + LAMBDA ** (steps - 1) * nstep(steps)
    return g


def td_errors_target(rewards, v: torch.Tensor, bootstrap: bool) -> torch.Tensor:
    """r_t + gamma V(s_{t+1}), the bootstrap cut at a terminal and at an unbootstrapped time-out."""
    y = torch.zeros(B, T, N, dtype=F64)
    for b, length in enumerate(LENGTHS):
        for t in range(length):
            cut = t == length - 1 and not (bootstrap and b == 0)
            y[b, t] = float(rewards[b, t]) + (0.0 if cut else GAMMA * v[b, t + 1])
    return y


def filled_mean(x: torch.Tensor, rows=None) -> torch.Tensor:
    """Mean of x [B, T, N] over the filled (episode, t) rows (optionally only the rows t in ``rows``)."""
    keep = [(b, t) for b, length in enumerate(LENGTHS) for t in range(length) if rows is None or t in rows]
    return torch.stack([x[b, t] for b, t in keep]).mean()


class Optimiser:
    """Clip the gradient's global norm as clip_grad_norm_, then RMSprop's update rule."""

    def __init__(self, params: dict, lr: float, clip: float) -> None:
        self.params, self.lr, self.clip = params, lr, clip
        self.square_avg = {k: torch.zeros_like(v) for k, v in params.items()}
        self.norms: list[float] = []

    def step(self, loss: torch.Tensor) -> None:
        names = list(self.params)
        grads = torch.autograd.grad(loss, [self.params[k] for k in names], allow_unused=True)
        grads = [torch.zeros_like(self.params[k]) if g is None else g for k, g in zip(names, grads, strict=True)]
        norm = math.sqrt(sum(float((g**2).sum()) for g in grads))
        self.norms.append(norm)
        scale = min(1.0, self.clip / (norm + 1e-6))
        for k, g in zip(names, grads, strict=True):
            g = g * scale
            self.square_avg[k] = ALPHA * self.square_avg[k] + (1 - ALPHA) * g**2
            new = self.params[k].detach() - self.lr * g / (self.square_avg[k].sqrt() + OPT_EPS)
            self.params[k] = new.requires_grad_(True)


def leaf_params(module) -> dict:
    return {k: v.detach().clone().requires_grad_(True) for k, v in module.named_parameters()}


def reference(
    algo: str, learner, batch: EpisodeBatch, mode: str, value_advantage: str, bootstrap: bool, expected: bool = False
) -> dict:
    cfg = learner.lcfg
    critic_p, target_p, actor_p = (leaf_params(m) for m in (learner.critic, learner.target_critic, learner.actor))
    rewards, actions = batch.reward.to(F64), batch.actions
    taken = actions[..., None]

    def value_of_taken(q, v):
        return q.gather(-1, taken[:, : q.shape[1]]).squeeze(-1) if q is not None else v

    with torch.no_grad():
        q_t, v_t = critic_forward(algo, target_p, batch)
        g = lambda_returns(rewards, value_of_taken(q_t, v_t), bootstrap)
        _, v_pre = critic_forward(algo, critic_p, batch)

    critic_opt = Optimiser(critic_p, cfg.critic_lr, cfg.grad_norm_clip)

    def critic_loss(q, v, rows=None):
        loss = filled_mean((value_of_taken(q, v) - g) ** 2, rows)
        if q is not None and v is not None:  # central_qv: the V head regresses on the same targets
            loss = loss + filled_mean((v - g) ** 2, rows)
        return loss

    if mode == "batched":
        for k in range(cfg.critic_updates):
            q, v = critic_forward(algo, critic_opt.params, batch)
            if k == 0:
                q_rec, v_rec = (x.detach()[:, :T] if x is not None else None for x in (q, v))
            critic_opt.step(critic_loss(q[:, :T] if q is not None else None, v[:, :T] if v is not None else None))
    else:  # one step per timestep, last to first, each row recorded just before its own step
        q_rows, v_rows = {}, {}
        for t in reversed(range(T)):
            q, v = critic_forward(algo, critic_opt.params, batch)
            q_rows[t] = q.detach()[:, t] if q is not None else None
            v_rows[t] = v.detach()[:, t] if v is not None else None
            if any(t < length for length in LENGTHS):
                critic_opt.step(
                    critic_loss(q[:, :T] if q is not None else None, v[:, :T] if v is not None else None, rows={t})
                )
        q_rec = torch.stack([q_rows[t] for t in range(T)], 1) if q is not None else None
        v_rec = torch.stack([v_rows[t] for t in range(T)], 1) if v is not None else None

    logits = recurrent(actor_p, actor_inputs(batch))[:, :T]
    avail = batch.avail_actions[:, :T]
    soft = torch.softmax(logits.masked_fill(~avail, -math.inf), -1).nan_to_num(0.0)  # padding rows: all masked
    eps = batch.epsilon[:, :T, None, None]
    pi = (1 - eps) * soft + eps * avail / avail.sum(-1, keepdim=True).clamp_min(1)
    log_pi = torch.log(pi.clamp_min(1e-300))
    h = -(pi * log_pi * avail).sum(-1)
    a_taken = actions[:, :T, :, None]
    if algo in ("coma", "iac_q"):
        adv = q_rec.gather(-1, a_taken).squeeze(-1) - (pi.detach() * q_rec).sum(-1)
    elif algo == "central_qv":
        adv = q_rec.gather(-1, a_taken).squeeze(-1) - v_rec
    elif value_advantage == "lambda_return":
        adv = g - v_rec
    else:
        adv = td_errors_target(rewards, v_pre, bootstrap) - v_pre[:, :T]
    if expected:  # sum over the agent's own actions of pi(u) (Q(u) - baseline), gradient through pi only
        baseline = v_rec if algo == "central_qv" else (pi.detach() * q_rec).sum(-1)
        surrogate = (pi * ((q_rec - baseline[..., None]) * avail)).sum(-1)
    else:
        surrogate = adv * log_pi.gather(-1, a_taken).squeeze(-1)
    actor_loss = -filled_mean(surrogate + ENTROPY * h)
    actor_opt = Optimiser(actor_p, cfg.actor_lr, cfg.grad_norm_clip)
    actor_opt.step(actor_loss)
    return {
        "critic": critic_opt.params,
        "actor": actor_opt.params,
        "target": target_p,
        "actor_norm": actor_opt.norms[0],
        "critic_norms": critic_opt.norms,
        "actor_loss": float(actor_loss.detach()),
    }


def perturbed_learner(cfg: Config):
    torch.manual_seed(0)
    learner = make_learner(cfg, ENV_INFO)
    with torch.no_grad():  # a target critic distinct from the online one: targets must come from the target
        for p in learner.target_critic.parameters():
            p.add_(0.3 * torch.randn_like(p))
    return learner


def assert_params(module, expected: dict) -> None:
    for name, p in module.named_parameters():
        torch.testing.assert_close(p.detach(), expected[name].detach(), rtol=1e-9, atol=1e-12, msg=name)


CASES = [  # (algo, critic mode, value advantage, timeout_bootstrap, grad_norm_clip)
    ("coma", "batched", "td_error", False, 1.0),
    ("coma", "batched", "td_error", True, 0.3),
    ("coma", "sequential", "td_error", True, 0.5),
    ("iac_q", "batched", "td_error", True, 0.3),
    ("iac_v", "batched", "td_error", True, 0.3),
    ("iac_v", "batched", "lambda_return", False, 1.0),
    ("central_v", "batched", "td_error", True, 0.3),
    ("central_v", "batched", "td_error", False, 1.0),
    ("central_v", "sequential", "lambda_return", True, 0.5),
    ("central_v", "sequential", "td_error", True, 0.5),
    ("central_qv", "batched", "td_error", True, 0.3),
    ("central_qv", "sequential", "td_error", False, 0.5),
]


EXPECTED_CASES = [  # the expected actor gradient: (algo, critic mode, value advantage, timeout_bootstrap, clip)
    ("coma", "batched", "td_error", True, 0.3),
    ("coma", "sequential", "td_error", False, 1.0),
    ("iac_q", "batched", "td_error", False, 1.0),
    ("central_qv", "batched", "td_error", True, 0.3),
]


@pytest.mark.parametrize(
    ("algo", "mode", "value_advantage", "bootstrap", "clip", "gradient"),
    [(*c, "sampled") for c in CASES] + [(*c, "expected") for c in EXPECTED_CASES],
)
def test_train_matches_the_hand_derived_update(algo, mode, value_advantage, bootstrap, clip, gradient) -> None:
    cfg = config(
        algo,
        critic_train_mode=mode,
        value_advantage=value_advantage,
        timeout_bootstrap=bootstrap,
        grad_norm_clip=clip,
        actor_gradient=gradient,
    )
    learner = perturbed_learner(cfg)
    batch = tiny_batch()
    want = reference(algo, learner, batch, mode, value_advantage, bootstrap, expected=gradient == "expected")
    target0 = copy.deepcopy(learner.target_critic.state_dict())
    stats = learner.train(batch, t_env=0, episode=0)  # the schedule says 0.5 here; the batch's epsilon rules
    assert_params(learner.critic, want["critic"])
    assert_params(learner.actor, want["actor"])
    for k, v in learner.target_critic.state_dict().items():
        assert torch.equal(v, target0[k])
    assert stats["actor_grad_norm"] == pytest.approx(want["actor_norm"], rel=1e-9)
    assert stats["actor_loss"] == pytest.approx(want["actor_loss"], rel=1e-9)
    assert stats["critic_steps"] == len(want["critic_norms"])
    # the case list exercises clipping: each case with clip < 1 clips at least one step
    assert clip == 1.0 or max([want["actor_norm"], *want["critic_norms"]]) > clip


def test_central_qv_trains_its_v_head() -> None:
    learner = perturbed_learner(config("central_qv"))
    v0 = {k: v.clone() for k, v in learner.critic.v_net.state_dict().items()}
    learner.train(tiny_batch(), 0, 0)
    assert all(not torch.equal(v, v0[k]) for k, v in learner.critic.v_net.state_dict().items())


def test_learner_policy_equals_the_behaviour_with_its_recorded_epsilon() -> None:
    """Rows acted with a per-row epsilon give pi / mu = 1 at the learner before its update (log pi = log mu)."""
    learner = perturbed_learner(config("coma"))
    batch = tiny_batch()
    g = torch.Generator().manual_seed(1)
    hidden = learner.actor.init_hidden(B * N)
    last = torch.zeros(B, N, A)
    probs = torch.ones(B, T + 1, N)
    avail = batch.avail_actions | ~batch.avail_actions.any(-1, keepdim=True)
    with torch.no_grad():
        for t in range(T + 1):
            for b in range(B):  # one battle at a time so each can use its own row epsilon
                h = hidden.view(B, N, -1)[b]
                u, p, h_new = act(
                    learner.actor,
                    learner.cfg.actor,
                    batch.obs[b : b + 1, t],
                    avail[b : b + 1, t],
                    last[b : b + 1],
                    h,
                    float(batch.epsilon[b, t]),
                    g,
                )
                batch.actions[b, t], probs[b, t] = u[0], p[0]
                hidden.view(B, N, -1)[b] = h_new
            last = F.one_hot(batch.actions[:, t], A).to(F64)
    batch.behaviour_probs = probs
    stats = learner.train(batch, t_env=0, episode=0)
    assert stats["is_ratio_mean"] == pytest.approx(1.0, abs=1e-6)  # mu is stored as float32
    assert stats["is_ratio_far"] == 0.0


def test_missing_epsilon_is_an_error() -> None:
    fields = {
        k: getattr(tiny_batch(), k)
        for k in (
            "obs",
            "state",
            "avail_actions",
            "actions",
            "behaviour_probs",
            "reward",
            "terminated",
            "truncated",
            "filled",
        )
    }
    with pytest.raises(TypeError, match="epsilon"):
        EpisodeBatch(**fields)
    with pytest.raises(ValueError, match=r"epsilon must be a \[B, T\+1\]"):
        EpisodeBatch(**fields, epsilon=torch.zeros(B, T))
