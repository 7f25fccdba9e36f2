"""The decentralised actor: fc -> ReLU -> GRUCell -> fc logits, shared by all agents.

Agents are a batch dimension (pymarl's ``RNNAgent``; the agent id one-hot in the
input tells them apart). The rollout calls ``forward`` once per env step; the
learner calls ``unroll`` over a whole [B, T, N, in] batch, which applies the two
linear layers to every timestep at once and runs the recurrence over all B*N agents
in ``gru_sequence`` (no per-agent loop): torch's fused GRU kernel on CUDA, and on the
CPU a GRU with a hand-written backward pass (torch's CPU GRU records ~25 autograd
nodes per timestep, whose overhead was most of the actor's share of an update).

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
        self.fc1 = nn.Linear(self.body_dim(), hidden_dim)
        self.rnn = nn.GRUCell(hidden_dim, hidden_dim)
        self.fc2 = self.make_head()

    def body_dim(self) -> int:
        """How many leading input columns fc1 reads (all of them; MAVEN's agent keeps its z for the head)."""
        return self.input_dim

    def make_head(self) -> nn.Module:
        """The output layer fc2: Q values or logits from the GRU state."""
        return nn.Linear(self.hidden_dim, self.n_actions)

    def read_out(self, h: torch.Tensor, inputs: torch.Tensor) -> torch.Tensor:
        """h [..., H] and the inputs it was made from [..., in] -> outputs [..., A]."""
        return self.fc2(h)

    def _body(self, inputs: torch.Tensor) -> torch.Tensor:
        """The columns fc1 reads (the whole input, not even a view, for the plain agent: the hot path)."""
        k = self.fc1.in_features
        return inputs if inputs.shape[-1] == k else inputs[..., :k]

    def agent_parameters(self) -> list[nn.Parameter]:
        """What the learners' losses train: every parameter (MAVEN's agent also holds its noise policy)."""
        return list(self.parameters())

    def blank_twin(self) -> RNNActor:
        """A fresh actor of this one's sizes, on its device: a scratch copy to load parameter vectors into."""
        return RNNActor(self.input_dim, self.hidden_dim, self.n_actions).to(self.fc1.weight.device)

    def init_hidden(self, batch: int) -> torch.Tensor:
        """Zero hidden state [batch, H] (a real tensor, not an expand: no shared memory)."""
        return torch.zeros(batch, self.hidden_dim, device=self.fc1.weight.device)

    def forward(self, inputs: torch.Tensor, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """inputs [M, in], h [M, H] -> (logits [M, A], h' [M, H])."""
        x = self.fc1(self._body(inputs)).relu_()  # in place: fc1's backward does not need its output
        h_next = self.rnn(x, h)
        return self.read_out(h_next, inputs), h_next

    def unroll(self, inputs: torch.Tensor, h0: torch.Tensor | None = None) -> torch.Tensor:
        """inputs [B, T, N, in] -> logits [B, T, N, A], hidden reset to ``h0`` (zeros) at t=0.

        The GRUCell's own weights run through ``gru_sequence``: the same maths as T GRUCell
        calls (values and gradients checked in tests), without a Python loop in autograd.
        """
        return self.unroll_with_hidden(inputs, h0)[0]

    def unroll_with_hidden(
        self, inputs: torch.Tensor, h0: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``unroll``, also returning the GRU state after each step: (logits [B, T, N, A], hidden [B, T, N, H]).

        hidden[:, t] is the h_t that logits[:, t] is read from (QTRAN's joint network takes it as the
        agent's encoding of its history); the same operations as ``unroll``, so the same logits.
        """
        b, t_len, n, _ = inputs.shape
        # time-major from the (narrower) input on, so fc1 and fc2 work on contiguous rows
        rows = inputs.transpose(0, 1).reshape(t_len, b * n, -1)
        x = self.fc1(self._body(rows)).relu_()
        h = self.init_hidden(b * n).to(x.dtype) if h0 is None else h0
        hidden = gru_sequence(x, h, self.rnn, training=self.training)  # [T, B*N, H]
        logits = self.read_out(hidden, rows).view(t_len, b, n, -1).transpose(0, 1)
        return logits, hidden.view(t_len, b, n, -1).transpose(0, 1)


def gru_sequence(x: torch.Tensor, h0: torch.Tensor, cell: nn.GRUCell, training: bool = True) -> torch.Tensor:
    """x [T, M, in], h0 [M, H] -> hidden states [T, M, H] of ``cell`` applied at each step.

    CUDA: torch's fused (cuDNN) GRU. CPU: ``_GRUSequence``, whose backward is a few ops per
    timestep instead of torch's per-step autograd graph (same equations, float-rounding
    differences only).
    """
    weights = [cell.weight_ih, cell.weight_hh, cell.bias_ih, cell.bias_hh]
    if x.device.type != "cpu":
        hidden, _ = torch.gru(x, h0.unsqueeze(0), weights, True, 1, 0.0, training, False, False)
        return hidden
    return _GRUSequence.apply(x, h0, *weights)


class _GRUSequence(torch.autograd.Function):
    """A GRU over a whole sequence with an analytic backward (torch's gate order reset | update | new).

    Forward, per step: r = sigmoid(gi_r + gh_r), z = sigmoid(gi_z + gh_z), n = tanh(gi_n + r gh_n),
    h_t = n + z (h_{t-1} - n), with gi = x W_ih^T + b_ih for all steps in one batched matmul and
    gh_g = h_{t-1} W_hg^T + b_hg per gate; the gates are kept gate-major ([3, T, M, H]) so that every
    per-step op reads and writes contiguous [M, H] blocks, and saved for the backward. Per step the
    forward is five ops (measured on lbforaging's QMIX update, 96 rows: the GRU's forward 6.8 -> 4.6 ms):
    r and z's matmuls in one batched call accumulating into gi (b_hr and b_hz are folded into gi's
    bias, since they are only ever added), and tanh(a) taken as 2 sigmoid(2a) - 1 with the 2 folded
    into gi_n's weights (torch's CPU tanh costs about five sigmoids; the two agree to 2e-7). With dh the
    gradient reaching h_t (output plus recurrence), the pre-activation gradients are dh times
    factors of the forward only,

        d(gh_r) = d(gi_r) = dh (1 - z)(1 - n^2) gh_n r (1 - r)     d(gh_z) = d(gi_z) = dh (h - n) z (1 - z)
        d(gi_n) = dh (1 - z)(1 - n^2)                             d(gh_n) = d(gi_n) r

    so they are formed for all steps at once, the only sequential part is
    dh_{t-1} = d(out)_{t-1} + dh_t z_t + d(gh)_t W_hh (three ops per step), and the weight gradients
    are one matmul each over all steps. torch's CPU GRU instead records ~25 autograd nodes per step,
    which cost more than the arithmetic at the learner's sizes (measured: about 1.5x the time of
    this forward and backward for 48 rows, the same for 768).
    """

    @staticmethod
    def forward(ctx, x, h0, w_ih, w_hh, b_ih, b_hh):  # noqa: ANN001, ANN205 (autograd's signature)
        t_len, m, _ = x.shape
        hid = w_hh.shape[1]
        flat_x = x.reshape(t_len * m, -1)
        # gi of each gate, [3, T, M, H], with b_hh's r and z parts folded in (they are only ever added to gi) and
        # the n part doubled (tanh(a) = 2 sigmoid(2a) - 1, below); overwritten in place by r, z and n
        w_gi = torch.cat([w_ih[: 2 * hid], 2 * w_ih[2 * hid :]]).view(3, hid, -1).transpose(1, 2)
        bias = torch.cat([b_ih[: 2 * hid] + b_hh[: 2 * hid], 2 * b_ih[2 * hid :]]).view(3, 1, hid)
        gates = torch.baddbmm(bias, flat_x.expand(3, -1, -1), w_gi).view(3, t_len, m, hid)
        gh_n, out = x.new_empty(t_len, m, hid), x.new_empty(t_len, m, hid)
        w_rz = w_hh[: 2 * hid].view(2, hid, hid).transpose(1, 2)  # [2, H, H]: h W_hr^T and h W_hz^T in one call
        w_n, b_n = w_hh[2 * hid :].t(), b_hh[2 * hid :]
        minus_one = x.new_full((m, hid), -1.0)
        # per-step views, made once (indexing inside the loop would cost as much as the maths)
        steps = zip(gates[:2].unbind(1), gates[2].unbind(0), gh_n.unbind(0), out.unbind(0), strict=True)
        h = h0
        for rz, n, ghn, h_next in steps:
            rz.baddbmm_(h.expand(2, m, hid), w_rz).sigmoid_()
            # n = tanh(gi_n + r gh_n) as 2 sigmoid(2 gi_n + 2 r gh_n) - 1: torch's CPU tanh costs 5x a sigmoid
            n.addcmul_(rz[0], torch.addmm(b_n, h, w_n, out=ghn), value=2).sigmoid_()
            torch.add(minus_one, n, alpha=2, out=n)
            h = torch.lerp(n, h, rz[1], out=h_next)
        ctx.save_for_backward(x, h0, w_ih, w_hh, gates, gh_n, out)
        return out

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, d_out):  # noqa: ANN001, ANN205
        x, h0, w_ih, w_hh, gates, gh_n, out = ctx.saved_tensors
        t_len, m, hid = out.shape
        h_prev = torch.cat([h0.unsqueeze(0), out[:-1]])  # [T, M, H]
        r, z, n = gates[0], gates[1], gates[2]
        d_new = torch.mul(n, n).neg_().add_(1)
        d_new.addcmul_(z, d_new, value=-1)  # (1 - z)(1 - n^2): dh -> d(gi_n)
        fac = x.new_empty(t_len, m, 3, hid)  # the factors, then d(gh) in place
        f_r, f_z, f_n = fac[:, :, 0], fac[:, :, 1], fac[:, :, 2]
        torch.mul(d_new, gh_n, out=f_r).mul_(r).addcmul_(f_r, r, value=-1)  # ... gh_n r (1 - r)
        torch.sub(h_prev, n, out=f_z).mul_(z).addcmul_(f_z, z, value=-1)  # (h - n) z (1 - z)
        torch.mul(d_new, r, out=f_n)
        d_h = d_out.clone(memory_format=torch.contiguous_format)  # becomes the gradient reaching each h_t
        flat = fac.view(t_len, m, 3 * hid)
        d_h_t, flat_t, fac_t, z_t = d_h.unbind(0), flat.unbind(0), fac.unbind(0), z.unbind(0)
        for t in range(t_len - 1, 0, -1):
            fac_t[t].mul_(d_h_t[t].unsqueeze(1))  # factors -> d(gh)_t
            d_h_t[t - 1].addcmul_(d_h_t[t], z_t[t]).addmm_(flat_t[t], w_hh)
        fac_t[0].mul_(d_h_t[0].unsqueeze(1))
        d_h0 = torch.addmm(d_h[0] * z_t[0], flat[0], w_hh) if ctx.needs_input_grad[1] else None
        flat_x, flat_h = x.reshape(t_len * m, -1), h_prev.view(t_len * m, hid)
        d_gin = d_new.mul_(d_h).view(t_len * m, hid)  # d(gi_n)
        d_grz = flat[..., : 2 * hid].reshape(t_len * m, 2 * hid)  # d(gi_rz) = d(gh_rz): a strided view, no copy
        d_gh = flat.view(t_len * m, 3 * hid)
        d_x = None
        if ctx.needs_input_grad[0]:
            d_x = torch.addmm(d_gin @ w_ih[2 * hid :], d_grz, w_ih[: 2 * hid]).view_as(x)
        d_w_ih = torch.cat([d_grz.t() @ flat_x, d_gin.t() @ flat_x])
        d_b_ih = torch.cat([d_grz.sum(0), d_gin.sum(0)])
        return d_x, d_h0, d_w_ih, d_gh.t() @ flat_h, d_b_ih, d_gh.sum(0)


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
