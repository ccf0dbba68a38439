"""The local searches (RWLS for unit costs, the penalty search for costs) against HiGHS optima,
their determinism and their column restriction."""

import numpy as np
import pytest

from core.covering import exact, local_search
from core.covering.best import _cheapest_columns_search, best_cover
from core.covering.lagrangian import subgradient
from core.covering.local_search import penalty_search, row_weighting_search
from core.sparse import SparseBoolMatrix
from core.covering.instance import CoverInstance, complete, drop_redundant
from optional_packages import needs_highspy


def random_cover_instance(seed, rows=80, cols=240, density=0.06, unicost=True):
    rng = np.random.default_rng(seed)
    dense = rng.random((rows, cols)) < density
    dense[np.arange(rows), rng.integers(cols, size=rows)] = True
    costs = np.ones(cols) if unicost else rng.integers(1, 50, size=cols).astype(float)
    return CoverInstance(SparseBoolMatrix.from_dense(dense), costs, np.ones(rows))


def greedy_cover(inst):
    return drop_redundant(inst, complete(inst, []))


@needs_highspy
@pytest.mark.parametrize("seed", range(4))
def test_rwls_reaches_the_highs_optimum_on_unit_costs(seed):
    inst = random_cover_instance(seed)
    optimum_cols, _, proven, _ = exact.solve_cover_ip(inst, time_limit=60)
    assert proven
    start = greedy_cover(inst)
    found = row_weighting_search(inst, start, max_steps=20_000, deadline=float("inf"), seed=seed)
    assert inst.feasible(found) and len(set(found)) == len(found)
    assert len(found) == len(optimum_cols) <= len(start)


@needs_highspy
@pytest.mark.parametrize("seed", range(4))
def test_penalty_search_and_best_on_costs_against_the_highs_optimum(seed):
    inst = random_cover_instance(seed, unicost=False)
    optimum_cols, _, proven, _ = exact.solve_cover_ip(inst, time_limit=60)
    assert proven
    optimum = inst.cost(optimum_cols)
    start = greedy_cover(inst)
    _, multipliers = subgradient(inst, inst.cost(start), float("inf"))
    found = penalty_search(inst, start, 20_000, float("inf"), seed=seed, multipliers=multipliers)
    assert inst.feasible(found) and len(set(found)) == len(found)
    assert optimum - 1e-9 <= inst.cost(found) <= inst.cost(start)
    # Alone it can stall above the optimum; after the Lagrangian dives, as `best` runs it, it reaches it.
    columns, bound = best_cover(inst, time_limit=600, seed=seed, search_steps=20_000)
    assert inst.feasible(columns) and inst.cost(columns) == pytest.approx(optimum)
    assert bound <= optimum + 1e-9


def test_search_beats_greedy_where_greedy_is_known_to_fail():
    # Chvatal's trap: X and Y (7 rows each) cover everything; greedy takes S1 (8 rows), then S2 (4),
    # then S3 (2), and none of the three is redundant.
    sets = {"X": range(0, 7), "Y": range(7, 14), "S1": [0, 1, 2, 3, 7, 8, 9, 10], "S2": [4, 5, 11, 12],
            "S3": [6, 13]}
    dense = np.zeros((14, 5), bool)
    for j, rows in enumerate(sets.values()):
        dense[list(rows), j] = True
    inst = CoverInstance(SparseBoolMatrix.from_dense(dense), np.ones(5), np.ones(14))
    start = greedy_cover(inst)
    assert sorted(start) == [2, 3, 4]
    assert sorted(row_weighting_search(inst, start, 1000, float("inf"))) == [0, 1]


@pytest.mark.parametrize("search", [row_weighting_search, penalty_search])
def test_search_is_deterministic_by_seed_and_keeps_to_its_columns(search):
    inst = random_cover_instance(11, rows=120, cols=400, density=0.04, unicost=search is row_weighting_search)
    start = greedy_cover(inst)
    core = np.arange(0, 400, 2)
    runs = [search(inst, start, 5000, float("inf"), seed=3, columns=core) for _ in range(2)]
    assert runs[0] == runs[1]
    assert set(runs[0]) <= set(core.tolist()) | set(start)
    assert inst.feasible(runs[0]) and inst.cost(runs[0]) <= inst.cost(start)


