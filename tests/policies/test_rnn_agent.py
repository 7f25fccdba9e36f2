"""``rnn:PATH``: replaying a pymarl / MARL-Algorithms style agent (fc1 -> relu -> GRUCell -> fc2).

Every agent here is built in the test with torch (random or hand-set weights) and saved with
``torch.save(state_dict)``, the way both projects save theirs; torch's own modules are the
reference forward pass.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from coma_dist.policies.rnn_agent import AgentFileError, load_rnn_agent, parse_spec, weights_from_state_dict
from coma_dist.policies.scripted import make_policy
from coma_dist.sim.bench import play_episodes
from coma_dist.sim.engine import BatchedSim
from tests.sim.test_sim_cli import run, run_json

OBS_3M, N_3M, A_3M = 30, 3, 9  # 3m: obs size, agents, actions


class TorchAgent(torch.nn.Module):
    """The reference network, named as both projects name its layers."""

    def __init__(self, inputs: int, hidden: int, actions: int, seed: int = 0) -> None:
        super().__init__()
        torch.manual_seed(seed)
        self.fc1 = torch.nn.Linear(inputs, hidden)
        self.rnn = torch.nn.GRUCell(hidden, hidden)
        self.fc2 = torch.nn.Linear(hidden, actions)

    def forward(self, x: torch.Tensor, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        h = self.rnn(torch.relu(self.fc1(x)), h)
        return self.fc2(h), h


def save(tmp_path, net: torch.nn.Module, name: str = "rnn_net_params.pkl", prefix: str = "") -> str:
    path = tmp_path / name
    torch.save({prefix + k: v for k, v in net.state_dict().items()}, path)
    return str(path)


def reference_inputs(obs: np.ndarray, last: np.ndarray | None, n_actions: int) -> torch.Tensor:
    """The test's own input: obs, one-hot of the last action (zeros: none yet), one-hot agent id."""
    b, n, _ = obs.shape
    one_hot = np.zeros((b, n, n_actions), np.float32)
    if last is not None:
        one_hot[np.arange(b)[:, None], np.arange(n)[None], last] = 1.0
    ids = np.broadcast_to(np.eye(n, dtype=np.float32), (b, n, n))
    return torch.from_numpy(np.concatenate([obs.astype(np.float32), one_hot, ids], 2).reshape(b * n, -1))


def test_forward_pass_matches_torch_on_random_rows(tmp_path):
    net = TorchAgent(42, 16, 9, seed=3)
    w = load_rnn_agent(save(tmp_path, net))
    assert (w.input_size, w.hidden_size, w.n_actions) == (42, 16, 9)
    g = torch.Generator().manual_seed(1)
    x, h = torch.randn(20, 42, generator=g) * 3, torch.randn(20, 16, generator=g)
    for _ in range(4):  # the hidden state carried over steps
        with torch.no_grad():
            q_ref, h_ref = net(x, h)
        q, h_np = w.step(x.numpy(), h.numpy())
        np.testing.assert_allclose(q, q_ref.numpy(), atol=1e-5)
        np.testing.assert_allclose(h_np, h_ref.numpy(), atol=1e-5)
        x, h = torch.randn(20, 42, generator=g), h_ref


def test_policy_steps_like_the_reference_and_resets_at_new_episodes(tmp_path):
    net = TorchAgent(OBS_3M + A_3M + N_3M, 8, A_3M, seed=5)
    sim = BatchedSim("3m", n_envs=4, seed=2, spawn_jitter=1.0)
    policy = make_policy(f"rnn:{save(tmp_path, net)}", sim)
    h_ref = torch.zeros(4 * N_3M, 8)
    last = None
    for t in range(12):
        if t == 6:  # battles 1 and 3 start over: zero hidden state and no last action there
            sim.reset(env_mask=np.array([False, True, False, True]))
            h_ref = h_ref.reshape(4, N_3M, 8).clone()
            h_ref[[1, 3]] = 0.0
            h_ref = h_ref.reshape(-1, 8)
        obs, avail = sim.get_obs(), sim.get_avail_actions()
        x = reference_inputs(obs, last, A_3M)
        if t == 6:
            x = x.reshape(4, N_3M, -1)
            x[[1, 3], :, OBS_3M : OBS_3M + A_3M] = 0.0
            x = x.reshape(4 * N_3M, -1)
        with torch.no_grad():
            q_ref, h_ref = net(x, h_ref)
        want = np.where(avail, q_ref.numpy().reshape(4, N_3M, A_3M), -np.inf).argmax(2)
        actions = policy(sim)
        np.testing.assert_allclose(policy.hidden.reshape(-1, 8), h_ref.numpy(), atol=1e-5)
        np.testing.assert_array_equal(actions, want)
        sim.step(actions)
        last = actions


