"""A lower bound of the distance to a mesh anywhere in space, on a voxel grid (for empty-shaft proofs).

Every triangle is sampled at spacing at most half a voxel and the voxels its points fall in are marked;
`steps` holds, per voxel, the Chebyshev distance (in voxels, capped at CAP) to the nearest marked voxel.
A point x in voxel g is then at least (steps[g] - 2) voxels from every surface point (one voxel for the
sampling, one for x's place in g, and the Euclidean distance is at least the Chebyshev one); outside the
grid, the distance to the mesh's bounding box bounds it. The bound is exact in the sense that matters:
it never exceeds the true distance.

Cost: O(surface area / voxel^2) points to mark and CAP dilations of the grid, each O(voxels).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

CAP = 16
MAX_VOXELS = 3_000_000


def _surface_points(tri, spacing):
    """(n, 3) points on every triangle (m, 3, 3), every point of a triangle within `spacing` of one of them."""
    edge = np.max(np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2), axis=1)
    steps = np.maximum(np.ceil(edge / spacing).astype(np.int64), 1)
    out = [tri.reshape(-1, 3)]
    for k in np.unique(steps):
        if k == 1:
            continue
        sel = tri[steps == k]
        i, j = np.meshgrid(np.arange(k + 1), np.arange(k + 1), indexing="ij")
        keep = i + j <= k
        u, v = i[keep] / k, j[keep] / k
        pts = sel[:, None, 0] + u[None, :, None] * (sel[:, None, 1] - sel[:, None, 0]) \
            + v[None, :, None] * (sel[:, None, 2] - sel[:, None, 0])
        out.append(pts.reshape(-1, 3))
    return np.concatenate(out)


@dataclass(frozen=True)
class DistanceBound:
    """The grid.

    Attributes
    ----------
    origin : (3,) float64, the grid's lower corner; voxel : float, its edge
    steps : (nx, ny, nz) int8, capped Chebyshev distance to the nearest marked voxel
    box_lo, box_hi : (3,) float64, the mesh's bounding box
    """

    origin: np.ndarray
    voxel: float
    steps: np.ndarray
    box_lo: np.ndarray
    box_hi: np.ndarray

    @classmethod
    def of(cls, vertices, faces, voxel: float) -> "DistanceBound":
        """The bound for a mesh (vertices (n, 3), faces (m, 3)) at about `voxel` metres (coarsened to fit
        MAX_VOXELS)."""
        vertices = np.asarray(vertices, dtype=np.float64)
        box_lo, box_hi = vertices.min(axis=0), vertices.max(axis=0)
        extent = box_hi - box_lo
        voxel = max(float(voxel), float(np.prod(extent + 1e-12) / MAX_VOXELS) ** (1 / 3), 1e-9)
        while np.prod(np.ceil(extent / voxel) + 5) > MAX_VOXELS:
            voxel *= 1.25
        origin = box_lo - 2 * voxel
        shape = tuple(int(x) for x in np.ceil(extent / voxel) + 5)
        marked = np.zeros(shape, dtype=bool)
        pts = _surface_points(vertices[np.asarray(faces)], 0.5 * voxel)
        idx = np.clip(np.floor((pts - origin) / voxel).astype(np.int64), 0, np.array(shape) - 1)
        marked[idx[:, 0], idx[:, 1], idx[:, 2]] = True
        steps = np.full(shape, CAP, dtype=np.int8)
        steps[marked] = 0
        reached = marked
        for k in range(1, CAP):
            grown = reached.copy()
            for axis in range(3):
                g = grown.copy()
                sl_lo = [slice(None)] * 3
                sl_hi = [slice(None)] * 3
                sl_lo[axis], sl_hi[axis] = slice(1, None), slice(None, -1)
                g[tuple(sl_lo)] |= grown[tuple(sl_hi)]
                g[tuple(sl_hi)] |= grown[tuple(sl_lo)]
                grown = g
            fresh = grown & ~reached
            if not fresh.any():
                break
            steps[fresh] = k
            reached = grown
        return cls(origin, voxel, steps, box_lo, box_hi)

    def bound(self, x):
        """(k,) a lower bound of the distance from points x (k, 3) to the mesh."""
        outside = np.linalg.norm(np.maximum(np.maximum(self.box_lo - x, x - self.box_hi), 0.0), axis=1)
        g = np.floor((x - self.origin) / self.voxel).astype(np.int64)
        inside = np.all((g >= 0) & (g < np.array(self.steps.shape)), axis=1)
        out = outside.copy()
        gi = g[inside]
        grid = np.maximum(self.steps[gi[:, 0], gi[:, 1], gi[:, 2]].astype(np.float64) - 2.0, 0.0) * self.voxel
        out[inside] = np.maximum(grid, outside[inside])
        return out

    def cone_free(self, apex, target, radius, max_steps: int = 64):
        """(q,) how far along each axis the cone from `apex` (q, 3) to the sphere (target (q, 3), radius (q,))
        is proven empty: every point of the cone whose distance along the axis is at most the result lies
        farther than 0 from the mesh (sphere tracing on the bound; 0 when nothing is proven)."""
        axis = target - apex
        length = np.linalg.norm(axis, axis=1)
        unit = axis / np.maximum(length, 1e-300)[:, None]
        with np.errstate(divide="ignore", invalid="ignore"):
            sin_d = np.clip(radius / length, 0.0, 1.0)
            tan_d = sin_d / np.sqrt(np.maximum(1.0 - sin_d * sin_d, 1e-300))
        t = np.zeros(len(apex))
        active = np.flatnonzero(sin_d < 0.999)
        done = np.zeros(len(apex), dtype=bool)
        floor = 0.05 * self.voxel
        for _ in range(max_steps):
            if not len(active):
                break
            ta = t[active]
            reach = self.bound(apex[active] + unit[active] * ta[:, None])
            wide = (ta + reach) * tan_d[active]
            ok = reach > wide
            step = np.sqrt(np.maximum(reach * reach - wide * wide, 0.0))
            ok &= step > floor
            t[active[ok]] = np.minimum(ta[ok] + step[ok], length[active[ok]])
            finished = ok & (t[active] >= length[active])
            done[active[finished]] = True
            active = active[ok & ~finished]
        return t
