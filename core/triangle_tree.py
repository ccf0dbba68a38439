"""A bounding-sphere tree over a mesh's triangles, traversed for many queries at once.

Triangles are sorted along a Morton curve of their centroids; leaves hold `LEAF` consecutive triangles and
every level above pairs consecutive nodes of the level below, so node i of a level has children 2i and 2i+1
(an implicit tree: no pointers). Queries traverse it level by level, all together: the frontier is two
arrays, (query, node), tested by one vectorized predicate per level.

Cost: the build is O(m log m) (the sort); a traversal visits, per query, the nodes its predicate cannot rule
out, so its cost grows with what lies near the query, not with the mesh.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

LEAF = 4


def _morton(cells):
    """(n,) int64 Morton codes of (n, 3) integer cells in [0, 1024)."""
    code = np.zeros(len(cells), dtype=np.int64)
    for bit in range(10):
        for axis in range(3):
            code |= ((cells[:, axis] >> bit) & 1).astype(np.int64) << (3 * bit + axis)
    return code


@dataclass(frozen=True)
class TriangleTree:
    """The implicit tree.

    Attributes
    ----------
    tri : (m, 3, 3) float64, the triangles in tree order
    face : (m,) int64, each tree-order triangle's index in the mesh
    leaf_centre : (m, 3) float64, leaf_radius : (m,) float64: each triangle's own bounding sphere
    centre : list of (k_l, 3) float64, radius : list of (k_l,) float64: each level's node spheres, level 0
        the leaves (leaf j holds tri[LEAF*j : LEAF*(j+1)]), the last level the root
    """

    tri: np.ndarray
    face: np.ndarray
    centre: list
    radius: list
    leaf_centre: np.ndarray
    leaf_radius: np.ndarray

    @classmethod
    def of(cls, vertices, faces) -> "TriangleTree":
        tri = np.asarray(vertices, dtype=np.float64)[np.asarray(faces)]
        cen = tri.mean(axis=1)
        lo, hi = cen.min(axis=0), cen.max(axis=0)
        cells = np.floor((cen - lo) / max(float((hi - lo).max()), 1e-300) * 1023.999).astype(np.int64)
        order = np.argsort(_morton(np.clip(cells, 0, 1023)), kind="stable")
        tri = tri[order]
        m = len(tri)
        leaves = -(-m // LEAF)
        starts = np.arange(leaves) * LEAF
        box_lo = np.minimum.reduceat(tri.min(axis=1), starts, axis=0)
        box_hi = np.maximum.reduceat(tri.max(axis=1), starts, axis=0)
        centre = 0.5 * (box_lo + box_hi)
        leaf_of = np.arange(m) // LEAF
        reach = np.linalg.norm(tri - centre[leaf_of][:, None, :], axis=2).max(axis=1)
        radius = np.maximum.reduceat(reach, starts)
        centres, radii = [centre], [radius]
        while len(centre) > 1:
            k = len(centre)
            pad = k % 2
            lo2 = np.minimum(box_lo[0::2], np.concatenate([box_lo[1::2], box_lo[-1:]]) if pad else box_lo[1::2])
            hi2 = np.maximum(box_hi[0::2], np.concatenate([box_hi[1::2], box_hi[-1:]]) if pad else box_hi[1::2])
            parent = 0.5 * (lo2 + hi2)
            child = np.arange(k) // 2
            reach = np.linalg.norm(centre - parent[child], axis=1) + radius
            rad = np.zeros(len(parent))
            np.maximum.at(rad, child, reach)
            # Or the box's reach from the centre, when smaller (the children's spheres add up level by level;
            # rounded up, as the centre is rounded).
            far = np.maximum(hi2 - parent, parent - lo2)
            rad = np.minimum(rad, np.sqrt(np.einsum("ij,ij->i", far, far)) * (1 + 1e-12))
            box_lo, box_hi, centre, radius = lo2, hi2, parent, rad
            centres.append(centre)
            radii.append(radius)
        own_centre = 0.5 * (tri.min(axis=1) + tri.max(axis=1))
        own_radius = np.linalg.norm(tri - own_centre[:, None, :], axis=2).max(axis=1)
        return cls(tri, order, centres, radii, own_centre, own_radius)

    def traverse(self, query, node_test, leaf_test):
        """(query, triangle) pairs that survive `node_test` at every level and then `leaf_test`.

        Parameters
        ----------
        query : (q,) int64, the queries to start at the root (any ids the tests understand)
        node_test : callable(query (k,), centre (k, 3), radius (k,)) -> (k,) bool, False rules the node out
        leaf_test : callable(query (k,), triangle (k, 3, 3), index (k,) into `tri`) -> (k,) bool

        Returns
        -------
        query, triangle : (h,) int64, triangle an index into `tri` (tree order)
        """
        q = np.asarray(query, dtype=np.int64)
        node = np.zeros(len(q), dtype=np.int64)
        for level in range(len(self.centre) - 1, -1, -1):
            keep = node_test(q, self.centre[level][node], self.radius[level][node])
            q, node = q[keep], node[keep]
            if level:
                size = len(self.centre[level - 1])
                q = np.repeat(q, 2)
                node = (2 * node[:, None] + np.array([0, 1])).reshape(-1)
                ok = node < size
                q, node = q[ok], node[ok]
        q = np.repeat(q, LEAF)
        t = (LEAF * node[:, None] + np.arange(LEAF)).reshape(-1)
        ok = t < len(self.tri)
        q, t = q[ok], t[ok]
        keep = leaf_test(q, self.tri[t], t)
        return q[keep], t[keep]
