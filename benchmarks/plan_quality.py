"""Plan quality on real meshes, upright and turned: the default solver against `best --time-limit 30`.

For Suzanne (Blender's, scale 0.1), the Stanford bunny, the YCB bowl, fandisk, and two meshes chosen for
what they add (the YCB mug: a cavity and a thin handle; the Utah teapot: four open pieces, a handle and a
spout that occlude the body), each in its file's orientation and under --rotations seeded random rotations,
plans with the default settings (core.pipeline.PlanSettings: the default solver and time limit, connecting
candidates on, desktop-triangulation preset) at --samples x --candidates, and then runs `best` with a
--best-time limit on the very same matrix. Meshes larger than 0.5 m are scaled to a 0.3 m bounding-box
diagonal's worth (fandisk, teapot), so that the desktop sensor's range fits them.

Per plan: views, covered share of the coverable area, coverable share of the area, connectivity (recomputed
from the matrix), `best`'s views and lower bound, the connecting views added, covering and plan seconds.
Per mesh: the turned plans' coverage against the upright one's (the worst ratio) and their view counts
(the largest deviation), and the default's views against best's.

    .venv/bin/python benchmarks/plan_quality.py [--data ../shared/data] [--samples 2000] [--candidates 2000]
                                                [--rotations 8] [--best-time 30] [--meshes NAME ...]
                                                [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
for _p in (ROOT, HERE):
    if _p not in sys.path:
        sys.path.insert(0, _p)     # a benchmark script: core as a top-level package, and its sibling modules

from core import covering, pipeline, raycast, registration, sensors  # noqa: E402
from core.mesh import TargetMesh  # noqa: E402
from nbv_vs_threshold import read_obj  # noqa: E402

MESHES = {            # name: file in meshes/ (None: Blender's Suzanne), scale (None: to SCALE_DIAGONAL)
    "suzanne": (None, 0.1),
    "bunny": ("stanford_bunny.obj", 1.0),
    "bowl": ("ycb_024_bowl.obj", 1.0),
    "fandisk": ("fandisk.obj", None),
    "mug": ("ycb_025_mug.obj", 1.0),
    "teapot": ("utah_teapot.obj", None),
}
SCALE_DIAGONAL = 0.3


def suzanne():
    """Blender's Suzanne as (vertices, faces): the CLI's embedded default target."""
    import bpy
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.mesh.primitive_monkey_add()
    me = bpy.context.active_object.data
    me.calc_loop_triangles()
    co = np.empty(len(me.vertices) * 3)
    me.vertices.foreach_get("co", co)
    tri = np.empty(len(me.loop_triangles) * 3, dtype=np.int64)
    me.loop_triangles.foreach_get("vertices", tri)
    return co.reshape(-1, 3), tri.reshape(-1, 3)


def load(name, data):
    file, scale = MESHES[name]
    if file is None:
        v, f = suzanne()
    else:
        path = os.path.join(data, "meshes", file)
        if not os.path.exists(path):
            raise SystemExit(f"benchmark data not found: {path} (pass --data)")
        v, f = read_obj(path)
    if scale is None:
        scale = SCALE_DIAGONAL / float(np.linalg.norm(v.max(axis=0) - v.min(axis=0)))
    return v * scale, f


def rotation(rng):
    """A uniformly random rotation (3, 3)."""
    w, x, y, z = (q := rng.normal(size=4)) / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def check(matrix, weights, selected, threshold):
    """(connected, covered share of the coverable area, coverable share of the area), from the matrix."""
    sigma = registration.sigma_matrix(matrix, selected)
    connected = registration.is_connected(len(selected), registration.registration_edges(sigma, threshold))
    coverable = matrix.coverable()
    covered = np.zeros(matrix.n_rows, dtype=bool)
    for j in selected:
        covered[matrix.column(j)] = True
    cw = float(weights[coverable].sum())
    return bool(connected), float(weights[covered].sum()) / max(cw, 1e-300), cw / float(weights.sum())


def run_case(name, turn, v, f, args):
    mesh = TargetMesh.from_arrays(v @ turn.T, f, name=name)
    caster = raycast.make_caster(args.backend, mesh.vertices, mesh.faces)
    settings = pipeline.PlanSettings(sensor=sensors.preset("desktop-triangulation"), samples=args.samples,
                                     candidates=args.candidates)
    t = time.perf_counter()
    result = pipeline.plan_scan(mesh, settings, caster)
    plan_s = time.perf_counter() - t
    w = result.samples.weights
    connected, covered, coverable = check(result.matrix, w, result.cover.selected, settings.registration_threshold)
    t = time.perf_counter()
    best = covering.solve("best", result.matrix, w, settings.target_coverage, settings.registration_threshold,
                          time_limit=args.best_time, seed=settings.seed)
    best_s = time.perf_counter() - t
    b_connected, b_covered, _ = check(result.matrix, w, best.selected, settings.registration_threshold)
    joined = result.document["diagnostics"].get("connecting", {})
    return dict(mesh=name, views=len(result.cover.selected), covered=covered, coverable=coverable,
                connected=connected, target_met=bool(result.cover.target_met),
                lower_bound=result.cover.lower_bound, best_views=len(best.selected), best_covered=b_covered,
                best_connected=b_connected, best_bound=best.lower_bound, best_seconds=best_s,
                connecting_added=int(joined.get("added", 0)), connecting_rounds=int(joined.get("rounds", 0)),
                covering_seconds=result.timing["covering"], connecting_seconds=result.timing.get("connecting", 0.0),
                plan_seconds=plan_s, faces=len(mesh.faces))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=os.path.join(ROOT, "..", "shared", "data"))
    ap.add_argument("--meshes", nargs="+", default=list(MESHES), choices=list(MESHES))
    ap.add_argument("--samples", type=int, default=2000)
    ap.add_argument("--candidates", type=int, default=2000)
    ap.add_argument("--rotations", type=int, default=8)
    ap.add_argument("--best-time", type=float, default=30.0)
    ap.add_argument("--backend", default="auto")
    ap.add_argument("--seed", type=int, default=2026, help="seed of the random rotations")
    ap.add_argument("--json", help="write every row here")
    args = ap.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    turns = [("upright", np.eye(3))] + [(f"turn {k + 1}", rotation(rng)) for k in range(args.rotations)]
    print(f"default = PlanSettings' {pipeline.PlanSettings.solver} ({pipeline.PlanSettings.time_limit:g} s), "
          f"{args.samples} x {args.candidates}, desktop-triangulation; best = best {args.best_time:g} s, same matrix")
    head = (f"{'mesh':<8} {'pose':<8} {'views':>5} {'covered%':>8} {'cover.%':>7} {'conn':>4} {'best':>4} "
            f"{'bound':>5} {'added':>5} {'cover s':>7} {'conn s':>6} {'plan s':>6}")
    print(head)
    rows, summary = [], []
    for name in args.meshes:
        v, f = load(name, args.data)
        mine = []
        for label, turn in turns:
            row = run_case(name, turn, v, f, args)
            row["pose"] = label
            mine.append(row)
            bound = row["best_bound"]
            print(f"{name:<8} {label:<8} {row['views']:>5} {100 * row['covered']:>8.2f} {100 * row['coverable']:>7.2f} "
                  f"{'yes' if row['connected'] else 'NO':>4} {row['best_views']:>4} "
                  f"{'-' if bound is None else f'{bound:g}':>5} {row['connecting_added']:>5} "
                  f"{row['covering_seconds']:>7.2f} {row['connecting_seconds']:>6.2f} {row['plan_seconds']:>6.2f}",
                  flush=True)
        up = mine[0]
        turned = mine[1:]
        summary.append(dict(
            mesh=name, upright_views=up["views"], upright_covered=up["covered"],
            worst_coverage_ratio=min((r["covered"] / up["covered"] for r in turned), default=1.0),
            views_deviation=max((abs(r["views"] - up["views"]) / up["views"] for r in turned), default=0.0),
            default_over_best=max(r["views"] / r["best_views"] for r in mine),
            all_connected=all(r["connected"] for r in mine), max_covering_seconds=max(r["covering_seconds"] for r in mine)))
        rows += mine
    print()
    print(f"{'mesh':<8} {'views up':>8} {'covered up%':>11} {'worst cov ratio':>15} {'views dev%':>10} "
          f"{'default/best':>12} {'connected':>9} {'max cover s':>11}")
    for s in summary:
        print(f"{s['mesh']:<8} {s['upright_views']:>8} {100 * s['upright_covered']:>11.2f} "
              f"{s['worst_coverage_ratio']:>15.4f} {100 * s['views_deviation']:>10.1f} {s['default_over_best']:>12.3f} "
              f"{'all' if s['all_connected'] else 'NOT all':>9} {s['max_covering_seconds']:>11.2f}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"rows": rows, "summary": summary, "samples": args.samples, "candidates": args.candidates,
                       "best_time": args.best_time}, fh, indent=1)


if __name__ == "__main__":
    main()
