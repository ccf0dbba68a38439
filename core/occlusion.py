"""Whole (position, patch) blocks proven hidden behind one planar occluder, found by one probe ray.

In a floor of rooms most (scanner, patch) pairs that pass the cheap tests lie
behind a wall, and each of their samples used to cost a visibility ray that
then hit the wall (10.3 M rays for 2.9 M measurable pairs at 10,000 x 1,500).
Here one probe ray per (position, patch) block, from the position to the
patch's centre, finds what is in between; when it hits a planar polygon (a
triangle, or two coplanar triangles forming a convex quad) that the whole
shaft crosses, no sample of the patch is visible from anywhere in the cell and
the block is dropped before its samples are expanded. The proof is exact and
geometric (Low & Lastra's "total occlusion", without their probabilistic
estimate: the probe only proposes the occluder):

- the cell's sphere (the position, grown by the baseline for a triangulation
  camera) lies strictly on one side of the polygon's plane, and the patch's
  bounding sphere more than epsilon on the other, so every segment crosses the
  plane, and not within epsilon of its sample;
- where the probe crosses the plane, the polygon holds the disc of radius
  r(l) / cos(theta) around the crossing, r(l) the largest radius of the
  cell-to-patch shaft at that point of the axis (its hull lies within the
  linear radius from the cell's radius to the patch's, widened by their sum
  over the axis length), theta the angle between the axis and the normal:
  every segment of the shaft crosses the plane inside the polygon.

Cost: one probe ray per distinct (position, patch) block that passes the
patch culling, and O(1) per probe; blocks not proven are left to the per-pair
rays, so the matrix is the per-pair definition's.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Occluders:
    """The convex planar polygon each triangle belongs to: itself, or the quad it forms with a neighbour.

    Attributes
    ----------
    polygon : (m, 4, 3) float64, vertices in the triangle's winding (a triangle repeats its last vertex)
    normal : (m, 3) float64, offset : (m,) float64, the plane n . x = offset
    """

    polygon: np.ndarray
    normal: np.ndarray
    offset: np.ndarray

    @classmethod
    def of(cls, mesh) -> "Occluders":
        tri = mesh.vertices[mesh.faces]
        polygon = np.concatenate([tri, tri[:, 2:3]], axis=1)
        _merge_quads(mesh, polygon)
        normal = mesh.face_normals
        return cls(polygon, normal, np.einsum("ij,ij->i", normal, tri[:, 0]))


def _merge_quads(mesh, polygon):
    """Pair edge-adjacent coplanar triangles whose union is a convex quad; write the quad into `polygon`."""
    f = mesh.faces
    m = len(f)
    edges = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    face = np.tile(np.arange(m), 3)
    key = np.sort(edges, axis=1)
    order = np.lexsort((key[:, 1], key[:, 0]))
    k = key[order]
    same = np.all(k[1:] == k[:-1], axis=1)
    first, second = face[order[:-1][same]], face[order[1:][same]]
    n = mesh.face_normals
    tri = mesh.vertices[f]
    coplanar = np.einsum("ij,ij->i", n[first], n[second]) > 1 - 1e-9
    coplanar &= np.abs(np.einsum("ij,ij->i", n[first], tri[second, 0] - tri[first, 0])) <= 1e-9 * max(mesh.diagonal,
                                                                                                      1e-300)
    taken = np.zeros(m, dtype=bool)
    for a, b in zip(first[coplanar].tolist(), second[coplanar].tolist()):
        if taken[a] or taken[b]:
            continue
        quad = _quad(f[a], f[b], mesh.vertices, n[a])
        if quad is not None:
            polygon[a] = polygon[b] = quad
            taken[a] = taken[b] = True


def _quad(fa, fb, vertices, normal):
    """The convex quad (4, 3) of two triangles sharing an edge, in fa's winding, or None."""
    shared = [v for v in fa if v in fb]
    if len(shared) != 2:
        return None
    other_b = [v for v in fb if v not in fa][0]
    ring = list(fa)
    for i in range(3):
        if ring[i] in shared and ring[(i + 1) % 3] in shared:
            ring.insert(i + 1, other_b)           # b's vertex between the shared edge's ends
            break
    pts = vertices[ring]
    nxt = np.roll(pts, -1, axis=0)
    turn = np.einsum("ij,j->i", np.cross(nxt - pts, np.roll(pts, -2, axis=0) - nxt), normal)
    return pts if (turn > 0).all() else None


def inside_margin(x, polygon, normal):
    """(n,) the least in-plane distance from x (n, 3) to the edge lines of convex polygons (n, 4, 3) whose
    winding is counter-clockwise about `normal` (n, 3); positive inside. Zero-length edges are skipped."""
    out = np.full(len(x), np.inf)
    for i in range(4):
        e0, e1 = polygon[:, i], polygon[:, (i + 1) % 4]
        edge = e1 - e0
        length = np.linalg.norm(edge, axis=1)
        ok = length > 0
        with np.errstate(divide="ignore", invalid="ignore"):
            d = np.einsum("ij,ij->i", x - e0, np.cross(normal, edge)) / length
        out = np.where(ok, np.minimum(out, d), out)
    return out


def hidden_blocks(occluders: Occluders, caster, origin, cell_radius, centre, radius, eps):
    """(n,) bool: the block from the cell sphere (origin, cell_radius) to the patch sphere (centre, radius)
    is proven hidden behind the polygon its probe ray hits first (see the module docstring).

    Parameters
    ----------
    origin, centre : (n, 3) float64; cell_radius, radius : (n,) float64; eps : the contract's epsilon
    """
    axis = centre - origin
    length = np.linalg.norm(axis, axis=1)
    out = np.zeros(len(origin), dtype=bool)
    todo = length > cell_radius + radius
    if not todo.any():
        return out
    idx = np.flatnonzero(todo)
    unit = axis[idx] / length[idx, None]
    dist, face = caster.first_hit(origin[idx], unit, length[idx])
    hit = face >= 0
    idx, dist, face, unit = idx[hit], dist[hit], face[hit], unit[hit]
    n, d = occluders.normal[face], occluders.offset[face]
    s1 = np.einsum("ij,ij->i", n, origin[idx]) - d
    s2 = np.einsum("ij,ij->i", n, centre[idx]) - d
    r1, r2 = cell_radius[idx], radius[idx]
    apart = ((s1 > r1) & (s2 < -(r2 + eps))) | ((s1 < -r1) & (s2 > r2 + eps))
    cos_t = np.abs(np.einsum("ij,ij->i", n, unit))
    along = dist / length[idx]                                   # the crossing's place on the axis, 0..1
    slack = (r1 + r2) / length[idx]
    lam = np.clip(along + np.where(r2 >= r1, slack, -slack), 0.0, 1.0)
    shaft = (1 - lam) * r1 + lam * r2
    crossing = origin[idx] + dist[:, None] * unit
    with np.errstate(divide="ignore", invalid="ignore"):
        fits = inside_margin(crossing, occluders.polygon[face], n) >= shaft / cos_t
    out[idx] = apart & (cos_t > 0) & fits
    return out
