"""Verified coverage: a plan's views scanned against the fine model (Scott, Roth & Rivest, Figures 3 and 7).

`verify_plan(doc, mesh, caster)` simulates every view of a checked view-plan document in plan order
(`core.simulate.scan`: the sensor's own scan pattern, the full frustum, the planning constraints) against
the fine mesh and measures what the scans cover:

- **the verified rule**: a face (a side of it: a two-sided face has two, as the planner's sampling counts
  them) is *verified* when at least one scan point lands on it, where a point is a ray of the pattern whose
  first hit passes every constraint of the sensor model with the full frustum: range, field of view,
  incidence (from the laser and, for triangulation, from the camera), visibility (from the laser by
  construction; from the triangulation camera by a second ray with the contract's eps = 1e-4 x the diagonal
  of the plan target's bounding box) and, when the sensor has `min_density`, the contract's density at that
  point, ``cos phi / (angular_step d) >= min_density`` with the sensor's real angular step (a subsampled
  pattern still tests the density of the full one). One point is enough because the predicate is the one
  the planner estimates coverage with (a sample is covered when one view measures it); the fine faces play
  the planner's samples. A dropped point (dropout) does not count; range noise moves points along their ray
  but not off the face their ray hit.
- ``area_fraction_verified`` = verified area / the area as a scanner sees it (one-sided area plus twice the
  two-sided area, as `core.sampling.scanned_area`): the denominator of the plan's estimated coverage.
- ``progression``: after each view i, ``estimated`` (the plan's own ``coverage_after``) and ``verified``
  (the fraction after views 0..i): Scott's Figure 7.
- ``uncovered``: the connected patches (faces sharing an edge, front with front, back with back) of the
  faces not verified, each with its face count, area and area-weighted centroid, largest first.

With `registration` settings (`core.icp.RegistrationSettings`) every registration edge (a, b) of the plan is
then registered by point-to-plane ICP, scan b to scan a, from the true pose perturbed
(`core.icp.register_edges`): the block's ``registration`` sub-block, per edge the pose error ICP ends with,
its residual and iterations, the overlap, and the motions the overlap leaves unconstrained. The normals are
those of the fine faces the rays hit (``normals="faces"``) or estimated from each scan's points (``"points"``).

Before any ray is cast the fine mesh must overlap the plan's target and be of about its size
(`check_overlap`): a mesh in other units or another place is refused with both bounding boxes.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from .errors import PlanCancelled, PlanInputError
from .icp import Cloud, RegistrationSettings, register_edges
from .mesh_check import EdgeTable
from .plan import validate_document
from .registration import connected_roots
from .sampling import scanned_area
from .sensors import Sensor
from .simulate import DEFAULT_MAX_RAYS, View, auto_stride, scan

# The fine mesh's bounding-box diagonal may differ from the plan target's by at most this factor.
SIZE_FACTOR = 2.0

RULE = ("a face side is verified when at least one simulated scan point (full frustum; range, field of view, "
        "incidence, visibility and, with min_density, the point's density) lies on it")


@dataclass(frozen=True)
class Verification:
    """The result of `verify_plan`.

    Attributes
    ----------
    block : dict, the document's `verification` block (plain JSON types)
    verified : (s,) bool, per face side: faces 0..m-1 (fronts), then the backs of the two-sided faces
    side_face : (s,) int64, the face of each side
    side_area : (s,) float64
    first_view : (s,) int64, the first view that verified each side (-1: none)
    """

    block: dict
    verified: np.ndarray
    side_face: np.ndarray
    side_area: np.ndarray
    first_view: np.ndarray


def plan_views(doc) -> list:
    """The plan's views in acquisition order, as `core.simulate.View`."""
    return [View.of(v["id"], v["position"], v["direction"], v["up"]) for v in doc["views"]]


def _box(lo, hi):
    return "[" + ", ".join(f"{x:.4g}" for x in lo) + "]..[" + ", ".join(f"{x:.4g}" for x in hi) + "]"


