"""Point-to-plane ICP between simulated scans: whether a plan's registration edges really register.

`register_edges(clouds, edges, ...)` registers, for every registration edge (a, b) of a plan, scan b (the
source) to scan a (the target) from the true pose perturbed by a seeded rigid motion, and reports how close
ICP comes back to the truth. The simulated scans are in world coordinates, so the true pose is the identity.

The ICP (`icp`): Gauss-Newton on the point-to-plane residuals ``r = (R p + t - q) . n`` linearised in a small
rotation ``w`` about the correspondences' centroid ``c`` and a translation ``tau``: the Jacobian row of a pair
is ``[((p - c) x n) / rho, n]``, rotation columns scaled by the overlap's radius ``rho`` (the RMS distance from
``c``) so that both halves are in metres of surface motion and nothing depends on the units. Correspondences
are nearest neighbours within a maximum distance that shrinks as the fit improves (three times the median
point distance, never below three point spacings of the target), with compatible normals (at most 60 degrees
apart) and at most two of the level's spacings apart along the target's tangent plane (no pulls from beyond a
scan's border); residuals weighted by Huber's function at 1.345 robust standard deviations; each step at most
the search distance long (a trust region). Far apart the clouds are averaged in voxels of at most a quarter
of the search distance (a pyramid: the coarse levels pull the scans together, the last runs on the target's
own points), and at most `max_source_points` source points take part per iteration.

Conditioning (Gelfand et al., "Geometrically stable sampling for the ICP algorithm", 3DIM 2003): the 6 x 6
normal matrix ``H = (1/N) sum J^T J`` of the inlier pairs at the solution, in the scaled units above, whose
translation block has trace 1 (unit normals) and rotation block trace at most 1. An eigenvalue near 0 is a
motion the overlap does not resist: a plane lets the scans slide in it and turn about its normal, a cylinder
slide along its axis and turn about it. Eigenvalues below `min_eigenvalue` give the free motions
(`weak_motions`), reported in words (`describe_motions`): "slides along x", "slides in the plane normal to z",
"turns about (a) through (p)".

Nearest neighbours: scipy's cKDTree when scipy imports (`kdtree_status`), else a voxel grid in numpy
(`GridNeighbours`, exact as well: both give the same pairs). When Open3D imports (`open3d_status`) its
``registration_icp`` (point-to-plane, Tukey loss) runs the iterations on the same pyramid instead; the errors,
the residual and the conditioning are computed here in either case.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import PlanCancelled, PlanInputError
from .registration import connected_roots
from .sampling import NeighbourCells

# Correspondences are kept within this many target point spacings at the finest level.
SPACINGS = 3.0
# Source and target normals of a correspondence at most this far apart (degrees).
NORMAL_ANGLE = 60.0
# Correspondences at most this many of the level's point spacings apart along the target's tangent plane.
TANGENTIAL = 2.0
# Voxels of a pyramid level are at most this fraction of the search distance (enough points for a fit).
LEVEL_RATIO = 4.0
# Huber's constant, in robust standard deviations (1.4826 x the median absolute residual).
HUBER = 1.345
# The start's translation when none is given: this fraction of the overlap's RMS radius, at most
# AUTO_TRANSLATION metres (a few centimetres for a room, a few millimetres for a 15 cm object: ICP's reach
# scales with the overlap, so the same start relative to it tests objects of every size alike).
AUTO_FRACTION = 0.2
AUTO_TRANSLATION = 0.02
# Fewest correspondences an ICP step or an overlap needs (6 unknowns; a few hundred give a stable fit).
MIN_PAIRS = 50
# Candidate pairs per block of a grid query (bounds its memory: ~100 bytes a pair).
GRID_PAIRS = 1 << 21

_KDTREE = None
_OPEN3D = None


def kdtree_status():
    """(available, message): whether scipy's cKDTree can be used; detected once."""
    global _KDTREE
    if _KDTREE is None:
        try:
            import scipy
            from scipy.spatial import cKDTree  # noqa: F401
            _KDTREE = (True, f"scipy {scipy.__version__} cKDTree")
        except Exception as exc:  # ImportError, or a broken binary
            _KDTREE = (False, f"nearest neighbours by a numpy voxel grid (scipy is not installed: "
                              f"{exc.__class__.__name__}: {exc})")
    return _KDTREE


def open3d_status():
    """(available, message): whether Open3D's registration_icp can be used; detected once."""
    global _OPEN3D
    if _OPEN3D is None:
        try:
            import open3d
            open3d.pipelines.registration.registration_icp  # noqa: B018  (the API used here)
            _OPEN3D = (True, f"Open3D {open3d.__version__} registration_icp (point-to-plane)")
        except Exception as exc:
            _OPEN3D = (False, f"Open3D is not installed ({exc.__class__.__name__}: {exc})")
    return _OPEN3D


# ---------------------------------------------------------------------------------------------------------------
# Nearest neighbours

