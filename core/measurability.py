"""The measurability matrix: which candidate views measure which surface samples.

Rows are samples, columns are candidates; the matrix is kept sparse by column
(`indptr`, `indices`), as the contract's matrix dump. Evaluation order:

1. Patch culling: samples are grouped into small patches (voxel x dominant
   normal direction), each with a bounding sphere and a normal cone. Every
   (view, patch) pair is tested conservatively against range, field of view,
   incidence and density, vectorized over blocks of views x patches.
1b. With the mesh given: each distinct (position, patch) block that survives
   gets one probe ray to the patch centre; a block behind the planar polygon
   the probe hits, crossed by the whole shaft, is dropped (core/occlusion.py:
   an exact proof). A block whose probe is blocked without a proof keeps a
   disc on the wall it hit (step 2b), or where it could keep none has its
   patch split into octants, each probed and proven in turn (Figure 4's
   recursion, one level); its pairs in hidden octants are dropped before the
   exact tests. Probing stops when it saves fewer than PROBE_SAVES rays a
   probe (occlusion.BlockProofs).
2. Exact tests on the (view, sample) pairs of surviving patches, in chunks:
   range, field of view, incidence (and, for triangulation, from the camera),
   density. `pair_constraints` is the one implementation of the contract's
   cheap tests.
1c. With method="hierarchical" (and the mesh): each (emitter, patch) block with
   at least `proof_min_segments` segments that would need rays gets an
   empty-shaft proof of the far part of its segments (with the compiled kernels
   exact: the nearest triangle that may meet the cone and whose shadow from the
   emitter may hold a sample of the patch; else sphere tracing on a distance
   bound), and each pair's near part is checked against its sample's
   local clearance (core/visibility_proofs.py); a segment proven free costs no
   ray. With the kernels, what these leave of a block is decided on the
   triangles of its shaft where they are few (compiled.shaft_pairs).
2b. With the mesh: a pair whose laser segment crosses its block's disc (where
   the block's probe hit a wall without a proof, occlusion.BlockProofs) is
   blocked, with no ray.
3. Visibility rays for the survivors only (laser first, one ray per distinct
   (position, sample) of a chunk: the rolls of a position share it; the
   triangulation camera only for pairs the laser sees).

No dense views x samples float array is ever built. The work splits into cells of views
(`view_cells`), each a pure function of (mesh, samples, its views, sensor) (`compute_cell`), whose results
`combine` side by side into the whole matrix: what a distributed engine would hand out. On this machine
`compute_parallel` hands them to a thread on every core (numpy, Embree and the kernels release the GIL;
Blender's BVH tree, one Python call a ray, holds it, so its rays take turns while the rest runs alongside).

The per-pair and per-block loops (culling, the pair tests, the probes' proofs and discs, the samples'
clearance, the exact shafts, Embree's rays) run in core/kernels.py where numba is installed (core/compiled.py),
from KERNEL_MIN_PAIRS pairs on, without the GIL: the same answers as the numpy code beside them, but for the
shafts' own decisions (float64, where numpy casts a ray: a few pairs in millions apart).
"""

from __future__ import annotations

import math
import threading
import time
from concurrent.futures import FIRST_EXCEPTION, ThreadPoolExecutor, wait
from dataclasses import dataclass, replace

import numpy as np

from .candidates import Candidates
from .errors import PlanCancelled
from .geometry import rounded_down_f32, row_cross, row_norms
from . import compiled, occlusion, visibility_proofs
from .distance_field import DistanceBound
from .raycast import cores, segments_free
from .sampling import SurfaceSamples
from .sensors import Sensor
from .sparse import SparseBoolMatrix, hstack, run_indices
from .triangle_tree import TriangleTree


# Culling's patches: about this many samples each.
CULLING_PATCH_SIZE = 32
# The occlusion proofs split patches into octants when patches hold at least this many samples (median): on a
# surface an octant keeps about a quarter of them, enough that a proof saves more rays than its probe costs.
SPLIT_PATCHES_OF = 12
# Probes only when at least this share of the surface lies in planar regions a patch's shaft could fit in
# (occlusion.could_hide at the median patch radius): not on a scanned object's small curved triangles.
PROBE_AREA_SHARE = 0.05


def _dot(a, b):
    return np.einsum("ij,ij->i", a, b)


def camera_positions(sensor: Sensor, position, direction, up):
    """(n, 3) triangulation camera positions o + baseline * r, r = a x u."""
    return position + float(sensor.baseline) * row_cross(direction, up)


def pair_constraints(sensor: Sensor, p, n, o, a, u, margin: float | None = None):
    """Contract range, field-of-view, incidence and density tests on (view, sample) pairs.

    Parameters
    ----------
    p, n : (k, 3) float, sample points and unit normals
    o, a, u : (k, 3) float, view position, unit direction and up (a and u may be None for a TLS, whose
        fields of view are horizontal all round and vertical from the zenith)
    margin : frustum margin; None takes the sensor's (planning), 0 the full frustum

    Returns
    -------
    ok : (k,) bool
    """
    w = p - o
    d = row_norms(w)
    lo, hi = map(float, sensor.range)
    cos_max = math.cos(math.radians(float(sensor.max_incidence)))
    with np.errstate(divide="ignore", invalid="ignore"):
        cos_phi = -_dot(n, w) / d
    if sensor.type == "tls":
        ok = (d >= lo) & (d <= hi)
        top, bottom = (math.radians(float(x)) for x in sensor.vertical_fov)
        # The zenith angle in [top, 180 - bottom], compared as its cosine (arccos decreases).
        with np.errstate(divide="ignore", invalid="ignore"):
            cos_zenith = np.clip(w[:, 2] / d, -1.0, 1.0)
        ok &= (cos_zenith <= math.cos(top)) & (cos_zenith >= math.cos(math.pi - bottom))
    else:
        z = _dot(w, a)
        ok = (z >= lo) & (z <= hi)
        th, tv = (math.tan(x) for x in sensor.planning_half_angles(margin))
        r = row_cross(a, u)
        ok &= (np.abs(_dot(w, r)) <= z * th) & (np.abs(_dot(w, u)) <= z * tv)
    ok &= (cos_phi > 0) & (cos_phi >= cos_max)
    if sensor.type == "triangulation":
        wc = w - float(sensor.baseline) * r
        with np.errstate(divide="ignore", invalid="ignore"):
            cos_c = -_dot(n, wc) / row_norms(wc)
        ok &= (cos_c > 0) & (cos_c >= cos_max)
    if sensor.min_density:
        with np.errstate(divide="ignore", invalid="ignore"):
            ok &= cos_phi / (float(sensor.angular_step) * d) >= float(sensor.min_density)
    return ok


