"""The `exact` covering solver: an integer program solved with HiGHS (highspy, optional).

    minimise   sum_j c_j x_j
    subject to sum_{j measures i} x_j >= 1          for every coverable row i      (full covering)
         or    y_i <= sum_{j measures i} x_j,  sum_i w_i y_i >= target * W       (partial covering)
    and, with the registration constraint, the chosen views' registration graph is connected:
    a single-commodity flow from a super-source through one root r_j (sum r_j = 1, r_j <= x_j)
    into every chosen view, each of which consumes one unit; flow leaves a view only when it is
    chosen (f_kj <= K x_k), so a connected flow path exists to every chosen view through chosen views.

`solve_cover_ip` returns the best cover found, the proven lower bound and
whether it is optimal within the time limit; `lp_bound` the LP relaxation.
"""

from __future__ import annotations

import functools
import math
import time

import numpy as np

from ..errors import PlanCancelled, PlanInputError
from .instance import CoverInstance

_HIGHS = None
# Above this many matrix entries HiGHS is not given the model: on the bunny at 10,000 x 10,000 (12.4 M
# entries) the LP with a 6 s limit returned nothing after 14.8 s and the IP nothing after 15.4 s (building
# the model and presolve do not stop at the time limit); at 2,000 x 2,000 (1 M) both work.
HIGHS_MAX_ENTRIES = 4_000_000


def highs_fits(inst: CoverInstance) -> bool:
    """Whether the instance is small enough for HiGHS to answer within a time limit (HIGHS_MAX_ENTRIES)."""
    return inst.matrix.nnz <= HIGHS_MAX_ENTRIES


def highs_status():
    """(available, message): whether highspy can be imported; detected once."""
    global _HIGHS
    if _HIGHS is None:
        try:
            import highspy  # noqa: F401
            _HIGHS = (True, "HiGHS (highspy)")
        except Exception as exc:
            _HIGHS = (False, f"the exact solver needs the package highspy ({exc.__class__.__name__}: {exc}); "
                             "install it with pip install highspy")
    return _HIGHS


def require_highspy():
    """The highspy module; a PlanInputError with the install hint when it is missing."""
    ok, message = highs_status()
    if not ok:
        raise PlanInputError(message)
    import highspy
    return highspy


@functools.cache
def _quiet(highspy):
    """highspy.Highs without the banner its constructor prints to stdout unless output is off first."""

    class QuietHighs(highspy.Highs):
        def enableCallbacks(self):
            # Highs.__init__ calls this right after the C++ constructor, before anything logs.
            self.setOptionValue("output_flag", False)
            return super().enableCallbacks()

    return QuietHighs


class _Model:
    """Columns and rows of the IP, collected as triplets and passed to HiGHS at once."""

    def __init__(self):
        self.cost, self.lower, self.upper, self.integer = [], [], [], []
        self.rows_lower, self.rows_upper = [], []
        self.r, self.c, self.v = [], [], []

    def add_cols(self, count, cost, lower, upper, integer):
        start = len(self.cost)
        self.cost.extend(np.broadcast_to(cost, (count,)).tolist())
        self.lower.extend([lower] * count)
        self.upper.extend(np.broadcast_to(upper, (count,)).tolist())
        self.integer.extend([integer] * count)
        return np.arange(start, start + count)

    def add_rows(self, lower, upper, row_of_entry, col_of_entry, value_of_entry):
        start = len(self.rows_lower)
        self.rows_lower.extend(np.atleast_1d(lower).tolist())
        self.rows_upper.extend(np.atleast_1d(upper).tolist())
        self.r.append(np.asarray(row_of_entry, dtype=np.int64) + start)
        self.c.append(np.asarray(col_of_entry, dtype=np.int64))
        self.v.append(np.asarray(value_of_entry, dtype=np.float64))

    def highs(self, integer: bool, time_limit: float):
        highspy = require_highspy()
        lp = highspy.HighsLp()
        n, m = len(self.cost), len(self.rows_lower)
        lp.num_col_, lp.num_row_ = n, m
        lp.col_cost_ = np.array(self.cost)
        lp.col_lower_, lp.col_upper_ = np.array(self.lower, float), np.array(self.upper, float)
        lp.row_lower_, lp.row_upper_ = np.array(self.rows_lower, float), np.array(self.rows_upper, float)
        rows, cols, vals = (np.concatenate(x) for x in (self.r, self.c, self.v))
        order = np.lexsort((rows, cols))
        rows, cols, vals = rows[order], cols[order], vals[order]
        start = np.zeros(n + 1, dtype=np.int32)
        np.cumsum(np.bincount(cols, minlength=n), out=start[1:])
        lp.a_matrix_.format_ = highspy.MatrixFormat.kColwise
        lp.a_matrix_.start_, lp.a_matrix_.index_, lp.a_matrix_.value_ = start, rows.astype(np.int32), vals
        if integer:
            lp.integrality_ = [highspy.HighsVarType.kInteger if i else highspy.HighsVarType.kContinuous
                               for i in self.integer]
        h = _quiet(highspy)()
        h.setOptionValue("time_limit", float(max(time_limit, 1e-3)))
        h.setOptionValue("threads", 1)
        h.setOptionValue("random_seed", 0)
        h.passModel(lp)
        return h