class GridNeighbours:
    """Exact nearest neighbours in numpy: the points bucketed in cubic cells of the query radius
    (`core.sampling.NeighbourCells`), a query looking at its cell's 27 neighbours.

    Parameters
    ----------
    points : (n, 3) float64
    """

    name = "grid"

    def __init__(self, points):
        self.points = np.asarray(points, dtype=np.float64)
        self._cells = None

    def _grid(self, radius):
        # A grid serves radii from 0.7 of its cell up to the cell: fewer rebuilds as the radius shrinks.
        if self._cells is None or not 0.7 * self._cells.radius <= radius <= self._cells.radius:
            self._cells = NeighbourCells(self.points, radius)
        return self._cells

    def _pairs(self, queries, radius):
        """Candidate (query, point) pairs within `radius`, in blocks: yields (i (k,), j (k,), d2 (k,)),
        grouped by query in increasing order."""
        cells = self._grid(radius)
        c = np.floor((queries - cells.origin) / cells.cell).astype(np.int64) + cells.guard
        # A query more than a cell outside the grid has no point within the radius.
        inside = np.flatnonzero(np.all((c >= 0) & (c < cells.dims), axis=1))
        keys = (c[inside, 0] * cells.dims[1] + c[inside, 1]) * cells.dims[2] + c[inside, 2]
        want = keys[:, None] + cells.offsets[None, :]
        pos = np.minimum(np.searchsorted(cells.keys, want), len(cells.keys) - 1)
        hit = cells.keys[pos] == want
        count = np.where(hit, cells.count[pos], 0)
        cumulative = np.cumsum(count.sum(axis=1))
        r2 = radius * radius
        lo = 0
        while lo < len(inside):                 # blocks of whole queries, about GRID_PAIRS pairs each
            done = int(cumulative[lo - 1]) if lo else 0
            hi = max(lo + 1, int(np.searchsorted(cumulative, done + GRID_PAIRS, side="right")))
            h, p, k = hit[lo:hi], pos[lo:hi], count[lo:hi]
            owner = np.repeat(inside[lo:hi], h.sum(axis=1))
            start, cnt = cells.start[p[h]], k[h]
            shift = np.repeat(start - (np.cumsum(cnt) - cnt), cnt)
            j = cells.order[np.arange(len(shift)) + shift]
            i = np.repeat(owner, cnt)
            d = queries[i] - self.points[j]
            d2 = np.einsum("ij,ij->i", d, d)
            near = d2 <= r2
            yield i[near], j[near], d2[near]
            lo = hi

    def nearest(self, queries, radius):
        """The nearest point of each query within `radius`: distance (q,) (inf: none), index (q,) (-1: none);
        among equally near points the lowest index."""
        queries = np.asarray(queries, dtype=np.float64)
        dist = np.full(len(queries), np.inf)
        index = np.full(len(queries), -1, dtype=np.int64)
        if len(self.points) == 0 or len(queries) == 0:
            return dist, index
        for i, j, d2 in self._pairs(queries, float(radius)):
            if not len(i):
                continue
            first = np.flatnonzero(np.diff(i, prepend=-1))
            best = np.minimum.reduceat(d2, first)
            group = np.repeat(np.arange(len(first)), np.diff(np.append(first, len(i))))
            pick = np.minimum.reduceat(np.where(d2 == best[group], j, np.iinfo(np.int64).max), first)
            dist[i[first]] = np.sqrt(best)
            index[i[first]] = pick
        return dist, index

    def within(self, queries, radius, k):
        """The k nearest points of each query within `radius`, nearest first: index (q, k) (-1: fewer)."""
        queries = np.asarray(queries, dtype=np.float64)
        out = np.full((len(queries), k), -1, dtype=np.int64)
        if len(self.points) == 0 or len(queries) == 0:
            return out
        for i, j, d2 in self._pairs(queries, float(radius)):
            order = np.lexsort((j, d2, i))
            i, j = i[order], j[order]
            first = np.flatnonzero(np.diff(i, prepend=-1))
            rank = np.arange(len(i)) - np.repeat(first, np.diff(np.append(first, len(i))))
            keep = rank < k
            out[i[keep], rank[keep]] = j[keep]
        return out


class TreeNeighbours:
    """Nearest neighbours by scipy's cKDTree (same interface as `GridNeighbours`)."""

    name = "kdtree"

    def __init__(self, points):
        from scipy.spatial import cKDTree
        self.points = np.asarray(points, dtype=np.float64)
        self._tree = cKDTree(self.points) if len(self.points) else None

    def nearest(self, queries, radius):
        queries = np.asarray(queries, dtype=np.float64)
        if self._tree is None or len(queries) == 0:
            return np.full(len(queries), np.inf), np.full(len(queries), -1, dtype=np.int64)
        dist, index = self._tree.query(queries, k=1, distance_upper_bound=float(radius) * (1 + 1e-12))
        found = index < len(self.points)
        return np.where(found, dist, np.inf), np.where(found, index, -1).astype(np.int64)

    def within(self, queries, radius, k):
        queries = np.asarray(queries, dtype=np.float64)
        if self._tree is None or len(queries) == 0:
            return np.full((len(queries), k), -1, dtype=np.int64)
        _, index = self._tree.query(queries, k=k, distance_upper_bound=float(radius) * (1 + 1e-12))
        index = index.reshape(len(queries), k)
        return np.where(index < len(self.points), index, -1).astype(np.int64)


def neighbour_index(points, engine: str = "auto"):
    """A nearest-neighbour index on `points` (n, 3): 'kdtree' (scipy), 'grid' (numpy), or 'auto' (kdtree when
    scipy imports)."""
    if engine == "auto":
        engine = "kdtree" if kdtree_status()[0] else "grid"
    if engine == "kdtree":
        ok, message = kdtree_status()
        if not ok:
            raise PlanInputError(message)
        return TreeNeighbours(points)
    if engine == "grid":
        return GridNeighbours(points)
    raise PlanInputError(f"unknown nearest-neighbour engine '{engine}' (choose from auto, kdtree, grid)")


