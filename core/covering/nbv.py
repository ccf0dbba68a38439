"""Next-best-view planning with Low & Lastra's view metric, on the measurability matrix.

Each step takes the view with the highest score (Low & Lastra 2006, Eq. 1-2)

    h(v) = Σ_p w(p) · c(v, p) · t(v, p),    t(v, p) = max(0, min(s(v, p), D) − q(p))

among the views that register (sigma >= t_r, the contract's sigma) with one taken before, "simulates its
scan" by raising the recorded density q(p) of the samples it measures, and repeats until the contract's
coverage target is met. Here c(v, p) is the matrix entry (every constraint of the contract), w(p) the
sample's area weight, s(v, p) the sampling density view v gives at p (the contract's density,
cos φ / (angular_step · d) from the laser at the view position, points per metre; `pair_densities`), D the
required density and q(p) the largest density p has been measured at so far (0 at the start).

- D is the sensor's `min_density` when set. Without one, every measurement the matrix accepts meets the
  requirement, so D is the smallest density of any measurable pair (the density that makes "measured once"
  count). Either way, when every entry of the matrix has s >= D — which the contract's density constraint
  guarantees for min_density — t(v, p) is D for a sample not yet measured and 0 after, and h(v) is D times
  the uncovered area v measures: the metric's coverage term. A larger D (the `required_density` argument)
  also rewards raising the density of samples measured before below D.
- q(p) <- max(q(p), min(s(v, p), D)) for the samples the new view measures: the paper defines q(p) as "the
  maximum sampling density at which p has been scanned previously" (scans are registered, not resampled
  into a denser one; two scans at densities a and b do not make a uniform sampling at a + b). Capping at D
  changes no t (t is 0 once q >= D).
- Registration as in registration-greedy (core/covering/greedy.py): plan inside the registration graph's
  component that measures the most area, every view after the first registers with an earlier one; when no
  registrable view scores anything but coverable area remains, the same bridge (the first step of a
  shortest registration path to a view that adds coverage).
- h(v) is kept current as q changes: taking a view visits, for each sample whose q rises, the views that
  measure it — O(Σ degree of those rows) a step, plus O(v) to pick the best. In the coverage case each
  sample rises once (O(nnz) in all) and h(v) is D times greedy's gain, so the scores are greedy's own
  bookkeeping (`_State`) and the loop picks exactly as registration-greedy does. No pair of views is
  compared but through the registration graph (each chosen view's neighbours, counted once).
- The paper gives each view evaluation a time budget; here a step costs only the work of its rows, so
  `time_limit` caps the whole run (a bridge search included): when it is reached the plan so far
  (connected: every view registers with an earlier one) is returned with `target_met` False and a
  message saying so. The first view is always taken.
- Once the loop ends, views that later ones superseded are dropped (`drop_superseded`): a view (not the
  first) all of whose samples other plan views measure at the same recorded density, when every later view
  still registers with an earlier one. The plan is the simulated session without the scans it did not need;
  coverage, q(p) and the order's registration property are unchanged (`prune=False` keeps every view).

- Then, within the same time limit, re-planning rounds (`_replan`, at most REPLAN_ROUNDS): a seeded 10-40%
  of the session's views (never the first) are forgotten and the session goes on from the rest, taking each
  next view by h(v) again; a session that meets the target with fewer views (less cost) replaces the first.
  A greedy session is typically 10-30% above the fewest views that cover (registration-greedy is this loop
  in the coverage case); on floors of six furnished rooms the rounds bring it from 1.00-1.46x to 0.93-1.12x
  `best`'s count (benchmarks/nbv_vs_best.py). `replan_rounds=0` gives the plain session.

With view costs the figure of merit is h(v) per cost, as in greedy. Ties go to the lowest candidate index,
so the same matrix gives the same plan.
"""

from __future__ import annotations

import time

import numpy as np

