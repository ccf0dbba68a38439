"""`addon/cli.py verify PLAN.json FINE_MESH` end to end (issue 11): the plan with its verification block, one
point cloud a view, the registration of the scans by ICP (--register), and every bad input (exit 2, one line on
stderr, nothing written)."""

import importlib.util
import json
import os
import re

import jsonschema
import numpy as np
import pytest

from conftest import ROOT, run_cli, torus, write_obj

with open(os.path.join(ROOT, "schema", "view-plan-1.json"), encoding="utf-8") as _fh:
    SCHEMA = jsonschema.Draft202012Validator(json.load(_fh))


def read_ply(path):
    """(property names, vertex records) of a binary little-endian or ASCII vertex PLY."""
    data = open(path, "rb").read()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    header = data[:end].decode("ascii").splitlines()
    assert header[0] == "ply"
    count = next(int(line.split()[2]) for line in header if line.startswith("element vertex"))
    types = {"float": "<f4", "double": "<f8", "int": "<i4"}
    props = [(line.split()[2], types[line.split()[1]]) for line in header if line.startswith("property")]
    if header[1].split()[1] == "ascii":
        rows = [r.split() for r in data[end:].decode("ascii").splitlines()[:count]]
        out = np.zeros(count, dtype=np.dtype(props))
        for k, (name, _) in enumerate(props):
            out[name] = [float(r[k]) for r in rows]
        return [p for p, _ in props], out
    assert header[1] == "format binary_little_endian 1.0"
    out = np.frombuffer(data[end:], dtype=np.dtype(props), count=count)
    assert len(data) == end + count * out.dtype.itemsize
    return [p for p, _ in props], out


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """A torus planned at 300 samples, a finer torus, the same torus in millimetres, elsewhere, ten times as
    large in the same place, a plan without views, one without registration edges."""
    d = tmp_path_factory.mktemp("verify")
    v, f = torus()
    write_obj(d / "torus.obj", v, f)
    write_obj(d / "fine.obj", *torus(n_major=96, n_minor=48))
    write_obj(d / "torus_mm.obj", v * 1000, f)
    write_obj(d / "elsewhere.obj", v + [5.0, 0, 0], f)
    write_obj(d / "big.obj", (v - [0, 0, 0.03]) * 10 + [0, 0, 0.03], f)
    run_cli("plan", d / "torus.obj", "--samples", "300", "--candidates", "150", "--quiet", "--out", d / "plan.json")
    plan = json.loads((d / "plan.json").read_text())
    no_edges = json.loads(json.dumps(plan))
    no_edges["registration"]["edges"] = []
    (d / "no_edges.json").write_text(json.dumps(no_edges))
    plan["views"], plan["registration"]["edges"] = [], []
    (d / "no_views.json").write_text(json.dumps(plan))
    (d / "a_file").write_text("not a folder\n")
    return d