def point_spacing(points, index, rng=None, sample: int = 2000) -> float:
    """The median distance from a point to its nearest other point (over at most `sample` seeded points;
    points at the same place, a scan's repeated hits, do not count)."""
    points = np.asarray(points, dtype=np.float64)
    if len(points) < 2:
        return 0.0
    rng = np.random.default_rng(0) if rng is None else rng
    pick = np.sort(rng.choice(len(points), size=min(sample, len(points)), replace=False))
    extent = float(np.linalg.norm(points.max(axis=0) - points.min(axis=0)))
    radius = max(2.0 * extent / math.sqrt(len(points)), 1e-12)   # a surface's spacing, doubled
    nearest = np.full(len(pick), np.inf)
    todo = np.arange(len(pick))
    while len(todo) and radius <= 4 * extent + 1e-12:
        near = index.within(points[pick[todo]], radius, 4)
        d = np.linalg.norm(points[np.maximum(near, 0)] - points[pick[todo]][:, None], axis=2)
        d = np.where((near >= 0) & (d > 0), d, np.inf).min(axis=1)
        found = np.isfinite(d)
        nearest[todo[found]] = d[found]
        todo = todo[~found]
        radius *= 4
    finite = nearest[np.isfinite(nearest)]
    return float(np.median(finite)) if len(finite) else 0.0


def pca_normals(points, viewpoint, index, radius, k: int = 16):
    """Unit normals (n, 3) of a scan from its points: the least principal axis of the k nearest points within
    `radius`, turned towards the scanner at `viewpoint` (3,); NaN where fewer than 3 neighbours."""
    points = np.asarray(points, dtype=np.float64)
    near = index.within(points, radius, k)
    valid = near >= 0
    nb = points[np.where(valid, near, 0)]
    w = valid.astype(np.float64)
    count = w.sum(axis=1)
    mean = np.einsum("nk,nkc->nc", w, nb) / np.maximum(count, 1)[:, None]
    d = (nb - mean[:, None]) * w[..., None]
    cov = np.einsum("nki,nkj->nij", d, d)
    _, vec = np.linalg.eigh(cov)
    normal = vec[:, :, 0]
    flip = np.einsum("ij,ij->i", normal, np.asarray(viewpoint, dtype=np.float64) - points) < 0
    normal[flip] *= -1
    normal[count < 3] = np.nan
    return normal


# ---------------------------------------------------------------------------------------------------------------
# Rigid motions

def rotation_matrix(rotvec) -> np.ndarray:
    """(3, 3) rotation by the vector (3,) (axis times angle in radians; Rodrigues)."""
    w = np.asarray(rotvec, dtype=np.float64)
    theta = float(np.linalg.norm(w))
    if theta < 1e-300:
        return np.eye(3)
    k = w / theta
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(theta) * kx + (1 - math.cos(theta)) * (kx @ kx)


def rotation_angle(rotation) -> float:
    """The angle (radians) of a rotation matrix (3, 3), accurate for small angles as well."""
    r = np.asarray(rotation, dtype=np.float64)
    s = 0.5 * math.sqrt((r[2, 1] - r[1, 2]) ** 2 + (r[0, 2] - r[2, 0]) ** 2 + (r[1, 0] - r[0, 1]) ** 2)
    return math.atan2(s, 0.5 * (np.trace(r) - 1))


def rotation_vector(rotation) -> np.ndarray:
    """The axis times the angle (radians) of a rotation matrix (3, 3) (0 for the identity)."""
    r = np.asarray(rotation, dtype=np.float64)
    skew = 0.5 * np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    s = float(np.linalg.norm(skew))
    angle = rotation_angle(r)
    return skew * (angle / s) if s > 1e-300 else np.zeros(3)


def perturbation(rng, translation: float, rotation_deg: float, centre):
    """A rigid motion (R (3, 3), t (3,)) turning by `rotation_deg` about a random axis through `centre` (3,)
    and moving by `translation` metres in a random direction (directions uniform on the sphere)."""
    axis = rng.normal(size=3)
    move = rng.normal(size=3)
    rot = rotation_matrix(axis / np.linalg.norm(axis) * math.radians(rotation_deg))
    c = np.asarray(centre, dtype=np.float64)
    return rot, c + translation * move / np.linalg.norm(move) - rot @ c


# ---------------------------------------------------------------------------------------------------------------
# Clouds and their pyramids

class Cloud:
    """One scan for registration: its points and unit normals, with a lazily built pyramid of voxel averages
    and their neighbour indices.

    Parameters
    ----------
    points : (n, 3) float64, world coordinates
    normals : (n, 3) float64, unit, turned towards the scanner (rows with NaN are dropped)
    engine : nearest-neighbour engine ('auto', 'kdtree', 'grid')
    """

    def __init__(self, points, normals, engine: str = "auto"):
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        normals = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
        keep = np.all(np.isfinite(normals), axis=1)
        self.points, self.normals = points[keep], normals[keep]
        self.engine = engine
        self._levels = {}
        self._spacing = None

    def __len__(self):
        return len(self.points)

    @classmethod
    def with_pca_normals(cls, points, viewpoint, engine: str = "auto", k: int = 16) -> "Cloud":
        """A cloud whose normals are estimated from its points (`pca_normals` within 3 point spacings)."""
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        index = neighbour_index(points, engine)
        radius = SPACINGS * point_spacing(points, index)
        normals = pca_normals(points, viewpoint, index, radius, k) if radius > 0 else np.full_like(points, np.nan)
        return cls(points, normals, engine)

    @property
    def spacing(self) -> float:
        """The median nearest-neighbour distance of the points."""
        if self._spacing is None:
            self._spacing = point_spacing(self.points, self.level(0)[2])
        return self._spacing

    def level(self, level: int):
        """(points (m, 3), normals (m, 3), index) at pyramid `level`: 0 the points themselves, l > 0 their
        averages in voxels of spacing x 2^l."""
        if level not in self._levels:
            if level == 0:
                p, n = self.points, self.normals
            else:
                p, n = voxel_average(self.points, self.normals, self.spacing * 2.0 ** level)
            self._levels[level] = (p, n, neighbour_index(p, self.engine))
        return self._levels[level]


