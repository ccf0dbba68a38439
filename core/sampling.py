"""Area-uniform, well-spread surface samples with normals and area weights.

Method ("farthest-point"): draw `oversample * count` area-uniform points, then
keep `count` of them by farthest-point selection, which spreads them like a
Poisson-disk set. Every dense point stands for an equal share of the area and
is owned by its nearest kept sample, so a sample's weight estimates its
Voronoi area on the surface and the weights sum to the surface area as a
scanner sees it exactly (up to rounding).

Two-sided faces (`mesh.two_sided`: sheets, both of whose sides are surface)
count twice: once as their front, once as their back (the same triangle with the
negated normal). The dense points are drawn over that doubled surface, and the
selection measures distances within a side only (a point on the back is farther
from every front point than any two points of one side are apart), so each side
gets its own well-spread samples and the count stays the one asked for. The
weights then sum to the one-sided area plus twice the two-sided area. A mesh with
no two-sided face is sampled exactly as if the back did not exist (same draws,
same samples). The selection (`farthest_point_indices`, which also thins the
tripod grid of `candidates`) updates only the dense points within the current
selection radius of each new sample (a uniform grid finds them), which keeps
it near O(dense points) per hundred samples rather than O(dense points) each.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import PlanCancelled, PlanInputError
from .mesh import TargetMesh
from .sparse import run_indices

METHOD = "farthest-point"


@dataclass(frozen=True)
class SurfaceSamples:
    """Samples on the target surface.

    Attributes
    ----------
    points : (s, 3) float64
    normals : (s, 3) float64, unit outward normals: the face's, negated on the back of a two-sided face
    weights : (s,) float64, area each sample stands for; sums to the surface area as a scanner sees it (the
        one-sided area plus twice the two-sided area)
    faces : (s,) int64, the face each sample lies on
    back : (s,) bool or None, samples on the back of a two-sided face (None: all on the front)
    """

    points: np.ndarray
    normals: np.ndarray
    weights: np.ndarray
    faces: np.ndarray
    back: np.ndarray | None = None

    def __len__(self):
        return len(self.points)


def uniform_points(mesh: TargetMesh, count: int, rng: np.random.Generator):
    """Area-uniform random points on the faces (their fronts).

    Returns
    -------
    points : (count, 3) float64
    faces : (count,) int64
    """
    return _draw(mesh, np.arange(len(mesh.faces)), count, rng)


def surface_points(mesh: TargetMesh, count: int, rng: np.random.Generator):
    """Area-uniform random points on the surface as a scanner sees it: two-sided faces on both sides.

    The same draws as `uniform_points` when no face is two-sided.

    Returns
    -------
    points : (count, 3) float64
    faces : (count,) int64
    back : (count,) bool, on the back of a two-sided face
    """
    m = len(mesh.faces)
    slots = np.concatenate([np.arange(m), np.flatnonzero(mesh.two_sided)])   # fronts, then the backs
    slot = _draw(mesh, slots, count, rng, return_slot=True)
    return slot[0], slots[slot[1]], slot[1] >= m


def scanned_area(mesh: TargetMesh) -> float:
    """The surface area as a scanner sees it: the one-sided area plus twice the two-sided area (m^2)."""
    return mesh.area + float(mesh.face_areas[mesh.two_sided].sum())


def _draw(mesh: TargetMesh, slots, count: int, rng: np.random.Generator, return_slot: bool = False):
    """`count` points area-uniform over the faces `slots` (k,) (a face listed twice counts twice).

    Returns points (count, 3) and the face of each (or its position in `slots` with `return_slot`).
    """
    cdf = np.cumsum(mesh.face_areas[slots])
    slot = np.searchsorted(cdf, rng.random(count) * cdf[-1], side="right")
    slot = np.minimum(slot, len(slots) - 1)
    face = slots[slot]
    u, v = rng.random(count), rng.random(count)
    flip = u + v > 1.0
    u[flip], v[flip] = 1.0 - u[flip], 1.0 - v[flip]
    tri = mesh.vertices[mesh.faces[face]]
    points = tri[:, 0] + u[:, None] * (tri[:, 1] - tri[:, 0]) + v[:, None] * (tri[:, 2] - tri[:, 0])
    return (points, slot) if return_slot else (points, face)


def sample_surface(mesh: TargetMesh, count: int, seed: int = 0, oversample: int = 16,
                   should_cancel=None, progress=None) -> SurfaceSamples:
    """Well-spread samples with area weights; deterministic by `seed`.

    Two-sided faces are sampled on both sides (module docstring): `count` samples in
    all, front and back, whose weights sum to `scanned_area(mesh)`, the one-sided area
    plus twice the two-sided area.

    Parameters
    ----------
    mesh : TargetMesh
    count : int, number of samples (> 0)
    seed : int
    oversample : int, dense points drawn per kept sample (more: better spread and weights)
    """
    if isinstance(count, bool) or not isinstance(count, (int, np.integer)) or count <= 0:
        raise PlanInputError(f"samples must be a positive whole number, got {count}")
    rng = np.random.default_rng(seed)
    dense_count = max(count * max(int(oversample), 1), count)
    dense, dense_face, dense_back = surface_points(mesh, dense_count, rng)
    two_sided = bool(dense_back.any())
    area = scanned_area(mesh)

    def step(k):
        if should_cancel is not None and should_cancel():
            raise PlanCancelled("sampling cancelled")
        if progress is not None:
            progress(k / count, f"{k}/{count} samples")

    chosen, owner = farthest_point_indices(dense, count, int(rng.integers(dense_count)),
                                           cell=np.sqrt(area / count), on_step=step,
                                           layer=dense_back if two_sided else None)
    weights = np.bincount(owner, minlength=count) * (area / dense_count)
    face = dense_face[chosen]
    normals = mesh.face_normals[face]
    if not two_sided:
        return SurfaceSamples(points=dense[chosen], normals=normals, weights=weights, faces=face)
    back = dense_back[chosen]
    normals = np.where(back[:, None], -normals, normals)
    return SurfaceSamples(points=dense[chosen], normals=normals, weights=weights, faces=face, back=back)


def farthest_point_indices(points, count: int, start: int, cell: float | None = None, on_step=None, layer=None):
    """Exact farthest-point selection: each pick is the point farthest from all picked before it.

    Ties go to the lowest index (``np.argmax``); the result is fixed by the inputs alone.
    With `layer`, points of different layers are farther apart than any two of one layer
    (their distance is measured with twice the points' extent added across): each layer
    is spread on its own, picks going to whichever layer has the farthest point.

    Parameters
    ----------
    points : (n, 3) float64
    count : int, points to pick, 1 <= count <= n
    start : int, index of the first pick
    cell : float or None, when given, points are bucketed in cubic cells of this side and each pick
        measures only the cells within the current selection radius (same picks; near O(n) per
        hundred picks instead of O(n) each on a dense set; about the expected final spacing is good)
    on_step : callable(k) or None, called after pick k for k = 0, 32, 64, ... (cancel, progress)
    layer : (n,) int or bool or None, the layer of each point (the sides of a two-sided surface)

    Returns
    -------
    indices : (count,) int64, the picks in selection order
    owner : (n,) int64, for each point the position in `indices` of its nearest pick (earliest on ties)
    """
    points = np.asarray(points, dtype=np.float64)
    n = len(points)
    grid = None if cell is None else _Grid(points, cell)
    everything = np.arange(n)
    nearest = np.full(n, np.inf)
    owner = np.zeros(n, dtype=np.int64)
    indices = np.empty(count, dtype=np.int64)
    current = int(start)
    radius2 = np.inf
    if layer is not None:
        layer = np.asarray(layer)
        span = float(np.linalg.norm(points.max(axis=0) - points.min(axis=0))) if n else 0.0
        apart = 4.0 * span * span + np.finfo(np.float64).tiny      # (2 x extent)^2: beyond any in-layer distance
    for k in range(count):
        indices[k] = current
        idx = everything if grid is None else grid.within(points[current], np.sqrt(radius2))
        diff = points[idx] - points[current]
        d2 = np.einsum("ij,ij->i", diff, diff)
        if layer is not None:
            d2 = d2 + apart * (layer[idx] != layer[current])
        closer = d2 < nearest[idx]
        nearest[idx[closer]] = d2[closer]
        owner[idx[closer]] = k
        current = int(np.argmax(nearest))
        radius2 = nearest[current]
        if on_step is not None and k % 32 == 0:
            on_step(k)
    return indices, owner


class _Grid:
    """Dense points bucketed in cubic cells, to list those near a point."""

    def __init__(self, points, cell, guard: int = 0):
        """`guard` empty cells on every side: with 1, the keys of a cell's 26 neighbours never alias."""
        self.cell = max(float(cell), 1e-300)
        self.origin = points.min(axis=0)
        self.guard = int(guard)
        cells = np.floor((points - self.origin) / self.cell).astype(np.int64)
        self.dims = cells.max(axis=0) + 1 + 2 * self.guard
        keys = self.key_of(points)
        self.order = np.argsort(keys, kind="stable")
        self.keys, self.start, self.count = np.unique(keys[self.order], return_index=True, return_counts=True)
        self.all = np.arange(len(points))
        self._offsets = {}

    def key_of(self, points) -> np.ndarray:
        """(n,) int64 the cell key of each point (n, 3)."""
        c = np.floor((np.asarray(points) - self.origin) / self.cell).astype(np.int64) + self.guard
        return (c[..., 0] * self.dims[1] + c[..., 1]) * self.dims[2] + c[..., 2]

    def within(self, centre, radius):
        """Indices of the points in the cells touched by the ball (centre, radius), maybe a few more.

        Keys of out-of-grid neighbour cells may alias other cells; that only adds
        points, which the caller measures exactly anyway.
        """
        reach = int(np.ceil(radius / self.cell)) if np.isfinite(radius) else 1 << 30
        if (2 * reach + 1) ** 3 * 4 > len(self.keys):
            return self.all
        offsets = self._offsets.get(reach)
        if offsets is None:
            r = np.arange(-reach, reach + 1)
            gx, gy, gz = np.meshgrid(r, r, r, indexing="ij")
            offsets = self._offsets[reach] = (gx.ravel() * self.dims[1] + gy.ravel()) * self.dims[2] + gz.ravel()
        keys = self.key_of(centre) + offsets
        pos = np.minimum(np.searchsorted(self.keys, keys), len(self.keys) - 1)
        pos = pos[self.keys[pos] == keys]
        start, count = self.start[pos], self.count[pos]
        return self.order[run_indices(start, count)]


class NeighbourCells(_Grid):
    """Points bucketed in cubic cells of side `radius`, with a guard layer so neighbour keys never alias.

    Attributes (besides `_Grid`'s)
    ------------------------------
    points : (n, 3) float64
    key : (n,) int64 cell of each point
    offsets : (27,) int64 key offsets of a cell's neighbours (itself included)
    """

    def __init__(self, points, radius: float):
        self.points = np.asarray(points, dtype=np.float64)
        super().__init__(self.points, radius, guard=1)
        self.radius = self.cell
        self.key = self.key_of(self.points)
        r = np.arange(-1, 2)
        gx, gy, gz = np.meshgrid(r, r, r, indexing="ij")
        self.offsets = (gx.ravel() * self.dims[1] + gy.ravel()) * self.dims[2] + gz.ravel()

    def _runs(self, want):
        pos = np.minimum(np.searchsorted(self.keys, want), len(self.keys) - 1)
        hit = self.keys[pos] == want
        return hit, pos

    def candidate_pairs(self) -> int:
        """How many (point, point) pairs the 27-cell neighbourhoods hold: the work of `pairs`."""
        want = (self.keys[:, None] + self.offsets[None, :]).ravel()
        hit, pos = self._runs(want)
        near = np.where(hit, self.count[pos], 0).reshape(len(self.keys), -1).sum(axis=1)
        return int((self.count * near).sum())

    def pairs(self, chunk: int = 4096):
        """Every pair closer than `radius`, in blocks: yields (i (k,), j (k,)) int64, i == j included."""
        r2 = self.radius ** 2
        n = len(self.points)
        for s in range(0, n, chunk):
            mine = np.arange(s, min(s + chunk, n))
            want = (self.key[mine][:, None] + self.offsets[None, :]).ravel()
            owner = np.repeat(mine, len(self.offsets))
            hit, pos = self._runs(want)
            owner, pos = owner[hit], pos[hit]
            start, count = self.start[pos], self.count[pos]
            shift = np.repeat(start - (np.cumsum(count) - count), count)
            j = self.order[np.arange(len(shift)) + shift]
            i = np.repeat(owner, count)
            d = self.points[i] - self.points[j]
            near = np.einsum("ij,ij->i", d, d) <= r2
            yield i[near], j[near]
