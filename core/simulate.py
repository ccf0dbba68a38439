"""Scan simulation: one planned view scanned against a (fine) mesh, ray by ray on the sensor's own pattern.

Rays leave the view position `o` along the sensor's scan pattern at its angular step `s`
(`sensor.angular_step`, radians), over the FULL field of view (planning shrinks it by the frustum margin,
verification does not; DESIGN.md, "Sensor models"). With the contract's axes, direction `a`, up `u`,
right `r = a x u`:

- ``camera``: the pixel grid, uniform in the image plane: directions ``a + (i s) r + (j s) u`` (normalized)
  for whole i, j with ``|i s| <= tan(h/2)``, ``|j s| <= tan(v/2)`` (a pixel at the centre subtends s).
- ``triangulation``: laser stripes across the field of view, uniform in angle: stripe i is the plane through
  `o` holding `u` at the angle ``alpha_i = i s`` from `a` towards `r` (``|alpha| <= h/2``); along it the points
  at elevation ``beta_j = j s`` (``|beta| <= v/2``): ``cos(beta) (cos(alpha) a + sin(alpha) r) + sin(beta) u``.
  Every laser point must also be seen by the camera at ``o + baseline r``: a second ray, the contract's
  visibility with eps, and the incidence limit from both.
- ``tls``: a spherical grid: polar angle from +Z ``theta_i = i s`` in ``[top, 180 - bottom]`` degrees, azimuth
  ``psi_j = psi_0 + j s`` all round (``psi_0`` the azimuth of the view's direction).

Every point is then held to the same constraints as planning (`core.measurability.pair_constraints` with
margin 0: range, field of view, incidence from the laser and the camera, density `cos phi / (s d) >=
min_density` when set); visibility from the laser holds by construction (it is the ray's first hit).

The full pattern can be huge (a 30 x 22 degree field at 5e-4 rad is 1,047 x 768 rays; a TLS sphere at
3.1e-4 rad is 20,268 x 8,445): only the part of the pattern that can reach the mesh's bounding box is cast (a
conservative window of the same grid), and `stride` k keeps every k-th row and column of the grid (rays at
k x s). The density test always uses the real step s: the points of a subsampled scan are the points the
full scan would measure there, not a sparser scanner. `auto_stride` picks the smallest k whose window has at
most `max_rays` rays.

Range noise (Gaussian, sigma metres along the ray) and random dropouts (each point lost with probability P)
are optional and drawn from the numpy Generator given (seedable); noise moves a point along its ray but
not off the face its ray hit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import PlanInputError
from .measurability import pair_constraints
from .raycast import segments_free
from .sensors import Sensor

# Rays cast per call of the caster (bounds the memory of one chunk: ~200 bytes a ray).
CHUNK_RAYS = 1 << 19
# Rays per view with stride "auto" (`auto_stride`).
DEFAULT_MAX_RAYS = 400_000


@dataclass(frozen=True)
class View:
    """A planned view: `id` (its position in the plan), position `o` (3,), unit direction `a` (3,), unit
    up `u` (3,) perpendicular to `a`."""

    id: int
    position: np.ndarray
    direction: np.ndarray
    up: np.ndarray

    @classmethod
    def of(cls, view_id, position, direction, up) -> "View":
        """A view with its direction normalized and its up made perpendicular to it (Gram-Schmidt)."""
        o = np.asarray(position, dtype=np.float64)
        a = np.asarray(direction, dtype=np.float64)
        a = a / np.linalg.norm(a)
        u = np.asarray(up, dtype=np.float64)
        u = u - np.dot(u, a) * a
        norm = np.linalg.norm(u)
        if not norm > 1e-9:
            raise PlanInputError(f"view {view_id}: up {list(up)} is parallel to the direction {list(direction)}")
        return cls(int(view_id), o, a, u / norm)


@dataclass(frozen=True)
class ScanPoints:
    """The points one view measures.

    Attributes
    ----------
    view : int, the view id
    points : (k, 3) float64, world coordinates (with range noise when asked)
    faces : (k,) int64, the face each point's ray hit
    back : (k,) bool, the point lies on the back of a two-sided face
    range : (k,) float64, distance from the view position along the ray (with noise when asked)
    stride : int, the pattern's subsampling (rays at stride x angular_step)
    rays : int, rays cast (laser, and camera for triangulation)
    """

    view: int
    points: np.ndarray
    faces: np.ndarray
    back: np.ndarray
    range: np.ndarray
    stride: int
    rays: int

    def __len__(self):
        return len(self.points)


# ---------------------------------------------------------------------------------------------------------------
# The scan pattern

@dataclass(frozen=True)
class Pattern:
    """A sensor's scan pattern (or the window of it a view casts), as a grid of two angular coordinates.

    Attributes
    ----------
    kind : 'camera' (image-plane tangents), 'stripes' (alpha, beta radians) or 'sphere' (theta, psi radians)
    rows : (p,) float, the outer coordinate: tan of the horizontal pixel angle, stripe angle alpha, polar theta
    cols : (q,) float, the inner coordinate: tan of the vertical pixel angle, elevation beta, azimuth psi
    stride : int
    """

    kind: str
    rows: np.ndarray
    cols: np.ndarray
    stride: int

    def __len__(self):
        return len(self.rows) * len(self.cols)

    def directions(self, a, u, rows=slice(None)):
        """Unit ray directions (n, 3) of the given rows (all columns each), row-major.

        Parameters
        ----------
        a, u : (3,) float, the view's direction and up (`sphere` ignores them: world +Z is its axis)
        """
        x, y = np.meshgrid(self.rows[rows], self.cols, indexing="ij")
        x, y = x.ravel(), y.ravel()
        if self.kind == "sphere":
            s = np.sin(x)
            return np.column_stack([s * np.cos(y), s * np.sin(y), np.cos(x)])
        r = np.cross(a, u)
        if self.kind == "camera":
            d = a[None] + x[:, None] * r[None] + y[:, None] * u[None]
            return d / np.linalg.norm(d, axis=1)[:, None]
        cb = np.cos(y)
        return ((cb * np.cos(x))[:, None] * a[None] + (cb * np.sin(x))[:, None] * r[None]
                + np.sin(y)[:, None] * u[None])


def _indices(lo, hi, step, first, last, stride):
    """Whole i in [first, last] with i % stride == 0 and [i step] within one step of [lo, hi]: (n,) int64."""
    if lo > hi:
        return np.zeros(0, dtype=np.int64)
    i0 = max(first, math.floor(lo / step) - 1) if math.isfinite(lo) else first
    i1 = min(last, math.ceil(hi / step) + 1) if math.isfinite(hi) else last
    if i1 < i0:
        return np.zeros(0, dtype=np.int64)
    start = i0 + (-i0) % stride
    return np.arange(start, i1 + 1, stride, dtype=np.int64)


def _box_corners(bbox):
    lo, hi = (np.asarray(b, dtype=np.float64) for b in bbox)
    return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])


def _frame_window(o, a, u, bbox):
    """Bounds (x_lo, x_hi, y_lo, y_hi) of x/z and y/z (z along a, x along r, y along u) over the box; None when
    the box reaches behind the sensor's plane (every direction then stays); lo > hi when it lies wholly
    behind (none does)."""
    if bbox is None:
        return None
    w = _box_corners(bbox) - o
    z = w @ a
    size = float(np.linalg.norm(np.asarray(bbox[1]) - np.asarray(bbox[0])))
    if z.max() <= 0:
        return math.inf, -math.inf, math.inf, -math.inf       # all behind: an empty window
    if z.min() <= 1e-9 * max(size, 1e-300):
        return None
    tx, ty = (w @ np.cross(a, u)) / z, (w @ u) / z
    return tx.min(), tx.max(), ty.min(), ty.max()


def scan_pattern(sensor: Sensor, view: View, stride: int = 1, bbox=None) -> Pattern:
    """The sensor's scan pattern from `view` at `stride` x angular_step, cut to the rays that can reach the
    axis-aligned box `bbox` = (lo (3,), hi (3,)) (None: the whole pattern).

    The cut is conservative (a ray outside it misses the box) and keeps the full pattern's grid: the rays of
    a cut pattern are rays of the full one.
    """
    if isinstance(stride, bool) or not isinstance(stride, (int, np.integer)) or stride < 1:
        raise PlanInputError(f"stride must be a whole number >= 1, got {stride}")
    step = float(sensor.angular_step)
    o, a, u = view.position, view.direction, view.up
    inf = math.inf
    if sensor.type == "tls":
        top, bottom = (math.radians(float(x)) for x in sensor.vertical_fov)
        first, last = math.ceil(top / step - 1e-9), math.floor((math.pi - bottom) / step + 1e-9)
        n_psi = math.ceil(2 * math.pi / step - 1e-9)
        psi0 = math.atan2(a[1], a[0]) if math.hypot(a[0], a[1]) > 1e-12 else 0.0
        t_lo, t_hi, cols = -inf, inf, np.arange(0, n_psi, stride, dtype=np.int64)
        if bbox is not None:
            (t_lo, t_hi), window = _sphere_window(o, bbox)
            if window is not None:
                lo, hi = window
                j = np.arange(math.floor((lo - psi0) / step) - 1, math.ceil((hi - psi0) / step) + 2) % n_psi
                cols = np.unique(j[j % stride == 0])
        rows = _indices(t_lo, t_hi, step, first, last, stride)
        return Pattern("sphere", rows * step, psi0 + cols * step, int(stride))
    h, v = (math.radians(float(x)) / 2 for x in sensor.fov)
    window = _frame_window(o, a, u, bbox)
    if window is not None and window[0] > window[1]:          # the box is behind the sensor
        empty = np.zeros(0)
        return Pattern("camera" if sensor.type == "camera" else "stripes", empty, empty, int(stride))
    if sensor.type == "camera":
        nh, nv = math.floor(math.tan(h) / step + 1e-9), math.floor(math.tan(v) / step + 1e-9)
        xlo, xhi, ylo, yhi = window if window is not None else (-inf, inf, -inf, inf)
        rows = _indices(xlo, xhi, step, -nh, nh, stride)
        cols = _indices(ylo, yhi, step, -nv, nv, stride)
        return Pattern("camera", rows * step, cols * step, int(stride))
    nh, nv = math.floor(h / step + 1e-9), math.floor(v / step + 1e-9)
    if window is None:
        alo = ahi = blo = bhi = None
    else:
        xlo, xhi, ylo, yhi = window
        # tan(beta) = y / sqrt(1 + x^2) over the box's image rectangle: extremes at its edges
        x2_min = 0.0 if xlo <= 0 <= xhi else min(xlo * xlo, xhi * xhi)
        x2_max = max(xlo * xlo, xhi * xhi)
        bhi = math.atan(yhi / math.sqrt(1 + (x2_min if yhi > 0 else x2_max)))
        blo = math.atan(ylo / math.sqrt(1 + (x2_min if ylo < 0 else x2_max)))
        alo, ahi = math.atan(xlo), math.atan(xhi)
    rows = _indices(-inf if alo is None else alo, inf if ahi is None else ahi, step, -nh, nh, stride)
    cols = _indices(-inf if blo is None else blo, inf if bhi is None else bhi, step, -nv, nv, stride)
    return Pattern("stripes", rows * step, cols * step, int(stride))


def _sphere_window(o, bbox):
    """((theta_lo, theta_hi), (psi_lo, psi_hi) or None) bounding the directions from `o` into the box.

    theta (from +Z) is monotone in the height difference and, for a fixed sign of it, in the horizontal
    distance, so its extremes over the box are among the four (nearest or farthest horizontal distance,
    bottom or top). psi spans under 180 degrees when `o` is outside the box's footprint (None otherwise:
    all round).
    """
    lo, hi = (np.asarray(b, dtype=np.float64) for b in bbox)
    dx = np.maximum(np.maximum(lo[:2] - o[:2], o[:2] - hi[:2]), 0.0)
    h_min = float(np.hypot(*dx))
    far = np.maximum(np.abs(lo[:2] - o[:2]), np.abs(hi[:2] - o[:2]))
    h_max = float(np.hypot(*far))
    theta = [math.atan2(h, dz) for h in (h_min, h_max) for dz in (lo[2] - o[2], hi[2] - o[2])]
    if h_min <= 0:
        return (min(theta), max(theta)), None
    corners = np.array([[x, y] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])]) - o[:2]
    centre = 0.5 * (lo[:2] + hi[:2]) - o[:2]
    psi_c = math.atan2(centre[1], centre[0])
    rel = np.angle(np.exp(1j * (np.arctan2(corners[:, 1], corners[:, 0]) - psi_c)))
    return (min(theta), max(theta)), (psi_c + float(rel.min()), psi_c + float(rel.max()))


def pattern_size(sensor: Sensor, view: View, stride: int = 1, bbox=None) -> int:
    """How many rays `scan_pattern(sensor, view, stride, bbox)` has (without building the directions)."""
    return len(scan_pattern(sensor, view, stride, bbox))


def auto_stride(sensor: Sensor, view: View, bbox=None, max_rays: int = DEFAULT_MAX_RAYS) -> int:
    """The smallest stride whose pattern window (towards `bbox`) has at most `max_rays` rays."""
    if isinstance(max_rays, bool) or not isinstance(max_rays, (int, np.integer)) or max_rays < 1:
        raise PlanInputError(f"max_rays must be a whole number >= 1, got {max_rays}")
    full = pattern_size(sensor, view, 1, bbox)
    k = max(1, int(math.sqrt(full / max_rays)))
    while pattern_size(sensor, view, k, bbox) > max_rays:
        k += 1
    return k


# ---------------------------------------------------------------------------------------------------------------
# One scan

def scan(view: View, sensor: Sensor, mesh, caster, rng=None, noise: float = 0.0, dropout: float = 0.0,
         stride: int = 1, eps: float | None = None, margin: float = 0.0, bbox=None,
         chunk: int = CHUNK_RAYS) -> ScanPoints:
    """Scan `mesh` from `view`: the points the sensor measures, each satisfying every constraint.

    Parameters
    ----------
    view : View
    sensor : Sensor (validated)
    mesh : TargetMesh, whose faces `caster` casts against (face normals, two-sided faces)
    caster : a ray caster (`core.raycast`) on `mesh`
    rng : numpy Generator for noise and dropouts (None: a Generator seeded with 0 when either is asked for)
    noise : float, sigma of Gaussian range noise, metres (0: none)
    dropout : float in [0, 1], probability that a measured point is lost (0: none)
    stride : int >= 1, keep every stride-th ray of the pattern in each direction
    eps : visibility tolerance of the camera's ray (the contract's; None: `mesh.epsilon`)
    margin : frustum margin of the field-of-view test (0: the full frustum, as verification uses)
    bbox : (lo (3,), hi (3,)) or None, cast only rays that can reach this box (default: the mesh's)

    Returns
    -------
    ScanPoints
    """
    noise, dropout = float(noise), float(dropout)
    if not (math.isfinite(noise) and noise >= 0):
        raise PlanInputError(f"range noise must be a number >= 0 (metres), got {noise:g}")
    if not 0 <= dropout <= 1:
        raise PlanInputError(f"dropout must be a probability in [0, 1], got {dropout:g}")
    if (noise > 0 or dropout > 0) and rng is None:
        rng = np.random.default_rng(0)
    eps = mesh.epsilon if eps is None else float(eps)
    bbox = (mesh.bbox_min, mesh.bbox_max) if bbox is None else bbox
    o, a, u = view.position, view.direction, view.up
    pattern = scan_pattern(sensor, view, stride, bbox)
    hi = float(sensor.range[1])
    camera = o + float(sensor.baseline) * np.cross(a, u) if sensor.type == "triangulation" else None
    per_row = max(1, len(pattern.cols))
    rows_per_chunk = max(1, int(chunk) // per_row)
    out_d, out_f, out_b, out_t = [], [], [], []
    rays = 0
    for start in range(0, len(pattern.rows), rows_per_chunk):
        d = pattern.directions(a, u, slice(start, start + rows_per_chunk))
        if sensor.type == "tls":
            limit = np.full(len(d), hi)
        else:
            along = d @ a
            keep = along > 1e-12
            d, limit = d[keep], hi / along[keep]
        origins = np.broadcast_to(o, d.shape)
        dist, face = caster.first_hit(origins, d, limit)
        rays += len(d)
        hit = face >= 0
        d, t, f = d[hit], dist[hit], face[hit]
        p = o + t[:, None] * d
        n = mesh.face_normals[f]
        back = mesh.two_sided[f] & (np.einsum("ij,ij->i", n, d) > 0)
        n = np.where(back[:, None], -n, n)
        k = len(p)
        ok = pair_constraints(sensor, p, n, np.broadcast_to(o, (k, 3)), np.broadcast_to(a, (k, 3)),
                              np.broadcast_to(u, (k, 3)), margin=margin)
        if camera is not None and ok.any():
            idx = np.flatnonzero(ok)
            ok[idx] = segments_free(caster, np.broadcast_to(camera, (len(idx), 3)), p[idx], eps)
            rays += len(idx)
        out_d.append(d[ok])
        out_f.append(f[ok])
        out_b.append(back[ok])
        out_t.append(t[ok])
    d = np.concatenate(out_d) if out_d else np.zeros((0, 3))
    faces = np.concatenate(out_f) if out_f else np.zeros(0, dtype=np.int64)
    back = np.concatenate(out_b) if out_b else np.zeros(0, dtype=bool)
    t = np.concatenate(out_t) if out_t else np.zeros(0)
    if dropout > 0 and len(t):
        kept = rng.random(len(t)) >= dropout
        d, faces, back, t = d[kept], faces[kept], back[kept], t[kept]
    if noise > 0 and len(t):
        t = t + rng.normal(0.0, noise, len(t))
    points = o + t[:, None] * d
    return ScanPoints(view.id, points, faces.astype(np.int64), back, t, int(stride), int(rays))


# ---------------------------------------------------------------------------------------------------------------
# Point clouds

PLY_VERTEX = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("view", "<i4")])


def ply_bytes(points, view_id: int) -> bytes:
    """A binary little-endian PLY of the points (k, 3) (world coordinates, float) with an int `view`
    property on every vertex."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    header = ("ply\nformat binary_little_endian 1.0\n"
              f"comment scan-planner simulated scan of view {int(view_id)}\n"
              f"element vertex {len(points)}\nproperty float x\nproperty float y\nproperty float z\n"
              "property int view\nend_header\n")
    body = np.empty(len(points), dtype=PLY_VERTEX)
    body["x"], body["y"], body["z"] = points[:, 0], points[:, 1], points[:, 2]
    body["view"] = int(view_id)
    return header.encode("ascii") + body.tobytes()


def write_ply(path, scan_points: ScanPoints) -> None:
    """Write the scan's points as a binary little-endian PLY (`ply_bytes`) to `path`."""
    with open(path, "wb") as fh:
        fh.write(ply_bytes(scan_points.points, scan_points.view))
