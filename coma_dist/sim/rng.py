"""Counter-based random numbers: a splitmix64 hash of (seed, episode, slot, purpose).

A stateful generator shared by the batch would make battle i's randomness depend on
how many battles sit beside it. Hashing the counters instead makes every number a
pure function of its battle's own seed and episode index, so battle i of a batch
replays exactly when run alone with seed + i, whatever the batch size.
"""

from __future__ import annotations

import numpy as np

GOLDEN = np.uint64(0x9E3779B97F4A7C15)  # splitmix64's constants (kernels.py mixes with them too)
M1 = np.uint64(0xBF58476D1CE4E5B9)
M2 = np.uint64(0x94D049BB133111EB)

# purposes (one stream each)
SPAWN_X = 1
SPAWN_Y = 2
LOOP_TIES = 3  # order of attacks that fall in the same game loop


def splitmix64(x: np.ndarray) -> np.ndarray:
    """The splitmix64 finaliser, elementwise over uint64 (wrapping arithmetic)."""
    with np.errstate(over="ignore"):
        z = x + GOLDEN
        z = (z ^ (z >> np.uint64(30))) * M1
        z = (z ^ (z >> np.uint64(27))) * M2
        return z ^ (z >> np.uint64(31))


def hash_counters(seed: np.ndarray, episode: np.ndarray, slot: np.ndarray, purpose: int) -> np.ndarray:
    """uint64 hash of the broadcast counters; each is folded in through its own splitmix round."""
    with np.errstate(over="ignore"):
        h = splitmix64(np.asarray(seed).astype(np.uint64))
        h = splitmix64(h ^ np.asarray(episode).astype(np.uint64))
        h = splitmix64(h ^ np.asarray(slot).astype(np.uint64))
        return splitmix64(h ^ np.uint64(purpose))


def uniform(seed: np.ndarray, episode: np.ndarray, slot: np.ndarray, purpose: int) -> np.ndarray:
    """Uniform float32 in [0, 1) per broadcast (seed, episode, slot) for one purpose."""
    bits = hash_counters(seed, episode, slot, purpose) >> np.uint64(40)  # top 24 bits
    return (bits.astype(np.float32) * np.float32(1.0 / (1 << 24))).astype(np.float32)


def _mix_inplace(z: np.ndarray) -> np.ndarray:
    """:func:`splitmix64` on a uint64 array, in place (array arithmetic wraps silently: no errstate needed)."""
    z += GOLDEN
    z ^= z >> np.uint64(30)
    z *= M1
    z ^= z >> np.uint64(27)
    z *= M2
    z ^= z >> np.uint64(31)
    return z


def step_bits(seed: np.ndarray, episode: np.ndarray, step: np.ndarray, n_slots: int, purpose: int) -> np.ndarray:
    """[B, n_slots] uint64 hash of (seed, episode, step, slot, purpose): one hash per battle, one round per slot.

    The same bits as :func:`hash_counters` folding (seed, episode, step, purpose) and then the slot,
    computed in place on [B] arrays (it runs every step, where call count dominates).
    """
    h = _mix_inplace(np.asarray(seed).astype(np.uint64).reshape(-1))
    h ^= np.asarray(episode).astype(np.uint64).reshape(-1)
    h = _mix_inplace(h)
    h ^= np.asarray(step).astype(np.uint64).reshape(-1)
    h = _mix_inplace(h)
    h ^= np.uint64(purpose)
    h = _mix_inplace(h)
    return _mix_inplace(h[:, None] ^ np.arange(n_slots, dtype=np.uint64))
