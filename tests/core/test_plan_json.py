"""The view-plan JSON v1: contents recomputed from the run, round trip, and every refusal."""

import copy
import json
import os

import numpy as np
import pytest

from core.errors import PlanFormatError, PlanInputError
from core.mesh import TargetMesh
from core.pipeline import PlanSettings, plan_scan
from core.plan import REQUIRED, PlanRuleError, load_document, save_document, validate_document
from core.raycast import NumpyRayCaster
from core.registration import is_connected
from core.sensors import preset
from helpers import box, merge


@pytest.fixture(scope="module")
def run():
    # Two blocks, one on the other: every face is seen with overlap by views that see its neighbours.
    mesh = TargetMesh.from_arrays(*merge(box((-0.05, -0.05, 0.0), (0.05, 0.05, 0.06)),
                                         box((-0.02, -0.02, 0.06), (0.03, 0.02, 0.1))), name="blocks")
    settings = PlanSettings(sensor=preset("desktop-triangulation"), samples=300, candidates=150, seed=1)
    seen = []
    result = plan_scan(mesh, settings, NumpyRayCaster(mesh.vertices, mesh.faces),
                       progress=lambda f, t: seen.append((f, t)))
    return result, seen


def test_document_agrees_with_the_matrix(run):
    result, _ = run
    doc = result.document
    m, w = result.matrix, result.samples.weights
    covered = np.zeros(m.n_rows, bool)
    for k, view in enumerate(doc["views"]):
        assert view["id"] == k and view["name"] == f"Scan_{k:03d}"
        j = view["candidate"]
        np.testing.assert_allclose(view["position"], result.candidates.position[j])
        new = ~covered[m.column(j)]
        assert view["new_points"] == int(new.sum())
        covered[m.column(j)] = True
        assert view["coverage_after"] == pytest.approx(w[covered].sum() / w.sum())
    cov = doc["coverage"]
    assert cov["points_covered"] == covered.sum()
    assert cov["area_fraction_covered"] == pytest.approx(w[covered].sum() / w.sum())
    assert cov["area_fraction_coverable"] == pytest.approx(w[m.coverable()].sum() / w.sum())
    # registration recomputed from the columns
    m_s = m.column_counts().max()
    assert doc["solver"]["normalizer"] == m_s
    sel = [v["candidate"] for v in doc["views"]]
    expected = []
    for a in range(len(sel)):
        for b in range(a + 1, len(sel)):
            sig = len(np.intersect1d(m.column(sel[a]), m.column(sel[b]))) / m_s
            if sig >= 0.2:
                expected.append([a, b, pytest.approx(sig)])
    assert doc["registration"]["edges"] == expected
    assert doc["registration"]["connected"] == is_connected(len(sel), expected)
    for view in doc["views"]:
        assert view["registers_with"] == sorted(a for a, b, _ in expected if b == view["id"])
    assert doc["registration"]["connected"]
    assert cov["area_fraction_covered"] == pytest.approx(cov["area_fraction_coverable"])


def test_progress_is_monotone_and_reaches_one(run):
    _, seen = run
    fractions = [f for f, _ in seen]
    assert fractions == sorted(fractions) and fractions[-1] == 1.0
    assert {t.split(":")[0] for _, t in seen} >= {"sampling", "candidates", "measurability", "covering"}


def test_same_seed_same_plan(run):
    result, _ = run
    again = plan_scan(result.mesh, PlanSettings(sensor=preset("desktop-triangulation"), samples=300,
                                                candidates=150, seed=1),
                      NumpyRayCaster(result.mesh.vertices, result.mesh.faces))
    a, b = result.document, again.document
    assert a["views"] == b["views"] and a["registration"] == b["registration"]


def test_round_trip(run, tmp_path):
    doc = run[0].document
    path = tmp_path / "plan.json"
    save_document(doc, path)
    back = load_document(path)
    assert back == json.loads(json.dumps(doc))
    assert back["format"] == "scan-planner/view-plan" and back["version"] == 1 and back["units"] == "m"


