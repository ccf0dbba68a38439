"""Exact (HiGHS) and best (numpy) covering against brute force; bounds; registration; OR-Library reader."""

import itertools
import sys

import numpy as np
import pytest

from core import covering
from core.covering import solvers
from core.covering.greedy import greedy, registration_greedy
from core.covering import exact
from core.errors import PlanInputError
from core.covering.best import best_cover
from core.covering.lagrangian import subgradient
from core.sparse import SparseBoolMatrix
from core.covering.orlib import read_orlib
from core.registration import is_connected, normalizer, registration_edges, sigma_matrix
from core.covering.instance import CoverInstance
from optional_packages import needs_highspy


def random_instance(rng, rows=14, cols=10, density=0.3):
    dense = rng.random((rows, cols)) < density
    dense[np.arange(rows), rng.integers(cols, size=rows)] = True       # every row coverable
    return SparseBoolMatrix.from_dense(dense), rng.integers(1, 10, size=cols).astype(float)


def brute_force(matrix, costs, target=1.0, weights=None, threshold=None):
    """Cheapest feasible subset by enumeration (and connected at `threshold` when given)."""
    weights = np.ones(matrix.n_rows) if weights is None else weights
    dense = matrix.to_dense()
    need = target * weights[dense.any(axis=1)].sum() * (1 - 1e-12)
    best = (np.inf, None)
    m_s = normalizer(matrix)
    for k in range(1, matrix.n_cols + 1):
        for combo in itertools.combinations(range(matrix.n_cols), k):
            c = costs[list(combo)].sum()
            if c >= best[0] or weights[dense[:, combo].any(axis=1)].sum() < need:
                continue
            if threshold is not None and k > 1:
                if not is_connected(k, registration_edges(sigma_matrix(matrix, combo, m_s), threshold)):
                    continue
            best = (c, combo)
    return best


@needs_highspy
@pytest.mark.parametrize("seed", range(8))
def test_exact_and_best_match_brute_force(seed):
    rng = np.random.default_rng(seed)
    matrix, costs = random_instance(rng)
    opt, _ = brute_force(matrix, costs)
    w = np.ones(matrix.n_rows)
    ex = covering.solve("exact", matrix, w, threshold=0.0, costs=costs, time_limit=20)
    assert ex.optimal and ex.cost == pytest.approx(opt) and ex.lower_bound == pytest.approx(opt)
    be = covering.solve("best", matrix, w, threshold=0.0, costs=costs, time_limit=2, seed=seed)
    assert be.cost == pytest.approx(opt)               # tiny instances: the heuristic finds the optimum
    assert be.lower_bound <= opt + 1e-9
    for res in (ex, be):
        assert CoverInstance(matrix, costs, w).feasible(res.selected)


@needs_highspy
@pytest.mark.parametrize("seed", range(5))
def test_registration_constrained_optimum(seed):
    rng = np.random.default_rng(100 + seed)
    threshold = 0.25
    combo = None
    while combo is None:             # draw until the instance has a connected cover at all
        matrix, _ = random_instance(rng, rows=16, cols=9, density=0.35)
        costs = np.ones(matrix.n_cols)
        opt, combo = brute_force(matrix, costs, threshold=threshold)
    w = np.ones(matrix.n_rows)
    ex = covering.solve("exact", matrix, w, threshold=threshold, costs=costs, time_limit=20)
    be = covering.solve("best", matrix, w, threshold=threshold, costs=costs, time_limit=2)
    rg = covering.solve("registration-greedy", matrix, w, threshold=threshold)
    assert ex.cost == pytest.approx(opt) and ex.optimal
    assert opt <= be.cost <= rg.cost
    m_s = normalizer(matrix)
    for res in (ex, be):
        k = len(res.selected)
        assert is_connected(k, registration_edges(sigma_matrix(matrix, res.selected, m_s), threshold))
        # acquisition order: each view after the first registers with an earlier one
        sig = sigma_matrix(matrix, res.selected, m_s)
        assert all((sig[i, :i] >= threshold).any() for i in range(1, k))


