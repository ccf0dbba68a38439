"""Weighted set-covering instances and the primal building blocks the heuristics share.

A `CoverInstance` holds the columns (candidate views) by their rows, their
costs, the row weights and the coverage to reach: every coverable row
(target 1) or a weighted fraction of them (partial covering). Uncoverable rows
are kept out of the instance and counted, never silently dropped.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import PlanInputError
from ..sparse import SparseBoolMatrix, gather_runs


@dataclass
class CoverInstance:
    """A set-covering instance.

    Attributes
    ----------
    matrix : SparseBoolMatrix, rows x columns
    costs : (v,) float, >= 0
    weights : (s,) float, row weights (used for partial covering)
    target : float in (0, 1], fraction of the coverable weight to cover
    """

    matrix: SparseBoolMatrix
    costs: np.ndarray
    weights: np.ndarray
    target: float = 1.0

    def __post_init__(self):
        m = self.matrix
        self.costs = np.asarray(self.costs, dtype=np.float64)
        self.weights = np.asarray(self.weights, dtype=np.float64)
        if len(self.costs) != m.n_cols:
            raise PlanInputError(f"{len(self.costs)} column costs for {m.n_cols} columns")
        if not np.all(np.isfinite(self.costs)) or (self.costs < 0).any():
            raise PlanInputError("column costs must be finite and >= 0")
        self.col_of_entry = m.col_of_entry
        self.row_ptr, self.row_cols = m.by_row()
        self.coverable = m.coverable()
        self.uncoverable = int((~self.coverable).sum())
        self.need = self.target * float(self.weights[self.coverable].sum()) * (1 - 1e-12)

    @property
    def full(self) -> bool:
        return self.target >= 1.0

    @property
    def uniform_costs(self) -> bool:
        """Every column costs the same (a unit-cost problem)."""
        return bool(np.all(self.costs == self.costs[0]))

    def cost(self, columns) -> float:
        return float(self.costs[list(columns)].sum())

    def cover_count(self, columns) -> np.ndarray:
        """(s,) how many of `columns` measure each row."""
        cols = list(columns)
        if not cols:
            return np.zeros(self.matrix.n_rows, dtype=np.int64)
        rows = np.concatenate([self.matrix.column(j) for j in cols])
        return np.bincount(rows, minlength=self.matrix.n_rows)

    def feasible(self, columns) -> bool:
        count = self.cover_count(columns)
        if self.full:
            return bool(np.all(count[self.coverable] > 0))
        return float(self.weights[count > 0].sum()) >= self.need

    def rows_of_rows(self, rows):
        """Columns measuring any of `rows`, one entry per (row, column) pair."""
        return gather_runs(self.row_ptr, self.row_cols, rows)


def reduced_costs(inst: CoverInstance, multipliers) -> np.ndarray:
    """(v,) Lagrangian costs c_j - sum of the multipliers (s,) of the rows column j measures."""
    m = inst.matrix
    return inst.costs - np.bincount(inst.col_of_entry, weights=multipliers[m.indices], minlength=m.n_cols)


def row_prices(inst: CoverInstance, active=None):
    """(s,) for each `active` row (default: the coverable ones) the least cost per active row of a column
    measuring it; inf elsewhere. Subgradient's starting multipliers, the penalty search's default weights."""
    m = inst.matrix
    active = inst.coverable if active is None else active
    entry_active = active[m.indices]
    counts = np.bincount(inst.col_of_entry, weights=entry_active, minlength=m.n_cols)
    per_row = inst.costs[inst.col_of_entry] / np.maximum(counts[inst.col_of_entry], 1)
    prices = np.full(m.n_rows, np.inf)
    np.minimum.at(prices, m.indices[entry_active], per_row[entry_active])
    return prices


def complete(inst: CoverInstance, chosen, score_costs=None, allowed=None):
    """Greedily add columns to `chosen` until the instance is covered.

    The next column minimises score_cost / mu (when score_cost > 0) or
    score_cost * mu (when <= 0), mu being the uncovered rows it measures (their
    weight for partial covering): the Caprara-Fischetti-Toth score, which is
    Chvatal's greedy for the true costs. Ties go to the lowest index.

    Returns the list of columns (chosen first).
    """
    m = inst.matrix
    score_costs = inst.costs if score_costs is None else score_costs
    sol = list(dict.fromkeys(int(j) for j in chosen))
    count = inst.cover_count(sol)
    uncovered = (count == 0) & inst.coverable
    row_value = np.ones(m.n_rows) if inst.full else inst.weights
    mu = np.bincount(inst.col_of_entry, weights=(uncovered * row_value)[m.indices], minlength=m.n_cols)
    covered_weight = float(inst.weights[count > 0].sum())
    if allowed is not None:
        mu[~allowed] = 0.0
    in_sol = np.zeros(m.n_cols, dtype=bool)
    in_sol[sol] = True
    mu[in_sol] = 0.0
    while (uncovered.any() if inst.full else covered_weight < inst.need):
        positive = mu > 1e-12
        if not positive.any():
            break
        with np.errstate(divide="ignore", invalid="ignore"):
            score = np.where(score_costs > 0, score_costs / mu, score_costs * mu)
        score[~positive] = np.inf
        j = int(np.argmin(score))
        sol.append(j)
        rows = m.column(j)
        new = rows[uncovered[rows]]
        uncovered[new] = False
        covered_weight += float(inst.weights[new].sum())
        cols, lengths = inst.rows_of_rows(new)
        mu -= np.bincount(cols, weights=np.repeat(row_value[new], lengths), minlength=m.n_cols)
        mu[j] = 0.0
    return sol


def drop_redundant(inst: CoverInstance, columns, keep=None):
    """Remove columns, costliest first, while the rest still covers (and `keep(rest)` holds, if given)."""
    sol = list(columns)
    count = inst.cover_count(sol)
    covered_weight = float(inst.weights[count > 0].sum())
    for j in sorted(sol, key=lambda c: (-inst.costs[c], -c)):
        rows = inst.matrix.column(j)
        if inst.full:
            removable = bool(np.all(count[rows][inst.coverable[rows]] >= 2))
            lost = 0.0
        else:
            lost = float(inst.weights[rows[count[rows] == 1]].sum())
            removable = covered_weight - lost >= inst.need
        if removable and keep is not None:
            removable = keep([c for c in sol if c != j])
        if removable:
            sol.remove(j)
            count[rows] -= 1
            covered_weight -= lost
    return sol
