"""`solve`: a covering method by name, and the strategies of `best` and `exact`."""

from __future__ import annotations

import time

import numpy as np

from ..errors import PlanInputError
from ..registration import RegistrationGraph, check_threshold
from ..sparse import SparseBoolMatrix
from . import exact as exact_mod
from .best import best_cover, search_budget
from .greedy import greedy, ordered, registration_greedy
from .instance import CoverInstance
from .lagrangian import lower_bound_value, subgradient
from .nbv import nbv
from .result import CoverResult, check_target, check_time_limit

SOLVERS = ("greedy", "registration-greedy", "best", "exact", "nbv")
# Time shares of the limit.
LP_SHARE = 0.2            # best: at most this share goes to the LP bound (HiGHS)
FREE_IP_SHARE = 0.25      # exact: the covering IP without the registration constraint (a bound, maybe the plan)
INCUMBENT_SHARE = 0.25    # exact: best's heuristic for an incumbent before the flow model
INCUMBENT_MAX_SECONDS = 10.0
LAGRANGIAN_BOUND_SHARE = 0.1   # best and exact without HiGHS's LP: the subgradient bound (full covering)
# Above this many registrable pairs exact does not build the flow model (see solve_exact).
FLOW_MAX_PAIRS = 100_000


def solve(method: str, matrix: SparseBoolMatrix, weights, target_coverage=1.0, threshold=0.2,
          progress=None, should_cancel=None, costs=None, time_limit=None, seed=0,
          graph: RegistrationGraph | None = None, densities=None, required_density=None) -> CoverResult:
    """Run a covering method by name (see SOLVERS); `time_limit` (s) applies to best, exact and nbv.

    `graph`: the matrix's registration graph at `threshold` when the caller has built it already.
    `densities`: (nnz,) the sampling density of each matrix entry, aligned with matrix.indices
    (`nbv.pair_densities`), and `required_density` the sensor's min_density (None: none): nbv needs them.
    """
    if method not in SOLVERS:
        raise PlanInputError(f"unknown solver '{method}' (choose from {', '.join(SOLVERS)})")
    if method == "greedy":
        return greedy(matrix, weights, target_coverage, progress, should_cancel, costs)
    if method == "registration-greedy":
        return registration_greedy(matrix, weights, target_coverage, threshold, progress, should_cancel, costs,
                                   graph=graph)
    if method == "nbv":
        return nbv(matrix, weights, densities, target_coverage, threshold, progress, should_cancel, costs,
                   time_limit=time_limit, graph=graph, required_density=required_density, seed=seed)
    time_limit = check_time_limit(10.0 if time_limit is None else time_limit)
    problem = _Problem(method, matrix, weights, check_target(target_coverage), check_threshold(threshold),
                       costs, time_limit, seed, progress, should_cancel, graph)
    if problem.finished is not None:
        return problem.finished
    columns, bound, optimal = (solve_best if method == "best" else solve_exact)(problem)
    return problem.result(columns, bound, optimal)


class _Problem:
    """What best and exact share: the instance, the start, the registration graph, the clock.

    The start is registration-greedy's plan (greedy's at t_r = 0). When no
    connected plan meets the target, the instance becomes what one can reach
    (all that the component registration-greedy planned in measures) and the
    result still says the target was missed; when the start covers nothing
    there is nothing to improve and `finished` is the start itself.
    """

    def __init__(self, method, matrix, weights, target, threshold, costs, time_limit, seed, progress,
                 user_cancel, graph=None):
        self.t0 = time.perf_counter()
        self.matrix, self.weights, self.threshold, self.costs = matrix, weights, threshold, costs
        self.time_limit, self.seed = time_limit, seed
        self.user_cancel, self.report = user_cancel, progress
        self.method = method
        self.constrained = threshold > 0
        if graph is not None and self.constrained:
            graph.should_cancel = self.should_cancel
        self.graph = (graph or RegistrationGraph(matrix, threshold, should_cancel=self.should_cancel)) \
            if self.constrained else None
        self.inst = CoverInstance(matrix, np.ones(matrix.n_cols) if costs is None else costs, weights, target)
        self.target, self.missed, self.finished = target, "", None
        self.start = registration_greedy(matrix, weights, target, threshold, costs=costs,
                                         should_cancel=self.should_cancel, graph=self.graph) \
            if self.constrained else greedy(matrix, weights, target, costs=costs, should_cancel=self.should_cancel)
        if not self.start.target_met:
            inst = self.inst
            covered = (inst.cover_count(self.start.selected) > 0) & inst.coverable
            reach = float(inst.weights[covered].sum()) / max(float(inst.weights[inst.coverable].sum()), 1e-300)
            if not (self.constrained and 0 < reach < target - 1e-12):
                self.start.seconds = time.perf_counter() - self.t0
                self.finished = self.start
                return
            self.target, self.missed = reach, self.start.message
            self.inst = CoverInstance(matrix, inst.costs, weights, reach)
        self.keep = self.graph.connected if self.constrained else None

    def should_cancel(self):
        # The heuristics and HiGHS poll this often: it doubles as their progress report (time used).
        if self.report is not None:
            elapsed = self.elapsed()
            self.report(min(elapsed / self.time_limit, 1.0), f"{self.method} {elapsed:.0f}/{self.time_limit:.0f} s")
        return self.user_cancel is not None and self.user_cancel()

    def elapsed(self) -> float:
        return time.perf_counter() - self.t0

    def remaining(self) -> float:
        return max(self.time_limit - self.elapsed(), 0.01)

    def repair(self, rest):
        """Complete a connected partial plan under the registration constraint."""
        return registration_greedy(self.matrix, self.weights, self.target, self.threshold, costs=self.costs,
                                   initial=rest, graph=self.graph).selected

    def run_best(self, seconds, known_bound=-np.inf, steps=None):
        return best_cover(self.inst, time_limit=max(seconds, 0.01), seed=self.seed, start=self.start.selected,
                          keep=self.keep, repair=self.repair if self.constrained else None,
                          known_bound=known_bound, search_steps=steps, should_cancel=self.should_cancel)

    def result(self, columns, bound, optimal) -> CoverResult:
        result = ordered(self.matrix, self.weights, columns, self.threshold, self.costs, self.elapsed(),
                         graph=self.graph)
        result.lower_bound = float(lower_bound_value(self.inst, bound)) if np.isfinite(bound) else None
        result.optimal = bool(optimal or (result.lower_bound is not None
                                          and result.cost <= result.lower_bound + 1e-9))
        result.target_met = self.inst.feasible(result.selected) and not self.missed
        result.message = self.missed
        result.graph = self.graph.stats if self.graph is not None else {}
        return result


