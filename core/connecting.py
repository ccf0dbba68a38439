"""Candidates that connect: new views between the components of the candidates' registration graph.

A connected plan lives in one component of the registration graph (the one
whose candidates measure the most area). When coverable area lies outside it,
no solver can cover that area: the candidates are missing, not the plan. On a
thin-walled bowl, views of the inside and of the outside share no samples, so
the two halves never register, whichever way the object lies.

`connect(...)` adds views that look across the border between what the widest
component measures (reached samples) and what it does not (left-out samples),
evaluates them, keeps those that join it, and repeats while its reach grows:

1. Border samples: left-out samples (spread by farthest-point selection) that
   lie nearest to a reached one, within the widest footprint, spread again.
2. Views of each: object scale, aimed at the centroid of the samples within
   the widest footprint (what one view can hold; over a bowl when the border
   sample is on its rim), from directions spread over the sphere in the frame
   of those samples' principal axes (turned anew each round), at the standoff
   and halfway to the far range, in the sensor's rolls; tls, levelled tripods
   on a spiral around the border sample at the grid's height, clear of the
   surface. Positions inside solid geometry are dropped.
3. Their columns of the measurability matrix. A view is kept when it registers
   with a candidate of the widest component (exact overlap counts against the
   matrix's rows) and with another component or measures left-out area, and
   measures no more than m_S samples: a larger one would raise the contract's
   normalizer and so undo registrations the plan relies on.

Costs per round: one measurability evaluation of the new views (about as many
as the candidates), O(border x samples) for the border and the aims, the
overlap counts of the new views (the sum of their rows' degrees), and one
registration graph of the grown matrix.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace

import numpy as np

from . import measurability
from .candidates import ROLLS, Candidates, classify_points, clear_of, fibonacci_sphere, principal_frame, rolled
from .errors import PlanCancelled
from .registration import RegistrationGraph, widest_reach
from .sampling import farthest_point_indices
from .sparse import SparseBoolMatrix, gather_runs, hstack

MAX_ROUNDS = 6
MIN_DIRECTIONS = 32            # views of an aim point at least, spread over the sphere


@dataclass
class Connecting:
    """What `connect` did.

    Attributes
    ----------
    rounds : int, rounds of new views evaluated
    evaluated : int, new views whose measurability was computed
    added : int, new views kept (appended after the original candidates)
    reach_before, reach_after : float, share of the coverable area the widest component measures
    stopped : str, why the rounds ended
    seconds : float
    """

    rounds: int = 0
    evaluated: int = 0
    added: int = 0
    reach_before: float = 1.0
    reach_after: float = 1.0
    stopped: str = ""
    seconds: float = 0.0

    def to_json(self) -> dict:
        return {"rounds": self.rounds, "evaluated": self.evaluated, "added": self.added,
                "reach_before": self.reach_before, "reach_after": self.reach_after, "stopped": self.stopped,
                "seconds": self.seconds}


def append(candidates: Candidates, new: Candidates) -> Candidates:
    """`candidates` followed by `new`, counted in `connecting`."""
    return replace(candidates, position=np.concatenate([candidates.position, new.position]),
                   direction=np.concatenate([candidates.direction, new.direction]),
                   up=np.concatenate([candidates.up, new.up]), connecting=candidates.connecting + len(new))


def border_points(samples, reached, left_out, sensor, count: int, seed: int):
    """Up to `count` left-out samples spread along the border of the reached area.

    Of the left-out samples (spread first, 8 x `count` of them, by farthest-point
    selection), those nearest to a reached sample within the widest footprint.

    Returns (k,) int64 sample indices, k <= count.
    """
    out_idx = np.flatnonzero(left_out)
    in_idx = np.flatnonzero(reached)
    if len(out_idx) == 0 or len(in_idx) == 0:
        return np.zeros(0, np.int64)
    p = samples.points
    rng = np.random.default_rng(seed)
    if len(out_idx) > 8 * count:
        keep, _ = farthest_point_indices(p[out_idx], 8 * count, int(rng.integers(len(out_idx))))
        out_idx = out_idx[np.sort(keep)]
    gap = np.empty(len(out_idx))
    step = max(1, 2_000_000 // max(len(in_idx), 1))
    for s in range(0, len(out_idx), step):
        u = out_idx[s:s + step]
        gap[s:s + step] = np.linalg.norm(p[u][:, None, :] - p[in_idx][None], axis=2).min(axis=1)
    ok = gap <= widest_footprint(sensor)
    out_idx, gap = out_idx[ok], gap[ok]
    if len(out_idx) > 2 * count:
        near = np.argsort(gap, kind="stable")[:2 * count]
        out_idx = out_idx[np.sort(near)]
    if len(out_idx) > count:
        keep, _ = farthest_point_indices(p[out_idx], count, int(rng.integers(len(out_idx))))
        out_idx = out_idx[np.sort(keep)]
    return out_idx


def widest_footprint(sensor) -> float:
    """The widest span one view measures: its frustum's diagonal at the far range (tls: the far range)."""
    far = float(sensor.range[1])
    if sensor.fov is None:
        return far
    h, v = (math.radians(float(x)) / 2 for x in sensor.fov)
    return 2.0 * far * math.hypot(math.tan(h), math.tan(v))


