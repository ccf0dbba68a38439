"""`--solver nbv` from the command line and from the sidebar: a valid plan whose every view after the first
registers with an earlier one, checked against the dumped matrix (sigma recomputed here), the schema and the
planner's own reader."""

import json
import os

import bpy
import jsonschema
import numpy as np
import pytest

from conftest import ROOT, module, run_cli, write_obj
from helpers import box, merge

with open(os.path.join(ROOT, "schema", "view-plan-1.json"), encoding="utf-8") as _fh:
    SCHEMA = jsonschema.Draft202012Validator(json.load(_fh))


def room_obj(path):
    """A room with a pillar (normals into the room), written Y up as Blender's OBJ importer expects."""
    v, f = merge(box((-3, -2, 0), (3, 2, 2.6), inward=True), box((-0.5, -0.5, 0), (0.5, 0.5, 2.0)))
    write_obj(path, np.column_stack([v[:, 0], v[:, 2], -v[:, 1]]) + 0.0, f)


def check_plan(doc, dump, threshold=0.2):
    SCHEMA.validate(doc)
    assert doc["solver"]["method"] == "nbv" and doc["solver"]["target_met"] and doc["solver"]["message"] == ""
    indptr, rows = dump["view_indptr"], dump["view_points"]
    cols = [set(rows[indptr[j]:indptr[j + 1]].tolist()) for j in range(len(indptr) - 1)]
    selected = dump["selected"].tolist()
    assert selected == [v["candidate"] for v in doc["views"]] and len(selected) >= 2
    m_s = max(len(c) for c in cols)
    for i in range(1, len(selected)):
        earlier = [k for k in range(i) if len(cols[selected[i]] & cols[selected[k]]) / m_s >= threshold]
        assert earlier, f"view {i} registers with no earlier view"
        assert doc["views"][i]["registers_with"] == earlier
    w = dump["weights"]
    covered = set().union(*(cols[j] for j in selected))
    coverable = set().union(*cols)
    assert covered == coverable
    assert doc["coverage"]["area_fraction_covered"] == pytest.approx(w[list(covered)].sum() / w.sum())
    assert doc["registration"]["connected"]


@pytest.mark.parametrize("sensor", ["triangulation", "tls"])
def test_cli_nbv_writes_a_valid_plan(tmp_path, ext, sensor):
    args = ["--scale", "0.1", "--samples", "500", "--candidates", "250"]
    if sensor == "tls":
        room_obj(tmp_path / "room.obj")
        args = [tmp_path / "room.obj", "--sensor", "tls", "--samples", "600", "--candidates", "60"]
    proc = run_cli("plan", *args, "--solver", "nbv", "--out", tmp_path / "plan.json",
                   "--dump-matrix", tmp_path / "m.npz", "--quiet")
    doc = json.loads((tmp_path / "plan.json").read_text())
    check_plan(doc, np.load(tmp_path / "m.npz"))
    assert f"{len(doc['views'])} views" in proc.stdout and "(nbv" in proc.stdout
    # The planner's own reader accepts it.
    plan = module(ext, "core.plan")
    assert plan.load_document(str(tmp_path / "plan.json"))["solver"]["method"] == "nbv"
    # Same seed, same plan.
    run_cli("plan", *args, "--solver", "nbv", "--out", tmp_path / "again.json", "--quiet")
    again = json.loads((tmp_path / "again.json").read_text())
    assert [v["candidate"] for v in again["views"]] == [v["candidate"] for v in doc["views"]]


def test_sidebar_lists_nbv_and_plans_with_it(registered):
    props = module(registered, "addon.properties")
    assert "nbv" in [item[0] for item in props.SOLVER_ITEMS]
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.mesh.primitive_monkey_add(size=0.25)
    s = bpy.context.scene.scan_planner
    s.samples, s.candidates, s.solver = 400, 200, "nbv"
    assert bpy.ops.scan_planner.plan() == {"FINISHED"}
    assert len(s.views) >= 2 and s.connected
    assert s.summary.startswith(f"{len(s.views)} views")
