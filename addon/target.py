"""Targets in Blender: importing mesh files and reading world-space triangles of objects."""

import os

import bpy
import numpy as np

from ..core import rough as rough_mod
from ..core.errors import PlanInputError
from ..core.mesh import TargetMesh

IMPORTERS = {
    ".obj": lambda path: bpy.ops.wm.obj_import(filepath=path),
    ".ply": lambda path: bpy.ops.wm.ply_import(filepath=path),
    ".stl": lambda path: bpy.ops.wm.stl_import(filepath=path),
    ".glb": lambda path: bpy.ops.import_scene.gltf(filepath=path),
    ".gltf": lambda path: bpy.ops.import_scene.gltf(filepath=path),
    ".fbx": lambda path: bpy.ops.import_scene.fbx(filepath=path),
}
SUPPORTED = tuple(IMPORTERS) + (".blend",)


def kind_of(ob):
    """'a camera', 'an empty': the object's type for messages."""
    kind = ob.type.lower().replace("_", " ")
    return f"{'an' if kind[0] in 'aeiou' else 'a'} {kind}"


def check_file(path, role=""):
    """The lower-case extension of a mesh file Blender can import; refuses a missing file, a folder or an
    unsupported type, naming the file's `role` ('keep-out', 'scan area') when it has one."""
    what = f"{role} file" if role else "file"
    if not os.path.exists(path):
        raise PlanInputError(f"no such {what}: {path}")
    if not os.path.isfile(path):
        raise PlanInputError(f"not a {what}: {path}")
    ext = os.path.splitext(path)[1].lower()
    if ext not in SUPPORTED:
        raise PlanInputError(f"unsupported {what} type '{ext or path}' (supported: {', '.join(SUPPORTED)})")
    return ext


def check_mesh_file(path, object_name=None):
    """Refuse a missing file or an unsupported extension before anything is imported."""
    ext = check_file(path)
    if ext == ".blend" and not object_name:
        raise PlanInputError("a .blend target needs --object NAME")


def import_mesh_file(path, object_name=None):
    """Import a mesh file into the current scene; returns the new mesh objects."""
    check_mesh_file(path, object_name)
    ext = os.path.splitext(path)[1].lower()
    if ext == ".blend":
        return [append_object(path, object_name)]
    before = set(bpy.data.objects)
    try:
        IMPORTERS[ext](os.path.abspath(path))
    except RuntimeError as exc:
        first = str(exc).strip().splitlines()
        raise PlanInputError(f"could not import {path}: {first[-1] if first else 'importer failed'}") from None
    new = [ob for ob in bpy.data.objects if ob not in before]
    meshes = [ob for ob in new if ob.type == "MESH"]
    if not meshes:
        raise PlanInputError(f"{path} contains no mesh")
    return meshes


def append_object(path, name):
    """Link object `name` from a .blend file into the scene (must be a mesh)."""
    try:
        with bpy.data.libraries.load(os.path.abspath(path), link=False) as (src, dst):
            if name not in src.objects:
                raise PlanInputError(f"{path} has no object named '{name}'")
            dst.objects = [name]
    except OSError:
        raise PlanInputError(f"{path} is not a readable .blend file") from None
    ob = dst.objects[0]
    bpy.context.scene.collection.objects.link(ob)
    if ob.type != "MESH":
        raise PlanInputError(f"object '{name}' is {kind_of(ob)}, not a mesh")
    return ob


def find_object(name):
    ob = bpy.data.objects.get(name)
    if ob is None:
        raise PlanInputError(f"no object named '{name}'")
    if ob.type != "MESH":
        raise PlanInputError(f"object '{name}' is {kind_of(ob)}, not a mesh")
    return ob


def world_triangles(objects, depsgraph=None, with_objects=False):
    """World-space triangles of the evaluated objects (modifiers applied), concatenated.

    Returns
    -------
    vertices : (n, 3) float64
    faces : (m, 3) int64
    face_objects : (m,) int64, with `with_objects`: the position in `objects` of each face's object
    """
    depsgraph = depsgraph or bpy.context.evaluated_depsgraph_get()
    verts, faces, owner, offset = [], [], [], 0
    for ob in objects:
        if ob.type != "MESH":
            raise PlanInputError(f"object '{ob.name}' is {kind_of(ob)}, not a mesh")
        co, tri = evaluated_triangles(ob, depsgraph)
        mw = np.array(ob.matrix_world, dtype=np.float64)
        verts.append(co @ mw[:3, :3].T + mw[:3, 3])
        faces.append(tri + offset)
        owner.append(np.full(len(tri), len(owner), dtype=np.int64))
        offset += len(co)
    if with_objects:
        return np.concatenate(verts), np.concatenate(faces), np.concatenate(owner)
    return np.concatenate(verts), np.concatenate(faces)


