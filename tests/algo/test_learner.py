"""The learner: updates, target schedule, both critic modes, non-finite handling, exact checkpoint resume."""

from __future__ import annotations

import copy
from dataclasses import replace

import pytest
import torch

from coma_dist.algo.episode import EpisodeBatch
from coma_dist.algo.errors import NonFiniteError
from coma_dist.algo.learner import make_learner
from coma_dist.config import ALGOS, VALUE_ALGOS, Config
from coma_dist.registry import UnknownNameError

B, T, N, A, O, S = 4, 5, 3, 4, 6, 7
ENV_INFO = dict(n_agents=N, n_actions=A, obs_shape=O, state_shape=S, episode_limit=T, n_envs=B)

ACTOR_CRITIC = [a for a in ALGOS if a not in VALUE_ALGOS]  # the value-based learners: tests/algo/test_q_learner.py


def random_batch(seed: int = 0, lengths=(5, 3, 5, 2), ends=("term", "trunc", "trunc", "term")) -> EpisodeBatch:
    g = torch.Generator().manual_seed(seed)
    filled = torch.zeros(B, T, dtype=torch.bool)
    term, trunc = torch.zeros_like(filled), torch.zeros_like(filled)
    for i, (length, end) in enumerate(zip(lengths, ends, strict=True)):
        filled[i, :length] = True
        (term if end == "term" else trunc)[i, length - 1] = True
    live = torch.cat([filled, torch.zeros(B, 1, dtype=torch.bool)], 1)
    live[torch.arange(B), filled.sum(1)] = True  # the bootstrap row
    avail = torch.rand(B, T + 1, N, A, generator=g) > 0.4
    avail[..., 0] = True
    avail &= live[:, :, None, None]  # padding rows: nothing available (zeros, as the contract says)
    scores = torch.rand(B, T + 1, N, A, generator=g).masked_fill(~avail, -1.0)
    actions = scores.argmax(-1) * live[:, :, None]
    obs = torch.randn(B, T + 1, N, O, generator=g) * live[:, :, None, None]
    state = torch.randn(B, T + 1, S, generator=g) * live[:, :, None]
    return EpisodeBatch(
        obs=obs,
        state=state,
        avail_actions=avail,
        actions=actions,
        behaviour_probs=torch.full((B, T + 1, N), 0.5),
        reward=torch.randn(B, T, generator=g) * filled,
        terminated=term,
        truncated=trunc,
        filled=filled,
        epsilon=torch.full((B, T + 1), 0.1),
    )


def config(algo: str = "coma", **learner) -> Config:
    """Small networks and one critic step per batch unless a test asks otherwise."""
    cfg = Config(algo=algo)
    return replace(
        cfg,
        actor=replace(cfg.actor, hidden_dim=16),
        critic=replace(cfg.critic, hidden_dim=32),
        learner=replace(cfg.learner, **{"critic_updates": 1, **learner}),
    )


def params(module) -> list[torch.Tensor]:
    return [p.detach().clone() for p in module.parameters()]


def same(a, b) -> bool:
    return all(torch.equal(x, y) for x, y in zip(a, b, strict=True))


@pytest.mark.parametrize("algo", ACTOR_CRITIC)
def test_one_step_changes_parameters_and_reports_stats(algo: str) -> None:
    torch.manual_seed(0)
    learner = make_learner(config(algo, entropy_coef=0.01, standardise_rewards=True), ENV_INFO, "cpu")
    actor0, critic0 = params(learner.actor), params(learner.critic)
    stats = learner.train(random_batch(), t_env=100, episode=4)
    assert not same(actor0, params(learner.actor)) and not same(critic0, params(learner.critic))
    for key in (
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
    ):
        assert torch.isfinite(torch.tensor(stats[key])), key
    assert stats["critic_steps"] == 1 and stats["nonfinite_skips"] == 0


def test_unknown_algo_lists_names() -> None:
    with pytest.raises(UnknownNameError, match="central_qv"):
        make_learner(config("comma"), ENV_INFO)


def test_recurrent_critic_rejects_sequential_mode() -> None:
    with pytest.raises(ValueError, match="batched"):
        make_learner(config("iac_v", critic_train_mode="sequential"), ENV_INFO)


