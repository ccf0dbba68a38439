"""Hierarchical measurability benchmark (issue 10): straightforward, culling and hierarchical, BVH and Embree.

What is measured: the measurability matrix of one case's samples x candidates, computed by each method on
two ray-casting backends, each (case, method, backend) in its own child process:

- straightforward  benchmarks/straightforward.py: per candidate view, the contract's constraints
                   (core.measurability.pair_constraints) vectorized over all samples, then one visibility ray
                   per surviving pair from the laser (core.raycast.segments_free) and, for triangulation, one
                   from the camera (measurability.camera_positions) for the pairs the laser sees: the
                   contract's per-pair definition, the baseline every speed-up is against;
- culling          measurability.compute without a mesh (patch culling, exact tests, rays for the survivors;
                   the code of issue 10's table): method="culling" when compute has a `method` parameter,
                   else compute without it;
- occlusion        measurability.compute(..., mesh=mesh), as core/pipeline.py calls it since aed4cc7: the
                   culling, then (position, patch) blocks proven hidden behind one planar occluder by one
                   probe ray each (core/occlusion.py); "not available" where compute takes no mesh;
- hierarchical     measurability.compute(..., method="hierarchical") (Low & Lastra 2006; with mesh= too when
                   compute takes one); "not available" while compute has no `method` parameter.

Backends: bvh (Blender's BVH tree, addon/raycast_bvh.py through scale.make_caster, one Python call a ray)
and embree (core.raycast.EmbreeRayCaster); numpy (brute force) for small checks.

Cases (samples x candidates; the project's own samples, core.sampling.sample_surface(mesh, n, seed=0), and
candidates, core.candidates.generate(method, mesh, sensor, count, seed=0, caster), sensor presets of
core/sensors.py):

- bunny-2000    ../shared/data/meshes/stanford_bunny.obj, desktop-triangulation, normal-offset: 2,000 x 2,000
- bunny-5000    the same, 5,000 x 5,000; straightforward on 500 seeded views only, scaled (below)
- bunny-10000   the same, 10,000 x 10,000; straightforward on 500 seeded views only, scaled (below)
- igea-2000     igea_triangles.ply (269k faces, 0.1 m), desktop-triangulation, normal-offset: 2,000 x 2,000
- cornell-2000  cornell_box.obj (a 2 m room with two blocks, open front; turned Y-up -> Z-up as Blender's OBJ
                import does: x, y, z -> x, -z, y), phase-shift-tls, tripod-grid: 2,000 x 300
- floor-20000   benchmarks/scenes.floor_of_rooms(seed=0), phase-shift-tls, tripod-grid: 20,000 x 3,000
- --quick       bunny-500 (500 x 500), cornell-1000 (1,000 x 100), floor-3000 (3,000 x 450)

Meshes are read with trimesh.load(path, process=False) and core.mesh.TargetMesh.from_arrays (cleaned as
the planner cleans them). A first child makes each case's inputs once (samples, candidates, the cleaned
mesh; tripod-grid candidates with the Embree caster, else numpy) and writes them to a temporary .npz, so
every method and backend sees the very same inputs and a child's memory is not the sampler's. The parent
computes nothing large itself (the matrix comparisons run in children too): on Linux a spawned child's
ru_maxrss starts at its parent's resident size at the spawn.

Each child loads the inputs, builds its caster and casts one ray (Embree builds its scene on the first
query), then times the method alone: "seconds" is time.perf_counter around the one call, "cpu s" the child's
time.process_time over it (user + system CPU of all its threads: less disturbed than the wall time when
other work shares the machine); with --repeat N the fastest of N runs (and the least CPU), each in a fresh
child. "peak MB" is the
child's resource.getrusage(RUSAGE_SELF).ru_maxrss at the end (inputs, caster and, for bvh, bpy included);
"+MB" is how far the method raised it above what the child held before the call. "rays" is the rays cast
(matrix.stats["rays_cast"]), "rays/pair" rays per measurable pair. A child is killed after --case-limit
seconds and reported as "> S".

The matrices come back through temporary .npz files (indptr, indices); "diff" is the number of (sample,
view) pairs in one of the method's and straightforward's matrices but not the other, on the same backend,
and "diff %" that as a share of straightforward's measurable pairs (issue 10 allows at most 0.5%, at
constraint boundaries only). "speed-up" is straightforward seconds / the method's, on the same backend.

Estimates: where straightforward has a view subset (bunny-10000: 500 views; --straightforward-views N for
any case), it evaluates those views only, seeded (numpy default_rng(seed).choice); its seconds, rays and
measurable pairs are scaled by views / subset and marked "est.", and the diff is over the subset's columns.

    .venv/bin/python benchmarks/hierarchical.py [--quick] [--cases NAME ...] [--data ../shared/data]
                                                [--backends bvh embree] [--methods straightforward culling
                                                occlusion hierarchical] [--straightforward-views N] [--repeat N]
                                                [--case-limit S] [--json OUT]
    .venv/bin/python benchmarks/hierarchical.py --verify     # straightforward against tests/reference.py

--verify evaluates bunny 300 x 200 in this process with straightforward on Embree and on
core.raycast.NumpyRayCaster and compares it with tests/reference.py's reference_matrix (its own brute-force
Moeller-Trumbore, sharing no code with core/), and with measurability.compute on the same caster (about
10 minutes on 2 cores: the reference and NumpyRayCaster test every ray against all 69,451 faces).
"""

