"""The registration-greedy covering as it was at commit 2a3dc85: the baseline benchmarks/scale.py measures against.

Not used by the planner. A self-contained copy of the old code (`git show 2a3dc85:core/covering.py`:
`_State`, `_record`, `registration_greedy`, `_bridge`; `git show 2a3dc85:core/registration.py`:
`check_threshold`, `normalizer`, `overlaps_with`, `components`; `git show 2a3dc85:core/measurability.py`:
`gather_runs`), adapted only to import from the current core where it must: the matrix is now
`core.sparse.SparseBoolMatrix` (then `Measurability`, the same fields and methods) and the result
`core.covering.result.CoverResult` (then defined in core/covering.py, the same fields); the errors come
from `core.errors`. The algorithm, tie-breaking and constants are unchanged, so on the same matrix it
chooses the same views as the planner did before the rewrite.

Its cost is what the rewrite removes: `components` and every `_bridge` step call `overlaps_with` once per
candidate they visit, each a gather over the rows the candidate measures and, for each row, over every
candidate measuring it, i.e. O(sum over rows of (views sharing the row)^2) for the whole graph.
"""

from __future__ import annotations

import time

import numpy as np

from core.covering.result import CoverResult, check_target
from core.errors import PlanCancelled, PlanInputError
from core.sparse import SparseBoolMatrix


# --- from 2a3dc85:core/measurability.py ---------------------------------------------------------------

def gather_runs(ptr, values, which):
    """The runs values[ptr[k]:ptr[k + 1]] for each k of `which` (n,), concatenated, and their lengths (n,)."""
    starts = ptr[which]
    lengths = ptr[which + 1] - starts
    offsets = np.arange(int(lengths.sum())) - np.repeat(np.cumsum(lengths) - lengths, lengths)
    return values[np.repeat(starts, lengths) + offsets], lengths


# --- from 2a3dc85:core/registration.py ----------------------------------------------------------------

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


# --- from 2a3dc85:core/covering.py --------------------------------------------------------------------

