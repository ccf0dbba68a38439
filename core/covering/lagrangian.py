"""Lagrangian relaxation of set covering: the subgradient bound and column-fixing dives.

Subgradient optimisation of the Lagrangian relaxation of the cover rows
(Beasley 1990): L(u) = sum(u) + sum_j min(0, c_j - sum_{i in S_j} u_i) is a
lower bound for every u >= 0. Every few iterations a primal cover: the columns
of negative Lagrangian cost, completed greedily with the Caprara-Fischetti-Toth
score on Lagrangian costs, redundant columns dropped. With costs, dives of
column fixing on the core problem (Caprara, Fischetti & Toth 1999).
"""

from __future__ import annotations

import math
import time

import numpy as np

from ..errors import PlanCancelled
from ..sparse import SparseBoolMatrix
from .instance import CoverInstance, complete, reduced_costs, row_prices


def subgradient(inst: CoverInstance, upper_bound: float, deadline: float, active=None, u0=None,
                max_iter: int = 3000, on_multipliers=None, should_cancel=None):
    """Maximise L(u) over the `active` rows (default: every coverable row).

    Returns (best bound, best multipliers (s,)); inactive rows keep u = 0.
    `on_multipliers(u, reduced_costs)` is called every 10 iterations and returns
    the cost of the cover it built (the primal hook), which tightens the step.
    """
    m = inst.matrix
    active = inst.coverable if active is None else active
    if u0 is None:
        u = row_prices(inst, active)
    else:
        u = u0.copy()
    u[~active] = 0.0
    best_bound, best_u = -math.inf, u.copy()
    step, stall = 2.0, 0
    integral = _integral(inst.costs)
    for it in range(max_iter):
        reduced = reduced_costs(inst, u)
        negative = reduced < 0
        bound = float(u.sum() + reduced[negative].sum())
        if bound > best_bound + 1e-9:
            best_bound, best_u, stall = bound, u.copy(), 0
        else:
            stall += 1
            if stall >= 30:
                step, stall = step / 2, 0
        if on_multipliers is not None and it % 10 == 0:
            upper_bound = min(upper_bound, on_multipliers(u, reduced))
        gap_closed = upper_bound - best_bound < (1 - 1e-9 if integral else 1e-9)
        if step < 5e-3 or gap_closed or time.perf_counter() > deadline:
            break
        if should_cancel is not None and should_cancel():
            raise PlanCancelled("covering cancelled")
        g = active.astype(np.float64)
        np.subtract.at(g, m.indices[negative[inst.col_of_entry]], 1.0)
        g[~active] = 0.0
        g[(u <= 0) & (g < 0)] = 0.0
        norm = float(g @ g)
        if norm == 0:
            break          # the columns of negative cost cover every active row exactly once
        u = np.maximum(0.0, u + step * (1.05 * upper_bound - bound) / norm * g)
    return best_bound, best_u


def _integral(costs) -> bool:
    return bool(np.all(np.equal(np.round(costs), costs)))


def lower_bound_value(inst: CoverInstance, bound: float) -> float:
    """Round a bound up when every cost is integral (then so is every cover's cost)."""
    if not math.isfinite(bound):
        return bound
    return math.ceil(bound - 1e-6) if _integral(inst.costs) else bound


def _core_columns(inst: CoverInstance, reduced, per_row: int, extra):
    """Columns of the lowest Lagrangian cost in each row (CFT's core problem), plus `extra`."""
    cols = inst.row_cols
    row_of = np.repeat(np.arange(inst.matrix.n_rows), np.diff(inst.row_ptr))
    order = np.lexsort((reduced[cols], row_of))                   # by row, then reduced cost
    rank = np.arange(len(order)) - np.repeat(inst.row_ptr[:-1], np.diff(inst.row_ptr))
    keep = np.zeros(inst.matrix.n_cols, dtype=bool)
    keep[cols[order][rank < per_row]] = True
    keep[list(extra)] = True
    return np.flatnonzero(keep)


def _sub_instance(inst: CoverInstance, columns):
    m = inst.matrix
    rows = np.concatenate([m.column(j) for j in columns])
    cols = np.repeat(np.arange(len(columns)), [len(m.column(j)) for j in columns])
    sub = SparseBoolMatrix.from_pairs(rows, cols, m.n_rows, len(columns))
    return CoverInstance(sub, inst.costs[columns], inst.weights, inst.target)


def fix_and_refine(inst, state, consider, deadline, rng, should_cancel, dives, known_bound=-math.inf):
    """Subgradient with primal covers, then dives of column fixing (Caprara, Fischetti & Toth 1999).

    The dives run on the core problem (the few columns of lowest Lagrangian
    cost in each row). Each dive fixes a growing share of the current
    best-multiplier cover's columns (lowest Lagrangian cost first), re-optimises
    the multipliers of the rows still open and builds covers there. Returns the
    root Lagrangian bound.
    """
    m = inst.matrix

    def primal_with(target_inst, fixed, back):
        def primal(u, reduced):
            free_negative = np.flatnonzero(reduced < 0)
            cover = complete(target_inst, list(fixed) + free_negative.tolist(), score_costs=reduced)
            return consider([int(back[j]) for j in cover])
        return primal

    identity = np.arange(m.n_cols)
    root_bound, root_u = subgradient(inst, state["cost"], deadline, on_multipliers=primal_with(inst, [], identity),
                                     should_cancel=should_cancel)
    root_reduced = reduced_costs(inst, root_u)
    state["multipliers"] = root_u
    back = _core_columns(inst, root_reduced, 5, state["best"])
    core = _sub_instance(inst, back)
    share = 0.3
    for _ in range(dives):
        if time.perf_counter() > deadline or \
                lower_bound_value(inst, max(root_bound, known_bound)) >= state["cost"] - 1e-9:
            break
        # Each dive starts from perturbed multipliers, so dives explore different covers.
        fixed, u = [], root_u * rng.uniform(0.8, 1.2, size=len(root_u))
        active = core.coverable.copy()
        while active.any() and time.perf_counter() < deadline:
            # No primal hook inside a dive: one cover per fixing step is enough, and much cheaper.
            _, u = subgradient(core, state["cost"] - core.cost(fixed), deadline, active=active, u0=u,
                               max_iter=150, should_cancel=should_cancel)
            reduced = reduced_costs(core, u)
            cover = complete(core, list(fixed) + np.flatnonzero(reduced < 0).tolist(), score_costs=reduced)
            consider([int(back[j]) for j in cover])
            in_fixed = set(fixed)
            free = [j for j in cover if j not in in_fixed]
            if not free:
                break
            free.sort(key=lambda j: (reduced[j] + abs(reduced[j]) * rng.uniform(-0.3, 0.3), j))
            fixed += free[:max(1, int(math.ceil(share * len(free))))]
            active = core.coverable & ~(core.cover_count(fixed) > 0)
        consider([int(back[j]) for j in complete(core, fixed)])
        share = min(0.9, share * 1.3) if share < 0.9 else 0.3
    return root_bound
