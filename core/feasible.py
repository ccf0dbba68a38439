"""The feasible view volume of a levelled tripod scanner: Low & Lastra's feasible view octree.

A position is *feasible* (a tripod may stand there, Low & Lastra's positioning
constraints) when all of these hold:

- **free space**: not inside solid geometry (`candidates.classify_points`: most
  probe rays meet back faces); when the target encloses space (a room, a floor
  of rooms) also inside it (at least half the probe rays meet front faces);
  around an object, outside the object's footprint (its bounding box seen from
  above: the tripod stands on the ground beside it);
- **tripod height**: the height above the floor below lies in [h_min, h_max].
  The floor is the first surface straight down, so rooms with different floor
  levels each get their own; a downward-facing surface there means the point is
  under solid (infeasible); where nothing lies below, and always around an
  object (whose ground is not modelled), the floor is the target's lowest point.
  The tripod's three feet, FOOT_RADIUS (0.5 m) around, must stand on that floor
  too (within FOOT_STEP, 0.1 m: a ramp, a threshold): a table top, a crate or a
  cabinet is no floor, a platform or a raised floor as wide as the tripod is;
- **clearance**: no surface of the target within `clearance`;
- **scan area and keep-out volumes**: inside the scan area when one is given,
  outside every keep-out volume. Each is a closed mesh (or open at the bottom
  only, as furniture without a base), tested by the parity of crossings along
  three steep upward rays; a flat horizontal mesh (a plane drawn on the floor)
  is the region's vertical prism. They only place tripods: they are not
  surfaces to scan and do not block the scanner's rays.

The octree (`FeasibleSpace.octree`) covers the search domain (the target's
bounding box, or the scan area's, at the heights tripods can reach) with cubic
cells and splits a cell while it is partly feasible, down to a minimum size;
cells wholly infeasible are dropped, cells wholly feasible are leaves. A cell's
status comes from bounds: its centre's distance d to the target against its
half-diagonal r (d + r < clearance: every point too close; d - r >= clearance:
every point clear, and no surface crosses the cell, so its points share the
centre's solid / free class and, the cell crossing no keep-out or scan-area
surface, the centre's inside / outside); its floor sampled by 3 x 3 rays down
from its bottom face (a cell is dropped on sampled floors only once it is at
most DECIDE_SIZE leaves wide, so a raised floor between the samples is not
missed). Each cell keeps the triangles within clearance + r of its centre,
filtered from its parent's, so only nearby triangles are measured. The enclosure
rule (a probe-ray share, not a bound) and the tripod's feet are tested at each
position drawn.

Tripod positions (`FeasibleSpace.positions`) are drawn from the leaves: in each
column of leaf-sized cells and over each floor, the feasible point nearest the
preferred height (the middle of [h_min, h_max]: a surveyor's standard setup,
1.5 m by default, the height tripod-grid used before) above the floor, every
rule tested exactly; under a low ceiling, a beam or beside a keep-out the
nearest feasible height in the range. `FeasibleSpace.contains` is the same test
for any points.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .candidates import _PROBE_DIRECTIONS, classify_points
from .errors import PlanCancelled, PlanInputError
from .geometry import point_triangle_distance
from .mesh import TargetMesh
from .raycast import NumpyRayCaster, make_caster

DEFAULT_HEIGHTS = (1.2, 1.8)       # metres above the floor: a surveying tripod's range with a scanner on it
MIN_CLEARANCE = 0.2                # metres: the default clearance is the sensor's minimum range, at least this
COLUMNS_PER_CANDIDATE = 4          # leaf columns drawn per requested candidate before spreading them
DECIDE_SIZE = 4                    # cells at most this many leaf sizes wide may be dropped on sampled floors
MAX_LEVELS = 14
FLOOR_SAMPLES = 3                  # floor rays per side of a cell's bottom face (3 x 3)
HEIGHT_TOLERANCE = 1e-6            # metres
PAIR_CHUNK = 1 << 16               # point-triangle pairs measured at once (~25 MB of temporaries)
RAY_CHUNK = 1 << 16                # rays cast at once (a backend keeps a few hundred bytes a ray)
LADDER = 8                         # heights tried across a partly feasible leaf
EXACT_VOLUME_FACES = 512           # keep-out and scan-area meshes up to this size are ray cast in float64
DOWN = np.array([0.0, 0.0, -1.0])
FOOT_RADIUS = 0.5                  # metres: a tripod's feet spread about a metre across ...
FOOT_STEP = 0.1                    # ... and stand within this of the floor under its centre
_FEET = FOOT_RADIUS * np.array([[math.cos(a), math.sin(a)] for a in (math.pi / 2, 7 * math.pi / 6, 11 * math.pi / 6)])
# Steep upward rays, none along an axis: a volume open at the bottom (a sofa without a base) still counts once.
_PARITY_DIRECTIONS = np.array([[0.1234, 0.0567, 1.0], [-0.0871, 0.1109, 1.0], [0.0437, -0.1313, 1.0]])
_PARITY_DIRECTIONS /= np.linalg.norm(_PARITY_DIRECTIONS, axis=1)[:, None]
_EMPTY, _FULL, _PARTIAL = 0, 1, 2


def default_clearance(sensor) -> float:
    """The clearance used when none is given: the sensor's minimum range, at least MIN_CLEARANCE metres."""
    return max(float(sensor.range[0]), MIN_CLEARANCE)


