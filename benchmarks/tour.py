"""The tour against the coverage order and the unconstrained shortest route (issue 12, must-have 4).

Object plans (the Stanford bunny and Suzanne at scale 0.1, desktop-triangulation, 2,000 samples x 1,000
candidates as the command line's defaults, and x 2,000 candidates for the `-2k` cases; from the default home
above the target: straight lines) and floor plans (benchmarks/scenes.py's floor of six rooms by seed,
phase-shift TLS on a tripod grid, from the coverage order's first station: walking through the doorways).
Each is planned once with the default settings (`order='tour'`); on the very same views and distances, side
by side:

- coverage: the views in the order the solver chose them;
- tour: the plan's tour (every view after the first registers with an earlier one);
- shortest: the unconstrained shortest open route from the same start, the tour's search without the rule
  and with 400 kicks (the optimum itself up to 13 views), and the Held-Karp lower bound on it;
- with the rule, the optimum (dynamic programming over the sets of views, up to --exact-views views): what
  no order of these views can beat;

with the length of each (a walk's: its path pulled tight, as the plan's), tour / shortest, tour / bound, the
views the tour moves from their coverage position, and the views the registration rule moves: those the
shortest route visits before any view they register with. For a walk, every path segment is ray cast against
the mesh (segments that cross a surface: must be 0) and the walk is set against the sum of the straight legs
between consecutive stations in the same room plus, for the legs between rooms, the shortest way through the
doorways' centres (walk / that reference: at most 1.25).

    .venv/bin/python benchmarks/tour.py [--data ../shared/data] [--cases bunny suzanne floor-0 floor-1]
                                        [--samples 2000] [--exact-views 21] [--json OUT]
"""

from __future__ import annotations

import argparse
import heapq
import json
import math
import os
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
for _p in (ROOT, HERE):
    if _p not in sys.path:
        sys.path.insert(0, _p)     # a benchmark script: core as a top-level package, and its sibling modules

from core import pipeline, raycast, sensors, tour, walking  # noqa: E402
from core.mesh import TargetMesh  # noqa: E402
from plan_quality import load  # noqa: E402
from scenes import DOOR_HEIGHT, floor_of_rooms  # noqa: E402

SHORTEST_ROUNDS = 400
FLOOR = dict(widths=(5.0, 4.0, 5.5), depths=(4.5, 5.0))      # floor_of_rooms' defaults, to find the rooms


def doorways(mesh):
    """(k, 2) xy centres of the doorways of a generated floor: the lintels' undersides (faces at the door height
    facing down), two triangles each."""
    tri = mesh.vertices[mesh.faces]
    at = np.all(np.abs(tri[:, :, 2] - DOOR_HEIGHT) < 1e-9, axis=1) & (mesh.face_normals[:, 2] < -0.5)
    centres = tri[at].mean(axis=1)[:, :2]
    # The two triangles of a lintel share its diagonal: their centroids are a third of it from its centre.
    out = []
    for c in centres:
        if not any(np.linalg.norm(c - o) < 0.6 for o in out):
            pair = centres[np.linalg.norm(centres - c, axis=1) < 0.6]
            out.append(pair.mean(axis=0))
    return np.array(out)


def room_of(points):
    """(n,) the room of each point of the default floor: column x row."""
    xs, ys = np.cumsum(FLOOR["widths"]), np.cumsum(FLOOR["depths"])
    return np.searchsorted(xs, points[:, 0]) * len(ys) + np.searchsorted(ys, points[:, 1])


