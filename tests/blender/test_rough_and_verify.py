"""Issue 11 in Blender: a rough model from a fine one (`plan --rough-faces N --rough-noise SIGMA`, the sidebar's
Rough Faces and Rough Noise), and the sidebar's Verification (scan_planner.verify: the scan_verified colours,
the figures, Import Scans, refusals, Esc), as a user would check them."""

import json
import math
import os
import time

import bpy
import jsonschema
import numpy as np
import pytest
from mathutils.bvhtree import BVHTree

from conftest import ROOT, as_in_ui, module, run_cli, ui_event as event

with open(os.path.join(ROOT, "schema", "view-plan-1.json"), encoding="utf-8") as _fh:
    SCHEMA = jsonschema.Draft202012Validator(json.load(_fh))

GREEN, RED = (0.10, 0.65, 0.15, 1.0), (0.85, 0.08, 0.05, 1.0)


# ---------------------------------------------------------------------------------------------------------------
# The rough model on the command line

@pytest.fixture(scope="module")
def rough_runs(tmp_path_factory):
    """Suzanne (968 triangles) planned as is, decimated to 500 faces, and with 1 mm noise (seeds 3, 3 and 4)."""
    d = tmp_path_factory.mktemp("rough")
    common = ("--scale", "0.1", "--samples", "300", "--candidates", "150", "--quiet")
    runs = {"plain": (), "faces": ("--rough-faces", "500"), "noise_a": ("--rough-noise", "0.001", "--seed", "3"),
            "noise_b": ("--rough-noise", "0.001", "--seed", "3"), "noise_c": ("--rough-noise", "0.001", "--seed", "4"),
            "plain_3": ("--seed", "3")}
    out = {}
    for name, extra in runs.items():
        blend = ("--blend", d / f"{name}.blend") if name == "faces" else ()
        proc = run_cli("plan", *common, *extra, *blend, "--out", d / f"{name}.json", "--dump-matrix", d / f"{name}.npz")
        out[name] = (json.loads((d / f"{name}.json").read_text()), np.load(d / f"{name}.npz"), proc)
    out["dir"] = d
    return out


def test_rough_faces_plans_on_about_that_many_faces_and_records_it(rough_runs):
    doc, dump, proc = rough_runs["faces"]
    plain = rough_runs["plain"][0]
    assert plain["target"]["faces"] == 968 and "rough" not in plain["target"]
    assert abs(doc["target"]["faces"] - 500) <= 25                  # "about N": Decimate's collapse lands near it
    assert len(dump["mesh_faces"]) == doc["target"]["faces"]       # the triangles that were planned on
    rough = doc["target"]["rough"]
    assert rough == {"faces_before": 968, "faces_requested": 500, "faces": doc["target"]["faces"], "noise": 0.0,
                     "seed": 0, "method": "blender-decimate-collapse"}
    assert list(SCHEMA.iter_errors(doc)) == []
    assert "rough copy  decimated 968 -> " in proc.stdout
    # the copy is the same surface, coarser: area and box within a few per cent of the fine one's
    assert doc["target"]["area"] == pytest.approx(plain["target"]["area"], rel=0.05)
    assert np.allclose(doc["target"]["bbox_min"], plain["target"]["bbox_min"], atol=0.005)
    # the user's object, as saved in --blend, is Suzanne as she was: 500 polygons, 507 vertices, no modifier
    with bpy.data.libraries.load(str(rough_runs["dir"] / "faces.blend"), link=False) as (_, dst):
        dst.objects = ["Suzanne"]
    suzanne = dst.objects[0]
    try:
        assert len(suzanne.data.polygons) == 500 and len(suzanne.data.vertices) == 507
        assert len(suzanne.modifiers) == 0 and "scan_coverage" in suzanne.data.color_attributes
    finally:
        me = suzanne.data
        bpy.data.objects.remove(suzanne)
        bpy.data.meshes.remove(me)