def _build(inst: CoverInstance, pairs=None):
    model = _Model()
    m = inst.matrix
    v = m.n_cols
    x = model.add_cols(v, inst.costs, 0.0, 1.0, True)
    rows = np.flatnonzero(inst.coverable)
    if inst.full:
        index = np.full(m.n_rows, -1)
        index[rows] = np.arange(len(rows))
        model.add_rows(np.ones(len(rows)), np.full(len(rows), np.inf), index[m.indices], x[inst.col_of_entry],
                       np.ones(m.nnz))
    else:
        y = model.add_cols(len(rows), 0.0, 0.0, 1.0, False)
        index = np.full(m.n_rows, -1)
        index[rows] = np.arange(len(rows))
        # y_i - sum x_j <= 0
        model.add_rows(np.full(len(rows), -np.inf), np.zeros(len(rows)),
                       np.concatenate([np.arange(len(rows)), index[m.indices]]),
                       np.concatenate([y, x[inst.col_of_entry]]),
                       np.concatenate([np.ones(len(rows)), -np.ones(m.nnz)]))
        model.add_rows([inst.need], [np.inf], np.zeros(len(rows)), y, inst.weights[rows])
    if pairs is not None:
        k_cap = float(v)
        tail = np.concatenate([pairs[:, 0], pairs[:, 1]])
        head = np.concatenate([pairs[:, 1], pairs[:, 0]])
        n_arcs = len(tail)
        f = model.add_cols(n_arcs, 0.0, 0.0, k_cap, False)
        g = model.add_cols(v, 0.0, 0.0, k_cap, False)
        r = model.add_cols(v, 0.0, 0.0, 1.0, True)
        nodes = np.arange(v)
        # balance: g_j + inflow - outflow - x_j = 0
        model.add_rows(np.zeros(v), np.zeros(v), np.concatenate([nodes, head, tail, nodes]),
                       np.concatenate([g, f, f, x]),
                       np.concatenate([np.ones(v), np.ones(n_arcs), -np.ones(n_arcs), -np.ones(v)]))
        # flow leaves only chosen views: f_a - K x_tail <= 0
        arcs = np.arange(n_arcs)
        model.add_rows(np.full(n_arcs, -np.inf), np.zeros(n_arcs), np.concatenate([arcs, arcs]),
                       np.concatenate([f, x[tail]]), np.concatenate([np.ones(n_arcs), -k_cap * np.ones(n_arcs)]))
        # source only through the root: g_j - K r_j <= 0;  r_j - x_j <= 0;  sum r = 1
        model.add_rows(np.full(v, -np.inf), np.zeros(v), np.concatenate([nodes, nodes]), np.concatenate([g, r]),
                       np.concatenate([np.ones(v), -k_cap * np.ones(v)]))
        model.add_rows(np.full(v, -np.inf), np.zeros(v), np.concatenate([nodes, nodes]), np.concatenate([r, x]),
                       np.concatenate([np.ones(v), -np.ones(v)]))
        model.add_rows([1.0], [1.0], np.zeros(v), r, np.ones(v))
    return model, x


def lp_bound(inst: CoverInstance, time_limit: float = 60.0) -> float:
    """The LP relaxation's optimum (a lower bound), or -inf when HiGHS did not finish."""
    highspy = require_highspy()
    model, _ = _build(inst)
    h = model.highs(False, time_limit)
    h.run()
    if h.getModelStatus() != highspy.HighsModelStatus.kOptimal:
        return -math.inf
    return float(h.getInfo().objective_function_value)


def solve_cover_ip(inst: CoverInstance, time_limit: float = 60.0, pairs=None, should_cancel=None):
    """Solve the covering IP (with the registration flow over `pairs` when given).

    Parameters
    ----------
    pairs : (p, 2) int, the registrable pairs k < j (`RegistrationGraph.pairs`); None = no registration
        constraint. No MIP start is passed: highspy 1.16's sparse setSolution was seen to leave the model
        in a state whose reported optimum disagreed with its solution; the caller keeps its own incumbent.

    Returns
    -------
    columns : list of int, the best cover found (None when none was found)
    lower_bound : float
    optimal : bool
    seconds : float
    """
    highspy = require_highspy()
    t0 = time.perf_counter()
    model, x = _build(inst, pairs)
    h = model.highs(True, time_limit - (time.perf_counter() - t0))
    if should_cancel is not None:
        _install_cancel(h, should_cancel)
    h.run()
    status = h.getModelStatus()
    info = h.getInfo()
    columns = None
    if info.primal_solution_status == 2:        # kSolutionStatusFeasible
        values = np.asarray(h.getSolution().col_value)[x]
        columns = np.flatnonzero(values > 0.5).tolist()
    optimal = status == highspy.HighsModelStatus.kOptimal
    if optimal:
        bound = float(info.objective_function_value)
    else:
        bound = float(info.mip_dual_bound)
        if not math.isfinite(bound):
            bound = -math.inf
    if should_cancel is not None and should_cancel():
        raise PlanCancelled("covering cancelled")
    return columns, bound, bool(optimal), time.perf_counter() - t0


def _install_cancel(h, should_cancel):
    """Stop HiGHS from its MIP interrupt callback when `should_cancel()` turns true."""
    import highspy

    def callback(callback_type, message, data_out, data_in, user_data):
        if data_in is not None and should_cancel():
            data_in.user_interrupt = True

    h.setCallback(callback, None)
    h.startCallback(highspy.cb.HighsCallbackType.kCallbackMipInterrupt)
