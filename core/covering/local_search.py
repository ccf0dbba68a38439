"""Local search for full set covering with adaptive row weights.

Two drivers share one incremental cover state:

- `row_weighting_search` (unit costs): RWLS of Gao, Weise & Li (2015). It
  keeps one column fewer than the best cover and swaps a column out and one in
  each step (never one of the last two added; a removed column comes back
  only once a column sharing a row with it has flipped: configuration
  checking); every step the weight of each uncovered row grows, so rows that
  stay uncovered pull the search towards covering them.
- `penalty_search` (any costs): minimises cost + the weight of the uncovered
  rows by single flips; at a local minimum the uncovered rows' weights grow
  (a breakout scheme). The weights start at Lagrangian multipliers when given,
  so the penalty starts as the Lagrangian's own price of each row.

The hot loop is plain Python over per-row and per-column lists. Each row
keeps the sum of its chosen columns, so that its only column, when it has
one, is read in O(1) and a flip touches only the flipped column's rows; the
gains of the columns of the one row a step looks at are a numpy gather over
the rows they measure (kept per row) and one `reduceat`, or, when columns
measure many rows and few rows are uncovered, a product of the uncovered
rows' weights with those rows of a dense 0/1 matrix (NRF: 3.7x the steps a
second). Keeping every column's gain up to date instead was measured slower
(twice): a step turns about eight rows covered or uncovered, and each
touches every column of that row.
"""

from __future__ import annotations

import random
import time

import numpy as np

from ..errors import PlanCancelled
from ..sparse import gather_runs
from .instance import CoverInstance, row_prices

# The rows measured by each row's columns are kept for reuse up to this many entries (4 bytes each).
ROW_CACHE_ENTRIES = 25_000_000
# Up to this many rows x columns, a dense 0/1 matrix (1 byte an entry) lets the gains of one row's
# columns be read from the uncovered rows alone, while there are fewer than DENSE_SHARE x the rows a
# column measures on average. Below DENSE_MIN_ROWS of those, the gather was as fast (measured: sets D, NRG).
DENSE_ENTRIES = 64_000_000
DENSE_SHARE = 0.5
DENSE_MIN_ROWS = 15
# An RWLS step costs about STEP_SECONDS plus ENTRY_SECONDS for each entry its gains read (fitted to
# benchmarks/local_search_rate.py on the development machine: within 10% on sets 4-6, A-D and NRF;
# NRE, NRG and NRH run slower than estimated, and there the deadline ends the search instead).
STEP_SECONDS = 20e-6
ENTRY_SECONDS = 5e-9


def dense_gain_rows(inst: CoverInstance) -> float:
    """How many uncovered rows the dense gain path takes at most; 0 when it is not used."""
    m = inst.matrix
    below = DENSE_SHARE * float(m.indptr[-1]) / max(m.n_cols, 1)
    return below if m.n_rows * m.n_cols <= DENSE_ENTRIES and below >= DENSE_MIN_ROWS else 0.0


def rwls_steps_per_second(inst: CoverInstance) -> float:
    """Expected RWLS steps a second on `inst`, from its shape alone (a deterministic work estimate)."""
    m = inst.matrix
    per_row = float(m.indptr[-1]) / max(m.n_rows, 1)
    per_col = float(m.indptr[-1]) / max(m.n_cols, 1)
    # The dense path reads the uncovered rows, about half its limit on average (NRE, NRF, NRH).
    entries = per_row * (0.5 * dense_gain_rows(inst) or per_col)
    return 1.0 / (STEP_SECONDS + ENTRY_SECONDS * entries)


