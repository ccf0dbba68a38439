"""A whole planning run: settings, stages with progress and cancel, the result.

`plan_scan(mesh, settings, caster)` samples the surface, generates candidates,
computes the measurability matrix, solves the covering and assembles the
view-plan document. `progress(fraction, text)` gets the fraction of the whole
run; `should_cancel()` returning True raises PlanCancelled between steps.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field

import numpy as np

from . import budget as budget_mod
from . import candidates as candidates_mod
from . import connecting, covering, feasible, measurability, mesh_check, plan, registration, sampling, sparse
from . import tour as tour_mod
from . import walking
from .covering.nbv import pair_densities
from .errors import PlanInputError
from .mesh import TargetMesh
from .sensors import Sensor

VIEW_COSTS = ("unit", "distance", "given")

# Share of the progress bar per stage (measurability dominates).
_STAGES = (("sampling", 0.08), ("candidates", 0.04), ("measurability", 0.72), ("connecting", 0.06),
           ("covering", 0.08), ("tour", 0.02))


@dataclass
class PlanSettings:
    """What to plan with; `validated()` checks every field."""

    sensor: Sensor
    samples: int = 2000
    candidates: int = 1000
    candidate_method: str | None = None      # None: the sensor type's default
    solver: str = "best"                      # registration-greedy, redundancy elimination, a short search
    registration_threshold: float = 0.2
    target_coverage: float = 1.0
    seed: int = 0
    time_limit: float = 3.0                   # seconds, for the best and exact solvers
    connect_candidates: bool = True           # add views between the components of the registration graph
    view_cost: str = "unit"                   # 'unit', 'distance' (1 + per_metre x distance to home) or 'given'
    home: tuple | None = None                 # home position for 'distance'; None: above the target's centre
    cost_per_metre: float = 1.0
    costs: np.ndarray | None = None           # (v,) for 'given'
    # tripod-grid (core/feasible.py): scanner heights above the floor below, metres; clearance from every
    # surface (None: the sensor's minimum range, at least 0.2 m); closed volumes tripods stay out of; a closed
    # volume (or a flat region) they stay in.
    tripod_heights: tuple = feasible.DEFAULT_HEIGHTS
    clearance: float | None = None
    keep_out: tuple = ()                      # TargetMesh each
    scan_area: TargetMesh | None = None
    # The views' order (core/tour.py): 'tour', a route from `start` (None: the home, or for a walk the
    # coverage order's first view) on which each view after the first registers with an earlier one; or
    # 'coverage', as covering chose them. `tour_required`: when the views cannot be toured (they do not
    # register), refuse (PlanInputError) instead of keeping the coverage order and saying why.
    order: str = "tour"
    start: tuple | None = None
    tour_required: bool = False
    sampling_method: str = field(default=sampling.METHOD, init=False)

    def validated(self) -> "PlanSettings":
        self.sensor.validated()
        for name in ("samples", "candidates"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value <= 0:
                raise PlanInputError(f"{name} must be a positive whole number, got {value}")
        if self.solver not in covering.SOLVERS:
            raise PlanInputError(f"unknown solver '{self.solver}' (choose from {', '.join(covering.SOLVERS)})")
        method = self.method
        if method not in candidates_mod.METHODS:
            raise PlanInputError(
                f"unknown candidate method '{method}' (choose from {', '.join(candidates_mod.METHODS)})")
        registration.check_threshold(self.registration_threshold)
        covering.check_target(self.target_coverage)
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
            raise PlanInputError(f"seed must be a whole number >= 0, got {self.seed}")
        covering.check_time_limit(self.time_limit)
        if self.view_cost not in VIEW_COSTS:
            raise PlanInputError(f"unknown view cost '{self.view_cost}' (choose from {', '.join(VIEW_COSTS)})")
        if not isinstance(self.connect_candidates, (bool, np.bool_)):
            raise PlanInputError(f"connect_candidates must be True or False, got {self.connect_candidates!r}")
        if not (math.isfinite(self.cost_per_metre) and self.cost_per_metre >= 0):
            raise PlanInputError(f"cost per metre must be >= 0, got {self.cost_per_metre}")
        if self.home is not None and (len(self.home) != 3 or not all(math.isfinite(float(c)) for c in self.home)):
            raise PlanInputError(f"home must be three finite coordinates, got {self.home}")
        if self.view_cost == "given":
            if self.costs is None:
                raise PlanInputError("view cost 'given' needs a cost per candidate")
            c = np.asarray(self.costs, dtype=np.float64)
            if c.ndim != 1 or len(c) != self.candidates:
                raise PlanInputError(f"{c.size} view costs given for {self.candidates} candidates")
            if not np.all(np.isfinite(c)) or (c < 0).any():
                raise PlanInputError("view costs must be finite and >= 0")
        self.tripod_heights = feasible.check_heights(self.tripod_heights)
        self.clearance = feasible.check_clearance(self.clearance)
        self.keep_out = feasible.check_volumes(self.keep_out, self.scan_area)
        if self.order not in tour_mod.ORDERS:
            raise PlanInputError(f"unknown order '{self.order}' (choose from {', '.join(tour_mod.ORDERS)})")
        start = tour_mod.check_start(self.start)
        self.start = None if start is None else tuple(float(c) for c in start)
        if (self.keep_out or self.scan_area is not None) and method != "tripod-grid":
            raise PlanInputError(f"keep-out volumes and a scan area place tripod-grid candidates (a tls sensor's), "
                                 f"not {method} candidates")
        return self

    def view_costs(self, mesh: TargetMesh, cands) -> np.ndarray | None:
        """(v,) cost of each candidate (Scott's c_j), or None for unit costs."""
        if self.view_cost == "unit":
            return None
        if self.view_cost == "given":
            costs = np.asarray(self.costs, dtype=np.float64)
            if len(costs) != len(cands):
                raise PlanInputError(f"{len(costs)} view costs given for {len(cands)} candidates")
            return costs
        return 1.0 + self.cost_per_metre * np.linalg.norm(cands.position - self.home_position(mesh), axis=1)

    def home_position(self, mesh: TargetMesh) -> np.ndarray:
        if self.home is not None:
            return np.asarray(self.home, dtype=np.float64)
        centre = 0.5 * (mesh.bbox_min + mesh.bbox_max)
        return centre + np.array([0.0, 0.0, mesh.diagonal])

    def tour_start(self, mesh: TargetMesh, walk: bool) -> np.ndarray | None:
        """The tour's start: `start`, else the home; for a walk without either None (the first view's)."""
        if self.start is not None:
            return np.asarray(self.start, dtype=np.float64)
        if walk:
            return None if self.home is None else np.asarray(self.home, dtype=np.float64)
        return self.home_position(mesh)

    @property
    def method(self) -> str:
        return self.candidate_method or candidates_mod.DEFAULT_METHOD[self.sensor.type]


@dataclass
class PlanResult:
    """Everything a run produced; `document` is the view-plan JSON."""

    mesh: TargetMesh
    samples: sampling.SurfaceSamples
    candidates: candidates_mod.Candidates
    matrix: sparse.SparseBoolMatrix
    cover: covering.CoverResult
    sigma: np.ndarray
    edges: list
    connected: bool
    timing: dict
    document: dict
    backend: str
    tour: tour_mod.Tour | None = None
    tour_note: str = ""               # why the views are in coverage order though a tour was asked for

    @property
    def status(self) -> np.ndarray:
        """(s,) int8 per sample: 2 covered, 1 coverable but not covered, 0 not coverable."""
        out = self.matrix.coverable().astype(np.int8)
        for j in self.cover.selected:
            out[self.matrix.column(j)] = 2
        return out


class _Progress:
    def __init__(self, callback):
        self.callback = callback
        self.base = 0.0
        self.share = 0.0
        self.name = ""

    def stage(self, name):
        names = [n for n, _ in _STAGES]
        self.base = sum(s for _, s in _STAGES[:names.index(name)])
        self.share = dict(_STAGES)[name]
        self.name = name
        self(0.0, "")

    def __call__(self, fraction, text):
        # Texts are "stage: detail" so that a caller can show the stage alone.
        if self.callback is not None:
            label = f"{self.name}: {text}" if text else self.name
            self.callback(min(1.0, self.base + self.share * min(max(fraction, 0.0), 1.0)), label)


def plan_scan(mesh: TargetMesh, settings: PlanSettings, caster, scale: float = 1.0, progress=None,
              should_cancel=None, blender_version=None, budget=None) -> PlanResult:
    """Plan views for `mesh`; see the module docstring.

    `budget` is `core.budget.check`'s answer for these arguments when the caller has it already; without
    it the sizes are checked here first (PlanTooLarge, before any work, when the run would not fit).
    """
    settings.validated()
    if not (math.isfinite(scale) and scale > 0):
        raise PlanInputError(f"scale must be a positive number, got {scale}")
    mesh_check.check_orientation(mesh, settings.sensor)
    budget = budget_mod.check(mesh, settings, caster) if budget is None else budget
    sensor = settings.sensor
    bar = _Progress(progress)
    timing = {}
    t_all = time.perf_counter()

    bar.stage("sampling")
    t = time.perf_counter()
    samples = sampling.sample_surface(mesh, settings.samples, settings.seed, should_cancel=should_cancel,
                                      progress=bar)
    timing["sampling"] = time.perf_counter() - t

    bar.stage("candidates")
    t = time.perf_counter()
    cands = candidates_mod.generate(settings.method, mesh, sensor, settings.candidates, settings.seed, caster,
                                    progress=bar, should_cancel=should_cancel,
                                    tripod_heights=settings.tripod_heights, clearance=settings.clearance,
                                    keep_out=settings.keep_out, scan_area=settings.scan_area)
    timing["candidates"] = time.perf_counter() - t
    walk = _walking_space(settings, cands)
    if walk is not None and settings.tour_start(mesh, True) is not None:
        walk.check_start(settings.tour_start(mesh, True))        # a start given: refused before the long stages

    bar.stage("measurability")
    t = time.perf_counter()
    matrix = measurability.compute(samples, cands, sensor, caster, mesh.epsilon, progress=bar,
                                   should_cancel=should_cancel, check_pairs=budget.check_pairs, mesh=mesh,
                                   method="auto")
    timing["measurability"] = time.perf_counter() - t

    bar.stage("connecting")
    t = time.perf_counter()
    graph, joined = None, None
    if settings.connect_candidates and settings.registration_threshold > 0 and settings.view_cost != "given":
        # Given costs name the original candidates only: they cannot price new views.
        cands, matrix, graph, joined = connecting.connect(
            samples, cands, matrix, sensor, caster, mesh.epsilon, settings.registration_threshold,
            settings.target_coverage, seed=settings.seed, mesh=mesh, progress=bar, should_cancel=should_cancel)
    timing["connecting"] = time.perf_counter() - t

    bar.stage("covering")
    t = time.perf_counter()
    costs = settings.view_costs(mesh, cands)
    # nbv scores views by the sampling density each measurable pair gets (Low & Lastra's view metric).
    densities = pair_densities(matrix, samples, cands, sensor) if settings.solver == "nbv" else None
    cover = covering.solve(settings.solver, matrix, samples.weights, settings.target_coverage,
                           settings.registration_threshold, progress=bar, should_cancel=should_cancel,
                           costs=costs, time_limit=settings.time_limit, seed=settings.seed, graph=graph,
                           densities=densities, required_density=sensor.min_density)
    if joined is not None and joined.rounds and not cover.target_met and cover.message:
        cover.message += (f"; {joined.evaluated} connecting views evaluated in {joined.rounds} rounds, "
                          f"{joined.added} kept, did not close the gap ({joined.stopped})")
    sigma = registration.sigma_matrix(matrix, cover.selected)
    timing["covering"] = time.perf_counter() - t

    bar.stage("tour")
    t = time.perf_counter()
    tour, tour_note = None, ""
    if settings.order == "tour" and cover.selected:
        try:
            tour = _tour(settings, mesh, cands, cover, sigma, walk, bar, should_cancel)
        except tour_mod.TourError as exc:
            if settings.tour_required:
                raise
            tour_note = str(exc)
    if tour is not None:
        cover = _reordered(cover, tour.order, matrix, samples.weights)
        sigma = sigma[np.ix_(tour.order, tour.order)]
    timing["tour"] = time.perf_counter() - t
    edges = registration.registration_edges(sigma, settings.registration_threshold)
    connected = registration.is_connected(len(cover.selected), edges)
    timing["total"] = time.perf_counter() - t_all
    bar.name, bar.base, bar.share = "done", 1.0, 0.0
    bar(1.0, "")

    document = plan.build_document(mesh=mesh, scale=scale, sensor=sensor, settings=settings, samples=samples,
                                   candidates=cands, matrix=matrix, cover=cover, sigma=sigma, edges=edges,
                                   connected=connected, timing=timing, blender_version=blender_version,
                                   costs=costs, home=settings.home_position(mesh), tour=tour)
    backend = getattr(caster, "name", type(caster).__name__)
    # Not part of the contract's blocks (timing holds seconds only): what the run did, for diagnosis.
    document["diagnostics"] = {"backend": backend, "measurability": dict(matrix.stats),
                               "registration_graph": dict(cover.graph), "memory": budget.to_json()}
    if joined is not None:
        document["diagnostics"]["connecting"] = joined.to_json()
    if mesh.findings is not None:
        document["diagnostics"]["mesh"] = mesh.findings.to_json()
    if tour_note:
        document["diagnostics"]["tour"] = tour_note
    return PlanResult(mesh, samples, cands, matrix, cover, sigma, edges, connected, timing, document, backend,
                      tour, tour_note)


def _walking_space(settings: PlanSettings, cands) -> walking.WalkingSpace | None:
    """The walkable floor when the tour is a walk: tripods inside an enclosure (tripod-grid, layout 'inside');
    None for straight lines (objects, and tripods around one)."""
    if settings.order != "tour" or cands.method != "tripod-grid" or cands.layout != "inside" or not cands.spaces:
        return None
    return walking.WalkingSpace(cands.spaces[0])


def _tour(settings, mesh, cands, cover, sigma, walk, bar, should_cancel) -> tour_mod.Tour:
    """The tour of the chosen views (in coverage order); TourError when there is none."""
    positions = cands.position[np.asarray(cover.selected, dtype=np.int64)]
    start = settings.tour_start(mesh, walk is not None)
    if start is None:
        start = positions[0]
    adjacency = sigma >= settings.registration_threshold
    return tour_mod.plan_tour(positions, adjacency, start, settings.registration_threshold, walk=walk,
                              seed=settings.seed, progress=bar, should_cancel=should_cancel)


def _reordered(cover, order, matrix, weights):
    """`cover` with its views in `order` (positions in its own order): the samples and area each view measures
    first recounted in the new order."""
    selected = [cover.selected[i] for i in order]
    covered = np.zeros(matrix.n_rows, dtype=bool)
    new_points, gains = [], []
    for j in selected:
        rows = matrix.column(j)
        new = rows[~covered[rows]]
        new_points.append(int(len(new)))
        gains.append(float(weights[new].sum()))
        covered[rows] = True
    return dataclasses.replace(cover, selected=selected, new_points=new_points, gains=gains,
                               bridges=[cover.bridges[i] for i in order])
