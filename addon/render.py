"""Pictures of a plan in Workbench: the overview, the top-down map and the view through a scanner.

`render_plan` (`plan --render`) and `render_map` (`plan --map`) draw the plan's target and, made for the picture
only, its scanners as numbered markers (spheres with their view id, as in the names Scan_NNN), the frustum
outlines of camera and triangulation sensors, a tls scanner's stand down to the floor below it, the
registration graph and the tour path when the plan has one. A target that encloses space (a room, a floor) is
cut below its ceiling (`cut_height`) so that the plan inside shows; the cut's section is drawn in black.

Everything made for a picture lies in a temporary collection and is removed afterwards; the user's objects are
only hidden from the render meanwhile (the target by a world-space copy) and the scene's render settings are
restored, so a .blend saved afterwards is as it was. `Pictures` keeps the copies for several pictures (the
report's), which may be coloured per face (`Pictures.paint`).

Headless, Blender's first GPU context prints `EGL Error (0x3009)` lines while it probes for the newest OpenGL
version the driver offers (a context is made on the next one tried); `quiet_render` keeps just those lines
(and the render's own `Saved:` line) from the terminal and passes everything else through.
"""

import contextlib
import json
import math
import os
import re
import sys
import tempfile

import bmesh
import bpy
import numpy as np
from mathutils import Matrix, Vector

from .scene import COLLECTION, OWNED, remove_unused, view_matrix

PICTURE_COLLECTION = "Scan Plan Picture"
OVERVIEW_SIZE = (1280, 960)
MAP_SIZE = 1600          # pixels along the map's longer side
VIEW_SIZE = (480, 360)
# Linear RGBA (the pictures use the Standard view transform, so these are what the PNG shows, as sRGB).
MARKER_COLOUR = (0.02, 0.16, 0.95, 1.0)     # blue: apart from the coverage colours (grey, red, green)
LABEL_COLOUR = (0.0, 0.0, 0.0, 1.0)         # black on a white plate with a black border
PLATE_COLOUR = (1.0, 1.0, 1.0, 1.0)
FRUSTUM_COLOUR = MARKER_COLOUR
PATH_COLOUR = (1.0, 0.35, 0.0, 1.0)         # orange
GRAPH_COLOUR = (0.25, 0.25, 0.25, 1.0)
SECTION_COLOUR = (0.0, 0.0, 0.0, 1.0)
SCALE_COLOURS = ((0.0, 0.0, 0.0, 1.0), (1.0, 1.0, 1.0, 1.0))
BACKGROUND = (1.0, 1.0, 1.0)
# Sizes on the picture, pixels.
MARKER_PX, LABEL_PX, LINE_PX = 9.0, 22.0, 1.6
CUT_ABOVE_FLOOR = 1.2   # metres
PICTURE_KEY = "scan_planner_picture"   # a picture's camera (a map's georeference): JSON in the PNG's "Note" text
EGL_PROBE = re.compile(rb"^EGL Error \(0x3009\)")
# The render's report of the file it saved (Blender 5: "00:01.20  render | Saved: '…'"; 4.2: "Saved: '…'", then
# "Time: 00:01.15 (Saving: 00:00.08)" and an empty line).
RENDER_SAVED = re.compile(rb"^(?:[0-9:.]+ +render +\| )?Saved: '|^Time: [0-9:.]+ \(Saving: [0-9:.]+\)\s*$|^\s*$")


# -- what a plan says about its pictures --------------------------------------------------------------------

def is_enclosure(doc):
    """Whether the plan's target encloses the space its scanners stand in (a room, a floor): its mesh has a
    piece whose normals point inwards, or the tripods were placed inside it."""
    mesh = doc.get("diagnostics", {}).get("mesh") or {}
    return bool(mesh.get("inward_pieces", 0)) or doc.get("candidates", {}).get("layout") == "inside"


def cut_height(doc):
    """The height an enclosure is cut at for the pictures (None for an object): as an architect's plan,
    CUT_ABOVE_FLOOR above the floor (the bottom of the target), through doors and windows; in a target lower than
    2.67 m, at 0.45 of its height."""
    if not is_enclosure(doc):
        return None
    lo, hi = float(doc["target"]["bbox_min"][2]), float(doc["target"]["bbox_max"][2])
    return lo + min(CUT_ABOVE_FLOOR, 0.45 * (hi - lo))


def tour_path(doc):
    """The tour block's path (k, 3) float when it is a usable polyline (at least two finite points), else None.

    The block is optional and written by other programs: anything else in it is ignored, not refused.
    """
    tour = doc.get("tour")
    path = tour.get("path") if isinstance(tour, dict) else None
    if not isinstance(path, list) or len(path) < 2:
        return None
    try:
        points = np.array(path, dtype=np.float64)
    except (TypeError, ValueError):
        return None
    if points.ndim != 2 or points.shape[1] != 3 or not np.all(np.isfinite(points)):
        return None
    return points


def round_length(span):
    """The largest 1, 2 or 5 x 10^k metres not above `span` (> 0): a scale bar's length."""
    k = math.floor(math.log10(span))
    return max(m * 10.0 ** k for m in (1, 2, 5) if m * 10.0 ** k <= span * (1 + 1e-9))


