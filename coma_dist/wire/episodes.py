"""Finished episodes on the wire: K episodes packed end to end, checked against the env spec.

An ``episodes`` message holds K episodes of lengths L_1..L_K concatenated along time:
per-row arrays have R = sum(L_k + 1) rows (each episode's rows 0..L_k, the last being
its final observation and bootstrap action, ``coma_dist/algo/episode.py``), per-step
arrays have sum(L_k) rows. Row tags say which policy version and which epsilon
produced each action, because a worker adopts new parameters mid-episode.

:func:`unpack_episodes` refuses anything a buggy or hostile sender could use to corrupt
training: shapes that disagree with the spec, non-finite floats, out-of-range or
unavailable actions, rows without an available action, probabilities outside (0, 1],
versions from the future, episodes that do not end exactly at their last step, a latent z outside
the spec's ``noise_dim`` values. The
returned episodes are views of the received frames (no copy); the return is
recomputed from the rewards rather than trusted.
"""

from __future__ import annotations

import numpy as np

from coma_dist.wire.base import PROTOCOL_VERSION, Message, WireError
from coma_dist.wire.messages import EPISODES, make

SPEC_KEYS = (
    "env",
    "map",
    "n_agents",
    "n_actions",
    "obs_shape",
    "state_shape",
    "episode_limit",
    "noise_dim",
    "protocol",
)
ROW_ARRAYS = ("obs", "state", "avail", "actions", "probs", "version", "epsilon")
STEP_ARRAYS = ("reward", "terminated", "truncated")


def make_spec(env_name: str, map_name: str, info: dict, noise_dim: int = 0) -> dict:
    """What both sides must agree on before a worker's episodes mean anything to the learner
    (``noise_dim``: the values of MAVEN's latent z, 0 without one)."""
    return {
        "env": env_name,
        "map": map_name,
        "n_agents": int(info["n_agents"]),
        "n_actions": int(info["n_actions"]),
        "obs_shape": int(info["obs_shape"]),
        "state_shape": int(info["state_shape"]),
        "episode_limit": int(info["episode_limit"]),
        "noise_dim": int(noise_dim),
        "protocol": PROTOCOL_VERSION,
    }


def spec_mismatch(ours: dict, theirs: object) -> list[str]:
    """Human-readable differences (empty when the specs agree)."""
    if not isinstance(theirs, dict):
        return [f"env spec must be a map, got {type(theirs).__name__}"]
    return [f"{k}: ours {ours.get(k)!r}, theirs {theirs.get(k)!r}" for k in SPEC_KEYS if ours.get(k) != theirs.get(k)]


def pack_episodes(episodes: list[dict], session: str, sender: str = "", seq: int = 0) -> Message:
    """Episode dicts (the streaming collector's) -> one ``episodes`` message."""
    lengths = np.array([e["length"] for e in episodes], np.int32)
    arrays = {k: np.concatenate([e[k] for e in episodes]) for k in ROW_ARRAYS + STEP_ARRAYS}
    arrays["version"] = arrays["version"].astype(np.int64, copy=False)
    arrays["epsilon"] = arrays["epsilon"].astype(np.float32, copy=False)
    arrays["actions"] = arrays["actions"].astype(np.int64, copy=False)
    arrays["lengths"] = lengths
    arrays["won"] = np.array([e["won"] for e in episodes], bool)
    arrays["noise"] = np.array([e.get("noise", 0) for e in episodes], np.int64)
    return make(EPISODES, sender=sender, seq=seq, arrays=arrays, session=session)


def _expect(name: str, arr: np.ndarray, shape: tuple[int, ...]) -> None:
    if arr.shape != shape:
        raise WireError("shape", f"{name} has shape {list(arr.shape)}, expected {list(shape)}")


