"""B copies of a single-episode env behind the batched MultiAgentEnv protocol.

The adapters (gymnasium, PettingZoo, SMAC-API) each wrap *one* third-party env as an
:class:`EnvCopy` that speaks numpy: ``reset(seed) -> (obs, state, avail)`` and
``step(actions) -> (obs, state, avail, outcome)``. :class:`BatchedCopies` runs B of
them, either in this process (``vector=sync``) or spread over worker processes that
step in parallel (``vector=subprocess``), and adds what the protocol promises:

* copy i's k-th episode is reset with a seed drawn from (seed + i, k) only, so a
  copy run alone with seed ``seed + i`` replays copy i of the batch;
* a copy that is done ignores its actions, reports zero reward and keeps its final
  observation until it is reset;
* ``terminated`` and ``truncated`` stay apart; the time limit (``episode_limit``) is
  enforced here, as truncation, whatever the env does.

Worker processes talk over local multiprocessing pipes and exchange numpy arrays and
integers only; a worker that raises or dies is reported with the copy it ran.
"""

from __future__ import annotations

import contextlib
import importlib
import multiprocessing as mp
import os
import traceback
import weakref
from collections.abc import Callable
from typing import Protocol

import numpy as np

from coma_dist.envs.protocol import EnvInfo, StepResult

# outcome vector of one copy's step: the positions of its fields
REWARD, TERMINATED, TRUNCATED, WON, DEAD_ALLIES, DEAD_ENEMIES = range(6)
OUTCOME_SIZE = 6
VECTOR_MODES = ("sync", "subprocess")
REWARD_MODES = ("sum", "mean")
EXTRA = "pip install coma-dist[envs]"


class EnvCopy(Protocol):
    """One env, one episode at a time, numpy in and out (see the module docstring)."""

    def info(self) -> dict: ...  # n_agents, n_actions, obs_shape, state_shape, episode_limit

    def reset(self, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]: ...

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]: ...

    def close(self) -> None: ...


def import_optional(module: str, what: str):
    """Import a third-party package of the ``envs`` extra, or say how to install it."""
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise ImportError(
            f"{what} needs the package {module!r}, which is not installed ({exc}); "
            f"install the optional env packages with `{EXTRA}`"
        ) from exc


def team_reward(rewards, mode: str) -> float:
    """The shared reward of one step: the sum (default) or mean of the agents' rewards."""
    if isinstance(rewards, list | tuple):  # the common case, without an array round trip
        total = float(sum(rewards))
        return total if mode == "sum" else total / max(len(rewards), 1)
    values = np.asarray(rewards, dtype=np.float64).reshape(-1)
    return float(values.sum() if mode == "sum" else values.mean())


def check_choice(key: str, value: str, choices: tuple[str, ...]) -> str:
    if value not in choices:
        raise ValueError(f"env.args.{key} must be one of {', '.join(choices)}, got {value!r}")
    return value


def episode_seed(copy_seed: int, episode: int) -> int:
    """The reset seed of a copy's k-th episode: a function of (seed + i, k) only."""
    return int(np.random.SeedSequence([copy_seed, episode]).generate_state(1, np.uint32)[0])


def outcome(
    reward: float, terminated: bool, truncated: bool, won: bool = False, dead_allies: int = 0, dead_enemies: int = 0
) -> np.ndarray:
    return np.array([reward, terminated, truncated, won, dead_allies, dead_enemies], dtype=np.float64)


# ------------------------------------------------------------------ runners


def _stack(parts: list[tuple]) -> tuple[np.ndarray, ...]:
    return tuple(np.stack(field) for field in zip(*parts, strict=True))


class SyncRunner:
    """All copies in this process, stepped one after the other."""

    def __init__(self, make_copy: Callable[[int], EnvCopy], n_envs: int) -> None:
        self.copies = [make_copy(i) for i in range(n_envs)]

    def info(self) -> dict:
        return self.copies[0].info()

    def reset(self, idx: np.ndarray, seeds: list[int]) -> tuple[np.ndarray, ...]:
        return _stack([self.copies[i].reset(s) for i, s in zip(idx, seeds, strict=True)])

    def step(self, idx: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, ...]:
        return _stack([self.copies[i].step(a) for i, a in zip(idx, actions, strict=True)])

    def close(self) -> None:
        for copy in self.copies:
            copy.close()


