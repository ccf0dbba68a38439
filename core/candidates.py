"""Candidate viewpoints: position, direction and up of each generalized view.

Methods:

- ``normal-offset`` (Scott et al.): one view per well-spread surface point, at
  the sensor's optimal standoff along the normal, looking back at the point.
- ``view-sphere``: well-spread directions on a sphere around the target's
  bounding sphere at standoff distance, looking at the centre.
- ``tripod-grid`` (tls): levelled tripods from the feasible view octree
  (core/feasible.py): inside the target when it encloses space (a room, a floor
  of rooms), over the floor below, at tripod heights; around it otherwise; never
  inside solid nor within a clearance of the surface, inside a scan area, outside
  keep-out volumes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import PlanCancelled, PlanInputError
from .geometry import nearest_triangle_distance
from .mesh import TargetMesh
from .sampling import NeighbourCells, farthest_point_indices, sample_surface
from .sensors import Sensor

METHODS = ("normal-offset", "view-sphere", "tripod-grid")
DEFAULT_METHOD = {"triangulation": "normal-offset", "camera": "normal-offset", "tls": "tripod-grid"}


@dataclass(frozen=True)
class Candidates:
    """Candidate views.

    Attributes
    ----------
    position : (v, 3) float64
    direction : (v, 3) float64, unit viewing axis
    up : (v, 3) float64, unit, perpendicular to direction
    method : str
    standoff : float, metres
    layout : str, for tripod-grid whether the grid is 'inside', 'around' or 'inside+around' the target
    connecting : int, how many of the last candidates are connecting views (core/connecting.py)
    spaces : tuple of feasible.FeasibleSpace, tripod-grid: where its tripods may stand (their union), so that
        views added later (connecting views) keep the same rules
    """

    position: np.ndarray
    direction: np.ndarray
    up: np.ndarray
    method: str
    standoff: float
    layout: str = ""
    connecting: int = 0
    spaces: tuple = ()

    def __len__(self):
        return len(self.position)


def up_vectors(direction):
    """Unit up vectors perpendicular to `direction` (v, 3), as close to world +Z as possible (view sphere)."""
    ref = np.tile([0.0, 0.0, 1.0], (len(direction), 1))
    vertical = np.abs(direction[:, 2]) > 0.999
    ref[vertical] = [0.0, 1.0, 0.0]
    up = ref - np.einsum("ij,ij->i", ref, direction)[:, None] * direction
    return up / np.linalg.norm(up, axis=1)[:, None]


# Rolls per candidate position: a triangulation head's camera sits on one side of its laser, so the four
# quarter turns are four different sensors; a camera's rectangle repeats after a half turn.
ROLLS = {"triangulation": 4, "camera": 2, "tls": 1}


# Neighbours facing the other way (the back of a sheet, the far side of a thin part) are not the same surface.
OPPOSITE = -0.9


def _footprint_sums(points, normals, weights, radius, chunk, should_cancel, progress):
    """Per sample, over the samples within `radius` whose normal is not opposite its own (n_i . n_j >
    OPPOSITE): sum of w n (3), of w (1), of w d (3), of w d d^T (6).

    d = p_j - p_i is measured from each sample itself. Only the pairs in neighbouring cells of side
    `radius` are measured; when the footprint is so wide that they are most pairs anyway, dense blocks of
    `chunk` distances are faster (and the moments come from sums about the centroid).

    Returns (n, 13) float64.
    """
    n = len(points)
    cells = NeighbourCells(points, radius)
    out = np.zeros((n, 13))
    pairs_upper = [(a, b) for a in range(3) for b in range(a, 3)]
    if cells.candidate_pairs() > n * n // 8:
        centred = points - points.mean(axis=0)
        feats = np.column_stack([normals, np.ones(n), centred] + [centred[:, a] * centred[:, b] for a, b in pairs_upper])
        feats *= weights[:, None]
        step = max(1, chunk // max(n, 1))
        for s in range(0, n, step):
            if should_cancel is not None and should_cancel():
                raise PlanCancelled("candidates cancelled")
            if progress is not None:
                progress(s / n, "footprint normals")
            d = centred[s:s + step, None, :] - centred[None]
            near = ((np.einsum("ijk,ijk->ij", d, d) <= radius * radius)
                    & (normals[s:s + step] @ normals.T > OPPOSITE)).astype(np.float64)
            acc = near @ feats
            c = centred[s:s + step]
            w, m1 = acc[:, 3], acc[:, 4:7]           # sum w, sum w q  (q about the centroid)
            out[s:s + step, :4] = acc[:, :4]
            out[s:s + step, 4:7] = m1 - w[:, None] * c
            for k, (a, b) in enumerate(pairs_upper):  # sum w (q - c)_a (q - c)_b
                out[s:s + step, 7 + k] = acc[:, 7 + k] - c[:, a] * m1[:, b] - c[:, b] * m1[:, a] + w * c[:, a] * c[:, b]
    else:
        for i, j in cells.pairs():
            if should_cancel is not None and should_cancel():
                raise PlanCancelled("candidates cancelled")
            d = points[j] - points[i]
            w = weights[j] * (np.einsum("ij,ij->i", normals[i], normals[j]) > OPPOSITE)
            cols = [w * normals[j, 0], w * normals[j, 1], w * normals[j, 2], w, w * d[:, 0], w * d[:, 1], w * d[:, 2]]
            cols += [w * d[:, a] * d[:, b] for a, b in pairs_upper]
            for k, col in enumerate(cols):
                out[:, k] += np.bincount(i, weights=col, minlength=n)
            if progress is not None and len(i):
                progress((int(i[-1]) + 1) / n, "footprint normals")
    return out


def footprint_frames(points, normals, weights, radius, chunk: int = 1_000_000, should_cancel=None, progress=None):
    """The surface at the scale of the sensor's footprint: its mean normal and its long tangent direction.

    The normal is the area-weighted mean normal of the samples within `radius`
    of each sample: on a sharp edge it leans between the two faces, so views
    there see both and can register across it. The tangent is the principal
    axis of the footprint's second moments projected on the plane across that
    normal: along a groove, a cylinder's axis, a rim. Both come from the surface
    alone, so they turn with the object.

    Returns
    -------
    normal : (n, 3) float64, unit
    tangent : (n, 3) float64, unit, perpendicular to `normal`
    """
    sums = _footprint_sums(points, normals, weights, radius, chunk, should_cancel, progress)
    out = sums[:, :3]
    length = np.linalg.norm(out, axis=1)
    flat = length < 1e-9 * max(float(weights.max()), 1e-300)      # opposite sides cancel: keep the own normal
    out[flat] = normals[flat]
    normal = out / np.linalg.norm(out, axis=1)[:, None]
    # Second moments about the footprint's own centroid, projected across the normal.
    w = np.maximum(sums[:, 3], 1e-300)
    mean = sums[:, 4:7] / w[:, None]
    moments = np.empty((len(points), 3, 3))
    for k, (a, b) in enumerate((a, b) for a in range(3) for b in range(a, 3)):
        moments[:, a, b] = moments[:, b, a] = sums[:, 7 + k] / w - mean[:, a] * mean[:, b]
    across = np.eye(3)[None] - normal[:, :, None] * normal[:, None, :]
    _, vectors = np.linalg.eigh(across @ moments @ across)
    tangent = vectors[:, :, 2]
    tangent -= np.einsum("ij,ij->i", tangent, normal)[:, None] * normal
    length = np.linalg.norm(tangent, axis=1)
    # A footprint of one sample (or a perfectly symmetric one) has no long axis: any tangent will do.
    lone = length < 1e-6
    tangent[lone] = np.cross(normal[lone], _least_aligned_axis(normal[lone]))
    return normal, tangent / np.linalg.norm(tangent, axis=1)[:, None]


def _least_aligned_axis(vectors):
    """(n, 3) the coordinate axis least aligned with each of `vectors` (n, 3)."""
    return np.eye(3)[np.argmin(np.abs(vectors), axis=1)]


def rolled(position, direction, tangent, rolls: int):
    """Each view `rolls` times, turned about its axis in equal steps from `tangent` as up.

    Parameters
    ----------
    position, direction, tangent : (n, 3) float64; `tangent` unit and perpendicular to `direction`

    Returns
    -------
    position, direction, up : (n * rolls, 3) float64, the rolls of a position next to each other
    """
    right = np.cross(direction, tangent)
    angle = 2.0 * math.pi * np.arange(rolls) / rolls
    up = np.cos(angle)[None, :, None] * tangent[:, None, :] + np.sin(angle)[None, :, None] * right[:, None, :]
    return np.repeat(position, rolls, axis=0), np.repeat(direction, rolls, axis=0), up.reshape(-1, 3)


def normal_offset(mesh: TargetMesh, sensor: Sensor, count: int, seed: int, progress=None,
                  should_cancel=None) -> Candidates:
    """Scott's candidates: p + standoff * n, looking along -n, with n the footprint-scale normal.

    Each position is taken in ROLLS[sensor.type] rolls, from the footprint's long
    tangent as up: `count` views in all at ceil(count / rolls) positions, the
    last position's rolls cut to `count`. Nothing depends on the world axes.
    """
    rolls = ROLLS[sensor.type]
    base = sample_surface(mesh, -(-count // rolls), seed=seed + 7919, oversample=4, should_cancel=should_cancel,
                          progress=None if progress is None else lambda f, t: progress(0.7 * f, t))
    if sensor.fov is None:
        # A tripod head is level: one roll, the world's up (tls).
        direction = -base.normals
        position, up = base.points + sensor.standoff * base.normals, up_vectors(direction)
    else:
        radius = sensor.standoff * math.tan(math.radians(min(sensor.fov)) / 2)
        normals, tangent = footprint_frames(
            base.points, base.normals, base.weights, radius, should_cancel=should_cancel,
            progress=None if progress is None else lambda f, t: progress(0.7 + 0.3 * f, t))
        position, direction, up = rolled(base.points + sensor.standoff * normals, -normals, tangent, rolls)
    return Candidates(position[:count], direction[:count], up[:count], "normal-offset", float(sensor.standoff))


def fibonacci_sphere(count: int):
    """(count, 3) unit vectors spread evenly over the sphere."""
    i = np.arange(count) + 0.5
    z = 1.0 - 2.0 * i / count
    phi = math.pi * (3.0 - math.sqrt(5.0)) * i
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    return np.column_stack([r * np.cos(phi), r * np.sin(phi), z])


def principal_frame(points, weights) -> np.ndarray:
    """(3, 3) rows the principal axes of the weighted points (n, 3) about their centroid, the widest spread
    first, each signed so that its third moment is >= 0, right-handed: a frame that turns with the points."""
    centre = (weights[:, None] * points).sum(axis=0) / weights.sum()
    d = points - centre
    _, axes = np.linalg.eigh((weights[:, None] * d).T @ d)
    axes = axes[:, ::-1].T.copy()
    skew = ((d @ axes.T) ** 3 * weights[:, None]).sum(axis=0)
    axes[skew < 0] *= -1.0
    axes[2] = np.cross(axes[0], axes[1])
    return axes


def view_sphere(mesh: TargetMesh, sensor: Sensor, count: int) -> Candidates:
    """Views on a sphere of radius (bounding radius + standoff) looking at the area centroid.

    Directions spread over the sphere in the target's principal frame, each in the sensor's rolls, so
    that the views turn with the target; `count` views in all (tls: one roll, the world's up).
    """
    centres = mesh.vertices[mesh.faces].mean(axis=1)
    centre = (mesh.face_areas[:, None] * centres).sum(axis=0) / mesh.area
    radius = float(np.linalg.norm(mesh.vertices - centre, axis=1).max()) + sensor.standoff
    frame = principal_frame(centres, mesh.face_areas)
    rolls = ROLLS[sensor.type]
    local = fibonacci_sphere(-(-count // rolls))
    tangent = np.cross(local, np.eye(3)[np.argmin(np.abs(local), axis=1)])
    tangent = (tangent / np.linalg.norm(tangent, axis=1)[:, None]) @ frame
    dirs = local @ frame
    position, direction, up = rolled(centre + radius * dirs, -dirs, tangent, rolls)
    if sensor.type == "tls":
        up = up_vectors(direction)
    return Candidates(position[:count], direction[:count], up[:count], "view-sphere", float(sensor.standoff))


# Rays shot from a grid point to tell free space, enclosed space and solid apart.
_PROBE_DIRECTIONS = fibonacci_sphere(26)


def classify_points(mesh: TargetMesh, caster, points):
    """Per point: fraction of probe rays that hit a front face, and whether it lies inside solid.

    A point inside solid geometry sees back faces first (the face normal points
    along the ray) in most directions.

    Returns
    -------
    enclosed : (n,) float, fraction of probe rays whose first hit is a front face
    solid : (n,) bool
    """
    n, k = len(points), len(_PROBE_DIRECTIONS)
    origins = np.repeat(points, k, axis=0)
    dirs = np.tile(_PROBE_DIRECTIONS, (n, 1))
    dist, face = caster.first_hit(origins, dirs, np.full(n * k, np.inf))
    hit = face >= 0
    facing = np.zeros(n * k)
    facing[hit] = np.einsum("ij,ij->i", mesh.face_normals[face[hit]], dirs[hit])
    back = (hit & (facing > 0)).reshape(n, k).sum(axis=1)
    front = (hit & (facing < 0)).reshape(n, k).sum(axis=1)
    return front / k, back > k // 2


def distance_to_mesh(points, mesh: TargetMesh):
    """(n,) exact distance from each of `points` (n, 3) to the mesh (every triangle; small meshes)."""
    return nearest_triangle_distance(points, mesh.vertices[mesh.faces])


def clear_of(points, mesh: TargetMesh, clearance: float):
    """(n,) bool: no triangle of `mesh` lies within `clearance` of the point.

    Triangles whose bounding sphere is farther than the clearance are skipped, so only the few
    nearby triangles of a large mesh are measured exactly.
    """
    tri = mesh.vertices[mesh.faces]
    centre = tri.mean(axis=1)
    radius = np.linalg.norm(tri - centre[:, None], axis=2).max(axis=1)
    lo, hi = mesh.bbox_min - clearance, mesh.bbox_max + clearance
    out = ~np.all((points >= lo) & (points <= hi), axis=1)          # outside the grown box: clear
    for i in np.flatnonzero(~out):
        near = np.linalg.norm(centre - points[i], axis=1) - radius < clearance
        out[i] = not near.any() or nearest_triangle_distance(points[i:i + 1], tri[near])[0] >= clearance
    return out


# The enclosure probe: at most this many points of a grid at tripod height (it only tells rooms from objects).
PROBE_POINTS = 1024
# A room whose enclosed probe points see out along this share of their probe rays is open (the Cornell box's
# missing front wall: 17 %; a closed floor of rooms: 0): it is also scanned through its opening, from around.
OPEN_SHARE = 0.05


def _escape_share(caster, points) -> float:
    """Share of the probe rays from `points` (n, 3), all but the steeply upward ones, that meet nothing (0 for
    no points): a room open at the side, not one without a ceiling (a roofless floor plan)."""
    dirs = _PROBE_DIRECTIONS[_PROBE_DIRECTIONS[:, 2] < 0.5]
    if not len(points):
        return 0.0
    k = len(dirs)
    _, face = caster.first_hit(np.repeat(points, k, axis=0), np.tile(dirs, (len(points), 1)),
                               np.full(len(points) * k, np.inf))
    return float(np.mean(face < 0))


def tripod_grid(mesh: TargetMesh, sensor: Sensor, count: int, caster, heights=None, clearance: float | None = None,
                seed: int = 0, keep_out=(), scan_area: TargetMesh | None = None, progress=None,
                should_cancel=None) -> Candidates:
    """Levelled tripods drawn from the feasible view octree (core/feasible.py; Low & Lastra).

    When at least a tenth of a probe grid inside the bounding box at tripod height (at
    mid-height in a room too low for it) is enclosed (half the probe rays or more hit
    front faces) the target is a space to scan from inside: the candidates stand in
    it, over its floors (the first surface below each). Otherwise, when fewer than
    a quarter of `count` positions are feasible inside, or when the space is open
    (OPEN_SHARE of the probe rays from inside meet nothing: a room open on one side
    is also scanned through its opening), positions around it are added: outside
    its footprint, on the ground at its lowest point. Every position is feasible: its
    height above the floor within `heights` (h_min, h_max; default 1.2-1.8 m, the
    middle preferred), at least `clearance` (default: the sensor's minimum range, at
    least 0.2 m) from every surface, not in solid, inside `scan_area` (a closed mesh)
    when given and outside every `keep_out` mesh. The positions of about four leaf
    columns per candidate are thinned to `count` spread ones (farthest-point
    selection from a seeded start). Each looks horizontally towards the bounding box's centre,
    up +Z: the tls sees 360 degrees around and its vertical field of view.

    Raises PlanInputError when a room (a space to scan from inside whose box is at least
    the sensor's minimum range on every side) has no feasible position (the message
    names the heights, the clearance and the room's size, and says when the clearance
    alone is too large for the room), or when no position is feasible at all.
    """
    from .feasible import COLUMNS_PER_CANDIDATE, DEFAULT_HEIGHTS, FeasibleSpace, check_heights, default_clearance

    heights = check_heights(DEFAULT_HEIGHTS if heights is None else heights)
    clearance = default_clearance(sensor) if clearance is None else float(clearance)
    lo, hi = mesh.bbox_min, mesh.bbox_max

    def grid(n, z):
        """About n points at height z, the centres of a grid of cells over the bounding box."""
        aspect = max(hi[0] - lo[0], 1e-9) / max(hi[1] - lo[1], 1e-9)
        nx = max(2, int(round(math.sqrt(n * aspect))))
        ny = max(2, int(round(n / nx)))
        gx, gy = np.meshgrid(lo[0] + (np.arange(nx) + 0.5) * (hi[0] - lo[0]) / nx,
                             lo[1] + (np.arange(ny) + 0.5) * (hi[1] - lo[1]) / ny, indexing="ij")
        return np.column_stack([gx.ravel(), gy.ravel(), np.full(gx.size, z)])

    def stage(a, b):
        return None if progress is None else (lambda f, t: progress(a + (b - a) * f, t))

    # Room or object: the probe stands at the preferred height, at mid-height in a room too low for it.
    preferred = 0.5 * (heights[0] + heights[1])
    room_height = hi[2] - lo[2]
    z_probe = lo[2] + (preferred if room_height - preferred >= clearance else 0.5 * room_height)
    probe = grid(min(COLUMNS_PER_CANDIDATE * count, PROBE_POINTS), z_probe)
    enclosed, solid = classify_points(mesh, caster, probe)
    # Enclosed: at least half the probe rays meet a front face (a room open on one side still is).
    inside = (enclosed >= 0.5) & ~solid
    encloses = bool(inside.mean() >= 0.1)
    layout = "inside"
    pts = np.zeros((0, 3))
    spaces = []
    if encloses:
        space = FeasibleSpace(mesh, caster, heights, clearance, keep_out, scan_area, encloses=True)
        pts = space.positions(space.octree(space.leaf_size(count), stage(0.0, 0.5), should_cancel))
        spaces.append(space)
        if len(pts) == 0 and np.all(hi - lo >= float(sensor.range[0])):
            # A room (a scanner fits in its box, as core/mesh_check.py counts rooms) with nowhere to stand.
            raise space.nothing_error(count)
    if len(pts) < max(1, count // 4) or (encloses and _escape_share(caster, probe[inside]) >= OPEN_SHARE):
        # Not a space to stand in, too cramped to stand in much, or open to the outside: add positions around.
        layout = "inside+around" if len(pts) else "around"
        margin = max(2.0 * clearance, 0.5 * mesh.diagonal, float(sensor.range[0]) + 0.5 * mesh.diagonal)
        around = FeasibleSpace(mesh, caster, heights, clearance, keep_out, scan_area, encloses=False,
                               margin=margin)
        more = around.positions(around.octree(around.leaf_size(count), stage(0.5, 1.0), should_cancel))
        spaces.append(around)
        if len(pts) + len(more) == 0:
            raise around.nothing_error(count)
        pts = np.concatenate([pts, more])
    if len(pts) > count:
        # Thin to `count` spread positions: farthest-point selection from a seeded start.
        keep, _ = farthest_point_indices(pts, count, int(np.random.default_rng(seed).integers(len(pts))))
        pts = pts[np.sort(keep)]
    centre = 0.5 * (lo + hi)
    horiz = centre - pts
    horiz[:, 2] = 0.0
    norm = np.linalg.norm(horiz, axis=1)
    direction = np.where(norm[:, None] > 1e-9, horiz / np.maximum(norm, 1e-12)[:, None], [1.0, 0.0, 0.0])
    up = np.tile([0.0, 0.0, 1.0], (len(pts), 1))
    return Candidates(pts, direction, up, "tripod-grid", float(sensor.standoff), layout, spaces=tuple(spaces))


def generate(method: str, mesh: TargetMesh, sensor: Sensor, count: int, seed: int, caster=None,
             progress=None, should_cancel=None, tripod_heights=None, clearance: float | None = None, keep_out=(),
             scan_area: TargetMesh | None = None) -> Candidates:
    """Candidates by method name (see METHODS); `progress(fraction, text)`, `should_cancel()` as in the pipeline.

    `tripod_heights`, `clearance`, `keep_out` and `scan_area` are tripod-grid's (see `tripod_grid`).
    """
    if not isinstance(count, (int, np.integer)) or count <= 0:
        raise PlanInputError(f"candidates must be a positive whole number, got {count}")
    if method == "normal-offset":
        return normal_offset(mesh, sensor, count, seed, progress, should_cancel)
    if method == "view-sphere":
        return view_sphere(mesh, sensor, count)
    if method == "tripod-grid":
        if caster is None:
            raise PlanInputError("tripod-grid candidates need a ray caster")
        return tripod_grid(mesh, sensor, count, caster, heights=tripod_heights, clearance=clearance, seed=seed,
                           keep_out=keep_out, scan_area=scan_area, progress=progress, should_cancel=should_cancel)
    raise PlanInputError(f"unknown candidate method '{method}' (choose from {', '.join(METHODS)})")
