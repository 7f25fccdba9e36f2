"""``coma report``: compare finished runs the way the papers do, and say plainly who won.

The DE-COMA paper (Qu et al. 2024) reports the mean/std/max/min of the test win rate
and of the return over the *whole* evaluation curve, not a final value, and ranks
methods with Friedman average ranks; the COMA paper (Foerster et al. 2018, Table 1) reports the final
policies' mean win %. This module reads run directories written by the trainers
(``config.yaml``, ``metrics.jsonl``, ``summary.json``), computes both kinds of
figure per (map, algo) over seeds, draws seed-averaged learning curves and writes
``report.md`` + ``report.json``. Every comparison sentence is computed from the
numbers, so the report cannot claim a win that the runs do not show.

Conventions: every std is the population std (numpy's default ``ddof=0``), both over
the points of one curve and over seeds; rank 1 is the best; ties share the average
rank.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

MODES = ("greedy", "sampled")
PAPERS = ("de_coma", "coma_table1", "none")
HEURISTIC = "heuristic"
HEURISTIC_POLICIES = ("focus_fire",)
STATS = ("mean", "std", "max", "min")
DISPLAY = {
    "de_coma": "DE-COMA",
    "coma": "COMA",
    "central_v": "central-V",
    "central_qv": "central-QV",
    "iac_v": "IAC-V",
    "iac_q": "IAC-Q",
    "qmix": "QMIX",
    "vdn": "VDN",
    "qtran_base": "QTRAN",
    "qtran_alt": "QTRAN-alt",
    "maven": "MAVEN",
    "de_qmix": "DE-QMIX",
    "de_vdn": "DE-VDN",
    HEURISTIC: "heuristic",
}
# the DE-COMA paper's six columns (Tables 3-12), in its order
PAPER_ALGOS = ("de_coma", "coma", "qmix", "vdn", "qtran_base", "maven")
ALGO_ORDER = (
    *PAPER_ALGOS,
    "qtran_alt",
    "de_qmix",
    "de_vdn",
    "central_qv",
    "central_v",
    "iac_q",
    "iac_v",
    HEURISTIC,
)

# The DE-COMA paper (Qu et al., Applied Sciences 14(18) 8383, 2024), all six columns:
# Table 3 (test win rate over the training curve: mean/std/max/min) and Table 8 (average return over the curve).
# Its "QTRAN" column is filed under qtran_base: the paper's arguments are MARL-Algorithms', whose QTRAN runs
# are qtran_base (and qtran_alt); the paper does not say which variant it ran.
DE_COMA_PAPER: dict[str, dict[str, dict[str, dict[str, float]]]] = {
    "win": {
        "2s_vs_1sc": {
            "de_coma": {"mean": 0.569, "std": 0.313, "max": 1.0, "min": 0.0},
            "coma": {"mean": 0.47, "std": 0.346, "max": 0.6, "min": 0.0},
            "qmix": {"mean": 0.721, "std": 0.359, "max": 1.0, "min": 0.0},
            "vdn": {"mean": 0.875, "std": 0.278, "max": 1.0, "min": 0.0},
            "qtran_base": {"mean": 0.836, "std": 0.316, "max": 1.0, "min": 0.0},
            "maven": {"mean": 0.663, "std": 0.327, "max": 0.95, "min": 0.0},
        },
        "2s3z": {
            "de_coma": {"mean": 0.441, "std": 0.197, "max": 1.0, "min": 0.0},
            "coma": {"mean": 0.25, "std": 0.114, "max": 1.0, "min": 0.0},
            "qmix": {"mean": 0.775, "std": 0.261, "max": 1.0, "min": 0.0},
            "vdn": {"mean": 0.742, "std": 0.238, "max": 1.0, "min": 0.0},
            "qtran_base": {"mean": 0.47, "std": 0.27, "max": 1.0, "min": 0.0},
            "maven": {"mean": 0.536, "std": 0.319, "max": 1.0, "min": 0.0},
        },
        "3m": {
            "de_coma": {"mean": 0.75, "std": 0.168, "max": 1.0, "min": 0.0},
            "coma": {"mean": 0.668, "std": 0.17, "max": 0.95, "min": 0.0},
            "qmix": {"mean": 0.766, "std": 0.276, "max": 1.0, "min": 0.0},
            "vdn": {"mean": 0.746, "std": 0.249, "max": 1.0, "min": 0.0},
            "qtran_base": {"mean": 0.761, "std": 0.27, "max": 1.0, "min": 0.0},
            "maven": {"mean": 0.711, "std": 0.377, "max": 1.0, "min": 0.0},
        },
        "8m": {
            "de_coma": {"mean": 0.791, "std": 0.242, "max": 1.0, "min": 0.0},
            "coma": {"mean": 0.701, "std": 0.234, "max": 1.0, "min": 0.0},
            "qmix": {"mean": 0.818, "std": 0.237, "max": 1.0, "min": 0.0},
            "vdn": {"mean": 0.737, "std": 0.28, "max": 1.0, "min": 0.0},
            "qtran_base": {"mean": 0.752, "std": 0.237, "max": 1.0, "min": 0.0},
            "maven": {"mean": 0.706, "std": 0.282, "max": 1.0, "min": 0.0},
        },
    },
    "return": {
        "2s_vs_1sc": {
            "de_coma": {"mean": 10.4, "std": 5.06, "max": 19.3, "min": 0.0},
            "coma": {"mean": 9.18, "std": 5.46, "max": 19.0, "min": 0.0},
            "qmix": {"mean": 13.0, "std": 5.79, "max": 19.5, "min": 0.0},
            "vdn": {"mean": 15.3, "std": 4.8, "max": 19.5, "min": 0.0},
            "qtran_base": {"mean": 14.6, "std": 5.34, "max": 19.5, "min": 0.0},
            "maven": {"mean": 12.0, "std": 5.39, "max": 19.5, "min": 0.0},
        },
        "2s3z": {
            "de_coma": {"mean": 8.21, "std": 3.64, "max": 19.9, "min": 0.0},
            "coma": {"mean": 3.53, "std": 2.18, "max": 11.7, "min": 0.0},
            "qmix": {"mean": 14.8, "std": 4.83, "max": 19.8, "min": 0.0},
            "vdn": {"mean": 14.2, "std": 4.46, "max": 19.6, "min": 0.0},
            "qtran_base": {"mean": 9.32, "std": 4.94, "max": 18.8, "min": 0.0},
            "maven": {"mean": 10.5, "std": 5.88, "max": 18.9, "min": 0.0},
        },
        "3m": {
            "de_coma": {"mean": 14.1, "std": 3.28, "max": 19.5, "min": 0.0},
            "coma": {"mean": 12.9, "std": 3.25, "max": 18.8, "min": 0.0},
            "qmix": {"mean": 14.6, "std": 5.19, "max": 19.7, "min": 0.0},
            "vdn": {"mean": 14.1, "std": 4.68, "max": 19.7, "min": 0.0},
            "qtran_base": {"mean": 14.4, "std": 5.0, "max": 19.6, "min": 0.0},
            "maven": {"mean": 13.6, "std": 6.92, "max": 19.8, "min": 0.0},
        },
        "8m": {
            "de_coma": {"mean": 14.7, "std": 4.36, "max": 19.8, "min": 0.0},
            "coma": {"mean": 14.3, "std": 4.43, "max": 19.8, "min": 0.0},
            "qmix": {"mean": 15.6, "std": 4.43, "max": 19.8, "min": 0.0},
            "vdn": {"mean": 14.1, "std": 5.25, "max": 19.8, "min": 0.0},
            "qtran_base": {"mean": 14.3, "std": 4.45, "max": 19.7, "min": 0.0},
            "maven": {"mean": 13.5, "std": 5.17, "max": 19.8, "min": 0.0},
        },
    },
}
# Tables 4-7: the paper's Friedman average rank of each algorithm's win-rate curve, per map (1 = best)
DE_COMA_PAPER_RANKS: dict[str, dict[str, float]] = {
    "2s_vs_1sc": {"de_coma": 3.87, "coma": 4.63, "qmix": 3.36, "vdn": 2.25, "qtran_base": 2.53, "maven": 3.96},
    "2s3z": {"de_coma": 4.19, "coma": 5.66, "qmix": 1.63, "vdn": 2.06, "qtran_base": 3.86, "maven": 3.59},
    "3m": {"de_coma": 3.19, "coma": 4.74, "qmix": 3.07, "vdn": 3.46, "qtran_base": 3.17, "maven": 3.02},
    "8m": {"de_coma": 3.52, "coma": 3.76, "qmix": 2.43, "vdn": 3.56, "qtran_base": 3.69, "maven": 4.04},
}

# The COMA paper's Table 1 (Foerster et al., AAAI 2018; final policies' mean win %, standard error or None);
# local field of view, decentralised actors.
COMA_TABLE1: dict[str, dict[str, tuple[float, float | None]]] = {
    "bw_3m": {
        HEURISTIC: (35, None),
        "iac_v": (47, 3),
        "iac_q": (56, 6),
        "central_v": (83, 3),
        "central_qv": (83, 5),
        "coma": (87, 3),
    },
    "bw_5m": {
        HEURISTIC: (66, None),
        "iac_v": (63, 2),
        "iac_q": (58, 3),
        "central_v": (67, 5),
        "central_qv": (71, 9),
        "coma": (81, 5),
    },
    "bw_5w": {
        HEURISTIC: (70, None),
        "iac_v": (18, 5),
        "iac_q": (57, 5),
        "central_v": (65, 3),
        "central_qv": (76, 1),
        "coma": (82, 3),
    },
    "bw_2d_3z": {
        HEURISTIC: (63, None),
        "iac_v": (27, 9),
        "iac_q": (19, 21),
        "central_v": (36, 6),
        "central_qv": (39, 5),
        "coma": (47, 5),
    },
}
TABLE1_COLUMNS = (HEURISTIC, "iac_v", "iac_q", "central_v", "central_qv", "coma")

# (our method, baseline, statistic): the comparisons the report always states when both ran on a map
VERDICT_PAIRS = (
    ("de_coma", "coma", "curve_mean"),
    *(("coma", b, "final") for b in ("central_qv", "central_v", "iac_q", "iac_v", HEURISTIC)),
)


class ReportError(ValueError):
    """A run directory the report cannot use; the message names the path and what is missing."""


@dataclass
class Run:
    """One run directory, reduced to what the report compares."""

    path: Path
    map: str
    algo: str
    seed: int
    mode: str
    t_env: np.ndarray  # [K] env steps of the non-final evaluations
    win: np.ndarray  # [K] test win rate at those points
    ret: np.ndarray  # [K] mean test return at those points
    final: dict | None  # the final evaluation line, if the run finished
    summary: dict
    config: dict
    wall_s: float
    env_steps: int
    eval_env_steps: int | None
    eval_steps_source: str  # 'summary', 'estimated' (from the eval lines) or 'unknown'
    de_env_steps: int | None = None
    budget_counts_eval: bool | None = None  # None: the logs cannot tell
    final_win: float | None = field(default=None)


# ------------------------------------------------------------------ reading
def _read_json(path: Path, root: Path) -> dict:
    if not path.is_file():
        raise ReportError(f"{root}: no {path.name} (not a finished run directory?)")
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ReportError(f"{path}: not valid JSON ({exc})") from exc
    if not isinstance(data, dict):
        raise ReportError(f"{path}: expected a JSON object")
    return data


def _read_config(root: Path) -> dict:
    """The run's resolved config.yaml, read with the config loader's own checks."""
    from coma_dist.config import ConfigError, load_yaml

    try:
        return load_yaml(root / "config.yaml")
    except ConfigError as exc:
        raise ReportError(f"{root}: {exc}") from None


def _read_metrics(root: Path) -> list[dict]:
    path = root / "metrics.jsonl"
    if not path.is_file():
        raise ReportError(f"{root}: no metrics.jsonl")
    records = []
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        if not line.strip():
            continue
        try:
            records.append(json.loads(line))
        except json.JSONDecodeError as exc:
            raise ReportError(f"{path}:{number}: not valid JSON ({exc})") from exc
    return records


def _eval_lines(records: list[dict], mode: str, root: Path) -> list[dict]:
    evals = [r for r in records if r.get("kind") == "eval"]
    if not evals:
        raise ReportError(f"{root}: metrics.jsonl has no eval lines (was eval.interval 0 and the run unfinished?)")
    chosen = [r for r in evals if f"{mode}_win_rate" in r and f"{mode}_return" in r]
    if not chosen:
        other = next((m for m in MODES if m != mode and any(f"{m}_win_rate" in r for r in evals)), None)
        hint = f"; it has {other} ones (try --mode {other})" if other else ""
        raise ReportError(f"{root}: no {mode} evaluations in metrics.jsonl{hint}")
    return sorted(chosen, key=lambda r: r.get("t_env", 0))


def _estimate_eval_steps(evals: list[dict], config: dict, mode_names: Iterable[str]) -> int | None:
    """Battles averaged x mean length, per mode; a lower bound (whole batches are played)."""
    ev = config.get("eval", {}) if isinstance(config.get("eval"), dict) else {}
    if "episodes" not in ev:
        return None
    total = 0.0
    for r in evals:
        n = ev.get("final_episodes", ev["episodes"]) if r.get("final") else ev["episodes"]
        total += sum(n * r.get(f"{m}_length", 0.0) for m in mode_names)
    return int(round(total))


def _eval_steps(summary: dict, evals: list[dict], config: dict) -> tuple[int | None, str]:
    if summary.get("eval_env_steps") is not None:
        return int(summary["eval_env_steps"]), "summary"
    modes = [m for m in MODES if any(f"{m}_length" in r for r in evals)]
    estimate = _estimate_eval_steps(evals, config, modes)
    return (estimate, "estimated") if estimate is not None else (None, "unknown")


def _budget_counts_eval(records: list[dict], env_steps: int) -> bool | None:
    """t_max is spent on training steps only when the run's env_steps equal the last update's t_env."""
    train = [r for r in records if r.get("kind") == "train"]
    if not train:
        return None
    return None if int(train[-1].get("t_env", -1)) != env_steps else False


def _identity(config: dict, summary: dict, root: Path) -> tuple[str, str, int]:
    env = config.get("env", {}) if isinstance(config.get("env"), dict) else {}
    map_name = summary.get("map") or env.get("map")
    algo = summary.get("algo") or config.get("algo")
    seed = summary.get("seed", config.get("seed"))
    missing = [n for n, v in (("map", map_name), ("algo", algo), ("seed", seed)) if v is None]
    if missing:
        raise ReportError(f"{root}: summary.json and config.yaml give no {', '.join(missing)}")
    if algo == HEURISTIC or summary.get("policy") in HEURISTIC_POLICIES:
        algo = HEURISTIC
    return str(map_name), str(algo), int(seed)


def load_run(path: str | Path, mode: str = "greedy") -> Run:
    """Read one run directory; a ReportError names the path and the missing piece."""
    if mode not in MODES:
        raise ReportError(f"mode must be one of {', '.join(MODES)}, got {mode!r}")
    root = Path(path)
    if not root.is_dir():
        raise ReportError(f"{root}: not a directory")
    config, summary = _read_config(root), _read_json(root / "summary.json", root)
    records = _read_metrics(root)
    evals = _eval_lines(records, mode, root)
    map_name, algo, seed = _identity(config, summary, root)
    curve = [r for r in evals if not r.get("final")]
    final = next((r for r in reversed(evals) if r.get("final")), None)
    env_steps = int(summary.get("env_steps", 0))
    eval_steps, source = _eval_steps(summary, [r for r in records if r.get("kind") == "eval"], config)
    return Run(
        path=root,
        map=map_name,
        algo=algo,
        seed=seed,
        mode=mode,
        t_env=np.array([r.get("t_env", 0) for r in curve], dtype=np.float64),
        win=np.array([r[f"{mode}_win_rate"] for r in curve], dtype=np.float64),
        ret=np.array([r[f"{mode}_return"] for r in curve], dtype=np.float64),
        final=final,
        summary=summary,
        config=config,
        wall_s=float(summary.get("wall_s", 0.0)),
        env_steps=env_steps,
        eval_env_steps=eval_steps,
        eval_steps_source=source,
        de_env_steps=int(summary["de_env_steps"]) if summary.get("de_env_steps") is not None else None,
        budget_counts_eval=_budget_counts_eval(records, env_steps),
        final_win=float(final[f"{mode}_win_rate"]) if final is not None else None,
    )


def expand_run_dirs(paths: Sequence[str | Path]) -> list[Path]:
    """A folder of runs (no summary.json of its own) stands for the run directories inside it."""
    out: list[Path] = []
    for p in map(Path, paths):
        children = sorted(c for c in p.iterdir() if (c / "summary.json").is_file()) if p.is_dir() else []
        out.extend(children if children and not (p / "summary.json").exists() else [p])
    return out


# ------------------------------------------------------------------ statistics
def curve_stats(values: np.ndarray) -> dict[str, float] | None:
    """The DE-COMA paper's Table 3/8 statistics of one curve (population std, ddof=0)."""
    v = np.asarray(values, dtype=np.float64)
    if v.size == 0:
        return None
    return {"mean": float(v.mean()), "std": float(v.std()), "max": float(v.max()), "min": float(v.min())}


