"""DE-COMA's DE/rand/1/bin: operator formulas, the Table 1 encoding, and DE on known test functions."""

from __future__ import annotations

import io
import itertools

import numpy as np
import pytest
import torch

from coma_dist.algo.de import (
    DEState,
    de_crossover,
    de_generation,
    de_mutate,
    de_select,
    decode,
    encode,
    initial_population,
    mutation_indices,
    paper_layout,
    population_diversity,
    tensor_groups,
)
from coma_dist.nn.actor import RNNActor, flat_parameters


def chi_square(counts: np.ndarray) -> float:
    """Pearson's statistic against a uniform expectation."""
    expected = counts.sum() / counts.size
    return float(((counts - expected) ** 2 / expected).sum())


def small_actor(seed: int) -> RNNActor:
    torch.manual_seed(seed)
    return RNNActor(5, 4, 3)  # P = 24 + 120 + 15 = 159


# ---------------------------------------------------------------- mutation


def test_mutate_exact_formula() -> None:
    pop = (np.arange(6)[:, None] * 10.0 + np.arange(4)[None, :] ** 2).astype(np.float32)  # distinct rows [6, 4]
    for seed in range(20):
        i, f = seed % 6, 0.7
        r1, r2, r3 = mutation_indices(6, i, np.random.default_rng(seed))
        v = de_mutate(pop, i, f, np.random.default_rng(seed))
        np.testing.assert_allclose(v, pop[r1] + f * (pop[r2] - pop[r3]), rtol=0, atol=1e-5)
        assert v.dtype == np.float32 and v.shape == (4,)


def test_mutation_indices_distinct_and_uniform() -> None:
    rng, np_, i, draws = np.random.default_rng(1), 6, 2, 12000
    triples = [mutation_indices(np_, i, rng) for _ in range(draws)]
    assert all(len(set(t)) == 3 and i not in t for t in triples)
    allowed = [k for k in range(np_) if k != i]
    for pos in range(3):  # each of r1, r2, r3 uniform over the other 5 members
        counts = np.array([sum(t[pos] == k for t in triples) for k in allowed])
        assert chi_square(counts) < 25.0  # df 4: p ~ 5e-5
    ordered = list(itertools.permutations(allowed, 3))  # 60 ordered triples, 200 expected each
    counts = np.array([triples.count(t) for t in ordered])
    assert chi_square(counts) < 110.0  # df 59: p ~ 5e-5


@pytest.mark.parametrize("np_", [1, 2, 3])
def test_mutation_needs_four(np_: int) -> None:
    with pytest.raises(ValueError, match="at least 4"):
        mutation_indices(np_, 0, np.random.default_rng(0))


# ---------------------------------------------------------------- crossover


def test_crossover_cr0_takes_exactly_the_forced_index_uniformly() -> None:
    rng, p, draws = np.random.default_rng(2), 8, 8000
    target, mutant = np.zeros(p, np.float32), np.ones(p, np.float32)
    counts = np.zeros(p)
    for _ in range(draws):
        trial = de_crossover(target, mutant, 0.0, rng)
        (diff,) = np.nonzero(trial != target)
        assert diff.size == 1
        counts[diff[0]] += 1
    assert chi_square(counts) < 30.0  # df 7: p ~ 1e-4


def test_crossover_cr1_is_mutant() -> None:
    rng = np.random.default_rng(3)
    target, mutant = rng.standard_normal(50), rng.standard_normal(50)
    np.testing.assert_array_equal(de_crossover(target, mutant, 1.0, rng), mutant)


@pytest.mark.parametrize("cr", [0.1, 0.3, 0.7])
def test_crossover_mutant_fraction(cr: float) -> None:
    rng, p, draws = np.random.default_rng(4), 10, 20000
    target, mutant = np.zeros(p), np.ones(p)
    frac = np.mean([de_crossover(target, mutant, cr, rng).mean() for _ in range(draws)])
    assert abs(frac - (cr + (1 - cr) / p)) < 0.006  # dropping j_rand would give cr (off by >= 0.03)


def test_crossover_groups_take_whole_groups() -> None:
    rng = np.random.default_rng(5)
    groups = [slice(0, 3), slice(3, 4), slice(4, 10), slice(10, 12)]
    target, mutant = np.zeros(12), np.ones(12)
    forced = np.zeros(len(groups))
    for _ in range(4000):
        trial = de_crossover(target, mutant, 0.0, rng, groups)
        per_group = [set(trial[g].tolist()) for g in groups]
        assert all(len(s) == 1 for s in per_group)
        assert sum(s == {1.0} for s in per_group) == 1
        forced[[s == {1.0} for s in per_group].index(True)] += 1
    assert chi_square(forced) < 25.0
    frac = np.mean([[de_crossover(target, mutant, 0.5, rng, groups)[g][0] for g in groups] for _ in range(8000)])
    assert abs(frac - (0.5 + 0.5 / len(groups))) < 0.02
    with pytest.raises(ValueError, match="covering"):
        de_crossover(target, mutant, 0.5, rng, [slice(0, 3), slice(4, 12)])


# ---------------------------------------------------------------- selection


