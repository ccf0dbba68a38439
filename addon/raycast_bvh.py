"""Blender's BVH tree (mathutils.bvhtree) as a core ray caster."""

import numpy as np
from mathutils.bvhtree import BVHTree


class BVHRayCaster:
    """Ray caster over `mathutils.bvhtree.BVHTree`; one `ray_cast` call per ray.

    Parameters
    ----------
    vertices : (n, 3) float
    faces : (m, 3) int
    """

    name = "bvh"
    thread_safe = False         # every ray is a Python call holding the GIL: threads would only take turns

    def __init__(self, vertices, faces):
        self.tree = BVHTree.FromPolygons(np.asarray(vertices, dtype=np.float64).tolist(),
                                         np.asarray(faces, dtype=np.int64).tolist(), all_triangles=True)

    def first_hit(self, origins, directions, max_distance):
        """Returns ``distance (n,)`` (inf = no hit) and ``face (n,)`` (-1 = none)."""
        n = len(origins)
        limit = np.broadcast_to(np.asarray(max_distance, dtype=np.float64), (n,))
        # BVHTree.ray_cast takes a finite distance; inf means "unlimited".
        limits = np.where(np.isfinite(limit), limit, 1.0e30).tolist()
        cast = self.tree.ray_cast
        dist = np.full(n, np.inf)
        face = np.full(n, -1, dtype=np.int64)
        for i, (o, d, m) in enumerate(zip(np.asarray(origins).tolist(), np.asarray(directions).tolist(), limits)):
            hit = cast(o, d, m)
            if hit[2] is not None:
                face[i] = hit[2]
                dist[i] = hit[3]
        return dist, face
