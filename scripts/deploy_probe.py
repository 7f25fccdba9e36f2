"""What scripts/check_deploy.sh asks of a running compose stack, one subcommand per question.

Each subcommand prints what it measured on one line and exits 1 with the reason when the answer is no.
``targets``, ``rules`` and ``dashboard`` ask the stack's Prometheus (published on 127.0.0.1 by the compose file)
and need only the standard library; ``run-dir`` reads the run directory and is run inside the coma-dist image,
which has torch and PyYAML, with the ``runs`` volume mounted.

    python3 scripts/deploy_probe.py targets --workers 2 --timeout 180
    python3 scripts/deploy_probe.py rules docker/alerts.yml
    python3 scripts/deploy_probe.py dashboard docker/grafana/dashboards/coma.json
    python3 scripts/deploy_probe.py query 'coma_learner_workers_connected'
    python /probe/deploy_probe.py run-dir /runs/3m --min-win-rate 0.9
"""

from __future__ import annotations

import argparse
import json
import re
import sys
import time
import urllib.parse
import urllib.request
from collections import Counter
from pathlib import Path

PROMETHEUS = "http://127.0.0.1:9090"
# Panels whose series exist only once something went wrong (a labelled counter has no series before its first
# event): an empty answer there is a healthy run, not a broken query.
ONLY_ON_EVENTS = ("bad_messages_total", "episodes_dropped_total", "auth_failures_total", "checkpoint_failures_total")


class ProbeError(Exception):
    """A question the stack answered with no."""


def api(path: str, **params: str) -> dict:
    """One Prometheus HTTP API call; its `data`, or ProbeError with Prometheus' own error text."""
    url = f"{PROMETHEUS}/api/v1/{path}"
    if params:
        url += "?" + urllib.parse.urlencode(params)
    try:
        with urllib.request.urlopen(url, timeout=10) as response:
            body = json.load(response)
    except OSError as err:
        raise ProbeError(f"Prometheus at {PROMETHEUS} did not answer {path}: {err}") from err
    if body.get("status") != "success":
        raise ProbeError(f"Prometheus refused {path} {params}: {body.get('error')}")
    return body["data"]


def query(expr: str) -> list[dict]:
    """An instant query's series (vector results; a scalar answer counts as one series)."""
    data = api("query", query=expr)
    if data["resultType"] == "vector":
        return data["result"]
    return [{"metric": {}, "value": data["result"]}] if data["result"] else []


def targets_up() -> tuple[int, int, list[str]]:
    """Learner and worker targets whose last scrape worked, and the errors of the others."""
    active = api("targets", state="active")["activeTargets"]
    up = Counter(t["labels"]["job"] for t in active if t["health"] == "up")
    down = [t for t in active if t["health"] != "up"]
    errors = [f"{t['labels']['job']} {t['scrapeUrl']}: {t['lastError'] or t['health']}" for t in down]
    return up["coma-learner"], up["coma-worker"], errors


def cmd_targets(args: argparse.Namespace) -> str:
    deadline = time.monotonic() + args.timeout
    while True:
        try:
            learner, workers, errors = targets_up()
            if learner == 1 and workers == args.workers:
                return f"targets up: learner 1, workers {workers}"
        except ProbeError as err:
            learner, workers, errors = 0, 0, [str(err)]
        if time.monotonic() > deadline:
            raise ProbeError(
                f"after {args.timeout:.0f}s: learner targets up {learner}/1, "
                f"worker targets up {workers}/{args.workers}; " + ("; ".join(errors) or "no target discovered")
            )
        time.sleep(2)


def alert_names(rules_file: Path) -> list[str]:
    """The alert names of a rules file, read without a YAML parser (the host's python3 may have none)."""
    return re.findall(r"^\s*-\s*alert:\s*(\S+)", rules_file.read_text(), flags=re.MULTILINE)


def cmd_rules(args: argparse.Namespace) -> str:
    expected = alert_names(Path(args.rules_file))
    groups = api("rules")["groups"]
    loaded = {rule["name"]: rule for group in groups for rule in group["rules"] if rule["type"] == "alerting"}
    missing = sorted(set(expected) - set(loaded))
    broken = sorted(f"{name}: {rule.get('lastError')}" for name, rule in loaded.items() if rule.get("health") == "err")
    if missing or broken or not expected:
        raise ProbeError(f"alert rules: missing {missing or 'none'}, failing to evaluate {broken or 'none'}")
    firing = sorted(name for name, rule in loaded.items() if rule.get("state") == "firing")
    return (
        f"alert rules loaded: {len(loaded)} of {len(expected)} in {len(groups)} group(s), all evaluating; "
        f"firing now: {', '.join(firing) or 'none'}"
    )