def length_label(metres):
    """'2 m', '50 cm', '5 mm'."""
    if metres >= 1:
        return f"{metres:g} m"
    if metres >= 0.01:
        return f"{round(metres * 100, 6):g} cm"
    return f"{round(metres * 1000, 6):g} mm"


# -- headless GPU noise -----------------------------------------------------------------------------------------

@contextlib.contextmanager
def _filtered(fd, drop):
    """Run the body with file descriptor `fd` captured; afterwards write back to it every line `drop` does
    not match. Blender prints from C, below Python's sys.stdout and sys.stderr."""
    stream = sys.stdout if fd == 1 else sys.stderr
    stream.flush()
    try:
        saved = os.dup(fd)
    except OSError:            # nothing open there: nothing to filter
        yield
        return
    with tempfile.TemporaryFile() as capture:
        os.dup2(capture.fileno(), fd)
        try:
            yield
        finally:
            stream.flush()
            os.dup2(saved, fd)
            os.close(saved)
            capture.seek(0)
            kept = b"".join(line for line in capture.read().splitlines(keepends=True) if not drop.match(line))
            while kept:
                kept = kept[os.write(fd, kept):]


@contextlib.contextmanager
def quiet_render():
    """Keep the GPU probe's `EGL Error (0x3009)` lines (stderr) and the render's `Saved: '…'` report (stdout,
    naming the hidden temporary file the command writes before its rename) from the terminal; pass
    everything else through."""
    with _filtered(2, EGL_PROBE), _filtered(1, RENDER_SAVED):
        yield


# -- geometry made in numpy ---------------------------------------------------------------------------------------

def _sphere(centres, radii, rings=6, segments=12):
    """UV spheres at `centres` (k, 3) of `radii` (k,): vertices (k * n, 3) and quad/triangle faces (list)."""
    theta = np.linspace(0.0, math.pi, rings + 1)[1:-1]
    phi = np.linspace(0.0, 2 * math.pi, segments, endpoint=False)
    ring = np.stack([np.sin(theta)[:, None] * np.cos(phi), np.sin(theta)[:, None] * np.sin(phi),
                     np.cos(theta)[:, None] * np.ones_like(phi)], axis=-1).reshape(-1, 3)
    unit = np.vstack([[0, 0, 1], ring, [0, 0, -1]])
    n = len(unit)
    faces = []
    for j in range(segments):
        k = (j + 1) % segments
        faces.append((0, 1 + j, 1 + k))
        for r in range(rings - 2):
            a, b = 1 + r * segments, 1 + (r + 1) * segments
            faces.append((a + j, b + j, b + k, a + k))
        last = 1 + (rings - 2) * segments
        faces.append((last + k, last + j, n - 1))
    centres, radii = np.asarray(centres, dtype=np.float64).reshape(-1, 3), np.asarray(radii, dtype=np.float64)
    verts = (centres[:, None, :] + radii.reshape(-1, 1, 1) * unit[None]).reshape(-1, 3)
    return verts, [tuple(i + m * n for i in f) for m in range(len(centres)) for f in faces]


def _tubes(starts, ends, radii, sides=6):
    """Open prisms along segments starts[i] -> ends[i] (k, 3) of `radii` (k,): vertices and quad faces."""
    a, b = np.asarray(starts, dtype=np.float64).reshape(-1, 3), np.asarray(ends, dtype=np.float64).reshape(-1, 3)
    radii = np.broadcast_to(np.asarray(radii, dtype=np.float64), (len(a),))
    t = b - a
    length = np.linalg.norm(t, axis=1)
    keep = length > 1e-12
    a, b, t, radii = a[keep], b[keep], t[keep] / length[keep, None], radii[keep]
    # Any perpendicular: cross with the axis the segment is least along.
    other = np.eye(3)[np.argmin(np.abs(t), axis=1)]
    u = np.cross(t, other)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    v = np.cross(t, u)
    ang = np.linspace(0.0, 2 * math.pi, sides, endpoint=False)
    ring = (np.cos(ang)[None, :, None] * u[:, None] + np.sin(ang)[None, :, None] * v[:, None]) * radii[:, None, None]
    verts = np.concatenate([a[:, None] + ring, b[:, None] + ring], axis=1).reshape(-1, 3)
    per = 2 * sides
    faces = [(m * per + j, m * per + (j + 1) % sides, m * per + sides + (j + 1) % sides, m * per + sides + j)
             for m in range(len(a)) for j in range(sides)]
    return verts, faces


def _rectangle(lo, hi, z):
    """The corners (4, 3) of the rectangle lo[:2]..hi[:2] at height z, counter-clockwise."""
    return np.array([(lo[0], lo[1], z), (hi[0], lo[1], z), (hi[0], hi[1], z), (lo[0], hi[1], z)])


