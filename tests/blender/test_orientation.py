"""The same plan whichever way the object lies in the scene, and connecting views, as a Blender user sees them.

A thin-walled bowl (its inside and outside views share nothing but the rim) planned from the sidebar's
operator upright and lying on its side as an OBJ import leaves it, and through the command line from a file.
"""

import json
import math
import subprocess
import sys

import bpy
import numpy as np
import pytest

from conftest import CLI
from helpers import thin_bowl


def bowl_object(rotation=(0.0, 0.0, 0.0)):
    v, f = thin_bowl(rings=5, segments=16)
    me = bpy.data.meshes.new("Bowl")
    me.from_pydata(v.tolist(), [], f.tolist())
    ob = bpy.data.objects.new("Bowl", me)
    bpy.context.scene.collection.objects.link(ob)
    ob.rotation_euler = rotation
    bpy.context.view_layer.objects.active = ob
    ob.select_set(True)
    return ob


@pytest.fixture
def fresh(registered):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    s = bpy.context.scene.scan_planner
    s.samples, s.candidates = 300, 300
    return s


def plan_of(rotation):
    bowl_object(rotation)
    assert bpy.ops.scan_planner.plan() == {"FINISHED"}
    s = bpy.context.scene.scan_planner
    return len(s.views), s.area_covered / s.area_coverable, s.connected, s.connecting_added


def test_the_bowl_on_its_side_plans_like_the_upright_bowl(fresh):
    upright = plan_of((0.0, 0.0, 0.0))
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.context.scene.scan_planner.samples = bpy.context.scene.scan_planner.candidates = 300
    on_side = plan_of((math.pi / 2, 0.0, 0.0))       # what Blender's OBJ import does to a Z-up file
    for views, share, connected, added in (upright, on_side):
        assert share == pytest.approx(1.0) and connected and added > 0
    assert abs(upright[0] - on_side[0]) <= 0.15 * upright[0]


def test_the_results_panel_counts_the_connecting_views(fresh):
    bowl_object()
    s = fresh
    s.connect_candidates = False
    bpy.ops.scan_planner.plan()
    assert s.connecting_added == 0 and s.area_covered < 0.7 * s.area_coverable
    s.connect_candidates = True
    bpy.context.view_layer.objects.active = bpy.data.objects["Bowl"]
    bpy.ops.scan_planner.plan()
    views = [ob for ob in bpy.data.collections["Scan Plan"].objects if ob.name.startswith("Scan_")]
    assert s.connecting_added > 0 and len(views) == len(s.views)
    assert s.area_covered == pytest.approx(s.area_coverable)


def test_command_line_says_how_many_connecting_views_it_added(tmp_path):
    v, f = thin_bowl(rings=5, segments=16)
    path = tmp_path / "bowl.obj"
    path.write_text("".join(f"v {x} {y} {z}\n" for x, y, z in v) + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in f))
    out = tmp_path / "plan.json"
    run = subprocess.run([sys.executable, CLI, "plan", str(path), "--samples", "300", "--candidates", "300",
                          "--out", str(out)], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    doc = json.loads(out.read_text())
    added = doc["candidates"]["connecting"]
    assert added > 0 and doc["diagnostics"]["connecting"]["added"] == added
    assert f"300 + {added} connecting views" in run.stdout
    assert doc["registration"]["connected"]
    assert doc["coverage"]["points_covered"] == doc["coverage"]["points_coverable"]
    assert any(view["candidate"] >= 300 for view in doc["views"])

    off = subprocess.run([sys.executable, CLI, "plan", str(path), "--samples", "300", "--candidates", "300",
                          "--no-connect-candidates", "--out", str(out)], capture_output=True, text=True, timeout=300)
    assert off.returncode == 0, off.stderr
    doc = json.loads(out.read_text())
    assert doc["candidates"]["connecting"] == 0 and "connecting views" not in off.stdout
    assert "target coverage not met" in off.stdout
