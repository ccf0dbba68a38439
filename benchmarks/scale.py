"""Scale benchmark (issue 8): whole plans from 2,500 to 20,000 samples, covering before and after.

Cases (samples x candidates), registration threshold t_r = 0.2, target coverage 1, seed 0:

- bunny   ../shared/data/meshes/stanford_bunny.obj, preset desktop-triangulation, normal-offset candidates:
          2,500 x 2,500, 5,000 x 5,000, 10,000 x 10,000
- room    benchmarks/scenes.furnished_room (8 x 6 x 3 m), preset phase-shift-tls, tripod-grid candidates
          (what `addon/cli.py plan room.obj --sensor tls` plans): 5,000 x 500, 10,000 x 1,000, 20,000 x 2,000
- floor   benchmarks/scenes.floor_of_rooms (six rooms joined by doorways), the same sensor and candidates:
          5,000 x 750, 10,000 x 1,500, 20,000 x 3,000
- --quick bunny 1,000 x 1,000, room 2,000 x 300, floor 3,000 x 450

Each case runs in its own child process (multiprocessing, spawn) so that the peak memory, read there with
resource.getrusage(RUSAGE_SELF).ru_maxrss, is the case's own. The child runs the pipeline's stages as
core/pipeline.py does (sampling.sample_surface, candidates.generate, measurability.compute,
covering.solve(--solver), default registration-greedy) and then checks the plan's registration graph
independently of the solver (core.registration.sigma_matrix / registration_edges / is_connected).
"plan s" is the wall time of the four stages and that check.

"Before" is benchmarks/baseline_covering.py, the registration-greedy of commit 2a3dc85, run on the very
same matrix (written by the case's child to a temporary .npz) in another child process that is killed
after --baseline-limit seconds of covering and then reported as "> N s". "After" is covering.solve run
the same way, in a fresh child on the same file, so that both sides start from the same process state
(the plan's own covering stage, "in plan s", runs in a process whose heap the matrix computation has
already grown; on one code it differed from the isolated time by up to 2x, either way, on this 2-CPU
machine). The ratio is before / after covering seconds; "same" says whether both chose the same views in
the same order, and the same as the plan.

    .venv/bin/python benchmarks/scale.py [--quick] [--cases NAME ...] [--data ../shared/data]
                                         [--backend embree|auto|numpy|bvh] [--solver registration-greedy]
                                         [--baseline-limit 120] [--no-baseline] [--case-limit S] [--json OUT]

`--backend bvh` is Blender's BVH tree (addon/raycast_bvh.py, loaded from its file after `import bpy`: the
`addon` package itself cannot be imported with the repository root on sys.path, since addon/__init__.py
imports addon/properties.py, which imports `..core` relatively, beyond a top-level package); one Python
call per ray, so it is slow at these sizes.
"""

from __future__ import annotations

import argparse
import datetime
import json
import multiprocessing as mp
import os
import platform
import resource
import subprocess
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

# (scene, samples, candidates) by case name, in the order they run.
CASES = {
    "bunny-2500": ("bunny", 2500, 2500),
    "bunny-5000": ("bunny", 5000, 5000),
    "bunny-10000": ("bunny", 10_000, 10_000),
    "room-5000": ("room", 5000, 500),
    "room-10000": ("room", 10_000, 1000),
    "room-20000": ("room", 20_000, 2000),
    "floor-5000": ("floor", 5000, 750),
    "floor-10000": ("floor", 10_000, 1500),
    "floor-20000": ("floor", 20_000, 3000),
    "bunny-1000": ("bunny", 1000, 1000),
    "room-2000": ("room", 2000, 300),
    "floor-3000": ("floor", 3000, 450),
}
FULL = [name for name in CASES if name not in ("bunny-1000", "room-2000", "floor-3000")]
QUICK = ["bunny-1000", "room-2000", "floor-3000"]
SCENE_SETUP = {            # sensor preset, candidate method
    "bunny": ("desktop-triangulation", "normal-offset"),
    "room": ("phase-shift-tls", "tripod-grid"),
    "floor": ("phase-shift-tls", "tripod-grid"),
}


def peak_mb() -> float:
    """This process's peak resident memory in MB (ru_maxrss is KiB on Linux, bytes on macOS)."""
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return rss / (1024 * 1024) if sys.platform == "darwin" else rss / 1024