def _seed_average(per_run: list[dict[str, float] | None]) -> dict[str, float] | None:
    """Each statistic averaged over the seeds that have a curve, plus the seed std of the curve mean."""
    have = [s for s in per_run if s is not None]
    if not have:
        return None
    out = {k: float(np.mean([s[k] for s in have])) for k in STATS}
    out["seed_std_of_mean"] = float(np.std([s["mean"] for s in have]))
    out["n_seeds"] = len(have)
    return out


def _mean_or_none(values: list[float | int | None]) -> float | None:
    have = [v for v in values if v is not None]
    return float(np.mean(have)) if have else None


def _budget_note(runs: list[Run]) -> str:
    """'no' when every run's env_steps equal its last update's t_env, i.e. t_max was spent on training alone."""
    return "no" if all(r.budget_counts_eval is False for r in runs) else "unknown"


def summarise_group(runs: list[Run]) -> dict:
    """One (map, algo) over its seeds: Table 3 / Table 8 statistics, final win rate and cost."""
    finals = [r.final_win for r in runs if r.final_win is not None]
    return {
        "map": runs[0].map,
        "algo": runs[0].algo,
        "seeds": sorted(r.seed for r in runs),
        "paths": [str(r.path) for r in sorted(runs, key=lambda r: r.seed)],
        "win": _seed_average([curve_stats(r.win) for r in runs]),
        "return": _seed_average([curve_stats(r.ret) for r in runs]),
        "final_win_rate": float(np.mean(finals)) if finals else None,
        "final_win_rate_seed_std": float(np.std(finals)) if finals else None,
        "final_win_rate_sem": float(np.std(finals, ddof=1) / math.sqrt(len(finals))) if len(finals) > 1 else None,
        "n_final": len(finals),
        "final_return": _mean_or_none([r.final.get(f"{r.mode}_return") if r.final else None for r in runs]),
        "env_steps": _mean_or_none([r.env_steps for r in runs]),
        "eval_env_steps": _mean_or_none([r.eval_env_steps for r in runs]),
        "eval_env_steps_source": ",".join(sorted({r.eval_steps_source for r in runs})),
        "eval_in_budget": _budget_note(runs),
        "de_env_steps": _mean_or_none([r.de_env_steps for r in runs]),
        "wall_s": _mean_or_none([r.wall_s for r in runs]),
    }


