"""Next-best-view against the set-covering plan on generated floors of furnished rooms (issue 10).

For each floor (benchmarks/scenes.floor_of_rooms, seeds given; the small 4 x 3.5 m rooms of
tests/core/test_nbv.py, or the default 5 x 4.5 m rooms), the phase-shift TLS preset on tripod-grid
candidates, one plan's measurability matrix, then on that matrix: nbv's plain session (replan_rounds=0),
nbv as the planner runs it (with its re-planning rounds) and best, each with the planner's time limit.
Prints views, the ratio to best's and the seconds of each.

    .venv/bin/python benchmarks/nbv_vs_best.py [--seeds 0 1 2 3 4 5] [--rooms small|default]
                                              [--samples 1500] [--candidates 200] [--time-limit 3]
"""

import argparse
import os
import sys
import time

ROOT = os.path.dirname(os.path.abspath(__file__))
sys.path[:0] = [ROOT, os.path.dirname(ROOT)]     # a benchmark script: core as a top-level package

from core import covering, raycast, sensors  # noqa: E402
from core.covering.nbv import nbv, pair_densities  # noqa: E402
from core.pipeline import PlanSettings, plan_scan  # noqa: E402
from scenes import floor_of_rooms  # noqa: E402

ROOMS = {"small": {"widths": (4.0, 3.5, 4.0), "depths": (3.5, 4.0)}, "default": {}}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=list(range(6)))
    ap.add_argument("--rooms", choices=sorted(ROOMS), default="small")
    ap.add_argument("--samples", type=int, default=1500)
    ap.add_argument("--candidates", type=int, default=200)
    ap.add_argument("--time-limit", type=float, default=3.0)
    ap.add_argument("--threshold", type=float, default=0.2)
    args = ap.parse_args(argv)
    sensor = sensors.preset("phase-shift-tls")
    print(f"floors of six rooms ({args.rooms}), phase-shift-tls, tripod-grid, {args.samples} samples x "
          f"{args.candidates} candidates, t_r {args.threshold:g}, time limit {args.time_limit:g} s, "
          f"backend {'embree' if raycast.embree_status()[0] else 'numpy'}")
    head = f"{'seed':>4} {'pairs':>9} {'session':>8} {'nbv':>4} {'best':>5} {'session/best':>12} " \
           f"{'nbv/best':>9} {'rounds':>6} {'session s':>9} {'nbv s':>6} {'best s':>6}"
    print(head)
    worst = 0.0
    for seed in args.seeds:
        mesh = floor_of_rooms(seed=seed, **ROOMS[args.rooms])
        caster = raycast.make_caster("embree" if raycast.embree_status()[0] else "numpy", mesh.vertices, mesh.faces)
        settings = PlanSettings(sensor=sensor, samples=args.samples, candidates=args.candidates, solver="greedy",
                                candidate_method="tripod-grid", registration_threshold=args.threshold)
        plan = plan_scan(mesh, settings, caster)
        m, w = plan.matrix, plan.samples.weights
        dens = pair_densities(m, plan.samples, plan.candidates, sensor)
        t = time.perf_counter()
        session = nbv(m, w, dens, 1.0, args.threshold, time_limit=args.time_limit, replan_rounds=0)
        t_session = time.perf_counter() - t
        t = time.perf_counter()
        full = nbv(m, w, dens, 1.0, args.threshold, time_limit=args.time_limit, seed=0)
        t_nbv = time.perf_counter() - t
        t = time.perf_counter()
        best = covering.solve("best", m, w, 1.0, args.threshold, time_limit=args.time_limit, seed=0)
        t_best = time.perf_counter() - t
        k, kb = len(full.selected), len(best.selected)
        worst = max(worst, k / kb)
        print(f"{seed:>4} {m.nnz:>9,} {len(session.selected):>8} {k:>4} {kb:>5} "
              f"{len(session.selected) / kb:>12.3f} {k / kb:>9.3f} {full.replan_rounds:>6} {t_session:>9.2f} "
              f"{t_nbv:>6.2f} {t_best:>6.2f}", flush=True)
    print(f"worst nbv / best: {worst:.3f} (issue 10 asks for at most 1.15)")


if __name__ == "__main__":
    main()