@needs_highspy
def test_best_on_unit_costs_reaches_the_optimum_greedy_misses():
    inst = random_cover_instance(5, rows=100, cols=300, density=0.04)
    optimum_cols, _, proven, _ = exact.solve_cover_ip(inst, time_limit=60)
    assert proven
    greedy = greedy_cover(inst)
    assert len(greedy) > len(optimum_cols)               # the instance is one where the search has work to do
    found, bound = best_cover(inst, time_limit=600, seed=0, search_steps=30_000)
    assert inst.feasible(found) and len(found) == len(optimum_cols)
    assert bound <= len(optimum_cols) + 1e-9


@needs_highspy
def test_cheapest_columns_search_when_they_alone_cover():
    # Like OR-Library's NRF: 1,000 columns of cost 1-100, of which the 40 of cost 1 cover every row;
    # the optimum is a unit-cost cover among those.
    rng = np.random.default_rng(2)
    rows, cols = 200, 1000
    dense = rng.random((rows, cols)) < 0.08
    costs = rng.integers(2, 101, size=cols).astype(float)
    costs[:40] = 1.0
    dense[np.arange(rows), rng.integers(40, size=rows)] = True
    inst = CoverInstance(SparseBoolMatrix.from_dense(dense), costs, np.ones(rows))
    optimum_cols, _, proven, _ = exact.solve_cover_ip(inst, time_limit=120)
    assert proven and set(optimum_cols) <= set(range(40))
    offered = []
    _cheapest_columns_search(inst, offered.append, 20_000, float("inf"), 0, 0.0, None)
    assert len(offered) == 1 and set(offered[0]) <= set(range(40)) and inst.feasible(offered[0])
    assert inst.cost(offered[0]) == pytest.approx(inst.cost(optimum_cols))
    found, _ = best_cover(inst, time_limit=600, seed=0, search_steps=30_000)
    assert inst.feasible(found) and inst.cost(found) == pytest.approx(inst.cost(optimum_cols))
    # When the cheapest columns leave a row uncovered there is nothing to search: make a row's only
    # cheap column dearer.
    lonely = np.flatnonzero(dense[:, :40].sum(axis=1) == 1)[0]
    costs[np.flatnonzero(dense[lonely, :40])] = 2.0
    offered.clear()
    _cheapest_columns_search(CoverInstance(inst.matrix, costs, np.ones(rows)), offered.append, 1000,
                             float("inf"), 0, 0.0, None)
    assert offered == []


def test_dense_gains_equal_the_weight_of_the_uncovered_rows(monkeypatch):
    # Wide columns (36 rows on average) take the dense path; its gains, and the search's whole path,
    # must be those of the gather over every row measured.
    inst = random_cover_instance(7, rows=60, cols=300, density=0.6)
    dense = inst.matrix.to_dense()
    start = greedy_cover(inst)[:-2]                  # two columns short: some rows uncovered
    st = local_search._CoverState(inst, None, start)
    assert st.member is not None and 0 < len(st.uncovered) < st.dense_below
    st.raise_uncovered(2.5)
    open_weight = np.zeros(inst.matrix.n_rows)
    open_weight[st.uncovered] = 3.5                  # every row starts at weight 1
    for r in st.uncovered:
        cand, gains = st.row_gains(r)
        np.testing.assert_allclose(gains, open_weight @ dense[:, cand])
    paths = []
    for entries in (local_search.DENSE_ENTRIES, 0):
        monkeypatch.setattr(local_search, "DENSE_ENTRIES", entries)
        paths.append(row_weighting_search(inst, greedy_cover(inst), 3_000, float("inf"), seed=1))
    assert paths[0] == paths[1] and inst.feasible(paths[0])
