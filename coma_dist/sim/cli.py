"""``coma sim ...``: look at, play, time and draw the simulator without training anything.

The top-level ``coma`` parser (``coma_dist/cli.py``) calls :func:`add_sim_commands` and hands
``args.command == "sim"`` to :func:`run_sim`. Every subcommand takes ``--json`` and then prints
exactly one JSON object on stdout, so scripts and tests can read the figures without parsing
prose. Unknown map or policy names exit with code 2 and a message listing the valid names.

:func:`time_steps` is the one timing loop shared by ``coma sim bench`` and ``bench/sim_speed.py``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

FEATURE_PHASES = ("obs", "state", "avail")
SUBCOMMANDS = ("info", "play", "bench", "render", "maps")


# -- timing -----------------------------------------------------------------------------------------


@dataclass
class StepTiming:
    """Seconds spent over ``steps`` batched steps; ``phases`` covers only the timed env work."""

    map_name: str
    n_envs: int
    n_agents: int
    steps: int
    phases: dict[str, float]  # engine phases, 'step_other' (step overhead), obs, state, avail
    policy_s: float  # choosing actions (excluded from the rates)
    reset_s: float  # reset(env_mask=done) of finished battles (excluded from the rates)
    episodes: int  # battles that finished during the timed steps
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def env_s(self) -> float:
        return sum(self.phases.values())

    @property
    def env_steps_per_s(self) -> float:
        return self.n_envs * self.steps / max(self.env_s, 1e-12)

    @property
    def agent_steps_per_s(self) -> float:
        return self.env_steps_per_s * self.n_agents

    @property
    def step_us(self) -> float:
        """Microseconds per batched step (all B battles)."""
        return 1e6 * self.env_s / max(self.steps, 1)

    def phase_pct(self) -> dict[str, float]:
        total = max(self.env_s, 1e-12)
        return {k: 100.0 * v / total for k, v in self.phases.items()}

    def as_dict(self) -> dict[str, Any]:
        return {
            "map": self.map_name,
            "n_envs": self.n_envs,
            "n_agents": self.n_agents,
            "steps": self.steps,
            "env_steps_per_s": self.env_steps_per_s,
            "agent_steps_per_s": self.agent_steps_per_s,
            "step_us": self.step_us,
            "env_s": self.env_s,
            "policy_s": self.policy_s,
            "reset_s": self.reset_s,
            "episodes": self.episodes,
            "phases_s": dict(self.phases),
            "phases_pct": self.phase_pct(),
            **self.extra,
        }


def time_steps(sim: Any, choose: Callable[[np.ndarray], np.ndarray], steps: int, warmup: int = 3) -> StepTiming:
    """Time ``steps`` batched steps of ``sim``, split by phase.

    ``choose(avail) -> actions [B, n_agents]`` gets the availability mask built (and timed) after
    the previous step, so a rollout's real feature work is measured once per step and the
    policy's own time is reported apart. Finished battles are restarted with
    ``reset(env_mask=done)`` as a rollout would, timed apart as well.
    """
    clock = time.perf_counter
    phases = dict.fromkeys((*sim.PHASES, "step_other", *FEATURE_PHASES), 0.0)
    totals = {"policy": 0.0, "reset": 0.0, "episodes": 0}
    sim.reset()
    avail = sim.get_avail_actions()

    def one_step(record: bool) -> None:
        nonlocal avail
        engine: dict[str, float] = {}
        t0 = clock()
        actions = choose(avail)
        t1 = clock()
        sim.step(actions, timings=engine)
        t2 = clock()
        done = np.asarray(sim.state.done).copy()
        if done.any():
            sim.reset(env_mask=done)
        t3 = clock()
        sim.get_obs()
        t4 = clock()
        sim.get_state()
        t5 = clock()
        avail = sim.get_avail_actions()
        t6 = clock()
        if not record:
            return
        for name, seconds in engine.items():
            phases[name] = phases.get(name, 0.0) + seconds
        phases["step_other"] += (t2 - t1) - sum(engine.values())
        phases["obs"] += t4 - t3
        phases["state"] += t5 - t4
        phases["avail"] += t6 - t5
        totals["policy"] += t1 - t0
        totals["reset"] += t3 - t2
        totals["episodes"] += int(done.sum())

    for _ in range(warmup):
        one_step(record=False)
    for _ in range(steps):
        one_step(record=True)
    phases["step_other"] = max(phases["step_other"], 0.0)
    return StepTiming(
        map_name=str(getattr(sim.scenario, "name", "")),
        n_envs=int(sim.n_envs),
        n_agents=int(sim.n_agents),
        steps=steps,
        phases=phases,
        policy_s=totals["policy"],
        reset_s=totals["reset"],
        episodes=int(totals["episodes"]),
    )


def random_valid_chooser(seed: int = 0) -> Callable[[np.ndarray], np.ndarray]:
    """Uniform random available actions from a mask, cheap enough not to dominate a benchmark."""
    rng = np.random.default_rng(seed)

    def choose(avail: np.ndarray) -> np.ndarray:
        scores = rng.random(avail.shape, dtype=np.float32) + avail  # available actions score in [1, 2)
        return scores.argmax(axis=-1).astype(np.int64)

    return choose


# -- playing ----------------------------------------------------------------------------------------


def play_episodes(sim: Any, policy: Callable[[Any], np.ndarray], episodes: int) -> dict[str, float]:
    """Run ceil(episodes / B) rounds of B battles and count exactly ``episodes`` of them."""
    wins: list[np.ndarray] = []
    returns: list[np.ndarray] = []
    lengths: list[np.ndarray] = []
    max_steps = int(sim.episode_limit) + 5  # a battle that outlives its limit is an engine bug
    for _ in range(math.ceil(episodes / sim.n_envs)):
        sim.reset()
        ret = np.zeros(sim.n_envs, np.float64)
        length = np.zeros(sim.n_envs, np.int64)
        won = np.zeros(sim.n_envs, bool)
        for _ in range(max_steps):
            if np.all(sim.state.done):
                break
            result = sim.step(policy(sim))
            ret += np.where(result.active, result.reward, 0.0)
            length += np.asarray(result.active, np.int64)
            won |= np.asarray(result.battle_won, bool) & np.asarray(result.active, bool)
        else:
            raise RuntimeError(f"battles still running after {max_steps} steps (episode limit ignored?)")
        wins.append(won)
        returns.append(ret)
        lengths.append(length)
    won_all, ret_all, len_all = (np.concatenate(x)[:episodes] for x in (wins, returns, lengths))
    return {
        "episodes": episodes,
        "win_rate": float(won_all.mean()),
        "mean_return": float(ret_all.mean()),
        "mean_length": float(len_all.mean()),
    }


# -- parser -----------------------------------------------------------------------------------------


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text}")
    return value


def add_sim_commands(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register ``sim`` and its subcommands on the top-level ``coma`` subparsers."""
    sim = subparsers.add_parser("sim", help="inspect, play, benchmark and render the simulator")
    sub = sim.add_subparsers(dest="sim_command", metavar="{" + ",".join(SUBCOMMANDS) + "}")
    sub.required = True

    def command(name: str, help_text: str, takes_map: bool = True) -> argparse.ArgumentParser:
        p = sub.add_parser(name, help=help_text, description=help_text)
        if takes_map:
            p.add_argument("map", help="map name (see: coma sim maps)")
            p.add_argument(
                "--set", dest="options", action="append", default=[], metavar="KEY=VALUE",
                help="simulator option (repeatable), e.g. --set spawn_jitter=1.0",
            )  # fmt: skip
        p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
        return p

    command("info", "sizes of a map: agents, actions, obs/state shapes, episode limit")
    p = command("play", "play episodes with a scripted policy; win rate, return, length")
    p.add_argument(
        "--policy", default="random",
        help="policy name (random, attack_nearest, focus_fire, alternate), or rnn:PATH[?greedy=0|1&epsilon=E"
             "&last_action=0|1&agent_id=0|1] to replay a pymarl / MARL-Algorithms RNN agent file",
    )  # fmt: skip
    p.add_argument("--episodes", type=_positive_int, default=32)
    p.add_argument("--envs", type=_positive_int, default=32, help="battles per batch")
    p.add_argument("--seed", type=int, default=0)
    p = command("bench", "time batched steps, split by phase")
    p.add_argument("--envs", type=_positive_int, default=64)
    p.add_argument("--steps", type=_positive_int, default=200)
    p.add_argument("--policy", default="random")
    p.add_argument("--seed", type=int, default=0)
    p = command("render", "record one battle and write it as an animated GIF")
    p.add_argument("--policy", default="focus_fire")
    p.add_argument("--out", required=True, help="output .gif path")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--max-steps", type=_positive_int, default=None)
    p.add_argument("--scale", type=_positive_int, default=24, help="pixels per map unit")
    p.add_argument("--fps", type=float, default=4.0)
    p.add_argument("--full-map", action="store_true", help="draw the whole map, not just where units go")
    command("maps", "list the registered maps", takes_map=False)
    return sim