from __future__ import annotations

import argparse
import datetime
import inspect
import json
import os
import platform
import sys
import tempfile
import time
import traceback

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
for _p in (ROOT, HERE):
    if _p not in sys.path:
        sys.path.insert(0, _p)     # a benchmark script: core as a top-level package, and its sibling modules

from scale import _run_child, code_state, fmt_s, make_caster, peak_mb, table

# scene: (mesh file or generator, sensor preset, candidate method)
SCENES = {
    "bunny": ("stanford_bunny.obj", "desktop-triangulation", "normal-offset"),
    "igea": ("igea_triangles.ply", "desktop-triangulation", "normal-offset"),
    "cornell": ("cornell_box.obj", "phase-shift-tls", "tripod-grid"),
    "floor": ("scenes.floor_of_rooms", "phase-shift-tls", "tripod-grid"),
}
# case: (scene, samples, candidates, straightforward views or None for all), in the order they run
CASES = {
    "bunny-2000": ("bunny", 2000, 2000, None),
    "bunny-5000": ("bunny", 5000, 5000, 500),
    "bunny-10000": ("bunny", 10_000, 10_000, 500),
    "igea-2000": ("igea", 2000, 2000, None),
    "cornell-2000": ("cornell", 2000, 300, None),
    "floor-20000": ("floor", 20_000, 3000, None),
    "bunny-500": ("bunny", 500, 500, None),
    "cornell-1000": ("cornell", 1000, 100, None),
    "floor-3000": ("floor", 3000, 450, None),
}
QUICK = ["bunny-500", "cornell-1000", "floor-3000"]
FULL = [name for name in CASES if name not in QUICK]
METHODS = ("straightforward", "culling", "occlusion", "hierarchical")
# issue 10's targets: (case, backend) -> seconds the hierarchical method is to stay under
TARGETS = {("bunny-10000", "bvh"): 20.0, ("floor-20000", "embree"): 5.0}


def load_scene(scene: str, data: str):
    """The scene's cleaned core.mesh.TargetMesh."""
    from core.mesh import TargetMesh
    source = SCENES[scene][0]
    if source == "scenes.floor_of_rooms":
        import scenes
        return scenes.floor_of_rooms(seed=0)
    import trimesh
    path = os.path.join(data, "meshes", source)
    if not os.path.exists(path):
        raise SystemExit(f"benchmark data not found: {path} (pass --data)")
    tm = trimesh.load(path, process=False, force="mesh")
    v = np.asarray(tm.vertices, dtype=np.float64)
    if scene == "cornell":
        v = np.column_stack([v[:, 0], -v[:, 2], v[:, 1]])      # Y-up file -> Z-up, as Blender's OBJ import
    return TargetMesh.from_arrays(v, np.asarray(tm.faces), name=source)


def setup_caster(mesh):
    """A caster for making tripod-grid candidates: Embree when installed, else numpy."""
    from core import raycast
    return raycast.make_caster("embree" if raycast.embree_status()[0] else "numpy", mesh.vertices, mesh.faces)


def make_inputs(name: str, data: str, seed: int = 0):
    """(mesh, samples, candidates, sensor, info) of a case, as the planner makes them."""
    from core import candidates, sampling, sensors
    scene, n_samples, n_cands, _ = CASES[name]
    _, preset, method = SCENES[scene]
    mesh = load_scene(scene, data)
    sensor = sensors.preset(preset)
    t = time.perf_counter()
    samples = sampling.sample_surface(mesh, n_samples, seed=seed)
    t_samples = time.perf_counter() - t
    t = time.perf_counter()
    cands = candidates.generate(method, mesh, sensor, n_cands, seed, setup_caster(mesh)
                                if method == "tripod-grid" else None)
    t_cands = time.perf_counter() - t
    info = {"case": name, "scene": scene, "mesh": mesh.name, "faces": len(mesh.faces),
            "diagonal": float(mesh.diagonal), "eps": float(mesh.epsilon), "sensor": preset,
            "candidate_method": method, "layout": cands.layout, "samples": len(samples),
            "candidates": len(cands), "candidates_requested": int(n_cands),
            "seconds_sampling": t_samples, "seconds_candidates": t_cands}
    return mesh, samples, cands, sensor, info


