"""Building-scale TLS planning in Blender and on the command line: tripod heights, clearance, keep-out volumes
and a scan area (files in the CLI, a collection and an object in the sidebar), and their bad input: exit 2 with
one line and nothing written, or the operator cancelled with the scene as it was."""

import json
import os

import bpy
import numpy as np
import pytest

from conftest import run_cli, write_obj
from scene_checks import user_visible

# An 8 x 5 x 2.6 m room (inward normals) and boxes (outward): vertices (8, 3) and faces (12, 3).
BOX_FACES = [(0, 1, 3), (0, 3, 2), (4, 6, 7), (4, 7, 5), (0, 4, 5), (0, 5, 1), (2, 3, 7), (2, 7, 6),
             (0, 2, 6), (0, 6, 4), (1, 5, 7), (1, 7, 3)]


def box(lo, hi, inward=False):
    v = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])], float)
    f = np.array(BOX_FACES)
    tri = v[f]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    out = np.einsum("ij,ij->i", n, tri.mean(axis=1) - (np.asarray(lo) + np.asarray(hi)) / 2) > 0
    flip = out == inward
    f[flip] = f[flip][:, ::-1]
    return v, f


def write_zup_obj(path, v, f):
    """An OBJ that Blender's importer (forward -Z, up Y) reads back as (x, y, z), Z up."""
    v = np.asarray(v, float)
    write_obj(path, np.column_stack([v[:, 0], v[:, 2], -v[:, 1]]), f)


SOFA = ((1.0, 1.0, 0.0), (3.5, 2.5, 1.0))
SHELF = ((5.0, 3.0, 1.2), (7.5, 5.0, 2.0))
AREA = ((-0.5, -0.5, -0.5), (5.0, 5.5, 3.0))


def inside(points, lo, hi):
    return np.all((np.asarray(points) > lo) & (np.asarray(points) < hi), axis=1)


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("tls")
    write_zup_obj(d / "room.obj", *box((0, 0, 0), (8, 5, 2.6), inward=True))
    write_zup_obj(d / "low.obj", *box((0, 0, 0), (4, 3, 1), inward=True))
    write_zup_obj(d / "sofa.obj", *box(*SOFA))
    write_zup_obj(d / "shelf.obj", *box(*SHELF))
    write_zup_obj(d / "area.obj", *box(*AREA))
    write_zup_obj(d / "away.obj", *box((20, 20, 0), (22, 22, 3)))
    # the half-size room and sofa of a model in other units (--scale 2)
    write_zup_obj(d / "half_room.obj", *box((0, 0, 0), (4, 2.5, 1.3), inward=True))
    write_zup_obj(d / "half_sofa.obj", *box(*(np.array(SOFA) / 2)))
    (d / "notes.xyz").write_text("1 2 3\n")
    (d / "garbage.obj").write_text("this is not a mesh\n")
    bpy.ops.wm.read_factory_settings(use_empty=True)
    cam = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    bpy.context.scene.collection.objects.link(cam)
    bpy.ops.wm.save_as_mainfile(filepath=str(d / "camera.blend"))
    bpy.ops.wm.read_factory_settings(use_empty=True)
    return d


def views_of(doc):
    return np.array([v["position"] for v in doc["views"]])


def test_cli_plans_a_room_with_keep_outs_a_scan_area_heights_and_clearance(files, tmp_path):
    out = tmp_path / "plan.json"
    run_cli("plan", files / "room.obj", "--sensor", "tls", "--samples", "400", "--candidates", "80",
            "--keep-out", files / "sofa.obj", "--keep-out", files / "shelf.obj", "--scan-area", files / "area.obj",
            "--tripod-heights", "1.3", "1.7", "--clearance", "0.5", "--out", out, "--quiet")
    doc = json.loads(out.read_text())
    c = doc["candidates"]
    assert c["method"] == "tripod-grid" and c["layout"] == "inside"
    assert c["tripod_heights"] == [1.3, 1.7] and c["clearance"] == 0.5
    assert c["keep_out"] == 2 and c["scan_area"] == "area"
    pos = views_of(doc)
    assert len(pos) and doc["registration"]["connected"]
    assert not inside(pos, *SOFA).any() and not inside(pos, *SHELF).any()
    assert inside(pos, *AREA).all()
    assert (pos[:, 2] >= 1.3 - 1e-6).all() and (pos[:, 2] <= 1.7 + 1e-6).all()      # the floor is at z = 0
    assert (pos[:, :2].min(axis=1) >= 0.5 - 1e-6).all()                             # clear of the walls
    assert sorted(os.listdir(tmp_path)) == ["plan.json"]


