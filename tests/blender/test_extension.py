"""`make extension` (tools/build_extension.py): Blender's builder makes the plain zip and one zip a platform
bundling the accelerators' wheels; they validate, carry no tests, and install into a clean user profile of a
Python that has the bpy wheel and nothing else, where the extension finds Embree and HiGHS from its own wheels
(the platform zip) or plans on the BVH tree with `best` (the plain zip).

The bpy-only Python is a new venv holding the installed files of the running bpy wheel and its requirements
(links, in a second); with SCAN_PLANNER_TEST_PIP_BPY=1 it is made by `pip install bpy==<this version>` instead
(about 25 s and 1 GB from PyPI)."""

import importlib.metadata
import importlib.util
import json
import os
import re
import subprocess
import sys
import textwrap
import tomllib
import venv
import zipfile

import pytest

from conftest import ROOT
from test_manifest import BLENDER_EXT

BUILD_SCRIPT = os.path.join(ROOT, "tools", "build_extension.py")
# The download cache make extension uses too (gitignored): the wheels are fetched from PyPI once.
WHEEL_CACHE = os.path.join(ROOT, "build", "wheels")
ACCELERATOR_MODULES = ("embreex", "highspy")
# Each platform's wheel tags: (start, end) of every compressed tag.
PLATFORM_TAGS = {"linux-x64": ("manylinux_", "_x86_64"), "windows-x64": ("win_", "amd64"),
                 "macos-arm64": ("macosx_", "_arm64"), "macos-x64": ("macosx_", "_x86_64")}
# What PyPI publishes for CPython 3.11 at requirements.txt's pins: embreex 4.4.0.post1 has no macOS wheel.
EXPECTED_WHEELS = {"linux-x64": {"embreex", "highspy"}, "windows-x64": {"embreex", "highspy"},
                   "macos-arm64": {"highspy"}, "macos-x64": {"highspy"}}


