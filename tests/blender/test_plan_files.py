"""Plan files in Blender (issue 13): every plan the CLI and the operators write matches schema/view-plan-1.json,
and Import Plan, fed generated and mutated files (tests/plan_mutations.py, driven by Hypothesis), either builds
a scene whose transforms are finite and whose graph joins existing views, or refuses with a report and leaves
the scene as it was: never a traceback, never a crash."""

import json
import os
import re

import bpy
import jsonschema
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis.configuration import set_hypothesis_home_dir
from hypothesis import strategies as st

from conftest import ROOT, module, run_cli, torus, write_obj
from plan_mutations import HypothesisSource, encode, first_views, make_case
from scene_checks import scene_problem, snapshot

# Hypothesis keeps its files in tests/ (as pytest does), never in the extension folder that `make extension` zips.
set_hypothesis_home_dir(os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), ".hypothesis"))
with open(os.path.join(ROOT, "schema", "view-plan-1.json"), encoding="utf-8") as _fh:
    SCHEMA = jsonschema.Draft202012Validator(json.load(_fh))


def import_file(path):
    """('ok', None) or ('refused', message) of Import Plan; a traceback inside it fails the test."""
    try:
        assert bpy.ops.scan_planner.import_plan(filepath=str(path)) == {"FINISHED"}
        return "ok", None
    except RuntimeError as exc:
        message = str(exc)
        assert "Traceback" not in message and message.startswith("Error: "), message
        return "refused", message[len("Error: "):].strip()


@pytest.fixture(scope="module")
def exported(registered, tmp_path_factory):
    """A real plan of Suzanne, planned and exported by the operators."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.mesh.primitive_monkey_add(size=0.25)
    s = bpy.context.scene.scan_planner
    s.samples, s.candidates = 400, 200
    assert bpy.ops.scan_planner.plan() == {"FINISHED"}
    path = tmp_path_factory.mktemp("exported") / "plan.json"
    assert bpy.ops.scan_planner.export_plan(filepath=str(path)) == {"FINISHED"}
    return json.loads(path.read_text())


def test_exported_plan_matches_the_schema(exported):
    SCHEMA.validate(exported)
    assert exported["views"] and exported["registration"]["edges"]


@pytest.fixture(scope="module")
def cli_plans(ext, tmp_path_factory):
    """Plans as the command line writes them: one run as a user runs it, the others through its main()."""
    out = tmp_path_factory.mktemp("cli")
    v, f = torus()
    write_obj(out / "torus.obj", v, f)
    run_cli("plan", "--scale", "0.1", "--samples", "300", "--candidates", "150", "--quiet", "--out", out / "cli.json")
    commands = module(ext, "addon.commands")
    runs = {"tls": [out / "torus.obj", "--sensor", "tls", "--candidates", "40"],
            "camera": [out / "torus.obj", "--sensor", "camera", "--range", "0.15", "0.6", "--solver", "greedy"],
            "best": ["--scale", "0.1", "--solver", "best", "--time-limit", "1"],
            "distance": ["--scale", "0.1", "--view-cost", "distance", "--home", "0", "0", "1"],
            "nothing": ["--scale", "10", "--candidates", "60"]}
    for name, args in runs.items():
        bpy.ops.wm.read_factory_settings(use_empty=True)
        assert commands.main(["plan", *map(str, args), "--samples", "300", "--candidates", "150", "--quiet",
                              "--out", str(out / f"{name}.json")]) == 0
    bpy.ops.wm.read_factory_settings(use_empty=True)
    return {name: json.loads((out / f"{name}.json").read_text()) for name in ["cli", *runs]}


@pytest.mark.parametrize("name", ["cli", "tls", "camera", "best", "distance", "nothing"])
def test_cli_plans_match_the_schema(cli_plans, name):
    doc = cli_plans[name]
    SCHEMA.validate(doc)
    if name == "nothing":
        assert doc["views"] == []
    if name == "tls":
        assert doc["sensor"]["type"] == "tls" and doc["views"]


def _mutated(doc, change):
    doc = json.loads(json.dumps(doc))
    change(doc)
    return doc


ISSUE_FILES = [
    (lambda d: d["registration"].update(edges=[[0, 1000000, 0.5]]),
     r"registration.edges\[0\]\[1\]: view 1000000 does not exist \(\d+ views\)"),
    (lambda d: d["registration"]["edges"][0].__setitem__(2, float("nan")), "must be a finite number, got NaN"),
    (lambda d: d["views"][0].update(direction=[0, 0, 0]), r"views\[0\].direction: must be a unit vector"),
    (lambda d: d["views"][1].update(up=d["views"][1]["direction"]), "is parallel to the direction"),
    (lambda d: d["views"][3].update(registers_with=[999]), "view 999 is not an earlier view"),
    (lambda d: d["sensor"].update(fov=[400, 20]), r"sensor.fov\[0\]: must be in \(0, 180\), got 400"),
    (lambda d: d["sensor"].update(range=[0.5, 0.2]), "range must satisfy 0 <= MIN < MAX"),
    (lambda d: d["target"]["bbox_min"].__setitem__(0, "x"), "target.bbox_min must be three finite numbers"),
    (lambda d: d.update(diagnostics=3), "block 'diagnostics' must be an object"),
    (lambda d: d["solver"]["view_cost"].update(mode=[1]), "solver.view_cost.mode: must be a string"),
    (lambda d: d["views"][2].update(new_points=2 ** 40), r"views\[2\].new_points: must be in"),
    (lambda d: d["target"].update(name="\ud800"), "target.name: is not Unicode text"),
    (lambda d: d.update(version=2), "view plan version 2 is newer"),
]


@pytest.mark.parametrize("change, message", ISSUE_FILES, ids=[m[:40] for _, m in ISSUE_FILES])
def test_damaged_files_are_refused_and_change_nothing(exported, tmp_path, change, message):
    path = tmp_path / "plan.json"
    path.write_bytes(encode(_mutated(exported, change)))
    before = snapshot()
    verdict, report = import_file(path)
    assert verdict == "refused"
    assert re.search(message, report), report
    assert snapshot() == before


def test_a_good_file_imports_after_a_refusal(exported, tmp_path):
    path = tmp_path / "plan.json"
    path.write_bytes(encode(exported))
    assert import_file(path) == ("ok", None)
    assert scene_problem(exported) == ""


@pytest.fixture(scope="module")
def bases(exported):
    return [first_views(json.loads(json.dumps(exported)), 10), exported]


@pytest.fixture(scope="module")
def case_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("fuzz")


@settings(max_examples=100, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(data=st.data())
def test_import_plan_builds_a_sound_scene_or_refuses_with_a_report(bases, case_dir, data):
    case = make_case(HypothesisSource(data), bases)
    path = case_dir / "plan.json"
    path.write_bytes(case.data)
    before = snapshot()
    verdict, report = import_file(path)
    event(verdict)
    if verdict == "ok":
        assert scene_problem(json.loads(case.data.decode("utf-8-sig"))) == ""
    else:
        assert "\n" not in report and report, report
        assert snapshot() == before