def _check_shapes(a: dict[str, np.ndarray], spec: dict, max_episodes: int) -> tuple[int, int]:
    lengths = a["lengths"]
    k = lengths.shape[0]
    if not 1 <= k <= max_episodes:
        raise WireError("shape", f"{k} episodes in one message (allowed 1..{max_episodes})")
    if lengths.min() < 1 or lengths.max() > spec["episode_limit"]:
        raise WireError("values", f"episode lengths must be in 1..{spec['episode_limit']}")
    steps = int(lengths.sum(dtype=np.int64))
    rows = steps + k
    n, o, s, u = spec["n_agents"], spec["obs_shape"], spec["state_shape"], spec["n_actions"]
    for name, shape in (
        ("obs", (rows, n, o)),
        ("state", (rows, s)),
        ("avail", (rows, n, u)),
        ("actions", (rows, n)),
        ("probs", (rows, n)),
        ("version", (rows,)),
        ("epsilon", (rows,)),
        ("reward", (steps,)),
        ("terminated", (steps,)),
        ("truncated", (steps,)),
        ("won", (k,)),
        ("noise", (k,)),
    ):
        _expect(name, a[name], shape)
    return steps, rows


def _check_values(a: dict[str, np.ndarray], spec: dict, lengths: np.ndarray, current_version: int) -> None:
    for name in ("obs", "state", "reward"):
        if not np.isfinite(a[name]).all():
            raise WireError("values", f"{name} holds non-finite values")
    actions, avail = a["actions"], a["avail"]
    if actions.min() < 0 or actions.max() >= spec["n_actions"]:
        raise WireError("values", f"actions outside 0..{spec['n_actions'] - 1}")
    if not avail.any(axis=-1).all():
        raise WireError("values", "a row has no available action")
    if not np.take_along_axis(avail, actions[..., None], axis=-1).all():
        raise WireError("values", "an action was not available where it was taken")
    probs, eps = a["probs"], a["epsilon"]
    if not ((probs > 0) & (probs <= 1)).all():
        raise WireError("values", "behaviour probabilities outside (0, 1]")
    if not ((eps >= 0) & (eps <= 1)).all():
        raise WireError("values", "epsilon outside [0, 1]")
    if a["noise"].min() < 0 or a["noise"].max() >= max(1, spec.get("noise_dim", 0)):
        raise WireError("values", f"latent z outside 0..{max(1, spec.get('noise_dim', 0)) - 1}")
    if a["version"].min() < 0 or a["version"].max() > current_version:
        raise WireError("values", f"policy versions outside 0..{current_version}")
    ends = np.cumsum(lengths) - 1  # index of each episode's last step
    done = a["terminated"] | a["truncated"]
    if not done[ends].all() or int(done.sum()) != len(lengths):
        raise WireError("values", "each episode must end exactly at its last step")


def unpack_episodes(msg: Message, spec: dict, current_version: int, max_episodes: int = 256) -> list[dict]:
    """Validated episodes as dicts of views: ROW_ARRAYS (L+1 rows), STEP_ARRAYS (L), length, return, won."""
    a = msg.arrays
    lengths = a["lengths"].astype(np.int64)
    steps, rows = _check_shapes(a, spec, max_episodes)
    _check_values(a, spec, lengths, current_version)
    row_starts = np.concatenate([[0], np.cumsum(lengths + 1)[:-1]])
    step_starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    returns = np.add.reduceat(a["reward"].astype(np.float64), step_starts)
    episodes = []
    for j, (r0, s0, length) in enumerate(zip(row_starts.tolist(), step_starts.tolist(), lengths.tolist(), strict=True)):
        episode = {k: a[k][r0 : r0 + length + 1] for k in ROW_ARRAYS}
        episode.update({k: a[k][s0 : s0 + length] for k in STEP_ARRAYS})
        episode.update({"length": length, "return": float(returns[j]), "won": bool(a["won"][j])})
        episode["noise"] = int(a["noise"][j])
        episodes.append(episode)
    return episodes