def solve_best(problem: _Problem):
    """best: the LP bound first (inside the limit: reaching it ends the heuristic early), then best_cover."""
    inst = problem.inst
    use_highs = exact_mod.highs_status()[0] and exact_mod.highs_fits(inst)
    lp = exact_mod.lp_bound(inst, time_limit=LP_SHARE * problem.time_limit) if use_highs else -np.inf
    lp_done = np.isfinite(lp)
    if not lp_done:
        # No HiGHS, a model too large for it, or its LP cut short by the time share: the subgradient bound.
        lp = lagrangian_bound(problem)
    # The search's step count from the whole limit, not from what the LP left: the same plan every run.
    columns, bound = problem.run_best(problem.time_limit - problem.elapsed(), lp,
                                      search_budget(inst, problem.time_limit))
    bound = max(bound, lp)
    if not lp_done and not inst.full:
        bound = max(bound, trivial_bound(inst))
    return columns, bound, False


def lagrangian_bound(problem: _Problem) -> float:
    """The subgradient bound of full covering within LAGRANGIAN_BOUND_SHARE of the limit (-inf otherwise).

    Unconstrained full covering computes its own inside best_cover.
    """
    if not (problem.inst.full and problem.constrained):
        return -np.inf
    deadline = time.perf_counter() + LAGRANGIAN_BOUND_SHARE * problem.time_limit
    return subgradient(problem.inst, problem.inst.cost(problem.start.selected), deadline,
                       should_cancel=problem.should_cancel)[0]


def solve_exact(problem: _Problem):
    """exact: the covering IP, with the registration flow when t_r > 0 and the pairs are few enough.

    An instance above HIGHS_MAX_ENTRIES gets best's plan and bound instead: HiGHS would not answer in time.
    """
    inst, keep = problem.inst, problem.keep
    exact_mod.require_highspy()
    if not exact_mod.highs_fits(inst):
        return solve_best(problem)
    incumbent, bound, optimal = problem.start.selected, -np.inf, False
    if problem.constrained:
        # The unconstrained optimum bounds the constrained one from below, and ends the search
        # when it happens to be connected.
        free_cols, bound, free_opt, _ = exact_mod.solve_cover_ip(inst, FREE_IP_SHARE * problem.time_limit,
                                                                 should_cancel=problem.should_cancel)
        if free_cols is not None and keep(free_cols) and inst.cost(free_cols) < inst.cost(incumbent):
            incumbent, optimal = free_cols, free_opt
        if not optimal:
            # The flow model's LP is weak: a good incumbent from the heuristic first.
            found, _ = problem.run_best(min(INCUMBENT_SHARE * problem.time_limit, INCUMBENT_MAX_SECONDS), bound)
            if inst.cost(found) < inst.cost(incumbent):
                incumbent = found
    if optimal:
        return incumbent, bound, True
    # HiGHS's presolve alone outlasts the limit on a flow model above FLOW_MAX_PAIRS (bunny 2,000 x 2,000:
    # 390k pairs, 35 s) and its root LP gives no bound in minutes: the heuristic gets the time then.
    pairs = problem.graph.pairs(limit=FLOW_MAX_PAIRS) if problem.constrained else None
    if problem.constrained and pairs is None:
        found, _ = problem.run_best(problem.remaining(), bound)
        return (found if inst.cost(found) < inst.cost(incumbent) else incumbent), bound, False
    columns, ip_bound, optimal, _ = exact_mod.solve_cover_ip(inst, problem.remaining(), pairs=pairs,
                                                             should_cancel=problem.should_cancel)
    if columns is not None and inst.cost(columns) < inst.cost(incumbent) - 1e-9 \
            and (keep is None or keep(columns)):
        incumbent = columns
    elif columns is None or inst.cost(columns) > inst.cost(incumbent) + 1e-9:
        optimal = False
    return incumbent, max(bound, ip_bound), optimal


def trivial_bound(inst) -> float:
    """A bound for partial covering without LP: the cheapest columns, largest first, must reach the need."""
    col_weight = np.bincount(inst.col_of_entry, weights=inst.weights[inst.matrix.indices],
                             minlength=inst.matrix.n_cols)
    k = np.searchsorted(np.cumsum(np.sort(col_weight)[::-1]), inst.need) + 1
    return float(np.sort(inst.costs)[:k].sum())
