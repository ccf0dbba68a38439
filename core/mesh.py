"""Validated target mesh: world-space triangles the planner works on.

`TargetMesh.from_arrays` checks what a planner needs of a mesh (finite
coordinates, integer triangle indices in range, at least one face of non-zero
area), drops degenerate faces and counts them, then cleans what real files hold
(`core.mesh_check`): duplicate vertices welded, collapsed and repeated faces
dropped, faces turned to agree with their neighbours, sheets marked two-sided;
what it found is `mesh.findings`.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np

from .errors import PlanInputError
from .mesh_check import MeshFindings, check_mesh


@dataclass(frozen=True)
class TargetMesh:
    """World-space triangle mesh.

    Attributes
    ----------
    vertices : (n, 3) float64
    faces : (m, 3) int64, indices into `vertices`; every face has non-zero area, every vertex is used
    name, source : str
        What the user calls the target and where it came from.
    degenerate_dropped : int
        Faces removed because their area was (numerically) zero.
    two_sided : (m,) bool
        Faces of sheets (open pieces whose both sides are surface: a plane, a leaf); all False when not given.
    findings : MeshFindings or None
        What `from_arrays` found and cleaned (None for a mesh built directly).
    input_faces : (m,) int64 or None
        The index in `from_arrays`' input triangles of each face (None for a mesh built directly): what maps
        a result per face back to the source mesh's triangles.
    """

    vertices: np.ndarray
    faces: np.ndarray
    name: str = "target"
    source: str = ""
    degenerate_dropped: int = 0
    two_sided: np.ndarray | None = field(default=None, repr=False)
    findings: MeshFindings | None = field(default=None, repr=False)
    input_faces: np.ndarray | None = field(default=None, repr=False)
    face_areas: np.ndarray = field(init=False, repr=False)
    face_normals: np.ndarray = field(init=False, repr=False)

    def __post_init__(self):
        tri = self.vertices[self.faces]
        cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        norm = np.linalg.norm(cross, axis=1)
        object.__setattr__(self, "face_areas", 0.5 * norm)
        object.__setattr__(self, "face_normals", cross / norm[:, None])
        if self.two_sided is None:
            object.__setattr__(self, "two_sided", np.zeros(len(self.faces), dtype=bool))

    @functools.cached_property
    def planes(self):
        """(plane (m,) int64, area (g,) float64): each face's plane and each plane's area
        (core/occlusion.py's `plane_groups`), made once per mesh."""
        from .occlusion import plane_groups
        return plane_groups(self)

    @functools.cached_property
    def occluders(self):
        """The planar regions that hide what lies behind them (core/occlusion.py): made once per mesh, for the
        run's measurability and every connecting round's."""
        from .occlusion import Occluders
        return Occluders.of(self)

    @classmethod
    def from_arrays(cls, vertices, faces, name="target", source="", objects=1, face_objects=None,
                    object_names=None) -> "TargetMesh":
        """Validate, clean (`core.mesh_check.check_mesh`) and build a mesh.

        Parameters
        ----------
        vertices : (n, 3) array_like of float
        faces : (m, 3) array_like of int
        objects : int, how many objects the triangles came from
        face_objects : (m,) array_like of int or None, the object of each face, an index into `object_names`
        object_names : sequence of str or None, for messages that name an object
        """
        label = f"mesh '{name}'"
        v = np.asarray(vertices, dtype=np.float64)
        f = np.asarray(faces)
        if v.ndim != 2 or v.shape[1] != 3:
            raise PlanInputError(f"{label}: vertices must be an (n, 3) array, got shape {v.shape}")
        if f.size == 0:
            raise PlanInputError(f"{label} has no faces")
        if f.ndim != 2 or f.shape[1] != 3:
            raise PlanInputError(f"{label}: faces must be an (m, 3) array of triangles, got shape {f.shape}")
        if not np.issubdtype(f.dtype, np.integer):
            if not np.all(np.equal(np.mod(f, 1), 0)):
                raise PlanInputError(f"{label}: face indices must be integers")
        f = f.astype(np.int64)
        if not np.all(np.isfinite(v)):
            bad = int(np.count_nonzero(~np.isfinite(v).all(axis=1)))
            raise PlanInputError(f"{label} has {bad} vertices with NaN or infinite coordinates")
        if f.min() < 0 or f.max() >= len(v):
            raise PlanInputError(
                f"{label}: face indices must lie in [0, {len(v) - 1}], found {int(f.min())}..{int(f.max())}")
        tri = v[f]
        area2 = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
        corners = tri.reshape(-1, 3)
        extent = float(np.linalg.norm(corners.max(axis=0) - corners.min(axis=0)))
        # An area below this is rounding noise relative to the mesh's own size.
        keep = area2 > max(extent * extent * 1e-14, np.finfo(np.float64).tiny)
        dropped = int(len(f) - np.count_nonzero(keep))
        if not keep.any():
            raise PlanInputError(f"{label}: all {len(f)} faces are degenerate (zero area)")
        if face_objects is not None:
            face_objects = np.asarray(face_objects)
            if face_objects.shape != (len(f),):
                raise PlanInputError(f"{label}: face_objects must give one object per face ({len(f)}), "
                                     f"got shape {face_objects.shape}")
            face_objects = face_objects[keep]
        # Only the vertices faces use are kept, so that the vertices' bounding box (and the visibility
        # tolerance derived from it) is the same whether one reads the vertices or the faces.
        checked = check_mesh(v, f[keep], objects=objects, face_objects=face_objects, object_names=object_names,
                             label=label, degenerate=dropped)
        return cls(checked.vertices, checked.faces, name=name, source=source, degenerate_dropped=dropped,
                   two_sided=checked.two_sided, findings=checked.findings,
                   input_faces=np.flatnonzero(keep)[checked.kept])

    @property
    def area(self) -> float:
        return float(self.face_areas.sum())

    @property
    def bbox_min(self) -> np.ndarray:
        return self.vertices.min(axis=0)

    @property
    def bbox_max(self) -> np.ndarray:
        return self.vertices.max(axis=0)

    @property
    def diagonal(self) -> float:
        return float(np.linalg.norm(self.bbox_max - self.bbox_min))

    @property
    def epsilon(self) -> float:
        """Visibility tolerance of the contract: 1e-4 times the bounding-box diagonal."""
        return 1e-4 * self.diagonal
