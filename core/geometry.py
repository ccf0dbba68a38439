"""Row-wise vector arithmetic and exact point-segment and point-triangle distances, shared by the mesh check,
the candidates' clearance tests, the measurability's pair tests and the occluders' boundary margins."""

from __future__ import annotations

import numpy as np


def row_norms(x) -> np.ndarray:
    """(k,) lengths of the rows of x (k, 3) (np.linalg.norm's generality costs several times more)."""
    return np.sqrt(np.einsum("ij,ij->i", x, x))


def rounded_down_f32(x) -> np.ndarray:
    """(k,) float32 values no larger than the float64 x (k,): a bound rounded up could claim a hair too much."""
    out = np.asarray(x).astype(np.float32)
    high = out.astype(np.float64) > x
    out[high] = np.nextafter(out[high], np.float32(-np.inf))
    return out


def row_cross(x, y) -> np.ndarray:
    """(..., 3) cross products of the last axes of x, y (k, 3) or (3,) (np.cross's generality costs several
    times more)."""
    return np.stack([x[..., 1] * y[..., 2] - x[..., 2] * y[..., 1], x[..., 2] * y[..., 0] - x[..., 0] * y[..., 2],
                     x[..., 0] * y[..., 1] - x[..., 1] * y[..., 0]], axis=-1)


def point_segment_distance(w, d) -> np.ndarray:
    """(...) distance from points to segments, given w = point - start and d = end - start (..., 3)
    (broadcast together); a segment of length 0 is its start."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.clip(np.nan_to_num(np.einsum("...k,...k->...", w, d) / np.einsum("...k,...k->...", d, d)), 0.0, 1.0)
    off = w - t[..., None] * d
    return np.sqrt(np.einsum("...k,...k->...", off, off))


def point_triangle_distance(points, tri) -> np.ndarray:
    """(k,) distance from each point (k, 3) to its triangle (k, 3, 3) (Ericson's closest-point regions)."""
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    ab, ac, ap = b - a, c - a, points - a
    d1, d2 = _dot(ab, ap), _dot(ac, ap)
    bp = points - b
    d3, d4 = _dot(ab, bp), _dot(ac, bp)
    cp = points - c
    d5, d6 = _dot(ab, cp), _dot(ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    denom = va + vb + vc
    with np.errstate(divide="ignore", invalid="ignore"):
        v_ = vb / denom
        w_ = vc / denom
    closest = a + v_[:, None] * ab + w_[:, None] * ac           # inside the face
    # edges and vertices
    regions = [
        ((d1 <= 0) & (d2 <= 0), a),
        ((d3 >= 0) & (d4 <= d3), b),
        ((d6 >= 0) & (d5 <= d6), c),
    ]
    with np.errstate(divide="ignore", invalid="ignore"):
        t_ab = d1 / (d1 - d3)
        t_ac = d2 / (d2 - d6)
        t_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
    on_ab = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
    on_ac = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
    on_bc = (va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0)
    closest = np.where(on_bc[:, None], b + t_bc[:, None] * (c - b), closest)
    closest = np.where(on_ac[:, None], a + t_ac[:, None] * ac, closest)
    closest = np.where(on_ab[:, None], a + t_ab[:, None] * ab, closest)
    for mask, corner in regions[::-1]:
        closest = np.where(mask[:, None], corner, closest)
    closest = np.where(np.isfinite(closest), closest, a)
    return np.linalg.norm(points - closest, axis=1)


def nearest_triangle_distance(points, tri, chunk: int = 2_000_000) -> np.ndarray:
    """(n,) exact distance from each of `points` (n, 3) to the nearest of the triangles `tri` (m, 3, 3)."""
    points = np.asarray(points, dtype=np.float64)
    m = len(tri)
    out = np.empty(len(points))
    step = max(1, chunk // max(m, 1))
    for s in range(0, len(points), step):
        p = points[s:s + step]
        d = point_triangle_distance(np.repeat(p, m, axis=0), np.tile(tri, (len(p), 1, 1)))
        out[s:s + step] = d.reshape(len(p), m).min(axis=1)
    return out


def _dot(x, y):
    return np.einsum("ij,ij->i", x, y)
