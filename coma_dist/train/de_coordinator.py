"""The DE coordinator: DE-COMA's evolution of the shared actor, scored by farmed-out battles.

Every ``de.interval`` training env steps an *invocation* runs, while COMA keeps training:

1. member 0 of the population becomes the current actor (the first time, the rest are
   the actor plus N(0, sigma^2) noise; later, with ``de.keep_population``, the evolved
   members stay); every member is scored on the invocation's battles;
2. ``de.rounds`` generations: NP trials (DE/rand/1 + binomial crossover), each scored
   on the same battles, then greedy one-to-one selection (``coma_dist/algo/de.py``);
3. re-entry (``de.reentry``): with ``validated`` (default) the best member and the actor as
   it is *now* (COMA trained during the invocation) are both scored on
   ``de.validate_episodes`` fresh battles and the member replaces the actor only if it wins
   there; the best of NP members on the selection battles is biased upward (the maximum of
   noisy estimates: the winner's curse), so only fresh battles say whether it is really
   better. ``if_better`` compares them on the selection battles; ``replace`` always adopts.

A member's fitness is its average return over ``de.episodes`` battles, all seeded from
one seed per invocation, so every comparison is on the same battles. Scoring goes
through ``submit(params, episodes, seed, meta) -> job id``, answered later by
``on_job_done(job_id, returns, t_env)`` with per-battle returns: the run driver
(``train/driver.py``) hands the jobs to its farm (``train/farm.py``: in process for the
inline trainer, the workers through the task board for the learner daemon). Vectors are
kept in the paper's order (``de.encode``) and sent in the wire's order (``flat_parameters``).

The DE operators stay pure in ``algo/de.py``; this module is their schedule.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from coma_dist.algo.de import (
    DEState,
    de_selection,
    de_trials,
    decode,
    encode,
    initial_population,
    population_diversity,
    tensor_groups,
)
from coma_dist.config import Config
from coma_dist.nn.actor import RNNActor, flat_parameters

DE_SEED_OFFSET = 2_000_029  # fitness battles never share seeds with training or test battles
VALIDATE_SEED_OFFSET = 50_021  # the validation battles of an invocation differ from its selection battles


class DECoordinator:
    def __init__(self, cfg: Config, actor: RNNActor, submit: Callable[[np.ndarray, int, int, dict], str]) -> None:
        self.cfg, self.d, self.actor, self.submit = cfg, cfg.de, actor, submit
        self.rng = np.random.default_rng(cfg.seed + DE_SEED_OFFSET)
        self.groups = tensor_groups(actor) if self.d.crossover == "tensor" else None
        self.scratch = actor.blank_twin().cpu()
        self.state: DEState | None = None
        self.next_at = self.d.interval
        self.invocation = 0
        self.phase = "idle"  # idle | population | trials | actor
        self.pending: dict[str, int] = {}  # job id -> member index
        self.scores: np.ndarray = np.zeros(0)
        self.trials: np.ndarray | None = None
        self.round = 0
        self.seed = 0
        self.replacements = 0
        self.records: list[dict] = []  # one per generation (and per re-entry), for the run's metrics.jsonl
        self.result: np.ndarray | None = None  # a vector (wire order) for the learner to load, once

    # ------------------------------------------------------------ driving
    def step(self, t_env: int) -> None:
        """Start an invocation when one is due (called from the training loop)."""
        if self.phase == "idle" and t_env >= self.next_at:
            self.next_at = (t_env // self.d.interval + 1) * self.d.interval
            self._start(t_env)

    def _start(self, t_env: int) -> None:
        self.invocation += 1
        self.seed = self.cfg.seed + DE_SEED_OFFSET + self.invocation * 100_003
        center = encode(self.actor)
        if self.state is None or not self.d.keep_population:
            pop = initial_population(center, self.d.np, self.d.sigma, self.rng)
            self.state = DEState(pop, np.full(self.d.np, np.nan), self.state.generation if self.state else 0)
        else:
            self.state.population[0] = center
        self.round = 0
        self._score("population", self.state.population)

    def _score(self, phase: str, vectors: np.ndarray, seed: int | None = None, episodes: int | None = None) -> None:
        self.phase, self.pending = phase, {}
        self.scores = np.full(len(vectors), np.nan)
        seed = self.seed if seed is None else seed
        episodes = self.d.episodes if episodes is None else episodes
        for i, vec in enumerate(vectors):
            meta = {"invocation": self.invocation, "phase": phase, "member": i, "generation": self.state.generation}
            self.pending[self.submit(self.to_wire(vec), episodes, seed, meta)] = i

    def to_wire(self, vec: np.ndarray) -> np.ndarray:
        decode(np.ascontiguousarray(vec, np.float32), self.scratch)
        return flat_parameters(self.scratch).numpy().astype(np.float32)

    # ------------------------------------------------------------ results
    def owns(self, job_id: str) -> bool:
        return job_id in self.pending

    def on_job_done(self, job_id: str, returns: np.ndarray, t_env: int) -> None:
        """A member's battles are in: its fitness is their mean return; advance when all are."""
        if job_id not in self.pending:
            return  # not ours, or from an invocation a resume abandoned
        i = self.pending.pop(job_id)
        fitness = float(np.mean(returns)) if len(returns) and np.isfinite(returns).all() else float("nan")
        self.scores[i] = fitness
        if self.pending:
            return
        if self.phase == "population":
            self.state.fitness = self.scores.copy()
            self._log(
                t_env,
                "population",
                {
                    "best": np.nanmax(self.scores),
                    "mean": np.nanmean(self.scores),
                    "worst": np.nanmin(self.scores),
                    "replaced": 0,
                },
            )
            self._next_round()
        elif self.phase == "trials":
            s = self.state
            s.population, s.fitness, stats = de_selection(s.population, s.fitness, self.trials, self.scores)
            s.generation += 1
            self._log(t_env, "generation", stats)
            self._next_round()
        elif self.phase == "actor":
            self._reenter(t_env, fitness)
        elif self.phase == "validate":  # scores: [best member, actor] on the fresh battles
            self._reenter(t_env, float(self.scores[1]), validated=float(self.scores[0]))

    def _next_round(self) -> None:
        if self.round < self.d.rounds:
            self.round += 1
            self.trials = de_trials(self.state.population, self.d.f, self.d.cr, self.rng, self.groups)
            self._score("trials", self.trials)
        elif self.d.reentry == "validated":  # best member and actor on battles neither was selected on
            self.current = encode(self.actor)
            best, _ = self.state.best()
            self._score(
                "validate",
                np.stack([best, self.current]),
                seed=self.seed + VALIDATE_SEED_OFFSET,
                episodes=self.d.validate_episodes,
            )
        else:  # score the actor as COMA has trained it meanwhile, on the same battles
            self.current = encode(self.actor)
            self._score("actor", self.current[None])

    def _reenter(self, t_env: int, actor_fitness: float, validated: float | None = None) -> None:
        """Adopt the best member by the re-entry rule; ``validated``: its score on the fresh battles."""
        best, best_fitness = self.state.best()
        challenger = best_fitness if validated is None else validated
        better = np.isfinite(challenger) and (not np.isfinite(actor_fitness) or challenger > actor_fitness)
        replace = self.d.reentry == "replace" or better
        if replace:
            self.result = self.to_wire(best)
            self.replacements += 1
        record = {
            "kind": "de",
            "event": "reentry",
            "t_env": t_env,
            "invocation": self.invocation,
            "generation": self.state.generation,
            "best_fitness": best_fitness,
            "actor_fitness": actor_fitness,
            "replaced_actor": bool(replace),
        }
        if validated is not None:
            record["validated_fitness"] = validated
        self.records.append(record)
        self.phase = "idle"

    def _log(self, t_env: int, event: str, stats: dict) -> None:
        self.records.append(
            {
                "kind": "de",
                "event": event,
                "t_env": t_env,
                "invocation": self.invocation,
                "generation": self.state.generation,
                "best_fitness": float(stats["best"]),
                "mean_fitness": float(stats["mean"]),
                "worst_fitness": float(stats["worst"]),
                "replaced": int(stats["replaced"]),
                "diversity": float(stats.get("diversity", population_diversity(self.state.population))),
            }
        )

    def take_result(self) -> np.ndarray | None:
        """The vector the actor should become (wire order), once per re-entry that replaces it."""
        result, self.result = self.result, None
        return result

    def take_records(self) -> list[dict]:
        records, self.records = self.records, []
        return records

    # ------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict:
        """The population between invocations; an invocation in flight is started afresh after a resume."""
        return {
            "state": self.state.state_dict() if self.state is not None else {},
            "next_at": self.next_at,
            "invocation": self.invocation,
            "replacements": self.replacements,
            "rng": self.rng.bit_generator.state,
        }

    def load_state_dict(self, sd: dict) -> None:
        if sd["state"]:
            self.state = DEState(np.zeros((1, 1), np.float32), np.zeros(1))
            self.state.load_state_dict(sd["state"])
        self.next_at, self.invocation = int(sd["next_at"]), int(sd["invocation"])
        self.replacements = int(sd["replacements"])
        self.rng.bit_generator.state = sd["rng"]
        self.phase, self.pending = "idle", {}
