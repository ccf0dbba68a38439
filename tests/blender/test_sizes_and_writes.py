"""Sizes that do not fit and writes that fail: exit status 2 with one line, nothing written, nothing replaced.

Oversized runs are refused by the estimate (core/budget.py) before any work, under a real address-space
limit (as `ulimit -v 4000000`), so nothing here allocates what it refuses. Failing writes are real too: a
device as the output, a file-size limit (`ulimit -f`) that cuts a file short, a folder removed during the run.
"""

import os
import resource
import stat
import subprocess
import sys
import time

import bpy
import pytest

from conftest import CLI, ROOT, module
from scene_checks import user_visible as snapshot

SMALL = ["--scale", "0.1", "--samples", "300", "--candidates", "100", "--quiet"]
OPTIONS = {"--out": "plan.json", "--blend": "plan.blend", "--render": "plan.png", "--dump-matrix": "matrix.npz"}


def run_limited(args, tmp_path, address_space=None, file_size=None, timeout=120):
    """Run addon/cli.py under real limits; (exit status, stderr, seconds, peak resident bytes of that child)."""
    def limits():
        if address_space is not None:
            resource.setrlimit(resource.RLIMIT_AS, (address_space, resource.RLIM_INFINITY))
        if file_size is not None:
            resource.setrlimit(resource.RLIMIT_FSIZE, (file_size, resource.RLIM_INFINITY))

    err_path = tmp_path.parent / f"{tmp_path.name}.stderr"
    with open(err_path, "w") as err, open(os.devnull, "w") as out:
        t = time.perf_counter()
        proc = subprocess.Popen([sys.executable, CLI, *map(str, args)], cwd=ROOT, stdout=out, stderr=err,
                                preexec_fn=limits)
        try:
            _, status, usage = os.wait4(proc.pid, 0)
        finally:
            proc.returncode = 0             # reaped here: Popen must not wait for it again
        seconds = time.perf_counter() - t
    lines = err_path.read_text().splitlines()         # renders filter Blender's EGL lines (addon/render.py)
    return os.waitstatus_to_exitcode(status), lines, seconds, usage.ru_maxrss * 1024


# -- sizes ---------------------------------------------------------------------------------------------------
OVERSIZED = [["--samples", "30000000"], ["--candidates", "50000000"],
             ["--samples", "2000000", "--candidates", "2000000"]]


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="RLIMIT_AS, wait4's peak RSS: Linux")
@pytest.mark.parametrize("sizes", OVERSIZED, ids=[" ".join(s) for s in OVERSIZED])
def test_oversized_runs_are_refused_at_once_under_an_address_space_limit(tmp_path, sizes):
    outputs = [a for option, name in OPTIONS.items() for a in (option, tmp_path / name)]
    code, lines, seconds, peak = run_limited(["plan", *sizes, "--quiet", *outputs], tmp_path,
                                             address_space=4_000_000 * 1024)
    assert code == 2, lines
    assert len(lines) == 1 and lines[0].startswith("scan-planner: error: about "), lines
    assert " needed, " in lines[0] and " available (address-space limit (ulimit -v))" in lines[0]
    assert ": use at most " in lines[0]
    assert seconds < 5 and peak < 1e9
    assert os.listdir(tmp_path) == []


@pytest.fixture
def suzanne(registered):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.mesh.primitive_monkey_add(size=0.25)
    ob = bpy.context.active_object
    ob.select_set(True)
    return ob


@pytest.fixture
def recorded(registered):
    """scan_planner.plan registered again so that the test sees what execute() returned."""
    base = module(registered, "operators.plan").SCANPLANNER_OT_plan_scan
    returned = []

    class SCANPLANNER_OT_plan_scan_recorded(base):
        def execute(self, context):
            returned.append(super().execute(context))
            return returned[-1]

    bpy.utils.unregister_class(base)
    bpy.utils.register_class(SCANPLANNER_OT_plan_scan_recorded)
    yield returned
    bpy.utils.unregister_class(SCANPLANNER_OT_plan_scan_recorded)
    bpy.utils.register_class(base)


def vm_size():
    with open("/proc/self/status") as fh:
        return next(int(line.split()[1]) * 1024 for line in fh if line.startswith("VmSize:"))


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="RLIMIT_AS and /proc/self/status: Linux")
def test_the_plan_operator_refuses_oversized_settings_and_changes_nothing(suzanne, recorded):
    s = bpy.context.scene.scan_planner
    s.samples, s.candidates = 200_000, 100_000             # the sidebar's largest
    before = snapshot()
    soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    resource.setrlimit(resource.RLIMIT_AS, (vm_size() + 1_500_000_000, hard))   # 1.5 GB to spare
    try:
        t = time.perf_counter()
        # The headroom is read in the operator, after its worker thread's first allocations (a new malloc arena
        # reserves address space): 1.2-1.5 GB of the 1.5 given, by what the process did before.
        with pytest.raises(RuntimeError, match=r"about [\d.,]+ GB needed, 1\.[2-5] GB available "
                                               r"\(address-space limit \(ulimit -v\)\): use at most "):
            bpy.ops.scan_planner.plan()
        seconds = time.perf_counter() - t
    finally:
        resource.setrlimit(resource.RLIMIT_AS, (soft, hard))
    assert recorded == [{"CANCELLED"}]
    assert seconds < 1
    assert snapshot() == before and "Scan Plan" not in bpy.data.collections
    assert len(s.views) == 0 and s.summary == ""