def test_unknown_keys_are_ignored(run):
    doc = copy.deepcopy(run[0].document)
    doc["from_the_future"] = {"x": 1}
    doc["views"][0]["colour"] = "red"
    validate_document(doc)


@pytest.mark.parametrize("mutate, message", [
    (lambda d: d.update(format="something/else"), "not a view plan: format is 'something/else'"),
    (lambda d: d.update(version=2), "view plan version 2 is newer than this Scan Planner reads"),
    (lambda d: d.update(version="1"), "view plan version must be a whole number"),
    (lambda d: d.pop("views"), "view plan is missing the key 'views'"),
    (lambda d: d["coverage"].pop("points_covered"), "missing the key 'coverage.points_covered'"),
    (lambda d: d["views"][0].pop("position"), r"missing the key 'views\[0\].position'"),
    (lambda d: d["views"][0].update(up=[0, "x", 1]), r"views\[0\].up must be three finite numbers"),
    (lambda d: d.update(sensor=[1, 2]), "view plan block 'sensor' must be an object"),
])
def test_refusals_name_the_problem(run, mutate, message):
    doc = copy.deepcopy(run[0].document)
    mutate(doc)
    with pytest.raises(PlanFormatError, match=message):
        validate_document(doc)


def test_every_required_key_is_checked(run):
    for block, keys in REQUIRED.items():
        for key in keys:
            doc = copy.deepcopy(run[0].document)
            (doc if block == "" else doc[block]).pop(key)
            with pytest.raises(PlanFormatError, match="missing the key"):
                validate_document(doc)


