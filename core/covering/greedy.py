"""Set covering of the measurability matrix.

- ``greedy``: Scott's greedy search; the next view has the largest figure of
  merit, the uncovered area it measures (sample weights) — the area-weighted
  form of "uncovered points covered / total uncovered".
- ``registration-greedy``: Scott's constrained greedy search; the next view
  must register (sigma >= t_r) with at least one chosen view. When no
  registrable view adds coverage but coverable area remains, a *bridge* is
  added: the registrable view that starts a shortest registration path to a
  view that still adds coverage, so that the graph stays connected and the
  target is met whenever it can be. When no such path exists the result says so.

- ``best``: greedy, redundancy elimination, Lagrangian column fixing and
  large-neighbourhood search (core/lagrangian.py), numpy alone; with a lower
  bound (the LP relaxation through HiGHS when installed, else Lagrangian).
- ``exact``: the integer program with a connectivity flow, solved by HiGHS
  (core/exact.py); proven optimal or with its gap at the time limit.

With non-uniform view costs the greedy figure of merit is gain per cost.
For ``best`` and ``exact`` the registration constraint holds whenever t_r > 0
(at t_r = 0 every pair registers). All stop when covered weight >= target x
coverable weight. Ties go to the lowest candidate index, so the same matrix
gives the same plan.
"""

from __future__ import annotations

import time

import numpy as np

from ..errors import PlanCancelled
from ..registration import RegistrationGraph, UnreachedRows, check_threshold, widest_reach
from ..sparse import SparseBoolMatrix, gather_runs
from .result import CoverResult, check_target


class _State:
    """Uncovered weight per column, kept current as rows get covered (O(nnz) in all)."""

    def __init__(self, matrix: SparseBoolMatrix, weights, costs=None):
        self.matrix = matrix
        self.costs = np.ones(matrix.n_cols) if costs is None else np.asarray(costs, dtype=np.float64)
        self.weights = np.asarray(weights, dtype=np.float64)
        self.rows = matrix.by_row()
        self.gain = np.bincount(matrix.col_of_entry, weights=self.weights[matrix.indices], minlength=matrix.n_cols)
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


def greedy(matrix: SparseBoolMatrix, weights, target_coverage: float = 1.0, progress=None, should_cancel=None,
           costs=None):
    """Scott's greedy set covering; returns CoverResult."""
    t0 = time.perf_counter()
    target = check_target(target_coverage)
    state, result = _State(matrix, weights, costs), CoverResult()
    while not state.done(target):
        if should_cancel is not None and should_cancel():
            raise PlanCancelled("covering cancelled")
        merit = state.merit()
        j = int(np.argmax(merit))
        if merit[j] <= 0:
            break
        _record(result, state, j)
        if progress is not None:
            progress(state.covered_weight / max(state.coverable_weight, 1e-300), f"{len(result.selected)} views")
    result.target_met = state.done(target)
    if not result.target_met:
        result.message = "no candidate adds coverage"
    return finished(result, state, t0)


def registration_greedy(matrix: SparseBoolMatrix, weights, target_coverage: float = 1.0,
                        threshold: float = 0.2, progress=None, should_cancel=None, costs=None, initial=None,
                        graph: RegistrationGraph | None = None):
    """Greedy covering whose every next view registers with a chosen one; bridges when needed.

    `initial` (connected columns) continues from a partial plan instead of starting afresh; `graph`, the
    candidates' registration graph at `threshold`, when the caller has it (built here otherwise).
    """
    t0 = time.perf_counter()
    target = check_target(target_coverage)
    threshold = check_threshold(threshold)
    state, result = _State(matrix, weights, costs), CoverResult()
    if graph is None:
        graph = RegistrationGraph(matrix, threshold, should_cancel=should_cancel,
                                  progress=None if progress is None else lambda f, t: progress(0.3 * f, t))
    # A connected plan lives inside one component of the candidates' registration graph:
    # plan in the one that can measure the most area (or the one the initial views are in).
    label = graph.labels
    best = int(label[initial[0]]) if initial else _widest_component(matrix, label, state.weights)
    allowed = label == best
    registrable = np.zeros(matrix.n_cols, dtype=bool)

    def choose(j, bridge=False):
        _record(result, state, j, bridge)
        registrable[graph.neighbours_of(j)] = True

    for j in initial or ():
        choose(int(j))
    registered_walk(state, result, graph, allowed, registrable, choose, state.merit, target, should_cancel, progress)
    result.target_met = state.done(target)
    if not result.target_met:
        result.message = unregistered_message(state, threshold, graph)
    return finished(result, state, t0, graph)


def finished(result: CoverResult, state: _State, t0: float, graph: RegistrationGraph | None = None) -> CoverResult:
    """`result` with its seconds since t0, its cost and, for the registered solvers, the graph's counts."""
    result.seconds = time.perf_counter() - t0
    result.cost = float(state.costs[result.selected].sum())
    if graph is not None:
        result.graph = graph.stats
    return result