@needs_highspy
def test_partial_covering_optimum():
    rng = np.random.default_rng(7)
    matrix, costs = random_instance(rng, rows=14, cols=10)
    weights = rng.uniform(0.5, 2.0, size=matrix.n_rows)
    opt, _ = brute_force(matrix, costs, target=0.7, weights=weights)
    ex = covering.solve("exact", matrix, weights, target_coverage=0.7, threshold=0.0, costs=costs)
    be = covering.solve("best", matrix, weights, target_coverage=0.7, threshold=0.0, costs=costs, time_limit=2)
    assert ex.optimal and ex.cost == pytest.approx(opt)
    assert be.cost >= opt - 1e-9 and be.lower_bound <= opt + 1e-9
    assert CoverInstance(matrix, costs, weights, 0.7).feasible(be.selected)


def test_lagrangian_bound_never_exceeds_the_optimum():
    for seed in range(10):
        rng = np.random.default_rng(200 + seed)
        matrix, costs = random_instance(rng, rows=12, cols=9)
        opt, _ = brute_force(matrix, costs)
        inst = CoverInstance(matrix, costs, np.ones(matrix.n_rows))
        bound, u = subgradient(inst, upper_bound=costs.sum(), deadline=float("inf"))
        assert bound <= opt + 1e-9 and np.all(u >= 0)


def test_best_is_deterministic_by_seed_and_gains_over_greedy():
    rng = np.random.default_rng(3)
    dense = rng.random((120, 300)) < 0.05
    dense[np.arange(120), rng.integers(300, size=120)] = True
    matrix = SparseBoolMatrix.from_dense(dense)
    costs = rng.integers(1, 100, size=300).astype(float)
    w = np.ones(120)
    greedy = covering.solve("greedy", matrix, w, threshold=0.0, costs=costs)
    runs = [best_cover(CoverInstance(matrix, costs, w), time_limit=600, seed=1, dives=5, lns_rounds=50,
                       search_steps=20_000)[0]
            for _ in range(2)]
    assert runs[0] == runs[1]
    assert costs[runs[0]].sum() < greedy.cost


@needs_highspy
def test_view_costs_steer_greedy_to_cheaper_views():
    # two columns cover the same rows; the cheaper one is taken when costs differ
    matrix = SparseBoolMatrix.from_dense(np.array([[1, 1, 0], [1, 1, 0], [0, 0, 1]], bool))
    w = np.ones(3)
    assert greedy(matrix, w).selected[0] == 0
    assert greedy(matrix, w, costs=np.array([5.0, 1.0, 1.0])).selected == [1, 2]
    ex = covering.solve("exact", matrix, w, threshold=0.0, costs=np.array([5.0, 1.0, 1.0]))
    assert sorted(ex.selected) == [1, 2] and ex.cost == 2.0 and ex.optimal


def test_time_limit_must_be_positive():
    matrix = SparseBoolMatrix.from_dense(np.eye(3, dtype=bool))
    for bad in (0, -1, float("nan")):
        with pytest.raises(PlanInputError, match="time limit must be a positive number of seconds"):
            covering.solve("best", matrix, np.ones(3), time_limit=bad)


@needs_highspy
def test_highs_prints_nothing(capfd):
    # highspy's constructor writes a banner to the process's stdout unless output is off before it logs;
    # the CLI summary and the OR-Library table are read by scripts.
    rng = np.random.default_rng(3)
    matrix, costs = random_instance(rng)
    covering.solve("exact", matrix, np.ones(matrix.n_rows), threshold=0.0, costs=costs, time_limit=5)
    covering.solve("best", matrix, np.ones(matrix.n_rows), threshold=0.0, costs=costs, time_limit=1)
    out, err = capfd.readouterr()
    assert out == "" and err == ""