def test_cli_scales_the_volumes_with_the_target(files, tmp_path):
    out = tmp_path / "plan.json"
    run_cli("plan", files / "half_room.obj", "--scale", "2", "--sensor", "tls", "--samples", "300",
            "--candidates", "60", "--keep-out", files / "half_sofa.obj", "--out", out, "--quiet")
    doc = json.loads(out.read_text())
    pos = views_of(doc)
    assert doc["target"]["bbox_max"] == pytest.approx([8, 5, 2.6], abs=1e-5)
    assert not inside(pos, *SOFA).any()
    np.testing.assert_allclose(pos[:, 2], 1.5, atol=1e-5)


CASES = [
    (["{d}/room.obj", "--sensor", "tls", "--tripod-heights", "2", "1.5"],
     "tripod heights: h_min 2 m is above h_max 1.5 m"),
    (["{d}/room.obj", "--sensor", "tls", "--tripod-heights", "nan", "1.5"], "tripod heights must be finite"),
    (["{d}/room.obj", "--sensor", "tls", "--tripod-heights", "1.5"], "argument --tripod-heights: expected 2"),
    (["{d}/room.obj", "--sensor", "tls", "--clearance", "-1"], "clearance must be a finite number >= 0 m, got -1"),
    (["{d}/room.obj", "--sensor", "tls", "--keep-out", "{d}/missing.obj"], "no such keep-out file: "),
    (["{d}/room.obj", "--sensor", "tls", "--keep-out", "{d}/notes.xyz"], "unsupported keep-out file type '.xyz'"),
    (["{d}/room.obj", "--sensor", "tls", "--keep-out", "{d}/garbage.obj"], "garbage.obj contains no mesh"),
    (["{d}/room.obj", "--sensor", "tls", "--scan-area", "{d}/camera.blend"],
     "scan area file {d}/camera.blend contains no mesh"),
    (["{d}/low.obj", "--sensor", "tls"],
     "no free space at tripod height 1.2-1.8 m with 0.6 m clearance in 'low' (bounding box 4 x 3 x 1 m)"),
    (["{d}/room.obj", "--sensor", "tls", "--clearance", "3"],
     "clearance 3 m is larger than the room: no free point at tripod height 1.2-1.8 m in 'room' (bounding box "
     "8 x 5 x 2.6 m) is that far from every surface"),
    (["{d}/room.obj", "--sensor", "tls", "--scan-area", "{d}/away.obj"],
     "no free space at tripod height 1.2-1.8 m with 0.6 m clearance in 'room' (bounding box 8 x 5 x 2.6 m) "
     "inside scan area 'away'"),
    (["{d}/room.obj", "--keep-out", "{d}/sofa.obj"],
     "keep-out volumes and a scan area place tripod-grid candidates (a tls sensor's), not normal-offset"),
]


@pytest.mark.parametrize("args, message", CASES, ids=[c[1][:40] for c in CASES])
def test_bad_tls_input_exits_2_with_one_line_and_writes_nothing(files, tmp_path, args, message):
    # --quiet: a room without free space is found in the candidates stage, after the progress bar's first lines
    argv = ["plan", *(a.format(d=files) for a in args), "--samples", "200", "--candidates", "40", "--quiet"]
    for option, name in (("--out", "p.json"), ("--blend", "p.blend"), ("--render", "p.png"),
                         ("--dump-matrix", "m.npz")):
        argv += [option, tmp_path / name]
    proc = run_cli(*argv, status=2)
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("scan-planner: error: ") and "Traceback" not in proc.stderr
    assert message.format(d=files) in lines[0]
    assert os.listdir(tmp_path) == []


# -- the sidebar ----------------------------------------------------------------------------------------------

def mesh_object(name, v, f, collection=None):
    me = bpy.data.meshes.new(name)
    me.from_pydata([tuple(p) for p in np.asarray(v, float)], [], [tuple(int(i) for i in t) for t in f])
    me.update()
    ob = bpy.data.objects.new(name, me)
    (collection or bpy.context.scene.collection).objects.link(ob)
    return ob