def test_rough_noise_moves_vertices_along_their_normals_by_about_sigma(rough_runs, registered):
    rough_mod = module(registered, "core.rough")
    plain = rough_runs["plain_3"][1]["mesh_vertices"]
    faces = rough_runs["plain_3"][1]["mesh_faces"]
    a, b, c = (rough_runs[k][1]["mesh_vertices"] for k in ("noise_a", "noise_b", "noise_c"))
    assert a.shape == plain.shape
    move = a - plain
    normals = rough_mod.vertex_normals(plain, faces)
    along = np.einsum("ij,ij->i", move, normals)
    assert np.std(along) == pytest.approx(0.001, rel=0.3)
    assert np.abs(move - along[:, None] * normals).max() < 1e-4         # along the normals, not across
    assert np.array_equal(a, b)                                           # the same seed, the same copy
    assert not np.allclose(a, c)                                          # another seed, another copy
    doc = rough_runs["noise_a"][0]
    assert doc["target"]["rough"] == {"faces_before": 968, "faces_requested": None, "faces": 968, "noise": 0.001,
                                      "seed": 3, "method": "none"}
    assert list(SCHEMA.iter_errors(doc)) == []


BAD = [
    (["--rough-faces", "0"], "--rough-faces must be a whole number >= 1, got 0"),
    (["--rough-faces", "-3"], "--rough-faces must be a whole number >= 1, got -3"),
    (["--rough-faces", "2.5"], "--rough-faces must be a whole number >= 1, got 2.5"),
    (["--rough-faces", "many"], "--rough-faces must be a whole number >= 1, got many"),
    (["--rough-faces", "969"], "--rough-faces 969 is more than the target's 968 faces"),
    (["--rough-noise", "-0.001"], "--rough-noise must be a finite number >= 0 (metres), got -0.001"),
    (["--rough-noise", "nan"], "--rough-noise must be a finite number >= 0 (metres), got nan"),
    (["--rough-noise", "inf"], "--rough-noise must be a finite number >= 0 (metres), got inf"),
]


@pytest.mark.parametrize("args, message", BAD, ids=[b[1][:45] for b in BAD])
def test_bad_rough_options_exit_2_with_one_line_and_write_nothing(tmp_path, args, message):
    proc = run_cli("plan", "--quiet", *args, "--out", tmp_path / "plan.json", status=2)
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("scan-planner: error: ") and message in lines[0], proc.stderr
    assert "Traceback" not in proc.stderr and os.listdir(tmp_path) == []


# ---------------------------------------------------------------------------------------------------------------
# The sidebar: Rough Faces and Rough Noise

@pytest.fixture
def suzanne(registered):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.mesh.primitive_monkey_add(size=0.25)
    ob = bpy.context.active_object
    s = bpy.context.scene.scan_planner
    s.samples, s.candidates = 400, 200
    s.verify_max_rays = 20_000
    return ob


def mesh_state(ob):
    co = np.empty(3 * len(ob.data.vertices))
    ob.data.vertices.foreach_get("co", co)
    return co, len(ob.data.polygons), len(ob.modifiers), tuple(ob.matrix_world.translation)


def snapshot():
    """What a user would see change: objects, their meshes and colour attributes (with their colours),
    collections and their children, texts and their contents, the recorded figures."""
    s = bpy.context.scene.scan_planner
    colours = []
    for me in bpy.data.meshes:
        for attr in me.color_attributes:
            data = np.empty(4 * len(attr.data), dtype=np.float32)
            attr.data.foreach_get("color", data)
            colours.append((me.name, attr.name, attr.domain, hash(data.tobytes())))
    return (sorted((ob.name, ob.type, len(ob.data.vertices) if ob.type == "MESH" else 0) for ob in bpy.data.objects),
            sorted(colours), sorted((c.name, tuple(sorted(ch.name for ch in c.children))) for c in bpy.data.collections),
            sorted((t.name, hash(t.as_string())) for t in bpy.data.texts),
            (s.verified, s.verified_fraction, s.uncovered_regions, len(s.views)))


def test_sidebar_rough_plan_leaves_the_object_unchanged(suzanne):
    s = bpy.context.scene.scan_planner
    s.rough_faces, s.rough_noise, s.seed = 500, 0.0005, 2
    before = mesh_state(suzanne)
    meshes = len(bpy.data.meshes)
    assert bpy.ops.scan_planner.plan() == {"FINISHED"}
    doc = json.loads(bpy.data.texts["scan_plan.json"].as_string())
    assert abs(doc["target"]["faces"] - 500) <= 25
    assert doc["target"]["rough"]["faces_requested"] == 500 and doc["target"]["rough"]["noise"] == 0.0005
    assert doc["target"]["rough"]["seed"] == 2
    after = mesh_state(suzanne)
    assert np.array_equal(before[0], after[0]) and before[1:] == after[1:]
    assert not [ob for ob in bpy.data.objects if ob.name.startswith("scan_planner_rough")]
    assert len(bpy.data.meshes) == meshes + 1               # the graph's mesh only (the views are cameras)
    assert "scan_coverage" in suzanne.data.color_attributes
    assert len(suzanne.data.color_attributes["scan_coverage"].data) == len(suzanne.data.loops)