def _mesh_arrays(me):
    """Vertices (n, 3) and polygons (list of tuples) of mesh `me`."""
    co = np.empty(len(me.vertices) * 3)
    me.vertices.foreach_get("co", co)
    index = np.empty(len(me.loops), dtype=np.int64)
    me.loops.foreach_get("vertex_index", index)
    start = np.empty(len(me.polygons), dtype=np.int64)
    total = np.empty(len(me.polygons), dtype=np.int64)
    me.polygons.foreach_get("loop_start", start)
    me.polygons.foreach_get("loop_total", total)
    return co.reshape(-1, 3), [tuple(index[s:s + t]) for s, t in zip(start.tolist(), total.tolist())]


def _paint_polygons(me, colours, name="scan_picture"):
    """A corner colour attribute `name` on `me`, each polygon in its row of `colours` (n_polygons, 4) or in the
    one colour (4,); it becomes the active and render colour."""
    total = np.empty(len(me.polygons), dtype=np.int64)
    me.polygons.foreach_get("loop_total", total)
    colours = np.asarray(colours, dtype=np.float32)
    if colours.ndim == 1:
        corner = np.broadcast_to(colours, (int(total.sum()), 4))
    else:
        corner = np.repeat(colours, total, axis=0)
    attr = me.color_attributes.get(name) or me.color_attributes.new(name, "FLOAT_COLOR", "CORNER")
    attr.data.foreach_set("color", np.ascontiguousarray(corner, dtype=np.float32).ravel())
    me.color_attributes.active_color = attr
    me.color_attributes.render_color_index = me.color_attributes.active_color_index


def _vertex_heights(me):
    co = np.empty(len(me.vertices) * 3)
    me.vertices.foreach_get("co", co)
    return co[2::3]


def _polygon_frames(me):
    """Centres (n, 3), unit normals (n, 3) and areas (n,) of the polygons of `me`."""
    n = len(me.polygons)
    centres, normals, areas = np.empty(3 * n), np.empty(3 * n), np.empty(n)
    me.polygons.foreach_get("center", centres)
    me.polygons.foreach_get("normal", normals)
    me.polygons.foreach_get("area", areas)
    return centres.reshape(-1, 3), normals.reshape(-1, 3), areas


# -- the scene settings a picture changes ----------------------------------------------------------------------

_SETTINGS = (
    ("render", ("engine", "resolution_x", "resolution_y", "resolution_percentage", "filepath", "film_transparent",
                "stamp_note_text")),      # and every use_stamp* flag (_stamp_flags)
    ("render.image_settings", ("file_format", "color_mode", "color_depth", "compression")),
    ("display.shading", ("light", "color_type", "show_cavity", "show_object_outline", "object_outline_color",
                         "show_backface_culling", "show_shadows", "show_specular_highlight", "background_type",
                         "background_color")),
    ("view_settings", ("view_transform", "look", "exposure", "gamma")),
)


def _struct(scene, path):
    s = scene
    for part in path.split("."):
        s = getattr(s, part)
    return s


def _stamp_flags(render):
    """The render's use_stamp* flags (which metadata a PNG gets; the set differs between Blender versions)."""
    return [n for n in dir(render) if n.startswith("use_stamp") and isinstance(getattr(render, n), bool)]


def _save_settings(scene):
    saved = []
    for path, names in _SETTINGS + (("render", tuple(_stamp_flags(scene.render))),):
        s = _struct(scene, path)
        for name in names:
            if hasattr(s, name):
                value = getattr(s, name)
                saved.append((path, name, tuple(value) if hasattr(value, "__len__") and not isinstance(value, str)
                              else value))
    return saved + [("", "camera", scene.camera), ("", "world", scene.world)]


def _restore_settings(scene, saved):
    for path, name, value in saved:
        s = _struct(scene, path) if path else scene
        try:
            setattr(s, name, value)
        except (AttributeError, TypeError, ValueError, ReferenceError):
            pass      # e.g. a camera removed meanwhile


def _picture_settings(scene):
    r = scene.render
    r.engine = "BLENDER_WORKBENCH"
    r.resolution_percentage = 100
    r.film_transparent = False
    for name in _stamp_flags(r):
        setattr(r, name, False)           # no date or render time: the same plan gives the same picture
    r.image_settings.file_format = "PNG"
    r.image_settings.color_mode = "RGB"
    r.image_settings.color_depth = "8"
    shading = scene.display.shading
    shading.light = "STUDIO"
    shading.color_type = "VERTEX"
    shading.show_cavity = False
    shading.show_object_outline = False       # it would darken thin lines; a label's plate has its own border
    shading.show_backface_culling = False
    shading.show_shadows = False
    shading.background_type = "VIEWPORT"
    shading.background_color = BACKGROUND
    scene.view_settings.view_transform = "Standard"
    scene.view_settings.look = "None"
    scene.view_settings.exposure = 0.0
    scene.view_settings.gamma = 1.0


def _default_targets(scene):
    """The mesh objects a picture shows as the target: those visible in renders outside "Scan Plan"."""
    plan = bpy.data.collections.get(COLLECTION)
    ours = set(plan.all_objects) if plan is not None else set()
    return [ob for ob in scene.objects if ob.type == "MESH" and not ob.hide_render and ob not in ours
            and not ob.get(OWNED)]


