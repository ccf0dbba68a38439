"""Scott et al.'s Figure 10: number of views against the registration threshold t_r.

For the bowl of ../shared/data/meshes and a nearly planar patch (depth/width 0.04, footprint ratio about
2.5, as in the paper), plans with greedy, registration-greedy, best and exact for t_r = 0, 0.1, ..., 0.6
on the same measurability matrix, and prints a table and writes a PNG plot.

    .venv/bin/python benchmarks/nbv_vs_threshold.py [--data ../shared/data] [--out nbv_vs_threshold.png]
                                                    [--samples 1000] [--candidates 500] [--time-limit 10]
"""

import argparse
import math
import os
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)     # a benchmark script: core as a top-level package

from core import candidates, covering, measurability, raycast, registration, sampling, sensors  # noqa: E402
from core.mesh import TargetMesh  # noqa: E402

SOLVERS = ("greedy", "registration-greedy", "best", "exact")


def planar_patch(width=0.175, depth_ratio=0.04, n=40):
    """A square patch bent into a shallow bowl: sag = depth_ratio x width at the centre."""
    x, y = np.meshgrid(np.linspace(-width / 2, width / 2, n), np.linspace(-width / 2, width / 2, n), indexing="ij")
    r2 = (x ** 2 + y ** 2) / (width / 2) ** 2
    z = depth_ratio * width * np.minimum(r2, 2.0)
    v = np.column_stack([x.ravel(), y.ravel(), z.ravel()])
    f = []
    for i in range(n - 1):
        for j in range(n - 1):
            a, b, c, d = i * n + j, (i + 1) * n + j, (i + 1) * n + j + 1, i * n + j + 1
            f += [(a, b, c), (a, c, d)]
    return TargetMesh.from_arrays(v, f, name="planar patch")


def load_obj(path):
    """The OBJ file as a TargetMesh (named after the file)."""
    verts, faces = read_obj(path)
    return TargetMesh.from_arrays(verts, faces, name=os.path.basename(path))


def read_obj(path):
    """(vertices (n, 3), faces (m, 3)) of an OBJ file's v and f records (polygons fanned into triangles)."""
    verts, faces = [], []
    with open(path) as fh:
        for line in fh:
            parts = line.split()
            if parts and parts[0] == "v":
                verts.append([float(c) for c in parts[1:4]])
            elif parts and parts[0] == "f":
                idx = [int(p.split("/")[0]) - 1 for p in parts[1:]]
                faces += [(idx[0], idx[k], idx[k + 1]) for k in range(1, len(idx) - 1)]
    return np.array(verts, dtype=np.float64), np.array(faces, dtype=np.int64)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=os.path.join(ROOT, "..", "shared", "data"))
    ap.add_argument("--out", default="nbv_vs_threshold.png")
    ap.add_argument("--samples", type=int, default=1000)
    ap.add_argument("--candidates", type=int, default=500)
    ap.add_argument("--time-limit", type=float, default=10.0)
    ap.add_argument("--thresholds", type=float, nargs="+", default=[0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6])
    args = ap.parse_args(argv)
    bowl = os.path.join(args.data, "meshes", "ycb_024_bowl.obj")
    if not os.path.exists(bowl):
        raise SystemExit(f"benchmark data not found: {bowl} (pass --data)")
    sensor = sensors.preset("desktop-triangulation")
    results = {}
    print(f"{'mesh':<14} {'t_r':>4} " + " ".join(f"{s:>20}" for s in SOLVERS))
    for mesh in (load_obj(bowl), planar_patch()):
        caster = raycast.make_caster("auto", mesh.vertices, mesh.faces)
        samples = sampling.sample_surface(mesh, args.samples, seed=0)
        cands = candidates.generate("normal-offset", mesh, sensor, args.candidates, seed=0)
        matrix = measurability.compute(samples, cands, sensor, caster, mesh.epsilon)
        footprint = (2 * sensor.standoff * math.tan(math.radians(sensor.fov[0] * 0.95) / 2)
                     * 2 * sensor.standoff * math.tan(math.radians(sensor.fov[1] * 0.95) / 2))
        print(f"# {mesh.name}: area {mesh.area:.4f} m^2, footprint ratio {mesh.area / footprint:.2f}, "
              f"matrix density {matrix.nnz / (matrix.n_rows * matrix.n_cols):.3f}")
        for t in args.thresholds:
            cells = []
            for solver in SOLVERS:
                start = time.perf_counter()
                r = covering.solve(solver, matrix, samples.weights, 1.0, t, time_limit=args.time_limit)
                seconds = time.perf_counter() - start
                sig = registration.sigma_matrix(matrix, r.selected)
                connected = registration.is_connected(len(r.selected), registration.registration_edges(sig, t))
                results.setdefault((mesh.name, solver), []).append(len(r.selected) if r.target_met else np.nan)
                mark = ("*" if r.optimal else "") + ("" if connected else " (disc.)") + ("" if r.target_met else " (unmet)")
                lb = f" >={r.lower_bound:g}" if r.lower_bound is not None and not r.optimal else ""
                cells.append(f"{len(r.selected)}{mark}{lb} {seconds:.1f}s")
            print(f"{mesh.name[:14]:<14} {t:>4.1f} " + " ".join(f"{c:>20}" for c in cells))
            sys.stdout.flush()
    print("* proven optimal; >=B: lower bound; (disc.): registration graph not connected; (unmet): target not met")
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    names = list(dict.fromkeys(name for name, _ in results))
    for ax, name in zip(axes, names):
        for solver, style in zip(SOLVERS, ("o--", "s-", "^-", "d-")):
            ax.plot(args.thresholds, results[(name, solver)], style, label=solver)
        ax.set_title(name)
        ax.set_xlabel("registration threshold t_r")
        ax.set_ylabel("views")
        ax.grid(alpha=0.3)
    axes[0].legend()
    fig.suptitle("Views against the registration threshold (cf. Scott, Roth & Rivest 2001, Fig. 10)")
    fig.tight_layout()
    fig.savefig(args.out, dpi=120)
    print(f"plot written to {args.out}")


if __name__ == "__main__":
    main()