@pytest.mark.parametrize("faces, noise, message", [
    (5000, 0.0, "Rough Faces 5000 is more than the target's 968 faces"),
    (-5, 0.0, "Rough Faces must be a whole number >= 1, got -5"),
    (0, float("nan"), "Rough Noise must be a finite number >= 0 (metres), got nan"),
])
def test_sidebar_bad_rough_settings_are_refused_and_change_nothing(suzanne, faces, noise, message):
    s = bpy.context.scene.scan_planner
    s["rough_faces"], s["rough_noise"] = faces, noise        # as a script could set them, past the UI's limits
    before = snapshot()
    with pytest.raises(RuntimeError, match=message.replace("(", r"\(").replace(")", r"\)")):
        bpy.ops.scan_planner.plan()
    assert snapshot() == before


# ---------------------------------------------------------------------------------------------------------------
# Verification

def fine_copy(ob, name="Fine", apply=True, offset=(0, 0, 0)):
    """A subdivided copy of `ob` (Subdivision level 1, then triangulated, both applied; or the Subdivision left
    as a modifier)."""
    fine = ob.copy()
    fine.data = ob.data.copy()
    fine.name = fine.data.name = name
    fine.location = tuple(a + b for a, b in zip(ob.location, offset))
    for attr in list(fine.data.color_attributes):
        fine.data.color_attributes.remove(attr)
    bpy.context.scene.collection.objects.link(fine)
    sub = fine.modifiers.new("Subdivision", "SUBSURF")
    sub.levels = 1
    if apply:
        fine.modifiers.new("Triangulate", "TRIANGULATE")
        depsgraph = bpy.context.evaluated_depsgraph_get()
        me = bpy.data.meshes.new_from_object(fine.evaluated_get(depsgraph))
        old = fine.data
        fine.modifiers.clear()
        fine.data = me
        bpy.data.meshes.remove(old)
        me.name = name
    return fine


@pytest.fixture
def planned(suzanne):
    assert bpy.ops.scan_planner.plan() == {"FINISHED"}
    fine = fine_copy(suzanne)
    bpy.context.scene.scan_planner.fine_object = fine
    return suzanne, fine


def corner_colours(ob, name="scan_verified"):
    me = ob.data
    attr = me.color_attributes[name]
    data = np.empty(4 * len(attr.data), dtype=np.float32)
    attr.data.foreach_get("color", data)
    return attr, data.reshape(-1, 4)