def test_verify_writes_the_plan_with_its_verification_and_the_scans(files, tmp_path):
    out, scans = tmp_path / "v.json", tmp_path / "scans"
    proc = run_cli("verify", files / "plan.json", files / "fine.obj", "--out", out, "--scans", scans, "--quiet")
    plan = json.loads((files / "plan.json").read_text())
    doc = json.loads(out.read_text())
    assert {k: v for k, v in doc.items() if k != "verification"} == plan     # the plan, plus one block
    assert list(SCHEMA.iter_errors(doc)) == []
    block = doc["verification"]
    assert block["fine_faces"] == 2 * 96 * 48
    assert block["fine_source"] == str(files / "fine.obj") and block["scale"] == 1.0
    prog = block["progression"]
    assert [p["view"] for p in prog] == list(range(len(plan["views"])))
    assert [p["estimated"] for p in prog] == [v["coverage_after"] for v in plan["views"]]
    assert all(a["verified"] <= b["verified"] for a, b in zip(prog, prog[1:]))
    assert block["area_fraction_verified"] == prog[-1]["verified"] > 0.9
    assert block["seconds"] > 0 and block["simulation"]["backend"] in ("embree", "bvh")
    unc = block["uncovered"]
    assert unc["area"] == pytest.approx((1 - block["area_fraction_verified"]) * block["fine_area"], rel=1e-6,
                                        abs=1e-12)
    assert sum(r["area"] for r in unc["regions"]) == pytest.approx(unc["area"])
    assert [r["area"] for r in unc["regions"]] == sorted((r["area"] for r in unc["regions"]), reverse=True)
    # one point cloud a view, x y z and its view id, as many points as the view measured
    assert sorted(os.listdir(scans)) == [f"scan_{i:03d}.ply" for i in range(len(prog))]
    for p in prog:
        names, points = read_ply(scans / f"scan_{p['view']:03d}.ply")
        assert names == ["x", "y", "z", "view"]
        assert len(points) == p["points"] > 0
        assert set(points["view"].tolist()) == {p["view"]}
        xyz = np.column_stack([points["x"], points["y"], points["z"]])
        lo, hi = np.array(plan["target"]["bbox_min"]), np.array(plan["target"]["bbox_max"])
        assert np.all(xyz >= lo - 1e-3) and np.all(xyz <= hi + 1e-3)              # world coordinates, on it
    assert sorted(os.listdir(tmp_path)) == ["scans", "v.json"]                    # no temporary file left
    assert "verified" in proc.stdout and "uncovered" in proc.stdout
    # the written plan is a plan: verify it again, and the reader takes it
    run_cli("verify", out, files / "torus.obj", "--out", tmp_path / "again.json", "--quiet", "--stride", "8")
    again = json.loads((tmp_path / "again.json").read_text())["verification"]
    assert again["simulation"]["stride"] == 8 and again["fine_faces"] == 2 * 48 * 24


def test_noise_and_dropout_options_are_reproducible(files, tmp_path):
    runs = []
    for name, seed in (("a", 5), ("b", 5), ("c", 6)):
        run_cli("verify", files / "plan.json", files / "torus.obj", "--out", tmp_path / f"{name}.json", "--quiet",
                "--range-noise", "0.0005", "--dropout", "0.4", "--seed", seed, "--scans", tmp_path / name,
                "--max-rays", "30000")
        runs.append(json.loads((tmp_path / f"{name}.json").read_text())["verification"])
    assert runs[0]["progression"] == runs[1]["progression"]
    assert runs[0]["simulation"]["points"] != runs[2]["simulation"]["points"]
    assert (tmp_path / "a" / "scan_000.ply").read_bytes() == (tmp_path / "b" / "scan_000.ply").read_bytes()
    run_cli("verify", files / "plan.json", files / "torus.obj", "--out", tmp_path / "none.json", "--quiet",
            "--dropout", "1", "--max-rays", "30000")
    none = json.loads((tmp_path / "none.json").read_text())["verification"]
    assert none["area_fraction_verified"] == 0.0 and none["simulation"]["points"] == 0


def test_scale_brings_a_fine_mesh_in_other_units_onto_the_plan(files, tmp_path):
    run_cli("verify", files / "plan.json", files / "torus_mm.obj", "--scale", "0.001", "--out", tmp_path / "v.json",
            "--quiet", "--max-rays", "30000")
    block = json.loads((tmp_path / "v.json").read_text())["verification"]
    assert block["scale"] == 0.001 and block["area_fraction_verified"] > 0.9


