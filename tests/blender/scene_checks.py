"""What an Import Plan may change, and what an imported plan must be, in the scene (the Blender test of plan
files and benchmarks/fuzz_plan_files.py check the same)."""

import bpy
import numpy as np


def snapshot():
    """What Import Plan may change: objects and their transforms, data, collections, texts, the recorded views."""
    s = bpy.context.scene.scan_planner
    return (sorted((ob.name, ob.type, tuple(round(c, 6) for row in ob.matrix_world for c in row))
                   for ob in bpy.data.objects),
            sorted((me.name, len(me.vertices), len(me.edges)) for me in bpy.data.meshes),
            len(bpy.data.cameras), sorted(c.name for c in bpy.data.collections),
            sorted((t.name, hash(t.as_string())) for t in bpy.data.texts),
            [v.name for v in s.views], s.summary)


def user_visible():
    """What a user would see change: objects and their data, collections, colour attributes, texts."""
    return (sorted((ob.name, ob.type, tuple(round(c, 6) for c in ob.location)) for ob in bpy.data.objects),
            sorted(c.name for c in bpy.data.collections),
            sorted((me.name, tuple(a.name for a in me.color_attributes)) for me in bpy.data.meshes),
            sorted(t.name for t in bpy.data.texts))


def scene_problem(doc):
    """What is wrong with the scene built from `doc` ('' when nothing): one scanner per view with a finite
    rotation and position, the registration graph's vertices the views and its edges on them, the views
    recorded in the sidebar."""
    k = len(doc["views"])
    coll = bpy.data.collections["Scan Plan"]
    scanners = sorted((ob for ob in coll.objects if "scan_view_id" in ob), key=lambda ob: ob["scan_view_id"])
    if [ob["scan_view_id"] for ob in scanners] != list(range(k)):
        return "the scanners are not the plan's views"
    for ob in scanners:
        m = np.array(ob.matrix_world)
        if not np.all(np.isfinite(m)) or abs(np.linalg.det(m[:3, :3]) - 1) > 1e-3:
            return f"{ob.name} has a transform that is not a finite rotation"
    me = bpy.data.objects["Registration Graph"].data
    co = np.empty(3 * len(me.vertices))
    me.vertices.foreach_get("co", co)
    ends = np.empty(2 * len(me.edges), dtype=np.int64)
    me.edges.foreach_get("vertices", ends)
    if len(me.vertices) != k or not np.all(np.isfinite(co)):
        return "the graph's vertices are not the views"
    if len(me.edges) != len(doc["registration"]["edges"]) or np.any((ends < 0) | (ends >= k)):
        return "the graph's edges do not join the plan's views"
    if len(me.attributes["sigma"].data) != len(me.edges):
        return "the graph's sigma is not one per edge"
    if len(bpy.context.scene.scan_planner.views) != k:
        return "the sidebar's views are not the plan's"
    return ""
