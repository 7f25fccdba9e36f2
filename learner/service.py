"""``coma-learner``: bind, validate, train with the inline trainer's update code, publish, evaluate, checkpoint.

Messages this role sends: ``welcome`` / ``refuse`` (answer to a hello), ``heartbeat``
(every interval, to every live worker), ``params`` (after every update, PUB),
``eval_task`` (test evaluations, to idle workers), ``bye`` (shutdown, or to a worker
it does not know). One loop, one thread:

    pump sockets -> expire silent workers and late tasks -> hand out tasks
    -> if the intake holds a batch: train, bump the version, publish -> log, checkpoint

Training maths is ``coma_dist.algo.learner`` (the same object the inline trainer
uses) on batches made by ``coma_dist.train.episodes.episodes_to_batch``. While an
update runs, libzmq keeps receiving in its own I/O thread, up to the high-water marks.
"""

from __future__ import annotations

import json
import math
import os
import queue
import secrets
import sys
import time
from collections import deque
from pathlib import Path

import numpy as np
import torch
import zmq
from coma_dist.learner.control import ControlPlane, Snapshot
from coma_dist.learner.intake import EpisodeIntake
from coma_dist.learner.tasks import summarise_job

from coma_dist.algo.learner import NonFiniteError, make_learner
from coma_dist.algo.schedules import epsilon_at
from coma_dist.config import Config, config_to_dict, save_config
from coma_dist.envs.factory import make_env
from coma_dist.metrics import LearnerMetrics, start_metrics_server, stop_metrics_server
from coma_dist.nn.actor import flat_parameters, load_flat_parameters
from coma_dist.service.http import Health
from coma_dist.service.process import StopFlag
from coma_dist.service.ratelog import RateLimitedLog
from coma_dist.train.episodes import action_frequencies, episodes_to_batch
from coma_dist.train.evaluate import evaluation_cost_note
from coma_dist.train.lifecycle import EVAL_SEED_OFFSET, RunLifecycle, next_multiple, resolve_device
from coma_dist.train.progress import Progress
from coma_dist.train.run_dir import RunDir, check_resumable, default_run_dir, env_label, load_checkpoint
from coma_dist.wire import messages as m
from coma_dist.wire.base import PROTOCOL_VERSION, Limits, Message, WireError
from coma_dist.wire.codec import decode, encode, encode_single
from coma_dist.wire.episodes import make_spec, unpack_episodes
from coma_dist.wire.handshakes import LEARNER_HINTS, HandshakeWatch
from coma_dist.wire.sockets import Endpoints, LearnerSockets, bind_learner, check_exposure

