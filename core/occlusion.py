"""Whole (position, patch) blocks proven hidden behind one planar occluder, found by one probe ray.

In a floor of rooms most (scanner, patch) pairs that pass the cheap tests lie
behind a wall, and each of their samples used to cost a visibility ray that
then hit the wall (10.3 M rays for 2.9 M measurable pairs at 10,000 x 1,500).
Here one probe ray per (position, patch) block, from the position to the
patch's centre, finds what is in between; when it hits a planar region (the
coplanar triangles joined to the one hit by shared edges: a wall's face around
its doorway, a table top) that the whole shaft crosses, no sample of the patch
is visible from anywhere in the cell and the block is dropped before its
samples are expanded. The proof is exact and geometric (Low & Lastra's "total
occlusion", without their probabilistic estimate: the probe only proposes the
occluder):

- the cell's sphere (the position, grown by the baseline for a triangulation
  camera) lies strictly on one side of the region's plane, and the patch's
  bounding sphere more than epsilon on the other, so every segment crosses the
  plane, and not within epsilon of its sample;
- where the probe crosses the plane, inside the region, no boundary edge of the
  region comes within r(l) / cos(theta) of the crossing, r(l) the largest
  radius of the cell-to-patch shaft at that point of the axis (its hull lies
  within the linear radius from the cell's radius to the patch's, widened by
  their sum over the axis length), theta the angle between the axis and the
  normal: the disc the shaft cuts from the plane holds a point of the region
  and meets none of its boundary, so it lies inside, and every segment of the
  shaft crosses the plane there.

Cost: one probe ray per distinct (position, patch) block that passes the
patch culling, and per probe the distances to its region's boundary edges;
blocks not proven are left to the per-pair rays, so the matrix is the per-pair
definition's.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Occluders:
    """The planar region each triangle belongs to: the union of the coplanar triangles joined to it by
    shared edges (a wall's face around its doorway, a floor), and the region's boundary edges.

    Attributes
    ----------
    normal : (m, 3) float64, offset : (m,) float64, each triangle's plane n . x = offset
    region : (m,) int64, each triangle's region
    edge_start : (r + 1,) int64, each region's run of `edges`
    edges : (e, 2, 3) float64, the regions' boundary edges: edges of exactly one of the region's triangles
    """

    normal: np.ndarray
    offset: np.ndarray
    region: np.ndarray
    edge_start: np.ndarray
    edges: np.ndarray

    @classmethod
    def of(cls, mesh) -> "Occluders":
        f = mesh.faces
        m = len(f)
        tri = mesh.vertices[f]
        normal = mesh.face_normals
        offset = np.einsum("ij,ij->i", normal, tri[:, 0])
        edges = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
        face = np.tile(np.arange(m), 3)
        order = np.lexsort((edges[:, 1], edges[:, 0]))
        e, fo = edges[order], face[order]
        same = np.all(e[1:] == e[:-1], axis=1)
        a, b = fo[:-1][same], fo[1:][same]
        coplanar = np.einsum("ij,ij->i", normal[a], normal[b]) > 1 - 1e-9
        coplanar &= np.abs(offset[a] - offset[b]) <= 1e-9 * max(mesh.diagonal, 1e-300)
        region = _components(m, a[coplanar], b[coplanar])
        # An edge bounds its region unless exactly two of the region's triangles share it.
        rows, counts = np.unique(np.column_stack([region[face], edges]), axis=0, return_counts=True)
        bound = rows[counts != 2]                               # sorted by region
        edge_start = np.searchsorted(bound[:, 0], np.arange(int(region.max(initial=-1)) + 2))
        ends = mesh.vertices[bound[:, 1:]]
        return cls(normal, offset, region, edge_start, ends)


def _components(n, a, b):
    """(n,) int64 component labels 0.. of the graph on n nodes with edges a-b (label propagation)."""
    label = np.arange(n)
    while True:
        low = np.minimum(label[a], label[b])
        changed = False
        for side in (a, b):
            before = label.copy()
            np.minimum.at(label, side, low)
            changed |= bool((label != before).any())
        label = label[label]                         # jump to the root's label
        if not changed:
            break
    return np.unique(label, return_inverse=True)[1].reshape(-1)


def region_margin(occluders: Occluders, x, face, chunk: int = 1_000_000):
    """(n,) the distance from points x (n, 3), each on its triangle `face` (n,), to the nearest boundary edge
    of that triangle's region (inf for a region without one: a closed plane)."""
    region = occluders.region[face]
    lo, hi = occluders.edge_start[region], occluders.edge_start[region + 1]
    count = hi - lo
    out = np.full(len(x), np.inf)
    i = 0
    while i < len(x):
        j = i + max(1, int(np.searchsorted(np.cumsum(count[i:]), chunk)))
        c = count[i:j]
        if c.sum():
            owner = np.repeat(np.arange(i, j), c)
            edge = np.repeat(lo[i:j], c) + np.arange(int(c.sum())) - np.repeat(np.cumsum(c) - c, c)
            e0, e1 = occluders.edges[edge, 0], occluders.edges[edge, 1]
            d = e1 - e0
            with np.errstate(divide="ignore", invalid="ignore"):
                t = np.clip(np.nan_to_num(np.einsum("ij,ij->i", x[owner] - e0, d) / np.einsum("ij,ij->i", d, d)),
                            0.0, 1.0)
            dist = np.linalg.norm(x[owner] - (e0 + t[:, None] * d), axis=1)
            np.minimum.at(out, owner, dist)
        i = j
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
        fits = region_margin(occluders, crossing, face) >= shaft / cos_t
    out[idx] = apart & (cos_t > 0) & fits
    return out
