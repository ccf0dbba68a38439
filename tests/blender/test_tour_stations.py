"""The tour and the stations in Blender and on the command line (issue 12): `plan --order/--start/--stations`,
the "Scan Path" curve, the view numbers of the viewport overlay, the Export Stations operator, and their bad
input: exit 2 with one line and nothing written, or the operator cancelled with nothing written."""

import csv
import io
import json
import math
import os

import bpy
import numpy as np
import pytest

from conftest import module, run_cli, write_obj


def box(lo, hi, inward=False):
    """A closed box: vertices (8, 3), faces (12, 3) with normals outward (inward for a room)."""
    v = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])], float)
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    f = np.array([t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))])
    tri = v[f]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    outward = np.einsum("ij,ij->i", n, tri.mean(axis=1) - (np.asarray(lo) + np.asarray(hi)) / 2) > 0
    flip = outward == inward
    f[flip] = f[flip][:, ::-1]
    return v, f


def write_zup(path, *parts):
    """The boxes `parts` as one OBJ that Blender's importer (forward -Z, up Y) reads back Z up."""
    vs, fs, off = [], [], 0
    for v, f in parts:
        vs.append(v)
        fs.append(f + off)
        off += len(v)
    v = np.concatenate(vs)
    write_obj(path, np.column_stack([v[:, 0], v[:, 2], -v[:, 1]]) + 0.0, np.concatenate(fs))


@pytest.fixture(scope="module")
def planned(tmp_path_factory):
    """Suzanne planned by the command line as a user runs it, with the plan, its stations and its scene."""
    d = tmp_path_factory.mktemp("tour")
    proc = run_cli("plan", "--scale", "0.1", "--samples", "500", "--candidates", "250", "--start", "0", "-0.5", "0.2",
                   "--out", d / "plan.json", "--stations", d / "stations.csv", "--quiet")
    return d, proc.stdout, json.loads((d / "plan.json").read_text()), (d / "stations.csv").read_text()


def test_cli_tours_the_views_and_writes_their_stations(planned):
    _, stdout, doc, text = planned
    t = doc["tour"]
    assert t["metric"] == "euclidean" and t["start"] == [0.0, -0.5, 0.2]
    assert t["path"] == [t["start"]] + [v["position"] for v in doc["views"]]
    walked = sum(math.dist(p, q) for p, q in zip(t["path"], t["path"][1:]))
    assert t["length"] == pytest.approx(walked, rel=1e-12) and t["length"] < t["coverage_order_length"]
    assert all(v["registers_with"] for v in doc["views"][1:])
    line = next(line for line in stdout.splitlines() if line.startswith("tour "))
    assert line == (f"tour        euclidean {t['length']:.4g} m from (0, -0.5, 0.2), against "
                    f"{t['coverage_order_length']:.4g} m in coverage order")
    rows = list(csv.DictReader(io.StringIO(text)))
    assert list(rows[0]) == ["id", "name", "x", "y", "z", "heading", "pitch", "roll", "registers_to",
                             "coverage_added"]
    assert [int(r["id"]) for r in rows] == [v["id"] for v in doc["views"]]
    assert [r["name"] for r in rows] == [v["name"] for v in doc["views"]]
    for r, v in zip(rows, doc["views"]):
        assert [float(r[k]) for k in "xyz"] == pytest.approx(v["position"], abs=1e-6)
        heading, pitch = math.radians(float(r["heading"])), math.radians(float(r["pitch"]))
        d = [math.sin(heading) * math.cos(pitch), math.cos(heading) * math.cos(pitch), math.sin(pitch)]
        assert d == pytest.approx(v["direction"], abs=1e-5)
        assert (r["registers_to"] == "") == (v["id"] == 0)
        assert r["registers_to"] == "" or int(r["registers_to"]) in v["registers_with"]
    assert sum(float(r["coverage_added"]) for r in rows) == pytest.approx(doc["coverage"]["area_fraction_covered"],
                                                                          abs=1e-5)


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("tour_files")
    write_zup(d / "cubes.obj", box((0, 0, 0), (0.1, 0.1, 0.1)), box((3, 0, 0), (3.1, 0.1, 0.1)))
    write_zup(d / "room.obj", box((-3, -2, 0), (3, 2, 2.6), inward=True), box((-0.5, -0.5, 0), (0.5, 0.5, 2.0)))
    return d


CASES = [
    (["--scale", "0.1", "--start", "nan", "0", "0"], "start must be three finite numbers X Y Z, got nan 0 0"),
    (["--scale", "0.1", "--start", "1", "2"], "argument --start: expected 3 arguments"),
    (["--scale", "0.1", "--order", "random"], "argument --order: invalid choice: 'random'"),
    (["--scale", "0.1", "--stations", "{tmp}/missing/stations.csv"],
     "cannot write --stations {tmp}/missing/stations.csv: folder {tmp}/missing does not exist"),
    (["{d}/cubes.obj", "--solver", "greedy", "--order", "tour"], "no tour: the plan's "),
    (["{d}/room.obj", "--sensor", "tls", "--start", "0", "0", "1"],
     "the start 0 0 1 is inside solid geometry of 'room': a walk starts in the free space"),
    (["{d}/room.obj", "--sensor", "tls", "--start", "9", "0", "1.5"],
     "the start 9 0 1.5 is outside 'room': a walk starts inside it"),
]