def load_scene(scene: str, data: str):
    if scene == "bunny":
        from nbv_vs_threshold import load_obj
        path = os.path.join(data, "meshes", "stanford_bunny.obj")
        if not os.path.exists(path):
            raise SystemExit(f"benchmark data not found: {path} (pass --data)")
        return load_obj(path)
    import scenes
    return scenes.furnished_room(seed=0) if scene == "room" else scenes.floor_of_rooms(seed=0)


def make_caster(backend: str, mesh):
    from core import raycast
    if backend == "bvh":
        import importlib.util

        import bpy  # noqa: F401  (makes mathutils importable with the bpy wheel)
        path = os.path.join(ROOT, "addon", "raycast_bvh.py")
        spec = importlib.util.spec_from_file_location("_scale_raycast_bvh", path)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        return raycast.make_caster("bvh", mesh.vertices, mesh.faces, bvh_factory=module.BVHRayCaster)
    return raycast.make_caster(backend, mesh.vertices, mesh.faces)


def plan_check(matrix, weights, selected, threshold):
    """(connected, coverage of the coverable area, coverable fraction, plan edges) of a plan, from the matrix."""
    from core import registration
    sigma = registration.sigma_matrix(matrix, selected)
    edges = registration.registration_edges(sigma, threshold)
    connected = registration.is_connected(len(selected), edges)
    coverable = matrix.coverable()
    covered = np.zeros(matrix.n_rows, dtype=bool)
    for j in selected:
        covered[matrix.column(j)] = True
    w = np.asarray(weights, dtype=np.float64)
    cw = float(w[coverable].sum())
    return (bool(connected), float(w[covered].sum()) / max(cw, 1e-300), cw / max(float(w.sum()), 1e-300),
            len(edges))


def _case_worker(conn, name, opts, matrix_path):
    """Child: one whole plan; sends ('done', result) or ('error', text)."""
    try:
        from core import candidates, covering, measurability, sampling, sensors
        scene, n_samples, n_cands = CASES[name]
        preset, method = SCENE_SETUP[scene]
        mesh = load_scene(scene, opts["data"])
        sensor = sensors.preset(preset)
        caster = make_caster(opts["backend"], mesh)
        seed, threshold = opts["seed"], opts["threshold"]
        timing = {}
        t_all = time.perf_counter()
        t = time.perf_counter()
        samples = sampling.sample_surface(mesh, n_samples, seed)
        timing["sampling"] = time.perf_counter() - t
        t = time.perf_counter()
        cands = candidates.generate(method, mesh, sensor, n_cands, seed, caster)
        timing["candidates"] = time.perf_counter() - t
        t = time.perf_counter()
        matrix = measurability.compute(samples, cands, sensor, caster, mesh.epsilon)
        timing["measurability"] = time.perf_counter() - t
        t = time.perf_counter()
        cover = covering.solve(opts["solver"], matrix, samples.weights, opts["target"], threshold, seed=seed)
        timing["covering"] = time.perf_counter() - t
        t = time.perf_counter()
        connected, coverage, coverable, n_edges = plan_check(matrix, samples.weights, cover.selected, threshold)
        timing["check"] = time.perf_counter() - t
        timing["plan"] = time.perf_counter() - t_all
        peak = peak_mb()
        if matrix_path:
            np.savez(matrix_path, indptr=matrix.indptr, indices=matrix.indices, n_rows=matrix.n_rows,
                     weights=samples.weights)
        stats = {k: (float(v) if isinstance(v, (float, np.floating)) else int(v)) for k, v in matrix.stats.items()
                 if isinstance(v, (int, float, np.integer, np.floating))}
        conn.send(("done", {
            "case": name, "scene": scene, "mesh": mesh.name, "faces": len(mesh.faces),
            "area": float(mesh.area), "sensor": preset, "candidate_method": method,
            "layout": getattr(cands, "layout", ""), "backend": getattr(caster, "name", opts["backend"]),
            "samples": len(samples), "candidates_requested": int(n_cands), "candidates": len(cands),
            "nnz": int(matrix.nnz), "seconds": timing, "peak_mb": peak, "views": len(cover.selected),
            "bridges": int(sum(cover.bridges)), "target_met": bool(cover.target_met), "message": cover.message,
            "connected": connected, "plan_edges": n_edges, "coverage": coverage, "coverable": coverable,
            "covering_s_per_mpairs": timing["covering"] / max(matrix.nnz / 1e6, 1e-12),
            "selected": [int(j) for j in cover.selected], "measurability_stats": stats,
        }))
    except BaseException:  # noqa: BLE001  (any failure goes back to the parent as text)
        conn.send(("error", traceback.format_exc()))
    finally:
        conn.close()