def dashboard_queries(dashboard: Path) -> list[tuple[str, str]]:
    """(panel title, PromQL) for every target of every panel."""
    panels = json.loads(dashboard.read_text())["panels"]
    return [(p["title"], t["expr"]) for p in panels for t in p.get("targets", []) if t.get("expr")]


def cmd_dashboard(args: argparse.Namespace) -> str:
    queries = dashboard_queries(Path(args.dashboard))
    empty, optional_empty = [], []
    for title, expr in queries:
        if query(expr):
            continue
        (optional_empty if any(name in expr for name in ONLY_ON_EVENTS) else empty).append(f"{title}: {expr}")
    if empty:
        raise ProbeError(f"{len(empty)} of {len(queries)} dashboard queries returned no data: " + "; ".join(empty))
    answered = len(queries) - len(optional_empty)
    return f"dashboard queries with data: {answered} of {len(queries)}" + (
        f" (empty, no such event yet: {len(optional_empty)})" if optional_empty else ""
    )


def cmd_query(args: argparse.Namespace) -> str:
    series = query(args.expr)
    return " ".join(f"{s['metric'].get('instance', '')}={s['value'][1]}".lstrip("=") for s in series) or "none"


def check_metric_rows(rows: list[dict], eval_interval: int) -> list[str]:
    """Problems of a resumed run's metrics.jsonl: duplicates, rows out of order, evaluations missing or doubled."""
    problems = []
    seen = Counter(json.dumps(row, sort_keys=True) for row in rows)
    if dupes := sum(n - 1 for n in seen.values() if n > 1):
        problems.append(f"{dupes} duplicated row(s)")
    for kind in sorted({row.get("kind") for row in rows}):
        steps = [row["t_env"] for row in rows if row.get("kind") == kind and not row.get("final")]
        if any(b <= a for a, b in zip(steps, steps[1:], strict=False)):
            problems.append(f"{kind} rows not strictly increasing in t_env")
    evals = [row["t_env"] // eval_interval for row in rows if row.get("kind") == "eval" and not row.get("final")]
    if evals and evals != list(range(evals[-1] + 1)):
        problems.append(f"evaluations missing or doubled: intervals {evals}")
    if sum(1 for row in rows if row.get("kind") == "eval" and row.get("final")) != 1:
        problems.append("not exactly one final evaluation row")
    return problems


def cmd_run_dir(args: argparse.Namespace) -> str:
    import torch  # the image's; this subcommand runs there
    import yaml

    run = Path(args.run_dir)
    summary = json.loads((run / "summary.json").read_text())
    config = yaml.safe_load((run / "config.yaml").read_text())
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines() if line.strip()]
    problems = check_metric_rows(rows, int(config["eval"]["interval"]))
    checkpoints = sorted((run / "checkpoints").glob("*.pt"))
    for path in checkpoints:
        try:
            torch.load(path, map_location="cpu", weights_only=True)
        except Exception as err:  # noqa: BLE001 - any failure to load is the finding
            problems.append(f"checkpoint {path.name} does not load: {err}")
    if not checkpoints:
        problems.append("no checkpoint")
    if summary.get("interrupted") or summary.get("error") or summary["env_steps"] < config["t_max"]:
        problems.append(f"the run did not finish: {summary.get('error') or summary['env_steps']} of {config['t_max']}")
    win = summary["final_greedy_win_rate"]
    if win is None or win < args.min_win_rate:
        problems.append(f"final greedy win rate {win} < {args.min_win_rate}")
    figures = (
        f"{summary['env_steps']:,} env steps, final greedy win rate {win:.3f}, {len(rows)} metric rows, "
        f"{len(checkpoints)} checkpoints load, training {summary['wall_s']:.0f}s"
    )
    if problems:
        raise ProbeError(f"{figures}; " + "; ".join(problems))
    return figures


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)
    targets = sub.add_parser("targets", help="wait until Prometheus scrapes the learner and every worker")
    targets.add_argument("--workers", type=int, required=True)
    targets.add_argument("--timeout", type=float, default=180.0)
    targets.set_defaults(run=cmd_targets)
    rules = sub.add_parser("rules", help="every alert of the rules file loaded and evaluating")
    rules.add_argument("rules_file")
    rules.set_defaults(run=cmd_rules)
    dashboard = sub.add_parser("dashboard", help="the Grafana dashboard's queries return data")
    dashboard.add_argument("dashboard")
    dashboard.set_defaults(run=cmd_dashboard)
    one = sub.add_parser("query", help="one instant query's values by instance")
    one.add_argument("expr")
    one.set_defaults(run=cmd_query)
    run_dir = sub.add_parser("run-dir", help="a finished run: summary, metrics rows, checkpoints")
    run_dir.add_argument("run_dir")
    run_dir.add_argument("--min-win-rate", type=float, default=0.9)
    run_dir.set_defaults(run=cmd_run_dir)
    return p


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    try:
        print(args.run(args))
    except ProbeError as err:
        print(f"FAIL: {err}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
