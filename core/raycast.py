"""Ray casting against the target: the interface and the backends core provides.

A ray caster has a ``name`` and ``first_hit(origins, directions, max_distance)``
returning the distance to the first hit within ``max_distance`` (inf where
there is none) and the face hit (-1 where none). A caster may also have
``blocked(origins, directions, max_distance)``, whether anything is hit closer
than ``max_distance``: the question visibility asks, which Embree answers
without locating the hit. Backends:

- ``NumpyRayCaster`` brute force (Moeller-Trumbore over all faces, chunked);
  exact reference for small meshes and core tests.
- ``EmbreeRayCaster`` through embreex when installed.
- Blender's ``mathutils.bvhtree.BVHTree`` lives in ``addon/raycast_bvh.py``.

`segments_free` implements the contract's visibility test on top of any caster.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from .errors import PlanInputError
from .geometry import row_norms


def cores() -> int:
    """The cores this process may run on (its affinity where the system tells it, as in a container): the
    size of Embree's ray pool and of the measurability's threads."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def segments_free(caster, sensor_positions, points, eps: float, kernels: bool = False):
    """Contract visibility: the segment from a sensor at q to p is free.

    Free when the first hit of the ray from q towards p lies at distance
    >= |q - p| - eps.

    Parameters
    ----------
    sensor_positions : (n, 3) float
    points : (n, 3) float
    eps : float
    kernels : a caster with ``segments_blocked`` (Embree) makes the rays in its own frame with the compiled
        kernels (core/compiled.py; the same rays)

    Returns
    -------
    free : (n,) bool
    """
    if kernels and hasattr(caster, "segments_blocked"):
        return ~caster.segments_blocked(sensor_positions, points, eps)
    w = points - sensor_positions
    length = row_norms(w)
    limit = length - eps
    todo = limit > 0
    if todo.all():                          # the usual case: no copies of the rays
        w /= length[:, None]
        return ~blocked(caster, sensor_positions, w, limit)
    free = np.ones(len(points), dtype=bool)
    if todo.any():
        free[todo] = ~blocked(caster, sensor_positions[todo], w[todo] / length[todo, None], limit[todo])
    return free


def blocked(caster, origins, directions, max_distance):
    """Whether each ray hits the mesh closer than its ``max_distance``.

    Parameters
    ----------
    origins, directions : (n, 3) float (unit directions)
    max_distance : (n,) float

    Returns
    -------
    blocked : (n,) bool
    """
    if hasattr(caster, "blocked"):
        return caster.blocked(origins, directions, max_distance)
    dist, _ = caster.first_hit(origins, directions, max_distance)
    return dist < max_distance


class NumpyRayCaster:
    """Brute-force ray caster: every ray against every face, in chunks.

    Parameters
    ----------
    vertices : (n, 3) float
    faces : (m, 3) int
    """

    name = "numpy"
    thread_safe = True          # no state changes after construction: measurability may share it between threads

    def __init__(self, vertices, faces, chunk: int = 2_000_000):
        tri = np.asarray(vertices, dtype=np.float64)[np.asarray(faces)]
        self.v0 = tri[:, 0]
        self.e1 = tri[:, 1] - tri[:, 0]
        self.e2 = tri[:, 2] - tri[:, 0]
        self.chunk = chunk

    def first_hit(self, origins, directions, max_distance):
        """Returns ``distance (n,)`` (inf = no hit) and ``face (n,)`` (-1 = none)."""
        origins = np.asarray(origins, dtype=np.float64)
        directions = np.asarray(directions, dtype=np.float64)
        max_distance = np.broadcast_to(np.asarray(max_distance, dtype=np.float64), (len(origins),))
        n, m = len(origins), len(self.v0)
        dist = np.full(n, np.inf)
        face = np.full(n, -1, dtype=np.int64)
        step = max(1, self.chunk // max(m, 1))
        for s in range(0, n, step):
            o, d = origins[s:s + step, None, :], directions[s:s + step, None, :]
            p = np.cross(d, self.e2[None])
            det = np.einsum("ijk,ijk->ij", np.broadcast_to(self.e1[None], p.shape), p)
            with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
                inv = 1.0 / det
                t_vec = o - self.v0[None]
                u = np.einsum("ijk,ijk->ij", t_vec, p) * inv
                q = np.cross(t_vec, self.e1[None])
                v = np.einsum("ijk,ijk->ij", np.broadcast_to(d, q.shape), q) * inv
                t = np.einsum("ijk,ijk->ij", np.broadcast_to(self.e2[None], q.shape), q) * inv
                ok = (np.abs(det) > 1e-300) & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)
                ok &= t <= max_distance[s:s + step, None]
            t = np.where(ok, t, np.inf)
            best = np.argmin(t, axis=1)
            best_t = t[np.arange(len(best)), best]
            hit = np.isfinite(best_t)
            dist[s:s + step] = best_t
            face[s:s + step] = np.where(hit, best, -1)
        return dist, face


