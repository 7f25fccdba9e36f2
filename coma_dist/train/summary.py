"""The figures a finished run reports: its summary (final and curve statistics) and the closing line."""

from __future__ import annotations

import numpy as np


def summary_line(summary: dict) -> str:
    """The one-line result both ``coma train`` and ``coma-learner`` print at the end."""
    ret = summary.get("final_return")
    ret_text = f", return {ret:.3f}" if isinstance(ret, float) else ""  # what a user env without wins scores
    return (
        f"done: {summary['env_steps']:,} env steps in {summary['wall_s']:.0f}s "
        f"({summary['env_steps_per_s']:,.0f}/s); final {summary['curve_mode']} win rate "
        f"{summary['final_win_rate']}{ret_text}; run dir {summary['run_dir']}"
    )


def summarise(records: list[dict], t_env: int, episodes: int, updates: int, wall_s: float) -> dict:
    """Final figures plus the DE-COMA paper's statistic: mean/std/max/min of the test win-rate curve.

    The curve is the scheduled evaluations; the final (larger) evaluation is reported on its own
    and left out of the curve, as ``coma report`` does (it is the curve only when there is nothing else).
    """
    evals = [r for r in records if r.get("kind") == "eval"]
    mode = "greedy" if evals and "greedy_win_rate" in evals[-1] else "sampled"
    points = [r for r in evals if not r.get("final")] or evals
    curve = np.array([r[f"{mode}_win_rate"] for r in points if f"{mode}_win_rate" in r], dtype=np.float64)
    last = _final_record(evals)
    train = [r for r in records if r.get("kind") == "train"]
    return {
        "env_steps": t_env,
        "episodes": episodes,
        "updates": updates,
        "wall_s": wall_s,
        "env_steps_per_s": t_env / wall_s if wall_s > 0 else 0.0,
        "curve_mode": mode,
        "final_win_rate": last.get(f"{mode}_win_rate"),
        "final_return": last.get(f"{mode}_return"),
        "final_greedy_win_rate": last.get("greedy_win_rate"),
        "final_sampled_win_rate": last.get("sampled_win_rate"),
        "curve_mean_win_rate": float(curve.mean()) if curve.size else None,
        "curve_std_win_rate": float(curve.std()) if curve.size else None,
        "curve_max_win_rate": float(curve.max()) if curve.size else None,
        "curve_min_win_rate": float(curve.min()) if curve.size else None,
        "mean_return": float(np.mean([r[f"{mode}_return"] for r in points])) if points else None,
        "nonfinite_skips": int(train[-1].get("nonfinite_skips", 0)) if train else 0,
    }


def _final_record(evals: list[dict]) -> dict:
    """The final evaluation when one is as recent as the last periodic one, else the last evaluation.

    A final test (``eval.final_episodes`` battles) is the steadier figure; a smaller periodic one
    logged at the same t_env, or earlier, never stands in for it.
    """
    if not evals:
        return {}
    finals = [r for r in evals if r.get("final")]
    latest = max(r.get("t_env", 0) for r in evals)
    if finals and finals[-1].get("t_env", 0) >= latest:
        return finals[-1]
    return evals[-1]
