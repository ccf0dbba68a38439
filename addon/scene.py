"""The plan in the scene (DESIGN.md, "In Blender"): collection "Scan Plan", one
object per view, the "Registration Graph" mesh, the "Scan Path" curve of a
toured plan, and the `scan_coverage` colour attribute on the target.

Planning again replaces the contents of "Scan Plan" and nothing else. `build_plan` checks the whole
document (core.plan.validate_document) before it changes anything, so a refused plan leaves the scene as it
was, and every index it hands Blender (the graph's edge endpoints) is checked again where it is used.
"""

import math

import bpy
import numpy as np
from mathutils import Matrix
from mathutils.kdtree import KDTree

from ..core.errors import PlanFormatError
from ..core.plan import dumps, validate_document, view_name

COLLECTION = "Scan Plan"
GRAPH = "Registration Graph"
PATH = "Scan Path"              # the tour's path: a poly spline through tour.path
COVERAGE_ATTRIBUTE = "scan_coverage"
VERIFIED_ATTRIBUTE = "scan_verified"
SCAN_POINTS = "Scan Points"     # the collection inside "Scan Plan" of the imported simulated scans
PLAN_TEXT = "scan_plan.json"
OWNED = "scan_planner_owned"   # custom property on every object the planner made
# Colours of sample status 0 not coverable, 1 not covered, 2 covered (linear RGBA); verified faces take
# the covered colour, unverified ones the not covered one.
STATUS_COLOURS = np.array([(0.35, 0.35, 0.35, 1.0), (0.85, 0.08, 0.05, 1.0), (0.10, 0.65, 0.15, 1.0)])


def clear_plan():
    """Remove everything inside "Scan Plan" (objects and their now unused data, and the "Scan Points"
    collection); keep other objects."""
    coll = bpy.data.collections.get(COLLECTION)
    if coll is None:
        return
    for c in [coll, *coll.children_recursive]:
        ours = c == coll or c.name == SCAN_POINTS          # a collection the user made in there stays as it is
        for ob in list(c.objects):
            if ob.get(OWNED):
                _remove_object(ob)
            elif ours:
                c.objects.unlink(ob)   # a user's object linked here too: leave it alone
    points = coll.children.get(SCAN_POINTS)
    if points is not None and not points.all_objects and not points.children:
        bpy.data.collections.remove(points)


def _remove_object(ob):
    """Remove one of the planner's objects and its data when nothing else uses it."""
    data = ob.data
    bpy.data.objects.remove(ob, do_unlink=True)
    remove_unused(data)


def remove_unused(data):
    """Remove a mesh, camera or curve datablock that nothing uses any more (None, or one already removed: nothing)."""
    if data is None:
        return
    try:
        if data.users:
            return
        for kind, pool in ((bpy.types.Mesh, bpy.data.meshes), (bpy.types.Camera, bpy.data.cameras),
                           (bpy.types.Curve, bpy.data.curves)):
            if isinstance(data, kind):
                pool.remove(data)
                return
    except ReferenceError:
        pass


def plan_collection(scene):
    coll = bpy.data.collections.get(COLLECTION)
    if coll is None:
        coll = bpy.data.collections.new(COLLECTION)
    if coll.name not in scene.collection.children:
        scene.collection.children.link(coll)
    return coll


def view_matrix(position, direction, up):
    """World matrix of a Blender camera at `position` looking along `direction` with `up`.

    `up` is made perpendicular to `direction` first (the contract's up is; a hand-edited one may be a little
    off), so the matrix is a rotation; raises PlanFormatError when the result is not finite (a zero vector, or
    up parallel to direction: validate_document refuses those first).
    """
    with np.errstate(all="ignore"):
        a = np.asarray(direction, dtype=np.float64)
        a = a / np.linalg.norm(a)
        u = np.asarray(up, dtype=np.float64)
        u = u - np.dot(u, a) * a
        u = u / np.linalg.norm(u)
        r = np.cross(a, u)
    columns = np.column_stack([r, u, -a, np.asarray(position, dtype=np.float64)])
    if not np.all(np.isfinite(columns)):
        raise PlanFormatError(f"a view at {list(position)} looking along {list(direction)} with up {list(up)} "
                              "has no finite orientation")
    m = Matrix.Identity(4)
    for i in range(3):
        m[i][0], m[i][1], m[i][2], m[i][3] = (float(x) for x in columns[i])
    return m