from ..errors import PlanInputError
from ..registration import RegistrationGraph, check_threshold, widest_reach
from ..sparse import SparseBoolMatrix, gather_runs, stable_order
from .greedy import _record, _State, finished, registered_walk, unregistered_message
from .result import CoverResult, check_target, check_time_limit

__all__ = ["nbv", "pair_densities", "drop_superseded", "NBV_DEFAULT_TIME_LIMIT"]

NBV_DEFAULT_TIME_LIMIT = 3.0          # seconds, the planner's default time limit
# Re-planning rounds after the first session (`_replan`): a count, so that a seed gives the same plan on any
# machine fast enough; the time limit only cuts them short.
REPLAN_ROUNDS = 300
DENSITY_CHUNK = 1 << 18               # matrix entries per vectorised block in pair_densities (~20 MB of temporaries)
# A density at or above D by this relative margin counts as D: the matrix's own density test ran in float64
# on the same formula, and the densities here are float32.
DENSITY_RTOL = 1e-5


def pair_densities(matrix: SparseBoolMatrix, samples, candidates, sensor, chunk: int = DENSITY_CHUNK) -> np.ndarray:
    """(nnz,) float32: the sampling density s(v, p) of each entry of the matrix, aligned with matrix.indices.

    The contract's density, cos φ / (angular_step · d), with φ the incidence and d the distance from the
    laser at the view position (points per metre). Entries of column j are view j's, rows are samples.
    Computed in blocks of `chunk` entries, so the temporaries stay small whatever the matrix.

    Parameters
    ----------
    matrix : SparseBoolMatrix, samples x candidates
    samples : SurfaceSamples (points (s, 3), unit normals (s, 3))
    candidates : Candidates (position (v, 3))
    sensor : Sensor (angular_step, radians)
    """
    points = np.asarray(samples.points, dtype=np.float64)
    normals = np.asarray(samples.normals, dtype=np.float64)
    position = np.asarray(candidates.position, dtype=np.float64)
    if len(points) != matrix.n_rows or len(position) != matrix.n_cols:
        raise PlanInputError(f"densities of a {matrix.n_rows} x {matrix.n_cols} matrix asked for with "
                             f"{len(points)} samples and {len(position)} candidates")
    step = float(sensor.angular_step)
    out = np.empty(matrix.nnz, dtype=np.float32)
    col_of_entry = matrix.col_of_entry
    chunk = max(int(chunk), 1)
    for e0 in range(0, matrix.nnz, chunk):
        e1 = min(e0 + chunk, matrix.nnz)
        rows = matrix.indices[e0:e1]
        w = position[col_of_entry[e0:e1]] - points[rows]          # from the sample to the laser
        d2 = np.einsum("ij,ij->i", w, w)
        # cos φ / (step · d) = n · w / (step · d²); d = 0 only with a zero minimum range: unbounded.
        with np.errstate(divide="ignore", invalid="ignore"):
            s = np.einsum("ij,ij->i", normals[rows], w) / (step * d2)
        out[e0:e1] = np.where(d2 > 0, np.maximum(s, 0.0), np.inf)
    return out


