"""Segments from an emitter to the samples of a patch proven free without a ray each (Low & Lastra's "empty
shaft", made exact).

A segment from an emitter e (the scanner, or the triangulation camera) to a sample s is cut in two at the
distance t from e that the block's shaft is proven empty to:

- the far part, every point within t of e: for a patch (bounding sphere c, rho) all far parts lie in the cone
  from e tangent to the sphere, one cone per (emitter, patch) block. With the compiled kernels t is exact:
  the distance from e to the nearest triangle that may meet the cone and whose shadow from e may hold one of
  the patch's samples, at most to the sphere's near side (`core/kernels.cone_stops` on the triangle tree:
  the wall or floor a patch lies on stops nothing, nor a wall that a plane through e and one of its edges
  keeps to one side, so in a convex room every shaft is empty); in numpy
  `core/distance_field.DistanceBound.cone_free` sphere-traces the cone on a lower bound of the distance to
  the mesh and stops where the bound no longer clears it (near the patch's own surface, or sooner: fewer
  segments proven);
- the near part, within d - t of s: the sample's local clearance (`LocalClearance`) says, for each azimuth
  around its normal, how far no triangle rises above the elevation 90 deg - max_incidence (a segment that
  passes the incidence test leaves s at least that steeply, so a triangle that never rises so high cannot
  meet it; along one segment the azimuth is constant). When d - t is within that reach in the segment's
  azimuth, the near part is free.

Both are exact (no probe, no sampling): a pair proven this way is visible under the contract's definition.
Pairs not proven are left to the rays (or, with the kernels on a mesh of large planar regions, to a test on
their shaft's few triangles: measurability._shaft_decided), so the matrix stays the per-pair definition's.

Cost: the clearance is one traversal of the triangle tree (`core/triangle_tree.py`) per sample, over what
lies within its reach above the elevation limit (it grows with the triangles within reach: the reach squared
on a fine mesh), paid once for all views; the far part a few dozen lookups per block; the near part O(1) per
pair. Measured (benchmarks/hierarchical.py, bunny 2,000^2): 0.71 rays a measurable pair with the distance
bound, 0.14 with the exact cones tried on every block, against culling's 1.39; a cone costs about 2-9 us
(the kernel), so they pay only against Blender's BVH tree, whose rays cost about 3 us, and only at scale
(measurability.auto_method). On the floor of rooms (20,000 x 3,000) the shadows took the rays from 22.9 M to
15.4 M (1.32 a measurable pair): about 6 M probes and 7.4 M for pairs behind walls that no probe proved.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .geometry import point_triangle_distance
from .sparse import run_indices
from .triangle_tree import TriangleTree

AZIMUTH_BINS = 32
# The elevation limit is lowered by this much, so that rounding never lets a segment graze a triangle.
ELEVATION_MARGIN = math.radians(0.25)


def _dot(x, y):
    return np.einsum("ij,ij->i", x, y)


def max_sin_elevation(s, n, tri):
    """(k,) the largest n . (y - s) / |y - s| over the points y of each triangle (k, 3, 3): exact.

    The superlevel sets of the elevation are cones around n, so its maximum over a triangle is where the
    ray s + t n crosses it (1), or on an edge: at a vertex or at the edge's arc point nearest to n.
    """
    w = tri - s[:, None, :]
    length = np.linalg.norm(w, axis=2)
    at_vertex = length <= 0
    unit = w / np.where(at_vertex, 1.0, length)[..., None]
    best = np.where(at_vertex, 0.0, np.einsum("ikj,ij->ik", unit, n)).max(axis=1)
    for i, j in ((0, 1), (1, 2), (2, 0)):
        a, b = unit[:, i], unit[:, j]
        m = np.cross(a, b)
        ml = np.linalg.norm(m, axis=1)
        ok = (ml > 1e-12) & ~at_vertex[:, i] & ~at_vertex[:, j]
        mh = m / np.where(ok, ml, 1.0)[:, None]
        nm = _dot(n, mh)
        g = n - nm[:, None] * mh
        on_arc = ok & (_dot(np.cross(a, g), mh) >= 0) & (_dot(np.cross(g, b), mh) >= 0)
        best = np.where(on_arc, np.maximum(best, np.sqrt(np.clip(1.0 - nm * nm, 0.0, 1.0))), best)
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    pv = np.cross(n, e2)
    det = _dot(e1, pv)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / det
        tv = s - tri[:, 0]
        u = _dot(tv, pv) * inv
        qv = np.cross(tv, e1)
        v = _dot(n, qv) * inv
        t = _dot(e2, qv) * inv
        above = (np.abs(det) > 1e-300) & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)
    return np.where(above, 1.0, best)


def tangent_frames(normals):
    """(s, 2, 3) two unit tangents per unit normal (s, 3), right-handed with it."""
    helper = np.where(np.abs(normals[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    t1 = np.cross(helper, normals)
    t1 /= np.linalg.norm(t1, axis=1)[:, None]
    return np.stack([t1, np.cross(normals, t1)], axis=1)


def _azimuth_bin(frame, w):
    """(k,) the azimuth bin of vectors w (k, 3) in tangent frames (k, 2, 3)."""
    ang = np.arctan2(_dot(w, frame[:, 1]), _dot(w, frame[:, 0]))
    return np.minimum((ang + math.pi) / (2 * math.pi) * AZIMUTH_BINS, AZIMUTH_BINS - 1).astype(np.int64)


@dataclass(frozen=True)
class LocalClearance:
    """How far from each sample, per azimuth, no triangle rises above the elevation limit.

    Attributes
    ----------
    frame : (s, 2, 3) float64, the tangent frame of each sample's azimuths
    reach : (s, AZIMUTH_BINS) float64, in each azimuth bin the distance to the nearest triangle that rises
        above 90 deg - max_incidence and spans that azimuth (inf when none lies within `limit`)
    limit : float, the radius searched; reaches beyond it are inf only in the sense "none within limit"
    """

    frame: np.ndarray
    reach: np.ndarray
    limit: float

    @classmethod
    def of(cls, tree: TriangleTree, points, normals, faces, max_incidence: float,
           limit: float, kernels: bool = False, flat=None) -> "LocalClearance":
        """The clearance of samples (s, 3) with unit normals (s, 3) on mesh faces (s,) within `limit` (metres);
        a sample's own face, in whose plane it lies, never rises. `kernels`: by core/kernels.py's
        local_clearance, the same traversal and tests sample by sample (`flat`: the tree's compiled.flat_tree,
        when the caller has it)."""
        s = len(points)
        sin_tau = math.sin(max(math.radians(90.0 - float(max_incidence)) - ELEVATION_MARGIN, 0.0))
        frame = tangent_frames(normals)
        reach = np.full((s, AZIMUTH_BINS), np.inf)
        if kernels:
            from . import compiled
            compiled.kernels().local_clearance(
                np.ascontiguousarray(points, dtype=np.float64), np.ascontiguousarray(normals, dtype=np.float64),
                np.ascontiguousarray(faces, dtype=np.int64), frame, sin_tau, float(limit), AZIMUTH_BINS,
                *(flat if flat is not None else compiled.flat_tree(tree)), tree.face, reach)
            return cls(frame, reach, float(limit))

        def node_test(q, c, r):
            w = c - points[q]
            dist = np.linalg.norm(w, axis=1)
            height = _dot(w, normals[q]) + r
            gap = dist - r
            return (gap <= limit) & (height > 0) & ((gap <= 0) | (height > sin_tau * gap))

        def leaf_test(q, tri, t):
            # Cheap rejections first: the sample's own face; triangles with no vertex above its tangent plane
            # (a triangle's points are no higher than its highest vertex); those too far; and those whose
            # highest vertex over their distance (a bound of the sine of their elevation) stays below the limit.
            height = np.einsum("kvj,kj->kv", tri - points[q][:, None, :], normals[q]).max(axis=1)
            gap = np.linalg.norm(tree.leaf_centre[t] - points[q], axis=1) - tree.leaf_radius[t]
            ok = (tree.face[t] != faces[q]) & (height > 0) & (gap <= limit) & (height > sin_tau * gap)
            idx = np.flatnonzero(ok)
            d = point_triangle_distance(points[q[idx]], tri[idx])
            near = (d <= limit) & (height[idx] > sin_tau * d)
            ok[idx[~near]] = False
            idx = idx[near]
            ok[idx] = max_sin_elevation(points[q[idx]], normals[q[idx]], tri[idx]) > sin_tau
            return ok

        q, t = tree.traverse(np.arange(s), node_test, leaf_test)
        if len(q):
            tri = tree.tri[t]
            dist = point_triangle_distance(points[q], tri)
            w = tri - points[q][:, None, :]
            x = np.einsum("kvj,kj->kv", w, frame[q, 0])
            y = np.einsum("kvj,kj->kv", w, frame[q, 1])
            ang = np.arctan2(y, x)                                    # (k, 3) azimuths of the vertices
            over = (np.hypot(x, y) <= 1e-12 * max(limit, 1e-300)).any(axis=1)   # a vertex right above s
            # The projected triangle holds the sample (all azimuths) when the origin is on one side of
            # all three edges; otherwise its azimuths span less than half a turn around the first vertex's.
            cross = [x[:, i] * y[:, (i + 1) % 3] - y[:, i] * x[:, (i + 1) % 3] for i in range(3)]
            holds = ((cross[0] >= 0) & (cross[1] >= 0) & (cross[2] >= 0)) | \
                    ((cross[0] <= 0) & (cross[1] <= 0) & (cross[2] <= 0)) | over
            rel = (ang - ang[:, :1] + math.pi) % (2 * math.pi) - math.pi
            lo = ang[:, 0] + rel.min(axis=1)
            hi = ang[:, 0] + rel.max(axis=1)
            width = 2 * math.pi / AZIMUTH_BINS
            first = np.floor((lo + math.pi) / width).astype(np.int64)
            last = np.floor((hi + math.pi) / width).astype(np.int64)
            count = np.where(holds, AZIMUTH_BINS, np.minimum(last - first + 1, AZIMUTH_BINS))
            first = np.where(holds, 0, first)
            rows = np.repeat(q, count)
            bins = run_indices(first, count) % AZIMUTH_BINS
            np.minimum.at(reach, (rows, bins), np.repeat(dist, count))
        return cls(frame, reach, float(limit))

    def near_free(self, rows, towards, needed):
        """(k,) bool: the first `needed` (k,) metres from samples `rows` (k,) along unit `towards` (k, 3) are
        free of triangles, for segments that pass the incidence test."""
        bins = _azimuth_bin(self.frame[rows], towards)
        return (needed <= self.limit) & (needed < self.reach[rows, bins])