@dataclass(frozen=True)
class Patches:
    """Samples grouped into small patches for culling.

    Attributes
    ----------
    order : (s,) int64, sample indices grouped by patch
    start, size : (P,) int64, each patch's slice of `order`
    centre : (P, 3) float, radius : (P,) float (bounding sphere)
    normal : (P, 3) float, cone : (P,) float radians (normal cone)
    """

    order: np.ndarray
    start: np.ndarray
    size: np.ndarray
    centre: np.ndarray
    radius: np.ndarray
    normal: np.ndarray
    cone: np.ndarray
    lo: np.ndarray | None = None        # (3,) the voxel grid's corner and edge, for nested sub-patches
    edge: float = 0.0


def build_patches(points, normals, weights=None, target_size: int = 32) -> Patches:
    """Group samples by voxel (edge chosen for about `target_size` samples each) and dominant normal axis."""
    s = len(points)
    lo = points.min(axis=0)
    extent = np.maximum(points.max(axis=0) - lo, 1e-12)
    area = float(weights.sum()) if weights is not None else float(np.prod(np.sort(extent)[1:]))
    edge = max(math.sqrt(target_size * max(area, 1e-18) / s), 1e-9)
    cells = np.floor((points - lo) / edge).astype(np.int64)
    dims = cells.max(axis=0) + 1
    axis = np.argmax(np.abs(normals), axis=1)
    sign = normals[np.arange(s), axis] > 0
    key = ((cells[:, 0] * dims[1] + cells[:, 1]) * dims[2] + cells[:, 2]) * 6 + axis * 2 + sign
    order = np.argsort(key, kind="stable")
    _, start, size = np.unique(key[order], return_index=True, return_counts=True)
    patch_of = np.repeat(np.arange(len(start)), size)
    pts, nrm = points[order], normals[order]
    centre = np.add.reduceat(pts, start, axis=0) / size[:, None]
    radius = np.maximum.reduceat(np.linalg.norm(pts - centre[patch_of], axis=1), start)
    mean = np.add.reduceat(nrm, start, axis=0)
    length = np.linalg.norm(mean, axis=1)
    normal = mean / np.maximum(length, 1e-12)[:, None]
    cos = np.clip(_dot(nrm, normal[patch_of]), -1.0, 1.0)
    cone = np.maximum.reduceat(np.arccos(cos), start)
    cone[length < 1e-9] = math.pi
    return Patches(order, start, size, centre, radius, normal, cone, lo, edge)


def split_patches(points, patches: Patches) -> occlusion.SubPatches:
    """Each patch cut into the (up to 8) octants of its voxel: the next level of Figure 4's patch tree.

    The octant of a sample comes from the same (points - lo) / edge its patch's voxel came from, so every
    sub-patch lies in exactly one patch; sub-patches are numbered in their patch's order.
    """
    x = (points - patches.lo) / patches.edge
    octant = np.minimum((x - np.floor(x) >= 0.5).astype(np.int64), 1) @ np.array([1, 2, 4])
    patch_of = np.empty(len(points), dtype=np.int64)
    patch_of[patches.order] = np.repeat(np.arange(len(patches.start)), patches.size)
    key = patch_of * 8 + octant
    order = np.argsort(key, kind="stable")
    keys, start, size = np.unique(key[order], return_index=True, return_counts=True)
    pts = points[order]
    centre = np.add.reduceat(pts, start, axis=0) / size[:, None]
    radius = np.maximum.reduceat(np.linalg.norm(pts - np.repeat(centre, size, axis=0), axis=1), start)
    parent = keys // 8
    of_sample = np.empty(len(points), dtype=np.int64)
    of_sample[order] = np.repeat(np.arange(len(start)), size)
    return occlusion.SubPatches(centre, radius, size, of_sample,
                                np.searchsorted(parent, np.arange(len(patches.start) + 1)))


