"""The command line end to end, as a user runs it: outputs checked against independent recomputation.

Every run's exit status is checked: `run_cli` asserts it (0 unless `status=` says otherwise); the two runs
started here without it (interrupted, and argv as Blender passes it) check theirs.
"""

import json
import math
import struct

import numpy as np
import pytest
import trimesh
from trimesh.ray.ray_pyembree import RayMeshIntersector

from conftest import run_cli, torus, write_obj, write_ply
from reference import reference_matrix


@pytest.fixture(scope="module")
def suzanne(tmp_path_factory):
    out = tmp_path_factory.mktemp("suzanne")
    proc = run_cli("plan", "--scale", "0.1", "--samples", "800", "--candidates", "400", "--seed", "3",
                   "--out", out / "plan.json", "--blend", out / "plan.blend", "--render", out / "plan.png",
                   "--dump-matrix", out / "m.npz", "--quiet")
    return out, proc, json.loads((out / "plan.json").read_text()), np.load(out / "m.npz")


def test_summary_and_outputs(suzanne):
    out, proc, doc, _ = suzanne
    assert "views" in proc.stdout and "registration graph connected at t_r = 0.2" in proc.stdout
    assert doc["target"]["name"] == "Suzanne" and doc["target"]["scale"] == 0.1
    assert doc["sensor"]["type"] == "triangulation" and doc["sensor"]["preset"] == "desktop-triangulation"
    import bpy
    assert doc["generator"]["blender"] == bpy.app.version_string
    with open(out / "plan.png", "rb") as fh:
        head = fh.read(24)
    assert head[:8] == b"\x89PNG\r\n\x1a\n" and struct.unpack(">II", head[16:24]) == (1280, 960)
    assert (out / "plan.blend").stat().st_size > 100_000


def test_suzanne_is_covered_and_registrable(suzanne):
    _, _, doc, _ = suzanne
    cov = doc["coverage"]
    assert cov["area_fraction_covered"] >= 0.99 * cov["area_fraction_coverable"]
    assert cov["area_fraction_coverable"] > 0.85
    assert doc["registration"]["connected"]


def test_dump_reproduces_coverage_sigma_and_edges(suzanne):
    _, _, doc, dump = suzanne
    indptr, rows, w = dump["view_indptr"], dump["view_points"], dump["weights"]
    assert len(indptr) == len(dump["view_position"]) + 1 and len(w) == len(dump["points"])
    cols = [set(rows[indptr[j]:indptr[j + 1]].tolist()) for j in range(len(indptr) - 1)]
    selected = dump["selected"].tolist()
    assert selected == [v["candidate"] for v in doc["views"]]
    covered = set().union(*(cols[j] for j in selected))
    coverable = set().union(*cols)
    assert doc["coverage"]["area_fraction_covered"] == pytest.approx(w[list(covered)].sum() / w.sum())
    assert doc["coverage"]["area_fraction_coverable"] == pytest.approx(w[list(coverable)].sum() / w.sum())
    m_s = max(len(c) for c in cols)
    edges = []
    for a in range(len(selected)):
        for b in range(a + 1, len(selected)):
            sigma = len(cols[selected[a]] & cols[selected[b]]) / m_s
            if sigma >= 0.2:
                edges.append([a, b, pytest.approx(sigma)])
    assert doc["registration"]["edges"] == edges
    assert sum(w) == pytest.approx(doc["target"]["area"])


def test_dumped_matrix_matches_the_contract_definitions(suzanne):
    _, _, doc, dump = suzanne
    v, f = dump["mesh_vertices"], dump["mesh_faces"]
    eps = 1e-4 * np.linalg.norm(v[f.ravel()].max(axis=0) - v[f.ravel()].min(axis=0))
    rays = RayMeshIntersector(trimesh.Trimesh(v, f, process=False))

    def first_hit(origins, directions):
        out = np.full(len(origins), np.inf)
        tri, ray, loc = rays.intersects_id(origins, directions, multiple_hits=False, return_locations=True)
        out[ray] = np.linalg.norm(loc - origins[ray], axis=1)
        return out

    expected = reference_matrix(dump["points"], dump["normals"], dump["view_position"], dump["view_direction"],
                                dump["view_up"], doc["sensor"], first_hit, eps)
    got = np.zeros_like(expected)
    indptr, rows = dump["view_indptr"], dump["view_points"]
    for j in range(len(indptr) - 1):
        got[rows[indptr[j]:indptr[j + 1]], j] = True
    agreement = (got == expected).mean()
    assert expected.sum() > 10_000
    assert agreement >= 0.995, agreement