def _cover_worker(conn, matrix_path, opts, which):
    """Child: one covering on the saved matrix, 'before' (the 2a3dc85 registration-greedy of
    baseline_covering) or 'after' (covering.solve(opts['solver'])); sends ('started',) then ('done', result).

    Both run in a fresh process on the same loaded arrays, so neither inherits the allocator state of a
    plan (a child that computed the matrix first reuses its freed heap and page-faults less).
    """
    try:
        import baseline_covering

        from core import covering
        from core.sparse import SparseBoolMatrix
        z = np.load(matrix_path)
        matrix = SparseBoolMatrix(z["indptr"], z["indices"], int(z["n_rows"]))
        weights = z["weights"]
        conn.send(("started",))
        t = time.perf_counter()
        if which == "before":
            cover = baseline_covering.registration_greedy(matrix, weights, opts["target"], opts["threshold"])
        else:
            cover = covering.solve(opts["solver"], matrix, weights, opts["target"], opts["threshold"],
                                   seed=opts["seed"])
        seconds = time.perf_counter() - t
        connected, coverage, _, _ = plan_check(matrix, weights, cover.selected, opts["threshold"])
        conn.send(("done", {"seconds": seconds, "views": len(cover.selected), "target_met": bool(cover.target_met),
                            "connected": connected, "coverage": coverage, "peak_mb": peak_mb(),
                            "selected": [int(j) for j in cover.selected]}))
    except BaseException:  # noqa: BLE001  (any failure goes back to the parent as text)
        conn.send(("error", traceback.format_exc()))
    finally:
        conn.close()


def _run_child(target, args, limit=None, start_timeout=None):
    """Run `target(conn, *args)` in a spawned child; returns (status, payload, wall seconds).

    status 'done', 'error', 'died' or 'timeout'. With `start_timeout`, the child first sends ('started',)
    and `limit` counts from then; the child is terminated (by its own pid) when the limit passes.
    """
    ctx = mp.get_context("spawn")
    parent, child = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=target, args=(child, *args), daemon=True)
    t0 = time.perf_counter()
    proc.start()
    child.close()
    try:
        if start_timeout is not None:
            if not parent.poll(start_timeout):
                return "timeout", None, time.perf_counter() - t0
            msg = parent.recv()
            if msg[0] != "started":
                return msg[0], msg[1], time.perf_counter() - t0
            t0 = time.perf_counter()
        if limit is not None and limit > 0:
            ready = parent.poll(limit)
        else:
            ready = True
        if not ready:
            return "timeout", None, time.perf_counter() - t0
        try:
            status, payload = parent.recv()
        except EOFError:
            proc.join()
            return "died", f"exit code {proc.exitcode}", time.perf_counter() - t0
        return status, payload, time.perf_counter() - t0
    finally:
        if proc.is_alive():
            proc.terminate()
        proc.join(10)
        if proc.is_alive():
            proc.kill()
            proc.join()
        parent.close()


def fmt_s(x):
    return "-" if x is None else (f"{x:.0f}" if x >= 100 else f"{x:.1f}" if x >= 10 else f"{x:.2f}")


def table(rows, head, widths):
    out = ["  ".join(h.rjust(w) for h, w in zip(head, widths))]
    out += ["  ".join(str(c).rjust(w) for c, w in zip(r, widths)) for r in rows]
    return "\n".join(out)


MAIN_HEAD = ["case", "samples", "cands", "nnz", "sampl s", "cands s", "meas s", "cover s", "plan s", "peak MB",
             "views", "coverable", "coverage", "connected", "cover s/Mpair"]