class _CoverState:
    """Chosen columns, per-row cover counts and row weights.

    loss[j], for a chosen column j, is the weight of the rows only j covers;
    the gain of a column not chosen (the weight of the uncovered rows it
    measures) is computed when asked, for the few columns of one row.
    """

    def __init__(self, inst: CoverInstance, columns, start, weights=None):
        m = inst.matrix
        n_rows = m.n_rows
        allowed = np.zeros(m.n_cols, dtype=bool)
        allowed[np.arange(m.n_cols) if columns is None else np.asarray(columns, dtype=np.int64)] = True
        allowed[list(start)] = True
        ptr, cols = inst.row_ptr, inst.row_cols
        self.row_cols = [cols[ptr[i]:ptr[i + 1]][allowed[cols[ptr[i]:ptr[i + 1]]]] for i in range(n_rows)]
        self.indptr, self.indices = m.indptr, m.indices
        self.col_rows = [None] * m.n_cols
        for j in np.flatnonzero(allowed):
            self.col_rows[j] = m.column(int(j)).tolist()
        self.cost_list = inst.costs.tolist()
        needed = inst.coverable
        w = np.ones(n_rows) if weights is None else np.asarray(weights, dtype=np.float64)
        self.weight = w.tolist()
        self.open_weight = np.where(needed, w, 0.0)         # weight of each uncovered row, 0 once covered
        self.count = [0] * n_rows
        self.row_sum = [0] * n_rows
        self.loss = [0.0] * m.n_cols
        self.chosen, self.position = [], {}
        self.uncovered = np.flatnonzero(needed).tolist()
        self.where = {i: k for k, i in enumerate(self.uncovered)}
        self.total = 0.0
        # Step of each column's last flip: an array for the columns of one row, a list for the chosen.
        self.stamp = np.zeros(m.n_cols, dtype=np.int64)
        self.stamp_list = [0] * m.n_cols
        self.row_entries, self.cached_entries = {}, 0
        self.member = None
        self.dense_below = dense_gain_rows(inst)
        if self.dense_below:
            self.member = m.to_dense()
        for j in dict.fromkeys(int(j) for j in start):
            self.add(j)

    def _drop_uncovered(self, i):
        k = self.where.pop(i)
        last = self.uncovered.pop()
        if last != i:
            self.uncovered[k] = last
            self.where[last] = k

    def add(self, j):
        count, row_sum, weight, loss = self.count, self.row_sum, self.weight, self.loss
        own = 0.0
        for i in self.col_rows[j]:
            c = count[i]
            if c == 0:
                self.open_weight[i] = 0.0
                self._drop_uncovered(i)
                own += weight[i]
            elif c == 1:
                loss[row_sum[i]] -= weight[i]
            count[i] = c + 1
            row_sum[i] += j
        loss[j] = own
        self.position[j] = len(self.chosen)
        self.chosen.append(j)
        self.total += self.cost_list[j]

    def remove(self, j):
        count, row_sum, weight, loss = self.count, self.row_sum, self.weight, self.loss
        for i in self.col_rows[j]:
            c = count[i] - 1
            count[i] = c
            row_sum[i] -= j
            if c == 0:
                self.open_weight[i] = weight[i]
                self.where[i] = len(self.uncovered)
                self.uncovered.append(i)
            elif c == 1:
                loss[row_sum[i]] += weight[i]
        loss[j] = 0.0
        k = self.position.pop(j)
        last = self.chosen.pop()
        if last != j:
            self.chosen[k] = last
            self.position[last] = k
        self.total -= self.cost_list[j]

    def raise_uncovered(self, delta):
        weight, open_weight = self.weight, self.open_weight
        for i in self.uncovered:
            weight[i] += delta
            open_weight[i] = weight[i]

    def _entries(self, r):
        """(rows measured by row r's columns, one run per column; each run's offset)."""
        rows, lengths = gather_runs(self.indptr, self.indices, self.row_cols[r])
        cached = (rows, np.cumsum(lengths) - lengths)
        if self.cached_entries + len(rows) <= ROW_CACHE_ENTRIES:
            self.row_entries[r] = cached
            self.cached_entries += len(rows)
        return cached

    def row_gains(self, r):
        """(columns of row r (k,), their gains (k,)): the weight of the uncovered rows each measures."""
        cand = self.row_cols[r]
        if self.member is not None and len(self.uncovered) < self.dense_below:
            # |uncovered| x |cand| entries instead of every row each column of cand measures.
            rows = np.array(self.uncovered)
            return cand, self.open_weight[rows] @ self.member[rows][:, cand]
        rows, offsets = self.row_entries.get(r) or self._entries(r)
        return cand, np.add.reduceat(self.open_weight[rows], offsets)

    def oldest_best(self, cand, value):
        """The candidate of the largest value, the least recently changed among ties."""
        top = value.max()
        ties = cand[value >= top - 1e-12 * max(1.0, abs(top))]
        return int(ties[np.argmin(self.stamp[ties])]) if len(ties) > 1 else int(ties[0])

    def mark(self, j, step):
        self.stamp[j] = step
        self.stamp_list[j] = step


def _check_stop(step, deadline, should_cancel):
    """Every 256 steps: raise on cancel, and say whether the deadline has passed."""
    if step % 256:
        return False
    if should_cancel is not None and should_cancel():
        raise PlanCancelled("covering cancelled")
    return time.perf_counter() > deadline


