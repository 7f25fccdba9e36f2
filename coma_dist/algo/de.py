"""DE-COMA's differential evolution (DE/rand/1/bin) over the shared actor's flat parameter vector.

An *individual* is the whole ``RNNActor`` as one float32 vector x [P], laid out in the paper's
Table 1 order. Table 1 lists fc1 weight and bias, then one weight matrix and one bias per GRU
gate (reset, update, candidate), then fc2 weight and bias. A torch ``GRUCell`` has more than that:
per gate an input-to-hidden block and a hidden-to-hidden block, and two biases, stacked along the
first axis of ``weight_ih`` [3H, H], ``weight_hh`` [3H, H], ``bias_ih`` [3H] and ``bias_hh`` [3H]
as reset | update | new. We keep every one of them and group them by gate, so gate g (rows
g*H:(g+1)*H) takes up one contiguous stretch of the vector::

    fc1.weight [H, in], fc1.bias [H],
    for g in (reset, update, new): weight_ih[g] [H, H], weight_hh[g] [H, H], bias_ih[g] [H], bias_hh[g] [H],
    fc2.weight [A, H], fc2.bias [A]

each block flattened row-major. ``paper_layout`` is that table; ``encode``/``decode`` and
``tensor_groups`` are derived from it, so no offset is written out by hand. Every parameter
element appears exactly once (P == sum of numel).

Fitness is the average return (higher is better). A generation is classic synchronous DE: all NP
trials are built from the current population and scored in one ``evaluate`` call, so a caller
can farm them out to workers; greedy one-to-one selection follows.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import torch

from coma_dist.nn.actor import RNNActor

GRU_GATES = ("reset", "update", "new")  # torch's stacking order along dim 0; "new" is the paper's candidate


class Gene(NamedTuple):
    """One block of the individual: rows ``rows`` of parameter ``param``, of shape ``shape``."""

    param: str
    rows: slice
    shape: tuple[int, ...]


def paper_layout(actor: RNNActor) -> list[Gene]:
    """The individual's blocks in Table 1 order, GRU parameters split by gate (see module docstring)."""
    params = dict(actor.named_parameters())
    h = actor.rnn.hidden_size

    def whole(name: str) -> Gene:
        shape = tuple(params[name].shape)
        return Gene(name, slice(0, shape[0]), shape)

    genes = [whole("fc1.weight"), whole("fc1.bias")]
    for g in range(len(GRU_GATES)):
        for name in ("rnn.weight_ih", "rnn.weight_hh", "rnn.bias_ih", "rnn.bias_hh"):
            genes.append(Gene(name, slice(g * h, (g + 1) * h), (h, *params[name].shape[1:])))
    genes += [whole("fc2.weight"), whole("fc2.bias")]
    assert sum(int(np.prod(gene.shape)) for gene in genes) == sum(p.numel() for p in params.values())
    return genes


def tensor_groups(actor: RNNActor) -> list[slice]:
    """One slice of the vector per ``paper_layout`` block (crossover='tensor' swaps whole blocks)."""
    groups, start = [], 0
    for gene in paper_layout(actor):
        stop = start + int(np.prod(gene.shape))
        groups.append(slice(start, stop))
        start = stop
    return groups


def encode(actor: RNNActor) -> np.ndarray:
    """The actor as one individual x [P] float32, in ``paper_layout`` order."""
    params = dict(actor.named_parameters())
    blocks = [params[g.param].detach()[g.rows].reshape(-1).cpu().numpy() for g in paper_layout(actor)]
    return np.concatenate(blocks).astype(np.float32)


def decode(vec: np.ndarray, actor: RNNActor) -> None:
    """Write individual ``vec`` [P] into ``actor`` in place: the exact inverse of ``encode``."""
    genes, groups = paper_layout(actor), tensor_groups(actor)
    total = groups[-1].stop
    if not isinstance(vec, np.ndarray) or vec.ndim != 1 or vec.shape[0] != total or vec.dtype != np.float32:
        got = f"{type(vec).__name__} {getattr(vec, 'shape', '?')} {getattr(vec, 'dtype', '?')}"
        raise ValueError(f"expected a 1-D float32 vector of {total} values, got {got}")
    if not np.isfinite(vec).all():
        raise ValueError(f"individual has {int((~np.isfinite(vec)).sum())} non-finite values")
    params = dict(actor.named_parameters())
    with torch.no_grad():
        for gene, span in zip(genes, groups, strict=True):
            p = params[gene.param]
            p[gene.rows].copy_(torch.from_numpy(vec[span].reshape(gene.shape)).to(p.device, p.dtype))


