"""A step that waits, as a game process does: a fixed or random delay around any env.

StarCraft II (and most real game binaries) takes milliseconds per step in another
process, so a rollout worker spends most of its wall time waiting, not computing.
Our simulator steps a batch in microseconds, which hides the plumbing: a scale-out
measurement on a few cores would only show the CPU. ``env.latency_ms`` (and
``env.latency_jitter_ms``, uniform on top) makes every batched ``step`` sleep, so 16
or 32 workers can run on 2 cores and what the curve shows is the service itself.

The wrapper also counts the CPU its inner env uses (``env_cpu_s``), so a worker can
report the CPU it spends per env step *outside* the env: the overhead a real game
process would not hide.
"""

from __future__ import annotations

import time

import numpy as np

from coma_dist.envs.protocol import EnvInfo, StepResult


class LatencyEnv:
    """``env`` with ``latency_ms`` (+ uniform ``[0, jitter_ms)``) of sleep in every batched step."""

    def __init__(self, env, latency_ms: float, jitter_ms: float = 0.0, seed: int = 0) -> None:
        if latency_ms < 0 or jitter_ms < 0:
            raise ValueError(f"env latency must be >= 0 ms, got {latency_ms} (+ jitter {jitter_ms})")
        self.env, self.latency_s, self.jitter_s = env, latency_ms / 1000.0, jitter_ms / 1000.0
        self.n_envs = env.n_envs
        self.rng = np.random.default_rng(seed)
        self.env_cpu_s = 0.0  # CPU seconds spent inside the wrapped env's calls
        self.waited_s = 0.0  # seconds slept

    def __getattr__(self, name: str):  # state_dict, resumes_episodes, ... of the wrapped env
        return getattr(self.env, name)

    def _timed(self, fn, *args):
        start = time.process_time()
        try:
            return fn(*args)
        finally:
            self.env_cpu_s += time.process_time() - start

    def get_env_info(self) -> EnvInfo:
        return self.env.get_env_info()

    def reset(self, env_mask: np.ndarray | None = None) -> None:
        self._timed(self.env.reset, env_mask)

    def step(self, actions: np.ndarray) -> StepResult:
        result = self._timed(self.env.step, actions)
        delay = self.latency_s + (self.rng.uniform(0.0, self.jitter_s) if self.jitter_s else 0.0)
        if delay > 0:
            time.sleep(delay)
            self.waited_s += delay
        return result

    def get_obs(self) -> np.ndarray:
        return self._timed(self.env.get_obs)

    def get_state(self) -> np.ndarray:
        return self._timed(self.env.get_state)

    def get_avail_actions(self) -> np.ndarray:
        return self._timed(self.env.get_avail_actions)