def row_weighting_search(inst: CoverInstance, start, max_steps: int, deadline: float, seed: int = 0,
                         columns=None, floor: float = 0.0, should_cancel=None):
    """RWLS for unit costs: improve the full cover `start`; returns the best cover found (list of int).

    Parameters
    ----------
    inst : CoverInstance with target 1 (every cost the same)
    start : list of int, a feasible cover
    max_steps : int, swap steps (the work bound that makes a seed's result machine-independent)
    deadline : float, time.perf_counter() value after which the search stops early
    columns : (k,) int or None, the columns the search may use (a core problem); start's columns are added
    floor : float, a lower bound on the cost: the search stops when it reaches it
    """
    st = _CoverState(inst, columns, start)
    rng = random.Random(seed)
    best = list(st.chosen)

    loss, stamp = st.loss, st.stamp_list
    recent = []                                  # the last two columns added: not to be removed yet
    removed_at = [-1] * inst.matrix.n_cols
    changed = [-1] * inst.matrix.n_rows         # step of the last flip of a column measuring each row
    col_rows = st.col_rows

    def flip_done(j, step):
        st.mark(j, step)
        for i in col_rows[j]:
            changed[i] = step

    def may_return(k):
        # Configuration checking: a removed column comes back only once a column sharing a row with it
        # has flipped since.
        gone = removed_at[k]
        return gone < 0 or max(changed[i] for i in col_rows[k]) > gone

    def take_out(step, tabu=()):
        # The chosen column whose removal uncovers the least weight, the oldest among ties.
        j = min((c for c in st.chosen if c not in tabu), key=lambda c: (loss[c], stamp[c]))
        st.remove(j)
        flip_done(j, step)
        removed_at[j] = step
        return j

    step = 0
    while step < max_steps and st.chosen and not _check_stop(step, deadline, should_cancel):
        while not st.uncovered and st.chosen:
            if len(st.chosen) < len(best):
                best = list(st.chosen)
            if st.total <= floor + 1e-9:
                return best
            take_out(step)
        if not st.chosen:
            break
        step += 1
        take_out(step, recent if len(recent) < len(st.chosen) else ())
        cand, value = st.row_gains(st.uncovered[rng.randrange(len(st.uncovered))])
        k = st.oldest_best(cand, value)
        for _ in range(len(cand) - 1):
            if may_return(k):
                break
            value[cand == k] = -np.inf
            k = st.oldest_best(cand, value)
        st.add(k)
        flip_done(k, step)
        recent = (recent + [k])[-2:]
        st.raise_uncovered(1.0)
    return best


def penalty_search(inst: CoverInstance, start, max_steps: int, deadline: float, seed: int = 0,
                   columns=None, multipliers=None, tenure: int = 5, raise_share: float = 0.1,
                   floor: float = 0.0, should_cancel=None):
    """Improve the full cover `start` under any costs; returns the best cover found (list of int).

    Parameters
    ----------
    multipliers : (s,) float or None, initial row weights (Lagrangian multipliers); default the
        cheapest cost per row of the columns measuring each row
    tenure : int, steps a flipped column stays unflippable
    Other parameters as `row_weighting_search`.
    """
    costs = inst.costs
    if multipliers is None:
        multipliers = row_prices(inst)
        multipliers[~np.isfinite(multipliers)] = 0.0
    weights = np.maximum(np.asarray(multipliers, dtype=np.float64), 1e-9)
    delta = max(float(np.mean(weights[inst.coverable])) * raise_share, 1e-9)
    st = _CoverState(inst, columns, start, weights)
    st.stamp[:] = -tenure - 1
    st.stamp_list = [-tenure - 1] * len(st.stamp_list)
    loss, stamp, cost_list = st.loss, st.stamp_list, st.cost_list
    rng = random.Random(seed)
    best, best_cost = list(st.chosen), st.total
    step = 0
    while step < max_steps and not _check_stop(step, deadline, should_cancel):
        step += 1
        if not st.uncovered and st.total < best_cost - 1e-9:
            best, best_cost = list(st.chosen), st.total
            if best_cost <= floor + 1e-9:
                break
        # Removing j lowers the penalised cost by cost - loss; adding k lowers it by gain - cost.
        out_gain, out_j = -np.inf, -1
        last_free = step - tenure - 1
        movable = [c for c in st.chosen if stamp[c] <= last_free]
        if movable:
            out_j = min(movable, key=lambda c: (loss[c] - cost_list[c], stamp[c]))
            out_gain = cost_list[out_j] - loss[out_j]
        in_gain, in_k = -np.inf, -1
        if st.uncovered:
            cand, gain = st.row_gains(st.uncovered[rng.randrange(len(st.uncovered))])
            value = np.where(st.stamp[cand] <= last_free, gain - costs[cand], -np.inf)
            in_k = st.oldest_best(cand, value)
            in_gain = float(value[cand == in_k][0])
        if out_gain > 1e-12 and out_gain >= in_gain:
            st.remove(out_j)
            st.mark(out_j, step)
        elif in_gain > 1e-12:
            st.add(in_k)
            st.mark(in_k, step)
        elif st.uncovered:
            st.raise_uncovered(delta)            # a local minimum: make the uncovered rows dearer
        elif out_j >= 0:
            st.remove(out_j)                     # a feasible local minimum: leave it
            st.mark(out_j, step)
    if not st.uncovered and st.total < best_cost - 1e-9:
        best = list(st.chosen)
    return best
