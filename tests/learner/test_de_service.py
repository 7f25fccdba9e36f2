"""DE-COMA on real processes: a worker that goes silent mid-evaluation does not stall the generation."""

from __future__ import annotations

import signal

from tests.helpers.daemons import Daemons, metric_reaches, read_jsonl, wait_until

# a long liveness window keeps the frozen worker on the roster, so it is handed a fitness task
# it never answers; the short task timeout re-sends that task to the other worker
DE_SETTINGS = [
    "algo=de_coma",
    "de.interval=1000",
    "de.np=4",
    "de.rounds=1",
    "de.episodes=4",
    "cluster.heartbeat_interval_s=0.5",
    "cluster.liveness=20",
    "cluster.eval_task_timeout_s=2",
]


def test_every_member_gets_a_fitness_when_a_worker_dies_mid_evaluation(tmp_path):
    with Daemons(tmp_path) as d:
        learner = d.learner(*DE_SETTINGS, t_max=200_000)
        # the steady worker joins first: the credit it holds keeps training going while the other is frozen
        d.worker(learner, name="steady", seed=2)
        wait_until(metric_reaches(learner, "coma_learner_workers_connected", 1), 60, "the steady worker", d)
        frozen = d.worker(learner, name="frozen", seed=1)
        wait_until(metric_reaches(learner, "coma_learner_workers_connected", 2), 60, "both workers", d)
        # freeze it once it has built its battles and follows the learner; the next fitness task it is
        # handed (invocations come every 1,000 env steps) is never answered
        wait_until(lambda: "connected to" in frozen.stdout(), 60, "the frozen worker ready", d)
        frozen.send(signal.SIGSTOP)
        # a fitness task went to the frozen worker and came back to the queue after the timeout
        wait_until(
            metric_reaches(learner, "coma_learner_eval_tasks_total", 1, {"event": "resent"}),
            60,
            "a fitness task re-sent",
            d,
        )
        frozen.send(signal.SIGCONT)
        frozen.kill()
        wait_until(metric_reaches(learner, "coma_learner_de_generation", 1), 90, "a DE generation", d)
        updates_then = learner.metric("coma_learner_updates_total")
        wait_until(metric_reaches(learner, "coma_learner_updates_total", updates_then + 5), 60, "training goes on", d)
        learner.send(signal.SIGTERM)
        assert learner.wait(60) == 0
    de = [r for r in read_jsonl(learner.run_dir / "metrics.jsonl") if r.get("kind") == "de"]
    population = next(r for r in de if r["event"] == "population")
    generation = next(r for r in de if r["event"] == "generation")
    # every member was scored: no NaN fitness survives into the statistics
    assert all(abs(r[k]) < 1e6 for r in (population, generation) for k in ("best_fitness", "worst_fitness"))
    assert generation["generation"] == 1 and generation["best_fitness"] >= population["best_fitness"]