@pytest.mark.parametrize("args, message", CASES, ids=[c[1][:40] for c in CASES])
def test_bad_tour_input_exits_2_with_one_line_and_writes_nothing(files, tmp_path, args, message):
    argv = ["plan", *(a.format(d=files, tmp=tmp_path) for a in args), "--samples", "300", "--candidates", "100",
            "--quiet"]
    for option, name in (("--out", "p.json"), ("--blend", "p.blend"), ("--stations", "s.csv")):
        if option not in argv:
            argv += [option, tmp_path / name]
    proc = run_cli(*argv, status=2)
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("scan-planner: error: ") and "Traceback" not in proc.stderr
    assert message.format(d=files, tmp=tmp_path) in lines[0]
    assert os.listdir(tmp_path) == []


def test_without_order_views_that_do_not_register_keep_the_coverage_order(files, tmp_path):
    proc = run_cli("plan", files / "cubes.obj", "--solver", "greedy", "--samples", "300", "--candidates", "100",
                   "--out", tmp_path / "p.json", "--quiet")
    doc = json.loads((tmp_path / "p.json").read_text())
    assert "tour" not in doc and doc["diagnostics"]["tour"].startswith("no tour: the plan's ")
    assert "tour        not made, the views are in coverage order: no tour: " in proc.stdout


# -- in Blender -------------------------------------------------------------------------------------------------

def test_scan_path_view_numbers_and_export_stations(registered, planned, tmp_path):
    d, _, doc, text = planned
    bpy.ops.wm.read_factory_settings(use_empty=True)
    assert not bpy.ops.scan_planner.export_stations.poll()
    with pytest.raises(RuntimeError, match="There is no plan to export"):
        bpy.ops.scan_planner.export_stations(filepath=str(tmp_path / "none.csv"))
    assert bpy.ops.scan_planner.import_plan(filepath=str(d / "plan.json")) == {"FINISHED"}
    path = bpy.data.objects["Scan Path"]
    assert path.type == "CURVE" and [c.name for c in path.users_collection] == ["Scan Plan"]
    spline, = path.data.splines
    assert spline.type == "POLY" and len(spline.points) == len(doc["tour"]["path"])
    points = np.array([p.co[:] for p in spline.points])
    np.testing.assert_allclose(points[:, :3], doc["tour"]["path"], atol=1e-6)
    assert path["tour_length"] == pytest.approx(doc["tour"]["length"]) and path["tour_metric"] == "euclidean"
    s = bpy.context.scene.scan_planner
    assert s.tour_summary.startswith(f"euclidean {doc['tour']['length']:.4g} m from (0, -0.5, 0.2)")
    # The overlay's view numbers: one per scanner, at its position.
    overlay = module(registered, "panels.overlay")
    numbers = overlay.numbers_to_draw(bpy.context)
    assert [t for _, t in numbers] == [str(v["id"]) for v in doc["views"]]
    np.testing.assert_allclose([tuple(p) for p, _ in numbers], [v["position"] for v in doc["views"]], atol=1e-6)
    s.show_numbers = False
    assert overlay.numbers_to_draw(bpy.context) == []
    s.show_path = False
    assert path.hide_viewport
    # Export Stations writes what --stations wrote; a folder that does not exist is refused, nothing written.
    out = tmp_path / "stations.csv"
    assert bpy.ops.scan_planner.export_stations(filepath=str(out)) == {"FINISHED"}
    assert out.read_text() == text
    with pytest.raises(RuntimeError, match="Could not write .*missing"):
        bpy.ops.scan_planner.export_stations(filepath=str(tmp_path / "missing" / "stations.csv"))
    assert sorted(os.listdir(tmp_path)) == ["stations.csv"]
    # Clear removes the path and its curve.
    assert bpy.ops.scan_planner.clear() == {"FINISHED"}
    assert "Scan Path" not in bpy.data.objects and "Scan Path" not in bpy.data.curves
    assert s.tour_summary == ""


def test_sidebar_plans_a_tour_from_its_start(registered):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.mesh.primitive_monkey_add(size=0.25)
    s = bpy.context.scene.scan_planner
    s.samples, s.candidates = 400, 200
    assert s.order == "tour" and not s.use_start
    s.use_start, s.start = True, (0.0, -0.4, 0.1)
    assert bpy.ops.scan_planner.plan() == {"FINISHED"}
    doc = json.loads(bpy.data.texts["scan_plan.json"].as_string())
    assert doc["tour"]["start"] == pytest.approx([0.0, -0.4, 0.1], abs=1e-7)
    points = np.array([p.co[:3] for p in bpy.data.objects["Scan Path"].data.splines[0].points])
    np.testing.assert_allclose(points, doc["tour"]["path"], atol=1e-6)
    s.order = "coverage"
    bpy.context.view_layer.objects.active = bpy.data.objects["Suzanne"]
    assert bpy.ops.scan_planner.plan() == {"FINISHED"}
    doc = json.loads(bpy.data.texts["scan_plan.json"].as_string())
    assert "tour" not in doc and "Scan Path" not in bpy.data.objects and s.tour_summary == ""