def test_select_greedy() -> None:
    x, u = np.zeros(3), np.ones(3)
    vec, fit, replaced = de_select(x, 1.0, u, 2.0)
    assert vec is u and fit == 2.0 and replaced
    vec, fit, replaced = de_select(x, 2.0, u, 1.0)
    assert vec is x and fit == 2.0 and not replaced
    vec, fit, replaced = de_select(x, 1.5, u, 1.5)  # tie keeps the target
    assert vec is x and not replaced
    for bad in (np.nan, np.inf, -np.inf):  # a non-finite trial never wins, whatever the target
        for target_fit in (-np.inf, -1e9, np.nan):
            assert de_select(x, target_fit, u, bad)[2] is False
    assert de_select(x, np.nan, u, -5.0)[2] is True  # an unscored target loses to any scored trial


# ---------------------------------------------------------------- encode / decode


def test_encode_decode_round_trip_bit_identical() -> None:
    a, b = small_actor(0), small_actor(1)
    vec = encode(a)
    assert vec.dtype == np.float32 and vec.shape == (sum(p.numel() for p in a.parameters()),)
    assert not np.array_equal(vec, encode(b))
    decode(vec, b)
    for (name, pa), (_, pb) in zip(a.named_parameters(), b.named_parameters(), strict=True):
        assert torch.equal(pa, pb), name
    assert np.array_equal(encode(b).view(np.uint32), vec.view(np.uint32))
    x, h = torch.randn(6, 5), torch.randn(6, 4)
    with torch.no_grad():
        (la, ha), (lb, hb) = a(x, h), b(x, h)
    assert torch.equal(la, lb) and torch.equal(ha, hb)
    # a permutation of the registration-order vector: same multiset of values
    assert np.array_equal(np.sort(vec), np.sort(flat_parameters(a).numpy()))


def test_every_element_covered_exactly_once() -> None:
    actor = small_actor(0)
    vec, base = encode(actor), flat_parameters(actor)
    hit = set()
    for k in range(vec.size):
        bumped = vec.copy()
        bumped[k] += 1.0
        decode(bumped, actor)
        (changed,) = torch.nonzero(flat_parameters(actor) != base, as_tuple=True)
        assert changed.numel() == 1, k
        hit.add(int(changed))
    assert hit == set(range(vec.size))  # a bijection between the vector and the parameters