def _object_triangles(objects, name):
    vertices, faces, face_objects = world_triangles(objects, with_objects=True)
    if len(faces) == 0:
        if len(objects) == 1 and objects[0].name != name:
            raise PlanInputError(f"mesh '{name}' has no faces (object '{objects[0].name}')")
        raise PlanInputError(f"mesh '{name}' has no faces")
    return vertices, faces, face_objects


def target_mesh(objects, name, source=""):
    """A validated, cleaned TargetMesh of the objects (`core.mesh_check`): it knows how many objects its
    triangles came from and which, so that a message can name the object at fault."""
    vertices, faces, face_objects = _object_triangles(objects, name)
    return TargetMesh.from_arrays(vertices, faces, name=name, source=source, objects=len(objects),
                                  face_objects=face_objects, object_names=[ob.name for ob in objects])


DECIMATE_METHOD = "blender-decimate-collapse"


def rough_target_mesh(objects, name, source="", rough=None, faces_name="rough faces"):
    """The TargetMesh of a rough copy of the objects (`core.rough`), and the plan's `target.rough` block.

    The objects' world-space triangles (modifiers applied) are copied; each object's copy is welded
    (`core.rough.weld`) and, with `rough.faces`, decimated by Blender's Decimate modifier (collapse,
    triangulated, ratio rough.faces / the target's triangles, the same for every object); then the copy is
    moved by `rough.noise` along its vertex normals (seed `rough.seed`). The objects are never changed.
    Without an active `rough` this is `target_mesh`, and the block is None.

    Returns
    -------
    mesh : TargetMesh
    block : dict or None, {faces_before, faces_requested, faces, noise, seed, method}
    """
    if rough is None or not rough.active:
        return target_mesh(objects, name, source), None
    vertices, faces, face_objects = _object_triangles(objects, name)
    faces_before = len(faces)
    rough.check_target(faces_before, faces_name)
    ratio = None if rough.faces is None else rough.faces / faces_before
    parts, offset = [], 0
    for k in range(len(objects)):
        v, f, _ = rough_mod.weld(vertices, faces[face_objects == k])
        if ratio is not None and ratio < 1 and len(f):
            v, f = decimate(v, f, ratio)
        parts.append((v, f + offset, np.full(len(f), k, dtype=np.int64)))
        offset += len(v)
    vertices = np.concatenate([p[0] for p in parts])
    faces = np.concatenate([p[1] for p in parts])
    face_objects = np.concatenate([p[2] for p in parts])
    if len(faces) == 0:
        raise PlanInputError(f"mesh '{name}': no face is left of the rough copy")
    if rough.noise > 0:
        vertices, _ = rough_mod.surface_noise(vertices, faces, rough.noise, rough.seed)
    mesh = TargetMesh.from_arrays(vertices, faces, name=name, source=source, objects=len(objects),
                                  face_objects=face_objects, object_names=[ob.name for ob in objects])
    method = DECIMATE_METHOD if rough.faces is not None else "none"
    return mesh, rough_mod.block(rough, faces_before, len(faces), method)


def evaluated_triangles(ob, depsgraph):
    """The evaluated object's (modifiers applied) local vertices (n, 3) float64 and triangles (m, 3) int64."""
    evaluated = ob.evaluated_get(depsgraph)
    me = evaluated.to_mesh()
    try:
        me.calc_loop_triangles()
        co = np.empty(len(me.vertices) * 3, dtype=np.float64)
        me.vertices.foreach_get("co", co)
        tri = np.empty(len(me.loop_triangles) * 3, dtype=np.int64)
        me.loop_triangles.foreach_get("vertices", tri)
    finally:
        evaluated.to_mesh_clear()
    return co.reshape(-1, 3), tri.reshape(-1, 3)