def voxel_average(points, normals, voxel: float):
    """Points (n, 3) and unit normals (n, 3) averaged in cubic voxels of side `voxel`: (m, 3), (m, 3), in the
    order of the voxels' keys."""
    cell = np.floor((points - points.min(axis=0)) / voxel).astype(np.int64)
    dims = cell.max(axis=0) + 1
    key = (cell[:, 0] * dims[1] + cell[:, 1]) * dims[2] + cell[:, 2]
    _, inverse, count = np.unique(key, return_inverse=True, return_counts=True)
    p = np.stack([np.bincount(inverse, weights=points[:, c]) for c in range(3)], axis=1) / count[:, None]
    n = np.stack([np.bincount(inverse, weights=normals[:, c]) for c in range(3)], axis=1)
    length = np.linalg.norm(n, axis=1)
    keep = length > 1e-9
    return p[keep], n[keep] / length[keep, None]


# ---------------------------------------------------------------------------------------------------------------
# ICP

@dataclass(frozen=True)
class IcpResult:
    """The outcome of `icp`.

    Attributes
    ----------
    rotation : (3, 3), translation : (3,), the source's recovered pose (x -> R x + t)
    iterations : int
    rms : float, RMS point-to-plane residual of the inlier pairs at the solution (m; NaN when none)
    pairs : int, inlier pairs at the solution
    centroid : (3,) their source points' centroid; radius : float, their RMS distance from it (m)
    eigenvalues : (6,) ascending, eigenvectors : (6, 6) columns, of the scaled normal matrix H at the solution
    """

    rotation: np.ndarray
    translation: np.ndarray
    iterations: int
    rms: float
    pairs: int
    centroid: np.ndarray
    radius: float
    eigenvalues: np.ndarray
    eigenvectors: np.ndarray


def _pairs(src_p, src_n, tgt, rotation, translation, max_distance, tangential):
    """Correspondences of the source moved by (R, t): moved points (k, 3), target points and normals (k, 3),
    point distances (k,); nearest within max_distance with normals at most NORMAL_ANGLE apart and at most
    `tangential` apart along the target's tangent plane (a source point beyond the target's border finds its
    nearest on the border, off to the side: such pairs would drag the scans along the surface)."""
    tgt_p, tgt_n, index = tgt
    p = src_p @ rotation.T + translation
    dist, j = index.nearest(p, max_distance)
    ok = np.flatnonzero(j >= 0)
    n = tgt_n[j[ok]]
    d = p[ok] - tgt_p[j[ok]]
    along = np.einsum("ij,ij->i", d, n)
    side = np.einsum("ij,ij->i", d, d) - along * along
    keep = ((np.einsum("ij,ij->i", src_n[ok] @ rotation.T, n) >= math.cos(math.radians(NORMAL_ANGLE)))
            & (side <= tangential * tangential))
    ok = ok[keep]
    return p[ok], tgt_p[j[ok]], tgt_n[j[ok]], dist[ok]


def _normal_matrix(p, q, n, weights=None):
    """The scaled Gauss-Newton system of point-to-plane pairs: H (6, 6), g (6,) (both / the weight sum),
    residuals (k,), centroid (3,), radius."""
    w = np.ones(len(p)) if weights is None else weights
    total = w.sum()
    c = (w[:, None] * p).sum(axis=0) / total
    rho = math.sqrt(float((w * np.einsum("ij,ij->i", p - c, p - c)).sum() / total))
    rho = max(rho, 1e-300)
    r = np.einsum("ij,ij->i", p - q, n)
    jac = np.concatenate([np.cross(p - c, n) / rho, n], axis=1)
    h = (jac * w[:, None]).T @ jac / total
    g = (jac * (w * r)[:, None]).sum(axis=0) / total
    return h, g, r, c, rho


def _level_for(distance, spacing, finest):
    """The pyramid level whose voxels are at most 1 / LEVEL_RATIO of the search distance (0: the points)."""
    if distance <= finest * 1.000001 or spacing <= 0:
        return 0
    return max(0, math.floor(math.log2(distance / (LEVEL_RATIO * spacing))))


def _source_sample(cloud, level, rng, max_points):
    p, n, _ = cloud.level(level)
    if len(p) > max_points:
        keep = np.sort(rng.choice(len(p), size=max_points, replace=False))
        p, n = p[keep], n[keep]
    return p, n


