"""The `best` covering heuristic (numpy alone) and its lower bound.

Full covering without a side constraint:

1. Subgradient optimisation of the Lagrangian relaxation of the cover rows
   (Beasley 1990): L(u) = sum(u) + sum_j min(0, c_j - sum_{i in S_j} u_i) is a
   lower bound for every u >= 0. Every few iterations a primal cover: the
   columns of negative Lagrangian cost, completed greedily with the
   Caprara-Fischetti-Toth score on Lagrangian costs, redundant columns dropped.
2. With costs, dives of column fixing on the core problem (Caprara, Fischetti
   & Toth 1999).
3. Local search with adaptive row weights (`local_search`): RWLS for unit
   costs, where the Lagrangian covers are poor; for costs a penalty search
   whose row weights start at the root multipliers.

Partial covering, or the registration constraint (every plan's graph
connected): the start (greedy or registration-greedy), then a
large-neighbourhood search: drop a seeded random part of the best cover,
re-cover it under the constraint, drop redundancy; keep what is not worse.

The work is bounded by counts (dives, search steps per second of the limit,
LNS rounds), so a seed gives the same cover on any machine fast enough;
`time_limit` only cuts a long run short.
"""

from __future__ import annotations

import math
import time

import numpy as np

from ..errors import PlanCancelled
from .instance import CoverInstance, complete, drop_redundant
from .lagrangian import fix_and_refine, lower_bound_value
from .local_search import penalty_search, row_weighting_search, rwls_steps_per_second

LAGRANGIAN_SHARE = 0.6      # of the time limit, for the dives before the local search (costs)
# The local search's work bound: a count, so that a seed gives the same cover on any machine fast enough.
# Costs: steps per second of the limit. Unit costs: the steps RWLS is expected to make in UNIT_SEARCH_SHARE
# of the limit (what is left after the LP and the root Lagrangian), from the instance's shape.
SEARCH_STEPS_PER_SECOND = 25_000
UNIT_ROOT_SHARE = 0.1       # of the time limit, for the root Lagrangian bound (unit costs)
UNIT_SEARCH_SHARE = 0.8     # the LP seldom takes its whole share (covering.LP_SHARE) of the rest


def search_budget(inst: CoverInstance, time_limit: float) -> int:
    """Local-search steps for a time limit of `time_limit` seconds: a function of the instance and the limit."""
    if inst.uniform_costs:
        return int(UNIT_SEARCH_SHARE * time_limit * rwls_steps_per_second(inst))
    return int(SEARCH_STEPS_PER_SECOND * time_limit)


def best_cover(inst: CoverInstance, time_limit: float = 10.0, seed: int = 0, start=None, keep=None,
               repair=None, dives: int = 300, lns_rounds: int = 300, search_steps: int | None = None,
               known_bound: float = -math.inf, should_cancel=None):
    """Best cover found within `time_limit` seconds.

    Parameters
    ----------
    inst : CoverInstance
    start : list of columns or None, a feasible cover to start from
    keep : callable(columns) -> bool or None, a side constraint every cover must keep (registration)
    repair : callable(columns) -> columns or None, completes a partial cover under that constraint
    known_bound : a lower bound from elsewhere (the LP relaxation): reaching it ends the search

    Returns
    -------
    columns : list of int
    lagrangian_bound : float (-inf when not computed)
    """
    t0 = time.perf_counter()
    deadline = t0 + time_limit
    if search_steps is None:
        search_steps = search_budget(inst, time_limit)
    rng = np.random.default_rng(seed)
    repair = repair or (lambda cols: complete(inst, cols))
    best = drop_redundant(inst, start if start is not None else complete(inst, []), keep)
    best_cost = inst.cost(best)
    state = {"best": best, "cost": best_cost}

    def consider(columns, accept_equal=False):
        columns = drop_redundant(inst, columns, keep)
        c = inst.cost(columns)
        better = c < state["cost"] - 1e-9 or accept_equal and c <= state["cost"] + 1e-9
        if better and inst.feasible(columns) and (keep is None or keep(columns)):
            state["best"], state["cost"] = columns, c
        return c

    bound = -math.inf
    if inst.full and keep is None:
        uniform = inst.uniform_costs
        # Unit costs: the Lagrangian bound is weak and its covers poor, so the root bound only,
        # and the time goes to the row-weighting search. Costs: the dives first, then the search.
        share = UNIT_ROOT_SHARE if uniform else LAGRANGIAN_SHARE
        bound = fix_and_refine(inst, state, consider, min(deadline, t0 + share * time_limit), rng, should_cancel,
                                0 if uniform else dives, known_bound)
        floor = lower_bound_value(inst, max(bound, known_bound))
        if floor < state["cost"] - 1e-9 and search_steps > 0:
            if uniform:
                found = row_weighting_search(inst, state["best"], search_steps, deadline, seed=seed, floor=floor,
                                             should_cancel=should_cancel)
            else:
                _cheapest_columns_search(inst, consider, search_steps // 5, deadline, seed, floor, should_cancel)
                found = penalty_search(inst, state["best"], search_steps, deadline, seed=seed, floor=floor,
                                       multipliers=state.get("multipliers"), should_cancel=should_cancel)
            consider(found)
        return state["best"], bound
    # Partial covering or a side constraint: large-neighbourhood search, re-covering through `repair`.
    floor = lower_bound_value(inst, known_bound)
    for _ in range(lns_rounds):
        if time.perf_counter() > deadline or floor >= state["cost"] - 1e-9:
            break
        if should_cancel is not None and should_cancel():
            raise PlanCancelled("covering cancelled")
        current = list(state["best"])
        if len(current) < 2:
            break
        k = max(1, int(round(len(current) * rng.uniform(0.1, 0.4))))
        drop = set(rng.choice(len(current), size=k, replace=False).tolist())
        rest = [c for i, c in enumerate(current) if i not in drop]
        if keep is not None and not keep(rest):
            continue
        candidate = repair(rest)
        if inst.feasible(candidate):
            consider(candidate, accept_equal=True)      # plateau moves keep the search moving
    return state["best"], bound


def _cheapest_columns_search(inst: CoverInstance, consider, steps, deadline, seed, floor, should_cancel):
    """When the columns of the lowest cost alone cover every row, a unit-cost search among them.

    Covers made of the cheapest columns only are a unit-cost problem, where
    RWLS is strong and the penalised search is not (on NRF.5 every optimal
    column costs 1).
    """
    cheapest = inst.costs <= inst.costs.min() + 1e-12
    if cheapest.all() or np.any(inst.cover_count(np.flatnonzero(cheapest))[inst.coverable] == 0):
        return
    start = drop_redundant(inst, complete(inst, [], allowed=cheapest))
    consider(row_weighting_search(inst, start, steps, deadline, seed=seed, columns=np.flatnonzero(cheapest),
                                  floor=floor, should_cancel=should_cancel))