class Pictures:
    """World-space copies of the plan's target objects for pictures of the plan `doc`, and the pictures.

    While it is open every other object is hidden from the render; `close` (or leaving the `with` block)
    removes what it made and restores the scene. `paint(colours)` colours the copies' polygons (in the order
    of `surface()`); without it they keep the objects' own active colour attribute (`scan_coverage`).
    """

    def __init__(self, doc, targets=None, scene=None):
        self.doc = doc
        self.scene = scene or bpy.context.scene
        self.saved = _save_settings(self.scene)
        self.hidden = []
        self.world = None
        self.made = []            # (object, its data) to remove
        self.collection = bpy.data.collections.new(PICTURE_COLLECTION)
        self.scene.collection.children.link(self.collection)
        self.sensor = doc["sensor"]
        lo, hi = np.asarray(doc["target"]["bbox_min"], float), np.asarray(doc["target"]["bbox_max"], float)
        self.bbox = (lo, hi)
        self.diag = max(float(np.linalg.norm(hi - lo)), 1e-9)
        self.positions = np.array([v["position"] for v in doc["views"]], dtype=np.float64).reshape(-1, 3)
        self.path = tour_path(doc)
        self.cut = cut_height(doc)
        targets = list(targets) if targets is not None else _default_targets(self.scene)
        try:
            for ob in self.scene.objects:
                if not ob.hide_render:
                    self.hidden.append(ob)
                    ob.hide_render = True
            self.copies = [self._world_copy(ob) for ob in targets if ob.type == "MESH"]
            self.cut = self._clear_cut(self.cut)
            self.cut_copies = None
            self.section = None
            _picture_settings(self.scene)
            # Workbench paints the background in the world's colour.
            self.world = bpy.data.worlds.new(PICTURE_COLLECTION)
            self.world.color = BACKGROUND
            self.scene.world = self.world
        except BaseException:
            self.close()
            raise

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def close(self):
        """Remove everything the pictures made; show the hidden objects again; restore the render settings."""
        for ob, data in reversed(self.made):
            try:
                bpy.data.objects.remove(ob, do_unlink=True)
            except ReferenceError:
                pass
            remove_unused(data)
        self.made = []
        if self.collection is not None:
            bpy.data.collections.remove(self.collection)
            self.collection = None
        for ob in self.hidden:
            try:
                ob.hide_render = False
            except ReferenceError:
                pass
        self.hidden = []
        _restore_settings(self.scene, self.saved)
        if self.world is not None:
            bpy.data.worlds.remove(self.world)
            self.world = None

    # -- objects of the pictures --

    def _link(self, ob, data):
        self.collection.objects.link(ob)
        self.made.append((ob, data))
        return ob

    def _world_copy(self, ob):
        depsgraph = bpy.context.evaluated_depsgraph_get()
        me = bpy.data.meshes.new_from_object(ob.evaluated_get(depsgraph), preserve_all_data_layers=True,
                                             depsgraph=depsgraph)
        me.transform(ob.matrix_world)
        if ob.matrix_world.determinant() < 0:
            me.flip_normals()
        me.name = f"{PICTURE_COLLECTION} {ob.name}"
        copy = bpy.data.objects.new(me.name, me)
        return self._link(copy, me)

    def _colour_object(self, name, verts, faces, colour):
        """A mesh object of one colour, for the current picture (`_drop` removes it)."""
        me = bpy.data.meshes.new(f"{PICTURE_COLLECTION} {name}")
        me.from_pydata(np.asarray(verts, dtype=np.float64).reshape(-1, 3).tolist(), [], faces)
        me.update()
        _paint_polygons(me, colour)
        return self._link(bpy.data.objects.new(me.name, me), me)

    def _drop(self, objects):
        for ob in objects:
            data = ob.data
            self.made = [(o, d) for o, d in self.made if o != ob]
            bpy.data.objects.remove(ob, do_unlink=True)
            remove_unused(data)

    def surface(self):
        """Centres (n, 3), unit normals (n, 3) and areas (n,) of the copies' polygons, world space."""
        frames = [_polygon_frames(ob.data) for ob in self.copies]
        if not frames:
            return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0)
        return tuple(np.concatenate(parts) for parts in zip(*frames))

    def refine(self, cell):
        """Cut the copies' polygons along the planes of a grid of `cell` metres (a coarse room's walls get many
        small polygons, so that a per-polygon colouring shows where on a wall it changes)."""
        for ob in self.copies:
            bm = bmesh.new()
            bm.from_mesh(ob.data)
            co = np.array([v.co for v in bm.verts])
            lo, hi = co.min(axis=0), co.max(axis=0)
            for axis in range(3):
                normal = Vector(np.eye(3)[axis])
                first = math.floor(lo[axis] / cell) + 1
                for k in range(first, math.ceil(hi[axis] / cell)):
                    point = Vector((0.0, 0.0, 0.0))
                    point[axis] = k * cell
                    bmesh.ops.bisect_plane(bm, geom=bm.verts[:] + bm.edges[:] + bm.faces[:], dist=1e-7 * self.diag,
                                           plane_co=point, plane_no=normal)
            bm.to_mesh(ob.data)
            bm.free()
        self._invalidate_cut()

    def paint(self, colours):
        """Colour the copies' polygons: `colours` (n, 4) linear RGBA in the order of `surface()`."""
        colours = np.asarray(colours, dtype=np.float32)
        start = 0
        for ob in self.copies:
            n = len(ob.data.polygons)
            _paint_polygons(ob.data, colours[start:start + n])
            start += n
        self._invalidate_cut()

    def _invalidate_cut(self):
        if self.cut_copies:
            self._drop(self.cut_copies + [self.section])
        self.cut_copies = self.section = None

    def _show_target(self, cut):
        """Show the copies, cut below the ceiling (`cut` True, for an enclosure) or whole."""
        if cut and self.cut is not None and self.cut_copies is None:
            self._make_cut()
        for ob in self.copies:
            ob.hide_render = bool(cut and self.cut_copies)
        for ob in (self.cut_copies or []) + ([self.section] if self.section else []):
            ob.hide_render = not cut

    def _clear_cut(self, cut):
        """`cut` lowered in 2 cm steps while a vertex of the copies lies within 5 mm of it (a table top, a
        door's lintel at that height would be cut along its face)."""
        if cut is None or not self.copies:
            return cut
        z = np.concatenate([_vertex_heights(ob.data) for ob in self.copies])
        for _ in range(20):
            if not np.any(np.abs(z - cut) < 0.005):
                break
            cut -= 0.02
        return cut

    def _make_cut(self):
        """Copies of the copies with everything above the cut height removed, and the section's outline."""
        self.cut_copies, section = [], []
        for ob in self.copies:
            me = ob.data.copy()
            me.name = ob.data.name + " cut"
            bm = bmesh.new()
            bm.from_mesh(me)
            out = bmesh.ops.bisect_plane(bm, geom=bm.verts[:] + bm.edges[:] + bm.faces[:], dist=1e-7 * self.diag,
                                         plane_co=(0.0, 0.0, self.cut), plane_no=(0.0, 0.0, 1.0), clear_outer=True)
            section += [(tuple(e.verts[0].co), tuple(e.verts[1].co)) for e in out["geom_cut"]
                        if isinstance(e, bmesh.types.BMEdge) and e.is_valid]
            bm.to_mesh(me)
            bm.free()
            self.cut_copies.append(self._link(bpy.data.objects.new(me.name, me), me))
        seg = np.array(section, dtype=np.float64).reshape(-1, 2, 3)
        self.section = self._colour_object("section", *_tubes(seg[:, 0], seg[:, 1], 0.004 * self.diag), SECTION_COLOUR)

    # -- cameras --

    def _camera(self, matrix, resolution, lens=None, ortho_scale=None, clip=(1e-3, 1e3), angle_x=None):
        cam = bpy.data.cameras.new(f"{PICTURE_COLLECTION} camera")
        cam.sensor_fit = "HORIZONTAL" if resolution[0] >= resolution[1] else "VERTICAL"
        if ortho_scale is not None:
            cam.type = "ORTHO"
            cam.ortho_scale = ortho_scale
        elif angle_x is not None:
            cam.sensor_fit = "HORIZONTAL"
            cam.angle = angle_x
        else:
            cam.lens = lens
        cam.clip_start, cam.clip_end = clip
        ob = self._link(bpy.data.objects.new(cam.name, cam), cam)
        ob.matrix_world = matrix
        self.scene.camera = ob
        self.scene.render.resolution_x, self.scene.render.resolution_y = resolution
        bpy.context.view_layer.update()
        return ob

    def _pixel_metres(self, cam_ob, points):
        """Metres a pixel spans at each of `points` (k, 3) seen by camera `cam_ob`."""
        cam, r = cam_ob.data, self.scene.render
        width = max(r.resolution_x, r.resolution_y) if cam.sensor_fit == "AUTO" else (
            r.resolution_x if cam.sensor_fit == "HORIZONTAL" else r.resolution_y)
        if cam.type == "ORTHO":
            return np.full(len(points), cam.ortho_scale / width)
        m = np.array(cam_ob.matrix_world)
        depth = (np.asarray(points) - m[:3, 3]) @ -m[:3, 2]
        fov = cam.angle_x if cam.sensor_fit == "HORIZONTAL" else cam.angle_y
        return np.maximum(depth, 1e-9) * 2 * math.tan(fov / 2) / width

    def _screen(self, cam_ob, points):
        """Where `points` (k, 3) lie on the picture of `cam_ob`, in pixels from its centre (k, 2)."""
        m = np.array(cam_ob.matrix_world)
        rel = np.asarray(points) - m[:3, 3]
        return np.c_[rel @ m[:3, 0], rel @ m[:3, 1]] / self._pixel_metres(cam_ob, points)[:, None]

    # -- what is drawn on a picture --

    def _markers(self, cam_ob, points, labels, px=MARKER_PX, label_px=LABEL_PX):
        """Blue spheres of `px` pixels' radius at `points` and black numbers on white plates beside them, facing
        the camera; stations closer than 2.5 radii on the picture (a sensor's rolls at one position) share a
        label ('3, 17') beside the first."""
        if not len(points):
            return []
        size = self._pixel_metres(cam_ob, points)
        made = [self._colour_object("markers", *_sphere(points, px * size), MARKER_COLOUR)]
        points, labels = _merge_positions(points, labels, self._screen(cam_ob, points), 2.5 * px)
        size = self._pixel_metres(cam_ob, points)
        rot = np.array(cam_ob.matrix_world)[:3, :3]
        verts, faces, plates, borders = [], [], [], []
        for p, s, text in zip(points, size, labels):
            v, f = _text_mesh(text)
            corner = np.array([1.4 * px, 0.5 * px, 0.0])       # the label's left end, beside the sphere
            glyphs = v * label_px + corner
            lo, hi = glyphs.min(axis=0) - 0.2 * label_px, glyphs.max(axis=0) + 0.2 * label_px
            faces += [tuple(i + sum(map(len, verts)) for i in face) for face in f]
            verts.append(glyphs * s @ rot.T + p)
            # The plate just behind the glyphs, its border a pixel wider just behind the plate.
            plates.append(_rectangle(lo, hi, -0.05 * label_px) * s @ rot.T + p)
            borders.append(_rectangle(lo - 1.0, hi + 1.0, -0.1 * label_px) * s @ rot.T + p)
        quads = [tuple(range(4 * k, 4 * k + 4)) for k in range(len(plates))]
        made.append(self._colour_object("labels", np.concatenate(verts), faces, LABEL_COLOUR))
        made.append(self._colour_object("label plates", np.concatenate(plates), quads, PLATE_COLOUR))
        made.append(self._colour_object("label borders", np.concatenate(borders), quads, LABEL_COLOUR))
        return made

    def _lines(self, name, starts, ends, radius, colour):
        starts = np.asarray(starts, dtype=np.float64).reshape(-1, 3)
        if not len(starts):
            return []
        return [self._colour_object(name, *_tubes(starts, ends, radius), colour)]

    def _frustums(self, length, cam_ob):
        """Outlines of camera and triangulation views' frustums, `length` metres deep (none for tls), lines
        LINE_PX pixels wide on the picture of `cam_ob`."""
        if self.sensor["type"] == "tls" or not len(self.positions):
            return []
        h, v = (math.tan(math.radians(x) / 2) for x in self.sensor["fov"])
        starts, ends = [], []
        for view in self.doc["views"]:
            o, a, u = (np.asarray(view[k], dtype=np.float64) for k in ("position", "direction", "up"))
            u = u - np.dot(u, a) * a
            u /= np.linalg.norm(u)
            r = np.cross(a, u)
            corners = [o + length * (a + sx * h * r + sy * v * u) for sx, sy in ((1, 1), (-1, 1), (-1, -1), (1, -1))]
            for k in range(4):
                starts += [o, corners[k]]
                ends += [corners[k], corners[(k + 1) % 4]]
        mid = 0.5 * (np.array(starts) + np.array(ends))
        return self._lines("frustums", starts, ends, 0.5 * LINE_PX * self._pixel_metres(cam_ob, mid), FRUSTUM_COLOUR)

    def _stands(self, radius):
        """A tls scanner's stand: a line down to the surface below it (none over empty space)."""
        if self.sensor["type"] != "tls":
            return []
        starts, ends = [], []
        for p in self.positions:
            # The copies are in world space: their local rays are the world's.
            hits = [ob.ray_cast(Vector(p), Vector((0.0, 0.0, -1.0))) for ob in self.copies]
            below = [tuple(h[1]) for h in hits if h[0]]
            if below:
                starts.append(p)
                ends.append(max(below, key=lambda q: q[2]))
        return self._lines("stands", starts, ends, radius, MARKER_COLOUR)

    def _graph(self, radius):
        edges = [(a, b) for a, b, *_ in self.doc["registration"]["edges"]
                 if 0 <= a < len(self.positions) and 0 <= b < len(self.positions)]
        if not edges:
            return []
        idx = np.array(edges)
        return self._lines("graph", self.positions[idx[:, 0]], self.positions[idx[:, 1]], radius, GRAPH_COLOUR)

    def _path(self, radius, z=None):
        if self.path is None:
            return []
        p = self.path.copy()
        if z is not None:
            p[:, 2] = z
        return self._lines("path", p[:-1], p[1:], radius, PATH_COLOUR)

    def _render(self, filepath, kind, cam_ob, **more):
        """Render into `filepath` with the picture's camera in the PNG's "Note" text (PICTURE_KEY): its kind,
        size in pixels, world matrix (rows) and horizontal field of view (radians) or, orthographic, its
        metres per pixel; and `more`."""
        r = self.scene.render
        note = {PICTURE_KEY: kind, "size": [r.resolution_x, r.resolution_y],
                "matrix_world": [list(row) for row in cam_ob.matrix_world]}
        if cam_ob.data.type == "ORTHO":
            note["metres_per_pixel"] = cam_ob.data.ortho_scale / max(r.resolution_x, r.resolution_y)
        else:
            note["angle_x"] = cam_ob.data.angle_x
        note.update(more)
        r.filepath = filepath
        r.use_stamp_note, r.stamp_note_text = True, json.dumps(note)
        try:
            with quiet_render():
                bpy.ops.render.render(write_still=True)
        finally:
            r.use_stamp_note = False
        return note

    # -- the pictures --

    def overview(self, filepath, resolution=OVERVIEW_SIZE, plan=True):
        """The target (an enclosure cut below its ceiling, seen from higher up) with, when `plan`, the scanners
        numbered, their frustums or stands, the registration graph and the tour path."""
        lo, hi = self.bbox
        corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        points = np.vstack([corners] + ([self.positions] + ([self.path] if self.path is not None else [])
                                        if plan else []))
        enclosure = self.cut is not None
        if enclosure:
            points[:, 2] = np.minimum(points[:, 2], self.cut)
        direction = np.array([-0.45, 0.55, -0.72]) if enclosure else np.array([-0.6, 0.75, -0.45])
        cam_ob = self._overview_camera(points, resolution, direction)
        self._show_target(cut=enclosure)
        made = []
        depth = min(0.5 * float(self.doc["candidates"]["standoff"]), 0.12 * self.diag)
        try:
            if plan:
                line = 0.5 * LINE_PX * float(np.median(self._pixel_metres(cam_ob, points)))
                made += self._stands(line)
                made += self._markers(cam_ob, self.positions, [str(v["id"]) for v in self.doc["views"]])
                made += self._frustums(depth, cam_ob)
                made += self._graph(line)
                made += self._path(1.6 * line)
            return self._render(filepath, "overview", cam_ob, cut_height=self.cut if enclosure else None,
                                frustum_depth=depth if plan and self.sensor["type"] != "tls" else None)
        finally:
            self._drop(made)

    def _overview_camera(self, points, resolution, direction):
        """A 40 mm perspective camera looking along `direction`, as close as sees every one of `points`."""
        direction = direction / np.linalg.norm(direction)
        up = np.array([0.0, 0.0, 1.0]) - direction[2] * direction
        up /= np.linalg.norm(up)
        right = np.cross(direction, up)
        centre = 0.5 * (points.min(axis=0) + points.max(axis=0))
        radius = max(float(np.linalg.norm(points - centre, axis=1).max()), 1e-6)
        lens = 40.0
        tan_x = 36.0 / (2 * lens)
        tan_y = tan_x * resolution[1] / resolution[0]
        rel = points - centre
        # The camera at centre - d * direction sees a point when |x| <= tan * (d + z), z its depth beyond centre.
        x, y, z = rel @ right, rel @ up, rel @ direction
        distance = 1.06 * float(max(np.max(np.abs(x) / tan_x - z), np.max(np.abs(y) / tan_y - z), 1e-6))
        distance = max(distance, 1.05 * radius)
        matrix = view_matrix(centre - distance * direction, direction, up)
        return self._camera(matrix, resolution, lens=lens, clip=(distance * 1e-3, distance + 2 * radius))

    def map(self, filepath, size=MAP_SIZE):
        """The top-down orthographic map: the target (an enclosure cut below its ceiling), the stations numbered
        in plan order, the tour path and a scale bar. Its georeference is in the PNG's "Note" text: top_left, the
        world x, y of the picture's top left corner, and metres_per_pixel (see `_render`)."""
        lo, hi = self.bbox
        xy = np.vstack([lo[:2], hi[:2], self.positions[:, :2]] + ([self.path[:, :2]] if self.path is not None else []))
        x0, y0 = xy.min(axis=0)
        x1, y1 = xy.max(axis=0)
        span = max(x1 - x0, y1 - y0, 1e-6)
        margin = 0.05 * span
        bar_room = 0.09 * span         # below the plan: the scale bar
        x0, x1, y0, y1 = x0 - margin, x1 + margin, y0 - margin - bar_room, y1 + margin
        metres_per_px = max(x1 - x0, y1 - y0) / size
        res = (max(int(math.ceil((x1 - x0) / metres_per_px)), 16), max(int(math.ceil((y1 - y0) / metres_per_px)), 16))
        x1, y0 = x0 + res[0] * metres_per_px, y1 - res[1] * metres_per_px
        top = self.cut if self.cut is not None else float(max(hi[2], self.positions[:, 2].max(initial=hi[2])))
        level = top + 0.02 * self.diag         # the stations over everything below (the section's lines too)
        depth = level - float(min(lo[2], self.positions[:, 2].min(initial=lo[2])))
        centre = ((x0 + x1) / 2, (y0 + y1) / 2, level + 0.05 * self.diag + 0.01)
        matrix = Matrix.Translation(centre)       # the identity rotation looks down -Z with +Y up
        cam_ob = self._camera(matrix, res, ortho_scale=max(res) * metres_per_px,
                              clip=(1e-3, depth + 0.1 * self.diag + 1.0))
        self._show_target(cut=self.cut is not None)
        self.scene.display.shading.light = "FLAT"       # a map's colours are the plan's, unshaded
        r_px = metres_per_px
        stations = self.positions.copy()
        stations[:, 2] = level - 1e-4 * self.diag
        made = []
        try:
            made += self._path(1.5 * r_px * LINE_PX, z=level - 2e-4 * self.diag)
            made += self._markers(cam_ob, stations, [str(v["id"]) for v in self.doc["views"]])
            bar = round_length(0.25 * (x1 - x0))
            made += self._scale_bar(cam_ob, (x0 + margin, y0 + 0.45 * bar_room), bar, 0.012 * span, level)
            return self._render(filepath, "map", cam_ob, top_left=[x0, y1], scale_bar_m=bar, cut_height=self.cut)
        finally:
            self.scene.display.shading.light = "STUDIO"
            self._drop(made)

    def _scale_bar(self, cam_ob, start, length, height, z):
        """A bar of `length` metres from `start` (x, y), in two black and white halves, and its label."""
        x, y = start
        frame = 0.15 * height      # a black frame: the white half shows on the white background
        made = [self._colour_object("scale frame", [(x - frame, y - frame, z - 1e-4 * self.diag),
                                                    (x + length + frame, y - frame, z - 1e-4 * self.diag),
                                                    (x + length + frame, y + height + frame, z - 1e-4 * self.diag),
                                                    (x - frame, y + height + frame, z - 1e-4 * self.diag)],
                                    [(0, 1, 2, 3)], SCALE_COLOURS[0])]
        for k, colour in enumerate(SCALE_COLOURS):
            a, b = x + k * length / 2, x + (k + 1) * length / 2
            verts = [(a, y, z), (b, y, z), (b, y + height, z), (a, y + height, z)]
            made.append(self._colour_object("scale bar", verts, [(0, 1, 2, 3)], colour))
        v, f = _text_mesh(length_label(length))
        s = float(self._pixel_metres(cam_ob, np.zeros((1, 3)))[0]) * LABEL_PX
        made.append(self._colour_object("scale label", v * s + (x + length + 0.6 * s, y + 0.5 * height, z), f,
                                        SCALE_COLOURS[0]))
        return made

    def through(self, index, filepath, resolution=VIEW_SIZE):
        """The target as scanner `index` sees it: the sensor's field of view (a tls: 100 x 75 degrees along its
        direction), from its position; nothing of the plan drawn."""
        view = self.doc["views"][index]
        if self.sensor["type"] == "tls":
            h, v = 100.0, 75.0
        else:
            h, v = (float(x) for x in self.sensor["fov"])
        aspect = math.tan(math.radians(h) / 2) / math.tan(math.radians(v) / 2)
        res = (resolution[0], max(16, int(round(resolution[0] / aspect))))
        matrix = view_matrix(view["position"], view["direction"], view["up"])
        near = 0.25 * float(self.sensor["range"][0])
        cam_ob = self._camera(matrix, res, angle_x=math.radians(h), clip=(near, 4 * self.diag + near))
        self._show_target(cut=False)
        return self._render(filepath, "view", cam_ob, view=int(view["id"]))


