"""SparseBoolMatrix benchmark: the patch-culled, batched evaluation against a straightforward per-view loop.

For Suzanne and for the bunny and the bowl of ../shared/data/meshes it prints samples, candidates, pairs,
rays cast, seconds per stage and peak memory, and the speed ratio against the baseline: a per-view loop with
every constraint vectorized over the samples of one view, then one Blender BVH ray per surviving sample and
emitter. The baseline runs in the same process on a subset of the views; its time is scaled to all views,
and its columns are compared with ours.

    .venv/bin/python benchmarks/measurability.py [--data ../shared/data] [--samples 2000] [--candidates 2000]
                                                 [--baseline-views 200] [--large]
"""

import argparse
import importlib
import importlib.util
import os
import sys
import time
import tracemalloc

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)


def load_extension():
    spec = importlib.util.spec_from_file_location("_scan_planner_bench_launcher", os.path.join(ROOT, "addon", "cli.py"))
    launcher = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(launcher)
    pkg = launcher.load_package("_scan_planner_bench")
    return lambda name: importlib.import_module(f"{pkg.__name__}.{name}")


mod = load_extension()
import bpy  # noqa: E402  (after the extension: the same bpy the extension uses)

target = mod("addon.target")
bvh = mod("addon.raycast_bvh")
sampling, candidates, measurability, raycast, sensors = (mod(f"core.{n}") for n in (
    "sampling", "candidates", "measurability", "raycast", "sensors"))


def load_mesh(name, data):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    if name == "suzanne":
        bpy.ops.mesh.primitive_monkey_add()
        ob = bpy.context.active_object
        ob.scale = (0.1, 0.1, 0.1)                 # 0.27 m wide, like the demo
        bpy.context.view_layer.update()
        return target.target_mesh([ob], "suzanne")
    path = os.path.join(data, "meshes", name)
    if not os.path.exists(path):
        raise SystemExit(f"benchmark data not found: {path} (pass --data)")
    return target.target_mesh(target.import_mesh_file(path), name)


def baseline(samples, cands, sensor, tree, eps, views):
    """Per view: constraints vectorized over all samples, then one BVH ray per survivor and emitter."""
    p, n = samples.points, samples.normals
    cast = tree.ray_cast
    columns, rays = {}, 0
    for j in views:
        o, a, u = cands.position[j], cands.direction[j], cands.up[j]
        k = len(p)
        ok = measurability.pair_constraints(sensor, p, n, np.tile(o, (k, 1)), np.tile(a, (k, 1)), np.tile(u, (k, 1)))
        emitters = [o]
        if sensor.type == "triangulation":
            emitters.append(o + sensor.baseline * np.cross(a, u))
        rows = np.flatnonzero(ok)
        for q in emitters:
            keep = []
            for i in rows:
                w = p[i] - q
                length = float(np.linalg.norm(w))
                rays += 1
                hit = cast(q.tolist(), (w / length).tolist(), length - eps) if length > eps else (None, None, None)
                if hit[2] is None:
                    keep.append(i)
            rows = np.array(keep, dtype=np.int64)
        columns[j] = rows
    return columns, rays


def run_ours(samples, cands, sensor, caster, eps):
    """Timed run, then a second run under tracemalloc for the peak (tracing slows Python objects down)."""
    t = time.perf_counter()
    m = measurability.compute(samples, cands, sensor, caster, eps)
    seconds = time.perf_counter() - t
    tracemalloc.start()
    measurability.compute(samples, cands, sensor, caster, eps)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return m, seconds, peak


def row(cells, widths):
    return "  ".join(str(c).rjust(w) for c, w in zip(cells, widths))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=os.path.join(ROOT, "..", "shared", "data"))
    ap.add_argument("--samples", type=int, default=2000)
    ap.add_argument("--candidates", type=int, default=2000)
    ap.add_argument("--baseline-views", type=int, default=200)
    ap.add_argument("--meshes", nargs="+", default=["suzanne", "stanford_bunny.obj", "ycb_024_bowl.obj"])
    ap.add_argument("--large", action="store_true", help="also 10,000 samples x 10,000 candidates on the bunny")
    args = ap.parse_args(argv)
    sensor = sensors.preset("desktop-triangulation")
    embree_ok, embree_msg = raycast.embree_status()
    if not embree_ok:
        print(f"note: {embree_msg}; Embree rows skipped")
    head = ["mesh", "faces", "samples", "cands", "backend", "pairs", "after cull", "after tests", "rays",
            "cull s", "tests s", "rays s", "total s", "peak MB", "base s", "ratio", "same"]
    widths = [18, 7, 7, 6, 7, 10, 10, 11, 9, 7, 7, 7, 8, 8, 8, 7, 5]
    print(f"sensor {sensor.preset}; baseline: per-view loop with one BVH ray per survivor and emitter on "
          f"{args.baseline_views} views, time scaled to all views")
    print(row(head, widths))
    plans = [(m, args.samples, args.candidates) for m in args.meshes]
    if args.large:
        plans.append(("stanford_bunny.obj", 10_000, 10_000))
    for name, n_samples, n_cands in plans:
        mesh = load_mesh(name, args.data)
        samples = sampling.sample_surface(mesh, n_samples, seed=0)
        cands = candidates.generate("normal-offset", mesh, sensor, n_cands, seed=0)
        tree = bvh.BVHRayCaster(mesh.vertices, mesh.faces)
        subset = np.linspace(0, n_cands - 1, min(args.baseline_views, n_cands)).astype(int)
        base_s = None
        if n_cands == args.candidates:
            t = time.perf_counter()
            base_cols, base_rays = baseline(samples, cands, sensor, tree.tree, mesh.epsilon, subset)
            base_s = (time.perf_counter() - t) * n_cands / len(subset)
        backends = [tree] + ([raycast.EmbreeRayCaster(mesh.vertices, mesh.faces)] if embree_ok else [])
        if n_cands != args.candidates:
            backends = backends[-1:]
        for caster in backends:
            m, seconds, peak = run_ours(samples, cands, sensor, caster, mesh.epsilon)
            st = m.stats
            same = "-"
            ratio = "-"
            if base_s is not None:
                same = "yes" if all(np.array_equal(np.sort(base_cols[j]), m.column(j)) for j in subset) else "NO"
                ratio = f"{base_s / seconds:.1f}x"
            print(row([name[:18], len(mesh.faces), n_samples, n_cands, caster.name, st["pairs_total"],
                       st["pairs_after_culling"], st["pairs_after_tests"], st["rays_cast"],
                       f"{st['seconds_culling']:.2f}", f"{st['seconds_tests']:.2f}",
                       f"{st['seconds_visibility']:.2f}", f"{seconds:.2f}", f"{peak / 1e6:.0f}",
                       f"{base_s:.2f}" if base_s is not None else "-", ratio, same], widths))
            sys.stdout.flush()


if __name__ == "__main__":
    main()
