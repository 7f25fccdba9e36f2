"""The Table 3 bench: which algorithms it runs and which options reach which runs."""

from __future__ import annotations

from bench.de_vs_coma import ALGOS, MISSING, algo_and_de, run_overrides
from coma_dist.config import ALGOS as IMPLEMENTED
from coma_dist.report import PAPER_ALGOS


def test_the_default_algorithms_are_the_paper_s_columns_this_project_has():
    assert set(ALGOS) | set(MISSING) == set(PAPER_ALGOS)
    assert set(ALGOS) <= set(IMPLEMENTED) and not set(MISSING) & set(IMPLEMENTED)
    assert ALGOS == PAPER_ALGOS and not MISSING  # all six columns of Table 3 since MAVEN


def test_de_over_another_algorithm_is_named_de_algo():
    assert algo_and_de("de_qmix") == ("qmix", True)
    assert algo_and_de("de_coma") == ("de_coma", True)
    assert algo_and_de("vdn") == ("vdn", False)


def test_options_reach_only_the_runs_they_belong_to():
    given = ["de.np=6", "value.batch_size=8", "t_max=100"]
    assert run_overrides("coma", False, given) == ["t_max=100"]
    assert run_overrides("qmix", False, given) == ["value.batch_size=8", "t_max=100"]
    assert run_overrides("qmix", True, given) == given
    assert run_overrides("de_coma", True, given) == ["de.np=6", "t_max=100"]