def check_overlap(doc, mesh, hint: str = "see --scale") -> None:
    """Refuse a fine mesh whose bounding box misses the plan target's, or whose size differs from it by more
    than SIZE_FACTOR (different units or place), with both boxes in the message (PlanInputError; `hint` says
    what to change: the command line's --scale, the object's scale in Blender)."""
    t = doc["target"]
    p_lo, p_hi = np.asarray(t["bbox_min"], dtype=np.float64), np.asarray(t["bbox_max"], dtype=np.float64)
    f_lo, f_hi = mesh.bbox_min, mesh.bbox_max
    boxes = (f"fine mesh box {_box(f_lo, f_hi)} m, plan target box {_box(p_lo, p_hi)} m")
    p_size, f_size = float(np.linalg.norm(p_hi - p_lo)), float(np.linalg.norm(f_hi - f_lo))
    tol = 1e-6 * max(p_size, f_size)
    if np.any(f_lo > p_hi + tol) or np.any(p_lo > f_hi + tol):
        raise PlanInputError(f"the fine mesh does not overlap the plan's target (different units or place? "
                             f"{hint}): {boxes}")
    ratio = f_size / p_size if p_size > 0 else math.inf
    if not 1 / SIZE_FACTOR <= ratio <= SIZE_FACTOR:
        raise PlanInputError(f"the fine mesh is {ratio:.3g} times the size of the plan's target (different units? "
                             f"{hint}): {boxes}")


def face_sides(mesh):
    """The surface as a scanner sees it, side by side.

    Returns
    -------
    side_face : (s,) int64, the fronts of faces 0..m-1, then the backs of the two-sided faces
    back_side : (m,) int64, the side index of each face's back (-1: one-sided)
    """
    m = len(mesh.faces)
    two = np.flatnonzero(mesh.two_sided)
    back_side = np.full(m, -1, dtype=np.int64)
    back_side[two] = m + np.arange(len(two))
    return np.concatenate([np.arange(m), two]).astype(np.int64), back_side


def face_pairs(faces):
    """Faces sharing an edge (on a non-manifold edge, every face with the edge's first): a (e,), b (e,)."""
    edges = EdgeTable(np.asarray(faces, dtype=np.int64))
    first = edges.order[edges.start[edges.edge_of[edges.order]]]
    a, b = edges.order // 3, first // 3
    keep = a != b
    return a[keep], b[keep]


def uncovered_regions(mesh, verified, pairs=None) -> list:
    """Connected patches of the face sides not verified, largest area first.

    Parameters
    ----------
    mesh : TargetMesh
    verified : (s,) bool, per side (`face_sides`)
    pairs : (a (e,), b (e,)) faces sharing an edge (`face_pairs`), computed when None

    Returns
    -------
    list of {faces, area, centroid}: sides in the patch, their area (m^2), area-weighted centroid (3,)
    """
    side_face, back_side = face_sides(mesh)
    open_ = ~np.asarray(verified, dtype=bool)
    if not open_.any():
        return []
    a, b = face_pairs(mesh.faces) if pairs is None else pairs
    ends = [(a, b)]
    both = (back_side[a] >= 0) & (back_side[b] >= 0)
    ends.append((back_side[a[both]], back_side[b[both]]))
    sa = np.concatenate([e[0] for e in ends])
    sb = np.concatenate([e[1] for e in ends])
    keep = open_[sa] & open_[sb]
    nodes = np.flatnonzero(open_)
    local = np.full(len(open_), -1, dtype=np.int64)
    local[nodes] = np.arange(len(nodes))
    root = connected_roots(len(nodes), local[sa[keep]], local[sb[keep]])
    _, label = np.unique(root, return_inverse=True)
    faces = side_face[nodes]
    area = mesh.face_areas[faces]
    centre = mesh.vertices[mesh.faces[faces]].mean(axis=1)
    count = np.bincount(label)
    total = np.bincount(label, weights=area)
    centroid = np.stack([np.bincount(label, weights=area * centre[:, c]) for c in range(3)], axis=1)
    centroid /= total[:, None]
    order = np.lexsort((-count, -total))
    return [{"faces": int(count[i]), "area": float(total[i]), "centroid": [float(x) for x in centroid[i]]}
            for i in order]


def scan_cloud(scan_points, view, mesh, settings: RegistrationSettings) -> Cloud:
    """A simulated scan as an ICP cloud: its points with the normals of the fine faces its rays hit (turned on
    a face's back), or estimated from the points (settings.normals == 'points'); the view's position as the
    viewpoint."""
    if settings.normals == "points":
        return Cloud.with_pca_normals(scan_points.points, view.position, settings.neighbours)
    normals = mesh.face_normals[scan_points.faces] * np.where(scan_points.back, -1.0, 1.0)[:, None]
    return Cloud(scan_points.points, normals, settings.neighbours)


