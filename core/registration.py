"""Registration (contract): cross-correlation sigma and the registration graph.

``S_j`` = rows measured by candidate j; ``m_S = max_j |S_j|``;
``sigma_kj = |S_k ∩ S_j| / m_S``; k and j can register when
``sigma_kj >= t_r``. A plan's registration graph has its views as nodes and an
edge per registrable pair; the constraint asks that it be connected.
"""

from __future__ import annotations

import numpy as np

from .errors import PlanCancelled, PlanInputError
from .sparse import SparseBoolMatrix, gather_runs


def check_threshold(threshold) -> float:
    t = float(threshold)
    if not np.isfinite(t) or not 0.0 <= t <= 1.0:
        raise PlanInputError(f"registration threshold must be in [0, 1], got {threshold}")
    return t


def normalizer(matrix: SparseBoolMatrix) -> int:
    """m_S: the largest number of samples any candidate measures."""
    counts = matrix.column_counts()
    return int(counts.max()) if len(counts) else 0


def overlaps_with(matrix: SparseBoolMatrix, row_csr, j: int) -> np.ndarray:
    """(v,) int64: |S_j ∩ S_k| for every candidate k, from the row-wise transpose."""
    indptr, cols = row_csr
    rows = matrix.column(j)
    if len(rows) == 0:
        return np.zeros(matrix.n_cols, dtype=np.int64)
    return np.bincount(gather_runs(indptr, cols, rows)[0], minlength=matrix.n_cols)


def components(matrix: SparseBoolMatrix, row_csr, need: float, progress=None, should_cancel=None) -> np.ndarray:
    """(v,) int64 label of each candidate's component in the registration graph of all candidates.

    Two candidates are adjacent when they share at least `need` samples
    (``need = t_r * m_S``). Breadth-first search, one overlap count per candidate.
    Labels are numbered in order of each component's lowest candidate index.
    """
    label = np.full(matrix.n_cols, -1, dtype=np.int64)
    current, visited = 0, 0
    for seed in range(matrix.n_cols):
        if label[seed] >= 0:
            continue
        label[seed] = current
        frontier = [seed]
        while frontier:
            nxt = []
            for k in frontier:
                visited += 1
                if visited % 64 == 0:
                    if should_cancel is not None and should_cancel():
                        raise PlanCancelled("covering cancelled")
                    if progress is not None:
                        progress(visited / matrix.n_cols, f"registration graph {visited}/{matrix.n_cols}")
                reach = np.flatnonzero((overlaps_with(matrix, row_csr, k) >= need) & (label < 0))
                label[reach] = current
                nxt.extend(reach.tolist())
            frontier = nxt
        current += 1
    return label


def sigma_matrix(matrix: SparseBoolMatrix, views, m_s: int | None = None) -> np.ndarray:
    """(k, k) float sigma between the given candidate columns (diagonal = |S_j| / m_S)."""
    views = list(views)
    m_s = normalizer(matrix) if m_s is None else m_s
    k = len(views)
    out = np.zeros((k, k))
    if m_s == 0 or k == 0:
        return out
    member = np.zeros((k, matrix.n_rows), dtype=bool)
    for i, j in enumerate(views):
        member[i, matrix.column(j)] = True
    counts = member.astype(np.float64) @ member.T.astype(np.float64)
    return counts / m_s


def registration_edges(sigma: np.ndarray, threshold: float):
    """Every registrable pair [a, b, sigma] with a < b, sorted by (a, b)."""
    a, b = np.nonzero(np.triu(sigma >= threshold, k=1))
    return [[int(i), int(j), float(sigma[i, j])] for i, j in zip(a, b)]


def is_connected(n_nodes: int, edges) -> bool:
    """Whether the graph on nodes 0..n-1 with the given [a, b, ...] edges is connected (one node is)."""
    if n_nodes == 0:
        return False
    parent = list(range(n_nodes))

    def find(x):
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    for e in edges:
        ra, rb = find(int(e[0])), find(int(e[1]))
        if ra != rb:
            parent[ra] = rb
    return len({find(i) for i in range(n_nodes)}) == 1
