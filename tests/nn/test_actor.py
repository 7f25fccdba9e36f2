"""RNNActor: shapes, unroll == step loop, independent agents, flat-vector round trip and order."""

from __future__ import annotations

import pytest
import torch

from coma_dist.nn.actor import RNNActor, flat_parameters, gru_sequence, load_flat_parameters, parameter_layout


def test_forward_shapes_and_zero_hidden() -> None:
    actor = RNNActor(7, 16, 5)
    h = actor.init_hidden(6)
    assert h.shape == (6, 16) and (h == 0).all()
    logits, h2 = actor(torch.randn(6, 7), h)
    assert logits.shape == (6, 5) and h2.shape == (6, 16)


def test_unroll_equals_step_loop() -> None:
    torch.manual_seed(0)
    actor = RNNActor(7, 16, 5)
    x = torch.randn(2, 4, 3, 7)  # [B, T, N, in]
    fast = actor.unroll(x)
    h = actor.init_hidden(6)
    slow = []
    for t in range(4):
        logits, h = actor(x[:, t].reshape(6, 7), h)
        slow.append(logits.reshape(2, 3, 5))
    slow = torch.stack(slow, 1)
    torch.testing.assert_close(fast, slow)
    # the fused kernel's gradients equal the cell loop's too
    grads_fast = torch.autograd.grad(fast.square().sum(), list(actor.parameters()))
    grads_slow = torch.autograd.grad(slow.square().sum(), list(actor.parameters()))
    for g_fast, g_slow in zip(grads_fast, grads_slow, strict=True):
        torch.testing.assert_close(g_fast, g_slow)


def test_gru_sequence_equals_the_cell_loop_in_float64() -> None:
    """The CPU GRU's hand-written backward: values and every gradient (h0 included) as T GRUCell calls."""
    torch.manual_seed(0)
    cell = torch.nn.GRUCell(5, 4).double()
    x = torch.randn(7, 3, 5, dtype=torch.float64, requires_grad=True)
    h0 = torch.randn(3, 4, dtype=torch.float64, requires_grad=True)
    fast = gru_sequence(x, h0, cell)
    h, slow = h0, []
    for t in range(7):
        h = cell(x[t], h)
        slow.append(h)
    slow = torch.stack(slow)
    torch.testing.assert_close(fast, slow, rtol=1e-12, atol=1e-12)
    inputs = [x, h0, *cell.parameters()]
    weights = torch.randn_like(slow)
    grads_fast = torch.autograd.grad((fast.tanh() * weights).sum(), inputs)
    grads_slow = torch.autograd.grad((slow.tanh() * weights).sum(), inputs)
    for g_fast, g_slow in zip(grads_fast, grads_slow, strict=True):
        torch.testing.assert_close(g_fast, g_slow, rtol=1e-10, atol=1e-12)
    assert torch.autograd.gradcheck(lambda *a: gru_sequence(a[0], a[1], cell), (x[:3], h0))


def test_agents_do_not_share_memory() -> None:
    torch.manual_seed(0)
    actor = RNNActor(7, 16, 5)
    x = torch.randn(1, 3, 2, 7)
    y = x.clone()
    y[:, 0, 1] += 1.0  # change agent 1's first input only
    torch.testing.assert_close(actor.unroll(x)[:, :, 0], actor.unroll(y)[:, :, 0])
    assert not torch.allclose(actor.unroll(x)[:, 2, 1], actor.unroll(y)[:, 2, 1])


def test_flat_parameters_order_and_round_trip() -> None:
    torch.manual_seed(0)
    actor = RNNActor(7, 16, 5)
    names = [n for n, _ in parameter_layout(actor)]
    assert names == [
        "fc1.weight",
        "fc1.bias",
        "rnn.weight_ih",
        "rnn.weight_hh",
        "rnn.bias_ih",
        "rnn.bias_hh",
        "fc2.weight",
        "fc2.bias",
    ]
    vec = flat_parameters(actor)
    assert vec.shape == (sum(p.numel() for p in actor.parameters()),)
    torch.testing.assert_close(vec[: 16 * 7], actor.fc1.weight.reshape(-1))
    torch.testing.assert_close(vec[-5:], actor.fc2.bias)
    other = RNNActor(7, 16, 5)
    load_flat_parameters(other, vec)
    x, h = torch.randn(3, 7), torch.zeros(3, 16)
    torch.testing.assert_close(other(x, h)[0], actor(x, h)[0])
    with pytest.raises(ValueError, match="1-D vector"):
        load_flat_parameters(other, vec[:-1])