@pytest.fixture
def room(registered):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    ob = mesh_object("Room", *box((0, 0, 0), (8, 5, 2.6), inward=True))
    s = bpy.context.scene.scan_planner
    s.preset = "phase-shift-tls"
    s.samples, s.candidates = 300, 60
    bpy.context.view_layer.objects.active = ob
    ob.select_set(True)
    return ob




def plan_doc():
    return json.loads(bpy.data.texts["scan_plan.json"].as_string())


def test_sidebar_plans_with_a_keep_out_collection_and_a_scan_area(room):
    s = bpy.context.scene.scan_planner
    furniture = bpy.data.collections.new("Furniture")
    bpy.context.scene.collection.children.link(furniture)
    mesh_object("Sofa", *box(*SOFA), collection=furniture)
    mesh_object("Shelf", *box(*SHELF), collection=furniture)
    area = mesh_object("Area", *box(*AREA))
    s.keep_out, s.scan_area = furniture, area
    s.tripod_height_min, s.tripod_height_max = 1.3, 1.7
    s.clearance_auto, s.clearance = False, 0.5
    bpy.context.view_layer.objects.active = room
    assert bpy.ops.scan_planner.plan() == {"FINISHED"}
    doc = plan_doc()
    c = doc["candidates"]
    assert c["keep_out"] == 2 and c["scan_area"] == "Area" and c["clearance"] == pytest.approx(0.5)
    assert c["tripod_heights"] == pytest.approx([1.3, 1.7])
    pos = views_of(doc)
    assert len(pos) and not inside(pos, *SOFA).any() and not inside(pos, *SHELF).any()
    assert inside(pos, *AREA).all()
    scanners = [ob for ob in bpy.data.collections["Scan Plan"].objects if ob.name.startswith("Scan_")]
    assert len(scanners) == len(pos)
    # the volumes are the user's objects: planning leaves them as they were
    assert {"Sofa", "Shelf", "Area"} <= set(bpy.data.objects.keys())


def test_sidebar_settings_only_for_tripods(room):
    s = bpy.context.scene.scan_planner
    cam = bpy.data.objects.new("Cam", bpy.data.cameras.new("Cam"))
    bpy.context.scene.collection.objects.link(cam)
    s.scan_area = cam                       # a script can set what the picker would not offer
    s.preset = "desktop-triangulation"      # not tripod-grid candidates: the tripod settings are not read
    assert not s.tripod_grid()
    assert s.to_plan_settings().scan_area is None


@pytest.mark.parametrize("case, message", [
    ("camera keep-out", "keep-out 'Sofa' is a camera, not a mesh"),
    ("camera scan area", "scan area 'Spot' is a light, not a mesh"),
    ("heights", "h_min 2 m is above h_max 1.5 m"),
    ("low room", "no free space at tripod height 1.2-1.8 m with 0.6 m clearance in 'Low'"),
    ("clearance", "clearance 4 m is larger than the room"),
])
def test_sidebar_bad_input_cancels_and_changes_nothing(room, case, message):
    s = bpy.context.scene.scan_planner
    if case == "camera keep-out":
        coll = bpy.data.collections.new("Keep Out")
        bpy.context.scene.collection.children.link(coll)
        mesh_object("Crate", *box((6, 0.5, 0), (7, 1.5, 1)), collection=coll)
        coll.objects.link(bpy.data.objects.new("Sofa", bpy.data.cameras.new("Sofa")))
        s.keep_out = coll
    elif case == "camera scan area":
        spot = bpy.data.objects.new("Spot", bpy.data.lights.new("Spot", "SPOT"))
        bpy.context.scene.collection.objects.link(spot)
        s.scan_area = spot
    elif case == "heights":
        s.tripod_height_min, s.tripod_height_max = 2.0, 1.5
    elif case == "low room":
        low = mesh_object("Low", *box((0, 0, 0), (4, 3, 1), inward=True))
        bpy.context.view_layer.objects.active = low
    elif case == "clearance":
        s.clearance_auto, s.clearance = False, 4.0
    before = user_visible()
    with pytest.raises(RuntimeError, match=message):     # an ERROR report; the operator returned {'CANCELLED'}
        bpy.ops.scan_planner.plan()
    assert user_visible() == before
    assert "Scan Plan" not in bpy.data.collections and len(s.views) == 0