class _Metric:
    """h(v) for every candidate, kept current as the recorded densities q(p) rise.

    Beside greedy's coverage bookkeeping (`_State`: the uncovered weight each view measures). Entries are
    held as c = min(s, D) (float32), by column and, for the updates, by row (the matrix's transpose order),
    so that a sample's update reads one run. When every entry reaches D (no requirement, or the matrix's
    own density constraint) t(v, p) is D for an unmeasured sample and 0 after, so h(v) = D x the state's
    gain: the scores are then the state's gains themselves (no copy, no second update, and the same
    choices as registration-greedy to the last bit).
    """

    def __init__(self, state: _State, densities, required):
        m = self.matrix = state.matrix
        self.state, self.weights = state, state.weights
        s = np.asarray(densities, dtype=np.float32)
        floor = float(s.min()) if len(s) else 0.0
        d = np.float32(floor if required is None else required)
        self.required = float(d)
        self.uniform = bool(s.min() >= d * np.float32(1.0 - DENSITY_RTOL)) if len(s) else True
        self.q = np.zeros(m.n_rows)
        self.cap_by_col = self.cap_by_row = self._h = None
        if not self.uniform:
            capped = np.minimum(s, d)
            capped[capped >= d * np.float32(1.0 - DENSITY_RTOL)] = d
            self.cap_by_col = capped
            self.row_ptr, self.row_cols = m.by_row()
            self.cap_by_row = capped[stable_order(m.indices, m.n_rows)]
            self._h = np.bincount(m.col_of_entry, weights=self.weights[m.indices] * capped, minlength=m.n_cols)
            # Scores below this are rounding left over from the updates (as greedy's gains).
            self.tiny = 1e-12 * max(self.required, 1e-300) * max(state.coverable_weight, 1e-300)

    @property
    def h(self) -> np.ndarray:
        """(v,) the current h(v)."""
        return self.required * self.state.gain if self.uniform else self._h

    def capped(self, j: int) -> np.ndarray:
        """min(s(j, p), D) for the rows of column j, in the column's order."""
        m = self.matrix
        if self.uniform:
            return np.full(m.indptr[j + 1] - m.indptr[j], self.required)
        return self.cap_by_col[m.indptr[j]:m.indptr[j + 1]]

    def take(self, j: int):
        """Simulate view j's scan: q(p) <- max(q(p), min(s(j, p), D)); h of every view of those rows follows.

        Call after the state has taken j (in the coverage case its gains are the scores).
        """
        m = self.matrix
        rows = m.column(j)
        new = self.capped(j)
        old = self.q[rows]
        up = new > old
        rows, old, new = rows[up], old[up], new[up].astype(np.float64)
        self.q[rows] = new
        if self.uniform or not len(rows):
            return
        cols, lengths = gather_runs(self.row_ptr, self.row_cols, rows)
        cap = gather_runs(self.row_ptr, self.cap_by_row, rows)[0].astype(np.float64)
        lo, hi = np.repeat(old, lengths), np.repeat(new, lengths)
        # t falls from max(0, cap - old) to max(0, cap - new) for each view measuring the row.
        drop = np.repeat(self.weights[rows], lengths) * (np.maximum(cap - lo, 0.0) - np.maximum(cap - hi, 0.0))
        self._h -= np.bincount(cols, weights=drop, minlength=m.n_cols)
        self._h[self._h < self.tiny] = 0.0

    def merit(self, mask):
        """(v,) h(v) per cost inside `mask` (0 outside), up to the factor D in the coverage case; free views
        with a score come first."""
        if self.uniform:
            return self.state.merit(mask)
        h = np.where(mask, self._h, 0.0)
        costs = self.state.costs
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(costs > 0, h / costs, np.where(h > 0, np.inf, 0.0))


def drop_superseded(matrix: SparseBoolMatrix, metric: _Metric, selected, graph: RegistrationGraph,
                    threshold: float) -> list:
    """The plan without the views that later ones made redundant, in the same order.

    A view other than the first is dropped when every sample it measures is measured by another view of the
    plan at a density at least as high (min(s, D), the recorded q(p)), and every later view still registers
    (sigma >= t_r) with an earlier one. Views are tried in acquisition order. Coverage and every q(p) stay
    as they were; the first view (the one that maximised h) and the order's registration property too.
    O(Σ |S_j| over the plan + k^2) beside the plan's sigma, which the pipeline computes anyway.
    """
    selected = [int(j) for j in selected]
    k = len(selected)
    if k <= 2:
        return selected
    q = metric.q
    # How many plan views reach each sample's recorded density: a view is needed where it is the only one.
    best = np.zeros(matrix.n_rows, dtype=np.int64)
    tops = []
    for j in selected:
        rows = matrix.column(j)
        top = rows[metric.capped(j) >= q[rows]]
        best[top] += 1
        tops.append(top)
    if graph.complete:
        adjacent = np.ones((k, k), dtype=bool)
    else:
        adjacent = graph.sigma(selected) >= threshold
    np.fill_diagonal(adjacent, False)
    earlier = np.tril(adjacent, k=-1)                # earlier[l, i]: view l registers with the earlier view i
    kept = np.ones(k, dtype=bool)
    links = earlier.sum(axis=1)                       # earlier kept views each view registers with
    for i in range(1, k):
        if not np.all(best[tops[i]] >= 2):
            continue
        later = kept & earlier[:, i]
        if np.any(links[later] <= 1):
            continue
        kept[i] = False
        links[later] -= 1
        best[tops[i]] -= 1
    return [j for j, keep in zip(selected, kept) if keep]


