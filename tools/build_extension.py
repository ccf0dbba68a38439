"""`make extension`: the extension zips, built by Blender's own builder (blender_ext.py, shipped in the bpy wheel).

    python tools/build_extension.py --builder BLENDER_EXT [--output-dir dist] [--wheel-dir build/wheels]
                                    [--staging-dir build/staging]

Writes into the output folder:
- scan_planner-<version>.zip: the extension alone, for any platform (Embree and HiGHS only when the user installs
  them into Blender's Python; otherwise the BVH tree and `best`);
- scan_planner-<version>-<platform>.zip for linux_x64, windows_x64, macos_arm64 and macos_x64 (`--split-platforms`),
  each bundling the wheels of the optional accelerators (requirements.txt's pins of embreex and highspy)
  published for Blender's Python on that platform; Blender installs them when the extension is enabled.

The wheels are downloaded from PyPI into the wheel folder (kept as a cache: a wheel already there is not
downloaded again) and never committed. The manifest in git lists no wheels (it must not name files that are not
committed); the platform zips are built from a staging copy of the extension (the plain zip's files) whose
manifest adds `platforms` and `wheels` (paths under ./wheels/, as Blender's manual asks). Exit status 1 when a
download fails for another reason than no published wheel, or when a zip reaches MAX_ZIP_BYTES.
"""

import argparse
import concurrent.futures
import json
import os
import re
import shutil
import subprocess
import sys
import tomllib
import zipfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

# Blender 4.2 to 5.0 bundle CPython 3.11 (the bpy wheels of those versions are cp311 too).
BLENDER_PYTHON = "3.11"
# The optional accelerators the extension detects (core/raycast.embree_status, core/covering/exact.highs_status);
# numpy, which they need, is Blender's own.
BUNDLED = ("embreex", "highspy")
# Blender's platform names and the pip platform tag of each (pip also accepts older tags of the same kind):
# Blender 4.2+ needs glibc 2.28 on Linux and macOS 11.2 on both Mac architectures.
PLATFORMS = {"linux-x64": "manylinux_2_28_x86_64", "windows-x64": "win_amd64",
             "macos-arm64": "macosx_11_0_arm64", "macos-x64": "macosx_11_0_x86_64"}
MAX_ZIP_BYTES = 20_000_000
NOT_PUBLISHED = "No matching distribution found"


def pins():
    """{name: version} of the bundled packages, from requirements.txt's `name==version` lines."""
    found = {}
    with open(os.path.join(ROOT, "requirements.txt")) as fh:
        for line in fh:
            m = re.match(r"\s*([A-Za-z0-9._-]+)==([^\s;#]+)", line)
            if m and m.group(1).lower() in BUNDLED:
                found[m.group(1).lower()] = m.group(2)
    missing = [name for name in BUNDLED if name not in found]
    if missing:
        sys.exit(f"requirements.txt pins no version of {', '.join(missing)}")
    return found


def _cached(folder, name, version):
    """The wheel of name==version already in `folder`, or None (wheel names use underscores for '-')."""
    prefix = f"{name.replace('-', '_')}-{version}-"
    if os.path.isdir(folder):
        for entry in sorted(os.listdir(folder)):
            if entry.endswith(".whl") and entry.lower().startswith(prefix.lower()):
                return os.path.join(folder, entry)
    return None


def download(name, version, platform_tag, folder):
    """The path of the cp311 wheel of name==version for `platform_tag` (a py3-none-any one fits any), downloaded
    into `folder` unless there; None when PyPI publishes none."""
    if (path := _cached(folder, name, version)) is not None:
        return path
    os.makedirs(folder, exist_ok=True)
    proc = subprocess.run(
        [sys.executable, "-m", "pip", "download", "--quiet", "--no-deps", "--only-binary=:all:",
         "--platform", platform_tag, "--python-version", BLENDER_PYTHON, "--implementation", "cp",
         "--abi", "cp" + BLENDER_PYTHON.replace(".", ""), "--abi", "abi3", "--abi", "none",
         "--dest", folder, f"{name}=={version}"], capture_output=True, text=True)
    if proc.returncode != 0:
        # pip says the same when it could not reach the index, after retrying: that is a failure.
        if NOT_PUBLISHED in proc.stderr and "Retrying (" not in proc.stderr:
            return None
        sys.exit(f"pip download {name}=={version} for {platform_tag} failed:\n{proc.stderr.strip()[-2000:]}")
    path = _cached(folder, name, version)
    if path is None:
        sys.exit(f"pip download {name}=={version} for {platform_tag} left no wheel in {folder}")
    return path


