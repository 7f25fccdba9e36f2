"""The DE coordinator against a farm whose fitness is known: it improves, re-enters by its rule, resumes."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from coma_dist.loader import load_config
from coma_dist.nn.actor import RNNActor, flat_parameters, load_flat_parameters
from coma_dist.train.de_coordinator import DECoordinator


class QuadraticFarm:
    """Fitness of a member = -||x - target||^2 over the wire vector, returned as 'battle' returns."""

    def __init__(self, target: np.ndarray, episodes_seen: list | None = None) -> None:
        self.target, self.jobs, self.seeds = target, {}, []

    def submit(self, params: np.ndarray, episodes: int, seed: int, meta: dict) -> str:
        job_id = f"j{len(self.jobs)}"
        self.jobs[job_id] = params.copy()
        self.seeds.append((meta["invocation"], seed))
        return job_id

    def answer_all(self, de: DECoordinator, t_env: int = 0) -> None:
        while any(de.owns(j) for j in list(self.jobs)):
            for job_id in [j for j in self.jobs if de.owns(j)]:
                fitness = -float(np.sum((self.jobs[job_id] - self.target) ** 2))
                de.on_job_done(job_id, np.full(4, fitness, np.float32), t_env)


def small_actor(seed: int = 0) -> RNNActor:
    torch.manual_seed(seed)
    return RNNActor(6, 4, 3)


def coordinator(actor: RNNActor, farm, *overrides: str) -> DECoordinator:
    cfg = load_config(None, ["algo=de_coma", "de.interval=10", "de.episodes=4", "de.sigma=0.05", *overrides])
    return DECoordinator(cfg, actor, farm.submit)


def one_invocation(actor: RNNActor, farm, *overrides: str) -> DECoordinator:
    """A coordinator that has run one whole invocation against ``farm``."""
    de = coordinator(actor, farm, *overrides)
    de.step(t_env=10)
    farm.answer_all(de)
    return de


def test_invocations_improve_fitness_and_reenter_only_when_better():
    actor = small_actor()
    target = flat_parameters(small_actor(seed=1)).numpy()  # a different actor is the optimum
    farm = QuadraticFarm(target)
    de = coordinator(actor, farm, "de.rounds=20", "de.np=12", "de.reentry=if_better")
    before = flat_parameters(actor).numpy().copy()
    start = -float(np.sum((before - target) ** 2))
    de.step(t_env=5)
    assert de.phase == "idle" and not farm.jobs  # not due yet
    de.step(t_env=10)
    farm.answer_all(de)
    records = de.take_records()
    assert [r["event"] for r in records] == ["population"] + ["generation"] * 20 + ["reentry"]
    best = [r["best_fitness"] for r in records if r["event"] != "reentry"]
    assert all(b2 >= b1 for b1, b2 in zip(best, best[1:], strict=False))  # greedy selection never loses the best
    assert best[-1] > start
    result = de.take_result()
    assert result is not None and records[-1]["replaced_actor"]
    assert -float(np.sum((result - target) ** 2)) == pytest.approx(best[-1], rel=1e-5)
    # every member of one invocation played the same battles
    assert len({seed for inv, seed in farm.seeds if inv == 1}) == 1
    # the coordinator never writes the actor itself: the learner adopts the result (as a new version)
    assert np.array_equal(flat_parameters(actor).numpy(), before)
    load_flat_parameters(actor, torch.from_numpy(result))
    # next invocation: the actor (now the best) is member 0; with if_better a worse best member is not adopted
    farm.target = flat_parameters(actor).numpy()  # the actor itself is optimal now
    de.step(t_env=20)
    farm.answer_all(de, t_env=20)
    assert de.take_records()[-1]["event"] == "reentry"
    assert de.take_result() is None  # nothing beat the actor on the same battles


def test_replace_always_adopts_the_best_member():
    actor = small_actor()
    farm = QuadraticFarm(flat_parameters(actor).numpy())  # the actor is already optimal
    de = one_invocation(actor, farm, "de.rounds=1", "de.reentry=replace")
    assert de.take_result() is not None


def test_unknown_or_non_finite_results_are_never_used():
    actor = small_actor()
    farm = QuadraticFarm(flat_parameters(actor).numpy())
    de = coordinator(actor, farm, "de.rounds=1")
    de.step(t_env=10)
    de.on_job_done("nobody", np.zeros(4, np.float32), 10)  # ignored
    jobs = [j for j in farm.jobs if de.owns(j)]
    de.on_job_done(jobs[0], np.array([np.nan, 1, 1, 1], np.float32), 10)
    assert np.isnan(de.scores[0])
    for j in jobs[1:]:
        de.on_job_done(j, np.zeros(4, np.float32), 10)
    assert de.phase == "trials" and np.isnan(de.state.fitness[0])


def test_state_survives_a_checkpoint_round_trip(tmp_path):
    actor = small_actor()
    farm = QuadraticFarm(np.zeros_like(flat_parameters(actor).numpy()))
    de = coordinator(actor, farm, "de.rounds=2")
    de.step(t_env=10)
    farm.answer_all(de)
    path = tmp_path / "de.pt"
    torch.save(de.state_dict(), path)
    other = coordinator(actor, QuadraticFarm(farm.target))
    other.load_state_dict(torch.load(path, weights_only=True))
    assert np.array_equal(other.state.population, de.state.population)
    assert other.next_at == de.next_at and other.invocation == de.invocation
    assert other.rng.random() == de.rng.random()


class LuckyFarm(QuadraticFarm):
    """Members other than the actor look better on the selection battles only (a noisy, biased score)."""

    def __init__(self, actor_vec: np.ndarray, validate_seed_gap: int) -> None:
        super().__init__(actor_vec)
        self.episodes_by_job: dict[str, tuple[int, int]] = {}
        self.gap = validate_seed_gap

    def submit(self, params, episodes, seed, meta):
        job_id = super().submit(params, episodes, seed, meta)
        self.episodes_by_job[job_id] = (episodes, seed)
        return job_id

    def answer_all(self, de, t_env=0):
        while any(de.owns(j) for j in list(self.jobs)):
            for job_id in [j for j in self.jobs if de.owns(j)]:
                episodes, seed = self.episodes_by_job[job_id]
                truth = -float(np.sum((self.jobs[job_id] - self.target) ** 2))
                fresh = seed == de.seed + self.gap
                luck = 0.0 if fresh or np.array_equal(self.jobs[job_id], self.target) else 1.0
                de.on_job_done(job_id, np.full(episodes, truth + luck, np.float32), t_env)


def test_validated_reentry_scores_on_fresh_battles_and_resists_the_winners_curse():
    from coma_dist.train.de_coordinator import VALIDATE_SEED_OFFSET

    actor = small_actor()
    farm = LuckyFarm(flat_parameters(actor).numpy(), VALIDATE_SEED_OFFSET)  # the actor is truly optimal
    de = one_invocation(actor, farm, "de.rounds=2", "de.reentry=validated", "de.validate_episodes=16")
    record = de.take_records()[-1]
    assert record["event"] == "reentry" and not record["replaced_actor"] and de.take_result() is None
    assert record["best_fitness"] > record["actor_fitness"]  # if_better would have adopted the lucky member
    assert record["validated_fitness"] < record["actor_fitness"]
    fresh = [(e, s) for e, s in farm.episodes_by_job.values() if s == de.seed + VALIDATE_SEED_OFFSET]
    assert fresh == [(16, de.seed + VALIDATE_SEED_OFFSET)] * 2  # best member and actor, on fresh battles only
    # the same lucky farm under if_better adopts the member
    lucky_again = LuckyFarm(flat_parameters(actor).numpy(), VALIDATE_SEED_OFFSET)
    assert one_invocation(actor, lucky_again, "de.rounds=2", "de.reentry=if_better").take_result() is not None


def test_validated_reentry_adopts_a_member_that_is_really_better():
    actor = small_actor()
    target = flat_parameters(small_actor(seed=1)).numpy()
    farm = QuadraticFarm(target)
    de = one_invocation(actor, farm, "de.rounds=10", "de.np=12", "de.reentry=validated")
    record = de.take_records()[-1]
    assert record["replaced_actor"] and record["validated_fitness"] > record["actor_fitness"]
    assert de.take_result() is not None
