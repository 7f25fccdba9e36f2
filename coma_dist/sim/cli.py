"""``coma sim ...``: look at, play, time and draw the simulator without training anything.

The top-level ``coma`` parser (``coma_dist/cli.py``) calls :func:`add_sim_commands` and hands
``args.command == "sim"`` to :func:`run_sim`. Every subcommand takes ``--json`` and then prints
exactly one JSON object on stdout, so scripts and tests can read the figures without parsing
prose. Unknown map or policy names exit with code 2 and a message listing the valid names.

:func:`time_steps` and :func:`play_episodes`, the loops of ``bench`` and ``play``, live in ``coma_dist.sim.bench``
(a library module, which the scripts in bench/ import instead of this command line).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections import Counter
from collections.abc import Callable
from typing import Any

import numpy as np

from coma_dist.sim.bench import play_episodes, time_steps

SUBCOMMANDS = ("info", "play", "bench", "render", "maps")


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