def test_missing_highspy_is_reported_clearly(monkeypatch):
    monkeypatch.setattr(exact, "_HIGHS", None)
    monkeypatch.setitem(sys.modules, "highspy", None)        # makes `import highspy` fail
    ok, message = exact.highs_status()
    assert not ok and "the exact solver needs the package highspy" in message
    matrix = SparseBoolMatrix.from_dense(np.eye(3, dtype=bool))
    with pytest.raises(PlanInputError, match="needs the package highspy"):
        covering.solve("exact", matrix, np.ones(3), threshold=0.0)
    # best still runs on numpy alone, with its Lagrangian bound
    res = covering.solve("best", matrix, np.ones(3), threshold=0.0, time_limit=1)
    assert res.cost == 3 and res.lower_bound == 3 and res.optimal
    monkeypatch.setattr(exact, "_HIGHS", None)


@needs_highspy
def test_orlib_reader(tmp_path):
    f = tmp_path / "tiny.txt"
    f.write_text("3 4\n 2 3 4\n 5\n2 1 2\n1 3\n3 2 3\n 4\n")
    matrix, costs = read_orlib(f)
    assert matrix.n_rows == 3 and matrix.n_cols == 4 and costs.tolist() == [2, 3, 4, 5]
    assert matrix.to_dense().astype(int).tolist() == [[1, 1, 0, 0], [0, 0, 1, 0], [0, 1, 1, 1]]
    res = covering.solve("exact", matrix, np.ones(3), threshold=0.0, costs=costs)
    assert res.cost == 6 and sorted(res.selected) == [0, 2]


@pytest.mark.parametrize("text, message", [
    ("3 4\n1 2 3\n", "line 2: file ends early, expected cost of column 4"),
    ("2 2\n1 1\n1 1\n1 x\n", "line 4: expected a column of row 2, found 'x'"),
    ("2 2\n1 1\n1 1\n1 3\n", "line 4: column 3 of row 2 is outside 1..2"),
    ("2 2\n1 1\n1 1\n1 2\n7\n", "line 5: unexpected data after the last row"),
    ("x 2\n", "line 1: expected the number of rows, found 'x'"),
])
def test_orlib_reader_names_the_broken_line(tmp_path, text, message):
    f = tmp_path / "bad.txt"
    f.write_text(text)
    with pytest.raises(PlanInputError, match=message):
        read_orlib(f)


@pytest.mark.parametrize("method", ["best", pytest.param("exact", marks=needs_highspy)])
def test_cancel_stops_best_and_exact_and_progress_is_reported(method):
    from core.errors import PlanCancelled
    import time
    rng = np.random.default_rng(11)
    dense = rng.random((400, 4000)) < 0.02           # like OR-Library set C: seconds for HiGHS, minutes for best
    dense[np.arange(400), rng.integers(4000, size=400)] = True
    matrix = SparseBoolMatrix.from_dense(dense)
    costs = rng.integers(1, 100, size=4000).astype(float)
    reports = []
    t0 = time.perf_counter()
    with pytest.raises(PlanCancelled):
        covering.solve(method, matrix, np.ones(400), threshold=0.0, costs=costs, time_limit=600,
                       progress=lambda f, t: reports.append((f, t)),
                       should_cancel=lambda: time.perf_counter() - t0 > 0.5)
    assert reports and all(0 <= f <= 1 for f, _ in reports)
    assert reports[-1][1].startswith(method)