def test_hard_target_update_count() -> None:
    torch.manual_seed(0)
    learner = make_learner(config(critic_updates=2, target_update_interval=3), ENV_INFO)
    batch = random_batch()
    expected = []
    for _ in range(4):
        stats = learner.train(batch, 0, 0)
        expected.append((stats["critic_steps"], stats["target_updates"]))  # copies at steps 3 and 6
    assert expected == [(2, 0), (4, 1), (6, 2), (8, 2)]
    learner.train(batch, 0, 0)  # steps 9, 10: copy at 9, then one more step -> target lags by one
    assert learner.counters["last_target_update"] == 9
    learner2 = make_learner(config(critic_updates=3, target_update_interval=3), ENV_INFO)
    learner2.train(batch, 0, 0)  # exactly 3 steps -> copy after the last one
    assert same(params(learner2.critic), params(learner2.target_critic))


def test_soft_target_update() -> None:
    torch.manual_seed(0)
    learner = make_learner(config(target_tau=0.1), ENV_INFO)
    target0 = params(learner.target_critic)
    stats = learner.train(random_batch(), 0, 0)
    want = [0.9 * t + 0.1 * c for t, c in zip(target0, params(learner.critic), strict=True)]
    for got, w in zip(params(learner.target_critic), want, strict=True):
        torch.testing.assert_close(got, w)
    assert stats["target_updates"] == 1


@pytest.mark.parametrize("mode", ["batched", "sequential"])
@pytest.mark.parametrize("algo", ["coma", "central_qv"])
def test_critic_loss_decreases_on_fixed_batch(mode: str, algo: str) -> None:
    torch.manual_seed(0)
    learner = make_learner(
        config(algo, critic_train_mode=mode, target_update_interval=10**6, actor_lr=0.0, critic_lr=3e-3), ENV_INFO
    )
    batch = random_batch(1)
    first = learner.train(batch, 0, 0)
    for _ in range(25):
        last = learner.train(batch, 0, 0)
    assert last["critic_loss"] < 0.3 * first["critic_loss"]
    per_call = T if mode == "sequential" else 1  # one optimiser step per non-empty timestep
    assert last["critic_steps"] == 26 * per_call


def test_nan_reward_is_skipped_then_raises() -> None:
    torch.manual_seed(0)
    learner = make_learner(config(max_nonfinite_updates=3), ENV_INFO)
    bad = random_batch()
    bad.reward[0, 1] = float("nan")
    before = [params(m) for m in (learner.actor, learner.critic, learner.target_critic)]
    opt_state = copy.deepcopy(learner.critic_opt.state_dict())
    stats = learner.train(bad, 0, 0)
    assert stats["nonfinite_skips"] == 1 and stats["critic_steps"] == 0
    after = [params(m) for m in (learner.actor, learner.critic, learner.target_critic)]
    assert all(same(x, y) for x, y in zip(before, after, strict=True))
    assert learner.critic_opt.state_dict()["state"] == opt_state["state"]
    learner.train(random_batch(), 0, 0)  # a good update resets the consecutive count
    assert learner.counters["consecutive_nonfinite"] == 0
    assert learner.train(bad, 0, 0)["nonfinite_skips"] == 2  # cumulative over the learner's life
    learner.train(bad, 0, 0)
    with pytest.raises(NonFiniteError, match="max_nonfinite_updates=3.*check rewards, inputs and learning rates"):
        learner.train(bad, 0, 0)


def test_nonfinite_gradient_skips_the_step() -> None:
    torch.manual_seed(0)
    learner = make_learner(config(), ENV_INFO)
    batch = random_batch()
    batch.obs[0, 0, 0, 0] = float("inf")  # targets stay finite only where the inf does not reach
    actor0 = params(learner.actor)
    stats = learner.train(batch, 0, 0)
    assert stats["nonfinite_skips"] >= 1
    assert same(actor0, params(learner.actor))  # the actor's loss was non-finite: no step


@pytest.mark.parametrize("mode", ["batched", "sequential"])
def test_state_dict_round_trip_is_bit_exact(mode: str) -> None:
    torch.manual_seed(0)
    a = make_learner(config(critic_train_mode=mode, target_update_interval=2, standardise_rewards=True), ENV_INFO)
    a.train(random_batch(0), 10, 1)
    a.train(random_batch(1), 20, 2)
    sd = copy.deepcopy(a.state_dict())
    torch.manual_seed(123)
    b = make_learner(config(critic_train_mode=mode, target_update_interval=2, standardise_rewards=True), ENV_INFO)
    b.load_state_dict(sd)
    for k in range(2):
        sa = a.train(random_batch(2 + k), 30, 3)
        sb = b.train(random_batch(2 + k), 30, 3)
        assert sa == sb or all(x == y or (x != x and y != y) for x, y in zip(sa.values(), sb.values(), strict=True))
    for ma, mb in ((a.actor, b.actor), (a.critic, b.critic), (a.target_critic, b.target_critic)):
        assert same(params(ma), params(mb))


