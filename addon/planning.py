"""One planning run in Blender, shared by the CLI and the Plan operator.

`prepare` reads the targets' triangles and builds the ray caster (main
thread); `core.pipeline.plan_scan` can then run anywhere (it never touches
bpy); `apply` builds the scene and records the results (main thread).
"""

import math

import bpy

from ..core.raycast import make_caster
from . import scene, target
from .raycast_bvh import BVHRayCaster


def prepare(objects, name, source, backend):
    """(TargetMesh, ray caster) for the objects; raises PlanInputError on a bad target or backend."""
    mesh, caster, _ = prepare_rough(objects, name, source, backend)
    return mesh, caster


def prepare_rough(objects, name, source, backend, rough=None, faces_name="rough faces"):
    """(TargetMesh, ray caster, `target.rough` block or None) for a rough copy of the objects
    (`target.rough_target_mesh`; `rough` a core.rough.RoughModel, or None for the objects as they are)."""
    mesh, block = target.rough_target_mesh(objects, name, source, rough, faces_name)
    return mesh, make_caster(backend, mesh.vertices, mesh.faces, bvh_factory=BVHRayCaster), block


def apply(result, objects, bpy_scene=None, rough=None):
    """Build the plan of `result` (a core PlanResult) in the scene; returns its document, with `rough` (the
    block of `prepare_rough`, when the plan was made on a rough copy) as its `target.rough`."""
    bpy_scene = bpy_scene or bpy.context.scene
    doc = result.document
    if rough is not None:
        doc["target"]["rough"] = rough
    scene.build_plan(doc, objects, result.samples.points, result.status, bpy_scene)
    record(doc, bpy_scene)
    return doc


def record(doc, bpy_scene):
    """Copy a plan's views and summary into `scene.scan_planner` (when the add-on is registered)."""
    settings = getattr(bpy_scene, "scan_planner", None)
    if settings is None:
        return
    settings.views.clear()
    previous = 0.0
    for view in doc["views"]:
        item = settings.views.add()
        item.name = scene.view_name(view["id"])
        item.view_id = view["id"]
        item.new_points = view["new_points"]
        item.coverage_after = view["coverage_after"]
        item.gain = view["coverage_after"] - previous
        item.bridge = bool(view.get("bridge", False))
        previous = view["coverage_after"]
    settings["active_view"] = -1          # without running the selection callback
    cov = doc["coverage"]
    settings.area_coverable = cov["area_fraction_coverable"]
    settings.area_covered = cov["area_fraction_covered"]
    settings.connected = doc["registration"]["connected"]
    settings.connecting_added = int(doc["candidates"].get("connecting", 0))
    settings.seconds = doc["timing"].get("total", 0.0)
    settings.summary = summary_line(doc)
    settings.tour_summary = tour_line(doc)
    settings.verified = False             # a verification was of the plan before


def coverage_hint(doc):
    """A hint when little of the target is measurable at all (usually the file's units), else ''."""
    cov = doc["coverage"]["area_fraction_coverable"]
    if cov >= 0.5:
        return ""
    size = math.dist(doc["target"]["bbox_min"], doc["target"]["bbox_max"])
    lo, hi = doc["sensor"]["range"]
    return (f"only {100 * cov:.1f}% of the area is measurable: the target is {size:.3g} m across and the sensor "
            f"works at {lo:g}-{hi:g} m; check the scale (the file's units) or the sensor")


def tour_line(doc):
    """'walking 56.7 m from (x, y, z), against 142.4 m in coverage order' for a toured plan; why the views are
    in coverage order when a tour could not be made; '' otherwise."""
    tour = doc.get("tour")
    if tour is None:
        note = doc.get("diagnostics", {}).get("tour")
        return f"not made, the views are in coverage order: {note}" if note else ""
    start = ", ".join(f"{c:.3g}" for c in tour["start"])
    line = f"{tour['metric']} {tour['length']:.4g} m from ({start})"
    if "coverage_order_length" in tour:
        line += f", against {tour['coverage_order_length']:.4g} m in coverage order"
    return line


def summary_line(doc):
    """'N views, proven optimal' / 'N views, at most M more than the optimum' / 'N views'."""
    solver, n = doc["solver"], len(doc["views"])
    if solver.get("optimal"):
        return f"{n} views, proven optimal"
    bound = solver.get("lower_bound")
    if bound is None:
        return f"{n} views"
    gap = solver.get("cost", n) - bound
    if solver.get("view_cost", {}).get("mode", "unit") == "unit":
        return f"{n} views, at most {gap:g} more than the optimum"
    return f"{n} views, cost {solver.get('cost', n):.4g}, at most {gap:.4g} above the optimum"