def aim_points(samples, border, sensor, min_gap: float):
    """Where to aim connecting views, and a frame of the surface around each aim.

    The aim of a border sample is the area-weighted centroid of the samples
    within the widest footprint of it: what a view centred there can hold in its
    field of view. On a bowl's rim the centroid lies over the bowl, so views
    aimed at it see the outside below the rim and the inside beyond it. Aims
    closer than `min_gap` to an earlier one are dropped.

    Returns
    -------
    aims : (k, 3) float64
    frames : (k, 3, 3) float64, rows the principal axes of those samples' spread (signed by their third
        moments), so that views placed in the frame turn with the object
    """
    p, w = samples.points, samples.weights
    radius = widest_footprint(sensor)
    aims, frames = [], []
    for i in border:
        near = np.linalg.norm(p - p[i], axis=1) <= radius
        q, wq = p[near], w[near]
        centre = (wq[:, None] * q).sum(axis=0) / wq.sum()
        if any(np.linalg.norm(centre - a) < min_gap for a in aims):
            continue
        aims.append(centre)
        frames.append(principal_frame(q, wq))
    return np.array(aims).reshape(-1, 3), np.array(frames).reshape(-1, 3, 3)


def views_at(aims, frames, sensor, directions: int, turn) -> Candidates:
    """Views of each aim point from `directions` directions spread over the sphere in its frame (turned
    by the rotation `turn` (3, 3)), at the standoff and halfway to the far range, in the sensor's rolls.

    Returns Candidates of len(aims) x directions x 2 x rolls views.
    """
    local = fibonacci_sphere(directions) @ turn.T                          # (n, 3) in the aim's frame
    hi = float(sensor.range[1])
    distances = np.array([float(sensor.standoff), 0.5 * (float(sensor.standoff) + hi)])
    d = np.einsum("nk,akj->anj", local, frames).reshape(-1, 3)             # world directions, per aim
    d = np.repeat(d, len(distances), axis=0)
    a = np.repeat(aims, len(local) * len(distances), axis=0)
    r = np.tile(distances, len(aims) * len(local))
    tangent = np.einsum("nk,akj->anj", np.cross(local, np.eye(3)[np.argmin(np.abs(local), axis=1)]), frames)
    tangent = np.repeat(tangent.reshape(-1, 3), len(distances), axis=0)
    tangent -= np.einsum("ij,ij->i", tangent, d)[:, None] * d
    tangent /= np.linalg.norm(tangent, axis=1)[:, None]
    position, direction, up = rolled(a - r[:, None] * d, d, tangent, ROLLS[sensor.type])
    return Candidates(position, direction, up, "connecting", float(sensor.standoff))


