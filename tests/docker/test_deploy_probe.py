"""scripts/deploy_probe.py: what scripts/check_deploy.sh accepts as a finished run and a working Prometheus.

The script itself needs a Docker engine (minutes); these pin the judgements it makes on what the engine returns.
"""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def probe():
    spec = importlib.util.spec_from_file_location("deploy_probe", ROOT / "scripts" / "deploy_probe.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules["deploy_probe"] = module
    spec.loader.exec_module(module)
    return module


def clean_run() -> list[dict]:
    """A resumed run's rows as the driver writes them: an evaluation every 10k steps, train rows between, a final."""
    rows = []
    for k in range(5):
        rows.append({"kind": "eval", "t_env": k * 10_000 + 37 * k, "final": False, "greedy_win_rate": k / 5})
        rows += [{"kind": "train", "t_env": k * 10_000 + step, "loss": step} for step in (3_000, 7_000)]
    rows.append({"kind": "eval", "t_env": 50_100, "final": True, "greedy_win_rate": 0.95})
    return rows


def test_a_clean_run_has_no_problem(probe):
    assert probe.check_metric_rows(clean_run(), eval_interval=10_000) == []


def test_a_row_written_twice_is_found(probe):
    rows = clean_run()
    rows.insert(3, dict(rows[2]))
    problems = probe.check_metric_rows(rows, eval_interval=10_000)
    assert any("1 duplicated row" in p for p in problems) and any("train rows not strictly" in p for p in problems)


def test_rows_out_of_order_are_found(probe):
    rows = clean_run()
    rows[1], rows[2] = rows[2], rows[1]
    assert probe.check_metric_rows(rows, eval_interval=10_000) == ["train rows not strictly increasing in t_env"]


def test_an_evaluation_missing_or_doubled_is_found(probe):
    missing = [row for row in clean_run() if not (row["kind"] == "eval" and row["t_env"] == 20_074)]
    assert probe.check_metric_rows(missing, eval_interval=10_000) == [
        "evaluations missing or doubled: intervals [0, 1, 3, 4]"
    ]
    doubled = clean_run()
    doubled.insert(4, {"kind": "eval", "t_env": 10_500, "final": False, "greedy_win_rate": 0.1})
    assert "evaluations missing or doubled" in " ".join(probe.check_metric_rows(doubled, eval_interval=10_000))


def test_a_run_without_its_final_evaluation_is_found(probe):
    rows = clean_run()[:-1]
    assert probe.check_metric_rows(rows, eval_interval=10_000) == ["not exactly one final evaluation row"]


def test_the_probe_asks_for_every_alert_and_every_dashboard_query(probe):
    rules = yaml.safe_load((ROOT / "docker" / "alerts.yml").read_text())
    names = [rule["alert"] for group in rules["groups"] for rule in group["rules"]]
    assert probe.alert_names(ROOT / "docker" / "alerts.yml") == names and len(names) >= 10
    path = ROOT / "docker" / "grafana" / "dashboards" / "coma.json"
    exprs = [t["expr"] for p in json.loads(path.read_text())["panels"] for t in p.get("targets", [])]
    assert [expr for _, expr in probe.dashboard_queries(path)] == exprs
    # only the counters that exist after their first event may be empty in a healthy run
    optional = [e for e in exprs if any(name in e for name in probe.ONLY_ON_EVENTS)]
    assert all("by (" in e or "increase(" in e for e in optional) and len(optional) < len(exprs) // 3
