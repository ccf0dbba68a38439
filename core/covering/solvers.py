"""`solve`: a covering method by name, and the strategies of `best` and `exact`."""

from __future__ import annotations

import time

import numpy as np

from ..errors import PlanInputError
from ..registration import check_threshold, normalizer
from ..sparse import SparseBoolMatrix
from . import exact as exact_mod
from .best import best_cover, search_budget
from .greedy import connected_under, greedy, ordered, registration_greedy
from .instance import CoverInstance
from .lagrangian import lower_bound_value
from .result import CoverResult, check_target, check_time_limit

SOLVERS = ("greedy", "registration-greedy", "best", "exact")
LP_SHARE = 0.2      # at most this share of best's time limit goes to the LP bound (HiGHS)
# Above this many registrable pairs exact does not build the flow model (see solve).
FLOW_MAX_PAIRS = 100_000


def solve(method: str, matrix: SparseBoolMatrix, weights, target_coverage=1.0, threshold=0.2,
          progress=None, should_cancel=None, costs=None, time_limit=None, seed=0) -> CoverResult:
    """Run a covering method by name (see SOLVERS); `time_limit` (s) applies to best and exact."""
    if method == "greedy":
        return greedy(matrix, weights, target_coverage, progress, should_cancel, costs)
    if method == "registration-greedy":
        return registration_greedy(matrix, weights, target_coverage, threshold, progress, should_cancel, costs)
    if method not in ("best", "exact"):
        raise PlanInputError(f"unknown solver '{method}' (choose from {', '.join(SOLVERS)})")
    time_limit = check_time_limit(10.0 if time_limit is None else time_limit)
    target = check_target(target_coverage)
    threshold = check_threshold(threshold)
    t0 = time.perf_counter()
    user_cancel = should_cancel

    def should_cancel():
        # The heuristics and HiGHS poll this often: it doubles as their progress report (time used).
        if progress is not None:
            elapsed = time.perf_counter() - t0
            progress(min(elapsed / time_limit, 1.0), f"{method} {elapsed:.0f}/{time_limit:.0f} s")
        return user_cancel is not None and user_cancel()

    inst = CoverInstance(matrix, np.ones(matrix.n_cols) if costs is None else costs, weights, target)
    constrained = threshold > 0
    start = registration_greedy(matrix, weights, target, threshold, costs=costs, should_cancel=should_cancel) \
        if constrained else greedy(matrix, weights, target, costs=costs, should_cancel=should_cancel)
    missed = ""
    if not start.target_met:
        covered = (inst.cover_count(start.selected) > 0) & inst.coverable
        reach = float(inst.weights[covered].sum()) / max(float(inst.weights[inst.coverable].sum()), 1e-300)
        if not (constrained and 0 < reach < target - 1e-12):
            start.seconds = time.perf_counter() - t0
            return start
        # No connected plan meets the target: optimise for what one can reach (all that the component
        # registration-greedy planned in measures, which its plan covers), and still say the target was missed.
        target, missed = reach, start.message
        inst = CoverInstance(matrix, inst.costs, weights, target)
    keep = connected_under(matrix, threshold) if constrained else None

    def repair(rest):
        return registration_greedy(matrix, weights, target, threshold, costs=costs, initial=rest).selected

    def run_best(seconds, known_bound=-np.inf, steps=None):
        return best_cover(inst, time_limit=max(seconds, 0.01), seed=seed, start=start.selected, keep=keep,
                          repair=repair if constrained else None, known_bound=known_bound, search_steps=steps,
                          should_cancel=should_cancel)

    have_highs = exact_mod.highs_status()[0]
    if method == "best":
        # The LP bound first, inside the time limit: reaching it ends the heuristic early.
        lp = exact_mod.lp_bound(inst, time_limit=LP_SHARE * time_limit) if have_highs else -np.inf
        # The search's step count from the whole limit, not from what the LP left: the same plan every run.
        columns, bound = run_best(time_limit - (time.perf_counter() - t0), lp, search_budget(inst, time_limit))
        bound = max(bound, lp)
        if not have_highs and not inst.full:
            bound = max(bound, trivial_bound(inst))
        optimal = False
    else:
        incumbent, bound, optimal = start.selected, -np.inf, False
        if constrained:
            # The unconstrained optimum bounds the constrained one from below, and ends the search
            # when it happens to be connected.
            free_cols, bound, free_opt, _ = exact_mod.solve_cover_ip(inst, 0.25 * time_limit,
                                                                     should_cancel=should_cancel)
            if free_cols is not None and keep(free_cols) and inst.cost(free_cols) < inst.cost(incumbent):
                incumbent, optimal = free_cols, free_opt
            if not optimal:
                # The flow model's LP is weak: a good incumbent from the heuristic first.
                found, _ = run_best(min(0.25 * time_limit, 10.0), bound)
                if inst.cost(found) < inst.cost(incumbent):
                    incumbent = found
        ip_bound = -np.inf
        if not optimal:
            need = threshold * normalizer(matrix) if constrained else None
            pairs = exact_mod.registrable_pairs(inst, need) if constrained else None
            remaining = max(time_limit - (time.perf_counter() - t0), 0.01)
            if pairs is not None and len(pairs) > FLOW_MAX_PAIRS:
                # HiGHS's presolve alone outlasts the limit on a flow model this large (bunny 2,000 x 2,000:
                # 390k pairs, 35 s) and its root LP gives no bound in minutes: the heuristic gets the time.
                found, _ = run_best(remaining, bound)
                if inst.cost(found) < inst.cost(incumbent):
                    incumbent = found
            else:
                columns, ip_bound, optimal, _ = exact_mod.solve_cover_ip(inst, remaining, need=need,
                                                                         start=incumbent, pairs=pairs,
                                                                         should_cancel=should_cancel)
                if columns is not None and inst.cost(columns) < inst.cost(incumbent) - 1e-9 \
                        and (keep is None or keep(columns)):
                    incumbent = columns
                elif columns is None or inst.cost(columns) > inst.cost(incumbent) + 1e-9:
                    optimal = False
        columns = incumbent
        bound = max(bound, ip_bound)
    result = ordered(matrix, weights, columns, threshold, costs, time.perf_counter() - t0)
    result.lower_bound = float(lower_bound_value(inst, bound)) if np.isfinite(bound) else None
    result.optimal = bool(optimal or (result.lower_bound is not None and result.cost <= result.lower_bound + 1e-9))
    result.target_met = inst.feasible(result.selected) and not missed
    result.message = missed
    return result


def trivial_bound(inst) -> float:
    """A bound for partial covering without LP: the cheapest columns, largest first, must reach the need."""
    col_weight = np.bincount(inst.col_of_entry, weights=inst.weights[inst.matrix.indices],
                             minlength=inst.matrix.n_cols)
    k = np.searchsorted(np.cumsum(np.sort(col_weight)[::-1]), inst.need) + 1
    return float(np.sort(inst.costs)[:k].sum())