def save_inputs(path, mesh, samples, cands, info):
    back = samples.back if samples.back is not None else np.zeros(0, dtype=bool)
    np.savez(path, vertices=mesh.vertices, faces=mesh.faces, two_sided=mesh.two_sided, points=samples.points,
             normals=samples.normals, weights=samples.weights, sample_faces=samples.faces, back=back,
             has_back=samples.back is not None, position=cands.position, direction=cands.direction, up=cands.up,
             info=json.dumps(info))


def load_inputs(path):
    """(TargetMesh, SurfaceSamples, Candidates, Sensor, info) from save_inputs (the mesh as cleaned then)."""
    from core import sensors
    from core.candidates import Candidates
    from core.mesh import TargetMesh
    from core.sampling import SurfaceSamples
    z = np.load(path)
    info = json.loads(str(z["info"]))
    samples = SurfaceSamples(z["points"], z["normals"], z["weights"], z["sample_faces"],
                             z["back"] if bool(z["has_back"]) else None)
    cands = Candidates(z["position"], z["direction"], z["up"], info["candidate_method"],
                       float(sensors.preset(info["sensor"]).standoff), info["layout"])
    mesh = TargetMesh(z["vertices"], z["faces"], name=info["mesh"], two_sided=z["two_sided"])
    return mesh, samples, cands, sensors.preset(info["sensor"]), info


def compute_parameters() -> set:
    """The parameter names of measurability.compute (`method` once the hierarchical evaluation exists)."""
    from core import measurability
    return set(inspect.signature(measurability.compute).parameters)


def has_method_parameter() -> bool:
    """Whether measurability.compute takes `method` (the hierarchical evaluation exists)."""
    return "method" in compute_parameters()


def available(method: str) -> bool:
    """Whether `method` can run with today's measurability.compute."""
    if method == "hierarchical":
        return has_method_parameter()
    if method == "occlusion":
        return "mesh" in compute_parameters()
    return True


def straightforward_views(n_views: int, subset, seed: int):
    """The seeded, sorted subset of views straightforward evaluates, or None for all."""
    if subset is None or subset >= n_views:
        return None
    return np.sort(np.random.default_rng(seed).choice(n_views, int(subset), replace=False))


def run_method(method, samples, cands, sensor, caster, eps, views=None, mesh=None, proof_min_segments=None):
    """The matrix by `method`.

    'straightforward' (benchmarks/straightforward.py); 'culling': compute as the pipeline calls it
    (method="culling" when compute takes `method`); 'hierarchical': compute(method="hierarchical"), with
    mesh= too when compute takes `mesh`; 'occlusion': compute(mesh=mesh), the culling with the probe rays
    of core/occlusion.py (method="culling" when compute takes `method`).
    """
    from core import measurability
    if method == "straightforward":
        from straightforward import straightforward_matrix
        return straightforward_matrix(samples, cands, sensor, caster, eps, views=views)
    if not available(method):
        raise RuntimeError(f"measurability.compute({', '.join(sorted(compute_parameters()))}): "
                           f"'{method}' is not available")
    params = compute_parameters()
    kw = {}
    if "method" in params:
        kw["method"] = "hierarchical" if method == "hierarchical" else "culling"
    if method in ("hierarchical", "occlusion") and "mesh" in params:
        kw["mesh"] = mesh
    if method == "hierarchical" and proof_min_segments is not None:
        kw["proof_min_segments"] = proof_min_segments
    return measurability.compute(samples, cands, sensor, caster, eps, **kw)