def _camera_data(name, sensor):
    cam = bpy.data.cameras.new(name)
    h, v = (math.radians(x) for x in sensor["fov"])
    cam.sensor_fit = "HORIZONTAL"
    cam.sensor_width = 36.0
    cam.lens = cam.sensor_width / (2.0 * math.tan(h / 2.0))     # Blender keeps it within its own limits
    cam.sensor_height = 2.0 * cam.lens * math.tan(v / 2.0)
    cam.clip_start, cam.clip_end = (float(x) for x in sensor["range"])
    cam.display_size = 0.5 * float(sensor["range"][0])
    return cam


def _tls_marker_mesh(name, size, vertical_fov):
    """A scanner head (octahedron) on three tripod legs, with circles marking its vertical field of view.

    Built in the marker's local frame: +Y is world up (the object is rotated so), the head at the origin.
    """
    s = size
    verts = [(0, s, 0), (s * .5, 0, 0), (0, 0, s * .5), (-s * .5, 0, 0), (0, 0, -s * .5), (0, -s, 0),
             (2.0 * s, -6 * s, 0), (-s, -6 * s, 1.73 * s), (-s, -6 * s, -1.73 * s)]
    faces = [(0, 1, 2), (0, 2, 3), (0, 3, 4), (0, 4, 1), (5, 2, 1), (5, 3, 2), (5, 4, 3), (5, 1, 4)]
    edges = [(5, 6), (5, 7), (5, 8)]
    radius = 4 * s
    top, bottom = (math.radians(a) for a in vertical_fov)
    for zenith in (top, math.pi - bottom):
        if zenith <= 1e-6 or zenith >= math.pi - 1e-6:
            continue          # no blind cone at that end: nothing to mark
        first = len(verts)
        for k in range(32):
            phi = 2 * math.pi * k / 32
            verts.append((radius * math.sin(zenith) * math.cos(phi), radius * math.cos(zenith),
                          radius * math.sin(zenith) * math.sin(phi)))
            edges.append((first + k, first + (k + 1) % 32))
    me = bpy.data.meshes.new(name)
    me.from_pydata(verts, edges, faces)
    return me


def build_plan(doc, targets, sample_points=None, sample_status=None, scene=None):
    """Build (or rebuild) the plan of view-plan document `doc` in the scene.

    Parameters
    ----------
    doc : dict, a view-plan document; checked first (PlanFormatError, nothing changed, when it is refused)
    targets : list of mesh objects that were planned against (they get `scan_coverage`)
    sample_points : (s, 3) float or None, world-space samples
    sample_status : (s,) int or None, 0 not coverable, 1 not covered, 2 covered
    scene : bpy.types.Scene or None, the scene "Scan Plan" is linked into (default: the context's)
    """
    validate_document(doc)
    matrices = [view_matrix(v["position"], v["direction"], v["up"]) for v in doc["views"]]
    edges = _graph_edges(doc)
    scene = scene or bpy.context.scene
    clear_plan()
    coll = plan_collection(scene)
    sensor = doc["sensor"]
    diag = float(np.linalg.norm(np.subtract(doc["target"]["bbox_max"], doc["target"]["bbox_min"])))
    views = []
    for view, matrix in zip(doc["views"], matrices):
        name = view_name(view["id"])
        if sensor["type"] == "tls":
            ob = bpy.data.objects.new(name, _tls_marker_mesh(name, min(0.05, 0.02 * diag), sensor["vertical_fov"]))
        else:
            ob = bpy.data.objects.new(name, _camera_data(name, sensor))
        ob.matrix_world = matrix          # a tls marker's local +Y is up
        ob["scan_view_id"] = int(view["id"])
        ob["new_points"] = int(view["new_points"])
        ob["coverage_after"] = float(view["coverage_after"])
        ob["candidate"] = int(view["candidate"])
        ob[OWNED] = True
        coll.objects.link(ob)
        views.append(ob)
    graph = _build_graph(doc, edges, diag)
    coll.objects.link(graph)
    if "tour" in doc:
        coll.objects.link(_build_path(doc["tour"], diag))
    if sample_points is not None and sample_status is not None:
        for ob in targets:
            paint_coverage(ob, sample_points, sample_status)
    text = bpy.data.texts.get(PLAN_TEXT) or bpy.data.texts.new(PLAN_TEXT)
    text.from_string(dumps(doc))
    return coll


def plan_views():
    """The plan's scanner objects in acquisition order."""
    coll = bpy.data.collections.get(COLLECTION)
    if coll is None:
        return []
    views = [ob for ob in coll.objects if ob.get(OWNED) and "scan_view_id" in ob]
    return sorted(views, key=lambda ob: ob["scan_view_id"])