def verify_plan(doc, mesh, caster, *, stride=None, max_rays: int = DEFAULT_MAX_RAYS, noise: float = 0.0,
                dropout: float = 0.0, seed: int = 0, margin: float = 0.0, on_scan=None, progress=None,
                should_cancel=None, registration: RegistrationSettings | None = None) -> Verification:
    """Simulate every view of the plan `doc` against the fine `mesh` and measure the verified coverage.

    Parameters
    ----------
    doc : dict, a view-plan document (checked here with `core.plan.validate_document`)
    mesh : TargetMesh, the fine model (in the plan's units and place)
    caster : a ray caster on `mesh` (its `name` is recorded)
    stride : int >= 1, or None for `core.simulate.auto_stride` per view with `max_rays`
    noise, dropout : range noise sigma (metres) and point loss probability, from numpy's Generator(seed)
    margin : frustum margin of the simulation (0, the full frustum, is verification's)
    on_scan : callable(ScanPoints) or None, called after each view (to write its point cloud)
    progress : callable(fraction, text) or None; should_cancel : callable() -> bool or None
    registration : RegistrationSettings or None: register the scans of every registration edge by ICP (the
        block's `registration`); a plan without edges is refused

    Returns
    -------
    Verification
    """
    start = time.perf_counter()
    validate_document(doc)
    views = plan_views(doc)
    if not views:
        raise PlanInputError("the plan has no views: nothing to verify")
    check_overlap(doc, mesh)
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise PlanInputError(f"seed must be a whole number >= 0, got {seed}")
    if stride is not None and (isinstance(stride, bool) or not isinstance(stride, (int, np.integer))
                               or stride < 1):
        raise PlanInputError(f"stride must be a whole number >= 1, got {stride}")
    if registration is not None:
        registration = registration.validated()
        if not doc["registration"]["edges"]:
            raise PlanInputError("the plan has no registration edges: nothing to register")
    sensor = Sensor.from_json(doc["sensor"])
    t = doc["target"]
    eps = 1e-4 * math.dist(t["bbox_min"], t["bbox_max"])
    rng = np.random.default_rng(seed)
    bbox = (mesh.bbox_min, mesh.bbox_max)

    side_face, back_side = face_sides(mesh)
    side_area = mesh.face_areas[side_face]
    total = scanned_area(mesh)
    verified = np.zeros(len(side_face), dtype=bool)
    first_view = np.full(len(side_face), -1, dtype=np.int64)
    progression, rays, points, strides, clouds = [], 0, 0, [], []
    for i, view in enumerate(views):
        if should_cancel is not None and should_cancel():
            raise PlanCancelled()
        if progress is not None:
            progress(i / len(views), f"scanning: view {i + 1}/{len(views)}")
        k = stride if stride is not None else auto_stride(sensor, view, bbox, max_rays)
        s = scan(view, sensor, mesh, caster, rng=rng, noise=noise, dropout=dropout, stride=int(k), eps=eps,
                 margin=margin, bbox=bbox)
        sides = np.where(s.back, back_side[s.faces], s.faces)
        new = np.unique(sides[~verified[sides]])
        verified[new] = True
        first_view[new] = i
        rays += s.rays
        points += len(s)
        strides.append(int(k))
        progression.append({"view": view.id, "estimated": float(doc["views"][i]["coverage_after"]),
                            "verified": _fraction(side_area[verified].sum() / total), "points": len(s),
                            "stride": int(k)})
        if on_scan is not None:
            on_scan(s)
        if registration is not None:
            clouds.append(scan_cloud(s, view, mesh, registration))
    if progress is not None:
        progress(1.0, "scanning: done")
    regions = uncovered_regions(mesh, verified)
    block = {
        "fine_faces": int(len(mesh.faces)),
        "fine_area": float(total),
        "fine_source": mesh.source,
        "area_fraction_verified": _fraction(side_area[verified].sum() / total),
        "faces_verified": int(verified.sum()),
        "rule": RULE,
        "progression": progression,
        "uncovered": {"faces": int((~verified).sum()), "area": float(side_area[~verified].sum()),
                      "regions": regions},
        "simulation": {"backend": getattr(caster, "name", "unknown"), "stride": "auto" if stride is None
                       else int(stride), "max_rays": int(max_rays), "strides": [min(strides), max(strides)],
                       "rays_cast": int(rays), "points": int(points), "range_noise": float(noise),
                       "dropout": float(dropout), "seed": int(seed), "frustum_margin": float(margin)},
    }
    if registration is not None:
        began = time.perf_counter()
        block["registration"] = register_edges(clouds, [(a, b) for a, b, _ in doc["registration"]["edges"]],
                                               [v["name"] for v in doc["views"]], registration, progress,
                                               should_cancel)
        block["registration"]["seconds"] = time.perf_counter() - began
    block["seconds"] = time.perf_counter() - start
    return Verification(block, verified, side_face, side_area, first_view)


def _fraction(x):
    return min(1.0, max(0.0, float(x)))