def test_register_reports_every_edge_of_the_plan(files, tmp_path):
    out = tmp_path / "v.json"
    proc = run_cli("verify", files / "plan.json", files / "fine.obj", "--out", out, "--quiet", "--register",
                   "--max-rays", "30000", "--perturb-rotation", "3", "--seed", "2")
    plan = json.loads((files / "plan.json").read_text())
    doc = json.loads(out.read_text())
    assert list(SCHEMA.iter_errors(doc)) == []
    reg = doc["verification"]["registration"]
    assert [e["views"] for e in reg["edges"]] == [[a, b] for a, b, _ in plan["registration"]["edges"]]
    assert reg["total"] == len(plan["registration"]["edges"]) > 0
    assert reg["perturbation"] == {"translation": "auto", "rotation_deg": 3.0, "seed": 2,
                                   "rule": reg["perturbation"]["rule"]}
    assert reg["thresholds"] == {"translation": 0.001, "rotation_deg": 0.1, "min_eigenvalue": 0.001}
    assert ("cKDTree" in reg["engine"]) == (importlib.util.find_spec("scipy") is not None)       # else numpy's grid
    assert reg["normals"] == "faces"
    for e in reg["edges"]:
        assert e["overlap_points"] > 0 and e["iterations"] > 0 and 0 < e["start_translation"] <= 0.02
        assert (e["unconstrained"] is None) == (e["min_eigenvalue"] >= 0.001)
        if e["converged"]:
            assert e["translation_error"] <= 0.001 and e["rotation_error_deg"] <= 0.1
        else:
            assert e["unconstrained"] and e["reason"].startswith("ended ")                 # named, and why
            # the 96-segment torus turned onto itself by whole segments (3.75 degrees each) about its axis
            assert e["rotation_error_deg"] / 3.75 == pytest.approx(round(e["rotation_error_deg"] / 3.75), abs=0.02)
    # a torus is a surface of revolution: its overlaps' weak motion is a turn about its axis (the OBJ's z
    # through (0, 0): Blender's y through x = z = 0), or a slide along the circle far from it
    weak = [e for e in reg["edges"] if e["unconstrained"]]
    turns = [e for e in weak if e["unconstrained"].startswith("turns")]
    assert len(turns) > len(weak) / 2
    for e in turns:
        turn = re.fullmatch(r"turns about y through \(([-\d.]+), [-\d.]+, ([-\d.]+)\)", e["unconstrained"])
        assert turn and abs(float(turn[1])) < 2e-3 and abs(float(turn[2])) < 2e-3, e["unconstrained"]
    assert reg["converged"] == sum(e["converged"] for e in reg["edges"]) > reg["total"] / 3
    assert reg["unconstrained"] == len(weak)
    assert reg["unconstrained_scans"] == sorted({plan["views"][v]["name"] for e in weak for v in e["views"]})
    lines = proc.stdout.splitlines()
    line = next(x for x in lines if x.startswith("registration "))
    assert line.startswith(f"registration {reg['converged']}/{reg['total']} edges converged within 1 mm and 0.1° "
                           "from starts 0.2 x the overlap's radius (at most 20 mm) and 3° off")
    assert f"{len(weak)} unconstrained" in line
    for e in reg["edges"]:                    # one line for each edge that failed or leaves a motion free
        a, b = e["views"]
        shown = [x for x in lines if x.startswith(f"  edge {a}-{b} ")]
        assert len(shown) == (0 if e["converged"] and not e["unconstrained"] else 1)
        if shown:
            assert e["reason"] in shown[0] and ("failed" in shown[0]) == (not e["converged"])