def plain(x):
    """`x` with numpy scalars and arrays made JSON values (for stats['hierarchy'])."""
    if isinstance(x, dict):
        return {str(k): plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [plain(v) for v in x]
    if isinstance(x, np.ndarray):
        return plain(x.tolist())
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return float(x)
    return x if x is None or isinstance(x, str) else repr(x)


def _method_worker(conn, inputs_path, method, backend, views, proof_min_segments, out_path):
    """Child: one method on one backend; sends ('started',), then ('done', result) or ('error', text)."""
    try:
        mesh, samples, cands, sensor, info = load_inputs(inputs_path)
        caster = make_caster(backend, mesh)
        t = time.perf_counter()
        caster.first_hit(np.zeros((1, 3)), np.array([[0.0, 0.0, 1.0]]), np.array([1.0]))  # Embree's lazy build
        warm = time.perf_counter() - t
        before = peak_mb()
        conn.send(("started",))
        t, c = time.perf_counter(), time.process_time()
        m = run_method(method, samples, cands, sensor, caster, info["eps"], views, mesh, proof_min_segments)
        seconds, cpu = time.perf_counter() - t, time.process_time() - c
        peak = peak_mb()
        np.savez(out_path, indptr=m.indptr, indices=m.indices, n_rows=m.n_rows)
        st = m.stats
        conn.send(("done", {
            "nnz": int(m.nnz), "rays": int(st.get("rays_cast", -1)), "seconds": seconds, "cpu": cpu,
            "peak_mb": peak, "peak_mb_before": before, "first_ray_s": warm, "backend": getattr(caster, "name", backend),
            "views_evaluated": int(st.get("views_evaluated", m.n_cols)),
            "stats": {k: plain(v) for k, v in st.items() if k != "hierarchy"},
            "hierarchy": plain(st["hierarchy"]) if "hierarchy" in st else None,
        }))
    except BaseException:  # noqa: BLE001  (any failure goes back to the parent as text)
        conn.send(("error", traceback.format_exc()))
    finally:
        conn.close()


def run_repeated(repeat, args, limit):
    """`_method_worker(*args)` `repeat` times, each in a fresh child: (status, the fastest run's payload with
    every run's seconds in 'seconds_runs' and the least CPU seconds of all runs in 'cpu', wall). Stops at the
    first run that does not finish."""
    best, runs, cpus, wall = None, [], [], 0.0
    for _ in range(max(1, repeat)):
        status, payload, w = _run_child(_method_worker, args, limit=limit, start_timeout=600)
        wall += w
        if status != "done":
            return status, payload, wall
        runs.append(payload["seconds"])
        cpus.append(payload["cpu"])
        if best is None or payload["seconds"] < best["seconds"]:
            best = payload
            os.replace(args[-1], args[-1] + ".best.npz")
    os.replace(args[-1] + ".best.npz", args[-1])
    best.update(seconds_runs=runs, cpu_runs=cpus, cpu=min(cpus))
    return "done", best, wall


def _inputs_worker(conn, name, data, seed, path):
    """Child: a case's inputs (make_inputs) written to `path`; sends ('done', info) or ('error', text).

    In a child so that the parent stays small: on Linux a spawned child's ru_maxrss starts at its parent's
    resident size (fork copies it, exec keeps the high-water mark), so a parent that had sampled 20,000
    points would raise the peak of every later child.
    """
    try:
        mesh, samples, cands, _, info = make_inputs(name, data, seed)
        save_inputs(path, mesh, samples, cands, info)
        conn.send(("done", info))
    except BaseException:  # noqa: BLE001  (any failure goes back to the parent as text)
        conn.send(("error", traceback.format_exc()))
    finally:
        conn.close()


def _compare_worker(conn, jobs):
    """Child: {key: difference(a, b, views)} for jobs (key, a_path, b_path, views); in a child as above."""
    try:
        conn.send(("done", {key: difference(a, b, None if views is None else np.asarray(views))
                            for key, a, b, views in jobs}))
    except BaseException:  # noqa: BLE001  (any failure goes back to the parent as text)
        conn.send(("error", traceback.format_exc()))
    finally:
        conn.close()


def compare(jobs):
    """The differences of saved matrices, computed in a child (an empty dict when it fails)."""
    if not jobs:
        return {}
    status, payload, _ = _run_child(_compare_worker, (jobs,))
    if status != "done":
        sys.stderr.write(f"comparison: {status}\n{payload}\n")
        return {}
    return payload


def load_matrix(path):
    z = np.load(path)
    return z["indptr"], z["indices"], int(z["n_rows"])


def pair_keys(indptr, indices, n_rows, views=None):
    """(nnz,) int64 sorted keys column * n_rows + row, of all columns or of `views` only."""
    cols = np.repeat(np.arange(len(indptr) - 1, dtype=np.int64), np.diff(indptr))
    keys = cols * n_rows + indices.astype(np.int64)
    if views is not None:
        keys = keys[np.isin(cols, views)]
    return keys


def difference(a_path, b_path, views=None):
    """(pairs only in a, pairs only in b) of two saved matrices, over `views` (None: all columns)."""
    ka = pair_keys(*load_matrix(a_path), views)
    kb = pair_keys(*load_matrix(b_path), views)
    both = np.intersect1d(ka, kb, assume_unique=True).size
    return int(ka.size - both), int(kb.size - both)


def fmt_n(x):
    return "-" if x is None else f"{x:,.0f}"


HEAD = ["case", "samples", "cands", "backend", "method", "measurable", "rays", "rays/pair", "seconds",
        "cpu s", "peak MB", "+MB", "speed-up", "cpu x", "diff", "diff %"]
WIDTHS = [12, 7, 5, 7, 15, 16, 16, 9, 10, 9, 7, 5, 10, 5, 8, 7]


def speedup(r, base, key="seconds", est_mark=True):
    """Straightforward seconds / the row's (key 'seconds' wall, 'cpu' CPU); '> x' when straightforward was
    killed (wall only)."""
    if r is None or r["status"] != "done" or r["method"] == "straightforward" or base is None:
        return "-"
    if base["status"] == "timeout":
        return f"> {base['limit'] / max(r['seconds'], 1e-9):.1f}x" if key == "seconds" else "-"
    if base["status"] != "done":
        return "-"
    est = "est. " if base.get("estimated") and est_mark else ""
    return f"{est}{base[key + '_all'] / max(r[key], 1e-9):.2f}x"


def row_cells(r, base):
    head = [r["case"], r["samples"], r["candidates"], r["backend"], r["method"]]
    if r["status"] != "done":
        text = {"timeout": f"> {r.get('limit', 0):g} s", "unavailable": "not available"}.get(r["status"], r["status"])
        return head + ["-", "-", "-", text] + ["-"] * 7
    est = "est. " if r.get("estimated") else ""
    diff = r.get("diff")
    return head + [est + fmt_n(r["nnz_all"]), est + fmt_n(r["rays_all"]),
                   f"{r['rays'] / max(r['nnz'], 1):.2f}", est + fmt_s(r["seconds_all"]), est + fmt_s(r["cpu_all"]),
                   f"{r['peak_mb']:.0f}", f"{max(r['peak_mb'] - r['peak_mb_before'], 0):.0f}", speedup(r, base),
                   speedup(r, base, "cpu", False),
                   "-" if diff is None else fmt_n(sum(diff)),
                   "-" if diff is None else f"{100 * sum(diff) / max(r['diff_base'], 1):.3f}"]


def hierarchy_lines(r):
    """Whatever stats['hierarchy'] holds: its scalars on one line, then one line per level."""
    h = r.get("hierarchy")
    if not h:
        return []
    label = f"  {r['case']} {r['backend']} hierarchy:"
    scalars = {k: v for k, v in h.items() if not isinstance(v, (list, dict))}
    out = [label + " " + ", ".join(f"{k} {v:,}" if isinstance(v, int) else f"{k} {v}" for k, v in scalars.items())]
    for k, v in h.items():
        if isinstance(v, list):
            for item in v:
                if isinstance(item, dict):
                    out.append(f"    {k}: " + ", ".join(f"{a} {b:,}" if isinstance(b, int) else f"{a} {b}"
                                                      for a, b in item.items()))
                else:
                    out.append(f"    {k}: {item}")
        elif isinstance(v, dict):
            out.append(f"    {k}: " + ", ".join(f"{a} {b}" for a, b in v.items()))
    return out


def summary(results, backends, methods):
    """One row per (case, backend): each method's seconds and speed-up, and hierarchical against culling."""
    others = [m for m in methods if m != "straightforward"]
    head = ["case", "backend"] + [f"{m} s" for m in methods] + [f"{m} x" for m in others] \
        + [f"{m} x bvh-sf" for m in others]
    widths = [12, 7] + [max(19, len(m) + 2) for m in methods] + [max(17, len(m) + 2) for m in others] \
        + [max(17, len(m) + 9) for m in others]
    if "culling" in methods and "hierarchical" in methods:
        head += ["hier / culling"]
        widths += [14]
    head += ["planner's target"]
    widths += [28]
    rows = []
    for case in dict.fromkeys(r["case"] for r in results):
        for backend in backends:
            by = {r["method"]: r for r in results if r["case"] == case and r["backend"] == backend}
            if not by:
                continue

            def secs(m, by=by):
                r = by.get(m)
                if r is None:
                    return "-"
                if r["status"] == "done":
                    est = "est. " if r.get("estimated") else ""
                    return f"{est}{fmt_s(r['seconds_all'])} / {fmt_s(r['cpu_all'])}"
                return {"timeout": f"> {r.get('limit', 0):g}", "unavailable": "n/a"}.get(r["status"], r["status"])
            base = by.get("straightforward")
            bvh_base = next((r for r in results if r["case"] == case and r["backend"] == "bvh"
                             and r["method"] == "straightforward"), None)
            def both(r, b):
                return f"{speedup(r, b)} / {speedup(r, b, 'cpu', False)}" if r and r["status"] == "done" else "-"
            row = [case, backend] + [secs(m) for m in methods] + [both(by.get(m), base) for m in others] \
                + [both(by.get(m), bvh_base) for m in others]
            if "culling" in methods and "hierarchical" in methods:
                cul, hie = by.get("culling"), by.get("hierarchical")
                ratio = "-"
                if cul and hie and cul["status"] == hie["status"] == "done":
                    ratio = f"{cul['seconds'] / max(hie['seconds'], 1e-9):.2f}x"
                row += [ratio]
            # Issue 10's bound, on the row of the method the planner runs there (measurability.auto_method
            # with the mesh: the hierarchical proofs, or culling with the probes, the "occlusion" row).
            target = "-"
            if (case, backend) in TARGETS:
                any_row = next(iter(by.values()))
                planner = planner_method(backend, any_row["samples"], any_row["candidates"])
                limit, r = TARGETS[(case, backend)], by.get(planner)
                target = f"< {limit:g} s ({planner})"
                if r and r["status"] == "done":
                    target += ": " + ("met" if r["seconds"] < limit else "NOT met")
            row += [target]
            rows.append(row)
    return table(rows, head, widths)


def planner_method(backend: str, samples: int, candidates: int) -> str:
    """The benchmark's method name for what the planner runs on this backend and size (with the mesh)."""
    from core import measurability
    chosen = measurability.auto_method(backend, samples, candidates, True)
    return "occlusion" if chosen == "culling" else chosen


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=os.path.join(ROOT, "..", "shared", "data"))
    ap.add_argument("--cases", nargs="+", metavar="NAME", help=f"cases to run (from {', '.join(CASES)})")
    ap.add_argument("--quick", action="store_true", help=f"small cases only: {', '.join(QUICK)}")
    ap.add_argument("--backends", nargs="+", choices=("bvh", "embree", "numpy"), default=["bvh", "embree"])
    ap.add_argument("--methods", nargs="+", choices=METHODS, default=list(METHODS),
                    help="default all: straightforward culling occlusion hierarchical (occlusion = "
                         "compute(mesh=...), where compute takes a mesh: core/occlusion.py)")
    ap.add_argument("--straightforward-views", type=int, metavar="N",
                    help="straightforward on N seeded views of every case, scaled (default: 500 on bunny-10000, "
                         "else all)")
    ap.add_argument("--repeat", type=int, default=1, metavar="N",
                    help="run each (case, backend, method) N times, each in a fresh child, and report the fastest "
                         "(default 1; the machine is shared)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--proof-min-segments", type=int, metavar="K",
                    help="hierarchical: try a block's shaft from K segments that need rays on (1: every shaft, "
                         "the fewest rays; default measurability.proof_min_segments_for(kernels))")
    ap.add_argument("--case-limit", type=float, default=0.0, metavar="SECONDS",
                    help="kill a child after this many seconds of its method (default: no limit)")
    ap.add_argument("--json", metavar="OUT", help="write every result as JSON")
    ap.add_argument("--verify", action="store_true",
                    help="only check straightforward against tests/reference.py on bunny 300 x 200")
    args = ap.parse_args(argv)
    if args.verify:
        return verify(os.path.abspath(args.data))
    names = args.cases or (QUICK if args.quick else FULL)
    unknown = [n for n in names if n not in CASES]
    if unknown:
        ap.error(f"unknown case(s) {', '.join(unknown)} (choose from {', '.join(CASES)})")
    from core import raycast
    backends = list(args.backends)
    if "embree" in backends and not raycast.embree_status()[0]:
        print(f"note: {raycast.embree_status()[1]}; Embree rows skipped")
        backends.remove("embree")
    hier_ok = has_method_parameter()
    state = code_state()
    print(f"hierarchical measurability benchmark {datetime.datetime.now().isoformat(timespec='seconds')}: commit "
          f"{state['commit']}, core files modified in the working tree: {', '.join(state['core_modified']) or 'none'}")
    params = compute_parameters()
    print(f"python {platform.python_version()}, numpy {np.__version__}, {os.cpu_count()} CPUs; backends "
          f"{', '.join(backends)}; methods {', '.join(args.methods)}; measurability.compute "
          + ("takes method=" if hier_ok else "has no `method` parameter: culling = compute(), hierarchical not "
             "available") + ("; it takes mesh= (core/occlusion.py)" if "mesh" in params else ""))
    from core import compiled, measurability
    # Older commits (worktrees compared in the same session) had one patch size and shaft rule for both, or
    # none (before 58d10af).
    numpy_rule = (getattr(measurability, "PROOF_PATCH_SIZE", None), getattr(measurability, "PROOF_MIN_SEGMENTS", 1))
    compiled_rule = (getattr(measurability, "PROOF_PATCH_SIZE_COMPILED", numpy_rule[0]),
                     getattr(measurability, "PROOF_MIN_SEGMENTS_COMPILED", numpy_rule[1]))
    if args.proof_min_segments:
        compiled_rule, numpy_rule = (compiled_rule[0], args.proof_min_segments), (numpy_rule[0], args.proof_min_segments)
    print(f"pair stage: {compiled.status()[1]} from {measurability.KERNEL_MIN_PAIRS:,} pairs on; hierarchical "
          f"patches of about {compiled_rule[0]} samples, shafts from {compiled_rule[1]} segments a block with the "
          f"kernels ({numpy_rule[0]} and {numpy_rule[1]} in numpy)")
    print(f"parent resident {peak_mb():.0f} MB (a child's ru_maxrss starts there)")
    print("columns: measurable = pairs in the matrix; rays = visibility rays cast; seconds = the method's call; "
          "cpu s = its CPU seconds (process_time); peak MB = the child's ru_maxrss, +MB = the method's rise of it; "
          "speed-up = straightforward s / s, same backend, cpu x the same on CPU seconds; diff = pairs in one "
          "matrix and not straightforward's, diff % of straightforward's pairs; "
          "est. = straightforward on a view subset, scaled")
    print(table([], HEAD, WIDTHS))
    sys.stdout.flush()
    results, failed = [], []
    tmpdir = tempfile.mkdtemp(prefix="hier_bench_")
    try:
        for name in names:
            t = time.perf_counter()
            inputs_path = os.path.join(tmpdir, f"{name}-inputs.npz")
            status, info, _ = _run_child(_inputs_worker, (name, args.data, args.seed, inputs_path))
            if status != "done":
                sys.stderr.write(f"{name} inputs: {status}\n{info}\n")
                failed.append({"case": name, "status": status, "detail": info})
                continue
            n_cands = info["candidates"]
            subset = args.straightforward_views if args.straightforward_views else CASES[name][3]
            views = straightforward_views(n_cands, subset, args.seed)
            scale = n_cands / len(views) if views is not None else 1.0
            info["inputs_s"] = time.perf_counter() - t
            print(f"[{name}: {info['mesh']}, {info['faces']:,} faces, {info['sensor']}, {info['candidate_method']}"
                  + (f" {info['layout']}" if info["layout"] else "")
                  + f", {info['samples']:,} samples x {info['candidates']:,} candidates, eps {info['eps']:.3g} m; "
                  f"inputs {info['inputs_s']:.1f} s" + (f"; straightforward on {len(views)} of "
                                                         f"{n_cands:,} views, x{scale:g}" if views is not None
                                                         else "") + "]")
            sys.stdout.flush()
            for backend in backends:
                case_rows = []
                for method in args.methods:
                    r = dict(info, backend=backend, method=method, limit=args.case_limit)
                    out_path = os.path.join(tmpdir, f"{name}-{backend}-{method}.npz")
                    if not available(method):
                        r["status"] = "unavailable"
                    else:
                        v = views if method == "straightforward" else None
                        status, payload, wall = run_repeated(
                            args.repeat, (inputs_path, method, backend, v, args.proof_min_segments, out_path),
                            args.case_limit)
                        r.update(status=status, wall=wall)
                        if status == "done":
                            r.update(payload)
                            r["matrix"] = out_path
                            k = scale if v is not None else 1.0
                            r.update(estimated=v is not None, views=None if v is None else [int(x) for x in v],
                                     nnz_all=r["nnz"] * k, rays_all=r["rays"] * k, seconds_all=r["seconds"] * k,
                                     cpu_all=r["cpu"] * k)
                        elif payload:
                            r["detail"] = payload
                            sys.stderr.write(f"{name} {backend} {method}: {status}\n{payload}\n")
                    case_rows.append(r)
                base = next((r for r in case_rows if r["method"] == "straightforward"), None)
                if base is not None and base["status"] == "done":
                    sub = base["views"] if base["estimated"] else None
                    jobs = [(r["method"], r["matrix"], base["matrix"], sub) for r in case_rows
                            if r is not base and r["status"] == "done"]
                    diffs = compare(jobs)
                    for r in case_rows:
                        if r["method"] in diffs:
                            r["diff"], r["diff_base"] = diffs[r["method"]], base["nnz"]
                for r in case_rows:
                    print(table([row_cells(r, base)], HEAD, WIDTHS).splitlines()[1])
                    for line in hierarchy_lines(r):
                        print(line)
                    sys.stdout.flush()
                results += case_rows
            # straightforward on the two backends: how much float32 Embree and float64 BVH differ
            sf = {r["backend"]: r for r in results if r["case"] == name and r["method"] == "straightforward"
                  and r["status"] == "done"}
            if len(sf) >= 2:
                (b1, r1), (b2, r2) = list(sf.items())[:2]
                d = compare([("d", r1["matrix"], r2["matrix"], r1["views"] if r1["estimated"] else None)])["d"]
                info_line = (f"  {name}: straightforward {b1} vs {b2}: {d[0]:,} pairs only in {b1}, {d[1]:,} only "
                             f"in {b2} ({100 * sum(d) / max(r1['nnz'], 1):.3f}%)")
                for r in sf.values():
                    r["backend_diff"] = list(d)
                print(info_line)
            for f in os.listdir(tmpdir):
                os.remove(os.path.join(tmpdir, f))
    finally:
        for f in os.listdir(tmpdir):
            os.remove(os.path.join(tmpdir, f))
        os.rmdir(tmpdir)
    print()
    print("seconds as wall / CPU (the child's process_time: less disturbed by other work on the machine); "
          "speed-ups, wall / CPU, against straightforward on the same backend (x = straightforward s / s) and against "
          "straightforward on BVH (x bvh-sf, as issue 10's table: 1.44x BVH, 4.55x Embree for culling on bunny "
          "2,000 x 2,000); hier / culling = culling s / hierarchical s; planner's target = issue 10's bound on "
          "the method the planner runs there (measurability.auto_method)")
    print(summary(results, backends, args.methods))
    if args.json:
        for r in results:
            r.pop("matrix", None)
        doc = {"created": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"), "code": state,
               "options": {"data": os.path.abspath(args.data), "backends": backends, "methods": args.methods,
                           "seed": args.seed, "case_limit": args.case_limit,
                           "straightforward_views": args.straightforward_views},
               "python": platform.python_version(), "numpy": np.__version__, "cpus": os.cpu_count(),
               "hierarchical_available": hier_ok, "parent_peak_mb": peak_mb(), "results": results,
               "failed_cases": failed}
        with open(args.json, "w") as fh:
            json.dump(doc, fh, indent=1)
        print(f"results written to {args.json}")