@pytest.mark.parametrize("greedy", ["1", "0"])
def test_actions_are_always_available(tmp_path, greedy):
    net = TorchAgent(OBS_3M + A_3M + N_3M, 8, A_3M, seed=1)
    with torch.no_grad():
        net.fc2.bias[:] = torch.tensor([9.0, 0, 0, 0, 0, 0, 0, 0, 12.0])  # wants no-op and attacking enemy 2
    sim = BatchedSim("3m", n_envs=8, seed=0)
    policy = make_policy(f"rnn:{save(tmp_path, net)}?greedy={greedy}&epsilon=0.1", sim, seed=4)
    for _ in range(40):
        actions = policy(sim)
        assert np.take_along_axis(sim.get_avail_actions(), actions[..., None], 2).all()
        sim.step(actions)  # raises on an unavailable action
        if sim.state.done.any():
            sim.reset(env_mask=sim.state.done.copy())


def test_sampling_follows_the_masked_softmax(tmp_path):
    net = TorchAgent(OBS_3M + A_3M + N_3M, 4, A_3M)
    with torch.no_grad():
        for p in net.parameters():
            p.zero_()
        net.fc2.bias[:] = torch.log(torch.tensor([1.0, 1, 2, 1, 1, 4, 5, 5, 5]))
    sim = BatchedSim("3m", n_envs=512, seed=0)
    policy = make_policy(f"rnn:{save(tmp_path, net)}?greedy=0", sim, seed=0)
    avail = sim.get_avail_actions()  # at spawn: stop, moves; enemies out of range
    assert not avail[..., 6:].any() and avail[..., 1:6].all()
    counts = np.bincount(policy(sim).reshape(-1), minlength=A_3M)
    p = np.array([0, 1, 2, 1, 1, 4, 0, 0, 0]) / 9
    np.testing.assert_allclose(counts / counts.sum(), p, atol=0.035)


@pytest.mark.parametrize(
    "prefix,name", [("", "rnn_net_params.pkl"), ("module.", "rnn_params.pkl"), ("agent.", "agent.th")]
)
def test_both_projects_key_layouts_load(tmp_path, prefix, name):
    net = TorchAgent(42, 8, 9, seed=2)
    w = load_rnn_agent(save(tmp_path, net, name, prefix))
    np.testing.assert_array_equal(w.w_hh, net.rnn.weight_hh.detach().numpy())
    np.testing.assert_array_equal(w.fc2_b, net.fc2.bias.detach().numpy())


def test_wrong_input_size_is_one_error_naming_both_sizes(tmp_path):
    sim = BatchedSim("3m", n_envs=2)
    path = save(tmp_path, TorchAgent(41, 8, A_3M))
    want = r"fc1 takes 41 inputs.*gives 42 \(obs 30 \+ last action 9 \+ agent id 3\)"
    with pytest.raises(AgentFileError, match=want):
        make_policy(f"rnn:{path}", sim)


def test_layout_option_that_does_not_match_names_the_fitting_one(tmp_path):
    sim = BatchedSim("3m", n_envs=2)
    path = save(tmp_path, TorchAgent(OBS_3M + A_3M + N_3M, 8, A_3M))
    with pytest.raises(
        AgentFileError,
        match=r"takes 42 inputs.*last_action=0, agent_id=1 gives 33 "
        r"\(obs 30 \+ agent id 3\); the file fits last_action=1&agent_id=1",
    ):
        make_policy(f"rnn:{path}?last_action=0", sim)
    no_id = save(tmp_path, TorchAgent(OBS_3M + A_3M, 8, A_3M), "no_id.pkl")
    policy = make_policy(f"rnn:{no_id}?agent_id=0", sim)  # a layout that fits plays
    assert policy(sim).shape == (2, N_3M)


def test_wrong_action_count_is_one_error_naming_both(tmp_path):
    sim = BatchedSim("3m", n_envs=2)
    path = save(tmp_path, TorchAgent(OBS_3M + 14 + N_3M, 8, 14))  # an 8m agent's action count
    with pytest.raises(AgentFileError, match=r"fc2 gives 14 actions, the map has 9"):
        make_policy(f"rnn:{path}", sim)