def nbv(matrix: SparseBoolMatrix, weights, densities, target_coverage: float = 1.0, threshold: float = 0.2,
        progress=None, should_cancel=None, costs=None, time_limit: float | None = None,
        graph: RegistrationGraph | None = None, required_density: float | None = None,
        prune: bool = True, seed: int = 0, replan_rounds: int | None = None) -> CoverResult:
    """Next-best-view planning with Low & Lastra's metric (module docstring); returns CoverResult.

    Parameters
    ----------
    matrix : SparseBoolMatrix, samples x candidates
    weights : (s,) float, sample areas
    densities : (nnz,) float, s(v, p) of each matrix entry, aligned with matrix.indices (`pair_densities`)
    target_coverage : float in (0, 1], of the coverable weight
    threshold : float, t_r
    costs : (v,) float or None, view costs (h per cost is the figure of merit)
    time_limit : float, seconds for the whole run (default NBV_DEFAULT_TIME_LIMIT)
    graph : RegistrationGraph at `threshold` when the caller has it
    required_density : float or None, D (points per metre); None: the smallest density in the matrix
    prune : bool, drop the views later ones superseded (`drop_superseded`) once the loop ends
    seed : int, of the re-planning rounds' choices (`_replan`)
    replan_rounds : int or None, at most this many re-planning rounds (None: REPLAN_ROUNDS; 0: none)
    """
    t0 = time.perf_counter()
    replan_rounds = REPLAN_ROUNDS if replan_rounds is None else int(replan_rounds)
    target = check_target(target_coverage)
    threshold = check_threshold(threshold)
    time_limit = check_time_limit(NBV_DEFAULT_TIME_LIMIT if time_limit is None else time_limit)
    if densities is None:
        raise PlanInputError("the nbv solver needs the sampling density of every measurable pair "
                             "(covering.nbv.pair_densities)")
    densities = np.asarray(densities)
    if densities.shape != (matrix.nnz,):
        raise PlanInputError(f"{densities.size} densities given for a matrix of {matrix.nnz} measurable pairs")
    if matrix.nnz and not (np.all(densities >= 0) and not np.isnan(densities).any()):
        raise PlanInputError("densities must be >= 0 points per metre")
    if required_density is not None:
        required_density = float(required_density)
        if not (np.isfinite(required_density) and required_density >= 0):
            raise PlanInputError(f"required density must be >= 0 points per metre, got {required_density}")
        if required_density == 0:
            required_density = None          # as the matrix's density test: 0 asks for nothing
    if graph is None:
        graph = RegistrationGraph(matrix, threshold, should_cancel=should_cancel,
                                  progress=None if progress is None else lambda f, t: progress(0.3 * f, t))
    label = graph.labels
    weights = np.asarray(weights, dtype=np.float64)
    allowed = label == widest_reach(matrix, label, weights)[0]
    deadline = t0 + time_limit

    def session(start=(), bridge_of=None, report=None):
        """The simulated session: `start`'s views taken in order, then the loop; (result, state, cut_short)."""
        state, result = _State(matrix, weights, costs), CoverResult()
        metric = _Metric(state, densities, required_density)
        registrable = np.zeros(matrix.n_cols, dtype=bool)

        def choose(j, bridge=False):
            _record(result, state, j, bridge)
            metric.take(j)
            registrable[graph.neighbours_of(j)] = True

        for j in start:
            choose(j, bool(bridge_of[j]))
        cut_short = registered_walk(state, result, graph, allowed, registrable, choose, metric.merit, target,
                                    should_cancel, report, deadline=deadline)
        if prune and len(result.selected) > 2:
            kept = drop_superseded(matrix, metric, result.selected, graph, threshold)
            if len(kept) < len(result.selected):
                result = _replay(matrix, state.weights, kept, dict(zip(result.selected, result.bridges)))
        result.target_met = state.done(target)          # dropping superseded views keeps the coverage
        return result, state, cut_short

    result, state, cut_short = session(report=progress)
    if result.target_met and replan_rounds > 0:
        result, state, rounds = _replan(session, result, state, graph, deadline, seed, replan_rounds, costs,
                                        progress)
        result.replan_rounds = rounds
    covered_share = state.covered_weight / max(state.coverable_weight, 1e-300)
    if cut_short and not result.target_met:
        n = len(result.selected)
        result.message = (f"time limit of {time_limit:g} s reached after {n} view{'s' if n != 1 else ''}, "
                          f"{100 * covered_share:.2f}% of the coverable area covered (target "
                          f"{100 * target:g}%): raise the time limit to plan the rest")
    elif not result.target_met:
        result.message = unregistered_message(state, threshold, graph)
    return finished(result, state, t0, graph)