def _worker(conn, make_copy: Callable[[int], EnvCopy], first: int, count: int) -> None:
    """A worker process: owns copies first..first+count-1 and answers reset/step/info/close."""
    current, copies = first, []
    try:
        for current in range(first, first + count):
            copies.append(make_copy(current))
        while True:
            cmd, local, payload = conn.recv()
            if cmd == "close":
                break
            if cmd == "info":
                conn.send(("ok", copies[0].info()))
                continue
            parts = []
            for j, item in zip(local, payload, strict=True):
                current = first + int(j)
                parts.append(copies[j].reset(int(item)) if cmd == "reset" else copies[j].step(item))
            conn.send(("ok", _stack(parts)))
    except (EOFError, KeyboardInterrupt):
        return
    except BaseException as exc:  # report any failure of the env code, with the copy that raised it
        conn.send(("error", current, f"{type(exc).__name__}: {exc}\n{traceback.format_exc()}"))
    for copy in copies:
        copy.close()


def _shutdown(conns: list, procs: list) -> None:
    for conn in conns:
        with contextlib.suppress(BrokenPipeError, OSError):
            conn.send(("close", None, None))
    for proc in procs:
        proc.join(timeout=2.0)
        if proc.is_alive():
            proc.terminate()
            proc.join(timeout=1.0)
    for conn in conns:
        conn.close()


class SubprocessRunner:
    """Copies split into contiguous slices over worker processes; a step runs all slices at once."""

    def __init__(self, make_copy: Callable[[int], EnvCopy], n_envs: int, workers: int, label: str) -> None:
        workers = min(n_envs, workers or os.cpu_count() or 1)
        self.label = label
        ctx = mp.get_context("fork" if "fork" in mp.get_all_start_methods() else "spawn")
        bounds = np.linspace(0, n_envs, workers + 1).astype(int)
        self.slices = [(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:], strict=True)]
        self.owner = np.repeat(np.arange(workers), [b - a for a, b in self.slices])
        self.conns, self.procs = [], []
        for first, last in self.slices:
            parent, child = ctx.Pipe()
            proc = ctx.Process(target=_worker, args=(child, make_copy, first, last - first), daemon=True)
            proc.start()
            child.close()
            self.conns.append(parent)
            self.procs.append(proc)
        self._finalizer = weakref.finalize(self, _shutdown, self.conns, self.procs)

    def _receive(self, w: int):
        try:
            reply = self.conns[w].recv()
        except (EOFError, ConnectionResetError, OSError):
            first, last = self.slices[w]
            self.procs[w].join(timeout=1.0)  # reap it, so its exit code is known
            code = self.procs[w].exitcode
            raise RuntimeError(
                f"{self.label}: the worker process running env copies {first}..{last - 1} died (exit code {code})"
            ) from None
        if reply[0] == "error":
            raise RuntimeError(f"{self.label}: env copy {reply[1]} failed in its worker process: {reply[2]}")
        return reply[1]

    def info(self) -> dict:
        self.conns[0].send(("info", None, None))
        return self._receive(0)

    def _call(self, cmd: str, idx: np.ndarray, payload) -> tuple[np.ndarray, ...]:
        busy = []
        for w, (first, _) in enumerate(self.slices):
            mine = np.flatnonzero(self.owner[idx] == w)
            if len(mine):
                self.conns[w].send((cmd, idx[mine] - first, [payload[k] for k in mine]))
                busy.append(w)
        parts = [self._receive(w) for w in busy]  # workers answer in slice order, so idx order is kept
        return tuple(np.concatenate(field) for field in zip(*parts, strict=True))

    def reset(self, idx: np.ndarray, seeds: list[int]) -> tuple[np.ndarray, ...]:
        return self._call("reset", idx, seeds)

    def step(self, idx: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, ...]:
        return self._call("step", idx, actions)

    def close(self) -> None:
        self._finalizer()


# ------------------------------------------------------------------ the batched env