MAIN_W = [12, 7, 6, 10, 7, 7, 7, 7, 7, 7, 5, 9, 8, 9, 13]
CMP_HEAD = ["case", "nnz", "before s", "views", "conn", "peak MB", "after s", "views", "conn", "peak MB", "ratio",
            "same", "in plan s"]
CMP_W = [12, 10, 9, 5, 4, 7, 8, 5, 4, 7, 8, 4, 9]


def main_row(r):
    if r.get("status") != "done":
        return [r["case"]] + ["-"] * 3 + [r.get("status_text", r.get("status", "?"))] + ["-"] * 10
    s = r["seconds"]
    views = f"{r['views']}" + ("" if r["target_met"] else "*")
    return [r["case"], r["samples"], r["candidates"], r["nnz"], fmt_s(s["sampling"]), fmt_s(s["candidates"]),
            fmt_s(s["measurability"]), fmt_s(s["covering"]), fmt_s(s["plan"]), f"{r['peak_mb']:.0f}", views,
            f"{100 * r['coverable']:.1f}%", f"{100 * r['coverage']:.1f}%", "yes" if r["connected"] else "NO",
            f"{r['covering_s_per_mpairs']:.2f}"]


def _side(c):
    """before/after cells: seconds, views, connected, peak MB."""
    if c is None:
        return ["skipped", "-", "-", "-"]
    if c["status"] == "timeout":
        return [f"> {c['limit']:g} s", "-", "-", "-"]
    if c["status"] != "done":
        return [c["status"], "-", "-", "-"]
    return [fmt_s(c["seconds"]), c["views"], "yes" if c["connected"] else "NO", f"{c['peak_mb']:.0f}"]


def ratio_and_same(r):
    before, after = r.get("before"), r.get("after")
    if before is None or after is None or after.get("status") != "done":
        return "-", "-"
    if before["status"] == "timeout":
        return f"> {before['limit'] / max(after['seconds'], 1e-9):.1f}x", "-"
    if before["status"] != "done":
        return "-", "-"
    return (f"{before['seconds'] / max(after['seconds'], 1e-9):.1f}x",
            "yes" if before["selected"] == after["selected"] == r["selected"] else "NO")


def cmp_row(r):
    if r.get("status") != "done":
        return [r["case"]] + ["-"] * 12
    return [r["case"], r["nnz"], *_side(r.get("before")), *_side(r.get("after")), *ratio_and_same(r),
            fmt_s(r["seconds"]["covering"])]