def tripod_views_at(aims, height: float, sensor, count: int, turn: float) -> Candidates:
    """Levelled tripod positions around each aim: `count` per aim on a sunflower spiral of radius the
    standoff, at `height`, turned by `turn` radians; looking at the aim, up the world's +Z (tls)."""
    k = np.arange(count)
    radius = float(sensor.standoff) * np.sqrt((k + 0.5) / count)
    angle = turn + k * math.pi * (3.0 - math.sqrt(5.0))
    ring = np.column_stack([radius * np.cos(angle), radius * np.sin(angle), np.zeros(count)])
    position = (aims[:, None, :] * [1.0, 1.0, 0.0] + ring[None]).reshape(-1, 3)
    position[:, 2] = height
    toward = np.repeat(aims, count, axis=0) - position
    toward[:, 2] = 0.0
    length = np.linalg.norm(toward, axis=1)
    direction = np.where(length[:, None] > 1e-9, toward / np.maximum(length, 1e-12)[:, None], [1.0, 0.0, 0.0])
    up = np.tile([0.0, 0.0, 1.0], (len(position), 1))
    return Candidates(position, direction, up, "connecting", float(sensor.standoff))


def _rotation(rng) -> np.ndarray:
    """A uniformly random rotation (3, 3) from a seeded generator."""
    q = rng.normal(size=4)
    w, x, y, z = q / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def joins(matrix: SparseBoolMatrix, label, best: int, need: int, new: SparseBoolMatrix):
    """For each new column: does it register with a candidate of component `best`, and with one of another?

    Exact counts: the sparse product of each new column with the matrix's rows (the sum of its rows'
    degrees). Returns (joins_best (n,), joins_other (n,)) bool.
    """
    rows_ptr, rows_cols = matrix.by_row()
    in_best = label == best
    to_best = np.zeros(new.n_cols, dtype=bool)
    to_other = np.zeros(new.n_cols, dtype=bool)
    for j in range(new.n_cols):
        hit, _ = gather_runs(rows_ptr, rows_cols, new.column(j))
        shared = np.bincount(hit, minlength=matrix.n_cols) >= need
        to_best[j] = (shared & in_best).any()
        to_other[j] = (shared & ~in_best).any()
    return to_best, to_other


