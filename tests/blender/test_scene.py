"""The plan in the scene, exactly as DESIGN.md's "In Blender" contract, and its .blend round trip."""

import json
import math

import bpy
import numpy as np
import pytest

from conftest import module


@pytest.fixture(scope="module")
def planned(ext, tmp_path_factory):
    out = tmp_path_factory.mktemp("scene")
    commands = module(ext, "addon.commands")
    code = commands.main(["plan", "--scale", "0.1", "--samples", "600", "--candidates", "300", "--quiet",
                          "--out", str(out / "plan.json"), "--blend", str(out / "plan.blend")])
    assert code == 0
    return out, json.loads((out / "plan.json").read_text())


def check_scene(doc):
    coll = bpy.data.collections["Scan Plan"]
    assert coll.name in bpy.context.scene.collection.children
    views = sorted((ob for ob in coll.objects if ob.name.startswith("Scan_")), key=lambda ob: ob.name)
    assert [ob.name for ob in views] == [f"Scan_{k:03d}" for k in range(len(doc["views"]))]
    sensor = doc["sensor"]
    for ob, view in zip(views, doc["views"]):
        assert ob.type == "CAMERA"
        cam = ob.data
        assert math.degrees(cam.angle_x) == pytest.approx(sensor["fov"][0], abs=1e-4)
        assert math.degrees(cam.angle_y) == pytest.approx(sensor["fov"][1], abs=1e-4)
        assert (cam.clip_start, cam.clip_end) == pytest.approx(tuple(sensor["range"]))
        assert ob["scan_view_id"] == view["id"]
        assert ob["new_points"] == view["new_points"]
        assert ob["coverage_after"] == pytest.approx(view["coverage_after"])
        mw = np.array(ob.matrix_world)
        np.testing.assert_allclose(mw[:3, 3], view["position"], atol=1e-6)
        np.testing.assert_allclose(-mw[:3, 2], view["direction"], atol=1e-6)     # cameras look down -Z
        np.testing.assert_allclose(mw[:3, 1], view["up"], atol=1e-6)
    graph = bpy.data.objects["Registration Graph"]
    assert graph.type == "MESH" and graph.users_collection[0] == coll
    me = graph.data
    co = np.array([v.co[:] for v in me.vertices])
    np.testing.assert_allclose(co, [v["position"] for v in doc["views"]], atol=1e-6)
    edges = [tuple(e.vertices) for e in me.edges]
    assert edges == [(a, b) for a, b, _ in doc["registration"]["edges"]]
    sigma = me.attributes["sigma"]
    assert sigma.domain == "EDGE" and sigma.data_type == "FLOAT"
    np.testing.assert_allclose([d.value for d in sigma.data], [s for _, _, s in doc["registration"]["edges"]],
                               rtol=1e-6)
    target = bpy.data.objects["Suzanne"]
    attr = target.data.color_attributes["scan_coverage"]
    assert attr.domain == "CORNER"
    colours = {tuple(np.round(d.color[:], 3)) for d in attr.data}
    assert (0.1, 0.65, 0.15, 1.0) in colours          # covered faces are green
    assert colours <= {(0.35, 0.35, 0.35, 1.0), (0.85, 0.08, 0.05, 1.0), (0.1, 0.65, 0.15, 1.0)}
    assert "Suzanne" not in [ob.name for ob in coll.objects]


def test_scene_objects_follow_the_contract(planned):
    _, doc = planned
    check_scene(doc)


def test_saved_blend_reopens_with_its_plan(planned):
    out, doc = planned
    bpy.ops.wm.read_factory_settings(use_empty=True)
    assert "Scan Plan" not in bpy.data.collections
    bpy.ops.wm.open_mainfile(filepath=str(out / "plan.blend"))
    check_scene(doc)
    assert json.loads(bpy.data.texts["scan_plan.json"].as_string())["views"] == doc["views"]


def test_planning_again_replaces_the_plan_and_nothing_else(ext, planned):
    out, doc = planned
    scene_mod = module(ext, "addon.scene")
    bpy.ops.wm.open_mainfile(filepath=str(out / "plan.blend"))
    user = bpy.data.objects.new("My Cube", bpy.data.meshes.new("My Cube"))
    bpy.context.scene.collection.objects.link(user)
    guest = bpy.data.objects.new("Guest", None)        # a user's object the user put into "Scan Plan"
    bpy.data.collections["Scan Plan"].objects.link(guest)
    bpy.context.scene.collection.objects.link(guest)
    n_cameras = len(bpy.data.cameras)
    shorter = dict(doc, views=doc["views"][:3],
                   registration=dict(doc["registration"],
                                     edges=[e for e in doc["registration"]["edges"] if e[1] < 3]))
    scene_mod.build_plan(shorter, [bpy.data.objects["Suzanne"]])
    coll = bpy.data.collections["Scan Plan"]
    assert sorted(ob.name for ob in coll.objects) == ["Registration Graph", "Scan Path", "Scan_000", "Scan_001",
                                                      "Scan_002"]
    assert len(bpy.data.cameras) == n_cameras - (len(doc["views"]) - 3)     # old camera data removed too
    assert "My Cube" in bpy.data.objects and "Guest" in bpy.data.objects
    assert bpy.data.objects["Guest"].users_collection == (bpy.context.scene.collection,)
    scene_mod.clear_plan()
    assert len(coll.objects) == 0 and "Suzanne" in bpy.data.objects and "My Cube" in bpy.data.objects
    assert sorted(ob.name for ob in bpy.data.objects) == ["Guest", "My Cube", "Suzanne"]
    assert len(bpy.data.cameras) == 0 and len(bpy.data.curves) == 0
