"""``coma eval CHECKPOINT``: rebuild the actor from a checkpoint and measure it, optionally with a replay GIF.

The top-level parser (``coma_dist/cli.py``) calls :func:`add_eval_command` and hands
``args.command == "eval"`` to :func:`run_eval` (every ``coma`` command sits in the
``cli.py`` of the package whose code it runs).
"""

from __future__ import annotations

import argparse
import dataclasses
import json

import torch

from coma_dist.config import Config, build_dataclass
from coma_dist.envs.factory import make_env
from coma_dist.nn.inputs import make_actor
from coma_dist.train.evaluate import ActorPolicy, evaluate
from coma_dist.train.rollout import RolloutCollector
from coma_dist.train.run_dir import env_label, load_checkpoint


def add_eval_command(subparsers: argparse._SubParsersAction) -> None:
    """Register ``coma eval CHECKPOINT [--map M] [--episodes N] [--greedy] [--render FILE.gif] [--seed S]``."""
    ev = subparsers.add_parser("eval", help="evaluate a checkpoint")
    ev.add_argument("checkpoint", help="a checkpoint file or a run directory (latest checkpoint)")
    ev.add_argument("--map", default=None, help="evaluate on another map with the same sizes")
    ev.add_argument("--episodes", type=int, default=32)
    ev.add_argument("--greedy", action="store_true", help="argmax actions (default: sampled, epsilon 0)")
    ev.add_argument("--render", default=None, metavar="FILE.gif", help="also write a replay of one battle")
    ev.add_argument("--seed", type=int, default=12345)
    ev.add_argument("--json", action="store_true")


def run_eval(args: argparse.Namespace) -> int:
    """Evaluate and print the result (one JSON object with ``--json``)."""
    result = evaluate_checkpoint(
        args.checkpoint,
        map_name=args.map,
        episodes=args.episodes,
        greedy=args.greedy,
        render=args.render,
        seed=args.seed,
    )
    print(json.dumps(result) if args.json else " ".join(f"{k}={v}" for k, v in result.items()))
    return 0


def evaluate_checkpoint(
    checkpoint: str, map_name: str | None, episodes: int, greedy: bool, render: str | None, seed: int
) -> dict:
    ckpt = load_checkpoint(checkpoint)
    cfg: Config = build_dataclass(Config, ckpt["config"])
    sim = cfg.env.name == "smac_sim"
    if not sim and (map_name or render):  # a third-party env has no map to swap and no renderer of ours
        flag = "--map" if map_name else "--render"
        raise ValueError(
            f"{flag} works with our simulator (env.name=smac_sim); this checkpoint was trained on "
            f"env.name={cfg.env.name} ({env_label(cfg.env)})"
        )
    if map_name:
        cfg = dataclasses.replace(cfg, env=dataclasses.replace(cfg.env, map=map_name))
    env = make_env(cfg.env, seed=seed, n_envs=min(episodes, 32))
    info = env.get_env_info()
    trained = ckpt["env_info"]
    for key in ("n_agents", "n_actions", "obs_shape"):
        if info[key] != trained[key]:
            raise ValueError(
                f"map {cfg.env.map!r} has {key}={info[key]} but the checkpoint was trained with {key}={trained[key]}"
            )
    actor = make_actor(info, cfg.actor)
    actor.load_state_dict(ckpt["learner"]["actor"])
    actor.eval()
    collector = RolloutCollector(env, actor, cfg.actor, info, torch.device("cpu"), torch.Generator().manual_seed(seed))
    result = evaluate(collector, episodes, greedy=greedy)
    result.update(
        {
            "map" if sim else "env": cfg.env.map if sim else env_label(cfg.env),
            "greedy": greedy,
            "t_env": int(ckpt["counters"]["t_env"]),
        }
    )
    if render:
        from coma_dist.sim.render import record_episode

        one = make_env(cfg.env, seed=seed, n_envs=1)
        replay = record_episode(one, ActorPolicy(actor, cfg.actor, one, greedy=greedy, seed=seed))
        replay.save_gif(render)
        result["render"] = render
    return result