def connect(samples, candidates: Candidates, matrix: SparseBoolMatrix, sensor, caster, eps: float, threshold: float,
            target: float, seed: int = 0, views_per_round: int | None = None, mesh=None, progress=None,
            should_cancel=None):
    """Add connecting views until the widest component reaches `target` of the coverable area, or none helps.

    Parameters
    ----------
    samples : SurfaceSamples; candidates : Candidates; matrix : their SparseBoolMatrix
    threshold : t_r; target : the target coverage
    views_per_round : new views evaluated per round (default: as many as the candidates, at least 512)
    mesh : TargetMesh, to drop views whose position lies inside solid geometry

    Returns
    -------
    candidates, matrix, graph (RegistrationGraph of the result), Connecting
    """
    t0 = time.perf_counter()
    weights = samples.weights
    graph = RegistrationGraph(matrix, threshold, should_cancel=should_cancel)
    report = Connecting()
    if graph.complete:
        report.stopped = "every pair of candidates registers"
        return candidates, matrix, graph, report
    coverable = matrix.coverable()
    total = max(float(weights[coverable].sum()), 1e-300)
    best, reached, _ = widest_reach(matrix, graph.labels, weights)
    report.reach_before = report.reach_after = float(weights[reached].sum()) / total
    views_per_round = max(512, len(candidates)) if views_per_round is None else int(views_per_round)
    per_aim = 16 if sensor.type == "tls" else MIN_DIRECTIONS * 2 * ROLLS[sensor.type]
    rng = np.random.default_rng(seed)
    tried = np.zeros(matrix.n_rows, dtype=bool)
    for round_ in range(MAX_ROUNDS):
        if report.reach_after >= target * (1 - 1e-12):
            report.stopped = "the widest component reaches the target"
            break
        left_out = coverable & ~reached & ~tried
        if not left_out.any():
            report.stopped = "every left-out sample near the border was tried"
            break
        if should_cancel is not None and should_cancel():
            raise PlanCancelled("connecting candidates cancelled")
        if progress is not None:
            progress(round_ / MAX_ROUNDS, f"connecting views, round {round_ + 1}")
        border = border_points(samples, reached, left_out, sensor, max(1, views_per_round // per_aim), seed + round_)
        tried[border] = True
        if len(border) == 0:
            report.stopped = "no left-out area lies within one footprint of what the widest component measures"
            break
        if sensor.type == "tls":
            # A tripod stands at the grid's height, clear of the surface, and sees all around.
            aims = samples.points[border]
            new = tripod_views_at(aims, float(np.median(candidates.position[:, 2])), sensor,
                                  max(1, views_per_round // len(aims)), float(rng.uniform(0, 2 * math.pi)))
            if candidates.spaces:
                # Where the grid's own tripods may stand: heights over the floor, clearance, keep-outs, scan area.
                feasible = np.zeros(len(new), dtype=bool)
                for space in candidates.spaces:
                    feasible |= space.contains(new.position)
                new = _subset(new, feasible)
            elif mesh is not None:
                new = _subset(new, clear_of(new.position, mesh, max(float(sensor.range[0]), 0.2)))
        else:
            aims, frames = aim_points(samples, border, sensor, 0.125 * widest_footprint(sensor))
            # The views a round can afford, shared by the distinct aims; a new turn of the directions each round.
            directions = max(MIN_DIRECTIONS, views_per_round // (2 * ROLLS[sensor.type] * max(len(aims), 1)))
            new = views_at(aims, frames, sensor, directions, _rotation(rng))
        if mesh is not None and caster is not None and len(new):
            _, solid = classify_points(mesh, caster, new.position)
            new = _subset(new, ~solid)
        report.rounds += 1
        report.evaluated += len(new)
        if len(new) == 0:
            continue
        cols = measurability.compute(samples, new, sensor, caster, eps, should_cancel=should_cancel, mesh=mesh,
                                     method="auto")
        counts = cols.column_counts()
        # Larger than m_S would raise the normalizer and undo registrations the plan relies on.
        fits = (counts >= graph.need) & (counts <= graph.m_s)
        to_best, to_other = joins(matrix, graph.labels, best, graph.need, _columns(cols, np.flatnonzero(fits)))
        outside = np.bincount(cols.col_of_entry, weights=(coverable & ~reached)[cols.indices], minlength=cols.n_cols)
        keep = np.zeros(cols.n_cols, dtype=bool)
        keep[np.flatnonzero(fits)] = to_best & (to_other | (outside[fits] > 0))
        if not keep.any():
            continue
        kept = np.flatnonzero(keep)
        candidates = append(candidates, _subset(new, keep))
        matrix = hstack(matrix, _columns(cols, kept))
        report.added += len(kept)
        graph = RegistrationGraph(matrix, threshold, should_cancel=should_cancel)
        best, reached, _ = widest_reach(matrix, graph.labels, weights)
        coverable = matrix.coverable()        # new views may measure what no candidate did
        total = max(float(weights[coverable].sum()), 1e-300)
        reach = float(weights[reached].sum()) / total
        if reach > report.reach_after:
            tried[:] = False          # the border moved: what failed before may join now
        report.reach_after = reach
    if not report.stopped:
        report.stopped = "the widest component reaches the target" if report.reach_after >= target * (1 - 1e-12) \
            else f"the {MAX_ROUNDS} rounds ran out"
    report.seconds = time.perf_counter() - t0
    return candidates, matrix, graph, report


def _subset(c: Candidates, mask) -> Candidates:
    return replace(c, position=c.position[mask], direction=c.direction[mask], up=c.up[mask])


def _columns(m: SparseBoolMatrix, cols) -> SparseBoolMatrix:
    """The columns `cols` (sorted) of `m`."""
    counts = m.column_counts()[cols]
    indptr = np.zeros(len(cols) + 1, dtype=np.int64)
    np.cumsum(counts, out=indptr[1:])
    starts = m.indptr[cols]
    shift = np.repeat(starts - indptr[:-1], counts)
    return SparseBoolMatrix(indptr, m.indices[np.arange(int(indptr[-1])) + shift], m.n_rows, dict(m.stats))