def _merge_positions(points, labels, pixels, tol):
    """Each point (k, 3) whose picture position `pixels` (k, 2) is within `tol` pixels of an earlier kept one's
    merged into that, their labels joined in order ('3, 17'): points (k', 3), labels."""
    points = np.asarray(points, dtype=np.float64)
    kept, joined = [], []
    for i, q in enumerate(pixels):
        near = [j for j, k in enumerate(kept) if np.linalg.norm(pixels[k] - q) <= tol]
        if near:
            joined[near[0]].append(labels[i])
        else:
            kept.append(i)
            joined.append([labels[i]])
    return points[kept], [", ".join(j) for j in joined]


_GLYPHS = {}


def _text_mesh(text):
    """The glyphs of `text` in Blender's built-in font as a mesh one unit high (capital letters), left-aligned
    at the origin, centred vertically, facing +Z: vertices (n, 3) and polygons (made once per text)."""
    if text not in _GLYPHS:
        _GLYPHS[text] = _font_mesh(text)
    return _GLYPHS[text]


def _font_mesh(text):
    curve = bpy.data.curves.new("scan_planner_label", "FONT")
    curve.body = text
    curve.align_x, curve.align_y = "LEFT", "CENTER"
    curve.size = 1.0 / 0.72          # the built-in font's capitals are 0.72 of its size
    ob = bpy.data.objects.new("scan_planner_label", curve)
    bpy.context.scene.collection.objects.link(ob)
    try:
        depsgraph = bpy.context.evaluated_depsgraph_get()
        me = bpy.data.meshes.new_from_object(ob.evaluated_get(depsgraph), depsgraph=depsgraph)
        try:
            return _mesh_arrays(me)
        finally:
            bpy.data.meshes.remove(me)
    finally:
        bpy.data.objects.remove(ob, do_unlink=True)
        bpy.data.curves.remove(curve)


def render_plan(filepath, doc, resolution=OVERVIEW_SIZE, targets=None):
    """Render the plan's overview into `filepath` (PNG): the target in its coverage colours (an enclosure cut
    below the ceiling, from above), the scanners numbered, their frustums or stands, the graph and the tour."""
    with Pictures(doc, targets) as pictures:
        pictures.overview(filepath, resolution)


def render_map(filepath, doc, size=MAP_SIZE, targets=None):
    """Render the plan's top-down map into `filepath` (PNG); returns its georeference (the PNG's Note)."""
    with Pictures(doc, targets) as pictures:
        return pictures.map(filepath, size)
