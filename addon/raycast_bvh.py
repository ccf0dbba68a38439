"""Blender's BVH tree (mathutils.bvhtree) as a core ray caster."""

import numpy as np
from mathutils.bvhtree import BVHTree


# Rays turned into Python lists and cast this many at a time: the lists of a whole call (millions at scale)
# would each be traversed by every full collection of the garbage collector their own allocation triggers
# (random rays through the bunny: 400,000 in 1.56 s in one batch, 1.12 s in batches of 1,024; 100,000 in 0.37
# and 0.30 s).
RAY_CHUNK = 1024


class BVHRayCaster:
    """Ray caster over `mathutils.bvhtree.BVHTree`; one `ray_cast` call per ray.

    Parameters
    ----------
    vertices : (n, 3) float
    faces : (m, 3) int
    """

    name = "bvh"
    # Every ray is a Python call holding the GIL: threads' rays take turns (on one tree, read only), while the
    # hierarchical proofs' compiled shafts run alongside (bunny 10,000^2: 44.7 s on one thread, 30.9 s on 2,
    # before the rays went RAY_CHUNK at a time; culling, nearly all rays, gains nothing: measurability.workers_for).
    thread_safe = True
    holds_gil = True

    def __init__(self, vertices, faces):
        self.tree = BVHTree.FromPolygons(np.asarray(vertices, dtype=np.float64).tolist(),
                                         np.asarray(faces, dtype=np.int64).tolist(), all_triangles=True)

    def _rays(self, origins, directions, max_distance):
        """The rays as Python lists (what `ray_cast` takes), and their limits; inf as a finite distance."""
        n = len(origins)
        limit = np.broadcast_to(np.asarray(max_distance, dtype=np.float64), (n,))
        # BVHTree.ray_cast takes a finite distance; inf means "unlimited".
        limits = np.where(np.isfinite(limit), limit, 1.0e30).tolist()
        return np.asarray(origins).tolist(), np.asarray(directions).tolist(), limits

    def first_hit(self, origins, directions, max_distance):
        """Returns ``distance (n,)`` (inf = no hit) and ``face (n,)`` (-1 = none)."""
        cast = self.tree.ray_cast
        n = len(origins)
        limit = np.broadcast_to(np.asarray(max_distance, dtype=np.float64), (n,))
        dist, face = np.full(n, np.inf), np.full(n, -1, dtype=np.int64)
        for s in range(0, n, RAY_CHUNK):
            hits = [cast(o, d, m) for o, d, m in zip(*self._rays(origins[s:s + RAY_CHUNK],
                                                                directions[s:s + RAY_CHUNK], limit[s:s + RAY_CHUNK]))]
            face[s:s + len(hits)] = [-1 if h[2] is None else h[2] for h in hits]
            dist[s:s + len(hits)] = [np.inf if h[2] is None else h[3] for h in hits]
        return dist, face

    def blocked(self, origins, directions, max_distance):
        """Whether each ray hits a face closer than its limit: ``(n,) bool`` (first_hit's distance < the
        limit, without building the distances: 17% less time a ray, timed on 300,000 random rays through the
        bunny)."""
        cast = self.tree.ray_cast
        n = len(origins)
        limit = np.broadcast_to(np.asarray(max_distance, dtype=np.float64), (n,))
        out = np.empty(n, dtype=bool)
        for s in range(0, n, RAY_CHUNK):
            o, d, limits = self._rays(origins[s:s + RAY_CHUNK], directions[s:s + RAY_CHUNK], limit[s:s + RAY_CHUNK])
            out[s:s + len(limits)] = [(h := cast(a, b, m))[2] is not None and h[3] < m for a, b, m in zip(o, d, limits)]
        return out
