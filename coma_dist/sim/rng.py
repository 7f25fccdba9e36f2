"""Counter-based random numbers: a splitmix64 hash of (seed, episode, slot, purpose).

A stateful generator shared by the batch would make battle i's randomness depend on
how many battles sit beside it. Hashing the counters instead makes every number a
pure function of its battle's own seed and episode index, so battle i of a batch
replays exactly when run alone with seed + i. Each counter is folded in through its own
splitmix64 round: spawn jitter hashes (seed, episode, slot, purpose) and takes the top 24
bits as a uniform in [0, 1); the same-loop shot order hashes (seed, episode, step, purpose)
and then the slot.
"""

from __future__ import annotations

import numba
import numpy as np

GOLDEN = np.uint64(0x9E3779B97F4A7C15)  # splitmix64's constants
M1 = np.uint64(0xBF58476D1CE4E5B9)
M2 = np.uint64(0x94D049BB133111EB)

# purposes (one stream each)
SPAWN_X = 1
SPAWN_Y = 2
LOOP_TIES = 3  # order of attacks that fall in the same game loop
COOLDOWN_DELAY = 4  # each attack's random extra cooldown (options.cooldown_delay)


@numba.njit(cache=True, nogil=True)
def mix(z):
    """The splitmix64 finaliser on one uint64 (wrapping arithmetic)."""
    z = z + GOLDEN
    z = (z ^ (z >> np.uint64(30))) * M1
    z = (z ^ (z >> np.uint64(27))) * M2
    return z ^ (z >> np.uint64(31))


if numba.config.DISABLE_JIT:  # plain Python: numpy scalars warn on the wraparound the hash relies on
    _mix = mix

    def mix(z):
        with np.errstate(over="ignore"):
            return _mix(z)


@numba.njit(cache=True, nogil=True)
def fold(a, b, c, purpose):
    """The hash of three counters and a purpose, one round each."""
    return mix(mix(mix(mix(np.uint64(a)) ^ np.uint64(b)) ^ np.uint64(c)) ^ np.uint64(purpose))


@numba.njit(cache=True, nogil=True)
def uniform(seed, episode, slot, purpose):
    """float32 in [0, 1) from the top 24 bits of the hash."""
    return np.float32(fold(seed, episode, slot, purpose) >> np.uint64(40)) * np.float32(1.0 / (1 << 24))