def group_runs(runs: Sequence[Run]) -> dict[tuple[str, str], list[Run]]:
    """(map, algo) -> its runs, one per seed; two runs with the same seed are refused (an accident)."""
    groups: dict[tuple[str, str], list[Run]] = {}
    for run in runs:
        group = groups.setdefault((run.map, run.algo), [])
        twin = next((r for r in group if r.seed == run.seed), None)
        if twin is not None:
            raise ReportError(f"{run.path}: same map, algo and seed ({run.map}, {run.algo}, {run.seed}) as {twin.path}")
        group.append(run)
    return dict(sorted(groups.items(), key=lambda kv: (kv[0][0], _algo_key(kv[0][1]))))


def _algo_key(algo: str) -> tuple[int, str]:
    return (ALGO_ORDER.index(algo) if algo in ALGO_ORDER else len(ALGO_ORDER), algo)


# ------------------------------------------------------------------ Friedman ranks
def average_ranks(values: Sequence[float]) -> np.ndarray:
    """Rank 1 = the largest value; tied values share the mean of the ranks they span."""
    v = np.asarray(values, dtype=np.float64)
    greater = (v[None, :] > v[:, None]).sum(axis=1)
    equal = (v[None, :] == v[:, None]).sum(axis=1)
    return 1.0 + greater + (equal - 1) / 2.0


