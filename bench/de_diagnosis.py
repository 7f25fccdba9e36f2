"""Why DE helps or not: the evidence in DE runs' metrics, per map (read only; trains nothing).

    python bench/de_diagnosis.py runs/de_coma_1m            # every run directory with DE records under it
    python bench/de_diagnosis.py runs/de_coma_1m --out docs/results/de_vs_coma_today

For each run with ``kind: de`` rows (DE-COMA, or any algorithm with ``de.enabled``), from its
metrics.jsonl and summary.json:

* **budget share**: fitness env steps / all env steps the run played;
* **adoption**: invocations whose best member replaced the actor;
* **signal**: the initial population's fitness spread on the selection battles (best - worst of
  generation 0, the actor and its sigma-perturbations), and the share of later generations whose
  members all scored within 1e-3 of each other ("tied": trials that play those battles exactly as
  their parents do, so one-to-one selection is decided by float rounding);
* **what the operators found**: best fitness after the rounds minus the best of generation 0;
* **winner's curse**: the best member's fitness on the selection battles minus its fitness on the
  validation battles (``de.reentry=validated``), and its margin over the actor there;
* **effect**: the change of the greedy test win rate from the evaluation before an invocation to
  the one after it, for invocations that adopted a member and for those that did not.

Means over a map's runs; writes ``diagnosis.md`` (and ``.json``) to ``--out`` when given.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

TIED = 1e-3  # members within this of each other on the same battles played them alike


def read_jsonl(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def win_change(evals: list[tuple[int, float]], t_env: int) -> float | None:
    """Greedy test win rate at the first evaluation after ``t_env`` minus the last one at or before it."""
    before = [w for t, w in evals if t <= t_env]
    after = [w for t, w in evals if t > t_env]
    return after[0] - before[-1] if before and after else None


def diagnose_run(run: Path) -> dict | None:
    """The figures above for one run directory (None when it has no DE rows)."""
    rows = read_jsonl(run / "metrics.jsonl")
    de = [r for r in rows if r.get("kind") == "de"]
    if not de:
        return None
    summary = json.loads((run / "summary.json").read_text())
    evals = [(r["t_env"], r["greedy_win_rate"]) for r in rows if r.get("kind") == "eval" and "greedy_win_rate" in r]
    invocations = [r for r in de if r["event"] == "reentry"]
    first = {r["invocation"]: r for r in de if r["event"] == "population"}
    gens = [r for r in de if r["event"] == "generation"]
    last = {r["invocation"]: r for r in gens}
    fitness_steps = int(summary.get("de_env_steps", 0))
    adopted = [r for r in invocations if r.get("replaced_actor")]
    curse = [r["best_fitness"] - r["validated_fitness"] for r in invocations if "validated_fitness" in r]
    margin = [r["validated_fitness"] - r["actor_fitness"] for r in invocations if "validated_fitness" in r]
    return {
        "run": run.name,
        "map": summary.get("map"),
        "algo": summary.get("algo"),
        "curve_mean_win_rate": summary.get("curve_mean_win_rate"),
        "budget_share": fitness_steps / max(1, fitness_steps + int(summary.get("env_steps", 0))),
        "invocations": len(invocations),
        "adopted": len(adopted),
        "initial_spread": _mean([r["best_fitness"] - r["worst_fitness"] for r in first.values()]),
        "tied_generations": _mean([float(r["best_fitness"] - r["worst_fitness"] < TIED) for r in gens]),
        "operator_gain": _mean([last[k]["best_fitness"] - first[k]["best_fitness"] for k in last if k in first]),
        "winners_curse": _mean(curse),
        "validated_margin": _mean(margin),
        "win_change_adopted": _mean([win_change(evals, r["t_env"]) for r in adopted]),
        "win_change_kept": _mean([win_change(evals, r["t_env"]) for r in invocations if not r.get("replaced_actor")]),
        "diversity_first_last": (
            _mean([r["diversity"] for r in first.values()]),
            _mean([r["diversity"] for r in gens]),
        ),
    }


def _mean(values: list) -> float | None:
    finite = [v for v in values if v is not None and np.isfinite(v)]
    return float(np.mean(finite)) if finite else None


def by_map(runs: list[dict]) -> dict[str, dict]:
    """Each figure averaged over a map's runs (adoptions and invocations summed)."""
    out: dict[str, dict] = {}
    for map_name in sorted({r["map"] for r in runs}):
        mine = [r for r in runs if r["map"] == map_name]
        keys = [k for k in mine[0] if k not in ("run", "map", "algo", "invocations", "adopted", "diversity_first_last")]
        row = {k: _mean([r[k] for r in mine]) for k in keys}
        row.update(
            runs=len(mine),
            invocations=sum(r["invocations"] for r in mine),
            adopted=sum(r["adopted"] for r in mine),
            diversity_first=_mean([r["diversity_first_last"][0] for r in mine]),
            diversity_last=_mean([r["diversity_first_last"][1] for r in mine]),
        )
        out[map_name] = row
    return out


def _fmt(x: float | None, digits: int = 2) -> str:
    return "-" if x is None else f"{x:.{digits}f}"


def markdown(maps: dict[str, dict]) -> str:
    head = (
        "| map | runs | fitness share of env steps | adopted / invocations | initial spread | tied generations "
        "| operator gain | winner's curse | validated margin | win change adopted / kept | diversity first / last |"
    )
    lines = [head, "|" + " --- |" * 11]
    for name, r in maps.items():
        lines.append(
            f"| {name} | {r['runs']} | {_fmt(r['budget_share'], 3)} | {r['adopted']} / {r['invocations']} "
            f"| {_fmt(r['initial_spread'])} | {_fmt(r['tied_generations'])} | {_fmt(r['operator_gain'])} "
            f"| {_fmt(r['winners_curse'])} | {_fmt(r['validated_margin'])} "
            f"| {_fmt(r['win_change_adopted'])} / {_fmt(r['win_change_kept'])} "
            f"| {_fmt(r['diversity_first'])} / {_fmt(r['diversity_last'])} |"
        )
    return "\n".join(lines) + "\n"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("roots", nargs="+", type=Path, help="run directories, or folders holding them")
    ap.add_argument("--out", type=Path, help="write diagnosis.md and diagnosis.json here")
    args = ap.parse_args()
    dirs = sorted({p.parent for root in args.roots for p in root.glob("**/metrics.jsonl")})
    runs = [d for d in (diagnose_run(p) for p in dirs if (p / "summary.json").exists()) if d is not None]
    if not runs:
        print("de_diagnosis: no finished run with DE records under " + ", ".join(map(str, args.roots)), file=sys.stderr)
        return 1
    maps = by_map(runs)
    text = markdown(maps)
    print(text)
    if args.out:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "diagnosis.md").write_text(text)
        (args.out / "diagnosis.json").write_text(json.dumps({"maps": maps, "runs": runs}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
