"""The registration graph of all candidates against a dense, plainly written reference of the contract.

The reference counts every pair's overlap with a dense product, finds components by breadth-first search
and runs registration-greedy (with its bridges) on those dense counts. It shares no code with core/.
"""

import numpy as np
import pytest

from core.covering.greedy import registration_greedy
from core.registration import RegistrationGraph, overlap_needed, overlapping_pairs
from core.sparse import SparseBoolMatrix


def dense_sigma(dense):
    counts = dense.T.astype(np.int64) @ dense.astype(np.int64)
    m_s = int(dense.sum(axis=0).max())
    return counts / m_s


def reference_components(adjacent):
    v = len(adjacent)
    label = np.full(v, -1)
    current = 0
    for seed in range(v):
        if label[seed] >= 0:
            continue
        label[seed], queue = current, [seed]
        while queue:
            k = queue.pop()
            for j in np.flatnonzero(adjacent[k] & (label < 0)):
                label[j] = current
                queue.append(j)
        current += 1
    return label


def reference_registration_greedy(dense, weights, threshold):
    """Registration-greedy on dense sigma: the widest component, the largest area gain, bridges by BFS."""
    sigma = dense_sigma(dense)
    adjacent = sigma >= threshold
    np.fill_diagonal(adjacent, False)
    label = reference_components(adjacent)
    reach = [weights[dense[:, label == c].any(axis=1)].sum() for c in range(label.max() + 1)]
    allowed = label == int(np.argmax(reach))
    covered = np.zeros(len(dense), bool)
    chosen, registrable = [], np.zeros(dense.shape[1], bool)
    coverable_weight = weights[dense.any(axis=1)].sum()

    def gain():
        return (dense & ~covered[:, None]).T.astype(float) @ weights

    while weights[covered].sum() < coverable_weight * (1 - 1e-12):
        g = gain()
        mask = allowed if not chosen else registrable.copy()
        mask[chosen] = False
        merit = np.where(mask, g, 0.0)
        j = int(np.argmax(merit))
        if merit[j] <= 0:
            if not chosen or not (g[allowed] > 0).any():
                break
            # Shortest path from the chosen views to a view with gain; its first step is the bridge.
            start = np.flatnonzero(mask)
            seen = registrable.copy()
            seen[chosen] = True
            origin = {int(k): int(k) for k in start}
            level, j = list(start), None
            while level and j is None:
                nxt = []
                for k in level:
                    reach_k = np.flatnonzero(adjacent[k] & ~seen)
                    if (g[reach_k] > 0).any():
                        j = origin[k]
                        break
                    for r in reach_k:
                        seen[r] = True
                        origin[int(r)] = origin[k]
                        nxt.append(int(r))
                level = sorted(nxt, key=lambda r: origin[r])
            if j is None:
                break
        chosen.append(j)
        covered |= dense[:, j]
        registrable |= adjacent[j]
    return chosen


def random_local_matrix(rng, rows, cols, reach):
    """Rows and columns on a circle; a column measures the rows within `reach` of it (a local scanner)."""
    row_angle = rng.uniform(0, 2 * np.pi, rows)
    col_angle = rng.uniform(0, 2 * np.pi, cols)
    width = rng.uniform(0.5, 1.5, cols) * reach
    gap = np.abs(np.angle(np.exp(1j * (row_angle[:, None] - col_angle[None, :]))))
    dense = (gap <= width[None, :]) & (rng.random((rows, cols)) < 0.85)
    return dense


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("threshold", [0.05, 0.2, 0.45])
def test_edges_and_components_equal_the_dense_definition(seed, threshold):
    rng = np.random.default_rng(seed)
    dense = random_local_matrix(rng, 300, 120, reach=rng.uniform(0.1, 0.6))
    matrix = SparseBoolMatrix.from_dense(dense)
    graph = RegistrationGraph(matrix, threshold)
    sigma = dense_sigma(dense)
    adjacent = sigma >= threshold
    np.fill_diagonal(adjacent, False)
    for j in range(matrix.n_cols):
        np.testing.assert_array_equal(graph.neighbours_of(j), np.flatnonzero(adjacent[j]))
        np.testing.assert_array_equal(graph.overlaps(j, by_bits=True), graph.overlaps(j, by_bits=False))
    np.testing.assert_array_equal(graph.labels, reference_components(adjacent))
    a, b = np.nonzero(np.triu(adjacent, k=1))
    np.testing.assert_array_equal(graph.pairs(), np.column_stack([a, b]))
    counts = (dense.T.astype(int) @ dense.astype(int))[a, b]
    found = overlapping_pairs(matrix, graph.need)
    np.testing.assert_array_equal(found[1], counts)
    if len(a) > 1:
        assert graph.pairs(limit=len(a) - 1) is None
        assert len(graph.pairs(limit=len(a))) == len(a)


