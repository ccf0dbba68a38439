"""A plan verified on a fine object in Blender: its faces coloured, its figures recorded (core/verify.py does
the simulation; the Verify operator runs it).

The verification is per face side of the fine object's cleaned world-space triangles (`target.target_mesh`:
modifiers applied); `polygon_verified` brings it back to the polygons of the object's own mesh, which is
where a colour attribute lives:

- when the modifiers leave the topology as it is (none, or only ones that move vertices), exactly: each
  evaluated triangle is one of its polygon's, and a polygon is verified when at least half of its scanned
  area (a two-sided face's two sides) is verified. On a triangle mesh that is each triangle's own verdict,
  so the green area is the verified area;
- otherwise (a Subdivision modifier, say) each polygon takes the verdict of the evaluated triangle nearest
  its centre.
"""

import bpy
import numpy as np
from mathutils.kdtree import KDTree

from ..core.errors import PlanInputError


def triangle_shares(mesh, verification, n_triangles):
    """Verified and scanned area (m^2) of each input triangle of `mesh` (a TargetMesh from `target_mesh` of one
    object): (n_triangles,) each; a triangle cleaning dropped has 0 of both."""
    sides = verification.side_face
    per_face_verified = np.bincount(sides, weights=verification.side_area * verification.verified,
                                    minlength=len(mesh.faces))
    per_face_total = np.bincount(sides, weights=verification.side_area, minlength=len(mesh.faces))
    if len(mesh.input_faces) and int(mesh.input_faces.max()) >= n_triangles:
        raise PlanInputError(f"the fine model has {n_triangles} triangles now, fewer than it was verified with")
    verified, total = np.zeros(n_triangles), np.zeros(n_triangles)
    np.add.at(verified, mesh.input_faces, per_face_verified)
    np.add.at(total, mesh.input_faces, per_face_total)
    return verified, total


def polygon_verified(ob, mesh, verification, depsgraph=None):
    """(len(ob.data.polygons),) bool: each polygon of `ob`'s mesh verified or not (see the module docstring)."""
    depsgraph = depsgraph or bpy.context.evaluated_depsgraph_get()
    evaluated = ob.evaluated_get(depsgraph)
    me = evaluated.to_mesh()
    try:
        me.calc_loop_triangles()
        n_tri = len(me.loop_triangles)
        polygon = np.empty(n_tri, dtype=np.int64)
        me.loop_triangles.foreach_get("polygon_index", polygon)
        same = len(me.polygons) == len(ob.data.polygons) and len(me.loops) == len(ob.data.loops)
        if not same:
            co = np.empty(3 * len(me.vertices))
            me.vertices.foreach_get("co", co)
            tri = np.empty(3 * n_tri, dtype=np.int64)
            me.loop_triangles.foreach_get("vertices", tri)
            centres = co.reshape(-1, 3)[tri.reshape(-1, 3)].mean(axis=1)
    finally:
        evaluated.to_mesh_clear()
    verified, total = triangle_shares(mesh, verification, n_tri)
    n_poly = len(ob.data.polygons)
    if same:
        v = np.bincount(polygon, weights=verified, minlength=n_poly)
        t = np.bincount(polygon, weights=total, minlength=n_poly)
        return (t > 0) & (2 * v >= t)
    # Evaluated and base topology differ: the nearest evaluated triangle's verdict, in the object's own space.
    ok = (total > 0) & (2 * verified >= total)
    tree = KDTree(n_tri)
    for i, c in enumerate(centres.tolist()):
        tree.insert(c, i)
    tree.balance()
    base = np.empty(3 * n_poly)
    ob.data.polygons.foreach_get("center", base)
    return np.array([ok[tree.find(c)[1]] for c in base.reshape(-1, 3).tolist()], dtype=bool)


def record(settings, block, doc, fine):
    """Copy a verification's figures into `scene.scan_planner` (`settings`)."""
    settings.verified = True
    settings.verified_object = fine.name
    settings.verified_fraction = block["area_fraction_verified"]
    settings.verified_estimated = doc["views"][-1]["coverage_after"] if doc["views"] else 0.0
    settings.uncovered_regions = len(block["uncovered"]["regions"])
    settings.uncovered_area = block["uncovered"]["area"]
    settings.verify_seconds = block["seconds"]


def forget(settings):
    """Drop the recorded figures (a new plan was made or imported: they were the old plan's)."""
    if settings is not None:
        settings.verified = False