def reference_walk(points, doors, z):
    """Sum over consecutive points (p, 3) of the straight leg within a room, or the shortest way through the
    doorways' centres (at height z) between rooms."""
    door_pts = np.column_stack([doors, np.full(len(doors), z)])
    door_rooms = [set(room_of((d + off)[None])[0] for off in ([0.3, 0, 0], [-0.3, 0, 0], [0, 0.3, 0], [0, -0.3, 0]))
                  for d in door_pts]
    rooms = room_of(points)
    total = 0.0
    for k in range(len(points) - 1):
        a, b = points[k], points[k + 1]
        if rooms[k] == rooms[k + 1]:
            total += float(np.linalg.norm(b - a))
            continue
        # Dijkstra over a, the doorways and b; an edge joins two of them that share a room.
        nodes = [a, *door_pts, b]
        node_rooms = [{rooms[k]}, *door_rooms, {rooms[k + 1]}]
        dist = [math.inf] * len(nodes)
        dist[0] = 0.0
        heap = [(0.0, 0)]
        while heap:
            d, i = heapq.heappop(heap)
            if d > dist[i]:
                continue
            for j in range(len(nodes)):
                if j != i and node_rooms[i] & node_rooms[j]:
                    nd = d + float(np.linalg.norm(nodes[j] - nodes[i]))
                    if nd < dist[j]:
                        dist[j] = nd
                        heapq.heappush(heap, (nd, j))
        total += dist[-1]
    return total


def crossings(caster, path):
    """How many segments of the polyline path (p, 3) meet a surface (ray cast)."""
    a, b = path[:-1], path[1:]
    v = b - a
    length = np.linalg.norm(v, axis=1)
    go = length > 1e-12
    _, face = caster.first_hit(a[go], v[go] / length[go, None], length[go])
    return int((face >= 0).sum())


