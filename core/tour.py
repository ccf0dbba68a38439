"""The tour: the plan's views as a route from a start, each next view registering with one taken before.

A scan plan is carried out as a route: the crew (or the robot) goes from the start to the first view, then
to the next, and every scan after the first must register with one already taken (sigma >= t_r with an
earlier view: a *connected prefix*, not a fixed precedence). `open_route` finds a short open route (from the
start, ending anywhere) that keeps that rule:

- up to EXACT_VIEWS (13) views, the shortest such route, by dynamic programming over the sets of views
  taken (the rule depends on the set before a view, not on its order);
- beyond, constructions: a constrained nearest neighbour (each time the nearest view that registers with
  one taken) from each of the views nearest the start, as the rule makes the route's beginning matter, and
  the unconstrained nearest neighbour repaired (each next view the first of its order that registers);
- local search: 2-opt (a stretch reversed) and or-opt (one to three consecutive views moved elsewhere,
  either way round) towards a view's NEIGHBOURS nearest views, the most improving move first, a move kept
  only when the rule still holds;
- iterated from the BASINS best constructions: seeded double-bridge kicks (repaired when they break the
  rule), each followed by the local search, the shortest route kept; the same seed gives the same route.

Without an adjacency the same search gives the unconstrained shortest open route (the benchmark's
reference); `open_route_bound` is a Held-Karp lower bound on that route (a 1-tree with subgradient node
penalties), so that a route's distance from the optimum can be stated without an exact solver.

Distances: straight lines for objects (`euclidean`), walking distances through the free space at tripod
height for a terrestrial scanner inside an enclosure (`walking`, core/walking.py). `plan_tour` makes the
`Tour` of a plan's views; core/pipeline.py puts the views in its order.

Costs with n views: O(n x NEIGHBOURS) per local-search step (the moves' changes in length at once), O(n^2)
per rule check; the constructions and rounds are counted (`FIRSTS`, `ROUNDS`), not timed, so the result does
not depend on the machine's speed.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from .errors import PlanCancelled, PlanInputError
from .registration import connected_roots

METRICS = ("euclidean", "walking")
ORDERS = ("tour", "coverage")
ROUNDS = 60                 # kicks of the iterated local search
TRIES = 64                  # improving moves tried (rule checked) per local-search step
MAX_OR_OPT = 3              # longest run of consecutive views or-opt moves
NEIGHBOURS = 12             # a move makes an edge to one of a view's nearest views
EXACT_VIEWS = 13            # up to this many views the route is the optimum (dynamic programming on subsets)
FIRSTS = 64                 # constructions: a nearest-neighbour route from each of these views nearest the start
CONSTRUCTION_VIEWS = 4000   # ... fewer for long routes: at most this many over the views, and at least 8
BASINS = 3                  # the best constructions the iterated local search starts from
BOUND_ITERATIONS = 300      # subgradient steps of the Held-Karp bound


class TourError(PlanInputError):
    """No tour can be made: the plan's views do not register (their registration graph is not connected), or
    a walk cannot join the start and the views."""


# -- routes ----------------------------------------------------------------------------------------------------

def route_length(d_start, d, order) -> float:
    """Length of the open route start -> order[0] -> order[1] -> ... ((n,) d_start, (n, n) d, (k,) order)."""
    order = np.asarray(order, dtype=np.int64)
    if not len(order):
        return 0.0
    return float(d_start[order[0]] + d[order[:-1], order[1:]].sum())


def rule_breaks(order, adjacency) -> np.ndarray:
    """(b,) int64: the positions k >= 1 of `order` (n,) whose view registers with none before it.

    `adjacency` (n, n) bool: adjacency[i, j] when views i and j register (sigma >= t_r). O(n^2).
    """
    order = np.asarray(order, dtype=np.int64)
    n = len(order)
    pos = np.empty(n, dtype=np.int64)
    pos[order] = np.arange(n)
    earliest = np.where(adjacency, pos[None, :], n).min(axis=1)          # each view's first neighbour taken
    breaks = earliest[order] > np.arange(n)
    breaks[:1] = False
    return np.flatnonzero(breaks)


def registers_in_order(order, adjacency) -> bool:
    """Whether every view of `order` after the first registers with one before it."""
    return adjacency is None or not len(rule_breaks(order, adjacency))


def is_connected(adjacency) -> bool:
    """Whether the registration graph (n, n) bool is connected (a single view is)."""
    n = len(adjacency)
    if n <= 1:
        return n == 1
    a, b = np.nonzero(np.triu(adjacency, 1))
    root = connected_roots(n, a, b)
    return bool(np.all(root == root[0]))


def nearest_neighbour(d_start, d, adjacency=None, first=None) -> np.ndarray:
    """(n,) the route that goes each time to the nearest view not yet taken that registers with one taken
    (beginning with view `first` when given, else with the nearest to the start)."""
    n = len(d_start)
    taken = np.zeros(n, dtype=bool)
    reach = np.ones(n, dtype=bool)
    order = np.empty(n, dtype=np.int64)
    here = np.asarray(d_start, dtype=np.float64)
    if first is not None:
        here = np.where(np.arange(n) == first, 0.0, np.inf)
    for k in range(n):
        free = ~taken & reach
        if not free.any():               # the registration graph is not connected (checked by the callers)
            free = ~taken
        j = int(np.flatnonzero(free)[np.argmin(here[free])])
        order[k] = j
        taken[j] = True
        here = d[j]
        if adjacency is not None:
            reach = adjacency[j] | (reach if k else False)
    return order


def repair(order, adjacency) -> np.ndarray:
    """`order` changed as little as a greedy pass can so that the rule holds: each next view is the first of
    `order` not yet taken that registers with one taken."""
    order = np.asarray(order, dtype=np.int64)
    if adjacency is None or not len(rule_breaks(order, adjacency)):
        return order.copy()
    n = len(order)
    rank = np.empty(n, dtype=np.int64)
    rank[order] = np.arange(n)
    taken = np.zeros(n, dtype=bool)
    reach = np.zeros(n, dtype=bool)
    out = np.empty(n, dtype=np.int64)
    for k in range(n):
        free = ~taken & (reach if k else np.ones(n, dtype=bool))
        if not free.any():
            free = ~taken
        idx = np.flatnonzero(free)
        j = int(idx[np.argmin(rank[idx])])
        out[k] = j
        taken[j] = True
        reach |= adjacency[j]
    return out


def _extended(d_start, d):
    """(n+2, n+2) distances: the views, the start (node n) and an end node (n + 1) 0 from everything, so that
    an open route is a closed sequence [start, views..., end]."""
    n = len(d)
    m = np.zeros((n + 2, n + 2))
    m[:n, :n] = d
    m[n, :n] = m[:n, n] = d_start
    return m


def _neighbours(m, n):
    """(n + 1, k) for each view and the start (node n): its NEIGHBOURS nearest views and the start."""
    k = min(NEIGHBOURS, n)
    near = m[:n + 1, :n + 1].copy()
    np.fill_diagonal(near, np.inf)
    return np.argsort(near, axis=1, kind="stable")[:, :k]


def _moves(e, m, near):
    """The 2-opt and or-opt moves of the sequence e (n+2,) [start, views..., end] that make an edge to one of
    a node's `near` (n + 1, k) neighbours (and those that end the route anywhere), with their change in length.

    Returns (delta (q,), kind (q,) 0 two-opt 1 or-opt forward 2 or-opt reversed, a (q,), b (q,), run (q,)):
    two-opt reverses e[a..b]; or-opt moves e[a..a+run-1] between e[b] and e[b+1].
    """
    n = len(e) - 2
    pos = np.empty(n + 2, dtype=np.int64)
    pos[e] = np.arange(n + 2)
    k = near.shape[1]
    deltas, kinds, aa, bb, runs = [], [], [], [], []

    def add(delta, kind, a, b, run):
        deltas.append(delta), kinds.append(np.full(len(a), kind)), aa.append(a), bb.append(b)
        runs.append(np.full(len(a), run))

    # 2-opt: the new edge (e[a-1], e[b]) or (e[a], e[b+1]) joins neighbours; or the route's tail reversed.
    p = np.arange(1, n + 1)
    a1, b1 = np.repeat(p, k), pos[near[e[p - 1]]].ravel()
    inner = np.arange(1, n)                       # positions followed by a view
    b2, a2 = np.repeat(inner, k), pos[near[e[inner + 1]]].ravel()
    a = np.concatenate([a1, a2, p])
    b = np.concatenate([b1, b2, np.full(n, n)])
    ok = (a >= 1) & (b <= n) & (a < b)
    a, b = a[ok], b[ok]
    add(m[e[a - 1], e[b]] + m[e[a], e[b + 1]] - m[e[a - 1], e[a]] - m[e[b], e[b + 1]], 0, a, b, 0)
    # or-opt: e[a..a+run-1] between e[c] and e[c+1], next to a neighbour of one of its ends, or at the end.
    for run in range(1, min(MAX_OR_OPT, n - 1) + 1):
        a = np.arange(1, n - run + 2)
        s0, s1 = e[a], e[a + run - 1]
        x0, x1 = pos[near[s0]], pos[near[s1]]
        for kind, (first, last) in ((1, (x0, x1 - 1)), (2, (x1, x0 - 1))):
            if kind == 2 and run == 1:
                continue
            A = np.concatenate([np.repeat(a, k), np.repeat(a, k), a])
            C = np.concatenate([first.ravel(), last.ravel(), np.full(len(a), n)])
            ok = (C >= 0) & (C <= n) & ((C < A - 1) | (C > A + run - 1))
            A, C = A[ok], C[ok]
            lo, hi = e[A], e[A + run - 1]
            x, y = (lo, hi) if kind == 1 else (hi, lo)
            p_, q_ = e[A - 1], e[A + run]
            u, v = e[C], e[C + 1]
            add(m[u, x] + m[y, v] - m[u, v] - m[p_, lo] - m[hi, q_] + m[p_, q_], kind, A, C, run)
    return tuple(np.concatenate(x) for x in (deltas, kinds, aa, bb, runs))


def _apply(e, kind, a, b, run):
    """The sequence e after one move of `_moves`."""
    if kind == 0:
        out = e.copy()
        out[a:b + 1] = e[a:b + 1][::-1]
        return out
    seg = e[a:a + run] if kind == 1 else e[a:a + run][::-1]
    rest = np.concatenate([e[:a], e[a + run:]])
    at = b + 1 if b < a else b + 1 - run            # insert after e[b], in `rest`'s positions
    return np.concatenate([rest[:at], seg, rest[at:]])


def improve(order, d_start, d, adjacency=None, m=None) -> np.ndarray:
    """`order` after 2-opt and or-opt moves until none shortens it (each kept only when the rule holds)."""
    n = len(order)
    if n < 2:
        return np.asarray(order, dtype=np.int64).copy()
    m = _extended(d_start, d) if m is None else m
    e = np.concatenate([[n], order, [n + 1]]).astype(np.int64)
    scale = float(np.abs(m).max()) or 1.0
    near = _neighbours(m, n)
    while True:
        delta, kind, a, b, run = _moves(e, m, near)
        better = np.flatnonzero(delta < -1e-9 * scale)
        if not len(better):
            return e[1:-1]
        better = better[np.argsort(delta[better], kind="stable")][:TRIES]
        for i in better:
            cand = _apply(e, int(kind[i]), int(a[i]), int(b[i]), int(run[i]))
            if adjacency is None or registers_in_order(cand[1:-1], adjacency):
                e = cand
                break
        else:
            return e[1:-1]


def _kick(order, rng) -> np.ndarray:
    """A double bridge: three cuts 0 < i < j < k <= n and the two middle stretches swapped."""
    n = len(order)
    i, j, k = np.sort(rng.choice(np.arange(1, n + 1), size=3, replace=False))
    return np.concatenate([order[:i], order[j:k], order[i:j], order[k:]])


def exact_route(d_start, d, adjacency=None) -> np.ndarray:
    """(n,) the shortest open route (with the rule when `adjacency` is given), by dynamic programming over the
    sets of views taken: O(2^n n^2) time, 2^n x n memory (small n only)."""
    n = len(d_start)
    full = (1 << n) - 1
    one = 1 << np.arange(n)
    f = np.full((full + 1, n), np.inf)              # f[s, j]: the shortest route over the set s ending at j
    f[one, np.arange(n)] = d_start
    member = ((np.arange(full + 1)[:, None] >> np.arange(n)) & 1).astype(bool)
    reach = np.ones((full + 1, n), dtype=bool)
    if adjacency is not None:
        for s in range(1, full + 1):                 # the views registering with one of the set s
            low = (s & -s).bit_length() - 1
            rest = s & (s - 1)
            reach[s] = adjacency[low] | (reach[rest] if rest else False)
    for s in range(1, full):
        row = f[s]
        if not np.isfinite(row).any():
            continue
        to = (row[:, None] + d).min(axis=0)
        nxt = np.flatnonzero(~member[s] & reach[s])
        f[s | one[nxt], nxt] = np.minimum(f[s | one[nxt], nxt], to[nxt])
    order = [int(np.argmin(f[full]))]
    s = full
    while s & (s - 1):                              # back through the sets: the view before the last
        k = order[-1]
        prev = s & ~(1 << k)
        j = np.flatnonzero(member[prev])
        with np.errstate(invalid="ignore"):
            gap = np.abs(f[prev, j] + d[j, k] - f[s, k])
        order.append(int(j[np.argmin(np.where(np.isfinite(gap), gap, np.inf))]))
        s = prev
    return np.array(order[::-1], dtype=np.int64)


def open_route(d_start, d, adjacency=None, seed: int = 0, rounds: int = ROUNDS, initial=(),
               should_cancel=None, exact_up_to: int = EXACT_VIEWS) -> np.ndarray:
    """(n,) a short open route from the start over every view, each view after the first registering with
    one before it when `adjacency` (n, n) bool is given (its registration graph must be connected).

    `d_start` (n,) start-to-view and `d` (n, n) view-to-view distances (symmetric). Up to `exact_up_to` views
    the shortest (`exact_route`); beyond, the iterated local search from the constructions and `initial`
    routes, `rounds` kicks seeded by `seed`.
    """
    d_start = np.asarray(d_start, dtype=np.float64)
    d = np.asarray(d, dtype=np.float64)
    n = len(d_start)
    if n <= 1:
        return np.arange(n, dtype=np.int64)
    if n <= exact_up_to:
        return exact_route(d_start, d, adjacency)
    m = _extended(d_start, d)
    # The rule makes the route's beginning matter: a constrained nearest neighbour from each of the views
    # nearest the start (FIRSTS of them; for long routes fewer).
    firsts = np.argsort(d_start, kind="stable")[:min(FIRSTS, max(8, CONSTRUCTION_VIEWS // n))]
    starts = [nearest_neighbour(d_start, d, adjacency, first=int(j)) for j in firsts]
    if adjacency is not None:
        starts.append(repair(nearest_neighbour(d_start, d), adjacency))
    starts += [repair(np.asarray(r, dtype=np.int64), adjacency) for r in initial]
    routes = []
    for r in starts:
        r = improve(r, d_start, d, adjacency, m)
        routes.append((route_length(d_start, d, r), len(routes), r))
    routes.sort(key=lambda x: (x[0], x[1]))
    best_len, _, best = routes[0]
    if n < 4:
        return best
    # Iterated local search from each of the best few distinct constructions (the rule splits the routes into
    # basins a kick rarely leaves), the rounds shared out.
    seen, basins = set(), []
    for length, _, r in routes:
        key = round(length, 9)
        if key not in seen:
            seen.add(key)
            basins.append(r)
        if len(basins) == BASINS:
            break
    for b, route in enumerate(basins):
        rng = np.random.default_rng([seed, b])
        here, here_len = route, route_length(d_start, d, route)
        for _ in range(max(1, rounds // len(basins))):
            if should_cancel is not None and should_cancel():
                raise PlanCancelled("tour cancelled")
            r = improve(repair(_kick(here, rng), adjacency), d_start, d, adjacency, m)
            length = route_length(d_start, d, r)
            if length < here_len - 1e-12:
                here, here_len = r, length
        if here_len < best_len - 1e-12:
            best, best_len = here, here_len
    return best


def open_route_bound(d_start, d, iterations: int = BOUND_ITERATIONS) -> float:
    """A lower bound on the shortest open route from the start over every view (no registration rule).

    Held-Karp: the route plus an end node joined to everything at 0 and to the start is a closed tour; its
    1-tree (the end node's edge to the start and its cheapest one to a view, and a minimum spanning tree of
    the start and the views) under node penalties pi bounds it, raised by subgradient steps on pi.
    """
    d_start = np.asarray(d_start, dtype=np.float64)
    n = len(d_start)
    if n == 0:
        return 0.0
    if n == 1:
        return float(d_start[0])
    c = np.zeros((n + 1, n + 1))                # node 0 the start, 1..n the views
    c[0, 1:] = c[1:, 0] = d_start
    c[1:, 1:] = d
    pi = np.zeros(n + 1)
    best = -math.inf
    upper = route_length(d_start, d, nearest_neighbour(d_start, d))
    step = 2.0
    stall = 0
    for _ in range(iterations):
        w = c + pi[:, None] + pi[None, :]
        tree, degree = _mst(w)
        second = 1 + int(np.argmin(pi[1:]))     # the end node's cheapest view edge costs pi_v
        degree[0] += 1                          # the end node's forced edge to the start
        degree[second] += 1
        value = tree + pi[0] + pi[second] - 2.0 * pi.sum()
        if value > best + 1e-12 * max(1.0, abs(value)):
            best, stall = value, 0
        else:
            stall += 1
            if stall >= 10:
                step, stall = step / 2.0, 0
        g = degree - 2.0
        norm = float(g @ g)
        if norm == 0 or step < 1e-6:
            break
        pi += step * (upper - value) / norm * g
    return float(best)


def _mst(w):
    """(weight, degree (k,)) of a minimum spanning tree of the complete graph with weights w (k, k) (Prim)."""
    k = len(w)
    inside = np.zeros(k, dtype=bool)
    inside[0] = True
    best = w[0].copy()
    parent = np.zeros(k, dtype=np.int64)
    degree = np.zeros(k)
    total = 0.0
    for _ in range(k - 1):
        cand = np.where(inside, np.inf, best)
        j = int(np.argmin(cand))
        total += cand[j]
        degree[j] += 1
        degree[parent[j]] += 1
        inside[j] = True
        closer = w[j] < best
        best = np.where(closer, w[j], best)
        parent = np.where(closer, j, parent)
    return total, degree


# -- the tour of a plan --------------------------------------------------------------------------------------

@dataclass
class Tour:
    """A plan's views as a route.

    Attributes
    ----------
    order : (n,) int64, positions in the coverage order (as covering chose the views) in tour order
    metric : 'euclidean' or 'walking'
    start : (3,) float64
    path : (p, 3) float64, the polyline from the start through every view in tour order (for a walk, with the
        turns between them: through the doorways)
    length : float, metres along `path`
    coverage_length : float, metres the coverage order would take from the same start, on the same metric
    seconds : float
    """

    order: np.ndarray
    metric: str
    start: np.ndarray
    path: np.ndarray
    length: float
    coverage_length: float
    seconds: float = 0.0

    @property
    def moved(self) -> int:
        """How many views the tour puts at another position than the coverage order."""
        return int(np.count_nonzero(self.order != np.arange(len(self.order))))

    def to_json(self) -> dict:
        """The plan's `tour` block: metric, length (m), start [x, y, z], path [[x, y, z], ...], and the coverage
        order's length for comparison."""
        return {"metric": self.metric, "length": float(self.length), "start": [float(c) for c in self.start],
                "path": [[float(c) for c in p] for p in self.path],
                "coverage_order_length": float(self.coverage_length)}


