"""Replay an RNN agent trained elsewhere (pymarl / MARL-Algorithms layout) in the simulator.

The agent network those projects share, one set of weights for all agents::

    x = relu(fc1(input)); h = GRUCell(x, h); out = fc2(h)

saved as a ``torch.save(state_dict)`` file with the keys ``fc1.weight``, ``fc1.bias``,
``rnn.weight_ih``, ``rnn.weight_hh``, ``rnn.bias_ih``, ``rnn.bias_hh``, ``fc2.weight``,
``fc2.bias`` (optionally under one prefix such as ``module.`` or ``agent.``). The input of
agent i at step t is, in this order: its observation, the one-hot of its action at t - 1
(zeros at t = 0; ``last_action``) and the one-hot of i (``agent_id``). The hidden size and
the input size come from the weight shapes; the input size must equal the chosen layout
on the map, and fc2's outputs the map's action count, else :class:`AgentFileError` names
the expected and found sizes (nothing plays on a cut or padded input).

Only :func:`load_rnn_agent` needs torch (to read the file); the forward pass is numpy
float32 over [B * n_agents] rows, with one hidden state per battle and agent, zeroed where
``state.step_count`` is 0 (a fresh episode).

Policy spec (``coma sim play MAP --policy rnn:PATH[?OPTIONS]``), options ``key=value`` joined by ``&``:

* ``greedy=1``       argmax over the available actions (Q agents: qmix, vdn, qtran, iql); ``greedy=0``
                     samples from the softmax over the available outputs (what the policy-gradient agents'
                     evaluation did: coma, central_v, reinforce).
* ``epsilon=0``      with ``greedy=0``: mix that much of the uniform over the available actions in.
* ``last_action=1``  the input holds the previous action's one-hot (both projects' default).
* ``agent_id=1``     the input holds the agent's one-hot id (a network shared by all agents).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

WEIGHTS = (
    "fc1.weight",
    "fc1.bias",
    "rnn.weight_ih",
    "rnn.weight_hh",
    "rnn.bias_ih",
    "rnn.bias_hh",
    "fc2.weight",
    "fc2.bias",
)
OPTIONS = {"greedy": "1", "epsilon": "0", "last_action": "1", "agent_id": "1"}


class AgentFileError(ValueError):
    """An agent file that does not fit the map or the chosen input layout; the message names both sizes."""


@dataclass(frozen=True)
class RnnWeights:
    """fc1 -> relu -> GRUCell -> fc2 weights as float32 arrays (torch's [out, in] orientation)."""

    fc1_w: np.ndarray  # [H, input]
    fc1_b: np.ndarray  # [H]
    w_ih: np.ndarray  # [3H, H], gates r, z, n
    w_hh: np.ndarray  # [3H, H]
    b_ih: np.ndarray  # [3H]
    b_hh: np.ndarray  # [3H]
    fc2_w: np.ndarray  # [A, H]
    fc2_b: np.ndarray  # [A]

    @property
    def input_size(self) -> int:
        return int(self.fc1_w.shape[1])

    @property
    def hidden_size(self) -> int:
        return int(self.fc1_w.shape[0])

    @property
    def n_actions(self) -> int:
        return int(self.fc2_w.shape[0])

    def step(self, inputs: np.ndarray, hidden: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One step for [R, input] rows and [R, H] hidden states: (outputs [R, A], new hidden [R, H])."""
        x = np.maximum(inputs @ self.fc1_w.T + self.fc1_b, 0.0)
        gi = x @ self.w_ih.T + self.b_ih
        gh = hidden @ self.w_hh.T + self.b_hh
        h = self.hidden_size
        r = _sigmoid(gi[:, :h] + gh[:, :h])
        z = _sigmoid(gi[:, h : 2 * h] + gh[:, h : 2 * h])
        n = np.tanh(gi[:, 2 * h :] + r * gh[:, 2 * h :])
        new = (1.0 - z) * n + z * hidden
        return new @ self.fc2_w.T + self.fc2_b, new


def _sigmoid(x: np.ndarray) -> np.ndarray:
    return 0.5 * (np.tanh(0.5 * x) + 1.0)  # no overflow warning for large |x|


def _split_prefix(keys: list[str], path: str) -> str:
    """The one prefix ('' or e.g. 'module.') under which fc1.weight is stored."""
    found = sorted(k[: -len("fc1.weight")] for k in keys if k.endswith("fc1.weight"))
    prefixes = [p for p in found if p == "" or p.endswith(".")]
    if len(prefixes) != 1:
        several = ", ".join(p + "fc1.weight" for p in prefixes)
        what = f"several fc1.weight keys ({several})" if prefixes else "no fc1.weight"
        raise AgentFileError(
            f"agent file {path}: {what}; expected the keys {', '.join(WEIGHTS)} "
            f"(optionally under one prefix such as 'module.'), found: {', '.join(sorted(keys))}"
        )
    return prefixes[0]


def weights_from_state_dict(state: dict, path: str = "<state dict>") -> RnnWeights:
    """Check an agent state dict's keys and its shapes against each other; float32 numpy weights."""
    keys = [str(k) for k in state]
    prefix = _split_prefix(keys, path)
    ours = {k[len(prefix) :]: v for k, v in state.items() if str(k).startswith(prefix)}
    missing = [k for k in WEIGHTS if k not in ours]
    extra = sorted(set(ours) - set(WEIGHTS))
    if missing or extra:
        parts = [f"missing {', '.join(prefix + k for k in missing)}"] if missing else []
        parts += [f"unexpected {', '.join(prefix + k for k in extra)}"] if extra else []
        raise AgentFileError(f"agent file {path}: not an fc1 -> GRUCell -> fc2 agent ({'; '.join(parts)})")
    arrays = {k: np.asarray(_to_numpy(ours[k]), dtype=np.float32) for k in WEIGHTS}
    w = RnnWeights(*(arrays[k] for k in WEIGHTS))
    h = w.fc1_w.shape[0] if w.fc1_w.ndim == 2 else -1
    want = {
        "fc1.weight": (h, w.fc1_w.shape[-1]),
        "fc1.bias": (h,),
        "rnn.weight_ih": (3 * h, h),
        "rnn.weight_hh": (3 * h, h),
        "rnn.bias_ih": (3 * h,),
        "rnn.bias_hh": (3 * h,),
        "fc2.weight": (w.fc2_w.shape[0], h),
        "fc2.bias": (w.fc2_w.shape[0],),
    }
    for key in WEIGHTS:
        if h < 1 or arrays[key].shape != want[key]:
            raise AgentFileError(
                f"agent file {path}: {prefix}{key} has shape {tuple(arrays[key].shape)}, expected "
                f"{want[key]} for hidden size {h} (from fc1.weight {tuple(w.fc1_w.shape)})"
            )
    return w


def _to_numpy(value) -> np.ndarray:
    detach = getattr(value, "detach", None)
    return detach().cpu().numpy() if detach is not None else np.asarray(value)


def load_rnn_agent(path: str | Path) -> RnnWeights:
    """Read a ``torch.save(state_dict)`` agent file (tensors only: ``weights_only=True``)."""
    import torch

    path = str(path)
    if not Path(path).is_file():
        raise AgentFileError(f"agent file {path}: no such file")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # a pickled module, a truncated or non-torch file
        raise AgentFileError(
            f"agent file {path}: not a torch state dict of tensors ({type(exc).__name__}: "
            f"{str(exc).splitlines()[0] if str(exc) else ''})"
        ) from None
    if not isinstance(state, dict):
        raise AgentFileError(f"agent file {path}: holds a {type(state).__name__}, expected a state dict")
    return weights_from_state_dict(state, path)


def parse_spec(spec: str) -> tuple[str, dict[str, str]]:
    """``PATH[?key=value&...]`` -> (path, options with defaults); unknown keys list the valid ones."""
    path, sep, query = spec.rpartition("?") if "?" in spec else (spec, "", "")
    options = dict(OPTIONS)
    for pair in query.split("&") if sep else []:
        key, eq, value = pair.partition("=")
        if key not in OPTIONS or not eq:
            raise AgentFileError(f"rnn policy option {pair!r}: expected key=value with key one of {', '.join(OPTIONS)}")
        options[key] = value
    if not path:
        raise AgentFileError("rnn policy: expected rnn:PATH[?key=value&...]")
    return path, options


def _flag(options: dict[str, str], key: str) -> bool:
    value = options[key].lower()
    if value not in ("0", "1", "true", "false"):
        raise AgentFileError(f"rnn policy option {key}={options[key]}: expected 0, 1, true or false")
    return value in ("1", "true")


class RnnReplayPolicy:
    """A loaded agent as a ``coma sim`` policy: ``policy(sim)`` -> [B, n_agents] available actions."""

    def __init__(
        self,
        weights: RnnWeights,
        sim,
        seed: int = 0,
        *,
        greedy: bool = True,
        epsilon: float = 0.0,
        last_action: bool = True,
        agent_id: bool = True,
        path: str = "<weights>",
    ) -> None:
        b, n, a = sim.state.step_count.shape[0], int(sim.n_agents), int(sim.n_actions)
        obs = int(sim.features.obs_size)
        expected = obs + (a if last_action else 0) + (n if agent_id else 0)
        layout = f"last_action={int(last_action)}, agent_id={int(agent_id)}"
        if weights.n_actions != a:
            raise AgentFileError(
                f"agent file {path}: fc2 gives {weights.n_actions} actions, the map has {a} "
                f"(6 + {a - 6} enemies); expected fc2.weight ({a}, {weights.hidden_size})"
            )
        if weights.input_size != expected:
            fits = [
                f"last_action={int(la)}&agent_id={int(ai)}"
                for la in (True, False)
                for ai in (True, False)
                if obs + a * la + n * ai == weights.input_size
            ]
            hint = f"; the file fits {' or '.join(fits)}" if fits else ""
            raise AgentFileError(
                f"agent file {path}: fc1 takes {weights.input_size} inputs, the map with {layout} "
                f"gives {expected} (obs {obs}{f' + last action {a}' if last_action else ''}"
                f"{f' + agent id {n}' if agent_id else ''}){hint}"
            )
        if not 0.0 <= epsilon <= 1.0:
            raise AgentFileError(f"rnn policy option epsilon={epsilon}: expected a value in [0, 1]")
        self.weights, self.greedy, self.epsilon = weights, greedy, float(epsilon)
        self.last_action, self.agent_id = last_action, agent_id
        self.n, self.a, self.path = n, a, path
        self.rng = np.random.default_rng(seed)
        self.hidden = np.zeros((b, n, weights.hidden_size), np.float32)
        self.prev = np.zeros((b, n), np.int64)
        self.prev_set = np.zeros((b, n), bool)  # False: no action yet this episode (an all-zero one-hot)

    def describe(self) -> dict[str, object]:
        """What ``coma sim play --json`` reports under ``agent``."""
        return {
            "file": self.path,
            "hidden": self.weights.hidden_size,
            "inputs": self.weights.input_size,
            "greedy": self.greedy,
            "epsilon": self.epsilon,
            "last_action": self.last_action,
            "agent_id": self.agent_id,
        }

    def inputs(self, obs: np.ndarray) -> np.ndarray:
        """[B, n, input] float32: obs, then the last action's one-hot, then the agent id's one-hot."""
        b = obs.shape[0]
        parts = [obs.astype(np.float32, copy=False)]
        if self.last_action:
            one_hot = np.zeros((b, self.n, self.a), np.float32)
            np.put_along_axis(one_hot, self.prev[..., None], 1.0, 2)
            parts.append(one_hot * self.prev_set[..., None])
        if self.agent_id:
            parts.append(np.broadcast_to(np.eye(self.n, dtype=np.float32), (b, self.n, self.n)))
        return np.concatenate(parts, axis=2)

    def outputs(self, obs: np.ndarray, fresh: np.ndarray) -> np.ndarray:
        """[B, n, A] network outputs for this step; battles where ``fresh`` start from a zero hidden state."""
        if fresh.any():
            self.hidden[fresh] = 0.0
            self.prev_set[fresh] = False
        b = obs.shape[0]
        x = self.inputs(obs).reshape(b * self.n, -1)
        out, h = self.weights.step(x, self.hidden.reshape(b * self.n, -1))
        self.hidden = h.reshape(self.hidden.shape).astype(np.float32, copy=False)
        return out.reshape(b, self.n, self.a)

    def choose(self, out: np.ndarray, avail: np.ndarray) -> np.ndarray:
        """[B, n] actions among the available ones: argmax, or a sample of the masked softmax."""
        if self.greedy:
            return np.where(avail, out, -np.inf).argmax(2).astype(np.int64)
        logits = np.where(avail, out, -np.inf)
        p = np.exp(logits - logits.max(2, keepdims=True))
        p /= p.sum(2, keepdims=True)
        if self.epsilon:
            p = (1.0 - self.epsilon) * p + self.epsilon * avail / avail.sum(2, keepdims=True)
        u = self.rng.random(p.shape[:2])[..., None]
        pick = (np.cumsum(p, 2) <= u).sum(2)  # inverse CDF; a rounding overshoot falls back below
        pick = np.minimum(pick, self.a - 1)
        ok = np.take_along_axis(avail, pick[..., None], 2)[..., 0]
        last_avail = self.a - 1 - avail[..., ::-1].argmax(2)
        return np.where(ok, pick, last_avail).astype(np.int64)

    def __call__(self, sim) -> np.ndarray:
        avail = sim.get_avail_actions()
        actions = self.choose(self.outputs(sim.get_obs(), sim.state.step_count == 0), avail)
        self.prev[:] = actions
        self.prev_set[:] = True
        return actions


def rnn_policy(spec: str, sim, seed: int = 0) -> RnnReplayPolicy:
    """The policy ``rnn:SPEC``: the agent file at PATH with the options of :func:`parse_spec`."""
    path, options = parse_spec(spec)
    try:
        epsilon = float(options["epsilon"])
    except ValueError:
        raise AgentFileError(f"rnn policy option epsilon={options['epsilon']}: expected a number") from None
    flags = {key: _flag(options, key) for key in ("greedy", "last_action", "agent_id")}
    return RnnReplayPolicy(load_rnn_agent(path), sim, seed, epsilon=epsilon, path=path, **flags)