def test_register_names_the_edges_of_a_flat_plate_that_slide(tmp_path):
    # a plate: its views' overlaps are flat, free to slide in the plate's plane and turn about its normal
    v = np.array([[x, y, z] for x in (-0.1, 0.1) for y in (-0.1, 0.1) for z in (0.0, 0.004)])
    f = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                  [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
    write_obj(tmp_path / "plate.obj", v, f)
    run_cli("plan", tmp_path / "plate.obj", "--samples", "300", "--candidates", "150", "--quiet",
            "--out", tmp_path / "plan.json")
    proc = run_cli("verify", tmp_path / "plan.json", tmp_path / "plate.obj", "--out", tmp_path / "v.json",
                   "--quiet", "--register", "--max-rays", "20000", "--perturb-translation", "0.003")
    reg = json.loads((tmp_path / "v.json").read_text())["verification"]["registration"]
    assert reg["perturbation"]["translation"] == 0.003 and reg["total"] > 2
    # every overlap is on the plate's top face (the OBJ's z = 0.004: Blender's y = -0.004)
    for e in reg["edges"]:
        free = re.fullmatch(r"slides in the plane normal to y; turns about y through \([-\d.]+, ([-\d.]+), [-\d.]+\)",
                            e["unconstrained"])
        assert free and float(free[1]) == pytest.approx(-0.004, abs=1e-4), e["unconstrained"]
        assert e["min_eigenvalue"] < 1e-9
    flat = reg["edges"]
    names = {v["name"] for v in json.loads((tmp_path / "plan.json").read_text())["views"]}
    assert set(reg["unconstrained_scans"]) <= names and reg["unconstrained"] == sum(
        bool(e["unconstrained"]) for e in reg["edges"]) > 0
    for e in flat:
        a, b = e["views"]
        assert f"  edge {a}-{b} " in proc.stdout and e["reason"] in proc.stdout


BAD = [
    (["{d}/no_edges.json", "{d}/torus.obj", "--register"],
     "has no registration edges: nothing to register (--register)"),
    (["{d}/plan.json", "{d}/torus.obj", "--perturb-rotation", "3"], "--perturb-rotation needs --register"),
    (["{d}/plan.json", "{d}/torus.obj", "--register", "--perturb-translation", "far"],
     "--perturb-translation must be a number >= 0 (metres) or auto, got far"),
    (["{d}/plan.json", "{d}/torus.obj", "--register", "--perturb-rotation", "100"],
     "--perturb-rotation must be a number of degrees in [0, 90], got 100"),
    (["{d}/plan.json", "{d}/elsewhere.obj"], "the fine mesh does not overlap the plan's target"),
    (["{d}/plan.json", "{d}/torus_mm.obj"], "the fine mesh does not overlap the plan's target"),
    (["{d}/plan.json", "{d}/big.obj"], "the fine mesh is 10 times the size of the plan's target"),
    (["{d}/no_views.json", "{d}/torus.obj"], "has no views: nothing to verify"),
    (["{d}/plan.json", "{d}/missing.obj"], "no such file: "),
    (["{d}/missing.json", "{d}/torus.obj"], "no such plan file: "),
    (["{d}/plan.json", "{d}/torus.obj", "--dropout", "2"], "--dropout must be a probability in [0, 1], got 2"),
    (["{d}/plan.json", "{d}/torus.obj", "--range-noise", "-1"], "--range-noise must be a number >= 0"),
    (["{d}/plan.json", "{d}/torus.obj", "--stride", "0"], "--stride must be a whole number >= 1 or auto, got 0"),
    (["{d}/plan.json", "{d}/torus.obj", "--scale", "0"], "--scale must be a positive number, got 0"),
]


@pytest.mark.parametrize("args, message", BAD, ids=[b[1][:40] for b in BAD])
def test_bad_input_exits_2_with_one_line_and_writes_nothing(files, tmp_path, args, message):
    before = sorted(os.listdir(files))
    proc = run_cli("verify", *(a.format(d=files) for a in args), "--out", tmp_path / "v.json",
                   "--scans", tmp_path / "scans", status=2)
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("scan-planner: error: ") and message in lines[0]
    assert "Traceback" not in proc.stderr
    assert os.listdir(tmp_path) == [] and sorted(os.listdir(files)) == before


def test_a_mesh_elsewhere_names_both_boxes(files, tmp_path):
    proc = run_cli("verify", files / "plan.json", files / "elsewhere.obj", "--out", tmp_path / "v.json", status=2)
    plan = json.loads((files / "plan.json").read_text())
    line = proc.stderr.strip()
    lo, hi = plan["target"]["bbox_min"], plan["target"]["bbox_max"]
    box = "[" + ", ".join(f"{x:.4g}" for x in lo) + "]..[" + ", ".join(f"{x:.4g}" for x in hi) + "]"
    assert f"plan target box {box} m" in line
    assert "fine mesh box [4.9" in line


@pytest.mark.parametrize("where, message", [("{d}/a_file", "it is not a folder"),
                                            ("{t}/no/such/scans", "does not exist")])
def test_a_scans_folder_that_cannot_be_written_is_refused_before_work(files, tmp_path, where, message):
    scans = where.format(d=files, t=tmp_path)
    proc = run_cli("verify", files / "plan.json", files / "torus.obj", "--out", tmp_path / "v.json",
                   "--scans", scans, status=2)
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"scan-planner: error: cannot write --scans {scans}: ")
    assert message in lines[0]
    assert os.listdir(tmp_path) == []
    assert (files / "a_file").read_text() == "not a folder\n"