def _replan(session, result, state, graph, deadline, seed, rounds, costs, progress=None):
    """Re-run the session from seeded parts of the best plan so far: the later scans of a session are chosen
    knowing what the earlier ones measured, so dropping some (10-40%, never the first) and scanning on from
    the rest can need fewer. A re-planned session is kept when it meets the target at no more cost (equal
    cost too, to keep moving on a plateau); the rest must keep the order's registration property (every
    view registers with an earlier one). At most `rounds` rounds, within the deadline. The first session
    is returned unless one costs less.

    Returns (result, state, rounds run).
    """
    rng = np.random.default_rng(seed)
    cost_of = (lambda cols: float(len(cols))) if costs is None else \
        (lambda cols: float(np.asarray(costs, dtype=np.float64)[cols].sum()))
    first_cost = cost_of(result.selected)
    best, best_state, best_cost = result, state, first_cost
    done = 0
    for _ in range(rounds):
        if time.perf_counter() > deadline or len(best.selected) < 3:
            break
        done += 1
        if progress is not None:
            # Below 1: a bar redraws at most ten times a second, and ends its line only when the stage ends.
            progress(0.99, f"{len(best.selected)} views, re-planning {done}/{rounds}")
        current = list(best.selected)
        k = max(1, int(round((len(current) - 1) * rng.uniform(0.1, 0.4))))
        drop = set((1 + rng.choice(len(current) - 1, size=k, replace=False)).tolist())
        rest = [c for i, c in enumerate(current) if i not in drop]
        if not graph.complete and not all(np.isin(graph.neighbours_of(j), rest[:i]).any()
                                          for i, j in enumerate(rest) if i):
            continue                      # a view of the rest no longer registers with an earlier one
        trial, trial_state, cut_short = session(rest, dict(zip(best.selected, best.bridges)))
        if cut_short or not trial.target_met:
            continue
        c = cost_of(trial.selected)
        if c <= best_cost + 1e-9:
            best, best_state, best_cost = trial, trial_state, c
    if best_cost >= first_cost - 1e-9:
        return result, state, done          # nothing better: the first session as it was
    return best, best_state, done


def _replay(matrix: SparseBoolMatrix, weights, columns, bridge_of) -> CoverResult:
    """A CoverResult of `columns` in this order: the area and samples each adds. O(Σ |S_j| of the plan)."""
    result = CoverResult()
    covered = np.zeros(matrix.n_rows, dtype=bool)
    for j in columns:
        rows = matrix.column(j)
        new = rows[~covered[rows]]
        covered[new] = True
        result.selected.append(int(j))
        result.gains.append(float(weights[new].sum()))
        result.new_points.append(len(new))
        result.bridges.append(bool(bridge_of[j]))
    return result