def run_case(label, args):
    name, candidates = label, args.candidates
    if name.endswith("-2k"):
        name, candidates = name[:-3], 2 * args.candidates
    if name.startswith("floor"):
        seed = int(name.split("-")[1])
        mesh = floor_of_rooms(seed=seed)
        sensor = sensors.preset("phase-shift-tls")
        samples, candidates = args.floor_samples, args.floor_candidates
    else:
        v, f = load(name, args.data)
        mesh = TargetMesh.from_arrays(v, f, name=name)
        sensor = sensors.preset("desktop-triangulation")
        samples = args.samples
    caster = raycast.make_caster(args.backend, mesh.vertices, mesh.faces)
    settings = pipeline.PlanSettings(sensor=sensor, samples=samples, candidates=candidates)
    t = time.perf_counter()
    result = pipeline.plan_scan(mesh, settings, caster)
    plan_s = time.perf_counter() - t
    tr = result.tour
    order = tr.order
    inv = np.argsort(order)
    doc = result.document
    toured = np.array([view["position"] for view in doc["views"]])
    positions = toured[inv]                                   # back in coverage order
    adjacency = (result.sigma >= settings.registration_threshold)[np.ix_(inv, inv)]
    np.fill_diagonal(adjacency, False)
    walk = None
    if tr.metric == "walking":
        walk = walking.WalkingSpace(result.candidates.spaces[0])
        full = walk.distances(tr.start, positions)
    else:
        pts = np.vstack([tr.start[None], positions])
        full = np.linalg.norm(pts[:, None] - pts[None], axis=2)
    d_start, d = full[0, 1:], full[1:, 1:]
    t = time.perf_counter()
    shortest = tour.open_route(d_start, d, rounds=SHORTEST_ROUNDS, seed=settings.seed)
    shortest_s = time.perf_counter() - t
    bound = tour.open_route_bound(d_start, d, iterations=1000)
    optimum = None
    if walk is None and len(order) <= args.exact_views:
        optimum = tour.route_length(d_start, d, tour.exact_route(d_start, d, adjacency))
    if walk is None:
        shortest_len = tour.polyline_length(np.vstack([tr.start[None], positions[shortest]]))
        bound_len = bound
    else:
        shortest_len = tour.polyline_length(walk.route_path(tr.start, positions, shortest))
        bound_len = None                                       # a bound on the grid distances, not on the walk
    row = dict(case=label, candidates=candidates, metric=tr.metric, views=len(order), coverage=tr.coverage_length,
               tour=tr.length, optimum_with_rule=optimum,
               optimum_vs_shortest=None if optimum is None else optimum / shortest_len,
               shortest=shortest_len, bound=bound_len, tour_vs_shortest=tr.length / shortest_len,
               tour_vs_bound=None if bound_len is None else tr.length / bound_len,
               coverage_vs_tour=tr.coverage_length / tr.length, moved=tr.moved,
               rule_moved=int(len(tour.rule_breaks(shortest, adjacency))),
               rule_holds=all(view["registers_with"] for view in doc["views"][1:]),
               tour_seconds=result.timing["tour"], shortest_seconds=shortest_s, plan_seconds=plan_s)
    if walk is not None:
        path = np.array(doc["tour"]["path"])
        exact = raycast.NumpyRayCaster(mesh.vertices, mesh.faces)
        reference = reference_walk(np.vstack([tr.start[None], toured]), doorways(mesh), walk.z)
        row.update(path_points=len(path), crossings=crossings(exact, path), reference=reference,
                   walk_vs_reference=tr.length / reference)
    return row


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=os.path.join(ROOT, "..", "shared", "data"))
    ap.add_argument("--cases", nargs="+", default=["bunny", "suzanne", "bunny-2k", "suzanne-2k", "floor-0",
                                                   "floor-1", "floor-2"])
    ap.add_argument("--samples", type=int, default=2000)
    ap.add_argument("--candidates", type=int, default=1000)
    ap.add_argument("--exact-views", type=int, default=21,
                    help="the optimum with the rule up to this many views (2^n x n floats: 21 takes 350 MB, 8 s)")
    ap.add_argument("--floor-samples", type=int, default=6000)
    ap.add_argument("--floor-candidates", type=int, default=600)
    ap.add_argument("--backend", default="auto")
    ap.add_argument("--json", help="write every row here")
    args = ap.parse_args(argv)
    rows = []
    print(f"{'case':<9} {'cands':>5} {'metric':<9} {'views':>5} {'coverage':>9} {'tour':>8} {'shortest':>9} "
          f"{'bound':>8} {'t/short':>8} {'t/bound':>8} {'opt/sh':>7} {'cov/t':>6} {'moved':>5} {'rule':>4} "
          f"{'cross':>5} {'walk/ref':>8} {'tour s':>6}")
    for name in args.cases:
        r = run_case(name, args)
        rows.append(r)
        bound = "-" if r["bound"] is None else f"{r['bound']:.3f}"
        tb = "-" if r["tour_vs_bound"] is None else f"{r['tour_vs_bound']:.4f}"
        opt = "-" if r["optimum_vs_shortest"] is None else f"{r['optimum_vs_shortest']:.4f}"
        print(f"{r['case']:<9} {r['candidates']:>5} {r['metric']:<9} {r['views']:>5} {r['coverage']:>9.3f} "
              f"{r['tour']:>8.3f} {r['shortest']:>9.3f} {bound:>8} {r['tour_vs_shortest']:>8.4f} {tb:>8} {opt:>7} "
              f"{r['coverage_vs_tour']:>6.2f} "
              f"{r['moved']:>5} {r['rule_moved']:>4} {r.get('crossings', '-'):>5} "
              f"{r.get('walk_vs_reference', float('nan')):>8.3f} {r['tour_seconds']:>6.2f}", flush=True)
    print("t/short: tour / unconstrained shortest (target <= 1.10 on objects); opt/sh: the optimum with the rule "
          "/ shortest (no order does better); cov/t: coverage order / tour (> 1);"
          " moved: views not at their coverage position; rule: views the shortest route visits before any view "
          "they register with; cross: path segments meeting a surface (0); walk/ref: walk / (straight legs in a "
          "room + the way through the doorways' centres between rooms) (<= 1.25)")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rows, fh, indent=1)


if __name__ == "__main__":
    main()