def build_module():
    spec = importlib.util.spec_from_file_location("_build_extension", BUILD_SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """The zips of one build: {None: the plain zip, platform: its zip}, and what the build printed."""
    out = tmp_path_factory.mktemp("dist")
    proc = subprocess.run([sys.executable, BUILD_SCRIPT, "--builder", BLENDER_EXT, "--output-dir", str(out),
                           "--wheel-dir", WHEEL_CACHE, "--staging-dir", str(tmp_path_factory.mktemp("staging"))],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    with open(os.path.join(ROOT, "blender_manifest.toml"), "rb") as fh:
        stem = "scan_planner-" + tomllib.load(fh)["version"]
    zips = {None: out / f"{stem}.zip"}
    zips.update((p, out / f"{stem}-{p.replace('-', '_')}.zip") for p in build_module().PLATFORMS)
    assert len(list(out.glob("*.zip"))) == len(zips)
    return zips, proc.stdout


def _requirement_closure(name, seen):
    """Distributions `name` needs, recursively (requirements for extras left out), by name -> Distribution."""
    key = name.lower().replace("_", "-")
    if key in seen:
        return
    try:
        dist = importlib.metadata.distribution(name)
    except importlib.metadata.PackageNotFoundError:         # a requirement whose marker excludes this Python
        return
    seen[key] = dist
    for requirement in dist.requires or ():
        if "extra ==" not in requirement:
            _requirement_closure(re.match(r"[A-Za-z0-9._-]+", requirement).group(0), seen)


@pytest.fixture(scope="module")
def bpy_only_python(tmp_path_factory):
    """The interpreter of a new venv that has the bpy wheel (and its requirements) and nothing else."""
    root = tmp_path_factory.mktemp("bpy-only-venv")
    version = importlib.metadata.version("bpy")
    if os.environ.get("SCAN_PLANNER_TEST_PIP_BPY") == "1":
        venv.EnvBuilder(with_pip=True).create(root)
        proc = subprocess.run([str(root / "bin" / "python"), "-m", "pip", "install", "--quiet", f"bpy=={version}"],
                              capture_output=True, text=True, timeout=900)
        assert proc.returncode == 0, proc.stderr[-3000:]
    else:
        venv.EnvBuilder(with_pip=False).create(root)
        site = root / "lib" / f"python{sys.version_info.major}.{sys.version_info.minor}" / "site-packages"
        dists = {}
        _requirement_closure("bpy", dists)
        for dist in dists.values():
            for top in {f.parts[0] for f in dist.files}:
                if top not in ("..", "__pycache__"):
                    (site / top).symlink_to(dist.locate_file(top))
    python = root / "bin" / "python"
    probe = subprocess.run([str(python), "-c", ("import importlib.metadata as m, bpy; "
                                                "print(sorted(d.metadata['Name'].lower() for d in m.distributions()))")],
                           capture_output=True, text=True, timeout=120)
    assert probe.returncode == 0, probe.stderr[-3000:]
    assert "bpy" in probe.stdout and not any(m in probe.stdout for m in ACCELERATOR_MODULES), probe.stdout
    return python


# Run in the bpy-only Python: install ZIP into the profile of BLENDER_USER_RESOURCES, enable it, read the
# preferences as their draw() writes them, plan Suzanne from the sidebar's settings with each SOLVER:THRESHOLD
# (the registration threshold t_r), and print what a user would look at, as JSON.
DRIVER = textwrap.dedent("""
    import bpy, importlib, json, sys, types
    zip_path, plan_dir, *runs = sys.argv[1:]

    def importable(name):
        try:
            importlib.import_module(name)
            return True
        except ImportError:
            return False

    facts = {"before": {m: importable(m) for m in ACCELERATOR_MODULES}}
    assert bpy.ops.extensions.package_install_files(filepath=zip_path, repo="user_default",
                                                    enable_on_install=True) == {"FINISHED"}
    pkg = next(a.module for a in bpy.context.preferences.addons if a.module.endswith(".scan_planner"))

    class Layout:                       # records the labels the preferences draw (the wheel has no UI)
        def __init__(self, labels):
            self.labels = labels
        def prop(self, data, name, **kwargs):
            assert name in data.bl_rna.properties, name
        def label(self, text="", icon="NONE", **kwargs):
            self.labels.append([text, icon])

    prefs = bpy.context.preferences.addons[pkg].preferences
    facts["preferences"] = []
    type(prefs).draw(types.SimpleNamespace(layout=Layout(facts["preferences"]), bl_rna=prefs.bl_rna), bpy.context)
    bpy.ops.wm.read_homefile(use_empty=True)        # a clean scene; the preferences (and add-on) stay
    bpy.ops.mesh.primitive_monkey_add(size=0.25)
    s = bpy.context.scene.scan_planner
    s.samples, s.candidates = 400, 200
    facts["plans"] = {}
    for run in runs:
        s.solver, threshold = run.split(":")
        s.registration_threshold = float(threshold)
        path = f"{plan_dir}/{run}.json"
        try:
            result = bpy.ops.scan_planner.plan()
        except RuntimeError as exc:                 # an ERROR report: the operator returned {'CANCELLED'}
            facts["plans"][run] = {"error": str(exc)}
            continue
        assert bpy.ops.scan_planner.export_plan(filepath=path) == {"FINISHED"}
        with open(path) as fh:
            doc = json.load(fh)
        facts["plans"][run] = {"result": sorted(result), "backend": doc["diagnostics"]["backend"],
                                  "views": len(doc["views"]), "connected": doc["registration"]["connected"],
                                  **{k: doc["solver"][k] for k in ("method", "optimal", "lower_bound", "cost")}}
        exported = path
    assert bpy.ops.scan_planner.clear() == {"FINISHED"}
    assert bpy.ops.scan_planner.import_plan(filepath=exported) == {"FINISHED"}
    facts["imported"] = [len(s.views), bpy.data.collections["Scan Plan"].objects[0].name]
    facts["wheels_site"] = bpy.utils.user_resource("EXTENSIONS", path=".local")
    facts["found"] = {m: sys.modules[m].__file__ for m in ACCELERATOR_MODULES if m in sys.modules}
    facts["kernel_cache"] = sys.modules[pkg + ".core.compiled"].CACHE_DIR
    facts["extensions"] = bpy.utils.user_resource("EXTENSIONS")
    print("FACTS", json.dumps(facts))
""").replace("ACCELERATOR_MODULES", repr(ACCELERATOR_MODULES))


def install_and_plan(python, zip_path, tmp_path, *runs):
    """What DRIVER saw, installing zip_path into a new profile under tmp_path."""
    script = tmp_path / "drive.py"
    script.write_text(DRIVER)
    profile = tmp_path / "profile"
    env = dict(os.environ, BLENDER_USER_RESOURCES=str(profile))
    proc = subprocess.run([str(python), str(script), str(zip_path), str(tmp_path), *runs],
                          capture_output=True, text=True, env=env, timeout=300)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    (line,) = [ln for ln in proc.stdout.splitlines() if ln.startswith("FACTS ")]
    assert list(profile.rglob("scan_planner/blender_manifest.toml")), "not installed into the temporary profile"
    return json.loads(line[len("FACTS "):])


def wheel_package(name):
    return os.path.basename(name).split("-")[0]


def test_zip_carries_the_extension_only(built):
    zips, _ = built
    names = zipfile.ZipFile(zips[None]).namelist()
    assert "blender_manifest.toml" in names and "__init__.py" in names
    assert "core/measurability.py" in names and "operators/plan.py" in names and "panels/sidebar.py" in names
    for name in names:
        assert not name.startswith(("tests/", "benchmarks/", "tools/", "build/", "wheels/", ".")), name
        assert not name.endswith(("Makefile", "requirements.txt", ".blend", ".png", ".whl"))
    proc = subprocess.run([sys.executable, BLENDER_EXT, "validate", str(zips[None])], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_platform_zips_bundle_the_published_wheels(built):
    zips, printed = built
    pins = build_module().pins()
    plain = set(zipfile.ZipFile(zips[None]).namelist())
    for platform, expected in EXPECTED_WHEELS.items():
        path = zips[platform]
        size = os.path.getsize(path)
        assert size < 20_000_000, f"{path.name}: {size:,} bytes"
        assert f"{path.name}  {size / 1e6:5.1f} MB" in printed
        zf = zipfile.ZipFile(path)
        names = set(zf.namelist())
        wheels = sorted(n for n in names if n.startswith("wheels/"))
        assert names - set(wheels) == plain, f"{path.name} differs from the plain zip besides its wheels"
        assert {wheel_package(w) for w in wheels} == expected and len(wheels) == len(expected), (platform, wheels)
        for wheel in wheels:
            package, version, python_tag, abi, tag = os.path.basename(wheel)[:-len(".whl")].split("-")
            assert version == pins[package]
            assert (python_tag, abi, tag) == ("py3", "none", "any") or (python_tag, abi) == ("cp311", "cp311")
            start, end = PLATFORM_TAGS[platform]
            assert tag == "any" or all(t.startswith(start) and t.endswith(end) for t in tag.split(".")), wheel
        manifest = tomllib.loads(zf.read("blender_manifest.toml").decode())
        assert set(wheels) <= {w.removeprefix("./") for w in manifest["wheels"]}
        assert manifest["build"]["generated"]["platforms"] == [platform]
        assert sorted(w.removeprefix("./") for w in manifest["build"]["generated"]["wheels"]) == wheels
        proc = subprocess.run([sys.executable, BLENDER_EXT, "validate", str(path)], capture_output=True, text=True)
        assert proc.returncode == 0, proc.stdout + proc.stderr
    for package in ("embreex",):
        for platform in (p for p, e in EXPECTED_WHEELS.items() if package not in e):
            assert f"no {package}=={pins[package]} wheel for CPython 3.11 on {platform}" in printed


def test_the_linux_zip_plans_with_embree_and_exact_in_a_bpy_only_python(built, bpy_only_python, tmp_path):
    zips, _ = built
    pins = build_module().pins()
    facts = install_and_plan(bpy_only_python, zips["linux-x64"], tmp_path, "exact:0.2", "exact:0")
    assert facts["before"] == {m: False for m in ACCELERATOR_MODULES}
    assert facts["preferences"][:2] == [
        [f"Embree (embreex): embreex {pins['embreex']} from this extension's wheels", "CHECKMARK"],
        [f"HiGHS (highspy): highspy {pins['highspy']} from this extension's wheels", "CHECKMARK"]]
    # numba is not bundled (its llvmlite alone is about 40 MB a platform): the planner says so and uses numpy;
    # were it installed, its cache would go to the extension's user folder, not into the extension.
    assert facts["kernel_cache"] == os.path.join(facts["extensions"], ".user", "user_default", "scan_planner",
                                                 "numba-cache")
    assert os.path.isdir(facts["kernel_cache"])
    (kernels, kernels_icon), = facts["preferences"][2:]
    assert kernels.startswith("compiled kernels need the package numba (ModuleNotFoundError") and kernels_icon == "INFO"
    for module in ACCELERATOR_MODULES:
        assert facts["found"][module].startswith(os.path.join(facts["wheels_site"], "lib", "python3.11", ""))
    registered, free = facts["plans"]["exact:0.2"], facts["plans"]["exact:0"]
    for plan in registered, free:
        assert plan["result"] == ["FINISHED"] and plan["backend"] == "embree" and plan["method"] == "exact"
        assert 1 < plan["lower_bound"] <= plan["cost"] == plan["views"]
    assert registered["connected"]
    # Without the registration constraint HiGHS proves the covering optimal at once, and its optimum bounds
    # the registered plan.
    assert free["optimal"] and free["lower_bound"] == free["cost"] <= registered["cost"]
    assert facts["imported"] == [free["views"], "Scan_000"]


def test_the_plain_zip_plans_on_the_bvh_tree_without_the_wheels(built, bpy_only_python, tmp_path):
    zips, _ = built
    facts = install_and_plan(bpy_only_python, zips[None], tmp_path, "best:0.2", "exact:0.2")
    assert facts["before"] == {m: False for m in ACCELERATOR_MODULES}
    assert facts["found"] == {}
    (embree, embree_icon), (highs, highs_icon), (kernels, kernels_icon) = facts["preferences"]
    assert embree.startswith("Embree backend needs the package embreex (ModuleNotFoundError")
    assert highs.startswith("the exact solver needs the package highspy (ModuleNotFoundError")
    assert kernels.startswith("compiled kernels need the package numba (ModuleNotFoundError")
    assert embree_icon == highs_icon == kernels_icon == "INFO"
    best = facts["plans"]["best:0.2"]
    assert best["result"] == ["FINISHED"] and best["backend"] == "bvh" and best["method"] == "best"
    assert best["connected"] and best["views"] > 1
    assert "the exact solver needs the package highspy" in facts["plans"]["exact:0.2"]["error"]
    assert facts["imported"] == [best["views"], "Scan_000"]