def check_heights(heights) -> tuple:
    """(h_min, h_max) as floats; PlanInputError unless two finite numbers with 0 <= h_min <= h_max."""
    try:
        a, b = (float(h) for h in heights)
    except (TypeError, ValueError):
        raise PlanInputError(f"tripod heights must be two numbers MIN MAX in metres, got {heights!r}") from None
    if not (math.isfinite(a) and math.isfinite(b)):
        raise PlanInputError(f"tripod heights must be finite, got {a:g} {b:g}")
    if a < 0:
        raise PlanInputError(f"tripod heights must be >= 0 m, got h_min {a:g} m")
    if a > b:
        raise PlanInputError(f"tripod heights: h_min {a:g} m is above h_max {b:g} m")
    return a, b


def check_clearance(clearance):
    """The clearance as a float (None stays None: the sensor's default); PlanInputError unless finite and >= 0."""
    if clearance is None:
        return None
    try:
        c = float(clearance)
    except (TypeError, ValueError):
        raise PlanInputError(f"clearance must be a number of metres, got {clearance!r}") from None
    if not (math.isfinite(c) and c >= 0):
        raise PlanInputError(f"clearance must be a finite number >= 0 m, got {c:g}")
    return c


def check_volumes(keep_out, scan_area) -> tuple:
    """keep_out as a tuple of TargetMesh; PlanInputError when it or `scan_area` (None or a TargetMesh) is not."""
    if keep_out is None:
        keep_out = ()
    if isinstance(keep_out, TargetMesh):
        keep_out = (keep_out,)
    keep_out = tuple(keep_out)
    for i, m in enumerate(keep_out):
        if not isinstance(m, TargetMesh):
            raise PlanInputError(f"keep-out volume {i} must be a mesh, got {type(m).__name__}")
    if scan_area is not None and not isinstance(scan_area, TargetMesh):
        raise PlanInputError(f"the scan area must be a mesh, got {type(scan_area).__name__}")
    return keep_out


def _metres(x) -> str:
    return f"{x:.3g}"


def _box_text(lo, hi) -> str:
    e = np.asarray(hi) - np.asarray(lo)
    return " x ".join(_metres(float(v)) for v in e) + " m"


def _near_pairs(points, reach, tri_lo, tri_hi, chunk: int = 1 << 20):
    """Every (point, triangle) whose triangle's bounding box lies within `reach` of the point.

    Parameters
    ----------
    points : (n, 3) float64
    reach : float or (n,) float64
    tri_lo, tri_hi : (m, 3) float64, the triangles' bounding boxes

    Returns
    -------
    point, triangle : (p,) int64 each; a superset of the pairs closer than `reach`
    """
    n, m = len(points), len(tri_lo)
    reach = np.broadcast_to(np.asarray(reach, dtype=np.float64), (n,))
    step = max(1, chunk // max(3 * m, 1))
    pi, ti = [np.zeros(0, dtype=np.int64)], [np.zeros(0, dtype=np.int64)]
    for s in range(0, n, step):
        p = points[s:s + step, None, :]
        gap = np.maximum(np.maximum(tri_lo[None] - p, p - tri_hi[None]), 0.0)
        i, j = np.nonzero(np.einsum("ijk,ijk->ij", gap, gap) <= (reach[s:s + step, None] ** 2))
        pi.append(i + s)
        ti.append(j)
    return np.concatenate(pi), np.concatenate(ti)


def _box_gap(points, lo, hi):
    """(p,) distance from each point (p, 3) to its box (p, 3), (p, 3); 0 inside."""
    gap = np.maximum(np.maximum(lo - points, points - hi), 0.0)
    return np.sqrt(np.einsum("ij,ij->i", gap, gap))


def _pair_distances(points, tri, pi, ti):
    """(p,) exact distance of each pair: points[pi] (p,) to triangles tri[ti] ((m, 3, 3) triangles)."""
    out = np.empty(len(pi))
    for s in range(0, len(pi), PAIR_CHUNK):
        out[s:s + PAIR_CHUNK] = point_triangle_distance(points[pi[s:s + PAIR_CHUNK]], tri[ti[s:s + PAIR_CHUNK]])
    return out


def _min_per(index, values, n):
    """(n,) the least of `values` (p,) per `index` (p,), inf where an index has none."""
    out = np.full(n, np.inf)
    np.minimum.at(out, index, values)
    return out


def _border_edges(faces):
    """(b, 2) int64 vertex pairs of the edges only one face uses."""
    edges = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    unique, counts = np.unique(edges, axis=0, return_counts=True)
    return unique[counts == 1]


class Volume:
    """A keep-out volume or the scan area: a closed mesh and which points lie inside it.

    A flat horizontal mesh (its height below 1/1000 of its width: a plane drawn on
    the floor) stands for its vertical prism, built between `z_range` and tested
    the same way.

    Attributes
    ----------
    name, role : str ('keep-out' or 'scan area')
    tri : (m, 3, 3) float64, the triangles tested (the prism's for a flat region)
    lo, hi : (3,) float64, their bounding box
    flat : bool
    """

    def __init__(self, mesh: TargetMesh, role: str, z_range):
        self.name, self.role = mesh.name, role
        vertices, faces = np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64)
        extent = vertices.max(axis=0) - vertices.min(axis=0)
        self.flat = bool(extent[2] <= 1e-3 * max(extent[0], extent[1]))
        if self.flat:
            vertices, faces = self._prism(vertices, faces, z_range)
        self.tri = vertices[faces]
        self.lo, self.hi = vertices.min(axis=0), vertices.max(axis=0)
        # Past each crossing by more than Embree's float32 rounding, so that a surface is not met twice.
        self.eps = 1e-5 * float(np.linalg.norm(self.hi - self.lo)) + 1e-12
        self.caster = NumpyRayCaster(vertices, faces) if len(faces) <= EXACT_VOLUME_FACES else \
            make_caster("auto", vertices, faces)

    @staticmethod
    def _prism(vertices, faces, z_range):
        """The flat region's vertical prism from z_range[0] to z_range[1]: (vertices (2n, 3), faces)."""
        z0, z1 = float(z_range[0]), float(z_range[1])
        n = len(vertices)
        v = np.concatenate([np.column_stack([vertices[:, :2], np.full(n, z0)]),
                            np.column_stack([vertices[:, :2], np.full(n, z1)])])
        border = _border_edges(faces)
        a, b = border[:, 0], border[:, 1]
        sides = np.concatenate([np.column_stack([a, b, b + n]), np.column_stack([a, b + n, a + n])])
        return v, np.concatenate([faces, faces + n, sides])

    def contains(self, points):
        """(n,) bool: inside (an odd number of crossings along at least two of three upward rays)."""
        points = np.asarray(points, dtype=np.float64)
        out = np.zeros(len(points), dtype=bool)
        near = np.all((points >= self.lo - self.eps) & (points <= self.hi + self.eps), axis=1)
        if not near.any():
            return out
        p = points[near]
        votes = np.zeros(len(p), dtype=np.int64)
        for d in _PARITY_DIRECTIONS:
            votes += self._crossings(p, d) % 2
        out[near] = votes >= 2
        return out

    def _crossings(self, points, direction):
        """(n,) how many surfaces the ray from each point along `direction` crosses."""
        count = np.zeros(len(points), dtype=np.int64)
        origin = points.copy()
        alive = np.arange(len(points))
        for _ in range(4 * len(self.tri) + 8):          # a ray crosses each triangle once at most
            if not len(alive):
                break
            dist, face = self.caster.first_hit(origin[alive], np.tile(direction, (len(alive), 1)),
                                               np.full(len(alive), np.inf))
            hit = face >= 0
            alive, dist = alive[hit], dist[hit]
            count[alive] += 1
            origin[alive] += (dist + self.eps)[:, None] * direction
        return count