def test_same_seed_same_plan(tmp_path, suzanne):
    _, _, doc, _ = suzanne
    run_cli("plan", "--scale", "0.1", "--samples", "800", "--candidates", "400", "--seed", "3",
            "--out", tmp_path / "again.json", "--quiet")
    again = json.loads((tmp_path / "again.json").read_text())
    for key in ("views", "registration", "coverage", "sampling", "candidates"):
        assert again[key] == doc[key]
    run_cli("plan", "--scale", "0.1", "--samples", "800", "--candidates", "400", "--seed", "4",
            "--out", tmp_path / "other.json", "--quiet")
    assert json.loads((tmp_path / "other.json").read_text())["views"] != doc["views"]


def test_compiled_kernels_give_the_same_plan_and_say_so(tmp_path):
    """From a million pairs on, the measurability's loops run compiled where numba is installed (this tier has it,
    the 4.2 tier not); with SCAN_PLANNER_NO_NUMBA in numpy. The plan is the same, and the report's matrix line
    and the plan's diagnostics say which ran."""
    import importlib.util
    docs, lines = [], []
    for env in ({}, {"SCAN_PLANNER_NO_NUMBA": "1"}):
        out = tmp_path / f"plan{len(docs)}.json"
        proc = run_cli("plan", "--scale", "0.1", "--samples", "1500", "--candidates", "700", "--seed", "2",
                       "--out", out, env=env)
        docs.append(json.loads(out.read_text()))
        lines.append(next(line for line in proc.stdout.splitlines() if line.startswith("matrix ")))
    compiled, plain = docs
    assert compiled["candidates"]["count"] * compiled["coverage"]["points"] >= 1_000_000
    expected = "numba" if importlib.util.find_spec("numba") else "numpy"
    assert [d["diagnostics"]["measurability"]["kernels"] for d in docs] == [expected, "numpy"]
    assert lines[0].endswith(", compiled kernels)") == (expected == "numba") and "compiled" not in lines[1]
    for key in ("views", "registration", "coverage"):
        assert compiled[key] == plain[key], key
    for key in ("pairs_measurable", "rays_cast", "pairs_after_tests"):
        assert compiled["diagnostics"]["measurability"][key] == plain["diagnostics"]["measurability"][key], key


@pytest.fixture(scope="module")
def torus_files(tmp_path_factory):
    d = tmp_path_factory.mktemp("meshes")
    v, f = torus()
    write_obj(d / "torus.obj", v, f)
    write_ply(d / "torus.ply", v, f)
    return d


@pytest.mark.parametrize("fmt, args", [
    ("obj", ["--sensor", "triangulation", "--solver", "greedy"]),
    ("ply", ["--sensor", "camera", "--range", "0.15", "0.6"]),
    ("obj", ["--sensor", "tls", "--candidates", "60"]),
])
def test_plan_a_file_with_each_sensor(torus_files, tmp_path, fmt, args):
    out = tmp_path / "plan.json"
    run_cli("plan", torus_files / f"torus.{fmt}", "--samples", "600", "--candidates", "300", *args,
            "--out", out, "--quiet")
    doc = json.loads(out.read_text())
    assert doc["target"]["name"] == "torus" and doc["target"]["faces"] == 48 * 24 * 2
    assert doc["target"]["area"] == pytest.approx(4 * math.pi ** 2 * 0.06 * 0.025, rel=0.01)
    assert doc["views"] and doc["coverage"]["area_fraction_covered"] > 0
    if "greedy" not in args:
        assert doc["registration"]["connected"]
    sensor = args[args.index("--sensor") + 1]
    assert doc["sensor"]["type"] == sensor
    if sensor == "tls":
        assert doc["candidates"]["method"] == "tripod-grid" and doc["candidates"]["layout"] == "around"


def test_presets_lists_every_preset():
    proc = run_cli("presets")
    for name in ("desktop-triangulation", "robot-line-scanner", "phase-shift-tls", "dslr-24mp"):
        assert name + ":" in proc.stdout
    assert "vertical_fov=[0.0, 30.0]" in proc.stdout