@pytest.mark.parametrize("method", ["best", pytest.param("exact", marks=needs_highspy)])
def test_unmeetable_target_still_gets_the_reachable_part_optimised(method):
    # Columns 0-12 and an island column 13 (rows 24, 25) that registers with nobody: no connected plan
    # covers everything. Registration-greedy covers what its component can with 7 views; 5 suffice.
    rng = np.random.default_rng(306)
    matrix, _ = random_instance(rng, rows=24, cols=13, density=0.25)
    dense = np.zeros((26, 14), bool)
    dense[:24, :13] = matrix.to_dense()
    dense[24:, 13] = True
    m, w, threshold = SparseBoolMatrix.from_dense(dense), np.ones(26), 0.2
    rg = registration_greedy(m, w, threshold=threshold)
    reach = dense[:, rg.selected].any(axis=1).mean()
    opt, _ = brute_force(m, np.ones(14), target=reach, threshold=threshold)
    assert not rg.target_met and (len(rg.selected), opt) == (7, 5)
    result = covering.solve(method, m, w, threshold=threshold, time_limit=20)
    assert not result.target_met and result.message == rg.message
    assert dense[:, result.selected].any(axis=1).mean() == pytest.approx(reach)
    assert is_connected(len(result.selected),
                        registration_edges(sigma_matrix(m, result.selected, normalizer(m)), threshold))
    if method == "exact":
        assert len(result.selected) == opt and result.optimal and result.lower_bound == pytest.approx(opt)
    else:
        assert opt <= len(result.selected) < len(rg.selected) and result.lower_bound <= opt


@needs_highspy
def test_exact_without_the_flow_model_when_it_would_be_too_large(monkeypatch):
    # Above FLOW_MAX_PAIRS registrable pairs exact keeps to the covering IP's bound and the heuristic's plan.
    rng = np.random.default_rng(104)
    threshold, combo = 0.25, None
    while combo is None:
        matrix, _ = random_instance(rng, rows=16, cols=9, density=0.35)
        opt, combo = brute_force(matrix, np.ones(matrix.n_cols), threshold=threshold)
    monkeypatch.setattr(solvers, "FLOW_MAX_PAIRS", 0)
    calls = []
    real = exact.solve_cover_ip
    monkeypatch.setattr(solvers.exact_mod, "solve_cover_ip",
                        lambda *a, **k: calls.append(k.get("pairs")) or real(*a, **k))
    result = covering.solve("exact", matrix, np.ones(matrix.n_rows), threshold=threshold, time_limit=5)
    assert calls == [None]                      # only the unconstrained covering IP was built
    assert is_connected(len(result.selected),
                        registration_edges(sigma_matrix(matrix, result.selected, normalizer(matrix)), threshold))
    assert opt <= result.cost and result.lower_bound <= opt
    assert result.optimal == (result.cost <= result.lower_bound)


def test_best_search_budget_comes_from_the_whole_limit(monkeypatch):
    # The step count must not shrink with however long the LP bound took: the same plan on every run.
    from core.covering import best
    rng = np.random.default_rng(5)
    matrix, costs = random_instance(rng, rows=30, cols=40)
    seen = []
    real_best, real_lp = solvers.best_cover, exact.lp_bound

    def spy(inst, **kw):
        seen.append((kw["search_steps"], best.search_budget(inst, 2.0)))
        return real_best(inst, **kw)

    def slow_lp(inst, time_limit):
        import time
        time.sleep(0.2)
        return real_lp(inst, time_limit)

    monkeypatch.setattr(solvers, "best_cover", spy)
    monkeypatch.setattr(exact, "lp_bound", slow_lp)
    for unit in (True, False):
        covering.solve("best", matrix, np.ones(30), threshold=0.0, costs=np.ones(40) if unit else costs,
                       time_limit=2.0)
    assert len(seen) == 2 and all(steps == expected > 0 for steps, expected in seen)
    # Unit costs: RWLS's expected steps in 80% of the limit (about 48k a second here); costs: 25k a second.
    unit_inst = CoverInstance(matrix, np.ones(40), np.ones(30))
    assert best.search_budget(unit_inst, 2.0) == int(0.8 * 2.0 * best.rwls_steps_per_second(unit_inst))
    assert best.search_budget(CoverInstance(matrix, costs, np.ones(30)), 2.0) == 50_000