@dataclass
class Octree:
    """The feasible view octree's leaves.

    Attributes
    ----------
    min_size : float, metres, the side of the smallest cells
    origin : (3,) float64, the corner of the cell lattice
    centre : (k, 3) float64, leaf centres
    size : (k,) float64, leaf sides (min_size x a power of two)
    full : (k,) bool, wholly feasible by the cell bounds: clear, free of solid, in the scan area and out of
        the keep-outs everywhere, within the heights over its sampled floor (a point's enclosure and the
        tripod's feet are tested point by point); the other leaves are partly feasible cells of the minimum size
    volumes_known : (k,) bool, no keep-out or scan-area surface crosses the leaf (its centre was inside
        the scan area and outside every keep-out)
    pair_leaf, pair_tri : (p,) int64, for the partly feasible leaves: every target triangle within
        clearance + half-diagonal of the leaf's centre
    cells : int, cells tested; levels : int, levels below the roots
    """

    min_size: float
    origin: np.ndarray
    centre: np.ndarray
    size: np.ndarray
    full: np.ndarray
    volumes_known: np.ndarray
    pair_leaf: np.ndarray
    pair_tri: np.ndarray
    cells: int = 0
    levels: int = 0

    def __len__(self):
        return len(self.centre)

    @property
    def volume(self) -> float:
        """Cubic metres of the wholly feasible leaves."""
        return float((self.size[self.full] ** 3).sum())


