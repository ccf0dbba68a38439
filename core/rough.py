"""A rough model from a fine one (issue 11): what `plan --rough-faces N --rough-noise SIGMA` plans on.

Scott, Roth & Rivest plan on a rough model and verify on the fine one. Given only the fine model, the rough
one is made from it: decimated to about N triangles (Blender's Decimate modifier, collapse, at the ratio
N / triangles, in `addon/target.py`: every front end runs in Blender), then moved by Gaussian noise of sigma
SIGMA metres along its vertex normals, drawn from numpy's Generator seeded with the plan's seed. Both work
on world-space copies of the triangles; the user's objects are never changed.

This module holds the numpy part: the settings and their checks (`RoughModel`), the weld that makes one
vertex of the vertices at one position before either step (so that noise does not tear a UV seam or an
STL's separate triangles apart, and decimation can collapse across them), the noise, and the plan's
`target.rough` block.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import PlanInputError
from .mesh_check import WELD_TOLERANCE, compact, weld_vertices


@dataclass(frozen=True)
class RoughModel:
    """How to make the rough model.

    Attributes
    ----------
    faces : int or None, decimate to about this many triangles (None: keep every face)
    noise : float, sigma of the Gaussian noise along the vertex normals, metres (0: none)
    seed : int, the noise's seed (the plan's)
    """

    faces: int | None = None
    noise: float = 0.0
    seed: int = 0

    @property
    def active(self) -> bool:
        return self.faces is not None or self.noise > 0

    def validated(self, faces_name: str = "rough faces", noise_name: str = "rough noise") -> "RoughModel":
        """The settings, or PlanInputError naming the option (`faces_name`, `noise_name`) and the value."""
        faces = self.faces
        if faces is not None:
            if isinstance(faces, float) and faces.is_integer():
                faces = int(faces)
            if isinstance(faces, bool) or not isinstance(faces, (int, np.integer)) or faces < 1:
                raise PlanInputError(f"{faces_name} must be a whole number >= 1, got {_show(faces)}")
        noise = self.noise
        if isinstance(noise, bool) or not isinstance(noise, (int, float, np.floating, np.integer)) \
                or not (math.isfinite(noise) and noise >= 0):
            raise PlanInputError(f"{noise_name} must be a finite number >= 0 (metres), got {_show(noise)}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
            raise PlanInputError(f"seed must be a whole number >= 0, got {self.seed}")
        return RoughModel(None if faces is None else int(faces), float(noise), int(self.seed))

    def check_target(self, triangles: int, faces_name: str = "rough faces") -> None:
        """Refuse a face count above the target's `triangles` (decimation only removes faces)."""
        if self.faces is not None and self.faces > triangles:
            raise PlanInputError(f"{faces_name} {self.faces} is more than the target's {triangles} faces "
                                 "(triangles): a rough model has fewer")


def parse_faces(text, name: str = "--rough-faces") -> int:
    """A face count as typed ('500'); PlanInputError unless it is a whole number >= 1."""
    try:
        value = int(str(text).strip())
    except ValueError:
        raise PlanInputError(f"{name} must be a whole number >= 1, got {text}") from None
    if value < 1:
        raise PlanInputError(f"{name} must be a whole number >= 1, got {text}")
    return value


def _show(value):
    return f"{value:g}" if isinstance(value, float) else repr(value) if isinstance(value, str) else str(value)


def weld(vertices, faces):
    """One vertex for the vertices within the planner's weld tolerance (`core.mesh_check`), the faces that
    collapse dropped, the unused vertices removed; the order of both is kept.

    Returns
    -------
    vertices : (n', 3) float64
    faces : (m', 3) int64
    kept : (m',) int64, the index in `faces` of each face
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    if len(f) == 0:
        return v[:0], f, np.zeros(0, dtype=np.int64)
    corners = v[f.ravel()]
    diagonal = float(np.linalg.norm(corners.max(axis=0) - corners.min(axis=0)))
    rep, _ = weld_vertices(v, f, WELD_TOLERANCE * diagonal)
    f = rep[f]
    kept = np.flatnonzero((f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 2] != f[:, 0]))
    v, f = compact(v, f[kept])
    return v, f, kept


def vertex_normals(vertices, faces) -> np.ndarray:
    """Unit vertex normals (n, 3): the area-weighted sum of the faces' normals at each vertex (zero where
    they cancel or no face uses the vertex)."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    tri = v[f]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])     # 2 x area x unit normal
    n = np.zeros_like(v)
    for k in range(3):
        np.add.at(n, f[:, k], cross)
    length = np.linalg.norm(n, axis=1)
    scale = np.where(length > 0, 1.0 / np.where(length > 0, length, 1.0), 0.0)
    return n * scale[:, None]


def surface_noise(vertices, faces, sigma: float, seed: int):
    """The vertices moved along their normals by Gaussian noise of `sigma` metres (numpy's Generator(seed)).

    Returns
    -------
    vertices : (n, 3) float64, the moved vertices
    offset : (n,) float64, each vertex's signed displacement along its normal (0 where it has none)
    """
    v = np.asarray(vertices, dtype=np.float64)
    normals = vertex_normals(v, faces)
    offset = np.random.default_rng(seed).normal(0.0, float(sigma), len(v)) if sigma > 0 else np.zeros(len(v))
    offset = np.where(np.linalg.norm(normals, axis=1) > 0, offset, 0.0)
    return v + offset[:, None] * normals, offset


def block(rough: RoughModel, faces_before: int, faces_after: int, method: str) -> dict:
    """The plan's `target.rough` block (plain JSON types)."""
    return {"faces_before": int(faces_before), "faces_requested": rough.faces, "faces": int(faces_after),
            "noise": float(rough.noise), "seed": int(rough.seed), "method": method}