def test_layout_groups_gru_by_gate() -> None:
    actor, h = small_actor(0), 4
    genes, groups = paper_layout(actor), tensor_groups(actor)
    order = [(g.param, g.rows.start // h if g.param.startswith("rnn") else None) for g in genes]
    gru = [(f"rnn.{w}", gate) for gate in range(3) for w in ("weight_ih", "weight_hh", "bias_ih", "bias_hh")]
    assert order == [("fc1.weight", None), ("fc1.bias", None), *gru, ("fc2.weight", None), ("fc2.bias", None)]
    assert [g.stop - g.start for g in groups] == [int(np.prod(g.shape)) for g in genes]
    vec = encode(actor)
    k = [(g.param, g.rows) for g in genes].index(("rnn.weight_hh", slice(h, 2 * h)))  # the update gate
    np.testing.assert_array_equal(vec[groups[k]], actor.rnn.weight_hh.detach()[h : 2 * h].reshape(-1).numpy())
    k = [(g.param, g.rows) for g in genes].index(("rnn.bias_ih", slice(2 * h, 3 * h)))  # the new/candidate gate
    np.testing.assert_array_equal(vec[groups[k]], actor.rnn.bias_ih.detach()[2 * h :].numpy())
    np.testing.assert_array_equal(vec[: 5 * h], actor.fc1.weight.detach().reshape(-1).numpy())
    np.testing.assert_array_equal(vec[-3:], actor.fc2.bias.detach().numpy())


def test_decode_rejects_bad_vectors() -> None:
    actor = small_actor(0)
    vec = encode(actor)
    nan, inf = vec.copy(), vec.copy()
    nan[7], inf[100] = np.nan, np.inf
    for bad in (vec[:-1], np.append(vec, 0), vec.astype(np.float64), vec[None, :], nan, inf, vec.tolist()):
        with pytest.raises(ValueError, match="159|non-finite"):
            decode(bad, actor)
    assert np.array_equal(encode(actor), vec)  # nothing written on a rejected vector


# ---------------------------------------------------------------- DE on known functions


def sphere(x: np.ndarray) -> np.ndarray:
    return (x.astype(np.float64) ** 2).sum(-1)


def rastrigin(x: np.ndarray) -> np.ndarray:
    x = x.astype(np.float64)
    return 10 * x.shape[-1] + (x**2 - 10 * np.cos(2 * np.pi * x)).sum(-1)


def run_de(cost, dim: int, np_: int, generations: int, seed: int, bound: float):
    """Maximise -cost from a uniform population in [-bound, bound]^dim; returns final state and best history."""
    rng = np.random.default_rng(seed)
    pop = rng.uniform(-bound, bound, (np_, dim)).astype(np.float32)
    fit = -cost(pop)
    history = []
    for _ in range(generations):
        pop, fit, stats = de_generation(pop, fit, lambda trials: -cost(trials), 0.7, 0.7, rng)
        history.append(stats["best"])
    return pop, fit, history


def test_de_maximises_minus_sphere() -> None:
    pop, fit, history = run_de(sphere, 5, 20, 300, seed=0, bound=5.0)
    assert -max(fit) < 1e-3
    assert all(b2 >= b1 for b1, b2 in itertools.pairwise(history))  # greedy selection: best never drops
    np.testing.assert_allclose(fit, -sphere(pop))  # fitness stays attached to its vector


@pytest.mark.parametrize("dim", [2, 3])
def test_de_finds_rastrigin_global_basin(dim: int) -> None:
    pop, fit, history = run_de(rastrigin, dim, 20, 200, seed=0, bound=5.12)
    best = pop[int(np.argmax(fit))]
    assert np.abs(best).max() < 0.1 and -max(fit) < 1e-2
    assert all(b2 >= b1 for b1, b2 in itertools.pairwise(history))


# ---------------------------------------------------------------- generation, diversity, init, state


def test_generation_is_synchronous_and_batched() -> None:
    rng = np.random.default_rng(7)
    pop = rng.standard_normal((8, 6)).astype(np.float32)
    fit = np.zeros(8)
    calls = []

    def evaluate(trials: np.ndarray) -> np.ndarray:
        calls.append(trials.copy())
        return np.arange(8.0) - 3.5  # members 4..7 improve, 0..3 do not

    new_pop, new_fit, stats = de_generation(pop, fit, evaluate, 0.7, 0.7, np.random.default_rng(11))
    assert len(calls) == 1 and calls[0].shape == (8, 6)
    replay = np.random.default_rng(11)  # every trial is built from the *original* population
    expected = np.stack([de_crossover(pop[i], de_mutate(pop, i, 0.7, replay), 0.7, replay) for i in range(8)])
    np.testing.assert_array_equal(calls[0], expected)
    np.testing.assert_array_equal(new_pop[:4], pop[:4])
    np.testing.assert_array_equal(new_pop[4:], expected[4:])
    np.testing.assert_array_equal(new_fit, [0, 0, 0, 0, 0.5, 1.5, 2.5, 3.5])
    assert stats["replaced"] == 4 and stats["best"] == 3.5 and stats["worst"] == 0.0
    assert stats["mean"] == pytest.approx(8.0 / 8)
    assert stats["diversity"] == pytest.approx(population_diversity(new_pop))
    assert not np.shares_memory(new_pop, pop) and np.array_equal(fit, np.zeros(8))  # inputs untouched


def test_generation_with_tensor_groups() -> None:
    actor = small_actor(0)
    groups = tensor_groups(actor)
    pop = initial_population(encode(actor), 6, 0.1, np.random.default_rng(0))
    _, _, stats = de_generation(pop, np.zeros(6), lambda t: np.ones(len(t)), 0.7, 0.0, np.random.default_rng(1), groups)
    assert stats["replaced"] == 6
    with pytest.raises(ValueError, match="shape"):
        de_generation(pop, np.zeros(6), lambda t: np.ones(3), 0.7, 0.7, np.random.default_rng(1))


def test_diversity_matches_brute_force() -> None:
    assert population_diversity(np.tile(np.arange(5.0, dtype=np.float32), (7, 1))) == 0.0
    pop = np.random.default_rng(8).standard_normal((7, 13)).astype(np.float32)
    pairs = [np.sqrt(((pop[a].astype(np.float64) - pop[b]) ** 2).sum()) for a, b in itertools.combinations(range(7), 2)]
    assert population_diversity(pop) == pytest.approx(np.mean(pairs), rel=1e-12)
    assert population_diversity(pop[:1]) == 0.0


def test_initial_population() -> None:
    center = np.random.default_rng(9).standard_normal(400).astype(np.float32)
    pop = initial_population(center, 10, 0.05, np.random.default_rng(10))
    assert pop.shape == (10, 400) and pop.dtype == np.float32
    assert np.array_equal(pop[0], center)
    assert np.std(pop[1:] - center) == pytest.approx(0.05, rel=0.05)
    again = initial_population(center, 10, 0.05, np.random.default_rng(10), include_center=False)
    assert not np.array_equal(again[0], center) and np.array_equal(again[1:], pop[1:])


def test_state_dict_loads_with_weights_only() -> None:
    pop = np.random.default_rng(12).standard_normal((4, 9)).astype(np.float32)
    state = DEState(pop, np.array([1.0, np.nan, 3.0, -2.0]), generation=17)
    buf = io.BytesIO()
    torch.save(state.state_dict(), buf)
    buf.seek(0)
    restored = DEState(np.zeros((1, 1), np.float32), np.zeros(1))
    restored.load_state_dict(torch.load(buf, weights_only=True))
    assert restored.generation == 17 and restored.population.dtype == np.float32
    np.testing.assert_array_equal(restored.population, pop)
    np.testing.assert_array_equal(restored.fitness, state.fitness)
    vec, fit = restored.best()
    assert fit == 3.0 and np.array_equal(vec, pop[2])