def test_interrupt_exits_130_and_writes_nothing(tmp_path):
    import signal
    import subprocess
    import sys

    from conftest import CLI, ROOT
    out = tmp_path / "plan.json"
    # Large enough that the measurability stage outlasts a loaded machine's delay in reading its line.
    # Ctrl+C as in a terminal: a shell's background job (make test started with &) ignores SIGINT, and Python
    # started with SIGINT ignored keeps ignoring it, so the child gets the default disposition back.
    proc = subprocess.Popen([sys.executable, CLI, "plan", "--scale", "0.1", "--samples", "12000", "--candidates",
                             "12000", "--backend", "bvh", "--out", str(out)], cwd=ROOT, stderr=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    for line in proc.stdout:                 # not a terminal: one line per stage, on stdout
        if "measurability" in line:
            break
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert "measurability" not in err          # stderr holds the one line that says why it stopped
    assert proc.returncode == 130
    assert err.strip().splitlines()[-1] == "scan-planner: interrupted"
    assert not out.exists() and sorted(p.name for p in tmp_path.iterdir()) == []


@pytest.mark.parametrize("solver", ["best", "exact"])
def test_optimal_solvers_report_their_gap(tmp_path, solver):
    out = tmp_path / "plan.json"
    proc = run_cli("plan", "--scale", "0.1", "--samples", "500", "--candidates", "200", "--solver", solver,
                   "--registration-threshold", "0", "--time-limit", "30", "--out", out, "--quiet")
    doc = json.loads(out.read_text())
    s = doc["solver"]
    assert s["method"] == solver and s["lower_bound"] is not None and s["seconds"] > 0
    assert s["cost"] == len(doc["views"]) and s["lower_bound"] <= s["cost"]
    if s["optimal"]:
        assert f"{len(doc['views'])} views, proven optimal" in proc.stdout
    else:
        assert f"{len(doc['views'])} views, at most {s['cost'] - s['lower_bound']:g} more than the optimum" \
            in proc.stdout
    run_cli("plan", "--scale", "0.1", "--samples", "500", "--candidates", "200", "--solver", "greedy",
            "--out", tmp_path / "g.json", "--quiet")
    assert len(doc["views"]) <= len(json.loads((tmp_path / "g.json").read_text())["views"])


def test_distance_costs_are_recorded(tmp_path):
    out = tmp_path / "plan.json"
    run_cli("plan", "--scale", "0.1", "--samples", "400", "--candidates", "150", "--view-cost", "distance",
            "--home", "0", "0", "1", "--cost-per-metre", "2", "--out", out, "--quiet")
    doc = json.loads(out.read_text())
    vc = doc["solver"]["view_cost"]
    assert vc == {"mode": "distance", "cost_per_metre": 2.0, "home": [0.0, 0.0, 1.0]}
    for view in doc["views"]:
        assert view["cost"] == pytest.approx(1 + 2 * math.dist(view["position"], (0, 0, 1)))
    assert doc["solver"]["cost"] == pytest.approx(sum(v["cost"] for v in doc["views"]))


def test_a_target_out_of_the_sensors_range_plans_nothing_and_says_why(tmp_path):
    out = tmp_path / "plan.json"
    proc = run_cli("plan", "--scale", "10", "--samples", "300", "--candidates", "100", "--out", out,
                   "--blend", tmp_path / "p.blend", "--quiet")      # exit 0: uncoverable area is not an error
    doc = json.loads(out.read_text())
    assert doc["views"] == [] and doc["coverage"]["points_coverable"] == 0
    assert not doc["registration"]["connected"]
    assert "hint: only 0.0% of the area is measurable: the target is 37.8 m across and the sensor works at " \
           "0.15-0.35 m" in proc.stdout


def test_arguments_after_double_dash_as_blender_passes_them(tmp_path):
    """`blender --background --python addon/cli.py -- plan ...` runs the file as __main__ with Blender's argv."""
    import subprocess
    import sys

    from conftest import CLI, ROOT
    out = tmp_path / "plan.json"
    code = ("import runpy, sys; script, out = sys.argv[1:3]; "
            "sys.argv = ['blender', '--background', '--python', script, '--', 'plan', "
            "'--scale', '0.1', '--samples', '300', '--candidates', '120', '--quiet', '--out', out]; "
            "runpy.run_path(script, run_name='__main__')")
    proc = subprocess.run([sys.executable, "-c", code, CLI, str(out)], capture_output=True, text=True, cwd=ROOT,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(out.read_text())["sampling"]["count"] == 300