# -- commands ---------------------------------------------------------------------------------------


class _UsageError(Exception):
    """A bad name on the command line: printed on stderr, exit code 2."""


def _parse_options(pairs: list[str]) -> dict[str, Any]:
    """``KEY=VALUE`` strings to simulator options; values are read as YAML scalars (1.0, true, noop)."""
    import yaml

    out: dict[str, Any] = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key:
            raise _UsageError(f"--set expects KEY=VALUE, got {pair!r}")
        out[key.strip()] = yaml.safe_load(value)
    return out


def _make_sim(args: argparse.Namespace, n_envs: int = 1, seed: int = 0) -> Any:
    from coma_dist.sim.engine import BatchedSim
    from coma_dist.sim.maps import get_scenario

    scenario = get_scenario(args.map)  # an unknown name raises UnknownNameError, listing the valid ones
    try:
        return BatchedSim(scenario, n_envs=n_envs, seed=seed, **_parse_options(args.options))
    except ValueError as exc:  # an unknown option name or a bad option value
        raise _UsageError(str(exc)) from None


def _make_policy(args: argparse.Namespace, sim: Any) -> Callable[[Any], np.ndarray]:
    from coma_dist.policies.rnn_agent import AgentFileError
    from coma_dist.policies.scripted import make_policy

    try:
        return make_policy(args.policy, sim, args.seed)  # an unknown name raises UnknownNameError
    except AgentFileError as exc:  # rnn:PATH that does not fit the map or its input layout
        raise _UsageError(str(exc)) from None