def _curve_means(runs: list[Run]) -> dict[int, float]:
    return {r.seed: float(r.win.mean()) for r in runs if r.win.size}


def map_ranks(groups: dict[str, list[Run]]) -> dict | None:
    """One map: ranks per shared seed (paired blocks), else on seed-averaged curve means."""
    means = {algo: m for algo, runs in groups.items() if (m := _curve_means(runs))}
    if not means:
        return None
    algos = sorted(means, key=_algo_key)
    shared = sorted(set.intersection(*(set(m) for m in means.values())))
    if shared:
        blocks = np.array([average_ranks([means[a][s] for a in algos]) for s in shared])
        basis = f"paired by seed ({', '.join(map(str, shared))})"
    else:
        blocks = average_ranks([float(np.mean(list(means[a].values()))) for a in algos])[None, :]
        basis = "seed-averaged curve means (seeds not paired)"
    ranks = blocks.mean(axis=0)
    unranked = sorted(set(groups) - set(means), key=_algo_key)
    return {
        "basis": basis,
        "paired": bool(shared),
        "seeds": shared,
        "algos": algos,
        "unranked": unranked,
        "block_ranks": blocks.tolist(),
        "ranks": {a: float(r) for a, r in zip(algos, ranks, strict=True)},
    }


def friedman_ranks(groups: dict[tuple[str, str], list[Run]]) -> dict:
    """Per map, then averaged over the maps each algorithm ran on (by curve-mean win rate)."""
    per_map: dict[str, dict] = {}
    for map_name in sorted({m for m, _ in groups}):
        ranked = map_ranks({a: runs for (m, a), runs in groups.items() if m == map_name})
        if ranked is not None:
            per_map[map_name] = ranked
    collected: dict[str, list[float]] = {}
    for ranked in per_map.values():
        for algo, rank in ranked["ranks"].items():
            collected.setdefault(algo, []).append(rank)
    average = {
        a: {"rank": float(np.mean(r)), "n_maps": len(r)}
        for a, r in sorted(collected.items(), key=lambda kv: _algo_key(kv[0]))
    }
    return {"per_map": per_map, "average": average}