def platform_wheels(wheel_dir):
    """{Blender platform: [wheel paths]}: each bundled package's wheel for that platform, where published."""
    versions = pins()
    jobs = {}
    with concurrent.futures.ThreadPoolExecutor(max_workers=4) as pool:
        for platform, tag in PLATFORMS.items():
            for name in BUNDLED:
                jobs[platform, name] = pool.submit(download, name, versions[name], tag,
                                                   os.path.join(wheel_dir, platform))
        found = {platform: [] for platform in PLATFORMS}
        for (platform, name), job in jobs.items():
            if (path := job.result()) is None:
                print(f"note: PyPI has no {name}=={versions[name]} wheel for CPython {BLENDER_PYTHON} on "
                      f"{platform}: its zip goes without it")
            else:
                found[platform].append(path)
    for name in BUNDLED:
        if not any(os.path.basename(p).startswith(name + "-") for paths in found.values() for p in paths):
            sys.exit(f"no {name}=={versions[name]} wheel found for any platform: is the pin right, PyPI reachable?")
    return found


def run_builder(builder, source_dir, output_dir, *extra):
    proc = subprocess.run([sys.executable, builder, "build", "--source-dir", source_dir, "--output-dir", output_dir,
                           *extra], capture_output=True, text=True)
    if proc.returncode != 0:
        sys.exit(f"Blender's extension builder failed on {source_dir}:\n{proc.stdout}{proc.stderr}")


def stage(plain_zip, staging_dir, wheels):
    """The staging copy: the plain zip's files, ./wheels/ holding every platform's wheels, and the manifest with
    `platforms` and `wheels` added before its first table (top-level keys must precede tables in TOML)."""
    shutil.rmtree(staging_dir, ignore_errors=True)
    with zipfile.ZipFile(plain_zip) as zf:
        zf.extractall(staging_dir)
    os.makedirs(os.path.join(staging_dir, "wheels"))
    # A py3-none-any wheel is in every platform's folder: one copy of each file name.
    unique = {os.path.basename(p): p for paths in wheels.values() for p in paths}
    listed = []
    for name, path in sorted(unique.items()):
        shutil.copy2(path, os.path.join(staging_dir, "wheels", name))
        listed.append(f"./wheels/{name}")
    manifest_path = os.path.join(staging_dir, "blender_manifest.toml")
    with open(manifest_path) as fh:
        text = fh.read()
    table = re.search(r"^\[", text, flags=re.MULTILINE)
    cut = table.start() if table else len(text)
    added = ("# Added by tools/build_extension.py for the platform zips.\n"
             f"platforms = {json.dumps(list(PLATFORMS))}\n"
             "wheels = [\n" + "".join(f"  {json.dumps(w)},\n" for w in listed) + "]\n\n")
    with open(manifest_path, "w") as fh:
        fh.write(text[:cut] + added + text[cut:])


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--builder", required=True, help="Blender's blender_ext.py (the Makefile's BLENDER_EXT)")
    parser.add_argument("--output-dir", default=os.path.join(ROOT, "dist"))
    parser.add_argument("--wheel-dir", default=os.path.join(ROOT, "build", "wheels"),
                        help="downloaded wheels, one folder a platform (a cache)")
    parser.add_argument("--staging-dir", default=os.path.join(ROOT, "build", "staging"))
    args = parser.parse_args(argv)
    with open(os.path.join(ROOT, "blender_manifest.toml"), "rb") as fh:
        manifest = tomllib.load(fh)
    os.makedirs(args.output_dir, exist_ok=True)
    wheels = platform_wheels(args.wheel_dir)
    run_builder(args.builder, ROOT, args.output_dir)
    plain = os.path.join(args.output_dir, f"{manifest['id']}-{manifest['version']}.zip")
    stage(plain, args.staging_dir, wheels)
    run_builder(args.builder, args.staging_dir, args.output_dir, "--split-platforms")
    too_large = []
    for platform in (None, *PLATFORMS):
        suffix = "" if platform is None else "-" + platform.replace("-", "_")
        path = os.path.join(args.output_dir, f"{manifest['id']}-{manifest['version']}{suffix}.zip")
        size = os.path.getsize(path)
        bundled = ", ".join(os.path.basename(w).split("-")[0] for w in wheels.get(platform, ())) or "no wheels"
        print(f"{os.path.relpath(path)}  {size / 1e6:5.1f} MB  {bundled}")
        if size >= MAX_ZIP_BYTES:
            too_large.append(path)
    if too_large:
        sys.exit(f"{MAX_ZIP_BYTES / 1e6:.0f} MB or more: {', '.join(too_large)}")


if __name__ == "__main__":
    main()