def code_state():
    """The commit and whether core/ differs from it (the covering rewrite may be in the working tree)."""
    def git(*a):
        try:
            return subprocess.run(["git", "-C", ROOT, *a], check=False, capture_output=True, text=True,
                                  timeout=20).stdout.rstrip("\n")   # porcelain lines start with a space
        except (OSError, subprocess.SubprocessError):
            return ""
    return {"commit": git("rev-parse", "--short", "HEAD") or "unknown (not a git checkout)",
            "core_modified": [line[3:] for line in git("status", "--porcelain", "--", "core").splitlines()]}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=os.path.join(ROOT, "..", "shared", "data"))
    ap.add_argument("--cases", nargs="+", metavar="NAME", help=f"cases to run (from {', '.join(CASES)})")
    ap.add_argument("--quick", action="store_true", help=f"small cases only: {', '.join(QUICK)}")
    ap.add_argument("--backend", choices=("embree", "auto", "numpy", "bvh"), default="embree")
    ap.add_argument("--solver", default="registration-greedy",
                    help="covering.solve method (default registration-greedy)")
    ap.add_argument("--threshold", type=float, default=0.2, help="registration threshold t_r (default 0.2)")
    ap.add_argument("--target-coverage", type=float, default=1.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--baseline-limit", type=float, default=120.0, metavar="SECONDS",
                    help="kill the baseline covering after this long (default 120)")
    ap.add_argument("--no-baseline", action="store_true", help="do not run the 2a3dc85 covering")
    ap.add_argument("--case-limit", type=float, default=0.0, metavar="SECONDS",
                    help="kill a whole case after this long (default: no limit)")
    ap.add_argument("--json", metavar="OUT", help="write every result (and the chosen views) as JSON")
    args = ap.parse_args(argv)
    names = args.cases or (QUICK if args.quick else FULL)
    unknown = [n for n in names if n not in CASES]
    if unknown:
        ap.error(f"unknown case(s) {', '.join(unknown)} (choose from {', '.join(CASES)})")
    opts = {"data": os.path.abspath(args.data), "backend": args.backend, "solver": args.solver,
            "threshold": args.threshold, "target": args.target_coverage, "seed": args.seed}
    state = code_state()
    modified = ", ".join(state["core_modified"]) or "none"
    print(f"scale benchmark {datetime.datetime.now().isoformat(timespec='seconds')}: commit {state['commit']}, "
          f"core files modified in the working tree: {modified}")
    print(f"solver {args.solver}, t_r {args.threshold:g}, target {args.target_coverage:g}, seed {args.seed}, "
          f"backend {args.backend}; python {platform.python_version()}, numpy {np.__version__}, "
          f"{os.cpu_count()} CPUs; baseline: "
          + ("skipped" if args.no_baseline else f"2a3dc85 registration-greedy, limit {args.baseline_limit:g} s"))
    print("columns: seconds per stage; plan s = the four stages + the registration check; peak MB = the case "
          "child's ru_maxrss; coverable = share of the area some candidate measures; coverage = share of the "
          "coverable area the plan covers; views* = target not met")
    print(table([], MAIN_HEAD, MAIN_W))
    sys.stdout.flush()
    results = []
    tmpdir = tempfile.mkdtemp(prefix="scale_bench_")
    try:
        for name in names:
            matrix_path = None if args.no_baseline else os.path.join(tmpdir, f"{name}.npz")
            status, payload, wall = _run_child(_case_worker, (name, opts, matrix_path), limit=args.case_limit)
            if status == "done":
                r = dict(payload, status="done", wall=wall)
            else:
                text = {"timeout": f"> {args.case_limit:g} s", "died": "died"}.get(status, "error")
                r = {"case": name, "status": status, "status_text": text, "detail": payload}
                if payload:
                    sys.stderr.write(f"{name}: {status}\n{payload}\n")
            if status == "done" and not args.no_baseline:
                for which, limit in (("before", args.baseline_limit), ("after", args.case_limit)):
                    c_status, c_payload, c_wall = _run_child(_cover_worker, (matrix_path, opts, which),
                                                             limit=limit, start_timeout=600)
                    c = dict(c_payload) if c_status == "done" else {"detail": c_payload}
                    c.update(status=c_status, limit=limit, wall=c_wall)
                    if c_status not in ("done", "timeout") and c_payload:
                        sys.stderr.write(f"{name} {which}: {c_status}\n{c_payload}\n")
                    r[which] = c
            if matrix_path and os.path.exists(matrix_path):
                os.remove(matrix_path)
            results.append(r)
            line = table([main_row(r)], MAIN_HEAD, MAIN_W).splitlines()[1]
            extra = ""
            if status == "done":
                extra = f"   [{r['mesh']}, {r['faces']} faces, {r['backend']}, {r['candidate_method']}"
                extra += f" {r['layout']}" if r["layout"] else ""
                extra += f", {r['bridges']} bridges"
                if "before" in r:
                    extra += f"; covering before {_side(r['before'])[0]}, after {_side(r['after'])[0]} s, " \
                             f"ratio {ratio_and_same(r)[0]}"
                extra += "]"
            print(line + extra)
            sys.stdout.flush()
    finally:
        for f in os.listdir(tmpdir):
            os.remove(os.path.join(tmpdir, f))
        os.rmdir(tmpdir)
    print()
    print(f"covering before (2a3dc85 registration-greedy, benchmarks/baseline_covering.py) and after "
          f"(covering.solve('{args.solver}')), each in a fresh child on the case's matrix; ratio = before s / "
          f"after s; same = the same views in the same order (also as in the plan); in plan s = the plan's "
          f"covering stage")
    print(table([cmp_row(r) for r in results], CMP_HEAD, CMP_W))
    if args.json:
        doc = {"created": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
               "code": state, "options": {**opts, "baseline_limit": None if args.no_baseline else args.baseline_limit},
               "python": platform.python_version(), "numpy": np.__version__, "cases": results}
        with open(args.json, "w") as fh:
            json.dump(doc, fh, indent=1)
        print(f"results written to {args.json}")


if __name__ == "__main__":
    main()