def test_verify_colours_the_fine_model_and_records_core_verify_figures(registered, planned):
    suzanne, fine = planned
    s = bpy.context.scene.scan_planner
    assert len(fine.data.polygons) == len(fine.data.loops) // 3 > 3000     # triangles: each its own verdict
    assert bpy.ops.scan_planner.verify() == {"FINISHED"}
    me = fine.data
    attr, colours = corner_colours(fine)
    assert attr.domain == "CORNER" and len(colours) == len(me.loops)
    starts = np.empty(len(me.polygons), dtype=np.int64)
    me.polygons.foreach_get("loop_start", starts)
    totals = np.empty(len(me.polygons), dtype=np.int64)
    me.polygons.foreach_get("loop_total", totals)
    face_colour = colours[starts]
    assert np.array_equal(np.repeat(face_colour, totals, axis=0), colours)      # one colour per face
    green = np.isclose(face_colour, GREEN, atol=1e-6).all(axis=1)
    red = np.isclose(face_colour, RED, atol=1e-6).all(axis=1)
    assert np.all(green | red) and green.any() and red.any()
    area = np.empty(len(me.polygons))
    me.polygons.foreach_get("area", area)
    scale = abs(np.linalg.det(np.array(fine.matrix_world)[:3, :3])) ** (2 / 3)
    assert area[green].sum() / area.sum() == pytest.approx(s.verified_fraction, abs=1e-5)
    # the figures are core.verify's on the same plan, fine triangles and caster
    planning, verify = module(registered, "addon.planning"), module(registered, "core.verify")
    doc = json.loads(bpy.data.texts["scan_plan.json"].as_string())
    block = doc.pop("verification")
    mesh, caster = planning.prepare([fine], fine.name, "", s.resolved_backend(bpy.context))
    expected = verify.verify_plan(doc, mesh, caster, max_rays=s.verify_max_rays).block
    assert s.verified and s.verified_object == "Fine"
    assert s.verified_fraction == pytest.approx(expected["area_fraction_verified"], rel=1e-6)
    assert s.uncovered_regions == len(expected["uncovered"]["regions"]) > 0
    assert s.uncovered_area == pytest.approx(expected["uncovered"]["area"], rel=1e-6)
    assert s.verified_estimated == pytest.approx(doc["views"][-1]["coverage_after"], rel=1e-6)
    assert area.sum() * scale == pytest.approx(expected["fine_area"], rel=1e-5)
    # the plan text now holds the verification, as `verify --out` writes it: Export Plan writes the verified plan
    assert block["progression"] == expected["progression"] and block["fine_object"] == "Fine"
    assert list(SCHEMA.iter_errors(dict(doc, verification=block))) == []
    assert "scan_coverage" in suzanne.data.color_attributes and "scan_verified" not in suzanne.data.color_attributes
    assert "Scan Points" not in bpy.data.collections                       # Import Scans was off


def test_a_fine_model_with_a_subdivision_modifier_is_coloured_on_its_own_faces(planned):
    suzanne, _ = planned
    fine = fine_copy(suzanne, "Modified", apply=False)
    bpy.context.scene.scan_planner.fine_object = fine
    assert bpy.ops.scan_planner.verify() == {"FINISHED"}
    _, colours = corner_colours(fine)
    assert len(colours) == len(fine.data.loops) and len(fine.modifiers) == 1
    green = np.isclose(colours, GREEN, atol=1e-6).all(axis=1)
    assert np.all(green | np.isclose(colours, RED, atol=1e-6).all(axis=1)) and green.any()


def test_import_scans_adds_one_point_cloud_per_view(planned):
    _, fine = planned
    s = bpy.context.scene.scan_planner
    s.import_scans = True
    assert bpy.ops.scan_planner.verify() == {"FINISHED"}
    block = json.loads(bpy.data.texts["scan_plan.json"].as_string())["verification"]
    points = bpy.data.collections["Scan Points"]
    assert points.name in bpy.data.collections["Scan Plan"].children
    names = sorted(ob.name for ob in points.objects)
    assert names == [f"Scan_{p['view']:03d}_points" for p in block["progression"]] == \
        [f"Scan_{i:03d}_points" for i in range(len(s.views))]
    for p in block["progression"]:
        ob = bpy.data.objects[f"Scan_{p['view']:03d}_points"]
        assert ob.type == "MESH" and len(ob.data.vertices) == p["points"] > 0
        assert len(ob.data.edges) == 0 and len(ob.data.polygons) == 0
    # every point lies on the fine surface (within the tolerance of float32 coordinates)
    ob = bpy.data.objects["Scan_000_points"]
    co = np.empty(3 * len(ob.data.vertices))
    ob.data.vertices.foreach_get("co", co)
    bvh = BVHTree.FromObject(fine, bpy.context.evaluated_depsgraph_get())
    mw = np.array(fine.matrix_world)
    local = (co.reshape(-1, 3) - mw[:3, 3]) @ np.linalg.inv(mw[:3, :3]).T
    far = max(bvh.find_nearest(p)[3] for p in local[::50].tolist())
    assert far < 1e-5
    # verifying again replaces them; without Import Scans they go; Clear removes what is left
    assert bpy.ops.scan_planner.verify() == {"FINISHED"}
    assert sorted(ob.name for ob in bpy.data.collections["Scan Points"].objects) == names
    assert not [ob for ob in bpy.data.objects if ob.name.endswith("_points.001")]
    s.import_scans = False
    assert bpy.ops.scan_planner.verify() == {"FINISHED"}
    assert "Scan Points" not in bpy.data.collections
    s.import_scans = True
    assert bpy.ops.scan_planner.verify() == {"FINISHED"}
    assert bpy.ops.scan_planner.clear() == {"FINISHED"}
    assert "Scan Points" not in bpy.data.collections and not s.verified
    assert not [ob for ob in bpy.data.objects if ob.name.endswith("_points")]