_EMBREE = None


def embree_status():
    """(available, message): whether embreex can be used; detected once."""
    global _EMBREE
    if _EMBREE is None:
        try:
            from embreex import rtcore_scene  # noqa: F401
            from embreex.mesh_construction import TriangleMesh  # noqa: F401
            _EMBREE = (True, "Embree (embreex)")
        except Exception as exc:  # ImportError, or a broken binary
            _EMBREE = (False, f"Embree backend needs the package embreex ({exc.__class__.__name__}: {exc})")
    return _EMBREE


# Rays a thread's Embree query takes at a time: large enough that the call's overhead vanishes.
EMBREE_CHUNK = 65_536


class EmbreeRayCaster:
    """Embree ray caster through the embreex binding (float32 geometry).

    The scene is moved and scaled as trimesh does it (the box's corner at 0, its
    longest side 100) so that float32 keeps about 1e-7 of the box; rays go in
    chunks to all cores (embreex lets go of the GIL while it traces), each bounded
    by its own limit so that traversal stops there.
    """

    name = "embree"
    thread_safe = True          # queries on a committed scene; embreex releases the GIL

    def __init__(self, vertices, faces):
        ok, message = embree_status()
        if not ok:
            raise PlanInputError(message)
        from embreex import rtcore_scene
        from embreex.mesh_construction import TriangleMesh
        vertices = np.asarray(vertices, dtype=np.float64)
        self._origin = vertices.min(axis=0) if len(vertices) else np.zeros(3)
        size = float(np.ptp(vertices, axis=0).max()) if len(vertices) else 0.0
        self._scale = 100.0 / size if size > 0 else 1.0
        self._scene = rtcore_scene.EmbreeScene()
        scaled = ((vertices - self._origin) * self._scale).astype(np.float32)
        TriangleMesh(self._scene, scaled[np.asarray(faces)])
        # Embree builds its tree at the first query: here, before any thread shares the scene.
        self._scene.run(np.zeros((1, 3), dtype=np.float32), np.array([[0.0, 0.0, 1.0]], dtype=np.float32))
        # Threads start at the first query of more than one chunk (made here, not when two threads need it).
        self._threads = ThreadPoolExecutor(max_workers=min(8, cores()))

    def _run(self, origins, directions, max_distance, trace, unit=False):
        """`trace(o, d, limit)` on the scaled float32 rays, chunk by chunk on the thread pool; the chunks'
        results concatenated (each a tuple of arrays, or one array). Directions are normalised unless
        `unit` says they are."""
        n = len(origins)
        o = ((np.asarray(origins, dtype=np.float64) - self._origin) * self._scale).astype(np.float32)
        d = np.asarray(directions, dtype=np.float64)
        d = (d if unit else d / np.linalg.norm(d, axis=1)[:, None]).astype(np.float32)
        limit = np.broadcast_to(np.asarray(max_distance, dtype=np.float64), (n,)) * self._scale
        limit = np.minimum(limit, 3.0e38).astype(np.float32)
        chunks = [slice(s, s + EMBREE_CHUNK) for s in range(0, n, EMBREE_CHUNK)]
        if len(chunks) <= 1:
            return trace(o, d, limit)
        parts = list(self._threads.map(lambda c: trace(o[c], d[c], limit[c]), chunks))
        if isinstance(parts[0], tuple):
            return tuple(np.concatenate(x) for x in zip(*parts))
        return np.concatenate(parts)

    def first_hit(self, origins, directions, max_distance):
        """Returns ``distance (n,)`` (inf = no hit) and ``face (n,)`` (-1 = none)."""
        if len(origins) == 0:
            return np.full(0, np.inf), np.full(0, -1, dtype=np.int64)

        def trace(o, d, limit):
            hit = self._scene.run(o, d, dists=limit, output=1)
            return hit["tfar"], hit["primID"]

        tfar, face = self._run(origins, directions, max_distance, trace)
        face = face.astype(np.int64)
        dist = np.where(face >= 0, tfar.astype(np.float64) / self._scale, np.inf)
        return dist, face

    def blocked(self, origins, directions, max_distance):
        """Whether each ray (unit `directions`) hits a face closer than its limit: ``(n,) bool``."""
        if len(origins) == 0:
            return np.zeros(0, dtype=bool)
        return self._run(origins, directions, max_distance, self._occluded, unit=True)

    def _occluded(self, o, d, limit):
        return self._scene.run(o, d, dists=limit) != -1

    def _traced(self, o, d, limit, trace):
        """`trace` on rays already in the scaled float32 frame, in chunks on the pool."""
        chunks = [slice(s, s + EMBREE_CHUNK) for s in range(0, len(o), EMBREE_CHUNK)]
        if len(chunks) <= 1:
            return trace(o, d, limit)
        return np.concatenate(list(self._threads.map(lambda c: trace(o[c], d[c], limit[c]), chunks)))

    def segments_blocked(self, starts, ends, eps):
        """Whether each segment from `starts` to `ends` (n, 3) is blocked in the sense of `segments_free`:
        ``(n,) bool``; its rays made in this caster's float32 frame in one pass by the compiled kernels (the same
        rays as `blocked` is given by segments_free), or by segments_free where numba is missing."""
        from . import compiled
        if not compiled.available():
            return ~segments_free(self, starts, ends, eps)
        scaled_segments = compiled.kernels().scaled_segments
        n = len(starts)
        o32, d32 = np.empty((n, 3), dtype=np.float32), np.empty((n, 3), dtype=np.float32)
        lim32, todo = np.empty(n, dtype=np.float32), np.empty(n, dtype=np.int64)
        count = scaled_segments(np.ascontiguousarray(starts, dtype=np.float64),
                                np.ascontiguousarray(ends, dtype=np.float64), float(eps), self._origin,
                                float(self._scale), o32, d32, lim32, todo)
        out = np.zeros(n, dtype=bool)
        if count:
            out[todo[:count]] = self._traced(o32[:count], d32[:count], lim32[:count], self._occluded)
        return out


def make_caster(backend: str, vertices, faces, bvh_factory=None):
    """A caster by name: 'numpy', 'embree', 'bvh' (needs `bvh_factory`), or 'auto'.

    'auto' takes Embree when installed, else the BVH tree when a factory is given
    (inside Blender), else numpy.
    """
    if backend == "auto":
        if embree_status()[0]:
            return EmbreeRayCaster(vertices, faces)
        backend = "bvh" if bvh_factory is not None else "numpy"
    if backend == "embree":
        return EmbreeRayCaster(vertices, faces)
    if backend == "bvh":
        if bvh_factory is None:
            raise PlanInputError("the bvh backend needs Blender's mathutils (run inside Blender or with the bpy module)")
        return bvh_factory(vertices, faces)
    if backend == "numpy":
        return NumpyRayCaster(vertices, faces)
    raise PlanInputError(f"unknown ray-cast backend '{backend}' (choose from auto, bvh, embree, numpy)")