def test_a_lone_component_is_found_exactly_even_when_its_rows_are_shared_below_the_threshold():
    # Columns 0-2 share 4 rows pairwise (they register); column 3 shares 1 row with each (it does not).
    dense = np.zeros((12, 4), bool)
    dense[0:6, 0] = dense[2:8, 1] = dense[0:4, 2] = True
    dense[[0, 8, 9, 10, 11], 3] = True
    dense[[5, 6], 2] = True
    graph = RegistrationGraph(SparseBoolMatrix.from_dense(dense), 0.5)
    assert graph.need == 3                      # m_S = 6: sigma >= 0.5 takes 3 shared rows
    assert graph.labels.tolist() == [0, 0, 0, 1]
    assert graph.n_components == 2
    assert graph.connected([0, 1]) and not graph.connected([0, 3]) and graph.connected([3])


def test_sigma_exactly_at_the_threshold_registers():
    # m_S = 10; 0.3 * 10 = 3.0000000000000004 in floating point, yet 3 / 10 >= 0.3 as sigma is computed.
    assert overlap_needed(0.3, 10) == 3 and 3 / 10 >= 0.3
    dense = np.zeros((20, 2), bool)
    dense[0:10, 0] = True
    dense[7:14, 1] = True
    graph = RegistrationGraph(SparseBoolMatrix.from_dense(dense), 0.3)
    assert graph.neighbours_of(0).tolist() == [1] and graph.n_components == 1


def test_threshold_zero_is_a_complete_graph_without_listing_pairs():
    dense = np.eye(5, dtype=bool)               # nobody shares a row, yet at t_r = 0 every pair registers
    graph = RegistrationGraph(SparseBoolMatrix.from_dense(dense), 0.0)
    assert graph.complete and graph.n_components == 1 and graph.connected([0, 4])
    assert graph.neighbours_of(2).tolist() == [0, 1, 3, 4]
    with pytest.raises(ValueError, match="does not list its pairs"):
        graph.pairs()


def test_components_expand_few_candidates_when_everyone_registers():
    # A room: every candidate sees most of the surface. One expansion labels all of them.
    rng = np.random.default_rng(3)
    dense = rng.random((2000, 300)) < 0.8
    graph = RegistrationGraph(SparseBoolMatrix.from_dense(dense), 0.2)
    assert graph.n_components == 1
    assert graph.stats["expansions"] <= 2 and graph.stats["rows_counted"] <= 2


@pytest.mark.parametrize("seed", range(8))
def test_registration_greedy_equals_the_dense_reference(seed):
    rng = np.random.default_rng(100 + seed)
    dense = random_local_matrix(rng, 400, 150, reach=rng.uniform(0.15, 0.4))
    weights = rng.integers(4, 13, 400) / 8      # dyadic: sums are exact, so ties are ties in both
    threshold = [0.1, 0.2, 0.3, 0.4][seed % 4]
    result = registration_greedy(SparseBoolMatrix.from_dense(dense), weights, 1.0, threshold)
    assert result.selected == reference_registration_greedy(dense, weights, threshold)


@pytest.mark.parametrize("seed", [20, 22, 31, 36, 61, 62, 67, 80, 88])
def test_bridges_equal_the_dense_reference(seed):
    # Random sets of varied sizes where registration-greedy needs bridge views (found by search).
    rng = np.random.default_rng(seed)
    dense = rng.random((60, 40)) < rng.uniform(0.05, 0.3, 40)[None, :]
    weights = rng.integers(4, 13, 60) / 8
    result = registration_greedy(SparseBoolMatrix.from_dense(dense), weights, 1.0, 0.25)
    assert any(result.bridges)
    assert result.selected == reference_registration_greedy(dense, weights, 0.25)
