"""Real meshes through Blender's importers and the command line: what the planner finds, says and plans.

UV seams and separate triangles welded, flipped faces turned, sheets planned on both sides, several objects,
inside-out objects refused. Every file is written by the test.
"""

import json
import os

import bpy
import numpy as np
import pytest

from conftest import module, run_cli, write_obj

CUBE_V = [(x, y, z) for x in (-0.05, 0.05) for y in (-0.05, 0.05) for z in (-0.05, 0.05)]
# outward triangles of the cube above (corner index = 4x + 2y + z)
CUBE_F = [(0, 1, 3), (0, 3, 2), (4, 6, 7), (4, 7, 5), (0, 4, 5), (0, 5, 1),
          (2, 3, 7), (2, 7, 6), (0, 2, 6), (0, 6, 4), (1, 5, 7), (1, 7, 3)]


def write_obj_objects(path, objects):
    """An OBJ of several named objects: [(name, vertices, faces)], faces 0-based per object."""
    with open(path, "w") as fh:
        base = 0
        for name, vertices, faces in objects:
            fh.write(f"o {name}\n")
            fh.writelines(f"v {x:.9g} {y:.9g} {z:.9g}\n" for x, y, z in vertices)
            fh.writelines(f"f {a + 1 + base} {b + 1 + base} {c + 1 + base}\n" for a, b, c in faces)
            base += len(vertices)