def test_running_mean_std_matches_concatenation() -> None:
    from coma_dist.algo.normalise import RunningMeanStd

    g = torch.Generator().manual_seed(0)
    chunks = [torch.randn(n, generator=g) * 3 + 1 for n in (5, 17, 1, 40)]
    rms = RunningMeanStd(epsilon=1e-12)
    for c in chunks:
        rms.update(c)
    allx = torch.cat(chunks).double()
    torch.testing.assert_close(rms.mean, allx.mean(), rtol=1e-9, atol=1e-9)
    torch.testing.assert_close(rms.var, allx.var(unbiased=False), rtol=1e-9, atol=1e-9)
    clone = RunningMeanStd()
    clone.load_state_dict(rms.state_dict())
    torch.testing.assert_close(clone.normalise(allx), rms.normalise(allx))
    single = RunningMeanStd()  # a float32 state dict (e.g. hand-made) loads as float64 moments
    single.load_state_dict({"mean": torch.tensor(1.5), "var": torch.tensor(4.0), "count": 3})
    assert single.mean.dtype == single.var.dtype == torch.float64 and single.count == 3.0


def test_learning_rates_anneal_linearly_to_a_floor() -> None:
    cfg = replace(config(lr_anneal=True, lr_final_fraction=0.2), t_max=1000)
    learner = make_learner(cfg, ENV_INFO)
    learner.train(random_batch(), t_env=500, episode=10)
    assert learner.actor_opt.param_groups[0]["lr"] == pytest.approx(cfg.learner.actor_lr * 0.5)
    assert learner.critic_opt.param_groups[0]["lr"] == pytest.approx(cfg.learner.critic_lr * 0.5)
    learner.train(random_batch(), t_env=990, episode=20)
    assert learner.actor_opt.param_groups[0]["lr"] == pytest.approx(cfg.learner.actor_lr * 0.2)


def test_running_mean_std_normalises_per_feature_in_float64() -> None:
    from coma_dist.algo.normalise import RunningMeanStd

    rms = RunningMeanStd(epsilon=1e-12, shape=(2,))
    assert rms.mean.dtype == rms.var.dtype == torch.float64
    x = torch.tensor([[1.0, 10.0], [3.0, 30.0], [5.0, 20.0]])
    rms.update(x)
    torch.testing.assert_close(rms.mean, torch.tensor([3.0, 20.0], dtype=torch.float64))
    torch.testing.assert_close(rms.var, x.double().var(0, unbiased=False))
    want = (x - torch.tensor([3.0, 20.0])) / torch.sqrt(x.var(0, unbiased=False) + 1e-8)
    torch.testing.assert_close(rms.normalise(x), want)
    assert rms.normalise(x).dtype == torch.float32


@pytest.mark.parametrize("name", ["rmsprop", "adam"])
def test_optimizer_hyperparameters(name: str) -> None:
    from coma_dist.algo.optim import make_optimizer

    lcfg = replace(Config().learner, optimizer=name, optim_alpha=0.9, optim_eps=1e-3)
    p = torch.nn.Parameter(torch.zeros(2))
    opt = make_optimizer([p], 0.25, lcfg)
    group = opt.param_groups[0]
    assert type(opt) is (torch.optim.RMSprop if name == "rmsprop" else torch.optim.Adam)
    assert group["lr"] == 0.25 and group["eps"] == 1e-3 and group["params"] == [p]
    if name == "rmsprop":
        assert group["alpha"] == 0.9
    with pytest.raises(ValueError, match="optimizer must be 'rmsprop' or 'adam', got 'sgd'"):
        make_optimizer([p], 0.25, replace(lcfg, optimizer="sgd"))


def padded(batch: EpisodeBatch, extra: int) -> EpisodeBatch:
    """``batch`` with ``extra`` more padding rows (zeros, nothing available, not filled)."""

    def grow(x: torch.Tensor) -> torch.Tensor:
        return torch.cat([x, torch.zeros((x.shape[0], extra) + x.shape[2:], dtype=x.dtype)], 1)

    return EpisodeBatch(
        **{
            f: grow(getattr(batch, f))
            for f in (
                "obs",
                "state",
                "avail_actions",
                "actions",
                "behaviour_probs",
                "reward",
                "terminated",
                "truncated",
                "filled",
                "epsilon",
            )
        }
    )


