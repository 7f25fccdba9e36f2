"""A rollout worker's CPU per env step outside the env, at B=8 and B=32 battles (issue 22).

    .venv/bin/python bench/worker_overhead.py                       # B = 8 and 32, 3 rounds of ~2 s
    .venv/bin/python bench/worker_overhead.py --compare /tmp/base   # also another tree, alternating rounds

In one process with one torch thread: the 3m simulator (``make_env``, the config's env with
``n_envs=B``) behind a thin timing proxy, the worker's inference actor (``workers/rollout.py::Rollout.build``)
and a ``StreamingCollector(batch_episodes=1)`` stepped with epsilon 0.5; finished episodes go through
``pack_episodes`` + ``encode`` in messages of 4 as the worker sends them. The CPU time
(``time.process_time``) of every env call (step, get_obs, get_state, get_avail_actions, reset) is the
env's; the rest of ``collector.step`` (acting, buffer writes, episode extraction) is the collector's.
Reported per B, medians over the rounds: wall microseconds per batched step and CPU microseconds per
env step in the env, in the collector, in pack+encode, and outside the env in all. The ratio of the
outside-the-env figures B=8 / B=32 (the inline trainer's 32 battles) is the one issue 22 wants <= 2.

With ``--compare TREE`` every round also runs this script in a subprocess with ``PYTHONPATH=TREE``
(e.g. a ``git worktree`` of the base commit), alternating which tree goes first, so a busy spell of
a shared machine hits both.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import torch

from coma_dist.config import Config
from coma_dist.envs.factory import make_env
from coma_dist.nn.inputs import make_actor
from coma_dist.train.streaming import StreamingCollector
from coma_dist.wire.codec import encode
from coma_dist.wire.episodes import pack_episodes

ROOT = Path(__file__).resolve().parents[1]
EPISODES_PER_MESSAGE = 4
EPSILON = 0.5


class TimedEnv:
    """The env with the CPU seconds of its protocol calls summed in ``cpu`` (everything else passes through)."""

    def __init__(self, env) -> None:
        self._env, self.cpu = env, 0.0

    def __getattr__(self, name: str):
        return getattr(self._env, name)

    def _timed(self, name: str, *args, **kwargs):
        t0 = time.process_time()
        out = getattr(self._env, name)(*args, **kwargs)
        self.cpu += time.process_time() - t0
        return out

    def step(self, actions):
        return self._timed("step", actions)

    def reset(self, *args, **kwargs):
        return self._timed("reset", *args, **kwargs)

    def get_obs(self):
        return self._timed("get_obs")

    def get_state(self):
        return self._timed("get_state")

    def get_avail_actions(self):
        return self._timed("get_avail_actions")


def build(n_envs: int, seed: int) -> tuple[StreamingCollector, TimedEnv]:
    """The worker's collector (``workers/rollout.py::Rollout.build``) over a timed env of ``n_envs`` battles."""
    cfg = Config()
    env = TimedEnv(make_env(cfg.env, seed=seed, n_envs=n_envs))
    info = env.get_env_info()
    torch.manual_seed(seed)
    actor = make_actor(info, cfg.actor)
    actor.eval().requires_grad_(False)
    collector = StreamingCollector(
        env, actor, cfg.actor, info, torch.device("cpu"), torch.Generator().manual_seed(seed), batch_episodes=1
    )
    return collector, env


def measure(collector: StreamingCollector, env: TimedEnv, seconds: float) -> dict:
    """Step for about ``seconds`` of wall time; per-step and per-env-step costs."""
    env.cpu = step_cpu = pack_cpu = 0.0
    steps = env_steps = 0
    wall0 = time.perf_counter()
    while time.perf_counter() - wall0 < seconds:
        for _ in range(50):
            t0 = time.process_time()
            env_steps += collector.step(EPSILON)
            t1 = time.process_time()
            while len(collector.finished) >= EPISODES_PER_MESSAGE:
                episodes = collector.pop_finished(EPISODES_PER_MESSAGE)
                encode(pack_episodes(episodes, session="0" * 16, sender="w0", seq=steps))
            step_cpu += t1 - t0
            pack_cpu += time.process_time() - t1
        steps += 50
    wall = time.perf_counter() - wall0
    collect = (step_cpu - env.cpu) / env_steps * 1e6
    pack = pack_cpu / env_steps * 1e6
    return {
        "us_per_batched_step": wall / steps * 1e6,
        "env_us": env.cpu / env_steps * 1e6,
        "collect_us": collect,
        "pack_us": pack,
        "outside_us": collect + pack,
        "env_steps": env_steps,
    }