def icp(source: Cloud, target: Cloud, rotation, translation, *, start_distance: float, rng=None,
        max_iterations: int = 100, max_source_points: int = 3000, engine: str = "numpy") -> IcpResult:
    """Register `source` to `target` by point-to-plane ICP from the pose (rotation (3, 3), translation (3,)).

    Parameters
    ----------
    start_distance : the first maximum correspondence distance (m): at least the start's displacement
    rng : numpy Generator drawing the source subsets (seeded: the same input gives the same result)
    max_iterations : Gauss-Newton steps in all (the pyramid's levels included)
    max_source_points : source points per step (a seeded subset of the level's)
    engine : 'numpy' (Gauss-Newton here) or 'open3d' (Open3D's registration_icp on the same pyramid)

    Returns
    -------
    IcpResult
    """
    rng = np.random.default_rng(0) if rng is None else rng
    rot = np.asarray(rotation, dtype=np.float64).copy()
    tr = np.asarray(translation, dtype=np.float64).copy()
    s = target.spacing
    finest = SPACINGS * s
    distance = max(float(start_distance), finest)
    samples = {}

    def sample(level):
        if level not in samples:
            samples[level] = _source_sample(source, level, rng, max_source_points)
        return samples[level]

    if engine == "open3d":
        rot, tr, iterations = _open3d_refine(target, rot, tr, distance, finest, sample, max_iterations)
        distance = finest
    elif engine == "numpy":
        rot, tr, iterations, distance = _numpy_refine(target, rot, tr, distance, finest, sample, max_iterations)
    else:
        raise PlanInputError(f"unknown ICP engine '{engine}' (choose from numpy, open3d)")

    src_p, src_n = sample(0)
    p, q, n, _ = _pairs(src_p, src_n, target.level(0), rot, tr, distance, TANGENTIAL * s)
    if len(p) < 6:
        return IcpResult(rot, tr, iterations, math.nan, len(p), np.full(3, np.nan), math.nan,
                         np.zeros(6), np.eye(6))
    h, _, r, c, rho = _normal_matrix(p, q, n)
    values, vectors = np.linalg.eigh(0.5 * (h + h.T))
    return IcpResult(rot, tr, iterations, float(np.sqrt(np.mean(r * r))), len(p), c, rho,
                     np.maximum(values, 0.0), vectors)


def _numpy_refine(target, rot, tr, distance, finest, sample, max_iterations):
    """Gauss-Newton down the pyramid: (rotation, translation, iterations, final search distance)."""
    s = target.spacing
    tol = 0.01 * s                          # steps below a hundredth of the spacing change nothing that matters
    iterations, stalled, last = 0, 0, np.zeros(6)
    while iterations < max_iterations:
        level = _level_for(distance, s, finest)
        src_p, src_n = sample(level)
        p, q, n, dist = _pairs(src_p, src_n, target.level(level), rot, tr, distance, TANGENTIAL * s * 2.0 ** level)
        if len(p) < MIN_PAIRS:
            break
        r = np.einsum("ij,ij->i", p - q, n)
        scale = max(1.4826 * float(np.median(np.abs(r))), 1e-3 * s)
        a = np.abs(r) / (HUBER * scale)
        h, g, _, c, rho = _normal_matrix(p, q, n, np.where(a <= 1, 1.0, 1.0 / np.maximum(a, 1e-300)))
        step = -np.linalg.solve(h + 1e-6 * np.trace(h) * np.eye(6), g)
        # Trust region: the pairs say nothing of motions beyond the search distance, so a long step along a
        # weak direction is cut to it.
        size = float(np.linalg.norm(step[:3]) + np.linalg.norm(step[3:]))
        if size > distance:
            step *= distance / size
            size = distance
        dr = rotation_matrix(step[:3] / rho)
        rot, tr = dr @ rot, dr @ (tr - c) + c + step[3:]
        iterations += 1
        shrunk = max(finest, min(distance, 3.0 * float(np.median(dist))))
        if level == 0:
            # Done when the steps vanish, or when they keep turning back (pairs flipping between two sets).
            back = float(step @ last) < -0.5 * float(np.linalg.norm(step) * np.linalg.norm(last))
            stalled = stalled + 1 if back else 0
            last = step
            if size < tol or stalled >= 5:
                break
            distance = shrunk
        else:
            # A level that has settled hands over to the next finer one.
            settled = size < tol * 2.0 ** level and shrunk >= distance
            distance = max(finest, distance / 2) if settled else shrunk
    return rot, tr, iterations, distance


def _open3d_refine(target, rot, tr, distance, finest, sample, max_iterations):
    """Open3D's point-to-plane registration_icp down the pyramid (a level per halving of the distance)."""
    import open3d as o3d
    reg = o3d.pipelines.registration
    transform = np.eye(4)
    transform[:3, :3], transform[:3, 3] = rot, tr
    iterations = 0
    while iterations < max_iterations:
        level = _level_for(distance, target.spacing, finest)
        src_p, _ = sample(level)
        tgt_p, tgt_n, _ = target.level(level)
        src, tgt = o3d.geometry.PointCloud(), o3d.geometry.PointCloud()
        src.points = o3d.utility.Vector3dVector(src_p)
        tgt.points = o3d.utility.Vector3dVector(tgt_p)
        tgt.normals = o3d.utility.Vector3dVector(tgt_n)
        steps = min(30 if level == 0 else 10, max_iterations - iterations)
        result = reg.registration_icp(
            src, tgt, distance, transform, reg.TransformationEstimationPointToPlane(reg.TukeyLoss(k=distance / 3)),
            reg.ICPConvergenceCriteria(relative_fitness=1e-9, relative_rmse=1e-9, max_iteration=steps))
        transform = np.asarray(result.transformation)
        iterations += steps
        if level == 0:
            break
        distance = max(finest, distance / 2)
    return transform[:3, :3].copy(), transform[:3, 3].copy(), iterations


# ---------------------------------------------------------------------------------------------------------------
# Unconstrained motions in words

