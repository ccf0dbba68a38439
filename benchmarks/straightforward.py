"""The straightforward measurability matrix: the contract's per-pair definition, one candidate view at a time.

The reference the speed-ups of issue 10 are measured against (benchmarks/hierarchical.py). For each view j:

1. the contract's range, field-of-view, incidence and density tests (`core.measurability.pair_constraints`,
   the project's one implementation of them) vectorized over all s samples, the view's o, a, u broadcast
   to (s, 3) without copying;
2. one visibility ray per pair that passes, from the laser at o (`core.raycast.segments_free`, the contract's
   "first hit at distance >= |q - p| - eps"), all of the view's rays in one call (on Embree made in its frame
   by the compiled kernels where numba is installed, as `compute` makes its rays at scale);
3. for triangulation, one more ray from the camera at o + baseline * (a x u)
   (`core.measurability.camera_positions`) for each pair the laser sees.

No culling, no hierarchy, nothing shared between views: every (view, sample) pair is tested, and every pair
that passes the cheap tests costs its rays. Rays are counted as `core.measurability.compute` counts them
(one per pair handed to `segments_free`, including the rare pair nearer than eps that needs no cast).

    from straightforward import straightforward_matrix
    m = straightforward_matrix(samples, candidates, sensor, caster, eps)      # a core.sparse.SparseBoolMatrix
    m.stats["rays_cast"], m.stats["views_evaluated"]
"""

from __future__ import annotations

import os
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)       # a benchmark module: core as a top-level package

from core import compiled, measurability
from core.raycast import segments_free
from core.sparse import SparseBoolMatrix


def straightforward_matrix(samples, candidates, sensor, caster, eps: float, margin: float | None = None,
                           views=None) -> SparseBoolMatrix:
    """Measurability of `candidates` over `samples`, view by view, every pair tested.

    Parameters
    ----------
    samples : core.sampling.SurfaceSamples (s rows)
    candidates : core.candidates.Candidates (v columns)
    sensor : core.sensors.Sensor
    caster : ray caster with ``first_hit`` (core.raycast, addon/raycast_bvh.py)
    eps : visibility tolerance (contract: 1e-4 x the target's bounding-box diagonal)
    margin : frustum margin; None = the sensor's (planning), 0 = the full frustum
    views : sequence of column indices to evaluate, or None for all; the other columns are left empty
        (a subset whose time is scaled to all views)

    Returns
    -------
    SparseBoolMatrix (s x v) whose stats hold pairs_total, pairs_after_tests, rays_cast, pairs_measurable,
    views_evaluated and seconds (also seconds_tests and seconds_visibility)
    """
    t0 = time.perf_counter()
    p, n = samples.points, samples.normals
    o_all, a_all, u_all = candidates.position, candidates.direction, candidates.up
    s, v = len(p), len(o_all)
    views = np.arange(v) if views is None else np.asarray(views, dtype=np.int64)
    two_emitters = sensor.type == "triangulation"
    stats = {"samples": s, "candidates": v, "views_evaluated": len(views), "pairs_total": s * len(views),
             "pairs_after_tests": 0, "rays_cast": 0, "pairs_measurable": 0, "seconds_tests": 0.0,
             "seconds_visibility": 0.0}
    rows_out, cols_out = [], []
    kernels = compiled.available()
    for j in views:
        j = int(j)
        t = time.perf_counter()
        o = np.broadcast_to(o_all[j], (s, 3))
        a = np.broadcast_to(a_all[j], (s, 3))
        u = np.broadcast_to(u_all[j], (s, 3))
        rows = np.flatnonzero(measurability.pair_constraints(sensor, p, n, o, a, u, margin))
        stats["pairs_after_tests"] += len(rows)
        stats["seconds_tests"] += time.perf_counter() - t
        t = time.perf_counter()
        k = len(rows)
        rows = rows[segments_free(caster, np.broadcast_to(o_all[j], (k, 3)), p[rows], eps, kernels)]
        stats["rays_cast"] += k
        if two_emitters:
            camera = measurability.camera_positions(sensor, o_all[j], a_all[j], u_all[j])
            k = len(rows)
            rows = rows[segments_free(caster, np.broadcast_to(camera, (k, 3)), p[rows], eps, kernels)]
            stats["rays_cast"] += k
        stats["seconds_visibility"] += time.perf_counter() - t
        rows_out.append(rows.astype(np.int32))
        cols_out.append(np.full(len(rows), j, dtype=np.int32))
    rows = np.concatenate(rows_out) if rows_out else np.zeros(0, dtype=np.int32)
    cols = np.concatenate(cols_out) if cols_out else np.zeros(0, dtype=np.int32)
    stats["pairs_measurable"] = len(rows)
    stats["seconds"] = time.perf_counter() - t0
    return SparseBoolMatrix.from_pairs(rows, cols, s, v, stats)