# ------------------------------------------------------------------ learning curves
def seed_grid(runs: Sequence[Run]) -> np.ndarray:
    """A grid over the t_env span every seed covers (no extrapolation), as dense as the longest curve."""
    curves = [r.t_env for r in runs if r.t_env.size]
    if not curves:
        return np.zeros(0)
    lo, hi = max(float(c.min()) for c in curves), min(float(c.max()) for c in curves)
    if hi <= lo:
        return np.array([lo]) if hi == lo else np.zeros(0)
    return np.linspace(lo, hi, max(2, max(c.size for c in curves)))


def interpolate(runs: Sequence[Run], grid: np.ndarray, which: str) -> np.ndarray:
    """[seeds, grid] of each run's win ('win') or return ('ret') curve, linear between eval points."""
    rows = []
    for r in runs:
        if r.t_env.size:
            order = np.argsort(r.t_env, kind="stable")
            rows.append(np.interp(grid, r.t_env[order], getattr(r, which)[order]))
    return np.array(rows)


def group_curves(runs: Sequence[Run]) -> dict | None:
    """Seed mean with a min..max band, for the win rate and the return."""
    grid = seed_grid(runs)
    if grid.size == 0:
        return None
    out: dict = {"t_env": grid.tolist(), "band": "min..max over seeds", "n_seeds": sum(r.t_env.size > 0 for r in runs)}
    for which, name in (("win", "win"), ("ret", "return")):
        values = interpolate(runs, grid, which)
        out[name] = {
            "mean": values.mean(axis=0).tolist(),
            "min": values.min(axis=0).tolist(),
            "max": values.max(axis=0).tolist(),
        }
    return out