_AXES = ("x", "y", "z")


@dataclass(frozen=True)
class Motion:
    """A rigid motion an overlap does not resist.

    Attributes
    ----------
    kind : 'slide' (a translation) or 'turn' (a rotation about an axis, maybe sliding along it)
    direction : (3,) unit: the slide's direction (for a slide in a plane: the plane's normal); the turn's axis
    dims : int, for a slide the dimensions of the free translations (1 a line, 2 a plane, 3 every direction)
    point : (3,) a point on the turn's axis (None for a slide)
    pitch : float, metres the turn slides along its axis per radian (0 for a pure turn)
    """

    kind: str
    direction: np.ndarray
    dims: int = 1
    point: np.ndarray | None = None
    pitch: float = 0.0


def weak_motions(eigenvalues, eigenvectors, centroid, radius, threshold) -> list:
    """The motions of the eigenvalues (6,) below `threshold`, from their eigenvectors (6, 6) (columns, scaled
    coordinates: rotation x radius, then translation) about `centroid` (3,).

    The weak eigenvectors span the free motions; those with (almost) no rotation are the free translations
    (one `Motion` for all of them: a line, a plane or every direction), each other one is a turn: a twist
    (w, tau) turns about w through c + w x tau / |w|^2 and slides (w . tau) / |w|^2 along it a radian.
    """
    weak = np.asarray(eigenvalues) < threshold
    k = int(weak.sum())
    if k == 0:
        return []
    basis = np.asarray(eigenvectors)[:, weak]
    _, sv, wt = np.linalg.svd(basis[:3], full_matrices=True)
    sv = np.concatenate([sv, np.zeros(k - len(sv))])
    pure = sv < 0.3                                    # combinations with (almost) no rotation
    slides = basis[3:] @ wt[pure].T
    motions = []
    if slides.shape[1] == 1:
        motions.append(Motion("slide", slides[:, 0] / np.linalg.norm(slides[:, 0]), 1))
    elif slides.shape[1] == 2:
        normal = np.cross(slides[:, 0], slides[:, 1])
        motions.append(Motion("slide", normal / np.linalg.norm(normal), 2))
    elif slides.shape[1] >= 3:
        motions.append(Motion("slide", np.zeros(3), 3))
    c = np.asarray(centroid, dtype=np.float64)
    for v in (basis @ wt[~pure].T).T:
        w, tau = v[:3] / radius, v[3:]
        w2 = float(w @ w)
        motions.append(Motion("turn", w / math.sqrt(w2), point=c + np.cross(w, tau) / w2, pitch=float(w @ tau) / w2))
    return motions


def _direction(v) -> str:
    """An axis name when within 5 degrees of one (the sign does not matter), else the unit vector."""
    k = int(np.argmax(np.abs(v)))
    if abs(v[k]) >= math.cos(math.radians(5)):
        return _AXES[k]
    v = v if v[k] > 0 else -v
    return "(" + ", ".join(f"{x:.2f}" for x in v) + ")"


def describe_motions(motions, radius) -> str | None:
    """Motions (`weak_motions`) in words: "slides along x", "slides in the plane normal to z", "slides in every
    direction", "turns about z through (0.1000, 0.0000, 0.5000)" (metres), with "sliding 2.1 mm a degree" when
    the turn's pitch exceeds a tenth of the overlap's `radius` a radian; None when there are none."""
    words = []
    for m in motions:
        if m.kind == "slide" and m.dims == 1:
            words.append(f"slides along {_direction(m.direction)}")
        elif m.kind == "slide" and m.dims == 2:
            words.append(f"slides in the plane normal to {_direction(m.direction)}")
        elif m.kind == "slide":
            words.append("slides in every direction")
        else:
            point = ", ".join(f"{round(float(x), 4) + 0.0:.4f}" for x in m.point)        # + 0.0: no "-0.0000"
            text = f"turns about {_direction(m.direction)} through ({point})"
            if abs(m.pitch) > 0.1 * radius:
                text += f" sliding {abs(m.pitch) * math.radians(1) * 1000:.3g} mm a degree"
            words.append(text)
    return "; ".join(words) or None


# ---------------------------------------------------------------------------------------------------------------
# A plan's registration edges