class _State:
    """Uncovered weight per column, kept current as rows get covered (O(nnz) in all)."""

    def __init__(self, matrix: SparseBoolMatrix, weights, costs=None):
        self.matrix = matrix
        self.costs = np.ones(matrix.n_cols) if costs is None else np.asarray(costs, dtype=np.float64)
        self.weights = np.asarray(weights, dtype=np.float64)
        self.rows = matrix.by_row()
        cols = np.repeat(np.arange(matrix.n_cols), matrix.column_counts())
        self.gain = np.bincount(cols, weights=self.weights[matrix.indices], minlength=matrix.n_cols)
        self.covered = np.zeros(matrix.n_rows, dtype=bool)
        self.chosen = np.zeros(matrix.n_cols, dtype=bool)
        coverable = matrix.coverable()
        self.coverable_weight = float(self.weights[coverable].sum())
        self.covered_weight = 0.0

    def take(self, j: int):
        rows = self.matrix.column(j)
        new = rows[~self.covered[rows]]
        self.covered[new] = True
        self.chosen[j] = True
        hit, lengths = gather_runs(*self.rows, new)
        self.gain -= np.bincount(hit, weights=np.repeat(self.weights[new], lengths), minlength=self.matrix.n_cols)
        self.gain[self.gain < 1e-15 * max(self.coverable_weight, 1.0)] = 0.0
        gained = float(self.weights[new].sum())
        self.covered_weight += gained
        return gained, len(new)

    def merit(self, mask=None):
        """(v,) gain per cost (Scott's figure of merit), 0 outside `mask`; free columns with gain come first."""
        gain = self.gain if mask is None else np.where(mask, self.gain, 0.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(self.costs > 0, gain / self.costs, np.where(gain > 0, np.inf, 0.0))

    def done(self, target: float) -> bool:
        return self.covered_weight >= target * self.coverable_weight * (1 - 1e-12)


def _record(result, state, j, bridge=False):
    gained, count = state.take(j)
    result.selected.append(int(j))
    result.gains.append(gained)
    result.new_points.append(count)
    result.bridges.append(bridge)


def registration_greedy(matrix: SparseBoolMatrix, weights, target_coverage: float = 1.0,
                        threshold: float = 0.2, progress=None, should_cancel=None, costs=None, initial=None):
    """Greedy covering whose every next view registers with a chosen one; bridges when needed.

    `initial` (connected columns) continues from a partial plan instead of starting afresh.
    """
    t0 = time.perf_counter()
    target = check_target(target_coverage)
    threshold = check_threshold(threshold)
    state, result = _State(matrix, weights, costs), CoverResult()
    m_s = normalizer(matrix)
    need = threshold * m_s
    # A connected plan lives inside one component of the candidates' registration graph:
    # plan in the one that can measure the most area (or the one the initial views are in).
    label = components(matrix, state.rows, need,
                       progress=None if progress is None else lambda f, t: progress(0.3 * f, t),
                       should_cancel=should_cancel)
    if initial:
        best = int(label[initial[0]])
    else:
        cols = np.repeat(np.arange(matrix.n_cols), matrix.column_counts())
        n_labels = int(label.max()) + 1
        # each (row, component) once: the area each component can measure
        key = np.unique(matrix.indices.astype(np.int64) * n_labels + label[cols])
        reach = np.bincount(key % n_labels, weights=state.weights[key // n_labels], minlength=n_labels)
        best = int(np.argmax(reach)) if len(reach) else 0
    allowed = label == best
    registrable = np.zeros(matrix.n_cols, dtype=bool)

    def overlaps(j):
        return overlaps_with(matrix, state.rows, j)

    def choose(j, bridge=False):
        _record(result, state, j, bridge)
        registrable[overlaps(j) >= need] = True

    last_report = [time.perf_counter()]

    def poll():
        # A long bridge search still answers Esc and shows that it is alive.
        if should_cancel is not None and should_cancel():
            raise PlanCancelled("covering cancelled")
        now = time.perf_counter()
        if progress is not None and now - last_report[0] > 0.1:
            last_report[0] = now
            progress(state.covered_weight / max(state.coverable_weight, 1e-300),
                     f"{len(result.selected)} views, looking for a bridge")

    for j in initial or ():
        choose(int(j))
    while not state.done(target):
        if should_cancel is not None and should_cancel():
            raise PlanCancelled("covering cancelled")
        if not result.selected:
            merit = state.merit(allowed)
            j = int(np.argmax(merit))
            if merit[j] <= 0:
                break
            choose(j)
            continue
        open_ = registrable & ~state.chosen
        merit = state.merit(open_)
        j = int(np.argmax(merit))
        if merit[j] > 0:
            choose(j)
        else:
            if not (state.gain[allowed] > 0).any():
                break        # the component measures nothing more: no bridge can lead anywhere
            bridge = _bridge(state, open_, overlaps, need, poll)
            if bridge is None:
                break
            choose(bridge, bridge=True)
        if progress is not None:
            progress(state.covered_weight / max(state.coverable_weight, 1e-300), f"{len(result.selected)} views")
    result.target_met = state.done(target)
    if not result.target_met:
        lost = 1.0 - state.covered_weight / max(state.coverable_weight, 1e-300)
        result.message = (f"{100 * lost:.2f}% of the coverable area is measurable only by views that do not "
                          f"register (t_r = {threshold:g}) with the views that measure the most: the candidates' "
                          f"registration graph has {int(label.max()) + 1} components")
    result.seconds = time.perf_counter() - t0
    result.cost = float(state.costs[result.selected].sum())
    return result


def _bridge(state: _State, frontier, overlaps, need, poll=None):
    """First step of a shortest registration path from the chosen views to a view that adds coverage.

    Breadth-first search over candidates, starting at the unchosen registrable
    ones; returns the frontier candidate whose path is shortest (lowest index
    on ties), or None when no candidate with gain is reachable.
    """
    start = np.flatnonzero(frontier)
    if len(start) == 0:
        return None
    seen = state.chosen | frontier
    origin = np.full(len(seen), -1, dtype=np.int64)
    origin[start] = start
    level = start
    while len(level):
        nxt_nodes, nxt_origin = [], []
        for k in level:   # level order is ascending origin index, so the first found wins ties
            if poll is not None:
                poll()
            reach = np.flatnonzero((overlaps(int(k)) >= need) & ~seen)
            if len(reach) == 0:
                continue
            if (state.gain[reach] > 0).any():
                return int(origin[k])
            seen[reach] = True
            origin[reach] = origin[k]
            nxt_nodes.append(reach)
            nxt_origin.append(origin[reach])
        if not nxt_nodes:
            return None
        nodes = np.concatenate(nxt_nodes)
        level = nodes[np.argsort(origin[nodes], kind="stable")]
    return None