def decimate(vertices, faces, ratio):
    """Triangles decimated by Blender's Decimate modifier (collapse, triangulated) at `ratio`.

    The modifier runs on a temporary object built from the triangles (linked to the scene only while it is
    evaluated, then removed with its mesh): the triangles are world-space copies, so the user's objects and
    their modifier stacks are never touched, and the collapse's quadric error is measured in world space.

    Returns
    -------
    vertices : (n', 3) float64
    faces : (m', 3) int64
    """
    v = np.ascontiguousarray(vertices, dtype=np.float64)
    f = np.ascontiguousarray(faces, dtype=np.int64)
    me = bpy.data.meshes.new("scan_planner_rough")
    ob = None
    try:
        me.vertices.add(len(v))
        me.vertices.foreach_set("co", v.ravel())
        me.loops.add(f.size)
        me.loops.foreach_set("vertex_index", f.ravel().astype(np.int32))
        me.polygons.add(len(f))
        me.polygons.foreach_set("loop_start", np.arange(0, f.size, 3, dtype=np.int32))
        me.update(calc_edges=True)
        ob = bpy.data.objects.new("scan_planner_rough", me)
        mod = ob.modifiers.new("Rough", "DECIMATE")
        mod.decimate_type = "COLLAPSE"
        mod.ratio = float(min(max(ratio, 0.0), 1.0))
        mod.use_collapse_triangulate = True
        bpy.context.scene.collection.objects.link(ob)
        depsgraph = bpy.context.evaluated_depsgraph_get()
        depsgraph.update()
        co, tri = evaluated_triangles(ob, depsgraph)
    finally:
        if ob is not None:
            bpy.data.objects.remove(ob, do_unlink=True)
        bpy.data.meshes.remove(me)
    return co, tri


# -- keep-out volumes and the scan area (tls tripod-grid candidates) ---------------------------------------------

def volume_mesh(objects, role, name=None, scale=1.0):
    """One TargetMesh of the objects' world-space triangles (modifiers applied), a keep-out volume or the
    scan area (`role`, for messages: 'keep-out', 'scan area'); each object must be a mesh with faces."""
    objects = list(objects)
    for ob in objects:
        if ob.type != "MESH":
            raise PlanInputError(f"{role} '{ob.name}' is {kind_of(ob)}, not a mesh")
    name = name or (objects[0].name if objects else role)
    vertices, faces = world_triangles(objects) if objects else (np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64))
    if len(faces) == 0:
        raise PlanInputError(f"{role} '{name}' has no faces")
    return TargetMesh.from_arrays(vertices * float(scale), faces, name=name, source=role)


def volume_meshes(objects, role):
    """A TargetMesh per object, in name order (a keep-out collection's objects)."""
    return tuple(volume_mesh([ob], role) for ob in sorted(objects, key=lambda ob: ob.name))


def read_volume_file(path, role, scale=1.0, join=False):
    """The meshes of a file as keep-out volumes or the scan area: a TargetMesh per mesh object (one of them
    all, named after the file, with `join`), scaled by `scale`.

    The file is read with the target's importers (a .blend: all its objects); the objects it brings are
    removed again, so the scene is as it was. Objects that are not meshes (a glTF's empties) are skipped.
    """
    ext = check_file(path, role)
    before, meshes_before = set(bpy.data.objects), set(bpy.data.meshes)
    try:
        if ext == ".blend":
            try:
                with bpy.data.libraries.load(os.path.abspath(path), link=False) as (src, dst):
                    dst.objects = list(src.objects)
            except OSError:
                raise PlanInputError(f"{role} file {path} is not a readable .blend file") from None
            for ob in dst.objects:
                if ob is not None:
                    bpy.context.scene.collection.objects.link(ob)
        else:
            try:
                IMPORTERS[ext](os.path.abspath(path))
            except RuntimeError as exc:
                first = str(exc).strip().splitlines()
                raise PlanInputError(f"could not import {role} file {path}: "
                                     f"{first[-1] if first else 'importer failed'}") from None
        bpy.context.view_layer.update()
        meshes = sorted((ob for ob in bpy.data.objects if ob not in before and ob.type == "MESH"),
                        key=lambda ob: ob.name)
        if not meshes:
            raise PlanInputError(f"{role} file {path} contains no mesh")
        if join:
            return (volume_mesh(meshes, role, os.path.splitext(os.path.basename(path))[0], scale),)
        return tuple(volume_mesh([ob], role, scale=scale) for ob in meshes)
    finally:
        for ob in [ob for ob in bpy.data.objects if ob not in before]:
            bpy.data.objects.remove(ob, do_unlink=True)
        for me in [me for me in bpy.data.meshes if me not in meshes_before and me.users == 0]:
            bpy.data.meshes.remove(me)