def _safe_name(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", text)


def plot_map(map_name: str, curves: dict[str, dict], out_dir: Path, which: str) -> Path:
    """One PNG per map and quantity."""
    from coma_dist.train.plots import pyplot

    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 4))
    for algo, c in curves.items():
        x, ys = np.asarray(c["t_env"]), c[which]
        label = f"{DISPLAY.get(algo, algo)} (n={c['n_seeds']})"
        (line,) = ax.plot(x, ys["mean"], marker="." if x.size < 30 else None, label=label)
        ax.fill_between(x, ys["min"], ys["max"], color=line.get_color(), alpha=0.2, linewidth=0)
    ylabel = "test win rate" if which == "win" else "test return"
    ax.set(xlabel="env steps", ylabel=ylabel, title=f"{map_name}: {ylabel} (seed mean, band min..max over seeds)")
    if which == "win":
        ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(loc="best")
    fig.tight_layout()
    path = out_dir / f"curves_{_safe_name(map_name)}_{which}.png"
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


# ------------------------------------------------------------------ verdicts
def _two(a: float, b: float) -> tuple[str, str]:
    """Format two numbers with the fewest decimals (2..4) that keep different values looking different."""
    for digits in (2, 3, 4):
        fa, fb = f"{a:.{digits}f}", f"{b:.{digits}f}"
        if fa != fb or a == b:
            return fa, fb
    return fa, fb


def _statistic(summary: dict, which: str) -> float | None:
    if which == "curve_mean":
        return summary["win"]["mean"] if summary["win"] else None
    return summary["final_win_rate"]


def verdicts(groups: dict[tuple[str, str], dict]) -> list[dict]:
    """Our method against each baseline on every map where both ran; the sentence says what the numbers say."""
    words = {"curve_mean": "curve mean", "final": "final win rate"}
    out = []
    for (map_name, algo), summary in groups.items():
        for ours, base, which in VERDICT_PAIRS:
            other = groups.get((map_name, base))
            if algo != ours or other is None:
                continue
            a, b = _statistic(summary, which), _statistic(other, which)
            if a is None or b is None:
                continue
            relation = "is below" if a < b else ("equals" if a == b else "is above")
            fa, fb = _two(a, b)
            text = (
                f"On {map_name} {DISPLAY.get(ours, ours)}'s {words[which]} {fa} {relation} "
                f"{DISPLAY.get(base, base)}'s {fb}."
            )
            out.append(
                {
                    "map": map_name,
                    "method": ours,
                    "baseline": base,
                    "statistic": which,
                    "ours": a,
                    "theirs": b,
                    "below": a < b,
                    "text": text,
                }
            )
    return out


# ------------------------------------------------------------------ the report's numbers
def _as_runs(items: Sequence[Run | str | Path], mode: str) -> list[Run]:
    runs = [item if isinstance(item, Run) else load_run(item, mode) for item in items]
    if not runs:
        raise ReportError("no run directories given")
    for run in runs:
        if run.mode != mode:
            raise ReportError(f"{run.path}: loaded with --mode {run.mode}, report asked for {mode}")
    return runs


def build_report(runs: Sequence[Run], mode: str, paper: str) -> dict:
    """Every number the Markdown shows (and the curves behind the PNGs), JSON-ready."""
    if paper not in PAPERS:
        raise ReportError(f"paper must be one of {', '.join(PAPERS)}, got {paper!r}")
    grouped = group_runs(runs)
    groups = {key: summarise_group(members) for key, members in grouped.items()}
    curves = {f"{m}/{a}": c for (m, a), members in grouped.items() if (c := group_curves(members)) is not None}
    return {
        "mode": mode,
        "paper": paper,
        "std": "population (ddof=0), over curve points and over seeds",
        "runs": [_run_record(r) for r in runs],
        "groups": [groups[k] for k in groups],
        "ranks": friedman_ranks(grouped),
        "verdicts": verdicts(groups),
        "curves": curves,
        "paper_numbers": _paper_numbers(paper),
    }


def _run_record(run: Run) -> dict:
    return {
        "path": str(run.path),
        "map": run.map,
        "algo": run.algo,
        "seed": run.seed,
        "mode": run.mode,
        "n_eval_points": int(run.t_env.size),
        "win": curve_stats(run.win),
        "return": curve_stats(run.ret),
        "final_win_rate": run.final_win,
        "env_steps": run.env_steps,
        "eval_env_steps": run.eval_env_steps,
        "eval_env_steps_source": run.eval_steps_source,
        "eval_in_budget": run.budget_counts_eval,
        "de_env_steps": run.de_env_steps,
        "wall_s": run.wall_s,
    }


