"""Verified coverage of plans made on rough models (issue 11): estimated against verified, frustum margin 0 and 0.05.

For each mesh of --meshes (default the bunny, the YCB bowl and fandisk of ../shared/data/meshes) and each
frustum margin (0, and the desktop-triangulation preset's default 0.05) it runs the command line as a user
would, each in its own process:

    .venv/bin/python addon/cli.py plan MESH [--scale S] --rough-faces N --frustum-margin M --out plan.json --quiet
    .venv/bin/python addon/cli.py verify plan.json MESH [--scale S] --out verified.json --quiet

with N = 5% of the mesh's triangles (polygons of the OBJ counted as their fan triangles), everything else the
command line's defaults (preset desktop-triangulation, 2,000 samples, 1,000 candidates, solver best 3 s, t_r 0.2,
seed 0, backend auto). Meshes whose bounding-box diagonal is above 0.5 m (fandisk, about 7.6 m) are scaled to a
0.3 m diagonal by --scale, the same scale for plan and verify; the verification is on the full mesh.

Columns: fine faces (triangles of the file), rough faces (the plan's target.rough.faces), margin, views,
"plan cov." the plan's coverage.area_fraction_covered (on the rough model), "estimated" the last entry of
verification.progression (the plan's coverage_after of its last view), "verified"
verification.area_fraction_verified on the fine mesh, "diff" verified - estimated in percentage points, and the
wall seconds of each command (the process: Blender's start and the mesh import included).

    .venv/bin/python benchmarks/verify.py [--data ../shared/data] [--meshes stanford_bunny.obj ...] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CLI = os.path.join(ROOT, "addon", "cli.py")
MESHES = ("stanford_bunny.obj", "ycb_024_bowl.obj", "fandisk.obj")
MARGINS = (0.0, 0.05)  # 0.05: desktop-triangulation's frustum_margin
ROUGH_FRACTION = 0.05
DIAGONAL = 0.3  # metres, for meshes larger than MAX_DIAGONAL
MAX_DIAGONAL = 0.5


def obj_stats(path: str) -> tuple[int, float]:
    """Triangles (fan triangulation) and bounding-box diagonal of an OBJ file."""
    triangles = 0
    lo = [math.inf] * 3
    hi = [-math.inf] * 3
    with open(path, encoding="utf-8", errors="replace") as f:
        for line in f:
            if line.startswith("v "):
                xyz = [float(t) for t in line.split()[1:4]]
                for k in range(3):
                    lo[k] = min(lo[k], xyz[k])
                    hi[k] = max(hi[k], xyz[k])
            elif line.startswith("f "):
                triangles += max(len(line.split()) - 3, 0)
    return triangles, math.dist(lo, hi)


def run(args: list[str]) -> float:
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, CLI, *args], cwd=ROOT, capture_output=True, text=True)
    seconds = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"exit {proc.returncode}: {' '.join(args)}\n{proc.stderr[-2000:]}")
    return seconds


def case(mesh: str, margin: float, tmp: str) -> dict:
    fine, diagonal = obj_stats(mesh)
    scale = DIAGONAL / diagonal if diagonal > MAX_DIAGONAL else 1.0
    rough = max(round(ROUGH_FRACTION * fine), 4)
    scale_args = ["--scale", repr(scale)] if scale != 1.0 else []
    plan_path = os.path.join(tmp, "plan.json")
    verified_path = os.path.join(tmp, "verified.json")
    plan_s = run(["plan", mesh, *scale_args, "--rough-faces", str(rough), "--frustum-margin", repr(margin),
                  "--out", plan_path, "--quiet"])
    verify_s = run(["verify", plan_path, mesh, *scale_args, "--out", verified_path, "--quiet"])
    with open(plan_path, encoding="utf-8") as f:
        plan = json.load(f)
    with open(verified_path, encoding="utf-8") as f:
        verified = json.load(f)
    block = verified["verification"]
    estimated = block["progression"][-1]["estimated"] if block["progression"] else 0.0
    return {
        "mesh": os.path.basename(mesh), "scale": scale, "fine_faces": fine,
        "rough_requested": rough, "rough_faces": plan["target"]["rough"]["faces"],
        "verified_fine_faces": block.get("fine_faces"), "margin": margin, "views": len(plan["views"]),
        "plan_covered": plan["coverage"]["area_fraction_covered"], "estimated": estimated,
        "verified": block["area_fraction_verified"],
        "diff_pp": 100 * (block["area_fraction_verified"] - estimated),
        "plan_seconds": plan_s, "verify_seconds": verify_s,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", default=os.path.join(ROOT, "..", "shared", "data"))
    ap.add_argument("--meshes", nargs="+", default=list(MESHES))
    ap.add_argument("--json", metavar="OUT")
    a = ap.parse_args()
    rows = []
    print("| mesh | fine faces | rough faces | margin | views | plan cov. | estimated | verified | diff (pp) "
          "| plan s | verify s |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for name in a.meshes:
            mesh = name if os.path.isabs(name) else os.path.join(a.data, "meshes", name)
            for margin in MARGINS:
                r = case(mesh, margin, tmp)
                rows.append(r)
                label = r["mesh"] + (f" (x{r['scale']:.4f})" if r["scale"] != 1.0 else "")
                print(f"| {label} | {r['fine_faces']:,} | {r['rough_faces']:,} "
                      f"({100 * r['rough_faces'] / r['fine_faces']:.1f}%) | {margin:g} | {r['views']} "
                      f"| {100 * r['plan_covered']:.2f}% | {100 * r['estimated']:.2f}% | {100 * r['verified']:.2f}% "
                      f"| {r['diff_pp']:+.2f} | {r['plan_seconds']:.1f} | {r['verify_seconds']:.1f} |", flush=True)
    if a.json:
        with open(a.json, "w", encoding="utf-8") as f:
            json.dump(rows, f, indent=1)


if __name__ == "__main__":
    main()