def _cmd_info(args: argparse.Namespace) -> dict[str, Any]:
    sim = _make_sim(args)
    info = dict(sim.get_env_info())
    info.pop("n_envs", None)
    return {"map": args.map, "n_enemies": int(sim.n_enemies), **{k: int(v) for k, v in info.items()}}


def _cmd_play(args: argparse.Namespace) -> dict[str, Any]:
    sim = _make_sim(args, n_envs=min(args.envs, args.episodes), seed=args.seed)
    policy = _make_policy(args, sim)
    start = time.perf_counter()
    stats = play_episodes(sim, policy, args.episodes)
    agent = {"agent": policy.describe()} if hasattr(policy, "describe") else {}  # rnn:PATH: the file's layout
    return {
        "map": args.map,
        "policy": args.policy,
        **agent,
        "n_envs": sim.n_envs,
        "seed": args.seed,
        "options": _parse_options(args.options),
        **stats,
        "wall_s": time.perf_counter() - start,
    }


def _cmd_bench(args: argparse.Namespace) -> dict[str, Any]:
    sim = _make_sim(args, n_envs=args.envs, seed=args.seed)
    policy = _make_policy(args, sim)
    timing = time_steps(sim, lambda _avail: policy(sim), args.steps)
    return {"policy": args.policy, "options": _parse_options(args.options), **timing.as_dict()}


