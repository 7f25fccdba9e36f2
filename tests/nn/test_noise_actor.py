"""MAVEN's agent: the hypernetwork read-out against the formula written per row, z's reach, its parameters."""

from __future__ import annotations

import pytest
import torch

from coma_dist.config import ActorConfig
from coma_dist.nn.actor import flat_parameters, load_flat_parameters, parameter_layout
from coma_dist.nn.inputs import actor_input_dim, build_actor_inputs, make_actor
from coma_dist.nn.noise_actor import NoiseRNNActor

N, A, O, S, Z, H = 3, 4, 5, 6, 3, 8
INFO = {"n_agents": N, "n_actions": A, "obs_shape": O, "state_shape": S, "episode_limit": 10, "n_envs": 2}
CFG = ActorConfig(hidden_dim=H, action_selector="epsilon_greedy", noise_dim=Z)


def inputs_for(z: torch.Tensor, b: int = 2, t: int = 4, seed: int = 0) -> torch.Tensor:
    """Actor inputs [b, t, N, in] for episodes with latents ``z`` [b]."""
    g = torch.Generator().manual_seed(seed)
    obs, last = torch.randn(b, t, N, O, generator=g), torch.randn(b, t, N, A, generator=g)
    noise = torch.nn.functional.one_hot(z, Z).float()[:, None].expand(b, t, Z)
    return build_actor_inputs(obs, last, N, CFG, noise)


def test_the_read_out_is_w_of_id_and_z_times_h_plus_b_row_by_row():
    torch.manual_seed(0)
    actor = make_actor(INFO, CFG)
    assert isinstance(actor, NoiseRNNActor) and actor.input_dim == actor_input_dim(INFO, CFG) == O + A + N + Z
    z = torch.tensor([2, 0])
    x = inputs_for(z)
    q, hidden = actor.unroll_with_hidden(x)
    w_all, b_all = actor.fc2.weight, actor.fc2.bias  # [H*A + A, N + Z]
    for b in range(2):
        for t in range(4):
            for a in range(N):
                key = torch.cat([torch.eye(N)[a], torch.eye(Z)[z[b]]])  # id || z
                flat = w_all @ key + b_all
                w, bias = flat[: H * A].view(A, H), flat[H * A :]
                assert torch.allclose(q[b, t, a], w @ hidden[b, t, a] + bias, atol=1e-5)
    h = actor.init_hidden(2 * N)  # the step the workers call gives the same values
    for t in range(4):
        step, h = actor(x[:, t].reshape(2 * N, -1), h)
        assert torch.allclose(step.view(2, N, A), q[:, t], atol=1e-5)


def test_z_changes_the_q_values_but_not_the_history_the_gru_keeps():
    torch.manual_seed(1)
    actor = make_actor(INFO, CFG)
    q0, h0 = actor.unroll_with_hidden(inputs_for(torch.tensor([0, 0])))
    q1, h1 = actor.unroll_with_hidden(inputs_for(torch.tensor([1, 2])))
    assert torch.equal(h0, h1)  # fc1 and the GRU read o || u || id only
    assert (q0 - q1).abs().min() > 0


def test_the_noise_policy_is_in_the_vector_but_not_in_the_agent_parameters():
    torch.manual_seed(2)
    actor = make_actor(INFO, CFG)
    names = [name for name, _ in parameter_layout(actor)]
    assert names[:6] == ["fc1.weight", "fc1.bias", "rnn.weight_ih", "rnn.weight_hh", "rnn.bias_ih", "rnn.bias_hh"]
    assert names[6:8] == ["fc2.weight", "fc2.bias"] and all(n.startswith("noise_policy.") for n in names[8:])
    policy = {id(p) for p in actor.noise_policy.parameters()}
    assert policy and not policy & {id(p) for p in actor.agent_parameters()}
    twin = actor.blank_twin()
    load_flat_parameters(twin, flat_parameters(actor))
    assert torch.equal(twin.noise_probs(torch.ones(1, S)), actor.noise_probs(torch.ones(1, S)))
    uniform = make_actor(INFO, ActorConfig(hidden_dim=H, noise_dim=Z, noise_policy="uniform"))
    assert uniform.noise_policy is None and len(flat_parameters(uniform)) == len(flat_parameters(actor)) - sum(
        p.numel() for p in actor.noise_policy.parameters()
    )


def test_sampled_latents_follow_the_noise_policy():
    torch.manual_seed(3)
    actor = make_actor(INFO, CFG)
    with torch.no_grad():  # p(z | s) = softmax([0, log 3, -inf-ish]): z = 1 three times as often as z = 0, never 2
        last = actor.noise_policy[-1]
        last.weight.zero_()
        last.bias.copy_(torch.tensor([0.0, float(torch.log(torch.tensor(3.0))), -30.0]))
    z = actor.sample_noise(torch.randn(4000, S), torch.Generator().manual_seed(0))
    counts = torch.bincount(z, minlength=Z).float() / 4000
    assert counts[2] == 0 and counts[1] == pytest.approx(0.75, abs=0.03)
    uniform = make_actor(INFO, ActorConfig(hidden_dim=H, noise_dim=Z, noise_policy="uniform"))
    counts = torch.bincount(uniform.sample_noise(torch.randn(3000, S), torch.Generator().manual_seed(1)), minlength=Z)
    assert (counts.float() / 3000 - 1 / Z).abs().max() < 0.04


def test_an_actor_with_a_latent_refuses_inputs_without_one():
    with pytest.raises(ValueError, match="3-value latent z"):
        build_actor_inputs(torch.zeros(2, N, O), torch.zeros(2, N, A), N, CFG)