@dataclass(frozen=True)
class RegistrationSettings:
    """How `register_edges` perturbs, registers and judges.

    Attributes
    ----------
    translation : float or None, the start's displacement of the overlap's centroid (m); None: `start_translation`
        (AUTO_FRACTION of the overlap's radius, at most AUTO_TRANSLATION)
    rotation_deg : float, the start's rotation about it (degrees)
    max_translation_error, max_rotation_error_deg : an edge converges when ICP ends within both of the truth
    min_eigenvalue : a scaled normal-matrix eigenvalue below it is an unconstrained motion
    seed : int, the perturbations' and source subsets' seed (each edge draws from (seed, a, b))
    max_iterations, max_source_points : as `icp`
    normals : 'faces' (the fine mesh faces the simulated rays hit) or 'points' (`pca_normals` of each scan)
    neighbours : 'auto', 'kdtree' or 'grid'; engine : 'auto' (Open3D when installed), 'numpy' or 'open3d'
    """

    translation: float | None = None
    rotation_deg: float = 2.0
    max_translation_error: float = 0.001
    max_rotation_error_deg: float = 0.1
    min_eigenvalue: float = 1e-3
    seed: int = 0
    max_iterations: int = 100
    max_source_points: int = 3000
    normals: str = "faces"
    neighbours: str = "auto"
    engine: str = "auto"

    def validated(self) -> "RegistrationSettings":
        """The settings, or PlanInputError naming the first bad one."""
        for name in ("translation", "rotation_deg"):
            x = getattr(self, name)
            if x is not None and not (math.isfinite(x) and x >= 0):
                raise PlanInputError(f"the perturbation's {name.replace('_deg', '')} must be a number >= 0, "
                                     f"got {x:g}")
        if self.rotation_deg > 90:
            raise PlanInputError(f"the perturbation's rotation must be at most 90 degrees, got {self.rotation_deg:g}")
        for name in ("max_translation_error", "max_rotation_error_deg", "min_eigenvalue"):
            x = getattr(self, name)
            if not (math.isfinite(x) and x > 0):
                raise PlanInputError(f"{name.replace('_deg', '').replace('_', ' ')} must be a positive number, "
                                     f"got {x:g}")
        for name in ("max_iterations", "max_source_points"):
            x = getattr(self, name)
            if isinstance(x, bool) or not isinstance(x, (int, np.integer)) or x < 1:
                raise PlanInputError(f"{name.replace('_', ' ')} must be a whole number >= 1, got {x}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
            raise PlanInputError(f"seed must be a whole number >= 0, got {self.seed}")
        if self.normals not in ("faces", "points"):
            raise PlanInputError(f"unknown normals '{self.normals}' (choose from faces, points)")
        if self.neighbours not in ("auto", "kdtree", "grid"):
            raise PlanInputError(f"unknown nearest-neighbour engine '{self.neighbours}' "
                                 "(choose from auto, kdtree, grid)")
        if self.engine not in ("auto", "numpy", "open3d"):
            raise PlanInputError(f"unknown ICP engine '{self.engine}' (choose from auto, numpy, open3d)")
        return self

    def icp_engine(self) -> str:
        if self.engine == "auto":
            return "open3d" if open3d_status()[0] else "numpy"
        if self.engine == "open3d" and not open3d_status()[0]:
            raise PlanInputError(open3d_status()[1])
        return self.engine

    def neighbour_engine(self) -> str:
        if self.neighbours == "auto":
            return "kdtree" if kdtree_status()[0] else "grid"
        return self.neighbours


def perturbation_rule(settings: RegistrationSettings) -> str:
    """How each edge's start is drawn, in words."""
    move = (f"{AUTO_FRACTION:g} x the overlap's RMS radius, at most {AUTO_TRANSLATION * 1000:g} mm"
            if settings.translation is None else f"{settings.translation * 1000:g} mm")
    return (f"the true pose turned by {settings.rotation_deg:g} degrees about a random axis through the overlap's "
            f"centroid and moved by {move} in a random direction (numpy Generator seeded by [seed, a, b])")


def engine_text(settings: RegistrationSettings) -> str:
    """Which engine runs the iterations and which finds the neighbours, in words."""
    if settings.icp_engine() == "open3d":
        return open3d_status()[1]
    if settings.neighbour_engine() == "kdtree":
        return f"numpy point-to-plane Gauss-Newton, {kdtree_status()[1]} neighbours"
    return "numpy point-to-plane Gauss-Newton, numpy voxel-grid neighbours"


def overlap(source: Cloud, target: Cloud):
    """The source points with a target point within SPACINGS target spacings and normals at most
    NORMAL_ANGLE apart, at the true pose: their count and (k, 3) points."""
    if not len(source) or len(target) < 2:
        return 0, np.zeros((0, 3))
    p, _, _, _ = _pairs(source.points, source.normals, target.level(0), np.eye(3), np.zeros(3),
                        SPACINGS * target.spacing, TANGENTIAL * target.spacing)
    return len(p), p


def error_along_weakest(result: IcpResult):
    """How much of the pose error lies along the overlap's weakest motion, and that motion in words.

    The error (the recovered pose against the identity) as a twist about the pairs' centroid, in the normal
    matrix's scaled coordinates (rotation x radius, translation), projected on its eigenvectors: the share
    (in [0, 1]) of its squared length on the smallest eigenvalue's.
    """
    c, rho = result.centroid, result.radius
    twist = np.concatenate([rotation_vector(result.rotation) * rho,
                            result.rotation @ c + result.translation - c])
    along = result.eigenvectors.T @ twist
    total = float(along @ along)
    share = float(along[0] ** 2 / total) if total > 0 else 0.0
    weakest = weak_motions(result.eigenvalues, result.eigenvectors, c, rho, np.nextafter(result.eigenvalues[0], 1.0))
    return share, describe_motions(weakest, rho)


def start_translation(settings, radius) -> float:
    """The start's displacement (m) for an overlap of RMS `radius`: the settings' own, or AUTO_FRACTION of
    the radius, at most AUTO_TRANSLATION."""
    if settings.translation is not None:
        return float(settings.translation)
    return min(AUTO_TRANSLATION, AUTO_FRACTION * float(radius))


def register_edge(source: Cloud, target: Cloud, settings: RegistrationSettings, rng) -> dict:
    """Register `source` to `target` from the truth perturbed by `settings` (about the overlap's centroid).

    Returns the edge's report: converged, translation_error (m, of the overlap's centroid), rotation_error_deg,
    rms (m), iterations, overlap_points, start_translation (m), min_eigenvalue, eigenvalues, unconstrained
    (words or None), reason (why it failed or is weak, or None); a failed edge also error_along_weakest and
    weakest_motion (`error_along_weakest`). Without an overlap ICP does not run: the errors are the start's.
    """
    count, points = overlap(source, target) if target.spacing > 0 else (0, np.zeros((0, 3)))
    centre = points.mean(axis=0) if count else np.zeros(3)
    radius = math.sqrt(float(np.mean(np.einsum("ij,ij->i", points - centre, points - centre)))) if count else 0.0
    move = start_translation(settings, radius)
    report = {"converged": False, "translation_error": move, "rotation_error_deg": float(settings.rotation_deg),
              "rms": None, "iterations": 0, "overlap_points": int(count), "start_translation": move,
              "min_eigenvalue": None, "eigenvalues": None, "unconstrained": None}
    if count < MIN_PAIRS:
        report["reason"] = (f"no overlap: {count} points of one scan within {SPACINGS:g} point spacings of the "
                            f"other (at least {MIN_PAIRS} needed)")
        return report
    rot0, tr0 = perturbation(rng, move, settings.rotation_deg, centre)
    reach = float(np.sqrt(np.max(np.einsum("ij,ij->i", points - centre, points - centre))))
    start = move + math.radians(settings.rotation_deg) * reach
    result = icp(source, target, rot0, tr0, start_distance=start + SPACINGS * target.spacing, rng=rng,
                 max_iterations=settings.max_iterations, max_source_points=settings.max_source_points,
                 engine=settings.icp_engine())
    t_err = float(np.linalg.norm(result.rotation @ centre + result.translation - centre))
    r_err = math.degrees(rotation_angle(result.rotation))
    converged = t_err <= settings.max_translation_error and r_err <= settings.max_rotation_error_deg
    if result.pairs >= 6:
        words = describe_motions(weak_motions(result.eigenvalues, result.eigenvectors, result.centroid,
                                              result.radius, settings.min_eigenvalue), result.radius)
        report.update(min_eigenvalue=float(result.eigenvalues[0]),
                      eigenvalues=[float(x) for x in result.eigenvalues], unconstrained=words,
                      rms=float(result.rms))
    report.update(converged=bool(converged), translation_error=t_err, rotation_error_deg=r_err,
                  iterations=int(result.iterations))
    reasons = []
    if not converged:
        reasons.append(f"ended {t_err * 1000:.3g} mm and {r_err:.3g} degrees from the true pose (within "
                       f"{settings.max_translation_error * 1000:g} mm and {settings.max_rotation_error_deg:g} "
                       "degrees needed)")
        if result.pairs >= 6:
            share, words = error_along_weakest(result)
            report.update(error_along_weakest=share, weakest_motion=words)
            if not report["unconstrained"]:
                reasons.append(f"{100 * share:.0f}% of the error along the overlap's weakest motion, {words} "
                               f"(eigenvalue {result.eigenvalues[0]:.2g})")
    if report["unconstrained"]:
        reasons.append(f"unconstrained: {report['unconstrained']} (smallest eigenvalue "
                       f"{report['min_eigenvalue']:.2g} < {settings.min_eigenvalue:g})")
    if result.pairs < 6:
        reasons.append("ICP lost its correspondences")
    report["reason"] = "; ".join(reasons) or None
    return report


def register_edges(clouds, edges, names, settings: RegistrationSettings, progress=None, should_cancel=None):
    """Register every edge of a plan and summarise.

    Parameters
    ----------
    clouds : list of Cloud, one per view (in view id order)
    edges : list of (a, b) view ids, a < b: scan b registered to scan a
    names : list of str, the views' names
    settings : RegistrationSettings (validated)
    progress : callable(fraction, text) or None; should_cancel : callable() -> bool or None

    Returns
    -------
    dict, the verification block's `registration` sub-block
    """
    settings = settings.validated()
    reports = []
    for e, (a, b) in enumerate(edges):
        if should_cancel is not None and should_cancel():
            raise PlanCancelled()
        if progress is not None:
            progress(e / max(len(edges), 1), f"registering: edge {e + 1}/{len(edges)}")
        rng = np.random.default_rng([settings.seed, int(a), int(b)])
        reports.append({"views": [int(a), int(b)], **register_edge(clouds[b], clouds[a], settings, rng)})
    if progress is not None:
        progress(1.0, "registering: done")
    good = [r["views"] for r in reports if r["converged"] and not r["unconstrained"]]
    roots = connected_roots(len(clouds), [g[0] for g in good], [g[1] for g in good])
    weak = sorted({v for r in reports if r["unconstrained"] for v in r["views"]})
    return {
        "engine": engine_text(settings),
        "method": ("point-to-plane ICP (" + ("Open3D's iterations, Tukey loss" if settings.icp_engine() == "open3d"
                                             else "Gauss-Newton, Huber weights, trust region")
                   + ", shrinking correspondence distance, voxel pyramid) of each edge's second scan to its first"),
        "normals": settings.normals,
        "perturbation": {"translation": "auto" if settings.translation is None else float(settings.translation),
                         "rotation_deg": float(settings.rotation_deg), "seed": int(settings.seed),
                         "rule": perturbation_rule(settings)},
        "thresholds": {"translation": float(settings.max_translation_error),
                       "rotation_deg": float(settings.max_rotation_error_deg),
                       "min_eigenvalue": float(settings.min_eigenvalue)},
        "edges": reports,
        "converged": sum(r["converged"] for r in reports),
        "total": len(reports),
        "unconstrained": sum(bool(r["unconstrained"]) for r in reports),
        "unconstrained_scans": [names[v] for v in weak],
        "connected": bool(len(clouds) <= 1 or np.all(roots == roots[0])),
    }