def mutation_indices(np_: int, i: int, rng: np.random.Generator) -> tuple[int, int, int]:
    """r1, r2, r3: distinct, != i, uniform over ordered triples from the other NP - 1 members."""
    if np_ < 4:
        raise ValueError(f"DE/rand/1 needs a population of at least 4 (target + 3 distinct donors), got {np_}")
    if not 0 <= i < np_:
        raise ValueError(f"target index {i} outside a population of {np_}")
    others = np.delete(np.arange(np_), i)
    r1, r2, r3 = rng.choice(others, size=3, replace=False)
    return int(r1), int(r2), int(r3)


def de_mutate(population: np.ndarray, i: int, f: float, rng: np.random.Generator) -> np.ndarray:
    """DE/rand/1 mutant v_i = x_r1 + F (x_r2 - x_r3); population [NP, P] -> v [P]."""
    r1, r2, r3 = mutation_indices(population.shape[0], i, rng)
    return (population[r1] + f * (population[r2] - population[r3])).astype(population.dtype)


def de_crossover(
    target: np.ndarray, mutant: np.ndarray, cr: float, rng: np.random.Generator, groups: list[slice] | None = None
) -> np.ndarray:
    """Binomial crossover: u_j = mutant_j if rand_j <= CR or j == j_rand, else target_j; [P] -> [P].

    j_rand (uniform) makes sure at least one element comes from the mutant. With ``groups`` (slices covering
    [0, P) in order) the draw is per group, so whole tensors come from one parent, one group forced.
    """
    if target.shape != mutant.shape or target.ndim != 1:
        raise ValueError(f"target and mutant must be equal 1-D vectors, got {target.shape} and {mutant.shape}")
    n = target.shape[0] if groups is None else len(groups)
    take = rng.random(n) <= cr  # [P] or [G]
    take[rng.integers(n)] = True
    if groups is not None:
        if [g.start for g in groups] != [0] + [g.stop for g in groups[:-1]] or groups[-1].stop != target.shape[0]:
            raise ValueError(f"groups must be contiguous slices covering [0, {target.shape[0]})")
        take = np.repeat(take, [g.stop - g.start for g in groups])
    return np.where(take, mutant, target)


def de_select(
    target: np.ndarray, target_fitness: float, trial: np.ndarray, trial_fitness: float
) -> tuple[np.ndarray, float, bool]:
    """Greedy one-to-one selection on average return: the trial must be finite and strictly better.

    Ties keep the target (no drift on plateaus); a finite trial beats a non-finite (unscored) target.
    """
    if not np.isfinite(trial_fitness):
        return target, target_fitness, False
    if trial_fitness > target_fitness or not np.isfinite(target_fitness):
        return trial, float(trial_fitness), True
    return target, target_fitness, False


def population_diversity(population: np.ndarray) -> float:
    """Mean pairwise Euclidean distance over the NP (NP - 1) / 2 pairs; [NP, P] -> scalar (0 if NP < 2)."""
    pop = population.astype(np.float64)
    n = pop.shape[0]
    if n < 2:
        return 0.0
    total = sum(float(np.linalg.norm(pop[k + 1 :] - pop[k], axis=1).sum()) for k in range(n - 1))
    return total / (n * (n - 1) / 2)


def de_trials(
    population: np.ndarray, f: float, cr: float, rng: np.random.Generator, groups: list[slice] | None = None
) -> np.ndarray:
    """All NP trials [NP, P] from the *current* population: per i, de_mutate then de_crossover (that rng order)."""
    mutants = (de_mutate(population, i, f, rng) for i in range(population.shape[0]))
    return np.stack([de_crossover(population[i], v, cr, rng, groups) for i, v in enumerate(mutants)])