def select_view(context, name):
    """Select scanner `name`, make it active and, for a camera, the scene camera."""
    ob = bpy.data.objects.get(name)
    if ob is None or not ob.get(OWNED):
        return None
    for other in context.view_layer.objects:
        if other.select_get():
            other.select_set(False)
    if ob.name in context.view_layer.objects:
        ob.select_set(True)
        context.view_layer.objects.active = ob
    if ob.type == "CAMERA":
        context.scene.camera = ob
    return ob


def set_visibility(show_frustums=True, show_graph=True, show_path=True):
    """Show or hide the scanners, the registration graph and the tour's path in the viewport."""
    for ob in plan_views():
        ob.hide_viewport = not show_frustums
    for name, show in ((GRAPH, show_graph), (PATH, show_path)):
        ob = bpy.data.objects.get(name)
        if ob is not None and ob.get(OWNED):
            ob.hide_viewport = not show


def _graph_edges(doc):
    """[(a, b)] of the registration edges, each endpoint checked to be one of the plan's views, and their sigma."""
    n = len(doc["views"])
    pairs, sigma = [], []
    for e, (a, b, s) in enumerate(doc["registration"]["edges"]):
        if not (type(a) is int and type(b) is int and 0 <= a < b < n):
            raise PlanFormatError(f"view plan registration.edges[{e}]: [{a!r}, {b!r}] does not join two of the "
                                  f"{n} views")
        pairs.append((a, b))
        sigma.append(s)
    return pairs, np.array(sigma, dtype=np.float32)


def _build_graph(doc, edges, diag):
    positions = [v["position"] for v in doc["views"]]
    pairs, sigma = edges
    me = bpy.data.meshes.new(GRAPH)
    me.from_pydata(positions, pairs, [])
    attr = me.attributes.new("sigma", "FLOAT", "EDGE")
    # from_pydata keeps the edge order given, so edge i is registration edge i.
    attr.data.foreach_set("value", sigma)
    me.update()
    ob = bpy.data.objects.new(GRAPH, me)
    ob["registration_threshold"] = float(doc["registration"]["threshold"])
    ob["connected"] = bool(doc["registration"]["connected"])
    ob[OWNED] = True
    # Tubes along the edges make the graph visible in renders; the mesh itself is untouched.
    mod = ob.modifiers.new("Graph Tubes", "NODES")
    mod.node_group = _tube_nodes()
    mod[mod.node_group.interface.items_tree["Radius"].identifier] = 0.004 * diag
    return ob


def _build_path(tour, diag):
    """The "Scan Path" object: a 3D poly spline through the tour's path (world coordinates), drawn as a thin
    tube; custom properties `tour_metric` and `tour_length` (metres)."""
    path = np.asarray(tour["path"], dtype=np.float64).reshape(-1, 3)
    cu = bpy.data.curves.new(PATH, "CURVE")
    cu.dimensions = "3D"
    cu.bevel_depth = 0.002 * diag
    spline = cu.splines.new("POLY")
    spline.points.add(len(path) - 1)
    spline.points.foreach_set("co", np.column_stack([path, np.ones(len(path))]).ravel())
    ob = bpy.data.objects.new(PATH, cu)
    ob["tour_metric"] = str(tour["metric"])
    ob["tour_length"] = float(tour["length"])
    ob[OWNED] = True
    return ob


TUBES = "Scan Plan Graph Tubes"


def _radius_nodes(name, build):
    """The geometry-node group `name` (Geometry and Radius in, Geometry out), made once per file:
    `build(nodes, links, source, sink)` adds what lies between its input and output."""
    group = bpy.data.node_groups.get(name)
    if group is not None:
        return group
    group = bpy.data.node_groups.new(name, "GeometryNodeTree")
    group.interface.new_socket("Geometry", in_out="INPUT", socket_type="NodeSocketGeometry")
    radius = group.interface.new_socket("Radius", in_out="INPUT", socket_type="NodeSocketFloat")
    radius.default_value = 0.001
    group.interface.new_socket("Geometry", in_out="OUTPUT", socket_type="NodeSocketGeometry")
    build(group.nodes, group.links, group.nodes.new("NodeGroupInput"), group.nodes.new("NodeGroupOutput"))
    return group


def _tube_nodes():
    """A geometry-node group turning edges into round tubes of a given radius."""
    def build(nodes, links, source, sink):
        to_curve = nodes.new("GeometryNodeMeshToCurve")
        circle = nodes.new("GeometryNodeCurvePrimitiveCircle")
        circle.inputs["Resolution"].default_value = 8
        to_mesh = nodes.new("GeometryNodeCurveToMesh")
        links.new(source.outputs["Geometry"], to_curve.inputs["Mesh"])
        links.new(source.outputs["Radius"], circle.inputs["Radius"])
        links.new(to_curve.outputs["Curve"], to_mesh.inputs["Curve"])
        links.new(circle.outputs["Curve"], to_mesh.inputs["Profile Curve"])
        links.new(to_mesh.outputs["Mesh"], sink.inputs["Geometry"])
    return _radius_nodes(TUBES, build)