def polyline_length(path) -> float:
    """Metres along a polyline (p, 3)."""
    path = np.asarray(path, dtype=np.float64)
    return float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum()) if len(path) > 1 else 0.0


def check_start(start):
    """`start` as (3,) float64 (None stays None); PlanInputError unless three finite numbers."""
    if start is None:
        return None
    try:
        values = [float(c) for c in start]
    except (TypeError, ValueError):
        raise PlanInputError(f"start must be three numbers X Y Z, got {start!r}") from None
    if len(values) != 3 or not all(math.isfinite(c) for c in values):
        shown = " ".join(f"{c:g}" for c in values)
        raise PlanInputError(f"start must be three finite numbers X Y Z, got {shown}")
    return np.array(values)


def unregistered_message(adjacency, threshold: float) -> str:
    """Why no tour can be made of views whose registration graph (n, n) is not connected."""
    n = len(adjacency)
    a, b = np.nonzero(np.triu(adjacency, 1))
    root = connected_roots(n, a, b)
    parts = len(np.unique(root))
    return (f"no tour: the plan's {n} views do not register (at t_r = {threshold:g} their registration graph "
            f"falls into {parts} parts), so no order lets every view after the first register with an earlier "
            f"one")


def plan_tour(positions, adjacency, start, threshold: float, walk=None, seed: int = 0, progress=None,
              should_cancel=None) -> Tour:
    """The tour of a plan's views.

    Parameters
    ----------
    positions : (n, 3) float64, the views in coverage order
    adjacency : (n, n) bool, which views register (sigma >= t_r, off the diagonal)
    start : (3,) float64
    threshold : t_r, for the message when the views do not register
    walk : core.walking.WalkingSpace or None: walking distances and paths (None: straight lines)

    Raises TourError when the views do not register, or a walk cannot join them.
    """
    t0 = time.perf_counter()
    positions = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    start = np.asarray(start, dtype=np.float64)
    n = len(positions)
    adjacency = np.asarray(adjacency, dtype=bool).copy()
    np.fill_diagonal(adjacency, False)
    if n > 1 and not is_connected(adjacency):
        raise TourError(unregistered_message(adjacency, threshold))
    if progress is not None:
        progress(0.0, "distances")
    if walk is None:
        points = np.vstack([start[None], positions])
        full = np.linalg.norm(points[:, None, :] - points[None, :, :], axis=2)
    else:
        full = walk.distances(start, positions)
    d_start, d = full[0, 1:], full[1:, 1:]
    if progress is not None:
        progress(0.3, "route")
    order = open_route(d_start, d, adjacency, seed=seed, should_cancel=should_cancel)
    if progress is not None:
        progress(0.9, "path")
    coverage = np.arange(n)
    if walk is None:
        path = np.vstack([start[None], positions[order]])
        coverage_length = polyline_length(np.vstack([start[None], positions]))
    else:
        path = walk.route_path(start, positions, order)
        coverage_length = polyline_length(walk.route_path(start, positions, coverage))
    return Tour(order, "euclidean" if walk is None else "walking", start, path, polyline_length(path),
                coverage_length, time.perf_counter() - t0)