# -- writes ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("device", ["/dev/full", "/dev/null"])
@pytest.mark.parametrize("option", list(OPTIONS))
def test_a_device_as_output_is_refused_and_left_alone(tmp_path, option, device):
    if not os.path.exists(device):
        pytest.skip(f"no {device}")
    before = os.stat(device)
    code, lines, _, _ = run_limited(["plan", *SMALL, option, device, "--out" if option != "--out" else "--blend",
                                     tmp_path / "other"], tmp_path)
    assert code == 2
    assert lines == [f"scan-planner: error: cannot write {option} {device}: it is a character device, "
                     f"not a regular file"]
    after = os.stat(device)
    assert stat.S_ISCHR(after.st_mode) and after.st_rdev == before.st_rdev and after.st_ino == before.st_ino
    assert os.listdir(tmp_path) == []


def test_a_named_pipe_as_output_is_refused(tmp_path):
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    code, lines, _, _ = run_limited(["plan", *SMALL, "--dump-matrix", fifo], tmp_path)
    assert code == 2 and lines == [f"scan-planner: error: cannot write --dump-matrix {fifo}: it is a named pipe, "
                                   f"not a regular file"]
    assert stat.S_ISFIFO(os.stat(fifo).st_mode) and os.listdir(tmp_path) == ["pipe"]


def test_the_same_file_twice_is_refused(tmp_path):
    code, lines, _, _ = run_limited(["plan", *SMALL, "--out", tmp_path / "a", "--dump-matrix", tmp_path / "a"],
                                    tmp_path)
    assert code == 2 and lines == [f"scan-planner: error: cannot write --dump-matrix {tmp_path / 'a'}: it is the "
                                   f"same file as --out {tmp_path / 'a'}"]


@pytest.mark.parametrize("option", list(OPTIONS))
def test_a_write_cut_short_is_an_error_and_leaves_nothing(tmp_path, option):
    """Under a 16 kB file-size limit (ulimit -f) every output of this run is cut short (the smallest, the plan
    JSON, is 25 kB): exit 2 naming it, no temporary left, and the file already there kept as it was."""
    old = tmp_path / OPTIONS[option]
    old.write_bytes(b"the user's previous file")
    args = ["plan", *SMALL, option, old]
    code, lines, _, _ = run_limited(args, tmp_path, file_size=16 * 1024)
    assert code == 2, lines
    assert len(lines) == 1 and lines[0].startswith(f"scan-planner: error: cannot write {option} {old}: "), lines
    # Python's own words, or what the file shows when Blender's writer did not say (or said another errno).
    assert "File too large" in lines[0] or "written incompletely" in lines[0] or "ulimit -f" in lines[0]
    assert sorted(os.listdir(tmp_path)) == [old.name]          # no temporary left beside it
    assert old.read_bytes() == b"the user's previous file"      # and the old file is not replaced


def test_outputs_are_renamed_only_when_all_are_complete(tmp_path):
    # The plan JSON of this run (25 kB) fits under the limit, the .blend (140 kB) does not: neither is left.
    code, lines, _, _ = run_limited(["plan", *SMALL, "--out", tmp_path / "plan.json", "--blend",
                                     tmp_path / "plan.blend"], tmp_path, file_size=64 * 1024)
    assert code == 2 and lines[0].startswith(f"scan-planner: error: cannot write --blend {tmp_path / 'plan.blend'}")
    assert os.listdir(tmp_path) == []


def test_every_output_is_written_whole_through_a_link(tmp_path):
    real = tmp_path / "real.json"
    real.write_text("old")
    link = tmp_path / "link.json"
    link.symlink_to(real)
    paths = {option: tmp_path / name for option, name in OPTIONS.items() if option != "--out"}
    code, lines, _, _ = run_limited(["plan", *SMALL, "--out", link,
                                     *[a for option, path in paths.items() for a in (option, path)]], tmp_path)
    assert code == 0, lines
    assert link.is_symlink() and real.read_text().startswith("{")
    assert sorted(os.listdir(tmp_path)) == sorted(["real.json", "link.json", *(p.name for p in paths.values())])
    assert paths["--render"].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_folder_that_disappears_during_the_run_is_an_error(ext, tmp_path, monkeypatch, capsys):
    commands = module(ext, "addon.commands")
    folder = tmp_path / "results"
    folder.mkdir()
    real_plan_scan = commands.plan_scan

    def plan_then_remove_the_folder(*args, **kwargs):
        result = real_plan_scan(*args, **kwargs)
        folder.rmdir()                           # gone while the plan was being made
        return result

    monkeypatch.setattr(commands, "plan_scan", plan_then_remove_the_folder)
    code = commands.main(["plan", *SMALL, "--out", str(folder / "plan.json")])
    err = capsys.readouterr().err.strip().splitlines()
    bpy.ops.wm.read_factory_settings(use_empty=True)
    assert code == 2
    assert err == [f"scan-planner: error: cannot write --out {folder / 'plan.json'}: folder {folder} no longer "
                   f"exists"]
    assert os.listdir(tmp_path) == []