def test_verify_without_a_plan_or_a_fine_model_is_refused_by_poll(suzanne):
    s = bpy.context.scene.scan_planner
    s.fine_object = fine_copy(suzanne)
    assert not bpy.ops.scan_planner.verify.poll()
    with pytest.raises(RuntimeError, match=r"There is no plan to verify: plan first \(or import one\)"):
        bpy.ops.scan_planner.verify()
    bpy.context.view_layer.objects.active = suzanne
    assert bpy.ops.scan_planner.plan() == {"FINISHED"}
    assert bpy.ops.scan_planner.verify.poll()
    s.fine_object = None
    assert not bpy.ops.scan_planner.verify.poll()
    with pytest.raises(RuntimeError, match="Choose the fine model to verify against"):
        bpy.ops.scan_planner.verify()


def test_a_fine_model_elsewhere_is_refused_and_nothing_changes(planned):
    suzanne, _ = planned
    s = bpy.context.scene.scan_planner
    s.fine_object = fine_copy(suzanne, "Elsewhere", offset=(5, 0, 0))
    s.import_scans = True
    before = snapshot()
    with pytest.raises(RuntimeError, match="The fine mesh does not overlap the plan's target .*plan target box"):
        bpy.ops.scan_planner.verify()
    assert snapshot() == before


# The modal Verify, as test_operators.py drives the modal Plan (the wheel runs in background mode and has no
# event loop): the real operator registered again with the UI's two differences, invoked on the real window,
# and its modal() called with the events Blender would send.

@pytest.fixture
def verify_in_ui(registered):
    base = module(registered, "operators.verify").SCANPLANNER_OT_verify

    SCANPLANNER_OT_verify_in_ui = as_in_ui(base)

    bpy.utils.unregister_class(base)
    bpy.utils.register_class(SCANPLANNER_OT_verify_in_ui)
    yield
    bpy.ops.wm.read_factory_settings(use_empty=True)      # Blender ends what is still modal (calls its cancel)
    bpy.utils.unregister_class(SCANPLANNER_OT_verify_in_ui)
    bpy.utils.register_class(base)


def timer_steps(op, until=None, timeout=300):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        time.sleep(0.1)
        result = op.modal(bpy.context, event("TIMER"))
        if result != {"RUNNING_MODAL"} or (until is not None and until(op)):
            return result
    raise AssertionError(f"the modal Verify still runs after {timeout} s")


def test_esc_during_a_modal_verify_leaves_the_scene_as_it_was(planned, verify_in_ui):
    s = bpy.context.scene.scan_planner
    # Blender's BVH tree casts a view's 400,000 rays in about a second: long enough to be cancelled mid-way
    s.import_scans, s.verify_max_rays, s.backend = True, 400_000, "bvh"
    before = snapshot()
    assert bpy.ops.scan_planner.verify("INVOKE_DEFAULT") == {"RUNNING_MODAL"}
    op = bpy.context.window.modal_operators[-1]
    assert op.bl_idname == "SCAN_PLANNER_OT_verify" and op.timer.time_step == pytest.approx(0.1)
    assert op.modal(bpy.context, event("MOUSEMOVE")) == {"PASS_THROUGH"}
    assert timer_steps(op, until=lambda op: op.job.progress > 0) == {"RUNNING_MODAL"}
    result = op.modal(bpy.context, event("ESC"))
    if result == {"RUNNING_MODAL"}:
        result = timer_steps(op)
    assert result == {"CANCELLED"}
    assert op.job.error == "cancelled" and op.job.result is None and 0 < op.job.progress < 1
    assert op.timer is None and not op.thread.is_alive()
    assert snapshot() == before


def test_modal_verify_finishes_on_timer_events(planned, verify_in_ui):
    s = bpy.context.scene.scan_planner
    assert bpy.ops.scan_planner.verify("INVOKE_DEFAULT") == {"RUNNING_MODAL"}
    op = bpy.context.window.modal_operators[-1]
    assert timer_steps(op) == {"FINISHED"}
    assert s.verified and "scan_verified" in s.fine_object.data.color_attributes
    assert math.isfinite(s.verified_fraction) and 0 < s.verified_fraction <= 1
