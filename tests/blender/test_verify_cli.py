"""`addon/cli.py verify PLAN.json FINE_MESH` end to end (issue 11): the plan with its verification block, one
point cloud a view, and every bad input (exit 2, one line on stderr, nothing written)."""

import json
import os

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
    large in the same place, a plan without views."""
    d = tmp_path_factory.mktemp("verify")
    v, f = torus()
    write_obj(d / "torus.obj", v, f)
    write_obj(d / "fine.obj", *torus(n_major=96, n_minor=48))
    write_obj(d / "torus_mm.obj", v * 1000, f)
    write_obj(d / "elsewhere.obj", v + [5.0, 0, 0], f)
    write_obj(d / "big.obj", (v - [0, 0, 0.03]) * 10 + [0, 0, 0.03], f)
    run_cli("plan", d / "torus.obj", "--samples", "300", "--candidates", "150", "--quiet", "--out", d / "plan.json")
    plan = json.loads((d / "plan.json").read_text())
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


BAD = [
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
