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

Then the ICP residuals of the registration edges (issue 11, must-have 4): the plan of the preset's margin
verified again with --register, once from each start of --starts (default: auto, a fifth of each overlap's RMS
radius at most 2 cm, and a fixed 2 cm; always 2 degrees), the same process otherwise:

    .venv/bin/python addon/cli.py verify plan.json MESH [--scale S] --out registered.json --quiet --register
        [--perturb-translation 0.02]

Columns: the plan's registration edges, those ICP brought back within 1 mm and 0.1 degrees ("converged"), the
largest translation (mm, of the overlap's centroid) and rotation errors among them, the edges that failed, of
those the ones the report explains by an unconstrained motion (an eigenvalue of the scaled point-to-plane
normal matrix below 1e-3) and the others whose error lies at least half along the overlap's weakest motion
("weakest"), every edge with an unconstrained motion, whether the converged edges without one connect the
scans, and the registration's seconds (verification.registration.seconds, inside the process).

    .venv/bin/python benchmarks/verify.py [--data ../shared/data] [--meshes stanford_bunny.obj ...] [--json OUT]
        [--starts auto 0.02]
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
REGISTER_MARGIN = 0.05  # the plans whose scans are registered
STARTS = ("auto", "0.02")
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


def registration(mesh: str, scale_args: list, plan_path: str, start: str, tmp: str) -> dict:
    """verify --register of a plan from the start `start` (auto or metres): the ICP table's row."""
    out = os.path.join(tmp, "registered.json")
    translation = [] if start == "auto" else ["--perturb-translation", start]
    run(["verify", plan_path, mesh, *scale_args, "--out", out, "--quiet", "--register", *translation])
    with open(out, encoding="utf-8") as f:
        reg = json.load(f)["verification"]["registration"]
    good = [e for e in reg["edges"] if e["converged"]]
    failed = [e for e in reg["edges"] if not e["converged"]]
    return {
        "start": start, "edges": reg["total"], "converged": reg["converged"],
        "max_translation_error_mm": 1000 * max((e["translation_error"] for e in good), default=math.nan),
        "max_rotation_error_deg": max((e["rotation_error_deg"] for e in good), default=math.nan),
        "failed": len(failed), "failed_unconstrained": sum(bool(e["unconstrained"]) for e in failed),
        "failed_along_weakest": sum(not e["unconstrained"] and e.get("error_along_weakest", 0) >= 0.5
                                    for e in failed),
        "unconstrained": reg["unconstrained"], "connected": reg["connected"], "seconds": reg["seconds"],
        "engine": reg["engine"], "failures": [{"views": e["views"], "reason": e["reason"]} for e in failed],
    }


def case(mesh: str, margin: float, tmp: str, starts=()) -> dict:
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
    registered = [registration(mesh, scale_args, plan_path, start, tmp) for start in starts]
    return {
        "registration": registered,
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
    ap.add_argument("--starts", nargs="*", default=list(STARTS), metavar="M|auto",
                    help="the --perturb-translation of each registration run (none: no registration table)")
    a = ap.parse_args()
    rows = []
    print("| mesh | fine faces | rough faces | margin | views | plan cov. | estimated | verified | diff (pp) "
          "| plan s | verify s |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for name in a.meshes:
            mesh = name if os.path.isabs(name) else os.path.join(a.data, "meshes", name)
            for margin in MARGINS:
                r = case(mesh, margin, tmp, a.starts if margin == REGISTER_MARGIN else ())
                rows.append(r)
                label = r["mesh"] + (f" (x{r['scale']:.4f})" if r["scale"] != 1.0 else "")
                print(f"| {label} | {r['fine_faces']:,} | {r['rough_faces']:,} "
                      f"({100 * r['rough_faces'] / r['fine_faces']:.1f}%) | {margin:g} | {r['views']} "
                      f"| {100 * r['plan_covered']:.2f}% | {100 * r['estimated']:.2f}% | {100 * r['verified']:.2f}% "
                      f"| {r['diff_pp']:+.2f} | {r['plan_seconds']:.1f} | {r['verify_seconds']:.1f} |", flush=True)
    registered = [(r, g) for r in rows for g in r["registration"]]
    if registered:
        print(f"\nICP of the registration edges (margin {REGISTER_MARGIN:g}; {registered[0][1]['engine']}):\n")
        print("| mesh | views | edges | start | converged | max error (mm, °) | failed | unconstrained | weakest "
              "| unconstrained edges | connected | ICP s |")
        print("|---|---|---|---|---|---|---|---|---|---|---|---|")
        for r, g in registered:
            start = "auto (0.2 x radius, <= 20 mm)" if g["start"] == "auto" else f"{1000 * float(g['start']):g} mm"
            print(f"| {r['mesh']} | {r['views']} | {g['edges']} | {start} | {g['converged']} "
                  f"| {g['max_translation_error_mm']:.4f}, {g['max_rotation_error_deg']:.4f} "
                  f"| {g['failed']} | {g['failed_unconstrained']} | {g['failed_along_weakest']} | {g['unconstrained']} "
                  f"| {'yes' if g['connected'] else 'no'} | {g['seconds']:.1f} |")
    if a.json:
        with open(a.json, "w", encoding="utf-8") as f:
            json.dump(rows, f, indent=1)


if __name__ == "__main__":
    main()