class BatchedCopies:
    """The MultiAgentEnv protocol over B :class:`EnvCopy` objects built by ``make_copy(i)``.

    A third-party env's internal state cannot be saved, so a checkpoint keeps only each copy's
    episode counter (``state_dict``): a resumed run restarts the copies' episodes in progress
    (``resumes_episodes = False`` tells the trainer) and seeds them as the next episodes.
    """

    resumes_episodes = False

    def __init__(
        self,
        make_copy: Callable[[int], EnvCopy],
        n_envs: int,
        seed: int,
        label: str,
        vector: str = "sync",
        workers: int = 0,
    ) -> None:
        check_choice("vector", vector, VECTOR_MODES)
        if n_envs < 1:
            raise ValueError(f"n_envs must be >= 1, got {n_envs}")
        self.n_envs, self.seed, self.label = n_envs, seed, label
        self.runner = (
            SyncRunner(make_copy, n_envs) if vector == "sync" else SubprocessRunner(make_copy, n_envs, workers, label)
        )
        info = self.runner.info()
        self.n_agents, self.n_actions = int(info["n_agents"]), int(info["n_actions"])
        self.obs_shape, self.state_shape = int(info["obs_shape"]), int(info["state_shape"])
        self.episode_limit = int(info["episode_limit"])
        b, n = n_envs, self.n_agents
        self.obs = np.zeros((b, n, self.obs_shape), np.float32)
        self.state = np.zeros((b, self.state_shape), np.float32)
        self.avail = np.ones((b, n, self.n_actions), bool)
        self.done = np.ones(b, bool)  # no episode yet: step() is a no-op until reset()
        self.t = np.zeros(b, np.int64)
        self.episode_index = np.zeros(b, np.int64)

    def get_env_info(self) -> EnvInfo:
        return EnvInfo(
            n_agents=self.n_agents,
            n_actions=self.n_actions,
            obs_shape=self.obs_shape,
            state_shape=self.state_shape,
            episode_limit=self.episode_limit,
            n_envs=self.n_envs,
        )

    def reset(self, env_mask: np.ndarray | None = None) -> None:
        mask = np.ones(self.n_envs, bool) if env_mask is None else np.asarray(env_mask, bool)
        idx = np.flatnonzero(mask)
        if not len(idx):
            return
        seeds = [episode_seed(self.seed + int(i), int(self.episode_index[i])) for i in idx]
        self.obs[idx], self.state[idx], self.avail[idx] = self.runner.reset(idx, seeds)
        self.episode_index[idx] += 1
        self.t[idx], self.done[idx] = 0, False

    def step(self, actions: np.ndarray) -> StepResult:
        actions = np.asarray(actions)
        if actions.shape != (self.n_envs, self.n_agents):
            raise ValueError(f"{self.label}: actions must be [{self.n_envs}, {self.n_agents}], got {actions.shape}")
        active = ~self.done
        idx = np.flatnonzero(active)
        res = np.zeros((self.n_envs, OUTCOME_SIZE), np.float64)
        if len(idx):
            obs, state, avail, res[idx] = self.runner.step(idx, actions[idx].astype(np.int64))
            self.obs[idx], self.state[idx], self.avail[idx] = obs, state, avail
        self.t += active
        terminated = active & (res[:, TERMINATED] > 0)
        truncated = active & ~terminated & ((res[:, TRUNCATED] > 0) | (self.t >= self.episode_limit))
        self.done |= terminated | truncated
        return StepResult(
            reward=res[:, REWARD].astype(np.float32),
            terminated=terminated,
            truncated=truncated,
            battle_won=active & (res[:, WON] > 0),
            dead_allies=res[:, DEAD_ALLIES].astype(np.int64),
            dead_enemies=res[:, DEAD_ENEMIES].astype(np.int64),
            active=active,
        )

    def state_dict(self) -> dict:
        import torch  # here, not at the top: the subprocess workers import this module and need no torch

        return {"episode_index": torch.from_numpy(self.episode_index.copy())}

    def load_state_dict(self, saved: dict) -> None:
        if "episode_index" in saved:  # checkpoints written before the counters were saved hold nothing
            index = saved["episode_index"].numpy()
            if index.shape != self.episode_index.shape:
                raise ValueError(
                    f"{self.label}: the checkpoint holds {index.size} env copies, this run has "
                    f"{self.n_envs} (env.n_envs must match to resume)"
                )
            self.episode_index[:] = index
        self.done[:] = True  # the copies' episodes in progress are gone: reset() starts the next ones

    def get_obs(self) -> np.ndarray:
        return self.obs.copy()

    def get_state(self) -> np.ndarray:
        return self.state.copy()

    def get_avail_actions(self) -> np.ndarray:
        return self.avail.copy()

    def close(self) -> None:
        self.runner.close()