def _paper_numbers(paper: str) -> dict:
    if paper == "de_coma":
        return {"source": "DE-COMA paper Tables 3-12", **DE_COMA_PAPER, "ranks": DE_COMA_PAPER_RANKS}
    if paper == "coma_table1":
        return {
            "source": "COMA paper Table 1",
            "final_win_pct": {m: {a: list(v) for a, v in row.items()} for m, row in COMA_TABLE1.items()},
        }
    return {}


# ------------------------------------------------------------------ Markdown
def _num(x: float | None, digits: int = 3) -> str:
    return "–" if x is None else f"{x:.{digits}f}"


def _paper_cell(ours: str, quantity: str, map_name: str, algo: str, stat: str, paper: str) -> str:
    ref = DE_COMA_PAPER[quantity].get(map_name, {}).get(algo, {}).get(stat) if paper == "de_coma" else None
    return ours if ref is None else f"{ours} (paper {ref:g})"


def _stat_row(g: dict, quantity: str, paper: str, digits: int) -> list[str]:
    s = g["win" if quantity == "win" else "return"]
    cells = [g["map"], DISPLAY.get(g["algo"], g["algo"]), str(len(g["seeds"]))]
    if s is None:
        return [*cells, "–", "–", "–", "–"]
    mean = f"{s['mean']:.{digits}f} ± {s['seed_std_of_mean']:.{digits}f}"
    cells.append(_paper_cell(mean, quantity, g["map"], g["algo"], "mean", paper))
    cells += [_paper_cell(f"{s[k]:.{digits}f}", quantity, g["map"], g["algo"], k, paper) for k in STATS[1:]]
    return cells


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(header) + " |", "|" + "---|" * len(header), *("| " + " | ".join(r) + " |" for r in rows)]


def win_table(report: dict) -> list[str]:
    """Table 3's statistic: the win-rate curve over the whole run, with the final win rate beside it."""
    header = ["map", "algo", "seeds", "curve mean ± seed std", "curve std", "curve max", "curve min", "final win"]
    rows = [[*_stat_row(g, "win", report["paper"], 3), _num(g["final_win_rate"])] for g in report["groups"]]
    return _table(header, rows)


def return_table(report: dict) -> list[str]:
    """Table 8's statistic: the average-return curve over the whole run."""
    header = ["map", "algo", "seeds", "curve mean ± seed std", "curve std", "curve max", "curve min", "final return"]
    rows = [[*_stat_row(g, "return", report["paper"], 2), _num(g["final_return"], 2)] for g in report["groups"]]
    return _table(header, rows)


def _steps(x: float | None) -> str:
    return "–" if x is None else f"{x:,.0f}"


COST_NOTE = (
    "Env steps are the training steps the t_max budget counts (means over seeds). *Eval steps in budget*: "
    "'no' when each run's env_steps equal its last update's t_env, so evaluation (and DE fitness) battles "
    "came on top of the budget; 'unknown' when the logs cannot tell. Eval env steps come from the summary "
    "(cluster runs) or are estimated from the eval lines as battles averaged x mean length, a lower bound "
    "(evaluation plays whole batches)."
)


def cost_table(report: dict) -> list[str]:
    header = ["map", "algo", "env steps (training)", "eval env steps", "eval steps in budget", "DE env steps", "wall s"]
    rows = [
        [
            g["map"],
            DISPLAY.get(g["algo"], g["algo"]),
            _steps(g["env_steps"]),
            f"{_steps(g['eval_env_steps'])} ({g['eval_env_steps_source']})",
            g["eval_in_budget"],
            _steps(g["de_env_steps"]),
            _num(g["wall_s"], 0),
        ]
        for g in report["groups"]
    ]
    return [*_table(header, rows), "", COST_NOTE]


def _rank_cell(ours: float | None, map_name: str, algo: str) -> str:
    """Our rank, with the DE-COMA paper's (Tables 4-7) beside it where it ranked that algorithm on that map; the
    paper ranked six algorithms, so the two agree in scale only when the same six ran."""
    ref = DE_COMA_PAPER_RANKS.get(map_name, {}).get(algo)
    return _num(ours, 2) + ("" if ref is None else f" (paper {ref:g})")


def rank_table(report: dict) -> list[str]:
    ranks = report["ranks"]
    maps = list(ranks["per_map"])
    header = ["algo", "average rank (maps)", *maps]
    rows = [
        [
            DISPLAY.get(a, a),
            f"{v['rank']:.2f} ({v['n_maps']})",
            *(_rank_cell(ranks["per_map"][m]["ranks"].get(a), m, a) for m in maps),
        ]
        for a, v in ranks["average"].items()
    ]
    bases = [
        f"- {m}: {r['basis']}"
        + (f"; not ranked (no curve points): {', '.join(r['unranked'])}" if r["unranked"] else "")
        for m, r in ranks["per_map"].items()
    ]
    return [*_table(header, rows), "", *bases]