def _angle(x, y):
    """Angle (radians) between rows of unit `x` (..., 3) and vectors `y` (..., 3) of length > 0."""
    ny = np.linalg.norm(y, axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        c = np.einsum("...k,...k->...", x, y) / ny
    return np.arccos(np.clip(np.nan_to_num(c, nan=1.0), -1.0, 1.0))


def cull_patches(sensor: Sensor, patches: Patches, o, a, u, margin=None):
    """Conservative (view, patch) test: False only when no sample of the patch can pass.

    Parameters
    ----------
    o, a, u : (b, 3) float, a block of views

    Returns
    -------
    keep : (b, P) bool
    """
    c, rho = patches.centre[None], patches.radius[None]
    wc = c - o[:, None, :]                      # (b, P, 3)
    dc = np.linalg.norm(wc, axis=2)
    inside = dc <= rho
    with np.errstate(divide="ignore", invalid="ignore"):
        delta = np.where(inside, math.pi, np.arcsin(np.clip(rho / dc, 0.0, 1.0)))
    lo, hi = map(float, sensor.range)
    if sensor.type == "tls":
        keep = (dc + rho >= lo) & (dc - rho <= hi)
        top, bottom = (math.radians(float(x)) for x in sensor.vertical_fov)
        zen = _angle(np.array([0.0, 0.0, 1.0]), wc)
        keep &= (zen + delta >= top) & (zen - delta <= math.pi - bottom)
    else:
        zc = np.einsum("bpk,bk->bp", wc, a)
        keep = (zc + rho >= lo) & (zc - rho <= hi)
        th, tv = sensor.planning_half_angles(margin)
        cone_half = math.atan(math.hypot(math.tan(th), math.tan(tv)))
        keep &= _angle(a[:, None, :], wc) <= cone_half + delta
    slack = patches.cone[None] + delta
    max_inc = math.radians(float(sensor.max_incidence))
    keep &= _angle(patches.normal[None], -wc) <= max_inc + slack
    if sensor.type == "triangulation":
        wcam = c - camera_positions(sensor, o, a, u)[:, None, :]
        dcam = np.linalg.norm(wcam, axis=2)
        with np.errstate(divide="ignore", invalid="ignore"):
            dcam_delta = np.where(dcam <= rho, math.pi, np.arcsin(np.clip(rho / dcam, 0.0, 1.0)))
        keep &= _angle(patches.normal[None], -wcam) <= max_inc + patches.cone[None] + dcam_delta
    if sensor.min_density:
        keep &= dc - rho <= 1.0 / (float(sensor.angular_step) * float(sensor.min_density))
    return keep


# Hierarchical proofs (core/visibility_proofs.py): patches of about this many samples, the clearance searched
# around each sample out to this many median patch radii (bunny 2,000 x 2,000: 0.78 rays per pair at 4 against
# 1.17 at 2), and the distance field's voxel in median patch radii.
PROOF_PATCH_SIZE = 8
PROOF_REACH = 4.0
PROOF_VOXEL = 0.25
# A block's shaft is tried only for at least this many segments that would need rays (a ray on Blender's BVH
# tree costs about 3 us with its Python call).
PROOF_MIN_SEGMENTS = 3
# With the kernels' exact cones (about 8 us a shaft on the bunny, 2.5 on the floor of rooms, whatever the
# patch's size) larger patches pay: fewer shafts, each proving more segments, and a clearance reaching further.
# Bunny 10,000^2 on BVH, 2 threads: 24.4 s and 3.59 M rays at 8 and 3, 18.4 s and 2.51 M at 32 and 3, 18.3 s and
# 2.15 M at 32 and 2 (20.0 s at 32 and 8); 2,000^2 1.7 s at each, 205 k, 140 k and 118 k rays; the floor of rooms
# on BVH 33.2 -> 30.4 s from 8 to 32 (throwaway scripts, the same matrices). The distance bound's sphere tracing
# does not: numpy's proofs at 32 took 8.8 s on the bunny 2,000^2 against 3.2 s at 8.
PROOF_PATCH_SIZE_COMPILED = 32
PROOF_MIN_SEGMENTS_COMPILED = 2
# ... and, on a mesh of large planar regions (probes_worthwhile: a room's, whose shafts hold a few large
# triangles), a block's segments that these leave are decided on the triangles of its shaft
# (compiled.shaft_pairs) where it holds at most this many. A scanned object's shafts hold many small ones: on
# the bunny 2,000^2 they decided 0.3 segments a shaft tried, the floor of rooms' 17.
SHAFT_MAX_TRIANGLES = 64
# auto_method: the hierarchical proofs on the BVH tree from this many (sample, candidate) pairs on, up to
# where their stop per (position, patch) would outgrow the block states' bound.
HIERARCHICAL_MIN_PAIRS = 10_000_000
# ... and with the compiled kernels from this many on, where the proofs run on every core (PARALLEL_MIN_PAIRS).
HIERARCHICAL_MIN_PAIRS_COMPILED = 2_000_000
# (numpy's patches, the smaller: the kernels' make fewer stops)
HIERARCHICAL_MAX_PAIRS = PROOF_PATCH_SIZE * occlusion.MAX_BLOCK_STATES
# Threads: from this many (sample, candidate) pairs on, the views are evaluated in view cells, this many cells
# a worker (for balance: views differ in cost), on up to MAX_WORKERS threads (numpy and Embree release the GIL,
# so the cells' work runs on all cores: floor of rooms 20,000 x 3,000 on Embree, 2 cores, 7.3 s wall for 13.0 CPU s;
# benchmarks/README.md).
PARALLEL_MIN_PAIRS = 2_000_000
# The compiled kernels (core/compiled.py) from this many pairs on: below it numpy's loops take about a tenth of a
# second, less than loading numba and its cached kernels.
KERNEL_MIN_PAIRS = 1_000_000
CELLS_PER_WORKER = 4
MAX_WORKERS = 8


@dataclass(frozen=True)
class ProofGeometry:
    """What the hierarchical proofs know of the mesh and the samples, made once for all views: the far parts'
    `field` (kernels: compiled.flat_tree of the triangle tree; else the distance bound) and the samples' local
    clearance; with the kernels also the triangles' `planes` (compiled.triangle_planes) and the samples in
    their patches' order (`sorted_points` (s, 3), `order` the patches.order it was made with), for the shadow
    tests."""

    field: object
    clearance: visibility_proofs.LocalClearance
    planes: tuple | None = None
    sorted_points: np.ndarray | None = None
    order: np.ndarray | None = None

    @property
    def compiled(self) -> bool:
        """Made for the compiled kernels (the exact cones)."""
        return self.planes is not None

    @classmethod
    def of(cls, samples: SurfaceSamples, mesh, sensor: Sensor, patches: Patches, kernels: bool) -> "ProofGeometry":
        tree = TriangleTree.of(mesh.vertices, mesh.faces)
        rho = float(np.median(patches.radius))
        field = compiled.flat_tree(tree) if kernels else DistanceBound.of(mesh.vertices, mesh.faces, PROOF_VOXEL * rho)
        clearance = visibility_proofs.LocalClearance.of(tree, samples.points, samples.normals, samples.faces,
                                                        sensor.max_incidence, PROOF_REACH * rho, kernels,
                                                        field if kernels else None)
        if not kernels:
            return cls(field, clearance)
        return cls(field, clearance, compiled.triangle_planes(field),
                   np.ascontiguousarray(samples.points[patches.order]), patches.order)

    def made_for(self, patches: Patches, kernels: bool) -> bool:
        """Whether this geometry serves `patches` with or without the kernels (the shadow tests read the
        patches' samples in its order)."""
        if self.compiled != bool(kernels):
            return False
        return not kernels or self.order is patches.order or np.array_equal(self.order, patches.order)


def _proven_stops(geometry: ProofGeometry, patches, emitter, patch, eps):
    """(k,) how far from each emitter (k, 3) towards its patch (k,) the shaft is proven empty (0: not at all):
    by the distance bound's sphere tracing, or with the kernels exactly, to the nearest triangle that may meet
    the cone and whose shadow from the emitter may hold a sample of the patch (but for the segments' last
    eps / 2)."""
    if geometry.compiled:
        # A stop short of what the clearance can bridge proves nothing: the search gives up there (a patch's
        # own farthest reach instead of the limit gave up no sooner on the bunny or the floor).
        return compiled.cone_stops(geometry.field, geometry.planes, emitter, patches.centre[patch],
                                   patches.radius[patch], geometry.sorted_points, patches.start[patch],
                                   patches.size[patch], eps, geometry.clearance.limit)
    return geometry.field.cone_free(emitter, patches.centre[patch], patches.radius[patch])


def _near_free(clearance, points, rows, emitter, stop):
    """(k,) bool: pairs whose block's far part is proven (stop > 0) and whose near part the samples' local
    clearance proves free."""
    w = emitter - points
    d = np.linalg.norm(w, axis=1)
    ok = stop > 0
    out = np.zeros(len(points), dtype=bool)
    if ok.any():
        out[ok] = clearance.near_free(rows[ok], w[ok] / d[ok, None], d[ok] - stop[ok])
    return out


def _shaft_decided(geometry: ProofGeometry, patches, emitter, patch, group, points, todo, eps, min_segments,
                   stats, segment=None):
    """(k,) int8 the segments from emitter (k, 3) to points (k, 3), samples of patch (k,), decided against
    their shaft's triangles (compiled.shaft_pairs): 1 free, 2 blocked, 0 not (not in `todo` (k,) bool, or in
    a group of fewer than `min_segments` such segments, or in a shaft of more than SHAFT_MAX_TRIANGLES).
    `group` (k,) int64 keys the segments that share an emitter and a patch, `segment` (k,) int64 or None the
    same segments (the laser's of a position's rolls: decided once); `stats` counts the shafts tested and
    the distinct segments decided."""
    state = np.zeros(len(points), dtype=np.int8)
    idx = np.flatnonzero(todo)
    if not len(idx):
        return state
    if segment is not None:
        _, pick, back = np.unique(segment[idx], return_index=True, return_inverse=True)
        distinct = np.zeros(len(points), dtype=bool)
        distinct[idx[pick]] = True
        state[idx] = _shaft_decided(geometry, patches, emitter, patch, group, points, distinct, eps, min_segments,
                                    stats)[idx[pick]][back.reshape(-1)]
        return state
    idx = idx[np.argsort(group[idx], kind="stable")]
    _, start, count = np.unique(group[idx], return_index=True, return_counts=True)
    big = count >= min_segments
    if not big.any():
        return state
    start, count = start[big], count[big]
    pairs = idx[run_indices(start, count)]
    lead, q = idx[start], patch[idx[start]]
    state[pairs] = compiled.shaft_pairs(geometry.field, geometry.planes, emitter[lead], patches.centre[q],
                                        patches.radius[q], geometry.sorted_points, patches.start[q], patches.size[q],
                                        eps, np.concatenate([[0], np.cumsum(count)]), points[pairs],
                                        SHAFT_MAX_TRIANGLES)
    stats["shaft_tests"] += len(lead)
    stats["segments_decided"] += int((state[pairs] > 0).sum())
    return state


def _with_shaft_decisions(geometry, patches, emitter, patch, group, points, proven, eps, min_segments, stats,
                          segment=None):
    """(proven, known) (k,) bool: `proven` free and the segments decided free on their shafts' triangles, and
    those with the ones decided blocked (`_shaft_decided` of what `proven` leaves)."""
    state = _shaft_decided(geometry, patches, emitter, patch, group, points, ~proven, eps, min_segments, stats,
                           segment)
    return proven | (state == 1), proven | (state > 0)


def _rays_free(caster, eps, stats, emitter, points, proven, kernels, known=None):
    """(k,) bool: segments from `emitter` (k, 3) to `points` (k, 3) free; rays only where not `proven` free
    (nor `known`: proven free or blocked)."""
    if proven is None:
        stats["rays_cast"] += len(points)
        return segments_free(caster, emitter, points, eps, kernels)
    free = proven.copy()
    todo = ~(proven if known is None else known)
    free[todo] = segments_free(caster, emitter[todo], points[todo], eps, kernels)
    stats["rays_cast"] += int(todo.sum())
    stats["segments_proven"] += int(proven.sum())
    return free


def _laser_free(caster, eps, stats, o, p, position_id, s, view, row, proven, kernels, known=None):
    """(k,) bool: the laser's segments of pairs (view, row) free; views at one position (the rolls of a
    normal-offset position) share their segments, so each distinct (position, sample) costs one ray."""
    todo = np.ones(len(view), dtype=bool) if proven is None else ~(proven if known is None else known)
    free = np.ones(len(view), dtype=bool) if proven is None else proven.copy()
    key, pick, back = np.unique(position_id[view[todo]] * s + row[todo], return_index=True, return_inverse=True)
    idx = np.flatnonzero(todo)[pick]
    free[todo] = segments_free(caster, o[view[idx]], p[row[idx]], eps, kernels)[back.reshape(-1)]
    stats["rays_cast"] += len(key)
    if proven is not None:
        stats["segments_proven"] += int(proven.sum())
    return free


def kernels_for(samples: int, candidates: int) -> bool:
    """Whether `compute` runs the compiled kernels for a matrix of this size: where numba is installed, from
    KERNEL_MIN_PAIRS pairs on."""
    return samples * candidates >= KERNEL_MIN_PAIRS and compiled.available()


def auto_method(caster_name: str, samples: int, candidates: int, with_mesh: bool, kernels: bool | None = None) -> str:
    """The method that is faster for the caster of this name and this size, as measured
    (benchmarks/hierarchical.py); "culling" without the mesh. `kernels`: whether the compiled kernels run
    (None: `kernels_for`'s choice).

    The hierarchical proofs cost fixed work (each sample's clearance, the triangle tree) and about 2-9 us a
    block's shaft with the kernels, and save most rays (bunny 2,000^2: 0.25 a measurable pair against
    culling's 1.39; the floor of rooms 20,000 x 3,000: 0.17 against occlusion's 1.71). Only Blender's
    BVH tree, one Python call a ray (about 3 us), makes that pay, and only at scale: with the kernels from
    HIERARCHICAL_MIN_PAIRS_COMPILED on, where the proofs get threads (one thread each: bunny 1,000^2 0.71 s
    against culling's 0.52 s, 1,400^2 1.19 against 0.93 s; 2,000^2 1.69 s on 2 threads against
    straightforward's 2.39 s and culling's 2.02 s on one; 10,000^2 18.4 s against culling's 48.4 s at an
    earlier stop; the floor 13.2 s against straightforward's 61.2 s, occlusion's 40.2 s before its discs); in
    numpy from HIERARCHICAL_MIN_PAIRS on. On Embree (0.2-0.4 us a ray) culling is faster at every size
    measured (the floor: 3.59 s with its probes and discs, the hierarchical proofs 9.66 s). Above
    HIERARCHICAL_MAX_PAIRS its per (position, patch) stops would outgrow occlusion.MAX_BLOCK_STATES.
    """
    pairs = samples * candidates
    if kernels is None:
        kernels = kernels_for(samples, candidates)
    least = HIERARCHICAL_MIN_PAIRS_COMPILED if kernels else HIERARCHICAL_MIN_PAIRS
    if with_mesh and caster_name == "bvh" and least <= pairs <= HIERARCHICAL_MAX_PAIRS:
        return "hierarchical"
    return "culling"


def patches_for(samples: SurfaceSamples, method: str, kernels: bool = False) -> Patches:
    """The patches `compute` groups the samples into for `method` ("culling" or "hierarchical"), with the
    compiled kernels or without."""
    if method == "hierarchical":
        size = PROOF_PATCH_SIZE_COMPILED if kernels else PROOF_PATCH_SIZE
    else:
        size = CULLING_PATCH_SIZE
    return build_patches(samples.points, samples.normals, samples.weights, target_size=size)


def proof_min_segments_for(kernels: bool) -> int:
    """The fewest segments needing rays for which the hierarchical method tries a block's shaft."""
    return PROOF_MIN_SEGMENTS_COMPILED if kernels else PROOF_MIN_SEGMENTS


def probes_worthwhile(mesh, patches: Patches) -> bool:
    """Whether enough of the surface lies in planar regions a median patch's shaft could fit in
    (PROBE_AREA_SHARE) for the occlusion probes to pay."""
    return occlusion.could_hide(mesh, float(np.median(patches.radius))) >= PROBE_AREA_SHARE


def workers_for(thread_safe: bool, samples: int, candidates: int, method: str = "culling",
                holds_gil: bool = False) -> int:
    """Threads for a matrix of this size: all cores (up to MAX_WORKERS) from PARALLEL_MIN_PAIRS pairs on, when
    the caster may be shared between threads (its `thread_safe`); else one. A caster whose rays hold the GIL
    (its `holds_gil`: Blender's BVH tree) gets threads only for the hierarchical proofs, whose shafts run
    alongside its rays: with culling, nearly all rays, threads only take turns (bunny 10,000^2 on 2 threads
    57.5 s against 54.0 s on one; hierarchical 30.9 s against 44.7 s, before the rays went 1,024 at a time)."""
    if not thread_safe or samples * candidates < PARALLEL_MIN_PAIRS or (holds_gil and method != "hierarchical"):
        return 1
    return max(1, min(MAX_WORKERS, cores()))


def _tested_pairs(sensor, margin, stats, p, n, o, a, u, patches, vi, pi, sizes, first, last, split, prover,
                  position_id):
    """numpy's compiled.block_survivors: the pairs of blocks first..last that pass `pair_constraints`, the
    split blocks' pairs in hidden octants dropped first; (view, row, block, and their p, o, a, u rows)."""
    sz = sizes[first:last]
    view = np.repeat(vi[first:last], sz)
    row = patches.order[run_indices(patches.start[pi[first:last]], sz)]
    block_of = np.repeat(np.arange(first, last), sz)
    if split is not None and split[first:last].any():
        # Pairs in an octant proven hidden go before any test, as a hidden block's do.
        behind = np.repeat(split[first:last], sz)
        behind[behind] = prover.sub_hidden(position_id[view[behind]], row[behind])
        stats["pairs_hidden"] += int(behind.sum())
        view, row, block_of = view[~behind], row[~behind], block_of[~behind]
    # Each pair's operands gathered once, for the tests and the rays (the TLS needs no axis or up).
    pv, ov = p[row], o[view]
    av, uv = (None, None) if sensor.type == "tls" else (a[view], u[view])
    ok = pair_constraints(sensor, pv, n[row], ov, av, uv, margin)
    if av is not None:
        av, uv = av[ok], uv[ok]
    return view[ok], row[ok], block_of[ok], pv[ok], ov[ok], av, uv


def compute(samples: SurfaceSamples, candidates: Candidates, sensor: Sensor, caster, eps: float,
            margin: float | None = None, progress=None, should_cancel=None,
            block_entries: int = 250_000, chunk_pairs: int = 100_000, check_pairs=None,
            mesh=None, method: str = "culling", workers: int | None = None,
            patches: Patches | None = None, kernels: bool | None = None,
            proof_min_segments: int | None = None,
            proof_geometry: "ProofGeometry | None" = None) -> SparseBoolMatrix:
    """Measurability matrix of `candidates` (columns) over `samples` (rows).

    Parameters
    ----------
    samples : SurfaceSamples (s rows)
    candidates : Candidates (v columns)
    sensor : Sensor
    caster : ray caster with ``first_hit``
    eps : visibility tolerance (contract: 1e-4 x bounding-box diagonal)
    margin : frustum margin; None = the sensor's (planning), 0 = full frustum (verification)
    progress : callable(fraction, text) or None
    should_cancel : callable() -> bool or None; True raises PlanCancelled
    check_pairs : callable(found, views_done, views) or None, called after each chunk with the measurable
        pairs found so far; it raises to stop a matrix that grows past the memory (core/budget.py)
    mesh : TargetMesh whose triangles `caster` casts against, or None; with it, (position, patch) blocks
        behind one planar occluder are proven hidden by one probe ray each (core/occlusion.py)
    method : "culling", or "hierarchical" (needs `mesh`): (emitter, patch) blocks are also proven visible
        without rays where their shaft is empty (core/visibility_proofs.py); "auto": `auto_method`'s choice
    workers : threads, each evaluating view cells in turn (`compute_parallel`); None: `workers_for`'s choice
    patches : the samples' `patches_for(samples, method, kernels)`, when the caller has them
        (compute_parallel's cells share one build)
    kernels : expand and test the pairs in core/compiled.py's kernels (the same pairs); None: where numba is
        installed, from KERNEL_MIN_PAIRS pairs on
    proof_min_segments : the hierarchical method tries a block's shaft for at least this many segments that
        would need rays (1: every block's, the fewest rays); None: `proof_min_segments_for(kernels)`
    proof_geometry : the hierarchical method's `ProofGeometry.of(samples, mesh, sensor, patches, kernels)`,
        when the caller has it (compute_parallel's cells share one)
    """
    t0 = time.perf_counter()
    p, n = samples.points, samples.normals
    o, a, u = candidates.position, candidates.direction, candidates.up
    s, v = len(p), len(o)
    if kernels is None:
        kernels = kernels_for(s, v)
    if method == "auto":
        method = auto_method(getattr(caster, "name", ""), s, v, mesh is not None, kernels)
    if method not in ("culling", "hierarchical"):
        raise ValueError(f"unknown measurability method {method!r} (auto, culling, hierarchical)")
    if method == "hierarchical" and mesh is None:
        raise ValueError("the hierarchical method needs the mesh the caster casts against")
    if patches is None:
        patches = patches_for(samples, method, kernels)
    if proof_min_segments is None:
        proof_min_segments = proof_min_segments_for(kernels)
    if workers is None:
        workers = workers_for(getattr(caster, "thread_safe", False), s, v, method,
                              getattr(caster, "holds_gil", False))
    if workers > 1 and v > 1:
        return compute_parallel(samples, candidates, sensor, caster, eps, workers, margin=margin,
                                progress=progress, should_cancel=should_cancel, block_entries=block_entries,
                                chunk_pairs=chunk_pairs, check_pairs=check_pairs, mesh=mesh, method=method,
                                patches=patches, kernels=kernels, proof_min_segments=proof_min_segments,
                                proof_geometry=proof_geometry)
    proofs = method == "hierarchical"
    positions, position_id = np.unique(o, axis=0, return_inverse=True)
    position_id = position_id.reshape(-1).astype(np.int64)
    P = len(patches.start)
    shared_positions = len(positions) < v        # rolls of one position: their laser rays are shared
    cell_radius = float(sensor.baseline) if sensor.type == "triangulation" else 0.0
    prover = None
    planar = mesh is not None and probes_worthwhile(mesh, patches)     # the probes' and the shafts' tests pay
    if planar and len(positions) * P <= occlusion.MAX_BLOCK_STATES:
        sub = split_patches(p, patches) if np.median(patches.size) >= SPLIT_PATCHES_OF else None
        prover = occlusion.BlockProofs(mesh.occluders, caster, positions, cell_radius, patches, sub, eps, kernels)
    block = max(1, block_entries // max(P, 1))
    stats = dict(method=method, kernels="numba" if kernels else "numpy", samples=s, candidates=v, patches=P,
                 pairs_total=s * v, pairs_after_culling=0, pairs_after_tests=0, rays_cast=0, pairs_measurable=0,
                 probes_cast=0, blocks_hidden=0, pairs_hidden=0, pairs_behind_discs=0, seconds_culling=0.0,
                 seconds_occlusion=0.0, seconds_tests=0.0, seconds_visibility=0.0)
    rows_out, cols_out = [], []
    found = 0
    sorted_samples = (p[patches.order], n[patches.order]) if kernels else None
    two_emitters = sensor.type == "triangulation"
    if proofs:
        t = time.perf_counter()
        if proof_geometry is None:
            proof_geometry = ProofGeometry.of(samples, mesh, sensor, patches, kernels)
        elif not proof_geometry.made_for(patches, kernels):
            # The shadow tests read the patches' samples: another patching's would make unsound stops.
            raise ValueError("proof_geometry was made for other patches or kernels than this call's")
        clearance = proof_geometry.clearance
        # Per (position, patch): the laser's far part, -1 not tried yet, else the stop distance (0 = unproven).
        laser_stop = np.full((len(positions), P), -1.0, dtype=np.float32)
        sample_patch = np.empty(s, dtype=np.int64)
        sample_patch[patches.order] = np.repeat(np.arange(P), patches.size)
        # blocks_tried: the shafts tried, the laser's per (position, patch) and the camera's per (view, patch);
        # segments_proven: the segments free without a ray (by a shaft and the clearance, or decided free on
        # the shaft's triangles), counted by pair; shaft_tests: the groups of segments tested on their shaft's
        # triangles (_shaft_decided), segments_decided: the distinct segments so decided, free or blocked.
        stats.update(segments_proven=0, blocks_tried=0, shaft_tests=0, segments_decided=0,
                     seconds_proofs=time.perf_counter() - t)
        # The same for every cell of a problem (its patches), whatever the cut.
        shafts_decide = proof_geometry.compiled and planar
    for v0 in range(0, v, block):
        if should_cancel is not None and should_cancel():
            raise PlanCancelled("measurability cancelled")
        v1 = min(v, v0 + block)
        t = time.perf_counter()
        if kernels:
            vi, pi = compiled.culled_blocks(sensor, patches, o[v0:v1], a[v0:v1], u[v0:v1], margin)
        else:
            vi, pi = np.nonzero(cull_patches(sensor, patches, o[v0:v1], a[v0:v1], u[v0:v1], margin))
        vi += v0
        stats["seconds_culling"] += time.perf_counter() - t
        split = None
        if prover is not None and len(vi):
            t = time.perf_counter()
            behind = prover.hidden(position_id[vi], pi)
            stats["pairs_hidden"] += int(patches.size[pi[behind]].sum())
            vi, pi = vi[~behind], pi[~behind]
            split = prover.split(position_id[vi], pi) if prover.sub is not None else None
            stats["seconds_occlusion"] += time.perf_counter() - t
        if proofs:
            # Each block's shaft is tried when a pair of it first needs a ray: the laser's per (position,
            # patch), kept for the position's other views; the camera's per (view, patch), NaN until tried.
            block_camera = np.full(len(vi), np.nan) if two_emitters else None
        sizes = patches.size[pi]
        stats["pairs_after_culling"] += int(sizes.sum())
        ends = np.cumsum(sizes)
        first = 0
        while first < len(pi):
            # Expand a run of surviving patches to at most `chunk_pairs` (view, sample) pairs.
            base = ends[first - 1] if first else 0
            last = max(first + 1, int(np.searchsorted(ends, base + chunk_pairs, side="right")))
            t = time.perf_counter()
            if kernels:
                # One compiled pass over the run's pairs: the split blocks' hidden octants, then the tests.
                view, row, block_of, hidden = compiled.block_survivors(
                    sensor, margin, vi[first:last], pi[first:last], patches, p, n, o, a, u,
                    split[first:last] if split is not None else None, position_id[vi[first:last]], prover,
                    sorted_samples)
                stats["pairs_hidden"] += hidden
                block_of += first
                pv, ov = p[row], o[view]
                av, uv = (a[view], u[view]) if two_emitters else (None, None)
            else:
                view, row, block_of, pv, ov, av, uv = _tested_pairs(
                    sensor, margin, stats, p, n, o, a, u, patches, vi, pi, sizes, first, last, split, prover,
                    position_id)
            if prover is not None and len(view):
                # Pairs whose laser segment meets the wall beside their block's probe (its disc) need no ray.
                t_discs = time.perf_counter()
                behind = prover.pairs_behind(position_id[view], pi[block_of], pv)
                if behind.any():
                    keep = ~behind
                    view, row, block_of, pv, ov = view[keep], row[keep], block_of[keep], pv[keep], ov[keep]
                    if av is not None:
                        av, uv = av[keep], uv[keep]
                    stats["pairs_behind_discs"] += int(behind.sum())
                    stats["pairs_after_tests"] += int(behind.sum())
                t += time.perf_counter() - t_discs             # the occlusion's time, not the tests'
                stats["seconds_occlusion"] += time.perf_counter() - t_discs
            proven = known = None
            if proofs:
                t_proofs = time.perf_counter()
                pos = position_id[vi[block_of]]
                fresh = laser_stop[pos, pi[block_of]] < 0
                if fresh.any():
                    # Blocks with fewer than proof_min_segments segments (a position's rolls share theirs) are
                    # left to their rays: below that a shaft costs more than the rays it could save. Judged on
                    # the block's first chunk and kept (its pairs rarely span two).
                    segment = np.unique(pos[fresh] * s + row[fresh])
                    seg_pos, seg_row = np.divmod(segment, s)
                    key, count = np.unique(seg_pos * P + sample_patch[seg_row], return_counts=True)
                    laser_stop[key // P, key % P] = 0.0
                    key = key[count >= proof_min_segments]
                    laser_stop[key // P, key % P] = rounded_down_f32(
                        _proven_stops(proof_geometry, patches, positions[key // P], key % P, eps))
                    stats["blocks_tried"] += len(key)
                proven = _near_free(clearance, pv, row, ov, laser_stop[pos, pi[block_of]].astype(np.float64))
                if shafts_decide:
                    # What the shafts and the clearance leave, decided on the shaft's few triangles.
                    proven, known = _with_shaft_decisions(proof_geometry, patches, ov, pi[block_of],
                                                          pos * P + pi[block_of], pv, proven, eps,
                                                          proof_min_segments, stats,
                                                          pos * s + row if shared_positions else None)
                t += time.perf_counter() - t_proofs            # the proofs' time is theirs, not the tests'
                stats["seconds_proofs"] += time.perf_counter() - t_proofs
            stats["pairs_after_tests"] += len(row)
            stats["seconds_tests"] += time.perf_counter() - t
            t = time.perf_counter()
            if shared_positions:
                free = _laser_free(caster, eps, stats, o, p, position_id, s, view, row, proven, kernels, known)
            else:
                free = _rays_free(caster, eps, stats, ov, pv, proven, kernels, known)
            if two_emitters:
                view, row, pv = view[free], row[free], pv[free]
                cam = camera_positions(sensor, ov[free], av[free], uv[free])
                proven = known = None
                if proofs:
                    t_proofs = time.perf_counter()
                    blocks = block_of[free]
                    fresh, count = np.unique(blocks[np.isnan(block_camera[blocks])], return_counts=True)
                    block_camera[fresh] = 0.0
                    fresh = fresh[count >= proof_min_segments]
                    block_camera[fresh] = _proven_stops(proof_geometry, patches, camera_positions(
                        sensor, o[vi[fresh]], a[vi[fresh]], u[vi[fresh]]), pi[fresh], eps)
                    stats["blocks_tried"] += len(fresh)
                    proven = _near_free(clearance, pv, row, cam, block_camera[blocks])
                    if shafts_decide:
                        proven, known = _with_shaft_decisions(proof_geometry, patches, cam, pi[blocks], blocks, pv,
                                                              proven, eps, proof_min_segments, stats)
                    t += time.perf_counter() - t_proofs        # not the visibility rays'
                    stats["seconds_proofs"] += time.perf_counter() - t_proofs
                free = _rays_free(caster, eps, stats, cam, pv, proven, kernels, known)
            rows_out.append(row[free].astype(np.int32))
            cols_out.append(view[free].astype(np.int32))
            stats["seconds_visibility"] += time.perf_counter() - t
            found += len(rows_out[-1])
            if check_pairs is not None:
                check_pairs(found, int(vi[last - 1]) + 1, v)
            first = last
            if should_cancel is not None and should_cancel():
                raise PlanCancelled("measurability cancelled")
            if progress is not None and first < len(pi):
                # Views of the block are in order, so the pairs done tell how far the block is.
                done = v0 + (v1 - v0) * float(ends[first - 1]) / float(ends[-1])
                progress(done / v, f"{int(done)}/{v} views")
        if progress is not None:
            progress(v1 / v, f"{v1}/{v} views")
    if prover is not None:
        stats.update(probes_cast=prover.probes + prover.sub_probes, blocks_hidden=prover.blocks_hidden,
                     sub_probes_cast=prover.sub_probes, sub_blocks_hidden=prover.sub_blocks_hidden)
    stats["rays_cast"] += stats["probes_cast"]
    rows = np.concatenate(rows_out) if rows_out else np.zeros(0, dtype=np.int64)
    cols = np.concatenate(cols_out) if cols_out else np.zeros(0, dtype=np.int64)
    stats["pairs_measurable"] = len(rows)
    stats["seconds"] = time.perf_counter() - t0
    return SparseBoolMatrix.from_pairs(rows, cols, s, v, stats)


def view_cells(candidates: Candidates, views_per_cell: int) -> list:
    """The candidates cut into runs of about `views_per_cell` views, each a cell of independent work.

    A cut falls only where the position changes, so the rolls of a position (which share their laser rays)
    stay in one cell. Returns a list of (start, stop) index pairs covering 0..v in order.
    """
    v = len(candidates)
    if v == 0:
        return []
    step = max(1, int(views_per_cell))
    fresh = np.ones(v, dtype=bool)
    fresh[1:] = np.any(candidates.position[1:] != candidates.position[:-1], axis=1)
    starts = np.flatnonzero(fresh)                   # where a position's run of views begins
    cuts = [0]
    for target in range(step, v, step):
        i = int(np.searchsorted(starts, target))
        if i < len(starts) and starts[i] > cuts[-1]:
            cuts.append(int(starts[i]))
    cuts = sorted(set(cuts))
    return list(zip(cuts, cuts[1:] + [v]))


def compute_cell(samples: SurfaceSamples, candidates: Candidates, cell, sensor: Sensor, caster, eps: float,
                 mesh=None, method: str = "auto", **kwargs) -> SparseBoolMatrix:
    """The columns of the views candidates[start:stop] (`cell` = (start, stop), from `view_cells`).

    A pure function of (mesh, samples, the cell's views, sensor): nothing is shared between cells, so they can
    be evaluated in any order, in other processes or on other machines, and `combine` of their results in
    cell order is `compute` over all the views (the same matrix; only the work counted in the stats differs,
    e.g. probes the cells repeat for positions they share with none).
    """
    start, stop = cell
    # The whole problem's choices, so that every cell runs the same method with the same kernels (they set the
    # patches and the shafts' rules).
    if kwargs.get("kernels") is None:
        kwargs["kernels"] = kernels_for(len(samples.points), len(candidates))
    if method == "auto":
        method = auto_method(getattr(caster, "name", ""), len(samples.points), len(candidates), mesh is not None,
                             kwargs["kernels"])
    part = replace(candidates, position=candidates.position[start:stop], direction=candidates.direction[start:stop],
                   up=candidates.up[start:stop], connecting=0)
    kwargs.setdefault("workers", 1)
    return compute(samples, part, sensor, caster, eps, mesh=mesh, method=method, **kwargs)


def compute_parallel(samples: SurfaceSamples, candidates: Candidates, sensor: Sensor, caster, eps: float,
                     workers: int, progress=None, should_cancel=None, check_pairs=None, **kwargs) -> SparseBoolMatrix:
    """`compute` over view cells (`view_cells`, CELLS_PER_WORKER a worker) on `workers` threads: the same matrix.

    Progress and the pair budget (`check_pairs`) see all cells' views and pairs together. The first error
    in any cell (a cancel, the budget) stops the others at their next check and is raised once they have
    stopped. The stats add up the cells' work (their seconds_* are the threads' seconds together); "seconds"
    is the wall time, "workers" and "view_cells" say how it was cut.
    """
    t0 = time.perf_counter()
    v = len(candidates)
    cells = view_cells(candidates, -(-v // (CELLS_PER_WORKER * workers)))
    # What every cell would build alike, built once: the patches (if the caller has none), the hierarchical
    # proofs' geometry, and the mesh's planes and regions (cached on the mesh) before the threads would race to
    # make them.
    if kwargs.get("kernels") is None:                  # as compute decides it, for all cells alike
        kwargs["kernels"] = kernels_for(len(samples.points), v)
    if kwargs.get("patches") is None:
        kwargs["patches"] = patches_for(samples, kwargs.get("method", "culling"), kwargs["kernels"])
    mesh = kwargs.get("mesh")
    proof_seconds = 0.0
    if kwargs.get("method") == "hierarchical" and kwargs.get("proof_geometry") is None:
        t = time.perf_counter()
        kwargs["proof_geometry"] = ProofGeometry.of(samples, mesh, sensor, kwargs["patches"], kwargs["kernels"])
        proof_seconds = time.perf_counter() - t
    if mesh is not None and probes_worthwhile(mesh, kwargs["patches"]):
        mesh.occluders
    lock = threading.Lock()
    done = [0.0] * len(cells)          # views done per cell
    found = [0] * len(cells)           # measurable pairs found per cell
    failure = []

    def stopped():
        return bool(failure) or (should_cancel is not None and should_cancel())

    def run(i):
        start, stop = cells[i]

        def cell_progress(fraction, text):
            with lock:
                done[i] = max(done[i], fraction * (stop - start))
                total = sum(done)
                if progress is not None:
                    progress(total / v, f"{int(total)}/{v} views")

        def cell_pairs(pairs, views_done, views):
            with lock:
                found[i] = pairs
                done[i] = max(done[i], float(views_done))
                if check_pairs is not None:
                    check_pairs(sum(found), int(sum(done)), v)

        try:
            return compute_cell(samples, candidates, cells[i], sensor, caster, eps, progress=cell_progress,
                                should_cancel=stopped, check_pairs=cell_pairs, workers=1, **kwargs)
        except BaseException as error:
            with lock:
                failure.append(error)
            raise

    pool = ThreadPoolExecutor(max_workers=workers)
    futures = []
    try:
        futures = [pool.submit(run, i) for i in range(len(cells))]
        # In short waits: a blocking one could not take Ctrl-C (on Windows, or at all from interrupt_main).
        while not failure and wait(futures, timeout=0.1, return_when=FIRST_EXCEPTION).not_done:
            pass
    except BaseException:
        # Interrupted while waiting (Ctrl-C in a script): the cells stop at their next check.
        failure.append(PlanCancelled("measurability interrupted"))
        raise
    finally:
        pool.shutdown(wait=True, cancel_futures=bool(failure))   # after a failure, cells not started never start
        # A thread interrupted while starting is not the pool's to join: wait for its cell too, so that
        # nothing runs on once this returns or raises (a cancelled cell never counts as done for `wait`).
        wait([future for future in futures if not future.cancelled()])
    if failure:
        raise failure[0]
    matrix = combine(future.result() for future in futures)
    matrix.stats.update(seconds=time.perf_counter() - t0, workers=workers, view_cells=len(cells))
    if "seconds_proofs" in matrix.stats:
        matrix.stats["seconds_proofs"] += proof_seconds      # the geometry the cells shared
    return matrix


def combine(parts) -> SparseBoolMatrix:
    """The cells' matrices (samples x their views, in cell order) side by side: samples x all views."""
    parts = list(parts)
    if not parts:
        raise ValueError("no cells to combine")
    return hstack(*parts)
