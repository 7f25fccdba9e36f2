"""The daemons' log lines: plain, text (timestamp and level) and JSON, and the flag that picks one."""

from __future__ import annotations

import json

import pytest

from coma_dist.service import logs
from coma_dist.service.logs import format_line, set_log_format

NOON = 1798113600.25  # 2026-12-24T12:00:00.250Z


def test_each_format_of_one_line():
    assert format_line("coma-learner", "listening", fmt="plain") == "coma-learner: listening"
    assert format_line("coma-learner", "listening", "warning", "text", NOON) == (
        "2026-12-24T12:00:00.250Z WARNING coma-learner: listening"
    )
    record = json.loads(format_line("coma-worker w0", 'a "quoted" word', "error", "json", NOON))
    assert record == {
        "ts": "2026-12-24T12:00:00.250Z",
        "level": "error",
        "source": "coma-worker w0",
        "msg": 'a "quoted" word',
    }
    assert format_line("", "[ 10.0%] t_env 1,000", fmt="text", now=NOON).endswith("INFO    [ 10.0%] t_env 1,000")


@pytest.fixture
def restore_format(monkeypatch):
    monkeypatch.setenv("COMA_LOG_FORMAT", logs._format)
    yield
    set_log_format("plain")


def test_the_daemons_flag_sets_the_format_and_an_unknown_one_is_refused(tmp_path, capsys, restore_format):
    from coma_dist.learner.cli import main

    run = tmp_path / "run"
    run.mkdir()
    (run / "metrics.jsonl").write_text('{"t_env": 7}\n')
    argv = ["configs/3m.yaml", f"run_dir={run}", "--metrics-port", "0", "--quiet", "--log-format", "json"]
    assert main(argv) == 2  # a held run directory: the error line, as JSON
    record = json.loads(capsys.readouterr().err.strip().splitlines()[-1])
    assert record["level"] == "error" and record["source"] == "coma-learner" and "already holds a run" in record["msg"]
    with pytest.raises(ValueError, match="log format must be one of plain, text, json"):
        set_log_format("xml")
