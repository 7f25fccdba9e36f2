"""coma-learner's command line: a held run directory, a taken port and IPv6 addresses are told apart."""

from __future__ import annotations

import socket
import threading

import zmq
from coma_dist.learner.cli import build_parser, flag_overrides, main

from coma_dist.loader import load_config
from coma_dist.wire.sockets import Endpoints, bind_learner


def test_fresh_learner_refuses_a_held_run_directory(tmp_path, capsys):
    run = tmp_path / "run"
    run.mkdir()
    (run / "metrics.jsonl").write_text('{"t_env": 7}\n')
    assert (
        main(
            [
                "configs/3m.yaml",
                f"run_dir={run}",
                "--episode-port",
                "0",
                "--param-port",
                "0",
                "--control-port",
                "0",
                "--metrics-port",
                "0",
                "--quiet",
            ]
        )
        == 2
    )
    err = capsys.readouterr().err
    assert "coma-learner: error:" in err and "already holds a run" in err and "--resume" in err
    assert (run / "metrics.jsonl").read_text() == '{"t_env": 7}\n'


def test_a_taken_port_leaves_no_socket_open_so_the_learner_exits_at_once():
    """Before: the sockets made before the failed bind stayed open and the context's term() (the learner's exit
    path, coma-learner then exits 2) waited for them for ever."""
    taken = socket.socket()
    taken.bind(("127.0.0.1", 0))
    taken.listen()
    ctx = zmq.Context()
    try:
        bind_learner(ctx, Endpoints("127.0.0.1", 0, 0, taken.getsockname()[1]), 1 << 20)
    except zmq.ZMQError as exc:  # its traceback holds the frames that made the sockets, as on the learner's exit
        failed = exc
    taken.close()
    assert "Address already in use" in str(failed) and failed.__traceback__ is not None
    ender = threading.Thread(target=ctx.term, daemon=True)
    ender.start()
    ender.join(20)
    assert not ender.is_alive(), "a socket of the failed bind is still open"


def test_an_ipv6_address_is_a_host_not_a_yaml_mapping():
    """``--bind ::`` became cluster.host={':': None} ('expected str, got dict'); ``::1`` is loopback."""
    cfg = load_config(None, [*flag_overrides(build_parser().parse_args(["--bind", "::", "--insecure"]))])
    assert cfg.cluster.host == "::" and load_config(None, ["cluster.host=::1"]).cluster.host == "::1"
    assert load_config(None, ["env.args={reward_win: 300}"]).env.args == {"reward_win": 300}  # braces: a mapping
    ctx = zmq.Context()
    try:
        sockets = bind_learner(ctx, Endpoints("::1", 0, 0, 0), 1 << 20)  # binds, as 127.0.0.1 does
        assert sockets.endpoints.control_port > 0
        sockets.close()
    finally:
        ctx.destroy(linger=0)