@pytest.mark.parametrize(
    ("algo", "mode"), [("coma", "batched"), ("coma", "sequential"), ("iac_v", "batched"), ("central_v", "batched")]
)
def test_padding_after_the_longest_episode_changes_nothing(algo: str, mode: str) -> None:
    """A batch padded beyond its longest episode trains exactly as the batch itself (the learner cuts it)."""
    torch.manual_seed(0)
    a = make_learner(config(algo, critic_train_mode=mode, critic_updates=2), ENV_INFO)
    b = copy.deepcopy(a)
    batch = random_batch(lengths=(4, 3, 2, 2))  # T = 5: one padding row after the longest episode's final row
    sa, sb = a.train(batch, 0, 0), b.train(padded(batch, 7), 0, 0)
    assert sa == sb
    for ma, mb in ((a.actor, b.actor), (a.critic, b.critic)):
        assert same(params(ma), params(mb))


def test_trim_padding_cuts_after_the_longest_episode() -> None:
    from coma_dist.algo.learner import trim_padding

    batch = padded(random_batch(lengths=(4, 3, 2, 2)), 3)
    cut = trim_padding(batch)
    assert cut.max_t == 4 and cut.obs.shape[1] == cut.actions.shape[1] == cut.epsilon.shape[1] == 5
    assert torch.equal(cut.filled, batch.filled[:, :4]) and torch.equal(cut.actions, batch.actions[:, :5])
    full = random_batch()
    assert trim_padding(full) is full  # episodes of length T: nothing to cut


def test_stats_are_the_masked_means_of_the_pre_update_networks() -> None:
    """The packed statistics equal [B, T, N]-masked means formed from the networks before the update."""
    from coma_dist.algo.action_selection import entropy, masked_log_policy, masked_policy
    from coma_dist.algo.learner import value_taken
    from coma_dist.algo.returns import td_lambda_targets
    from coma_dist.nn.inputs import build_actor_inputs, shift_in_time

    torch.manual_seed(0)
    learner = make_learner(config("coma", critic_updates=2), ENV_INFO)
    batch = random_batch()
    batch.behaviour_probs = torch.rand(B, T + 1, N, generator=torch.Generator().manual_seed(5)) * 0.9 + 0.05
    lc = learner.lcfg
    with torch.no_grad():
        u = torch.nn.functional.one_hot(batch.actions, A).float()
        inputs = learner.critic.build_inputs(batch.state, batch.obs, u)
        taken_hat = value_taken(learner.target_critic(inputs), batch.actions)
        targets = td_lambda_targets(
            batch.reward,
            taken_hat,
            batch.terminated,
            batch.truncated,
            batch.filled,
            lc.gamma,
            lc.td_lambda,
            lc.timeout_bootstrap,
        )
        q = learner.critic(inputs).q[:, :T]
        logits = learner.actor.unroll(
            build_actor_inputs(batch.obs[:, :T], shift_in_time(u)[:, :T], N, learner.cfg.actor)
        )
        avail = batch.avail_actions[:, :T] | ~batch.filled[:, :, None, None]
        eps = batch.epsilon[:, :T, None, None]
        pi, log_pi = masked_policy(logits, avail, eps), masked_log_policy(logits, avail, eps)
    actions = batch.actions[:, :T]
    q_taken = q.gather(-1, actions[..., None]).squeeze(-1)
    baseline = (pi * q).sum(-1)
    rho = pi.gather(-1, actions[..., None]).squeeze(-1) / batch.behaviour_probs[:, :T]
    m = batch.filled[:, :, None].expand(B, T, N)
    want = {
        "td_error_abs": (q_taken - targets).abs()[m].mean(),
        "q_taken_mean": q_taken[m].mean(),
        "baseline_mean": baseline[m].mean(),
        "advantage_mean": (q_taken - baseline)[m].mean(),
        "advantage_std": (q_taken - baseline)[m].std(),
        "pi_max": pi.max(-1).values[m].mean(),
        "entropy": entropy(pi, log_pi)[m].mean(),
        "is_ratio_mean": rho[m].mean(),
        "is_ratio_truncated": (rho[m] > lc.is_rho_bar).float().mean(),
        "is_ratio_far": ((rho[m] - 1).abs() > 0.2).float().mean(),
    }
    stats = learner.train(batch, 0, 0)
    for key, value in want.items():
        assert stats[key] == pytest.approx(float(value), rel=1e-5, abs=1e-6), key
