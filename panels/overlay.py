"""Viewport overlay: sigma labels on registration-graph edges, the selected view's neighbours highlighted, and
each scanner's view number (its place in the acquisition order: the tour's, when the plan has one).

Only registered with a user interface (no GPU drawing in background mode).
"""

import bpy

from ..addon import scene

_handles = []


def edges_to_draw(context):
    """[(a_world, b_world, sigma, touches_active)] for the graph's edges, or [] when hidden."""
    settings = getattr(context.scene, "scan_planner", None)
    graph = bpy.data.objects.get(scene.GRAPH)
    if settings is None or not settings.show_graph or graph is None or not graph.get(scene.OWNED):
        return []
    me = graph.data
    sigma = me.attributes.get("sigma")
    active = context.active_object
    active_id = active.get("scan_view_id") if active is not None and active.get(scene.OWNED) else None
    mw = graph.matrix_world
    out = []
    for e in me.edges:
        a, b = e.vertices
        s = sigma.data[e.index].value if sigma is not None else 0.0
        out.append((mw @ me.vertices[a].co, mw @ me.vertices[b].co, s, active_id in (a, b)))
    return out


def numbers_to_draw(context):
    """[(world position, text)]: each planned view's number at its scanner, or [] when hidden."""
    settings = getattr(context.scene, "scan_planner", None)
    if settings is None or not settings.show_numbers:
        return []
    return [(ob.matrix_world.translation.copy(), str(ob["scan_view_id"])) for ob in scene.plan_views()
            if not ob.hide_viewport]


def _draw_lines():
    import gpu
    from gpu_extras.batch import batch_for_shader
    lines = [(a, b) for a, b, _, hot in edges_to_draw(bpy.context) if hot]
    if not lines:
        return
    shader = gpu.shader.from_builtin("UNIFORM_COLOR")
    batch = batch_for_shader(shader, "LINES", {"pos": [p for pair in lines for p in pair]})
    gpu.state.line_width_set(3.0)
    shader.uniform_float("color", (1.0, 0.6, 0.1, 1.0))
    batch.draw(shader)
    gpu.state.line_width_set(1.0)


def _draw_labels():
    import blf
    from bpy_extras.view3d_utils import location_3d_to_region_2d
    context = bpy.context
    settings = getattr(context.scene, "scan_planner", None)
    if settings is None:
        return
    region, rv3d = context.region, context.region_data
    for position, text in numbers_to_draw(context):
        p = location_3d_to_region_2d(region, rv3d, position)
        if p is None:
            continue
        blf.color(0, 1.0, 0.85, 0.2, 1.0)
        blf.size(0, 14)
        blf.position(0, p.x + 6, p.y + 6, 0)
        blf.draw(0, text)
    if not settings.show_labels:
        return
    for a, b, sigma, hot in edges_to_draw(context):
        p = location_3d_to_region_2d(region, rv3d, (a + b) / 2)
        if p is None:
            continue
        blf.color(0, *((1.0, 0.6, 0.1, 1.0) if hot else (1.0, 1.0, 1.0, 0.8)))
        blf.size(0, 12)
        blf.position(0, p.x, p.y, 0)
        blf.draw(0, f"{sigma:.2f}")


def register():
    if bpy.app.background:
        return
    space = bpy.types.SpaceView3D
    _handles.append((space.draw_handler_add(_draw_lines, (), "WINDOW", "POST_VIEW"), "WINDOW"))
    _handles.append((space.draw_handler_add(_draw_labels, (), "WINDOW", "POST_PIXEL"), "WINDOW"))


def unregister():
    while _handles:
        handle, region = _handles.pop()
        bpy.types.SpaceView3D.draw_handler_remove(handle, region)
