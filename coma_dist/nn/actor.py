"""The decentralised actor: fc -> ReLU -> GRUCell -> fc logits, shared by all agents.

Agents are a batch dimension (pymarl's ``RNNAgent``; the agent id one-hot in the
input tells them apart). The rollout calls ``forward`` once per env step; the
learner calls ``unroll`` over a whole [B, T, N, in] batch, which applies the two
linear layers to every timestep at once and runs the recurrence in torch's fused
GRU kernel over all B*N agents (no per-agent or per-timestep Python loop).

``flat_parameters`` / ``load_flat_parameters`` convert the actor to and from one
1-D vector (DE-COMA's individual, and the wire format). The order is the module's
parameter registration order, which for ``RNNActor`` is, by name and shape:

1. ``fc1.weight`` [H, in], ``fc1.bias`` [H]
2. ``rnn.weight_ih`` [3H, H], ``rnn.weight_hh`` [3H, H], ``rnn.bias_ih`` [3H], ``rnn.bias_hh`` [3H]
   (torch stacks the gates as reset | update | new along the first axis)
3. ``fc2.weight`` [A, H], ``fc2.bias`` [A]

each flattened row-major (``Tensor.reshape(-1)``). ``parameter_layout`` returns
that table so a reader of a vector never hard-codes offsets.
"""

from __future__ import annotations

import torch
from torch import nn


class RNNActor(nn.Module):
    """pi^a(u | tau^a): logits over |U| actions from the agent's GRU history."""

    def __init__(self, input_dim: int, hidden_dim: int, n_actions: int) -> None:
        super().__init__()
        self.input_dim = input_dim
        self.hidden_dim = hidden_dim
        self.n_actions = n_actions
        self.fc1 = nn.Linear(input_dim, hidden_dim)
        self.rnn = nn.GRUCell(hidden_dim, hidden_dim)
        self.fc2 = nn.Linear(hidden_dim, n_actions)

    def init_hidden(self, batch: int) -> torch.Tensor:
        """Zero hidden state [batch, H] (a real tensor, not an expand: no shared memory)."""
        return torch.zeros(batch, self.hidden_dim, device=self.fc1.weight.device)

    def forward(self, inputs: torch.Tensor, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """inputs [M, in], h [M, H] -> (logits [M, A], h' [M, H])."""
        x = torch.relu(self.fc1(inputs))
        h_next = self.rnn(x, h)
        return self.fc2(h_next), h_next

    def unroll(self, inputs: torch.Tensor, h0: torch.Tensor | None = None) -> torch.Tensor:
        """inputs [B, T, N, in] -> logits [B, T, N, A], hidden reset to ``h0`` (zeros) at t=0.

        The GRUCell's own weights run through torch's fused multi-step GRU kernel: the
        same maths as T GRUCell calls (values and gradients checked in tests), without a Python
        loop in the forward and backward passes.
        """
        b, t_len, n, _ = inputs.shape
        x = torch.relu(self.fc1(inputs)).transpose(0, 1).reshape(t_len, b * n, self.hidden_dim)
        h = (self.init_hidden(b * n) if h0 is None else h0).unsqueeze(0)
        cell = self.rnn
        weights = [cell.weight_ih, cell.weight_hh, cell.bias_ih, cell.bias_hh]
        hidden, _ = torch.gru(x, h, weights, True, 1, 0.0, self.training, False, False)
        return self.fc2(hidden.reshape(t_len, b, n, self.hidden_dim).transpose(0, 1))


def parameter_layout(module: nn.Module) -> list[tuple[str, tuple[int, ...]]]:
    """(name, shape) of each parameter in the order ``flat_parameters`` concatenates them."""
    return [(name, tuple(p.shape)) for name, p in module.named_parameters()]


def flat_parameters(module: nn.Module) -> torch.Tensor:
    """All parameters as one detached 1-D tensor, in ``parameter_layout`` order."""
    return torch.cat([p.detach().reshape(-1) for p in module.parameters()])


def load_flat_parameters(module: nn.Module, vec: torch.Tensor) -> None:
    """Copy a vector from ``flat_parameters`` back into ``module`` (in place, no autograd)."""
    params = list(module.parameters())
    total = sum(p.numel() for p in params)
    if vec.dim() != 1 or vec.numel() != total:
        raise ValueError(f"expected a 1-D vector of {total} values, got shape {tuple(vec.shape)}")
    offset = 0
    with torch.no_grad():
        for p in params:
            n = p.numel()
            p.copy_(vec[offset : offset + n].view_as(p).to(p.device, p.dtype))
            offset += n