def run_rounds(sizes: list[int], rounds: int, seconds: float, seed: int) -> dict[int, list[dict]]:
    collectors = {b: build(b, seed) for b in sizes}
    for collector, env in collectors.values():  # warm-up: first resets, allocator, torch's dispatch caches
        measure(collector, env, 0.3)
    results: dict[int, list[dict]] = {b: [] for b in sizes}
    for r in range(rounds):
        for b in sizes if r % 2 == 0 else sizes[::-1]:
            results[b].append(measure(*collectors[b], seconds))
    return results


def medians(results: dict[int, list[dict]]) -> dict[int, dict]:
    return {b: {k: statistics.median(run[k] for run in runs) for k in runs[0]} for b, runs in results.items()}


def child(tree: str, args: argparse.Namespace) -> dict[int, dict]:
    """One round of this script against ``tree``'s modules, in a fresh process."""
    cmd = [
        sys.executable,
        __file__,
        "--rounds",
        "1",
        "--seconds",
        str(args.seconds),
        "--seed",
        str(args.seed),
        "--sizes",
        *map(str, args.sizes),
        "--json",
    ]
    env = {**os.environ, "PYTHONPATH": tree, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    out = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=tree)
    if out.returncode != 0:
        raise SystemExit(f"{tree}: failed:\n{out.stderr[-2000:]}")
    report = json.loads(out.stdout.strip().splitlines()[-1])
    if not Path(report["coma_dist"]).resolve().is_relative_to(Path(tree).resolve()):
        raise SystemExit(f"{tree}: coma_dist came from {report['coma_dist']}")
    return {int(b): runs[0] for b, runs in report["runs"].items()}


def table(name: str, med: dict[int, dict], sizes: list[int]) -> None:
    print(
        f"{name}: {'B':>3} {'us/batched step':>16} {'env us/step':>12} {'collect us':>11} {'pack us':>8} "
        f"{'outside us':>11}"
    )
    for b in sizes:
        m = med[b]
        print(
            f"{'':{len(name)}}  {b:>3} {m['us_per_batched_step']:>16.1f} {m['env_us']:>12.1f} "
            f"{m['collect_us']:>11.2f} {m['pack_us']:>8.2f} {m['outside_us']:>11.2f}"
        )
    if 8 in med and 32 in med:
        ratio = med[8]["outside_us"] / med[32]["outside_us"]
        print(f"{'':{len(name)}}  outside the env, B=8 / B=32: {ratio:.2f} (target <= 2)")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[8, 32], help="battles per worker to measure")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--seconds", type=float, default=2.0, help="wall seconds per size per round")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--compare", metavar="TREE", help="also measure TREE's modules (alternating rounds)")
    ap.add_argument("--json", action="store_true", help="one JSON line with every round")
    args = ap.parse_args()
    torch.set_num_threads(1)
    if args.compare:
        runs: dict[str, dict[int, list[dict]]] = {
            "base": {b: [] for b in args.sizes},
            "this": {b: [] for b in args.sizes},
        }
        trees = {"base": str(Path(args.compare).resolve()), "this": str(ROOT)}
        for r in range(args.rounds):
            for name in ("base", "this") if r % 2 == 0 else ("this", "base"):
                for b, res in child(trees[name], args).items():
                    runs[name][b].append(res)
        med = {name: medians(res) for name, res in runs.items()}
        for name in ("base", "this"):
            table(name, med[name], args.sizes)
        for b in args.sizes:
            print(f"B={b}: outside the env this/base {med['this'][b]['outside_us'] / med['base'][b]['outside_us']:.2f}")
        return 0
    import coma_dist

    results = run_rounds(args.sizes, args.rounds, args.seconds, args.seed)
    if args.json:
        print(json.dumps({"coma_dist": coma_dist.__file__, "runs": results}))
        return 0
    table("this", medians(results), args.sizes)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