EVAL_SEED_STRIDE = 100_003  # evaluation k plays battles seeded base + k * stride
MAX_EPISODES_PER_MESSAGE = 256
DRAIN_PER_PUMP = 64
class LearnerService(RunLifecycle):
    def __init__(self, cfg: Config, quiet: bool = False, endpoints_file: str | None = None,
                 stop: StopFlag | None = None) -> None:
        super().__init__()
        check_exposure(cfg.cluster)
        self.cfg, self.c, self.quiet = cfg, cfg.cluster, quiet
        self.health = Health(cfg.cluster.health_timeout_s)
        self.denied_keys: queue.SimpleQueue[bytes] = queue.SimpleQueue()  # filled by the ZAP thread
        self.handshakes: HandshakeWatch | None = None
        self.metrics_port = 0
        self.endpoints_file = endpoints_file
        self.stop = stop if stop is not None else StopFlag()
        self.device = resolve_device(cfg.device)
        probe = make_env(cfg.env, seed=cfg.seed, n_envs=1)  # before the run directory: a failed start leaves none
        self.info = probe.get_env_info()
        self.run = RunDir(default_run_dir(cfg))
        if note := evaluation_cost_note(cfg, self.info["episode_limit"]):
            self._say(f"note: {note}")
        self.spec = make_spec(cfg.env.name, cfg.env.map, self.info)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(cfg.seed)
            self.learner = make_learner(cfg, self.info, self.device)
        self.session = secrets.token_hex(8)
        self.version = self.eval_index = 0
        self.metrics = LearnerMetrics(de=cfg.algo == "de_coma")  # the coma_learner_de_* families only for DE-COMA
        self.metrics.set_build_info(PROTOCOL_VERSION)
        self.metrics.set_run_info(run=self.run.root.name, algo=cfg.algo, env=cfg.env.name, map=env_label(cfg.env))
        self.metrics.workers_expected.set(self.c.expected_workers)
        self._skips_exported = 0  # the learner's nonfinite_skips already in coma_learner_nonfinite_skips_total
        self.limits = Limits(max_message_bytes=self.c.max_message_bytes)
        self.recent: deque[tuple[float, bool, int]] = deque(maxlen=200)
        self.log = RateLimitedLog("coma-learner")
        self.control = ControlPlane(cfg, self.session, self.spec, self._send_control, self.metrics, self._snapshot,
                                    self._say, self.log, on_job_done=self.on_job_done)
        self.roster, self.tasks = self.control.roster, self.control.tasks
        self.intake = EpisodeIntake(self._intake_capacity(), self.c.max_policy_lag)
        self._stale_exported = 0
        self.sockets: LearnerSockets | None = None
        self.ctx: zmq.Context | None = None
        self.auth = None
        self.de = None
        if cfg.algo == "de_coma":  # DE-COMA: fitness battles go to the workers as evaluation tasks
            from coma_dist.train.de_coordinator import DECoordinator

            self.de = DECoordinator(cfg, self.learner.actor, self._submit_fitness)
        self.de_env_steps = 0
        self.final_record: dict | None = None
        self.cpu_started = time.process_time()
        self.busy_s = 0.0  # seconds in training updates in this process

    # ------------------------------------------------------------ sockets
    def bind(self) -> Endpoints:
        c = self.c
        self.ctx = zmq.Context()
        keys = None
        if c.curve:
            from coma_dist.wire.auth import load_server_keys, start_authenticator

            keys = load_server_keys(c.keys_dir, c.server_key_file, c.allowed_keys)
            self.auth = start_authenticator(self.ctx, keys, on_denied=self.denied_keys.put)
        self.sockets = bind_learner(self.ctx, Endpoints(c.host, c.episode_port, c.param_port, c.control_port),
                                    c.max_message_bytes, keys)
        if keys is not None:
            self.handshakes = HandshakeWatch({"control": self.sockets.control})  # every worker dials it first
        ends = self.sockets.endpoints
        if c.metrics_port or self.endpoints_file:
            self.metrics_port = start_metrics_server(c.metrics_port, self.metrics.registry, c.metrics_host,
                                                     self.health)
        else:
            self.metrics_port = 0
        if self.endpoints_file:
            Path(self.endpoints_file).write_text(json.dumps(
                {"host": ends.host, "episode_port": ends.episode_port, "param_port": ends.param_port,
                 "control_port": ends.control_port, "metrics_port": self.metrics_port, "pid": os.getpid(),
                 "session": self.session}))
        return ends

    def _count_auth_failures(self) -> None:
        """Refused handshakes: keys the allow-list denied (named, rate-limited) and failures the monitors saw."""
        while not self.denied_keys.empty():
            key = self.denied_keys.get_nowait().decode(errors="replace")
            self.metrics.auth_failures.labels(reason="unknown_key").inc()
            self.log(f"auth:{key}", f"refused a worker: its public key {key} is not in the allow-list "
                                    f"({self.c.allowed_keys or self.c.keys_dir})")
        for socket, outcome in self.handshakes.poll() if self.handshakes is not None else []:
            if outcome in ("ok", "unknown_key"):  # unknown_key: counted above, with the key
                continue
            self.metrics.auth_failures.labels(reason=outcome).inc()
            self.log(f"auth:{outcome}", f"a CURVE handshake failed on the {socket} socket: {LEARNER_HINTS[outcome]}")

    def close(self) -> None:
        if self.metrics_port:
            stop_metrics_server(self.metrics_port)
            self.metrics_port = 0
        if self.handshakes is not None:
            self.handshakes.close()
            self.handshakes = None
        if self.sockets is not None:
            self.sockets.close()
            self.sockets = None
        if self.auth is not None:
            self.auth.stop()
            self.auth = None
        if self.ctx is not None:
            self.ctx.term()
            self.ctx = None

    def _send_control(self, identity: bytes, msg: Message) -> bool:
        frames = encode(msg)
        try:
            self.sockets.control.send_multipart([identity, *frames], flags=zmq.NOBLOCK, copy=False)
        except zmq.ZMQError:  # EHOSTUNREACH (gone) or EAGAIN (its queue is full): it will time out
            return False
        self.metrics.wire_sent_bytes.labels(socket="control").inc(sum(len(f) for f in frames))
        return True

    def _snapshot(self) -> Snapshot:
        return Snapshot(self._params(), self.version, self.epsilon(), config_to_dict(self.cfg), self.spec)

    def _intake_capacity(self) -> int:
        """The credit budget plus a message of slack per worker (late sends of revoked credit)."""
        return self.control.budget() + self.c.episodes_per_message * (1 + len(self.roster))

    @property
    def eval_env_steps(self) -> int:
        return self.control.eval_env_steps

    def _params(self) -> np.ndarray:
        return flat_parameters(self.learner.actor).cpu().numpy().astype(np.float32)

    def epsilon(self) -> float:
        return float(epsilon_at(self.cfg.exploration, self.t_env, self.episodes))

    def publish(self) -> None:
        msg = m.make(m.PARAMS, sender="learner", seq=self.version, arrays={"params": self._params()},
                     session=self.session, version=self.version, epsilon=self.epsilon())
        frame = encode_single(msg)
        try:
            self.sockets.params.send(frame, flags=zmq.NOBLOCK, copy=False)
        except zmq.Again:
            return
        self.metrics.param_broadcasts.inc()
        self.metrics.wire_sent_bytes.labels(socket="params").inc(len(frame))
        self.metrics.policy_version.set(self.version)

    # ------------------------------------------------------------ receiving
    def _bad(self, socket: str, err: WireError) -> None:
        self.metrics.bad_messages.labels(socket=socket, reason=err.reason).inc()
        self.log(f"{socket}:{err.reason}", f"dropped a bad {socket} message ({err})")

    def pump(self, timeout_ms: int) -> None:
        """Wait up to ``timeout_ms`` for traffic, then drain what is there (episodes only while not full)."""
        socks = self.sockets
        self.health.tick()
        self._count_auth_failures()
        poller = zmq.Poller()
        poller.register(socks.control, zmq.POLLIN)
        if not self.intake.full:
            poller.register(socks.episodes, zmq.POLLIN)
        ready = dict(poller.poll(timeout_ms))
        if socks.control in ready:
            self._drain_control()
        if socks.episodes in ready:
            for _ in range(DRAIN_PER_PUMP):
                if self.intake.full:
                    break
                try:
                    frames = socks.episodes.recv_multipart(flags=zmq.NOBLOCK, copy=False)
                except zmq.Again:
                    break
                self._guarded("episodes", self.on_episodes, frames)
        self.metrics.intake_depth.set(len(self.intake))

    def on_episodes(self, frames: list) -> None:
        self.metrics.wire_received_bytes.labels(socket="episodes").inc(sum(len(f) for f in frames))
        try:
            msg = decode(frames, self.limits)
            if msg.type != m.EPISODES:
                raise WireError("type", f"{msg.type!r} on the episode socket")
            if msg.body["session"] != self.session:
                self.metrics.episodes_dropped.labels(reason="session").inc(len(msg.arrays["lengths"]))
                return
            declared = len(msg.arrays["lengths"])
            if not self.control.accept_episodes(msg.sender, declared):  # unknown sender, or beyond its credit
                self.metrics.episodes_dropped.labels(reason="no_credit").inc(declared)
                self.log("no_credit", f"dropped {declared} episodes from {msg.sender[:40]!r} beyond its credit")
                return
            # the credit is spent by the worker whether or not the contents pass
            episodes = unpack_episodes(msg, self.spec, self.version, MAX_EPISODES_PER_MESSAGE)
        except WireError as err:
            self._bad("episodes", err)
            return
        self.intake.add(episodes)
        self.metrics.episodes_received.inc(len(episodes))
        self.metrics.env_steps_received.inc(sum(e["length"] for e in episodes))

    def on_control(self, frames: list) -> None:
        if len(frames) < 2:
            self._bad("control", WireError("frames", "no routing id"))
            return
        identity = bytes(frames[0].buffer)
        self.metrics.wire_received_bytes.labels(socket="control").inc(sum(len(f) for f in frames))
        try:
            msg = decode(frames[1:], self.limits)
        except WireError as err:
            self._bad("control", err)
            if err.reason == "version":
                self.control.refuse(identity, "protocol",
                                    f"protocol mismatch ({err}); upgrade the worker or the learner")
            return
        self.control.on_message(identity, msg)

    # ------------------------------------------------------------ housekeeping
    def housekeeping(self) -> None:
        """The control plane's turn: liveness, tasks, credit within the budget, heartbeats."""
        self.control.housekeeping(len(self.intake), self.version)
        self.intake.capacity = self._intake_capacity()
        self.metrics.credit_budget.set(self.control.budget())

    def submit_evaluation(self, final: bool = False) -> str:
        e = self.cfg.eval
        modes = [mode for mode, on in (("greedy", e.greedy), ("sampled", e.sampled)) if on] or ["greedy"]
        seed = self.cfg.seed + EVAL_SEED_OFFSET + self.eval_index * EVAL_SEED_STRIDE
        self.eval_index += 1
        job = self.tasks.submit("final" if final else "eval", self._params(), self.version,
                                e.final_episodes if final else e.episodes, seed, modes,
                                {"t_env": self.t_env, "episodes": self.episodes, "final": final})
        return job.id

    def _budget_extra(self) -> int:
        """Env steps besides training that count toward t_max (DE fitness with de.count_in_budget)."""
        return self.de_env_steps if self.de is not None and self.cfg.de.count_in_budget else 0

    def _submit_fitness(self, params: np.ndarray, episodes: int, seed: int, meta: dict) -> str:
        mode = "greedy" if self.cfg.de.greedy else "sampled"
        return self.tasks.submit("fitness", params, self.version, episodes, seed, [mode], meta).id

    def _evolve(self) -> None:
        """DE-COMA: start an invocation when due; log its generations; adopt its best member as a new version."""
        self.de.step(self.t_env)
        for record in self.de.take_records():
            self.run.log({**record, "de_env_steps": self.de_env_steps})
            if record["event"] != "reentry":
                self.metrics.de_generation.set(record["generation"])
                for stat in ("best", "mean", "worst"):
                    self.metrics.de_fitness.labels(stat=stat).set(record[f"{stat}_fitness"])
                self.metrics.de_diversity.set(record["diversity"])
        vector = self.de.take_result()
        if vector is not None:
            load_flat_parameters(self.learner.actor, torch.from_numpy(vector))
            self.metrics.de_replacements.inc()
            self.version += 1
            self.publish()

    def on_job_done(self, job) -> None:
        if job.kind == "fitness":
            if self.de is None or not self.de.owns(job.id):  # e.g. a job of an invocation lost to a resume
                self.metrics.eval_tasks.labels(event="late").inc()
                return
            returns = np.concatenate([r["returns"] for r in job.results.values()])
            self.de_env_steps += int(sum(int(np.sum(r["lengths"])) for r in job.results.values()))
            self.de.on_job_done(job.id, returns, self.t_env)
            self._evolve()
            return
        record = {"kind": "eval", "t_env": job.meta["t_env"], "episodes": job.meta["episodes"],
                  "final": job.meta["final"], "version": job.version}
        for mode, res in summarise_job(job).items():
            record[f"{mode}_win_rate"], record[f"{mode}_return"] = res["win_rate"], res["mean_return"]
            record[f"{mode}_length"] = res["mean_length"]
            record[f"{mode}_episodes"] = res["episodes"]
        first = "greedy" if "greedy_win_rate" in record else "sampled"
        self.last_test_win = record.get(f"{first}_win_rate")
        if self.last_test_win is not None:
            self.metrics.test_win.set(self.last_test_win)
        if job.meta["final"]:
            self.final_record = record
        else:
            self.run.log(record)

    # ------------------------------------------------------------ training
    def train_once(self, episodes: list[dict]) -> dict:
        started = time.perf_counter()
        lags = self.intake.last_oldest_lags
        batch = episodes_to_batch(episodes)
        steps = int(sum(e["length"] for e in episodes))
        self.t_env += steps
        self.episodes += len(episodes)
        epsilon = self.epsilon()
        try:
            stats = self.learner.train(batch.to(self.device), self.t_env, self.episodes)
        finally:  # NonFiniteError too: the skip that ended training is counted
            self._export_skips()
        self._export_health(stats)
        self.version += 1
        self.updates += 1
        self.publish()
        took = time.perf_counter() - started
        met = self.metrics
        met.updates.inc()
        met.update_duration.observe(took)
        met.busy_seconds.inc(took)
        self.busy_s += took
        met.env_steps_trained.inc(steps)
        met.episodes_trained.inc(len(episodes))
        met.batch_episodes.set(len(episodes))
        for lag in lags.tolist():
            met.policy_lag.observe(lag)
        for e in episodes:
            self.recent.append((e["return"], e["won"], e["length"]))
        returns = np.array([r for r, _, _ in self.recent])
        wins = np.array([w for _, w, _ in self.recent])
        met.rolling_return.set(float(returns.mean()))
        met.rolling_win.set(float(wins.mean()))
        return {"kind": "train", "t_env": self.t_env, "episodes": self.episodes, "version": self.version,
                "epsilon": epsilon, "train_win_rate": float(np.mean([e["won"] for e in episodes])),
                "train_return": float(np.mean([e["return"] for e in episodes])),
                "train_length": float(np.mean([e["length"] for e in episodes])),
                "policy_lag_mean": float(lags.mean()), "policy_lag_max": int(lags.max()),
                "workers": len(self.roster), "intake": len(self.intake), "update_s": took,
                "batch_episodes": len(episodes), "credit_budget": self.control.budget(),
                "action_freq": action_frequencies(batch, self.info["n_actions"]), **stats}

    def _export_skips(self) -> None:
        new = self.learner.counters["nonfinite_skips"] - self._skips_exported
        if new > 0:
            self.metrics.nonfinite_skips.inc(new)
        self._skips_exported = self.learner.counters["nonfinite_skips"]

    def _export_health(self, stats: dict) -> None:
        """The update's losses, gradient norms and entropy; a skipped (NaN) one leaves the last finite values."""
        met = self.metrics
        for gauge, key in ((met.critic_loss, "critic_loss"), (met.actor_loss, "actor_loss"),
                           (met.critic_grad_norm, "critic_grad_norm"), (met.actor_grad_norm, "actor_grad_norm"),
                           (met.policy_entropy, "entropy")):
            value = stats.get(key)
            if value is not None and math.isfinite(value):
                gauge.set(value)

    # ------------------------------------------------------------ checkpoints
    def on_checkpoint(self, outcome: str, seconds: float) -> None:
        if outcome == "ok":
            self.metrics.checkpoint_duration.observe(seconds)
            self.metrics.checkpoint_last_success.set(time.time())
        else:
            self.metrics.checkpoint_failures.labels(reason=outcome).inc()

    def _warn(self, text: str) -> None:
        print(f"coma-learner: {text}", file=sys.stderr, flush=True)

    def checkpoint_payload(self) -> dict:
        return {
            "learner": self.learner.state_dict(),
            "counters": {**self.counters(), "version": self.version, "eval_index": self.eval_index,
                         "eval_env_steps": self.eval_env_steps},
            "rng": {"torch": torch.random.get_rng_state()},
            "intake": self.intake.state_dict(),
            **({"de": self.de.state_dict(), "de_env_steps": self.de_env_steps} if self.de is not None else {}),
            "config": config_to_dict(self.cfg), "env_info": dict(self.info),
        }

    def resume(self) -> None:
        ckpt = load_checkpoint(self.run.root)
        check_resumable(ckpt, config_to_dict(self.cfg), dict(self.info))  # workers' battle counts may change
        self.learner.load_state_dict(ckpt["learner"])
        self._skips_exported = self.learner.counters["nonfinite_skips"]  # the metric counts this process's skips
        if (latest := self.run.latest_checkpoint()) is not None:  # the last good write, for the checkpoint-age alert
            self.metrics.checkpoint_last_success.set(latest.stat().st_mtime)
        c = ckpt["counters"]
        self.load_counters(c)
        self.version, self.eval_index = int(c["version"]), int(c["eval_index"])
        self.control.eval_env_steps = int(c["eval_env_steps"])
        torch.random.set_rng_state(ckpt["rng"]["torch"])
        self.intake.load_state_dict(ckpt["intake"])
        self._stale_exported = self.intake.dropped_stale
        if self.de is not None and "de" in ckpt:
            self.de.load_state_dict(ckpt["de"])
            self.de_env_steps = int(ckpt["de_env_steps"])
        self.after_resume()
        self._say(f"resumed from t_env {self.t_env:,} (version {self.version:,})")

    # ------------------------------------------------------------ the loop
    def serve(self) -> dict:
        """Train until t_max (or a stop signal); returns the run summary."""
        cfg = self.cfg
        if self.sockets is None:
            self.bind()
        if not self.run.config_path.exists() or self.t_env == 0:
            save_config(cfg, self.run.config_path)
        self.metrics.policy_version.set(self.version)
        progress = Progress(cfg.t_max, cfg.logging.progress_interval_s, self.t_env)
        next_ckpt = next_multiple(self.t_env, cfg.logging.checkpoint_interval)
        started = time.monotonic() - self.wall_s
        error = None
        self.publish()
        self.health.set_ready(True)
        try:
            while self.t_env + self._budget_extra() < cfg.t_max and not self.stop:
                k = self.control.batch_target()
                self.pump(0 if len(self.intake) >= k else 20)
                self.housekeeping()
                if cfg.eval.interval and self.t_env >= self.next_eval:
                    self.submit_evaluation()
                    self.next_eval = next_multiple(self.t_env, cfg.eval.interval)
                if self.de is not None:
                    self._evolve()
                batch = self.intake.take(k, self.version)
                self._count_stale()
                if batch is None:
                    continue
                self.housekeeping()  # credit for the room just made, before the update keeps this loop busy
                record = self.train_once(batch)
                self.wall_s = time.monotonic() - started
                record["steps_per_s"] = self.t_env / max(self.wall_s, 1e-9)
                record["wall_s"] = self.wall_s
                self.run.log(record)
                if not self.quiet:
                    progress.update(self.t_env, self.episodes, record["train_win_rate"], record["train_return"],
                                    record["epsilon"], self.last_test_win, extra=self._progress_extra())
                if cfg.logging.checkpoint_interval and self.t_env >= next_ckpt:
                    self.save_checkpoint()
                    next_ckpt = next_multiple(self.t_env, cfg.logging.checkpoint_interval)
        except NonFiniteError as exc:
            error = str(exc)
            self._say(f"stopping: {exc}")
        self.wall_s = time.monotonic() - started
        saved = self.save_checkpoint() is not None
        if self.stop or error:
            self.health.set_ready(False, "stopping")
            kept = "checkpoint saved" if saved else "the last checkpoint could not be written (see above)"
            self._say(f"stopping: {kept}" if self.stop else f"stopping after an error; {kept}")
            self.say_goodbye("learner stopping")  # not 'shutdown': the workers wait for a resumed learner
            return self.finish(interrupted=True, error=error)
        if not self.final_evaluation_done():  # a finished run resumed keeps its final test
            self.run_final_evaluation()
        if self.stop:  # stopped during the final evaluation: the workers wait for a resumed learner to finish it
            self.say_goodbye("learner stopping")
            return self.finish(interrupted=True)
        self.say_goodbye("shutdown")  # before the plots: a worker must not give up on a silent learner first
        return self.finish()

    def _count_stale(self) -> None:
        """Export the stale episodes ``intake.take`` dropped since the last call."""
        new = self.intake.dropped_stale - self._stale_exported
        if new:
            self.metrics.episodes_dropped.labels(reason="stale").inc(new)
            self._stale_exported = self.intake.dropped_stale

    def _progress_extra(self) -> str:
        lag = self.intake.lags.summary()
        return (f"workers {len(self.roster)} | lag p50 {lag['policy_lag_p50']:.0f} max {lag['policy_lag_max']:.0f} "
                f"| intake {len(self.intake)} | batch {self.control.batch_target()}")

    def run_final_evaluation(self) -> None:
        """The final test on workers; the learner keeps serving control traffic while it waits."""
        self.submit_evaluation(final=True)
        deadline = time.monotonic() + 2 * self.c.eval_task_timeout_s
        warned = False
        while self.final_record is None and time.monotonic() < deadline and not self.stop:
            self.pump_control_only(50)
            self.housekeeping()
            if not self.roster.workers and not warned and time.monotonic() > deadline - self.c.eval_task_timeout_s:
                self._say("final evaluation: waiting for a worker")
                warned = True
        if self.final_record is not None:
            self.run.log(self.final_record)
        elif self.stop:
            self._say("stopped during the final evaluation; resume to run it")
        else:
            self._say("final evaluation did not complete (no worker answered); the run is marked interrupted: "
                      "resume it with workers to finish")

    def pump_control_only(self, timeout_ms: int) -> None:
        self.health.tick()
        self._count_auth_failures()
        if self.sockets.control.poll(timeout_ms, zmq.POLLIN):
            self._drain_control()

    def _drain_control(self) -> None:
        for _ in range(DRAIN_PER_PUMP):
            try:
                frames = self.sockets.control.recv_multipart(flags=zmq.NOBLOCK, copy=False)
            except zmq.Again:
                break
            self._guarded("control", self.on_control, frames)

    def _guarded(self, socket: str, handler, frames: list) -> None:
        """A message that trips a bug of ours is counted and logged; the daemon stays up."""
        try:
            handler(frames)
        except NonFiniteError:
            raise
        except Exception as exc:  # noqa: BLE001 - one bad message must never end training
            self._bad(socket, WireError("internal", f"{type(exc).__name__}: {exc}"))

    def say_goodbye(self, reason: str = "shutdown") -> None:
        self.control.say_goodbye(reason)

    def finish(self, interrupted: bool = False, error: str | None = None) -> dict:
        p = self.intake
        de = ({"de_invocations": self.de.invocation, "de_replacements": self.de.replacements,
               "de_env_steps": self.de_env_steps} if self.de is not None else {})
        return self.finish_run("cluster", interrupted, error, version=self.version,
                               eval_env_steps=self.eval_env_steps, episodes_dropped_stale=p.dropped_stale,
                               **p.lags.summary(), learner_cpu_s=time.process_time() - self.cpu_started,
                               learner_busy_s=self.busy_s, **self._worker_figures(), **de)

    def _worker_figures(self) -> dict:
        """The workers' own CPU figures (their heartbeats), for the summary: what one env step costs them."""
        t = self.control.worker_totals()
        steps = max(t["env_steps"], 1.0)
        return {"worker_cpu_s": t["cpu_s"], "worker_env_cpu_s": t["env_cpu_s"], "worker_env_steps": int(t["env_steps"]),
                "worker_cpu_us_per_step": 1e6 * t["cpu_s"] / steps,
                "worker_cpu_us_per_step_outside_env": 1e6 * (t["cpu_s"] - t["env_cpu_s"]) / steps,
                "worker_credit_wait_s": t["credit_wait_s"], "worker_send_wait_s": t["send_wait_s"]}

    def _say(self, text: str) -> None:
        if not self.quiet:
            print(f"coma-learner: {text}", flush=True)