class FeasibleSpace:
    """Where a levelled tripod may stand near `mesh` (see the module docstring for the rules).

    Parameters
    ----------
    mesh : TargetMesh; caster : its ray caster (``first_hit``)
    heights : (h_min, h_max) metres above the floor below
    clearance : metres from every surface of the target
    keep_out : sequence of TargetMesh, closed volumes tripods stay out of
    scan_area : TargetMesh or None, a closed volume tripods stay inside
    encloses : bool, the target encloses space (a room): positions are inside it, over its floors;
        otherwise they are around it, outside its footprint, on the ground at its lowest point
    margin : float, around an object: how far beyond its bounding box positions may lie
    """

    def __init__(self, mesh: TargetMesh, caster, heights=DEFAULT_HEIGHTS, clearance: float = MIN_CLEARANCE,
                 keep_out=(), scan_area: TargetMesh | None = None, encloses: bool = True, margin: float = 0.0):
        self.mesh, self.caster = mesh, caster
        self.margin = float(margin)
        self.h_min, self.h_max = check_heights(heights)
        self.preferred = 0.5 * (self.h_min + self.h_max)
        self.clearance = float(check_clearance(clearance))
        self.encloses = bool(encloses)
        self.ground = float(mesh.bbox_min[2])
        self.tri = mesh.vertices[mesh.faces]
        self.tri_lo, self.tri_hi = self.tri.min(axis=1), self.tri.max(axis=1)
        lo, hi = mesh.bbox_min.astype(np.float64), mesh.bbox_max.astype(np.float64)
        self.footprint = (lo[:2].copy(), hi[:2].copy())
        if self.encloses:
            lo_z, hi_z = self.ground + self.h_min, hi[2] + self.h_max
        else:
            lo[:2] -= margin
            hi[:2] += margin
            lo_z, hi_z = self.ground + self.h_min, self.ground + self.h_max
        self.lo = np.array([lo[0], lo[1], lo_z])
        self.hi = np.array([hi[0], hi[1], hi_z])
        z_range = (min(lo_z, float(mesh.bbox_min[2])) - 1.0, hi_z + 1.0)
        keep_out = check_volumes(keep_out, scan_area)
        self.volume_meshes = (keep_out, scan_area)
        self.keep_out = tuple(Volume(m, "keep-out", z_range) for m in keep_out)
        self.scan_area = None if scan_area is None else Volume(scan_area, "scan area", z_range)
        if self.scan_area is not None:
            # The domain is the scan area's box (within the target's for a room).
            if self.encloses:
                self.lo[:2] = np.maximum(self.lo[:2], self.scan_area.lo[:2])
                self.hi[:2] = np.minimum(self.hi[:2], self.scan_area.hi[:2])
            else:
                self.lo[:2], self.hi[:2] = self.scan_area.lo[:2], self.scan_area.hi[:2]
            self.lo[2] = max(self.lo[2], self.scan_area.lo[2])
            self.hi[2] = min(self.hi[2], self.scan_area.hi[2])
        volumes = [v.tri for v in self.keep_out] + ([self.scan_area.tri] if self.scan_area else [])
        self.vol_tri = np.concatenate(volumes) if volumes else np.zeros((0, 3, 3))
        self.vol_lo, self.vol_hi = self.vol_tri.min(axis=1), self.vol_tri.max(axis=1)
        self.tolerance = HEIGHT_TOLERANCE * max(1.0, mesh.diagonal)

    # -- the rules, point by point --------------------------------------------------------------------------

    def floor_below(self, points, feet: bool = False):
        """(n,) float64 z of the floor below each point (n, 3); NaN where the first surface below faces down.

        Around an object, and where nothing lies below, the target's lowest point. With `feet`, also NaN
        where the tripod's three feet, FOOT_RADIUS around, do not stand on that floor (within FOOT_STEP):
        a table top or a crate is no floor.
        """
        points = np.asarray(points, dtype=np.float64)
        out = np.full(len(points), self.ground)
        if not self.encloses or not len(points):
            return out
        out = self._first_floor(points)
        idx = np.flatnonzero(np.isfinite(out))
        if feet and len(idx):
            k = len(_FEET)
            starts = np.repeat(points[idx], k, axis=0)
            starts[:, :2] += np.tile(_FEET, (len(idx), 1))
            starts[:, 2] = np.repeat(out[idx] + FOOT_STEP, k)
            level = self._first_floor(starts).reshape(-1, k)
            with np.errstate(invalid="ignore"):
                stands = np.all(np.abs(level - out[idx, None]) <= FOOT_STEP, axis=1)
            out[idx[~stands]] = np.nan
        return out

    def _first_floor(self, points):
        """(n,) z of the first surface straight down (the lowest point where none), NaN where it faces down."""
        out = np.full(len(points), self.ground)
        dist, face = np.full(len(points), np.inf), np.full(len(points), -1, dtype=np.int64)
        for s in range(0, len(points), RAY_CHUNK):
            p = points[s:s + RAY_CHUNK]
            dist[s:s + RAY_CHUNK], face[s:s + RAY_CHUNK] = self.caster.first_hit(
                p, np.tile(DOWN, (len(p), 1)), np.full(len(p), np.inf))
        hit = face >= 0
        out[hit] = points[hit, 2] - dist[hit]
        under = np.zeros(len(points), dtype=bool)
        f = face[hit]
        under[hit] = (self.mesh.face_normals[f, 2] < 0) & ~self.mesh.two_sided[f]
        out[under] = np.nan
        return out

    def in_band(self, height):
        """(n,) bool: the heights (n,) lie in [h_min, h_max] (NaN: no)."""
        with np.errstate(invalid="ignore"):
            return (height >= self.h_min - self.tolerance) & (height <= self.h_max + self.tolerance)

    def contains(self, points):
        """(n,) bool: each point (n, 3) is feasible, every rule tested exactly."""
        return self._exact(np.asarray(points, dtype=np.float64))

    def _exact(self, points, pair_point=None, pair_tri=None, volumes_known=None, free=True):
        """Every rule at each point (n, 3). `pair_point, pair_tri` list (a superset of) the triangles within
        the clearance of each point; `volumes_known` (n,) marks points known inside the scan area and out of
        every keep-out; without `free` the free-space rule (the probe rays) is left out."""
        ok = np.all((points >= self.lo - self.tolerance) & (points <= self.hi + self.tolerance), axis=1)
        if not self.encloses:
            ok &= ~self._in_footprint(points)
        idx = np.flatnonzero(ok)
        if len(idx):
            ok[idx] = self.in_band(points[idx, 2] - self.floor_below(points[idx], feet=True))
        idx = np.flatnonzero(ok)
        if len(idx) and self.clearance > 0:
            if pair_point is None:
                pi, ti = _near_pairs(points[idx], self.clearance, self.tri_lo, self.tri_hi)
                pi = idx[pi]
            else:
                keep = ok[pair_point]
                pi, ti = pair_point[keep], pair_tri[keep]
            d = _pair_distances(points, self.tri, pi, ti)
            ok[pi[d < self.clearance]] = False
        idx = np.flatnonzero(ok)
        if len(idx):
            todo = idx if volumes_known is None else idx[~volumes_known[idx]]
            if len(todo):
                ok[todo] = self._volumes_allow(points[todo])
        idx = np.flatnonzero(ok)
        if len(idx) and free:
            ok[idx] = self._free(points[idx])
        return ok

    def _in_footprint(self, points):
        """(n,) bool: over the target's footprint (its bounding box seen from above)."""
        lo, hi = self.footprint
        return np.all((points[:, :2] >= lo) & (points[:, :2] <= hi), axis=1)

    def _volumes_allow(self, points):
        """(n,) bool: inside the scan area (when there is one) and outside every keep-out volume."""
        ok = np.ones(len(points), dtype=bool)
        if self.scan_area is not None:
            ok &= self.scan_area.contains(points)
        for v in self.keep_out:
            idx = np.flatnonzero(ok)
            if len(idx):
                ok[idx] = ~v.contains(points[idx])
        return ok

    def _classify(self, points):
        """`classify_points` of `points` (n, 3) in blocks of RAY_CHUNK probe rays: enclosed (n,), solid (n,)."""
        enclosed, solid = np.zeros(len(points)), np.zeros(len(points), dtype=bool)
        step = max(1, RAY_CHUNK // len(_PROBE_DIRECTIONS))
        for s in range(0, len(points), step):
            enclosed[s:s + step], solid[s:s + step] = classify_points(self.mesh, self.caster, points[s:s + step])
        return enclosed, solid

    def _free(self, points):
        """(n,) bool: not inside solid, and inside the enclosure when the target encloses space."""
        enclosed, solid = self._classify(points)
        return ~solid & (enclosed >= 0.5) if self.encloses else ~solid

    # -- the octree --------------------------------------------------------------------------------------------

    def leaf_size(self, count: int) -> float:
        """The minimum cell side for `count` candidates: COLUMNS_PER_CANDIDATE leaf columns each over the
        domain's floor area (around an object, the ring beside it)."""
        extent = np.maximum(self.hi - self.lo, 0.0)
        area = float(extent[0] * extent[1])
        if not self.encloses:
            lo, hi = self.footprint
            inner = np.maximum(np.minimum(hi, self.hi[:2]) - np.maximum(lo, self.lo[:2]), 0.0)
            area -= float(inner[0] * inner[1])
        area = max(area, 1e-12 * max(1.0, self.mesh.diagonal) ** 2)
        return math.sqrt(area / (COLUMNS_PER_CANDIDATE * max(int(count), 1)))

    def octree(self, min_size: float, progress=None, should_cancel=None) -> Octree:
        """The feasible view octree of the domain with cells down to `min_size` (see the module docstring)."""
        lo, hi = self.lo, self.hi
        extent = hi - lo
        empty = Octree(float(min_size), lo.copy(), np.zeros((0, 3)), np.zeros(0), np.zeros(0, dtype=bool),
                       np.zeros(0, dtype=bool), np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64))
        if np.any(extent < -self.tolerance) or not (min_size > 0):
            return empty
        extent = np.maximum(extent, 0.0)
        levels = int(min(MAX_LEVELS, max(0, math.ceil(math.log2(max(float(extent.max()), min_size) / min_size)
                                                          - 1e-9))))
        root = min_size * 2 ** levels
        counts = np.maximum(1, np.ceil(extent / root - 1e-9)).astype(np.int64)
        grid = np.stack(np.meshgrid(*[np.arange(k) for k in counts], indexing="ij"), axis=-1).reshape(-1, 3)
        centre = lo + (grid + 0.5) * root
        half = 0.5 * root
        reach = self.clearance + half * math.sqrt(3.0)
        tp = _near_pairs(centre, reach, self.tri_lo, self.tri_hi)
        vp = _near_pairs(centre, half * math.sqrt(3.0), self.vol_lo, self.vol_hi)
        klass = np.zeros(len(centre), dtype=np.int8)          # 0 unknown, 1 free, 2 solid (surface-free cells)
        out = {"centre": [], "size": [], "full": [], "known": [], "pl": [], "pt": []}
        cells = 0
        for level in range(levels + 1):
            if should_cancel is not None and should_cancel():
                raise PlanCancelled("candidates cancelled")
            if progress is not None:
                progress(level / (levels + 1), "feasible view octree")
            size = root / 2 ** level
            half = 0.5 * size
            radius = half * math.sqrt(3.0)
            cells += len(centre)
            status, known, tp, vp = self._cells(centre, half, radius, size <= DECIDE_SIZE * min_size * (1 + 1e-9),
                                                tp, vp, klass)
            full = status == _FULL
            part = status == _PARTIAL
            last = level == levels
            for take, is_full in ((full, True), (part & last, False)):
                if take.any():
                    out["centre"].append(centre[take])
                    out["size"].append(np.full(int(take.sum()), size))
                    out["full"].append(np.full(int(take.sum()), is_full))
                    out["known"].append(known[take])
            if last:
                # The partly feasible leaves keep their triangles for the exact test of their points.
                rank = np.full(len(centre), -1, dtype=np.int64)
                base = sum(len(c) for c in out["centre"]) - int(part.sum())
                rank[part] = base + np.arange(int(part.sum()))
                keep = rank[tp[0]] >= 0
                out["pl"].append(rank[tp[0][keep]])
                out["pt"].append(tp[1][keep])
                break
            if not part.any():
                break
            centre, tp, vp, klass = self._split(centre[part], half, part, tp, vp, klass[part])
        if not out["centre"]:
            empty.cells, empty.levels = cells, levels
            return empty
        cat = np.concatenate
        return Octree(float(min_size), lo.copy(), cat(out["centre"]), cat(out["size"]), cat(out["full"]),
                      cat(out["known"]), cat(out["pl"]) if out["pl"] else np.zeros(0, dtype=np.int64),
                      cat(out["pt"]) if out["pt"] else np.zeros(0, dtype=np.int64), cells, levels)

    def _cells(self, centre, half, radius, decide, tp, vp, klass):
        """Status of cells (k,) of side 2 x `half` centred at `centre` (k, 3).

        `tp`, `vp` are (cell, triangle) pairs of the target and of the volumes, supersets of those within
        clearance + radius and within radius of each centre; `klass` (k,) int8 the inherited solid / free
        class (updated in place). `decide`: the cells are small enough to be dropped on sampled floors.

        Returns status (k,) int8 (_EMPTY, _FULL, _PARTIAL), volumes_known (k,) bool, and the pairs kept for
        the cells' children (those within clearance + radius, and within radius).
        """
        k = len(centre)
        cmin, cmax = centre - half, centre + half
        tol = self.tolerance
        empty = np.any(cmax < self.lo - tol, axis=1) | np.any(cmin > self.hi + tol, axis=1)
        ok = np.all(cmin >= self.lo - tol, axis=1) & np.all(cmax <= self.hi + tol, axis=1)
        if not self.encloses:
            lo, hi = self.footprint
            within = np.all((cmin[:, :2] >= lo) & (cmax[:, :2] <= hi), axis=1)
            beside = np.any((cmax[:, :2] < lo) | (cmin[:, :2] > hi), axis=1)
            empty |= within
            ok &= beside
        # Distance to the target: every point too close, every point clear, or the cell crosses a surface.
        pd = _pair_distances(centre, self.tri, *tp)
        d = _min_per(tp[0], pd, k)
        c = self.clearance
        empty |= d + radius < c
        ok &= d - radius >= c
        surface_free = d > radius
        keep = pd <= c + radius
        tp = (tp[0][keep], tp[1][keep])
        # Keep-out and scan-area surfaces: a cell no such surface crosses is wholly inside or outside each.
        vd = _pair_distances(centre, self.vol_tri, *vp)
        dv = _min_per(vp[0], vd, k)
        known = dv > radius
        keep = vd <= radius
        vp = (vp[0][keep], vp[1][keep])
        todo = np.flatnonzero(known & ~empty)
        if len(todo) and (self.keep_out or self.scan_area is not None):
            empty[todo] |= ~self._volumes_allow(centre[todo])
        ok &= known
        # Free space: a surface-free cell is wholly solid or wholly free, as its centre.
        todo = np.flatnonzero(surface_free & (klass == 0) & ~empty)
        if len(todo):
            _, solid = self._classify(centre[todo])
            klass[todo] = np.where(solid, 2, 1)
        empty |= surface_free & (klass == 2)
        ok &= surface_free & (klass == 1)
        # Height above the floor: sampled by rays down from the bottom face of surface-free cells.
        if self.encloses:
            todo = np.flatnonzero(surface_free & ~empty)
            in_band = np.zeros(k, dtype=bool)
            out_band = np.zeros(k, dtype=bool)
            if len(todo):
                t = np.linspace(-1.0, 1.0, FLOOR_SAMPLES) * half * (1 - 1e-6)
                gx, gy = np.meshgrid(t, t, indexing="ij")
                offsets = np.column_stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)])
                starts = (centre[todo, None, :] + offsets[None]).reshape(-1, 3)
                starts[:, 2] = np.repeat(cmin[todo, 2], len(offsets))
                f = self.floor_below(starts).reshape(len(todo), -1)
                finite = np.isfinite(f)
                with np.errstate(invalid="ignore"):
                    spread = np.where(finite.all(axis=1), np.ptp(np.where(finite, f, 0.0), axis=1), np.inf)
                agree = (spread <= tol) | ~finite.any(axis=1)
                lo_h = cmin[todo, 2][:, None] - f
                hi_h = cmax[todo, 2][:, None] - f
                with np.errstate(invalid="ignore"):
                    inside = (lo_h >= self.h_min - tol) & (hi_h <= self.h_max + tol)
                    outside = ~finite | (hi_h < self.h_min - tol) | (lo_h > self.h_max + tol)
                in_band[todo] = agree & inside.all(axis=1)
                out_band[todo] = agree & outside.all(axis=1)
            ok &= in_band
            if decide:
                empty |= out_band
        else:
            low, high = cmin[:, 2] - self.ground, cmax[:, 2] - self.ground
            ok &= (low >= self.h_min - tol) & (high <= self.h_max + tol)
            empty |= (high < self.h_min - tol) | (low > self.h_max + tol)
        status = np.where(empty, _EMPTY, np.where(ok, _FULL, _PARTIAL)).astype(np.int8)
        return status, known, tp, vp

    def _split(self, centre, half, part, tp, vp, klass):
        """The children of the cells `centre` (s, 3) (those of the level marked `part`), with their pairs.

        Children wholly outside the domain (or, around an object, over its footprint) are not made; a
        child inherits its parent's pairs that can lie within its own reach, and its class.
        """
        offsets = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=np.float64)
        q = 0.5 * half
        child = (centre[:, None, :] + q * offsets[None]).reshape(-1, 3)
        cmin, cmax = child - q, child + q
        tol = self.tolerance
        valid = ~(np.any(cmax < self.lo - tol, axis=1) | np.any(cmin > self.hi + tol, axis=1))
        if not self.encloses:
            lo, hi = self.footprint
            valid &= ~np.all((cmin[:, :2] >= lo) & (cmax[:, :2] <= hi), axis=1)
        index = np.full(len(child), -1, dtype=np.int64)
        index[valid] = np.arange(int(valid.sum()))
        index = index.reshape(-1, 8)
        parent = np.full(len(part), -1, dtype=np.int64)
        parent[part] = np.arange(int(part.sum()))
        radius = q * math.sqrt(3.0)

        def inherit(pairs, reach, lo_t, hi_t):
            p = parent[pairs[0]]
            keep = p >= 0
            kids = index[p[keep]]                               # (pairs, 8)
            tri = np.repeat(pairs[1][keep], 8)
            kids = kids.ravel()
            good = kids >= 0
            kids, tri = kids[good], tri[good]
            near = _box_gap(child[valid][kids], lo_t[tri], hi_t[tri]) <= reach
            return kids[near], tri[near]

        tp = inherit(tp, self.clearance + radius, self.tri_lo, self.tri_hi)
        vp = inherit(vp, radius, self.vol_lo, self.vol_hi)
        return child[valid], tp, vp, np.repeat(klass, 8)[valid]

    # -- tripod positions ----------------------------------------------------------------------------------------

    def positions(self, octree: Octree):
        """(p, 3) float64 tripod positions drawn from the leaves, every one feasible by `contains`.

        In each column of leaf-sized cells and over each floor: the point nearest the preferred height
        (the middle of [h_min, h_max]) above the floor below, within one leaf, among those that pass.
        """
        if not len(octree):
            return np.zeros((0, 3))
        s = octree.min_size
        full = np.flatnonzero(octree.full)
        # Full leaves: one point per leaf-sized column (its floor sampled, the point tested exactly for its height
        # and the enclosure; the rest holds in all of the leaf).
        per = np.rint(octree.size[full] / s).astype(np.int64)
        cols = per * per
        leaf = np.repeat(full, cols)
        first = np.repeat(np.cumsum(cols) - cols, cols)
        j = np.arange(int(cols.sum())) - first
        width = np.repeat(per, cols)
        cmin = octree.centre[leaf] - 0.5 * octree.size[leaf][:, None]
        xy = cmin[:, :2] + (np.column_stack([j // width, j % width]) + 0.5) * s
        z0, z1 = cmin[:, 2], cmin[:, 2] + octree.size[leaf]
        points_full = np.column_stack([xy, np.zeros(len(xy))])
        f = self.floor_below(np.column_stack([xy, z0]), feet=True)
        points_full[:, 2] = np.clip(np.nan_to_num(f + self.preferred, nan=0.0), z0, z1)
        ok_full = np.isfinite(f) & self.in_band(points_full[:, 2] - f)
        idx = np.flatnonzero(ok_full)
        if len(idx):
            ok_full[idx] = self._free(points_full[idx])
        # Columns (and floors) a full leaf serves at the preferred height need nothing from partial leaves.
        done = ok_full & (np.abs(points_full[:, 2] - f - self.preferred) <= self.tolerance)
        done_keys = self._column_keys(octree, points_full[done], f[done])
        points_part = self._partial_points(octree, np.flatnonzero(~octree.full), done_keys)
        points = np.concatenate([points_full[ok_full], points_part])
        if not len(points):
            return points
        floor = self.floor_below(points)
        off = np.abs(points[:, 2] - floor - self.preferred)
        key = self._column_keys(octree, points, floor)
        order = np.lexsort((off, key))
        first = np.ones(len(order), dtype=bool)
        first[1:] = key[order][1:] != key[order][:-1]
        return points[np.sort(order[first])]

    def _column_keys(self, octree: Octree, points, floor):
        """(n,) int64: the leaf-sized column of each point (n, 3) and the level of its floor (n,), as one key."""
        s = octree.min_size
        dims = np.ceil(np.maximum(self.hi - self.lo, 0.0) / s).astype(np.int64) + 3
        levels = int(np.ceil(max(float(self.hi[2] - self.ground), 0.0) / s)) + 3
        cell = np.clip(np.floor((points[:, :2] - octree.origin[:2]) / s).astype(np.int64) + 1, 0, dims[:2] - 1)
        level = np.clip(np.rint((np.nan_to_num(floor, nan=self.ground) - self.ground) / s).astype(np.int64) + 1,
                        0, levels - 1)
        return (cell[:, 0] * dims[1] + cell[:, 1]) * levels + level

    def _partial_points(self, octree: Octree, part, done_keys):
        """(q, 3) the feasible point nearest the preferred height in the centre column of each partly feasible
        leaf `part` (q <= len(part)) whose column and floor are not in `done_keys` already.

        The point at the preferred height (clamped into the leaf) is tested first, exactly, with the leaf's
        own triangles; where it fails, LADDER heights across the leaf's part of the height range; the free-space
        rule (the probe rays) last, for the chosen point alone.
        """
        if not len(part):
            return np.zeros((0, 3))
        centre = octree.centre[part]
        half = 0.5 * octree.size[part]
        floor = self.floor_below(centre)
        with np.errstate(invalid="ignore"):
            bottom = np.maximum(centre[:, 2] - half, floor + self.h_min)
            top = np.minimum(centre[:, 2] + half, floor + self.h_max)
            usable = np.isfinite(floor) & (bottom <= top + self.tolerance)
        usable &= ~np.isin(self._column_keys(octree, centre, floor), done_keys)
        use = np.flatnonzero(usable)
        if not len(use):
            return np.zeros((0, 3))
        part, centre, floor = part[use], centre[use], floor[use]
        bottom, top = bottom[use], np.maximum(top[use], bottom[use])
        rank = np.full(len(octree), -1, dtype=np.int64)
        rank[part] = np.arange(len(part))
        r = rank[octree.pair_leaf]
        keep = r >= 0
        pair_leaf, pair_tri = r[keep], octree.pair_tri[keep]

        def passing(which, z):
            """(len(which), k) bool: the cheap rules at heights z (len(which), k) of the leaves `which`."""
            k = z.shape[1]
            points = np.repeat(centre[which], k, axis=0)
            points[:, 2] = z.ravel()
            local = np.full(len(part), -1, dtype=np.int64)
            local[which] = np.arange(len(which))
            mine = local[pair_leaf]
            take = mine >= 0
            pair_point = (mine[take][:, None] * k + np.arange(k)[None]).ravel()
            return self._exact(points, pair_point, np.repeat(pair_tri[take], k),
                               np.repeat(octree.volumes_known[part[which]], k), free=False).reshape(-1, k)

        z = np.clip(floor + self.preferred, bottom, top)
        ok = passing(np.arange(len(part)), z[:, None])[:, 0]
        retry = np.flatnonzero(~ok)
        if len(retry):
            ladder = bottom[retry, None] + (top - bottom)[retry, None] * np.linspace(0.0, 1.0, LADDER)[None]
            good = passing(retry, ladder)
            off = np.where(good, np.abs(ladder - floor[retry, None] - self.preferred), np.inf)
            best = np.argmin(off, axis=1)
            found = np.isfinite(off[np.arange(len(retry)), best])
            z[retry[found]] = ladder[np.flatnonzero(found), best[found]]
            ok[retry[found]] = True
        chosen = np.column_stack([centre[ok, :2], z[ok]])
        return chosen[self._free(chosen)] if len(chosen) else chosen

    # -- messages --------------------------------------------------------------------------------------------------

    def where(self) -> str:
        """"in 'room' (bounding box 6 x 4 x 2.6 m)", with the scan area and keep-outs when there are any."""
        text = f"in '{self.mesh.name}' (bounding box {_box_text(self.mesh.bbox_min, self.mesh.bbox_max)})"
        if self.scan_area is not None:
            text += f" inside scan area '{self.scan_area.name}'"
        if self.keep_out:
            n = len(self.keep_out)
            text += f" outside {n} keep-out volume{'s' if n != 1 else ''}"
        return text

    def heights_text(self) -> str:
        if self.h_min == self.h_max:
            return f"{self.h_min:g} m"
        return f"{self.h_min:g}-{self.h_max:g} m"

    def nothing_error(self, count: int) -> PlanInputError:
        """The error for a space with no feasible position: the clearance when it alone is the cause."""
        plain = (f"no free space at tripod height {self.heights_text()} with {self.clearance:g} m clearance "
                 f"{self.where()}")
        if self.clearance > 0:
            loose = FeasibleSpace(self.mesh, self.caster, (self.h_min, self.h_max), 0.0, *self.volume_meshes,
                                  encloses=self.encloses, margin=self.margin)
            tree = loose.octree(loose.leaf_size(count))
            points = loose.positions(tree)
            if len(points):
                # Also the leaves' centres, at every height of the range.
                points = np.concatenate([points, tree.centre[loose.contains(tree.centre)]])
                # Each is nearer than the clearance to some surface (else it would have been feasible).
                pi, ti = _near_pairs(points, self.clearance, self.tri_lo, self.tri_hi)
                near = _min_per(pi, _pair_distances(points, self.tri, pi, ti), len(points))
                far = float(np.minimum(near, self.clearance).max())
                return PlanInputError(
                    f"clearance {self.clearance:g} m is larger than the room: no free point at tripod height "
                    f"{self.heights_text()} {self.where()} is that far from every surface (the farthest is "
                    f"{far:.2g} m)")
        return PlanInputError(plain)
