"""COMA through the third-party env adapters, for a fixed wall budget per task.

    python bench/envs.py [--budget-s 600] [--tasks lbf,rware,spread] [--out runs/bench_envs] [key=value ...]

One torch thread (``torch_threads=1``, OMP_NUM_THREADS=1): on a 2-core machine shared with other
jobs the default of 2 threads oversubscribed the cores (a 60 s run managed 310 env steps/s against
~2,900 with one thread).

Per task (lbforaging Foraging-10x10-3p-3f-v3, rware-tiny-2ag-v2, mpe2 simple_spread_v3), with the
defaults (configs/default.yaml <- configs/algs/coma.yaml <- configs/envs/<family>.yaml):

1. adapter overhead (gymnasium tasks): env steps/s of the sync adapter with B copies against the
   raw env's single-process rate for the same B copies (the same random actions, measured in this
   process, one after the other), and of the subprocess option with 1 and 2 workers;
2. a uniformly random policy's return (over the available actions);
3. COMA trained inline until the budget is spent (the trainer is interrupted by a timer and keeps
   its last parameters), then greedy and sampled return on ``--final-episodes`` fresh episodes;
4. the return curve (evaluations every ``--eval-interval`` training steps; by default spaced so
   that they cost about 10% of the steps) as ``<out>/<task>_curve.png`` and everything in
   ``<out>/envs.json``.

Beside it, the EPyMARL benchmark paper's COMA figure (Papoudakis et al., 2021, NeurIPS Datasets and
Benchmarks, arXiv:2006.07869): see ``PAPER`` below for what is known of it.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from coma_dist.config import EnvConfig, split_overrides  # noqa: E402
from coma_dist.envs.factory import make_env  # noqa: E402
from coma_dist.loader import load_config  # noqa: E402

TASKS = {
    "lbf": {"env.name": "gymnasium", "env.args.id": "Foraging-10x10-3p-3f-v3"},
    "rware": {"env.name": "gymnasium", "env.args.id": "rware-tiny-2ag-v2"},
    "spread": {"env.name": "pettingzoo", "env.args.id": "mpe2.simple_spread_v3"},
}
# The paper's COMA figures could not be retrieved for this bench: the stored copies of the paper that
# the project's search tool reaches hold its abstract only. Its main results table reports, to our
# recollection (unverified), the MAXIMUM evaluation return over training (mean over 5 seeds, 95% CI,
# parameter sharing), with average returns over training in the appendix; team returns are summed
# over agents for LBF and RWARE and for MPE spread. Fill in from arXiv:2006.07869 Table 3 when known.
PAPER: dict[str, float | None] = {"lbf": None, "rware": None, "spread": None}


def random_return(env_cfg: EnvConfig, episodes: int, seed: int) -> float:
    """Mean team return of uniformly random available actions over ``episodes`` episodes."""
    env = make_env(env_cfg, seed=seed, n_envs=min(episodes, 32))
    rng, returns = np.random.default_rng(seed), []
    while len(returns) < episodes:
        env.reset()
        total, live = np.zeros(env.n_envs), np.ones(env.n_envs, bool)
        while live.any():
            avail = env.get_avail_actions()
            probs = avail / avail.sum(-1, keepdims=True)
            actions = (probs.cumsum(-1) > rng.random(probs.shape[:-1])[..., None]).argmax(-1)
            res = env.step(actions)
            total += np.where(live, res.reward, 0.0)
            live &= ~(res.terminated | res.truncated)
        returns.extend(total.tolist())
    return float(np.mean(returns[:episodes]))


def raw_gym_rate(env_id: str, n_copies: int, seconds: float) -> float:
    """Steps/s of n_copies plain gymnasium envs stepped one after the other in this process."""
    import gymnasium as gym

    from coma_dist.envs.gymnasium_env import resolve_id

    resolve_id(gym, env_id)  # imports lbforaging / rware, which register their ids
    envs = [gym.make(env_id, disable_env_checker=True) for _ in range(n_copies)]  # as the adapter makes them
    spaces = [e.action_space for e in envs]
    for i, e in enumerate(envs):
        e.reset(seed=i)
    rng, steps, start = np.random.default_rng(0), 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        for e, space in zip(envs, spaces, strict=True):
            _, _, term, trunc, _ = e.step(tuple(int(rng.integers(s.n)) for s in space))
            steps += 1
            if term or trunc:
                e.reset()
    return steps / (time.perf_counter() - start)


def adapter_rate(env_id: str, n_copies: int, seconds: float, vector: str = "sync", workers: int = 0) -> float:
    """Steps/s of the gymnasium adapter (no output checks) with n_copies copies and random actions."""
    args = {"id": env_id, "vector": vector, "workers": workers}
    env = make_env(EnvConfig(name="gymnasium", n_envs=n_copies, args=args, check="off"), seed=0)
    info = env.get_env_info()
    rng, steps, start = np.random.default_rng(0), 0, time.perf_counter()
    env.reset()
    while time.perf_counter() - start < seconds:
        res = env.step(rng.integers(0, info["n_actions"], (n_copies, info["n_agents"])))
        steps += int(res.active.sum())
        done = res.terminated | res.truncated
        if done.any():
            env.reset(done)
    rate = steps / (time.perf_counter() - start)
    env.close()
    return rate


def overhead(env_id: str, n_copies: int, seconds: float) -> dict:
    raw = raw_gym_rate(env_id, n_copies, seconds)
    sync = adapter_rate(env_id, n_copies, seconds)
    sub = {w: adapter_rate(env_id, n_copies, seconds, "subprocess", w) for w in (1, 2)}
    return {
        "raw_steps_per_s": raw,
        "adapter_steps_per_s": sync,
        "adapter_vs_raw": sync / raw,
        **{f"subprocess_{w}w_steps_per_s": r for w, r in sub.items()},
        **{f"subprocess_{w}w_vs_sync": r / sync for w, r in sub.items()},
    }


@contextlib.contextmanager
def wall_budget(seconds: float):
    """Raise KeyboardInterrupt after ``seconds``: the trainer saves a checkpoint and stops cleanly."""

    def stop(signum, frame):
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGALRM, stop)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


def eval_interval(cfg, share: float = 0.1) -> int:
    """Training steps between evaluations so that they cost about ``share`` of the steps.

    An evaluation plays ``eval.episodes`` episodes per mode (greedy, sampled) of up to the env's
    episode limit: on rware (500-step episodes) a fixed 20k interval spent more steps evaluating
    than training (1,190 training steps/s against the env's 4,950).
    """
    from coma_dist.train.evaluate import evaluation_steps

    env = make_env(cfg.env, seed=cfg.seed, n_envs=1)
    limit = env.get_env_info()["episode_limit"]
    if hasattr(env, "close"):
        env.close()
    return max(10_000, int(evaluation_steps(cfg, limit) / share))


def train_task(task: str, args: argparse.Namespace) -> dict:
    from coma_dist.train.evaluate import evaluate
    from coma_dist.train.inline import InlineTrainer

    base = [f"{k}={v}" for k, v in TASKS[task].items()]
    base += [
        "t_max=1000000000",
        f"eval.episodes={args.eval_episodes}",
        "logging.checkpoint_interval=0",
        "torch_threads=1",
        f"run_dir={args.out}/{task}_{int(time.time())}",
    ]
    interval = args.eval_interval or eval_interval(load_config(None, [*base, *args.overrides]))
    cfg = load_config(None, [*base, f"eval.interval={interval}", *args.overrides])  # the user's overrides win
    trainer = InlineTrainer(cfg, quiet=True)
    with wall_budget(args.budget_s):
        summary = trainer.train()
    final = {
        mode: evaluate(trainer.eval_collector, args.final_episodes, greedy=mode == "greedy")["mean_return"]
        for mode in ("greedy", "sampled")
    }
    curve = [
        (r["t_env"], r.get("greedy_return"), r.get("sampled_return"))
        for r in trainer.run.read_metrics()
        if r.get("kind") == "eval"
    ]
    rand = random_return(cfg.env, args.final_episodes, cfg.seed + 1)
    return {
        "task": task,
        "env": TASKS[task]["env.args.id"],
        "env_steps": summary["env_steps"],
        "wall_s": summary["wall_s"],
        "env_steps_per_s": summary["env_steps_per_s"],
        "final_greedy_return": final["greedy"],
        "final_sampled_return": final["sampled"],
        "random_return": rand,
        "paper_coma_return": PAPER[task],
        "curve": curve,
        "run_dir": summary["run_dir"],
    }


def plot_curve(result: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = [c[0] for c in result["curve"]]
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot(t, [c[1] for c in result["curve"]], label="COMA greedy")
    ax.plot(t, [c[2] for c in result["curve"]], label="COMA sampled")
    ax.axhline(result["random_return"], color="grey", ls="--", label="random policy")
    if result["paper_coma_return"] is not None:
        ax.axhline(result["paper_coma_return"], color="black", ls=":", label="EPyMARL paper COMA")
    ax.set(xlabel="env steps", ylabel="team return", title=f"{result['env']} ({result['wall_s']:.0f} s)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--budget-s", type=float, default=600.0, help="training wall budget per task")
    parser.add_argument("--tasks", default="lbf,rware,spread")
    parser.add_argument(
        "--eval-interval",
        type=int,
        default=0,
        help="training env steps between evaluations; 0: evaluations cost ~10%% of the steps",
    )
    parser.add_argument("--eval-episodes", type=int, default=32)
    parser.add_argument("--final-episodes", type=int, default=128)
    parser.add_argument("--overhead-s", type=float, default=4.0, help="seconds per overhead measurement")
    parser.add_argument("--copies", type=int, default=32, help="B for the overhead measurement")
    parser.add_argument("--out", default="runs/bench_envs")
    parser.add_argument("overrides", nargs="*")
    args, extra = parser.parse_known_args()
    overrides, unknown = split_overrides(extra)
    if unknown:
        parser.error(f"unrecognized arguments: {' '.join(unknown)}")
    args.overrides += overrides
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    results = []
    for task in args.tasks.split(","):
        if task not in TASKS:
            parser.error(f"unknown task {task!r}; valid: {', '.join(TASKS)}")
        result = {}
        if TASKS[task]["env.name"] == "gymnasium":
            result["overhead"] = overhead(TASKS[task]["env.args.id"], args.copies, args.overhead_s)
        result.update(train_task(task, args))
        plot_curve(result, out / f"{task}_curve.png")
        results.append(result)
        print(json.dumps({k: v for k, v in result.items() if k != "curve"}), flush=True)
    (out / "envs.json").write_text(json.dumps(results, indent=1))
    print(
        f"\n{'task':<26}{'steps/s':>9}{'steps':>10}{'greedy':>9}{'sampled':>9}{'random':>9}{'paper':>8}"
        f"{'adapter/raw':>12}{'sub2/sync':>10}"
    )
    for r in results:
        o = r.get("overhead", {})
        paper = "n/a" if r["paper_coma_return"] is None else f"{r['paper_coma_return']:.2f}"
        print(
            f"{r['env']:<26}{r['env_steps_per_s']:>9.0f}{r['env_steps']:>10}{r['final_greedy_return']:>9.3f}"
            f"{r['final_sampled_return']:>9.3f}{r['random_return']:>9.3f}{paper:>8}"
            f"{o.get('adapter_vs_raw', float('nan')):>12.2f}{o.get('subprocess_2w_vs_sync', float('nan')):>10.2f}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