def de_selection(
    population: np.ndarray, fitness: np.ndarray, trials: np.ndarray, trial_fitness: np.ndarray
) -> tuple[np.ndarray, np.ndarray, dict[str, float]]:
    """Greedy one-to-one selection of every member against its trial -> new population, fitness, stats."""
    n = population.shape[0]
    trial_fitness = np.asarray(trial_fitness, dtype=np.float64)
    if trial_fitness.shape != (n,):
        raise ValueError(f"trial fitness must have shape ({n},), got {trial_fitness.shape}")
    new_pop, new_fit, replaced = population.copy(), np.asarray(fitness, dtype=np.float64).copy(), 0
    for i in range(n):
        new_pop[i], new_fit[i], won = de_select(population[i], new_fit[i], trials[i], trial_fitness[i])
        replaced += won
    finite = new_fit[np.isfinite(new_fit)]
    stats = {
        "best": float(finite.max()) if finite.size else float("nan"),
        "mean": float(finite.mean()) if finite.size else float("nan"),
        "worst": float(finite.min()) if finite.size else float("nan"),
        "replaced": int(replaced),
        "diversity": population_diversity(new_pop),
    }
    return new_pop, new_fit, stats


def de_generation(
    population: np.ndarray,
    fitness: np.ndarray,
    evaluate: Callable[[np.ndarray], np.ndarray],
    f: float,
    cr: float,
    rng: np.random.Generator,
    groups: list[slice] | None = None,
) -> tuple[np.ndarray, np.ndarray, dict[str, float]]:
    """One synchronous DE generation; population [NP, P], fitness [NP] -> new ones and stats.

    ``evaluate(trials [NP, P]) -> [NP]`` is called once for the whole batch; the DE coordinator
    does the same in two halves (``de_trials``, then ``de_selection`` when the farmed-out scores are in).
    """
    trials = de_trials(population, f, cr, rng, groups)
    trial_fitness = np.asarray(evaluate(trials), dtype=np.float64)
    if trial_fitness.shape != (population.shape[0],):
        raise ValueError(f"evaluate must return fitness of shape ({population.shape[0]},), got {trial_fitness.shape}")
    return de_selection(population, fitness, trials, trial_fitness)


def initial_population(
    center: np.ndarray, np_: int, sigma: float, rng: np.random.Generator, include_center: bool = True
) -> np.ndarray:
    """center [P] + sigma * N(0, I) per member -> [NP, P] float32; member 0 is the centre itself if asked.

    Seeding around the current actor keeps DE's search near the policy the gradient has already found.
    """
    if np_ < 1 or sigma < 0:
        raise ValueError(f"need np_ >= 1 and sigma >= 0, got np_={np_}, sigma={sigma}")
    center = np.asarray(center, dtype=np.float32)
    pop = (center + sigma * rng.standard_normal((np_, center.shape[0]))).astype(np.float32)
    if include_center:
        pop[0] = center
    return pop


@dataclass
class DEState:
    """The evolving population between invocations: population [NP, P] float32, fitness [NP], generation."""

    population: np.ndarray
    fitness: np.ndarray
    generation: int = 0

    def best(self) -> tuple[np.ndarray, float]:
        """The individual with the highest finite fitness (the paper's 'best individual')."""
        k = int(np.argmax(np.where(np.isfinite(self.fitness), self.fitness, -np.inf)))
        return self.population[k], float(self.fitness[k])

    def state_dict(self) -> dict[str, torch.Tensor | int]:
        """Plain tensors and an int, so ``torch.load(weights_only=True)`` reads the checkpoint."""
        return {
            "population": torch.from_numpy(np.array(self.population, dtype=np.float32)),
            "fitness": torch.from_numpy(np.array(self.fitness, dtype=np.float64)),
            "generation": int(self.generation),
        }

    def load_state_dict(self, state: dict[str, torch.Tensor | int]) -> None:
        """Restore in place from ``state_dict`` output (copies, so the checkpoint is not aliased)."""
        self.population = state["population"].numpy().astype(np.float32, copy=True)
        self.fitness = state["fitness"].numpy().astype(np.float64, copy=True)
        self.generation = int(state["generation"])
        if self.population.ndim != 2 or self.fitness.shape != (self.population.shape[0],):
            raise ValueError(f"population {self.population.shape} and fitness {self.fitness.shape} do not match")
