"""Every bad input of the command line: exit status 2, one line on stderr naming it, nothing written."""

import os

import bpy
import pytest

from conftest import run_cli, write_obj


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("bad")
    (d / "notes.xyz").write_text("1 2 3\n")
    (d / "garbage.obj").write_text("this is not a mesh\n\x00\x01 nonsense\n")
    write_obj(d / "points.obj", [(0, 0, 0), (1, 0, 0), (0, 1, 0)], [])
    write_obj(d / "flat.obj", [(0, 0, 0), (1, 0, 0), (2, 0, 0), (3, 0, 0)], [(0, 1, 2), (1, 2, 3)])
    write_obj(d / "ok.obj", [(0, 0, 0), (0.1, 0, 0), (0, 0.1, 0), (0, 0, 0.1)],
              [(0, 2, 1), (0, 1, 3), (0, 3, 2), (1, 2, 3)])
    (d / "costs3.txt").write_text("1\n2\n3\n")
    bpy.ops.wm.read_factory_settings(use_empty=True)
    cam = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    bpy.context.scene.collection.objects.link(cam)
    bpy.ops.wm.save_as_mainfile(filepath=str(d / "scene.blend"))
    bpy.ops.wm.read_factory_settings(use_empty=True)
    return d


CASES = [
    (["{d}/missing.obj"], "no such file: "),
    (["{d}/notes.xyz"], "unsupported file type '.xyz'"),
    (["{d}/garbage.obj"], "contains no mesh"),
    (["{d}/points.obj"], "mesh 'points' has no faces"),
    (["{d}/flat.obj"], "faces are degenerate (zero area)"),
    (["--samples", "0"], "samples must be a positive whole number, got 0"),
    (["--samples", "-5"], "samples must be a positive whole number, got -5"),
    (["--range", "nan", "1"], "range must be two finite numbers"),
    (["--range", "0.5", "0.2"], "range must satisfy 0 <= MIN < MAX, got 0.5 0.2"),
    (["--fov", "180", "20"], "horizontal field of view must be between 0 and 180 degrees, got 180"),
    (["--registration-threshold", "1.5"], "registration threshold must be in [0, 1], got 1.5"),
    (["--registration-threshold", "-0.1"], "registration threshold must be in [0, 1], got -0.1"),
    (["--scale", "0"], "--scale must be a positive number, got 0"),
    (["--scale", "-2"], "--scale must be a positive number, got -2"),
    (["--scale", "nan"], "--scale must be a positive number, got nan"),
    (["--sensor", "lidar"], "argument --sensor: invalid choice: 'lidar'"),
    (["--preset", "nope"], "unknown sensor preset 'nope'"),
    (["--solver", "magic"], "unknown solver 'magic'"),
    (["--max-incidence", "-5"], "max_incidence must be in (0, 90] degrees, got -5"),
    (["--target-coverage", "0"], "target coverage must be in (0, 1], got 0"),
    (["--samples", "many"], "argument --samples: invalid int value: 'many'"),
    (["{d}/scene.blend", "--object", "Camera"], "object 'Camera' is a camera, not a mesh"),
    (["{d}/scene.blend", "--object", "Nothing"], "has no object named 'Nothing'"),
    (["{d}/scene.blend"], "a .blend target needs --object NAME"),
    (["{d}/ok.obj", "--object", "Nothing"], "no object named 'Nothing'"),
    (["--sensor", "tls", "--fov", "30", "20"], "a tls sensor takes --vertical-fov TOP BOTTOM, not --fov"),
    (["--solver", "best", "--time-limit", "0"], "time limit must be a positive number of seconds, got 0"),
    (["--view-cost", "given"], "view cost 'given' needs a cost per candidate"),
    (["--view-cost", "given", "--costs", "{d}/costs3.txt"], "3 view costs given for 1000 candidates"),
    (["--view-cost", "distance", "--cost-per-metre", "-1"], "cost per metre must be >= 0, got -1"),
]


@pytest.mark.parametrize("args, message", CASES, ids=[c[1][:40] for c in CASES])
def test_bad_input_exits_2_with_one_line_and_writes_nothing(files, tmp_path, args, message):
    outputs = {"--out": tmp_path / "p.json", "--blend": tmp_path / "p.blend", "--render": tmp_path / "p.png",
               "--dump-matrix": tmp_path / "m.npz"}
    argv = ["plan", *(a.format(d=files) for a in args)]
    for option, path in outputs.items():
        argv += [option, path]
    proc = run_cli(*argv, status=2)
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("scan-planner: error: ")
    assert message in lines[0]
    assert "Traceback" not in proc.stderr
    assert sorted(os.listdir(tmp_path)) == []


@pytest.mark.parametrize("option", ["--out", "--blend", "--render", "--dump-matrix"])
def test_unwritable_output_is_refused_before_work(tmp_path, option):
    target = tmp_path / "no" / "such" / "folder" / "file"
    proc = run_cli("plan", option, target, status=2)
    assert proc.stderr.strip() == f"scan-planner: error: cannot write {option} {target}: folder " \
                                  f"{target.parent} does not exist"


def test_output_that_is_a_directory(tmp_path):
    proc = run_cli("plan", "--out", tmp_path, status=2)
    assert "it is a directory" in proc.stderr