def _table1_cell(groups: dict, map_name: str, algo: str) -> str:
    g = groups.get((map_name, algo))
    ours = "–" if g is None or g["final_win_rate"] is None else f"{100 * g['final_win_rate']:.0f}"
    if g is not None and g["final_win_rate_sem"] is not None:
        ours += f" ({100 * g['final_win_rate_sem']:.0f})"
    ref = COMA_TABLE1.get(map_name, {}).get(algo)
    if ref is None:
        return ours
    return f"{ours} / {ref[0]:g}" + (f" ({ref[1]:g})" if ref[1] is not None else "")


def table1(report: dict) -> list[str]:
    """The COMA paper's Table 1 layout: final-policy mean win %, ours / the paper's (standard error)."""
    groups = {(g["map"], g["algo"]): g for g in report["groups"]}
    algos = [*TABLE1_COLUMNS, *(["de_coma"] if any(a == "de_coma" for _, a in groups) else [])]
    maps = [*COMA_TABLE1, *sorted({m for m, _ in groups} - set(COMA_TABLE1))]
    rows = [[m, *(_table1_cell(groups, m, a) for a in algos)] for m in maps]
    lines = _table(["map", *(DISPLAY[a] for a in algos)], rows)
    if not any(a == HEURISTIC for _, a in groups):
        lines += [
            "",
            "No heuristic run (algo `heuristic`, or summary `policy: focus_fire`): the heuristic "
            "column shows the paper's figures only.",
        ]
    return lines


HOW_TO_READ = (
    "**How to read this.** *Curve* statistics follow the DE-COMA paper's Tables 3 and 8: for each run, the "
    "mean, std, max and min over all its non-final evaluation points (the whole learning curve, not the end), "
    "then averaged over seeds; `± x` is the std over seeds of the per-run curve mean. Every std is the "
    "population std (ddof=0). *Final win* is the final evaluation (the run's last, larger evaluation), "
    "averaged over seeds; the COMA paper's Table 1 reports this kind of figure as a percentage. Ranks are "
    "Friedman average ranks of the curve-mean win rate (1 = best, ties share the average rank), per map and "
    "averaged over the maps each algorithm ran on; ranks from maps with different sets of algorithms are not "
    "directly comparable. Curves: seed mean of each run's curve linearly interpolated onto a grid over the "
    "env-step span all seeds cover; the shaded band is min..max over seeds. Paper figures in brackets come "
    "from the papers (COMA: Foerster et al. 2018, Table 1; DE-COMA: Qu et al. 2024, Tables 3 and 8); they were "
    "measured on SMAC / StarCraft, not on this simulator, and the DE-COMA paper's baseline probably evaluated "
    "sampled actions, so compare with "
    "`--mode sampled` too."
)


def render_markdown(report: dict, pngs: list[Path]) -> str:
    lines = [f"# Run report ({report['mode']} evaluation, {len(report['runs'])} runs)", "", HOW_TO_READ, ""]
    lines += [
        "## Verdicts",
        "",
        *([f"- {v['text']}" for v in report["verdicts"]] or ["- No map has both our method and a baseline."]),
        "",
    ]
    lines += ["## Test win rate over the training curve (DE-COMA Table 3 statistic)", "", *win_table(report), ""]
    lines += ["## Test return over the training curve (DE-COMA Table 8 statistic)", "", *return_table(report), ""]
    if report["paper"] == "coma_table1":
        lines += [
            "## Final-policy mean win % (COMA paper Table 1 layout: ours (seed s.e.) / paper (s.e.))",
            "",
            *table1(report),
            "",
        ]
    lines += ["## Friedman average ranks (curve-mean win rate)", "", *rank_table(report), ""]
    lines += ["## Cost", "", *cost_table(report), ""]
    lines += [
        "## Learning curves",
        "",
        *([f"![{p.stem}]({p.name})" for p in pngs] or ["No curves drawn (no evaluation points)."]),
        "",
    ]
    return "\n".join(lines)


def _draw_curves(report: dict, out_dir: Path) -> list[Path]:
    by_map: dict[str, dict[str, dict]] = {}
    for key, c in report["curves"].items():
        map_name, algo = key.split("/", 1)
        by_map.setdefault(map_name, {})[algo] = c
    drawn = []
    for map_name, curves in by_map.items():
        for which in ("win", "return"):
            drawn.append(plot_map(map_name, curves, out_dir, which))
    return drawn


def write_report(
    runs: Sequence[Run | str | Path], out_dir: str | Path, mode: str = "greedy", paper: str = "none"
) -> Path:
    """Write ``report.md``, ``report.json`` and the curve PNGs into ``out_dir``; returns the Markdown path."""
    out = Path(out_dir)
    report = build_report(_as_runs(runs, mode), mode, paper)
    out.mkdir(parents=True, exist_ok=True)
    pngs = _draw_curves(report, out)
    report["pngs"] = [p.name for p in pngs]
    (out / "report.json").write_text(json.dumps(report, indent=2) + "\n")
    path = out / "report.md"
    path.write_text(render_markdown(report, pngs))
    return path