def _cmd_render(args: argparse.Namespace) -> dict[str, Any]:
    from coma_dist.sim.render import record_episode

    sim = _make_sim(args, n_envs=1, seed=args.seed)
    policy = _make_policy(args, sim)
    replay = record_episode(sim, policy, battle=0, max_steps=args.max_steps)
    path = replay.save_gif(args.out, scale=args.scale, fps=args.fps, crop=not args.full_map)
    return {
        "map": args.map,
        "policy": args.policy,
        "out": str(path),
        "frames": replay.n_frames,
        "steps": replay.n_frames - 1,
        "outcome": replay.outcome,
        "return": replay.episode_return,
    }


def _cmd_maps(args: argparse.Namespace) -> dict[str, Any]:
    from coma_dist.sim.maps import get_scenario, list_maps

    rows = []
    for name in list_maps():
        scenario = get_scenario(name)
        roster = {"allies": dict(Counter(scenario.ally_units)), "enemies": dict(Counter(scenario.enemy_units))}
        rows.append(
            {
                "name": name,
                "n_agents": int(scenario.n_agents),
                "n_enemies": int(scenario.n_enemies),
                "episode_limit": int(scenario.episode_limit),
                "unit_set": str(scenario.roster),
                "roster": roster,  # unit counts per side, in slot order
            }
        )
    return {"maps": rows}


def _print_human(command: str, result: dict[str, Any]) -> None:
    if command == "maps":
        print(f"{'map':<20} {'agents':>6} {'enemies':>7} {'limit':>5}  roster")
        for row in result["maps"]:
            roster = " vs ".join(
                ", ".join(f"{n} {u}" for u, n in row["roster"][side].items()) for side in ("allies", "enemies")
            )
            print(f"{row['name']:<20} {row['n_agents']:>6} {row['n_enemies']:>7} {row['episode_limit']:>5}  {roster}")
        return
    if command == "bench":
        result = dict(result)
        seconds, pct = result.pop("phases_s"), result.pop("phases_pct")
        _print_human("info", result)
        print(f"{'phase':<12} {'us/step':>10} {'%':>6}")
        for name, sec in seconds.items():
            print(f"{name:<12} {1e6 * sec / result['steps']:>10.1f} {pct[name]:>5.1f}%")
        return
    for key, value in result.items():
        if isinstance(value, dict) and not value:
            print(f"{key}: none")
        elif isinstance(value, dict):
            print(f"{key}:")
            for k, v in value.items():
                print(f"  {k:<12} {v:.6g}" if isinstance(v, float) else f"  {k:<12} {v}")
        else:
            print(f"{key}: {value:.6g}" if isinstance(value, float) else f"{key}: {value}")


COMMANDS: dict[str, Callable[[argparse.Namespace], dict[str, Any]]] = {
    "info": _cmd_info,
    "play": _cmd_play,
    "bench": _cmd_bench,
    "render": _cmd_render,
    "maps": _cmd_maps,
}


def run_sim(args: argparse.Namespace) -> int:
    """Run one ``coma sim`` subcommand; returns the process exit code."""
    from coma_dist.registry import UnknownNameError
    from coma_dist.sim.render import PillowMissingError

    try:
        result = COMMANDS[args.sim_command](args)
    except (_UsageError, UnknownNameError) as exc:
        print(f"coma sim {args.sim_command}: {exc}", file=sys.stderr)
        return 2
    except PillowMissingError as exc:
        print(f"coma sim {args.sim_command}: {exc}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(result, sort_keys=False))
    else:
        _print_human(args.sim_command, result)
    return 0
