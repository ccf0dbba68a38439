"""The numbers behind a plan report's figures: which of the plan's views measure each piece of the surface,
the extended Gaussian image of the surface normals and a flat layout of the registration graph.

- `polygon_views` tests the plan's own views against surface points (polygon centres, moved onto the
  triangles the rays meet) with the planner's
  measurability (`core.measurability.compute`: range, field of view, incidence, density and visibility, with
  the sensor's planning frustum margin). Each point is tested on both sides of its surface, so that a
  polygon counts from the side the views see it (an enclosure's inward walls, a sheet's two sides, a face
  turned the wrong way in the file alike): no view measures both sides of one point.
- `gaussian_image`: the area of the surface by the direction of its normal, binned on the sphere in the
  Lambert cylindrical equal-area projection (azimuth x z, every bin the same solid angle), as Scott, Roth &
  Rivest's Figure 11 draws it with the view axes.
- `graph_layout`: the views' positions in two dimensions, seen from above for a plan inside an enclosure (so
  that it matches the map), else on the plane of their two widest principal axes.
"""

from __future__ import annotations

import math

import numpy as np

from .candidates import Candidates
from .measurability import compute
from .sampling import SurfaceSamples
from .sensors import Sensor

EGI_BINS = (72, 36)        # azimuth x z: 5 degrees of azimuth, 1/18 of the height of the sphere


def polygon_views(points, normals, areas, doc, caster, progress=None):
    """Which of the plan's views measure each surface point, from either side.

    Parameters
    ----------
    points, normals : (n, 3) float, world-space points on the surface (polygon centres) and unit normals
    areas : (n,) float, the area each point stands for
    doc : dict, a checked view-plan document (its sensor and views)
    caster : a ray caster on the target's triangles

    Returns
    -------
    counts : (n,) int64, how many views measure each point
    measured : list of (k_j,) int64, the points view j measures, in the plan's order
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    normals = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    n, views = len(points), doc["views"]
    if n == 0 or not views:
        return np.zeros(n, dtype=np.int64), [np.zeros(0, dtype=np.int64) for _ in views]
    sensor = Sensor.from_json(doc["sensor"])
    t = doc["target"]
    eps = 1e-4 * math.dist(t["bbox_min"], t["bbox_max"])
    points = onto_surface(points, normals, np.asarray(areas, dtype=np.float64), caster, eps)
    both = np.concatenate([areas, areas]).astype(np.float64)
    samples = SurfaceSamples(points=np.vstack([points, points]), normals=np.vstack([normals, -normals]),
                             weights=both, faces=np.tile(np.arange(n, dtype=np.int64), 2))
    position = np.array([v["position"] for v in views], dtype=np.float64)
    direction = np.array([v["direction"] for v in views], dtype=np.float64)
    up = np.array([v["up"] for v in views], dtype=np.float64)
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    up -= np.einsum("ij,ij->i", up, direction)[:, None] * direction
    up /= np.linalg.norm(up, axis=1, keepdims=True)
    candidates = Candidates(position=position, direction=direction, up=up, method="plan",
                            standoff=float(doc["candidates"]["standoff"]))
    matrix = compute(samples, candidates, sensor, caster, eps, progress=progress)
    measured = [np.unique(matrix.column(j).astype(np.int64) % n) for j in range(len(views))]
    counts = np.bincount(np.concatenate(measured), minlength=n).astype(np.int64) if measured else np.zeros(n, int)
    return counts, measured


def onto_surface(points, normals, areas, caster, eps):
    """`points` (n, 3) moved along their `normals` onto the caster's triangles, the nearest hit within half the
    side of their polygon (`areas` (n,)) either way: the centre of a polygon that is not flat (a quad, a piece
    of one) lies off the triangles the rays meet, and a point below them would count as hidden. A point with
    no triangle that near stays where it is."""
    reach = np.maximum(0.5 * np.sqrt(np.maximum(areas, 0.0)), 10 * eps)
    dist, _ = caster.first_hit(points + normals * reach[:, None], -normals, 2 * reach)
    hit = np.isfinite(dist)
    out = points.copy()
    out[hit] += normals[hit] * (reach[hit] - dist[hit])[:, None]
    return out


def sphere_coordinates(directions):
    """Unit directions (k, 3) in the equal-area projection: azimuth (k,) in [-pi, pi] and z (k,) in [-1, 1]."""
    d = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
    d = d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-300)
    return np.arctan2(d[:, 1], d[:, 0]), np.clip(d[:, 2], -1.0, 1.0)


def gaussian_image(normals, areas, two_sided=None, bins=EGI_BINS):
    """The extended Gaussian image: surface area by normal direction on an equal-area grid.

    Parameters
    ----------
    normals : (m, 3) float, unit face normals; areas : (m,) float
    two_sided : (m,) bool or None, faces that are surface on both sides (a sheet's): counted at -n too
    bins : (azimuth bins, z bins)

    Returns
    -------
    (bins[1], bins[0]) float64: area per bin divided by the bin's solid angle (m² per steradian), row 0 at
    z = +1 (the top of the picture), column 0 at azimuth -pi.
    """
    normals = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    areas = np.asarray(areas, dtype=np.float64).reshape(-1)
    if two_sided is not None and np.any(two_sided):
        two = np.asarray(two_sided, dtype=bool)
        normals, areas = np.vstack([normals, -normals[two]]), np.concatenate([areas, areas[two]])
    azimuth, z = sphere_coordinates(normals)
    nx, nz = bins
    col = np.clip(((azimuth + math.pi) / (2 * math.pi) * nx).astype(np.int64), 0, nx - 1)
    row = np.clip(((1.0 - z) / 2.0 * nz).astype(np.int64), 0, nz - 1)
    grid = np.bincount(row * nx + col, weights=areas, minlength=nx * nz).reshape(nz, nx)
    return grid / (4 * math.pi / (nx * nz))


def graph_layout(positions, top_down):
    """The views' positions (k, 3) in two dimensions (k, 2): x and y when `top_down`, else the coordinates
    along their two widest principal axes (the first turned so that it runs as x does, the second as z)."""
    p = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    if top_down or len(p) < 3:
        return p[:, :2].copy()
    centred = p - p.mean(axis=0)
    _, _, vt = np.linalg.svd(centred, full_matrices=False)
    axes = vt[:2]
    for k, reference in enumerate((0, 2)):
        if axes[k, reference] < 0:
            axes[k] = -axes[k]
    return centred @ axes.T