def test_malformed_and_missing_files(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text('{"format": "scan-planner/view-plan", "version": 1,\n  oops')
    with pytest.raises(PlanFormatError, match="is not valid JSON \\(line 2"):
        load_document(bad)
    with pytest.raises(PlanInputError, match="no such plan file"):
        load_document(tmp_path / "missing.json")
    top = tmp_path / "list.json"
    top.write_text("[1, 2]")
    with pytest.raises(PlanFormatError, match="top level must be an object"):
        load_document(top)


def test_saved_plan_has_ordinary_file_permissions(run, tmp_path):
    import os
    import stat
    path = tmp_path / "plan.json"
    save_document(run[0].document, path)
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o666 & ~umask
    assert sorted(p.name for p in tmp_path.iterdir()) == ["plan.json"]     # no temporary file left


def test_timing_holds_seconds_only(run):
    timing = run[0].document["timing"]
    assert set(timing) == {"total", "sampling", "candidates", "measurability", "connecting", "covering", "tour"}
    assert all(isinstance(v, float) and v >= 0 for v in timing.values())
    assert run[0].document["diagnostics"]["backend"] == "numpy"


# --- Checked completely (issue 13): each refusal names the key path and the value -------------------------------

def _edges(d, edges):
    d["registration"]["edges"] = edges


def _nested(depth):
    value = []
    for _ in range(depth):
        value = [value]
    return value


ISSUE_CASES = [
    # (mutation, message, rule): rule=True when only the reader can state it (PlanRuleError), not the schema
    (lambda d: _edges(d, [[0, 1000000, 0.5]]), r"registration.edges\[0\]\[1\]: view 1000000 does not exist "
                                               r"\(\d+ views\)", True),
    (lambda d: _edges(d, [[0, 1, float("nan")]]), r"registration.edges\[0\]\[2\]: must be a finite number, got NaN",
     True),
    (lambda d: _edges(d, [[1, 0, 0.5]]), r"registration.edges\[0\]: \[1, 0, ...\] must name the lower view id first",
     True),
    (lambda d: _edges(d, [[0, 1, 0.5], [0, 1, 0.5]]), r"registration.edges\[1\]: the pair 0, 1 is listed twice", True),
    (lambda d: _edges(d, [[0, 1, 1.5]]), r"registration.edges\[0\]\[2\]: must be in \[0, 1\], got 1.5", False),
    (lambda d: _edges(d, [[0, -1, 0.5]]), r"registration.edges\[0\]\[1\]: must be in \[0, 2147483647\], got -1", False),
    (lambda d: _edges(d, [[0, 1]]), r"registration.edges\[0\] must be \[a, b, sigma\], got \[0, 1\]", False),
    (lambda d: d["views"][0].update(direction=[0, 0, 0]), r"views\[0\].direction: must be a unit vector, got "
                                                          r"\[0, 0, 0\] \(length 0\)", True),
    (lambda d: d["views"][1].update(up=d["views"][1]["direction"]), r"views\[1\].up: .* is parallel to the direction",
     True),
    (lambda d: d["views"][1].update(up=[-c for c in d["views"][1]["direction"]]), "is parallel to the direction", True),
    (lambda d: d["views"][2].update(registers_with=[999]), r"views\[2\].registers_with\[0\]: view 999 is not an "
                                                           r"earlier view", True),
    (lambda d: d["views"][2].update(registers_with=[2]), r"view 2 is not an earlier view", True),
    (lambda d: d["views"][2].update(registers_with=[0, 0]), r"views\[2\].registers_with\[1\]: view 0 is listed twice",
     False),
    (lambda d: d["views"][1].update(id=5), r"views\[1\].id: must be 1 .*, got 5", True),
    (lambda d: d["views"][1].update(candidate=10 ** 6), r"views\[1\].candidate: candidate 1000000 does not exist "
                                                        r"\(150 candidates\)", True),
    (lambda d: d["views"][1].update(candidate=-1), r"views\[1\].candidate: must be in \[0, 2147483647\], got -1",
     False),
    (lambda d: d["views"][1].update(new_points=2 ** 31), r"views\[1\].new_points: must be in \[0, 2147483647\]",
     False),
    (lambda d: d["views"][1].update(coverage_after=1.01), r"views\[1\].coverage_after: must be in \[0, 1\], got 1.01",
     False),
    (lambda d: d["views"][1].update(position=[0, 0, 1e12]), r"views\[1\].position\[2\]: must be in \[-1e\+09, 1e\+09\]",
     False),
    (lambda d: d["sensor"].update(fov=[400, 22]), r"sensor.fov\[0\]: must be in \(0, 180\), got 400", False),
    (lambda d: d["sensor"].update(range=[0.35, 0.15]), "sensor: range must satisfy 0 <= MIN < MAX, got 0.35 0.15",
     True),
    (lambda d: d["sensor"].update(standoff=2.0), "sensor: standoff 2 must lie within the range", True),
    (lambda d: d["sensor"].update(baseline=None), r"sensor.baseline: must be a number, got null", False),
    (lambda d: d["sensor"].update(type="tls"), "missing the key 'sensor.vertical_fov' \\(a tls sensor needs it\\)",
     False),
    (lambda d: d["sensor"].update(type="lidar"), "sensor.type: must be one of triangulation, tls, camera", False),
    (lambda d: d["target"]["bbox_min"].__setitem__(1, "x"), r"target.bbox_min must be three finite numbers, got "
                                                            r"\[.*, \"x\", .*\]", False),
    (lambda d: d.update(diagnostics=5), "block 'diagnostics' must be an object, got 5", False),
    (lambda d: d["diagnostics"].update(measurability=[1]), "diagnostics.measurability: must be an object", False),
    (lambda d: d["solver"]["view_cost"].update(mode=5), "solver.view_cost.mode: must be a string, got 5", False),
    (lambda d: d["solver"]["view_cost"].update(mode="free"), "solver.view_cost.mode: must be one of unit, distance",
     False),
    (lambda d: d["solver"].update(view_cost="unit"), r"solver.view_cost: must be an object, got \"unit\"", False),
    (lambda d: d["coverage"].update(area_fraction_covered=-0.5), "coverage.area_fraction_covered: must be in", False),
    (lambda d: d["coverage"].update(points=True), "coverage.points: must be a whole number, got true", False),
    (lambda d: d["timing"].update(total=float("inf")), "timing.total: must be a finite number, got Infinity", True),
    (lambda d: d.update(units="mm"), r"units: must be \"m\" \(metres\), got \"mm\"", False),
    (lambda d: d.update(extra=_nested(70)), "extra.*nested more than 64 deep", True),
    (lambda d: d["target"].update(name="\ud800"), "target.name: is not Unicode text", True),
]


@pytest.mark.parametrize("mutate, message, rule", ISSUE_CASES, ids=[c[1][:50] for c in ISSUE_CASES])
def test_every_part_is_checked_and_named(run, mutate, message, rule):
    doc = copy.deepcopy(run[0].document)
    mutate(doc)
    with pytest.raises(PlanFormatError, match=message) as info:
        validate_document(doc)
    assert isinstance(info.value, PlanRuleError) == rule, type(info.value)
    assert "\n" not in str(info.value)


def test_optional_keys_stay_optional_and_whole_floats_are_whole(run):
    doc = copy.deepcopy(run[0].document)
    for key in ("bridge", "cost"):
        for view in doc["views"]:
            view.pop(key)
    for key in ("seconds", "optimal", "lower_bound", "cost", "time_limit", "view_cost", "target_met", "message"):
        doc["solver"].pop(key)
    for key in ("source", "degenerate_faces_dropped"):
        doc["target"].pop(key)
    for key in ("min_density", "standoff", "preset"):
        doc["sensor"].pop(key)
    doc.pop("diagnostics")
    doc["generator"].pop("blender")
    doc["candidates"].pop("layout")
    doc["timing"] = {"total": 1.0}
    doc["views"][1]["id"] = 1.0
    doc["registration"]["edges"][0][1] = float(doc["registration"]["edges"][0][1])
    assert validate_document(doc) is doc
    assert type(doc["views"][1]["id"]) is int and type(doc["registration"]["edges"][0][1]) is int
    schema_validator().validate(doc)


def test_a_huge_array_is_refused_without_spelling_it_out(run):
    doc = copy.deepcopy(run[0].document)
    doc["views"][0]["position"] = [0.5] * 1_000_000
    with pytest.raises(PlanFormatError) as info:
        validate_document(doc)
    assert "(1000000 items)" in str(info.value) and len(str(info.value)) < 200


@pytest.mark.parametrize("content, message", [
    (b"\xef\xbb\xbf" + b"[]", "top level must be an object"),                    # a byte-order mark is allowed
    (b"[" * 100_000 + b"]" * 100_000, "nested too deeply"),
    (b'{"format": "scan-planner/view-plan", "version": 1' + b"0" * 5000 + b"}", "a number with thousands of digits"),
    (b'{"a": "\xff"}', "is not a UTF-8 text file"),
])
def test_broken_files_are_refused(tmp_path, content, message):
    path = tmp_path / "plan.json"
    path.write_bytes(content)
    with pytest.raises(PlanFormatError, match=message):
        load_document(path)


def test_a_folder_is_not_a_plan(tmp_path):
    with pytest.raises(PlanInputError, match="is not a plan file"):
        load_document(tmp_path)


# --- Every plan the planner writes matches schema/view-plan-1.json ------------------------------------------------

def schema_validator():
    jsonschema = pytest.importorskip("jsonschema")      # a test-only package (requirements.txt)
    with open(os.path.join(os.path.dirname(__file__), "..", "..", "schema", "view-plan-1.json")) as fh:
        schema = json.load(fh)
    jsonschema.Draft202012Validator.check_schema(schema)
    return jsonschema.Draft202012Validator(schema)


@pytest.fixture(scope="module")
def written(run):
    """Plans of each sensor, solver kind and view cost, and one that covers nothing, as save_document writes."""
    mesh = run[0].mesh
    caster = NumpyRayCaster(mesh.vertices, mesh.faces)
    big = TargetMesh.from_arrays(mesh.vertices * 20, mesh.faces, name="big")
    huge = TargetMesh.from_arrays(mesh.vertices * 200, mesh.faces, name="huge")      # 20 m: out of range
    runs = {"triangulation": run[0].document}
    for name, m, settings in [
        ("tls", big, PlanSettings(sensor=preset("phase-shift-tls"), samples=200, candidates=40)),
        ("camera", mesh, PlanSettings(sensor=preset("dslr-24mp").with_overrides(range=(0.1, 0.5)), samples=200,
                                      candidates=80, solver="greedy")),
        ("best", mesh, PlanSettings(sensor=preset("desktop-triangulation"), samples=150, candidates=60,
                                    solver="best", time_limit=1.0)),
        ("distance", mesh, PlanSettings(sensor=preset("desktop-triangulation"), samples=150, candidates=60,
                                        view_cost="distance", home=(0, 0, 1), cost_per_metre=2.0)),
        ("given", mesh, PlanSettings(sensor=preset("robot-line-scanner"), samples=150, candidates=60,
                                     view_cost="given", costs=np.linspace(1, 2, 60))),
        ("nothing", huge, PlanSettings(sensor=preset("desktop-triangulation"), samples=100, candidates=30)),
    ]:
        runs[name] = plan_scan(m, settings, caster if m is mesh else NumpyRayCaster(m.vertices, m.faces)).document
    return runs


@pytest.mark.parametrize("name", ["triangulation", "tls", "camera", "best", "distance", "given", "nothing"])
def test_written_plans_match_the_schema(written, tmp_path, name):
    doc = written[name]
    path = tmp_path / "plan.json"
    save_document(doc, path)
    on_disk = json.loads(path.read_text())
    schema_validator().validate(on_disk)
    assert load_document(path) == on_disk
    if name == "nothing":
        assert on_disk["views"] == [] and on_disk["registration"]["edges"] == []
    if name == "best":
        assert on_disk["solver"]["lower_bound"] is not None
    if name == "distance":
        assert on_disk["solver"]["view_cost"]["home"] == [0.0, 0.0, 1.0]


def test_the_plan_on_threads_is_the_plan_on_one(monkeypatch):
    """The measurability's view cells on threads (PARALLEL_MIN_PAIRS lowered to this small case): the same
    views, coverage and registration as on one thread, and the diagnostics say how the work was cut."""
    from core import measurability
    mesh = TargetMesh.from_arrays(*merge(box((-0.05, -0.05, 0.0), (0.05, 0.05, 0.06)),
                                         box((-0.02, -0.02, 0.06), (0.03, 0.02, 0.1))), name="blocks")
    settings = PlanSettings(sensor=preset("desktop-triangulation"), samples=300, candidates=150, seed=1)
    caster = NumpyRayCaster(mesh.vertices, mesh.faces)
    one = plan_scan(mesh, settings, caster).document
    monkeypatch.setattr(measurability, "PARALLEL_MIN_PAIRS", 1)
    monkeypatch.setattr(measurability, "cores", lambda: 3)
    threads = plan_scan(mesh, settings, caster).document
    measured = threads["diagnostics"]["measurability"]
    assert measured["workers"] == 3 and measured["view_cells"] == 3 * measurability.CELLS_PER_WORKER
    assert "workers" not in one["diagnostics"]["measurability"]
    assert measured["pairs_measurable"] == one["diagnostics"]["measurability"]["pairs_measurable"]
    for key in ("views", "coverage", "registration"):
        assert threads[key] == one[key]
    drop_time = lambda solver: {k: v for k, v in solver.items() if k != "seconds"}   # noqa: E731
    assert drop_time(threads["solver"]) == drop_time(one["solver"])