def imported(ext, path):
    """The TargetMesh Blender's importer and the add-on make of `path`."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    target = module(ext, "addon.target")
    objects = target.import_mesh_file(str(path))
    return target.target_mesh(objects, os.path.splitext(os.path.basename(path))[0], str(path))


def plan(path, tmp_path, *args, status=0):
    out = tmp_path / "plan.json"
    proc = run_cli("plan", path, "--samples", "300", "--candidates", "150", "--quiet", "--out", out, *args,
                   status=status)
    return proc, (json.loads(out.read_text()) if status == 0 else None)


def mesh_line(stdout):
    lines = [line for line in stdout.splitlines() if line.startswith("mesh        ")]
    return lines[0] if lines else None


def test_uv_seam_split_vertices_are_welded_exactly(ext, tmp_path):
    # An exporter's seam: the cube's top four faces use their own copies of corners 1, 3, 5, 7.
    v = list(CUBE_V) + [CUBE_V[i] for i in (1, 3, 5, 7)]
    copy = {1: 8, 3: 9, 5: 10, 7: 11}
    f = [tuple(copy.get(i, i) for i in face) if k in (10, 11) else face for k, face in enumerate(CUBE_F)]
    write_obj(tmp_path / "seam.obj", v, f)
    mesh = imported(ext, tmp_path / "seam.obj")
    assert mesh.findings.vertices_welded == 4
    assert len(mesh.vertices) == 8 and mesh.findings.closed_pieces == 1 and mesh.findings.border_edges == 0
    proc, doc = plan(tmp_path / "seam.obj", tmp_path)
    assert mesh_line(proc.stdout) == "mesh        welded 4 duplicate vertices"


def test_stl_separate_triangles_become_one_closed_object(ext, tmp_path):
    tri = np.array(CUBE_V)[np.array(CUBE_F)]
    with open(tmp_path / "cube.stl", "w") as fh:
        fh.write("solid cube\n")
        for a, b, c in tri:
            n = np.cross(b - a, c - a)
            fh.write(f"facet normal {n[0]:g} {n[1]:g} {n[2]:g}\nouter loop\n")
            fh.writelines(f"vertex {x:.9g} {y:.9g} {z:.9g}\n" for x, y, z in (a, b, c))
            fh.write("endloop\nendfacet\n")
        fh.write("endsolid cube\n")
    mesh = imported(ext, tmp_path / "cube.stl")
    assert len(mesh.vertices) == 8 and mesh.findings.pieces == 1 and mesh.findings.closed_pieces == 1
    assert not mesh.two_sided.any()


def test_three_flipped_faces_are_turned_and_samples_point_outward(ext, tmp_path):
    f = [face[::-1] if k in (0, 5, 9) else face for k, face in enumerate(CUBE_F)]
    write_obj(tmp_path / "flipped.obj", CUBE_V, f)
    mesh = imported(ext, tmp_path / "flipped.obj")
    assert mesh.findings.faces_flipped == 3
    samples = module(ext, "core.sampling").sample_surface(mesh, 400, seed=0)
    centre = 0.5 * (mesh.bbox_min + mesh.bbox_max)
    assert np.all(np.einsum("ij,ij->i", samples.points - centre, samples.normals) > 0)
    proc, doc = plan(tmp_path / "flipped.obj", tmp_path, "--dump-matrix", tmp_path / "m.npz")
    assert mesh_line(proc.stdout) == "mesh        turned 3 flipped faces"
    dump = np.load(tmp_path / "m.npz")
    c = 0.5 * (dump["mesh_vertices"].min(axis=0) + dump["mesh_vertices"].max(axis=0))
    assert np.all(np.einsum("ij,ij->i", dump["points"] - c, dump["normals"]) > 0)
    assert doc["coverage"]["area_fraction_coverable"] > 0.9


def test_a_plane_is_planned_on_both_sides(ext, tmp_path):
    write_obj(tmp_path / "plane.obj", [(-0.1, -0.1, 0), (0.1, -0.1, 0), (0.1, 0.1, 0), (-0.1, 0.1, 0)],
              [(0, 1, 2), (0, 2, 3)])
    mesh = imported(ext, tmp_path / "plane.obj")
    assert mesh.two_sided.all() and mesh.findings.sheets == 1
    # The two sides of a sheet of no thickness share no point: scans of one side cannot register with scans
    # of the other (the plan says so at the default t_r); without the constraint both sides are covered.
    proc, doc = plan(tmp_path / "plane.obj", tmp_path, "--dump-matrix", tmp_path / "m.npz",
                     "--registration-threshold", "0")
    assert "1 sheet (0.04 m²) planned on both sides" in mesh_line(proc.stdout)
    assert doc["coverage"]["area_fraction_covered"] > 0.95
    dump = np.load(tmp_path / "m.npz")
    assert dump["weights"].sum() == pytest.approx(2 * 0.04)
    assert len(dump["weights"]) == 300
    n = dump["normals"][0]                          # the importer turns the file's Z up into Blender's Y
    along = dump["normals"] @ n
    np.testing.assert_allclose(np.abs(along), 1.0)
    assert 100 < (along > 0).sum() < 200
    # both sides are measured: views on both sides of the plane
    chosen = (dump["view_position"][dump["selected"]] - dump["mesh_vertices"].mean(axis=0)) @ n
    assert (chosen > 0).any() and (chosen < 0).any()


def test_a_sphere_with_a_small_hole_is_a_solid(ext, tmp_path):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.mesh.primitive_uv_sphere_add(radius=0.05, segments=32, ring_count=16)
    ob = bpy.context.active_object
    me = ob.data
    bottom = [p.index for p in me.polygons if p.center.z < -0.048]
    import bmesh
    bm = bmesh.new()
    bm.from_mesh(me)
    bm.faces.ensure_lookup_table()
    bmesh.ops.delete(bm, geom=[bm.faces[i] for i in bottom], context="FACES_ONLY")
    bm.to_mesh(me)
    bm.free()
    mesh = module(ext, "addon.target").target_mesh([ob], "holed")
    assert mesh.findings.border_loops == 1 and mesh.findings.sheets == 0 and not mesh.two_sided.any()


def test_two_objects_in_one_file(ext, tmp_path):
    other = [(x + 0.2, y, z) for x, y, z in CUBE_V]
    write_obj_objects(tmp_path / "two.obj", [("Left", CUBE_V, CUBE_F), ("Right", other, CUBE_F)])
    mesh = imported(ext, tmp_path / "two.obj")
    assert mesh.findings.objects == 2 and mesh.findings.pieces == 2
    proc, doc = plan(tmp_path / "two.obj", tmp_path)
    assert mesh_line(proc.stdout) == "mesh        2 objects"


def test_all_faces_collapsing_when_welded_is_refused(tmp_path):
    v = [(0, 0, 0), (1e-9, 0, 0), (0, 1e-9, 0), (1, 0, 0), (1, 1e-9, 1e-9), (1, 1e-9, 0)]
    write_obj(tmp_path / "slivers.obj", v, [(1, 2, 3), (3, 4, 0), (5, 3, 2)])
    proc = run_cli("plan", tmp_path / "slivers.obj", "--out", tmp_path / "x.json", status=2)
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr
    assert "mesh 'slivers': all 3 faces are degenerate (collapsed once vertices closer than" in lines[0]
    assert not (tmp_path / "x.json").exists()


def test_inside_out_cube_is_refused_by_the_cli(tmp_path):
    write_obj(tmp_path / "inside_out.obj", CUBE_V, [face[::-1] for face in CUBE_F])
    proc = run_cli("plan", tmp_path / "inside_out.obj", "--sensor", "triangulation", "--out", tmp_path / "x.json",
                   status=2)
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert lines[0].startswith("scan-planner: error: object 'inside_out': the normals of 12 faces point inwards")
    assert "Shift+N in Edit Mode" in lines[0]
    assert sorted(os.listdir(tmp_path)) == ["inside_out.obj"]


def test_inside_out_cube_is_cancelled_in_blender(registered):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    me = bpy.data.meshes.new("Box")
    me.from_pydata(CUBE_V, [], [face[::-1] for face in CUBE_F])
    ob = bpy.data.objects.new("Box", me)
    bpy.context.scene.collection.objects.link(ob)
    bpy.context.view_layer.objects.active = ob
    with pytest.raises(RuntimeError, match="object 'Box': the normals of 12 faces point inwards"):
        bpy.ops.scan_planner.plan()
    assert "Scan Plan" not in bpy.data.collections


def test_a_room_seen_from_inside_is_an_enclosure(ext, tmp_path):
    v = [(x, y, z) for x in (-3, 3) for y in (-2, 2) for z in (0, 2.6)]
    write_obj(tmp_path / "room.obj", v, [face[::-1] for face in CUBE_F])
    mesh = imported(ext, tmp_path / "room.obj")
    assert mesh.findings.inward_pieces == 1
    module(ext, "core.mesh_check").check_orientation(mesh, module(ext, "core.sensors").preset("phase-shift-tls"))
    assert "1 enclosure (normals inward, 12 faces) planned from inside" in mesh.findings.lines()