def paint_coverage(ob, sample_points, sample_status):
    """Corner colour attribute `scan_coverage` on `ob` from the status of the sample nearest each face."""
    me = ob.data
    n_faces = len(me.polygons)
    if n_faces == 0:
        return
    centres = np.empty(n_faces * 3)
    me.polygons.foreach_get("center", centres)
    mw = np.array(ob.matrix_world)
    centres = centres.reshape(-1, 3) @ mw[:3, :3].T + mw[:3, 3]
    tree = KDTree(len(sample_points))
    for i, p in enumerate(np.asarray(sample_points).tolist()):
        tree.insert(p, i)
    tree.balance()
    face_status = np.array([sample_status[tree.find(c)[1]] for c in centres.tolist()], dtype=np.int64)
    paint_faces(me, COVERAGE_ATTRIBUTE, face_status)


def paint_faces(me, name, face_status):
    """Corner colour attribute `name` on mesh `me`, each polygon in the STATUS_COLOURS of its status (n_faces,)
    on all its corners; it becomes the active and render colour (replacing an older one of that name)."""
    n_faces = len(me.polygons)
    loop_totals = np.empty(n_faces, dtype=np.int64)
    me.polygons.foreach_get("loop_total", loop_totals)
    colours = STATUS_COLOURS[np.repeat(np.asarray(face_status, dtype=np.int64), loop_totals)].astype(np.float32)
    if name in me.color_attributes:
        me.color_attributes.remove(me.color_attributes[name])
    attr = me.color_attributes.new(name, "FLOAT_COLOR", "CORNER")
    attr.data.foreach_set("color", colours.ravel())
    me.color_attributes.active_color = attr
    me.color_attributes.render_color_index = me.color_attributes.active_color_index
    me.update()


def paint_verified(ob, polygon_verified):
    """Corner colour attribute `scan_verified` on `ob`: verified polygons (n_faces,) bool green, others red."""
    paint_faces(ob.data, VERIFIED_ATTRIBUTE, np.where(np.asarray(polygon_verified, dtype=bool), 2, 1))


def build_scan_points(scans, scene=None, radius=0.001):
    """Replace the "Scan Points" collection's objects (inside "Scan Plan") by one object per simulated scan.

    Parameters
    ----------
    scans : list of (view id, points (k, 3) float, world coordinates)
    radius : float, metres: the radius the points are drawn with (a Mesh to Points modifier; the mesh itself
        holds only the vertices)

    Returns the objects, `Scan_NNN_points` (meshes of vertices only, custom property `scan_points_view`);
    without scans the collection is removed (when nothing else is in it).
    """
    scene = scene or bpy.context.scene
    coll = plan_collection(scene)
    points = coll.children.get(SCAN_POINTS)
    if points is not None:
        for ob in list(points.objects):
            if ob.get(OWNED):
                _remove_object(ob)
        if not scans and not points.all_objects and not points.children:
            bpy.data.collections.remove(points)
    if not scans:
        return []
    if points is None:
        points = bpy.data.collections.new(SCAN_POINTS)
        coll.children.link(points)
    group = _points_nodes()
    out = []
    for view_id, xyz in scans:
        name = f"{view_name(view_id)}_points"
        xyz = np.ascontiguousarray(xyz, dtype=np.float64).reshape(-1, 3)
        me = bpy.data.meshes.new(name)
        me.vertices.add(len(xyz))
        me.vertices.foreach_set("co", xyz.ravel())
        me.update()
        ob = bpy.data.objects.new(name, me)
        ob["scan_points_view"] = int(view_id)
        ob[OWNED] = True
        mod = ob.modifiers.new("Scan Points", "NODES")
        mod.node_group = group
        mod[group.interface.items_tree["Radius"].identifier] = float(radius)
        points.objects.link(ob)
        out.append(ob)
    return out


POINTS_NODES = "Scan Plan Scan Points"


def _points_nodes():
    """A geometry-node group drawing a mesh's vertices as points of a given radius."""
    def build(nodes, links, source, sink):
        to_points = nodes.new("GeometryNodeMeshToPoints")
        links.new(source.outputs["Geometry"], to_points.inputs["Mesh"])
        links.new(source.outputs["Radius"], to_points.inputs["Radius"])
        links.new(to_points.outputs["Points"], sink.inputs["Geometry"])
    return _radius_nodes(POINTS_NODES, build)