def verify(data, n_samples=300, n_cands=200):
    """Straightforward against tests/reference.py and measurability.compute on bunny 300 x 200."""
    sys.path.insert(0, os.path.join(ROOT, "tests"))
    from reference import moller_trumbore_first_hit, reference_matrix

    from core import candidates, raycast, sampling, sensors
    mesh = load_scene("bunny", data)
    sensor = sensors.preset("desktop-triangulation")
    samples = sampling.sample_surface(mesh, n_samples, seed=0)
    cands = candidates.generate("normal-offset", mesh, sensor, n_cands, 0)
    t = time.perf_counter()
    ref = reference_matrix(samples.points, samples.normals, cands.position, cands.direction, cands.up,
                           sensor.to_json(), moller_trumbore_first_hit(mesh.vertices, mesh.faces), mesh.epsilon)
    print(f"bunny {n_samples} x {n_cands}, desktop-triangulation, normal-offset: tests/reference.py "
          f"reference_matrix (brute-force Moeller-Trumbore) {int(ref.sum()):,} measurable pairs, "
          f"{time.perf_counter() - t:.1f} s")
    casters = [raycast.NumpyRayCaster(mesh.vertices, mesh.faces)]
    if raycast.embree_status()[0]:
        casters.append(raycast.EmbreeRayCaster(mesh.vertices, mesh.faces))
    methods = [m for m in METHODS if available(m)]
    ok = True
    for caster in casters:
        got = {}
        for method in methods:
            t = time.perf_counter()
            got[method] = run_method(method, samples, cands, sensor, caster, mesh.epsilon, mesh=mesh).to_dense()
            seconds = time.perf_counter() - t
            d = got[method] != ref
            print(f"  {caster.name:6s} {method:15s} {int(got[method].sum()):7,} pairs, {seconds:6.2f} s; "
                  f"vs reference: {int((got[method] & ~ref).sum())} only here, {int((ref & ~got[method]).sum())} "
                  f"only in the reference")
            if method == "straightforward":
                ok &= not d.any()
        for method in methods[1:]:
            d = got[method] != got["straightforward"]
            print(f"  {caster.name:6s} {method} vs straightforward: {int(d.sum())} pairs differ")
    print("straightforward equals the reference" if ok else "straightforward DIFFERS from the reference")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