def test_other_architectures_and_bad_files_are_clear_errors(tmp_path):
    net = TorchAgent(42, 8, 9)
    state = dict(net.state_dict())
    maven_like = {("fc.weight" if k == "fc1.weight" else k): v for k, v in state.items() if not k.startswith("fc2")}
    with pytest.raises(AgentFileError, match="no fc1.weight"):
        weights_from_state_dict(maven_like)
    with pytest.raises(AgentFileError, match="unexpected hyper_w.weight"):
        weights_from_state_dict({**state, "hyper_w.weight": torch.zeros(3)})
    with pytest.raises(AgentFileError, match=r"missing rnn.bias_hh"):
        weights_from_state_dict({k: v for k, v in state.items() if k != "rnn.bias_hh"})
    with pytest.raises(AgentFileError, match=r"rnn.weight_hh has shape \(24, 7\), expected \(24, 8\)"):
        weights_from_state_dict({**state, "rnn.weight_hh": torch.zeros(24, 7)})
    junk = tmp_path / "junk.pkl"
    junk.write_bytes(b"not a torch file")
    with pytest.raises(AgentFileError, match="not a torch state dict"):
        load_rnn_agent(junk)
    with pytest.raises(AgentFileError, match="no such file"):
        load_rnn_agent(tmp_path / "missing.pkl")


def test_spec_options():
    assert parse_spec("a/b.pkl") == ("a/b.pkl", {"greedy": "1", "epsilon": "0", "last_action": "1", "agent_id": "1"})
    assert parse_spec("a?b.pkl?greedy=0&agent_id=0")[1]["agent_id"] == "0"
    with pytest.raises(AgentFileError, match="greedy, epsilon, last_action, agent_id"):
        parse_spec("a.pkl?greedyy=1")


def test_cli_reports_win_rate_and_return(tmp_path, capsys):
    path = save(tmp_path, TorchAgent(OBS_3M + A_3M + N_3M, 8, A_3M))
    r = run_json(["play", "3m", "--policy", f"rnn:{path}", "--episodes", "6", "--envs", "3"], capsys)
    assert r["episodes"] == 6 and 0.0 <= r["win_rate"] <= 1.0 and np.isfinite(r["mean_return"])
    assert r["agent"] == {
        "file": path,
        "hidden": 8,
        "inputs": 42,
        "greedy": True,
        "epsilon": 0.0,
        "last_action": True,
        "agent_id": True,
    }
    code, out, _ = run(["play", "3m", "--policy", f"rnn:{path}?greedy=0", "--episodes", "2"], capsys)
    assert code == 0 and "win_rate:" in out and "mean_return:" in out


def test_cli_mismatch_exits_2_with_the_sizes(tmp_path, capsys):
    path = save(tmp_path, TorchAgent(OBS_3M + A_3M + N_3M, 8, A_3M))
    code, out, err = run(["play", "8m", "--policy", f"rnn:{path}", "--episodes", "1", "--json"], capsys)
    assert code == 2 and out == "" and "Traceback" not in err
    assert "fc2 gives 9 actions, the map has 14" in err
    code, _, err = run(["play", "3m", "--policy", "focusfire", "--episodes", "1"], capsys)
    assert code == 2 and "rnn:PATH" in err


def test_a_bias_only_agent_plays_its_fixed_preference_exactly(tmp_path):
    """Zero weights and an fc2 bias ranking attack enemy 0 > 1 > 2 > east > stop: a rule we can script.

    The agent's replay gives the scripted rule's win rate and return exactly, and (walking at the
    enemy and shooting the lowest slot in range) it beats the uniform random policy on 3m.
    """
    rank = np.array([0.0, 1, -5, -5, 2, -5, 5, 4, 3], np.float32)  # no-op, stop, N, S, E, W, attack 0..2
    net = TorchAgent(OBS_3M + A_3M + N_3M, 8, A_3M)
    with torch.no_grad():
        for p in net.parameters():
            p.zero_()
        net.fc2.bias[:] = torch.from_numpy(rank)
    path = save(tmp_path, net)

    def scripted(sim):
        return np.where(sim.get_avail_actions(), rank, -np.inf).argmax(2).astype(np.int64)

    def stats(policy_of):
        sim = BatchedSim("3m", n_envs=16, seed=3, spawn_jitter=1.0)
        return play_episodes(sim, policy_of(sim), 32)

    replayed = stats(lambda sim: make_policy(f"rnn:{path}", sim))
    assert replayed == stats(lambda sim: scripted)
    assert replayed["win_rate"] > stats(lambda sim: make_policy("random", sim, 0))["win_rate"]