def unregistered_message(state: _State, threshold: float, graph: RegistrationGraph) -> str:
    """Why a registered walk stopped short: the share of the coverable area no registered view reaches."""
    lost = 1.0 - state.covered_weight / max(state.coverable_weight, 1e-300)
    return (f"{100 * lost:.2f}% of the coverable area is measurable only by views that do not register "
            f"(t_r = {threshold:g}) with the views that measure the most: the candidates' registration graph has "
            f"{graph.n_components} components")


class OutOfTime(Exception):
    """The deadline of a registered walk passed (during a bridge search, too)."""


def registered_walk(state: _State, result: CoverResult, graph: RegistrationGraph, allowed, registrable, choose, merit,
                    target: float, should_cancel=None, progress=None, deadline: float | None = None) -> bool:
    """Registration-greedy's loop: views by `merit(mask)` (v,), each after the first registering with one
    chosen before, bridges when none adds anything, until `target` of the coverable weight is covered.

    `allowed` (v,) bool: the component the first view comes from; `registrable` (v,) bool, kept current by
    `choose(j, bridge=False)`, which records the view. Returns True when `deadline` (perf_counter seconds)
    cut the walk short.
    """
    last_report = [time.perf_counter()]

    def poll():
        # A long bridge search still answers Esc, keeps the deadline and shows that it is alive.
        if should_cancel is not None and should_cancel():
            raise PlanCancelled("covering cancelled")
        now = time.perf_counter()
        if deadline is not None and now > deadline:
            raise OutOfTime
        if progress is not None and now - last_report[0] > 0.1:
            last_report[0] = now
            progress(state.covered_weight / max(state.coverable_weight, 1e-300),
                     f"{len(result.selected)} views, looking for a bridge")

    while not state.done(target):
        if should_cancel is not None and should_cancel():
            raise PlanCancelled("covering cancelled")
        if deadline is not None and result.selected and time.perf_counter() > deadline:
            return True
        if not result.selected:
            score = merit(allowed)
            j = int(np.argmax(score))
            if score[j] <= 0:
                break
            choose(j)
            continue
        open_ = registrable & ~state.chosen
        score = merit(open_)
        j = int(np.argmax(score))
        if score[j] > 0:
            choose(j)
        else:
            if not (state.gain[allowed] > 0).any():
                break        # the component measures nothing more: no bridge can lead anywhere
            try:
                bridge = _bridge(state, open_, graph, poll)
            except OutOfTime:
                return True
            if bridge is None:
                break
            choose(bridge, bridge=True)
        if progress is not None:
            progress(state.covered_weight / max(state.coverable_weight, 1e-300), f"{len(result.selected)} views")
    return False


def _widest_component(matrix: SparseBoolMatrix, label, weights) -> int:
    """The component whose candidates together measure the most weight (lowest label on ties). O(nnz)."""
    return widest_reach(matrix, label, weights)[0]


def _bridge(state: _State, frontier, graph: RegistrationGraph, poll=None):
    """First step of a shortest registration path from the chosen views to a view that adds coverage.

    Breadth-first search over candidates, starting at the unchosen registrable
    ones; returns the frontier candidate whose path is shortest (lowest index
    on ties), or None when no candidate with gain is reachable.
    """
    start = np.flatnonzero(frontier)
    if len(start) == 0:
        return None
    seen = state.chosen | frontier
    # Only a candidate with `need` rows still measured by unseen ones can have an unseen neighbour: the
    # others are passed over without counting their neighbours (the search's result is the same).
    unseen = UnreachedRows(graph, seen) if not graph.complete else None
    origin = np.full(len(seen), -1, dtype=np.int64)
    origin[start] = start
    level = start
    while len(level):
        nxt_nodes = []
        for k in level:   # level order is ascending origin index, so the first found wins ties
            if poll is not None:
                poll()
            if unseen is not None and not unseen.may_reach(int(k)):
                continue
            reach = graph.neighbours_of(int(k))
            reach = reach[~seen[reach]]
            if len(reach) == 0:
                continue
            if (state.gain[reach] > 0).any():
                return int(origin[k])
            seen[reach] = True
            if unseen is not None:
                unseen.reach(reach)
            origin[reach] = origin[k]
            nxt_nodes.append(reach)
        if not nxt_nodes:
            return None
        nodes = np.concatenate(nxt_nodes)
        level = nodes[np.argsort(origin[nodes], kind="stable")]
    return None


def ordered(matrix: SparseBoolMatrix, weights, columns, threshold: float, costs=None, seconds=0.0,
            graph: RegistrationGraph | None = None):
    """A CoverResult of `columns` in acquisition order: each next view the one adding most area that
    registers with an earlier one (when t_r > 0)."""
    state, result = _State(matrix, weights, costs), CoverResult()
    graph = graph or RegistrationGraph(matrix, threshold)
    left = sorted(set(int(j) for j in columns))
    registrable = np.zeros(matrix.n_cols, dtype=bool)
    while left:
        mask = np.zeros(matrix.n_cols, dtype=bool)
        mask[left] = True
        if result.selected and threshold > 0 and (mask & registrable).any():
            mask &= registrable
        gain = np.where(mask, state.gain, -1.0)
        j = int(np.argmax(gain))
        _record(result, state, j)
        registrable[graph.neighbours_of(j)] = True
        left.remove(j)
    result.cost = float(state.costs[result.selected].sum())
    result.seconds = seconds
    return result
