"""Sigma, the registration graph, and greedy / registration-greedy on instances with known optima."""

import itertools

import numpy as np
import pytest

from core.covering import solve
from core.covering.greedy import greedy, registration_greedy
from core.errors import PlanInputError
from core.sparse import SparseBoolMatrix
from core.registration import is_connected, normalizer, overlaps_with, registration_edges, sigma_matrix

# Columns: 0 A={0,1,2,3}  1 C={2,3,4,5}  2 B={0,1,4}  3 D={1,4,7,8}; row 6 is measured by nobody.
COLUMNS = [{0, 1, 2, 3}, {2, 3, 4, 5}, {0, 1, 4}, {1, 4, 7, 8}]


def matrix_of(columns, n_rows):
    dense = np.zeros((n_rows, len(columns)), dtype=bool)
    for j, rows in enumerate(columns):
        dense[list(rows), j] = True
    return SparseBoolMatrix.from_dense(dense)


def brute_force_optimum(columns, n_rows, threshold=None):
    """Fewest columns covering every coverable row (and, with a threshold, with a connected graph)."""
    m = matrix_of(columns, n_rows)
    coverable = set().union(*columns)
    m_s = max(len(c) for c in columns)
    for k in range(1, len(columns) + 1):
        for combo in itertools.combinations(range(len(columns)), k):
            if set().union(*(columns[j] for j in combo)) != coverable:
                continue
            if threshold is not None:
                sig = sigma_matrix(m, combo, m_s)
                if not is_connected(k, registration_edges(sig, threshold)):
                    continue
            return k
    return None


def test_sigma_on_a_hand_made_matrix():
    m = matrix_of(COLUMNS, 9)
    assert normalizer(m) == 4
    sig = sigma_matrix(m, [0, 1, 2, 3])
    expected = np.array([[4, 2, 2, 1], [2, 4, 1, 1], [2, 1, 3, 2], [1, 1, 2, 4]]) / 4
    np.testing.assert_allclose(sig, expected)
    np.testing.assert_array_equal(overlaps_with(m, m.by_row(), 2), [2, 1, 3, 2])
    assert registration_edges(sig, 0.5) == [[0, 1, 0.5], [0, 2, 0.5], [2, 3, 0.5]]
    assert is_connected(4, registration_edges(sig, 0.5))
    assert not is_connected(4, registration_edges(sig, 0.6))
    assert is_connected(1, []) and not is_connected(0, [])


def test_greedy_finds_the_optimum_but_breaks_registration():
    m = matrix_of(COLUMNS, 9)
    result = greedy(m, np.ones(9))
    assert result.selected == [0, 3, 1]        # A, then D (3 new rows), then C for row 5
    assert result.new_points == [4, 3, 1]
    assert len(result.selected) == brute_force_optimum(COLUMNS, 9)
    assert result.target_met
    sig = sigma_matrix(m, result.selected)
    assert not is_connected(3, registration_edges(sig, 0.5))


def test_registration_greedy_adds_a_bridge_and_reaches_the_constrained_optimum():
    m = matrix_of(COLUMNS, 9)
    result = registration_greedy(m, np.ones(9), threshold=0.5)
    assert result.selected == [0, 1, 2, 3]
    assert result.bridges == [False, False, True, False]
    assert result.new_points == [4, 2, 0, 2]
    assert result.target_met
    sig = sigma_matrix(m, result.selected)
    assert is_connected(4, registration_edges(sig, 0.5))
    assert len(result.selected) == brute_force_optimum(COLUMNS, 9, threshold=0.5)


def test_registration_greedy_reports_area_it_cannot_reach():
    columns = COLUMNS + [{9, 10}]             # an island: overlaps nobody
    m = matrix_of(columns, 11)
    result = registration_greedy(m, np.ones(11), threshold=0.5)
    assert not result.target_met
    assert 4 not in result.selected
    assert "do not register (t_r = 0.5)" in result.message and "has 2 components" in result.message
    assert "20.00%" in result.message          # 2 of 10 coverable rows


def test_target_coverage_fraction_stops_early_with_weights():
    m = matrix_of(COLUMNS, 9)
    weights = np.array([5, 5, 5, 5, 1, 1, 0, 1, 1], float)   # A alone holds 20/24 of the coverable weight
    assert greedy(m, weights, target_coverage=0.8).selected == [0]
    assert len(greedy(m, weights, target_coverage=0.9).selected) == 2


def test_bad_solver_settings_are_refused():
    m = matrix_of(COLUMNS, 9)
    with pytest.raises(PlanInputError, match="unknown solver 'magic'"):
        solve("magic", m, np.ones(9))
    with pytest.raises(PlanInputError, match=r"registration threshold must be in \[0, 1\], got 1.5"):
        registration_greedy(m, np.ones(9), threshold=1.5)
    with pytest.raises(PlanInputError, match=r"target coverage must be in \(0, 1\]"):
        greedy(m, np.ones(9), target_coverage=float("nan"))


def test_random_instances_match_brute_force_when_greedy_is_not_worse_than_ln_bound():
    rng = np.random.default_rng(0)
    for _ in range(30):
        n_rows, n_cols = 12, 8
        columns = [set(np.flatnonzero(rng.random(n_rows) < 0.35)) or {0} for _ in range(n_cols)]
        m = matrix_of(columns, n_rows)
        result = greedy(m, np.ones(n_rows))
        covered = set().union(*(columns[j] for j in result.selected))
        assert covered == set().union(*columns)
        opt = brute_force_optimum(columns, n_rows)
        # Greedy's guarantee: at most H(max |S_j|) times the optimum.
        harmonic = sum(1 / k for k in range(1, max(len(c) for c in columns) + 1))
        assert opt <= len(result.selected) <= harmonic * opt + 1e-9
        reg = registration_greedy(m, np.ones(n_rows), threshold=0.2)
        sig = sigma_matrix(m, reg.selected)
        assert is_connected(len(reg.selected), registration_edges(sig, 0.2))
