"""The tour (core/tour.py, core/walking.py): the plan's views as a route on which every view after the first
registers with an earlier one, straight for objects and walked through doorways in rooms; and the stations
table (core/stations.py).

Routes are checked against brute force on small instances (every permutation), the rule and the lengths are
recomputed here, walking paths are ray cast against every triangle with an independent segment test, and
the stations' angles are turned back into the views' direction and up."""

import itertools
import math

import numpy as np
import pytest

from core import tour
from core.errors import PlanInputError
from core.feasible import FeasibleSpace
from core.mesh import TargetMesh
from core.pipeline import PlanSettings, plan_scan
from core.plan import validate_document
from core.raycast import make_caster
from core.sensors import preset
from core.stations import COLUMNS, station_rows, stations_csv
from core.walking import WalkingSpace
from helpers import box, merge

from benchmarks.scenes import _Builder, _shell

DOOR = (1.2, 2.1)            # the doorway's y span in the wall between x = 4 and x = 4.15, 2.1 m high
CABINET = ((1.0, 2.4, 0.0), (2.0, 3.0, 0.9))


def two_rooms():
    """Two 4 x 3.5 x 2.6 m rooms (inward shells) joined by a 0.9 m doorway, a cabinet in the first."""
    b = _Builder()
    door = [(DOOR[0], DOOR[1], 2.1)]
    _shell(b, (0.0, 0.0), (4.0, 3.5), 2.6, {"+x": door})
    _shell(b, (4.15, 0.0), (8.15, 3.5), 2.6, {"-x": door})
    b.rect("y", DOOR[0], (4.0, 4.15), (0.0, 2.1), +1)
    b.rect("y", DOOR[1], (4.0, 4.15), (0.0, 2.1), -1)
    b.rect("z", 2.1, (4.0, 4.15), DOOR, -1)
    b.rect("z", 0.0, (4.0, 4.15), DOOR, +1)
    b.box(*CABINET, skip=("-z",))
    return b.mesh("two rooms")


def segments_hit(mesh, a, b):
    """(m,) bool: each segment a (m, 3) -> b (m, 3) crosses a triangle of `mesh` (Moller-Trumbore, every pair)."""
    tri = mesh.vertices[mesh.faces]
    v0, e1, e2 = tri[:, 0], tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    out = []
    for p, q in zip(np.asarray(a, float), np.asarray(b, float)):
        d = q - p
        h = np.cross(d, e2)
        det = np.einsum("ij,ij->i", e1, h)
        ok = np.abs(det) > 1e-12
        inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
        s = p - v0
        u = inv * np.einsum("ij,ij->i", s, h)
        qv = np.cross(s, e1)
        v = inv * (qv @ d)
        t = inv * np.einsum("ij,ij->i", e2, qv)
        out.append(bool(np.any(ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 1e-9) & (t < 1 - 1e-9))))
    return np.array(out)


def length(path):
    return sum(math.dist(p, q) for p, q in zip(path, path[1:]))


def rule_holds(order, adjacency):
    return all(any(adjacency[order[k], order[j]] for j in range(k)) for k in range(1, len(order)))


def instance(n, seed, reach):
    rng = np.random.default_rng(seed)
    p = rng.random((n + 1, 3)) * [4.0, 4.0, 0.5]
    full = np.linalg.norm(p[:, None] - p[None], axis=2)
    adjacency = full[1:, 1:] < reach
    np.fill_diagonal(adjacency, False)
    return full[0, 1:], full[1:, 1:], adjacency


def brute_force(d_start, d, adjacency=None):
    best = math.inf
    for order in itertools.permutations(range(len(d_start))):
        if adjacency is None or rule_holds(order, adjacency):
            best = min(best, d_start[order[0]] + sum(d[a, b] for a, b in zip(order, order[1:])))
    return best


@pytest.mark.parametrize("seed", range(6))
def test_exact_routes_are_the_brute_force_optimum_with_and_without_the_rule(seed):
    d_start, d, adjacency = instance(7, seed, reach=1.6)
    if not tour.is_connected(adjacency):
        adjacency |= np.eye(7, k=1, dtype=bool) | np.eye(7, k=-1, dtype=bool)
    free = tour.open_route(d_start, d, seed=0)
    ruled = tour.open_route(d_start, d, adjacency, seed=0)
    assert sorted(free.tolist()) == sorted(ruled.tolist()) == list(range(7))
    assert rule_holds(ruled.tolist(), adjacency)
    assert tour.route_length(d_start, d, free) == pytest.approx(brute_force(d_start, d), rel=1e-9)
    assert tour.route_length(d_start, d, ruled) == pytest.approx(brute_force(d_start, d, adjacency), rel=1e-9)
    bound = tour.open_route_bound(d_start, d)
    assert bound <= brute_force(d_start, d) * (1 + 1e-9)


def test_the_local_search_is_close_to_the_optimum():
    ratios = []
    for seed in range(12):
        d_start, d, adjacency = instance(12, seed, reach=1.6)
        if not tour.is_connected(adjacency):
            adjacency |= np.eye(12, k=1, dtype=bool) | np.eye(12, k=-1, dtype=bool)
        searched = tour.open_route(d_start, d, adjacency, seed=seed, exact_up_to=0)
        assert rule_holds(searched.tolist(), adjacency)
        best = tour.route_length(d_start, d, tour.exact_route(d_start, d, adjacency))
        ratios.append(tour.route_length(d_start, d, searched) / best)
    assert min(ratios) >= 1 - 1e-12 and max(ratios) <= 1.05 and np.mean(ratios) <= 1.005


def test_the_rule_moves_views_and_costs_length_where_the_shortest_route_breaks_it():
    # Views on a line, the start before the first; view 1 registers with view 2 only: the shortest route (near
    # to far) breaks the rule there, the tour goes to view 2 first.
    x = np.arange(1.0, 7.0)
    d_start = x.copy()
    d = np.abs(x[:, None] - x[None, :])
    adjacency = np.zeros((6, 6), dtype=bool)
    for i in range(5):
        adjacency[i, i + 1] = adjacency[i + 1, i] = True
    adjacency[0, 1] = adjacency[1, 0] = False
    adjacency[0, 2] = adjacency[2, 0] = True
    free = tour.open_route(d_start, d)
    assert free.tolist() == [0, 1, 2, 3, 4, 5] and len(tour.rule_breaks(free, adjacency)) == 1
    ruled = tour.open_route(d_start, d, adjacency)
    assert rule_holds(ruled.tolist(), adjacency)
    assert tour.route_length(d_start, d, ruled) == pytest.approx(brute_force(d_start, d, adjacency))
    assert tour.route_length(d_start, d, ruled) > tour.route_length(d_start, d, free)


def test_bound_is_below_and_close_to_the_route_on_a_larger_instance():
    d_start, d, _ = instance(60, 3, reach=1.5)
    route = tour.open_route(d_start, d, seed=1)
    assert tour.open_route(d_start, d, seed=1).tolist() == route.tolist()          # same seed, same route
    bound = tour.open_route_bound(d_start, d)
    value = tour.route_length(d_start, d, route)
    assert bound <= value * (1 + 1e-9) and value <= 1.05 * bound


def test_check_start_and_order_settings():
    sensor = preset("desktop-triangulation")
    for bad, message in (((float("nan"), 0, 0), "start must be three finite numbers X Y Z, got nan 0 0"),
                         ((1, 2), "start must be three finite numbers X Y Z, got 1 2"),
                         (("a", 0, 0), "start must be three numbers X Y Z")):
        with pytest.raises(PlanInputError, match=message):
            PlanSettings(sensor=sensor, start=bad).validated()
    with pytest.raises(PlanInputError, match="unknown order 'random' \\(choose from tour, coverage\\)"):
        PlanSettings(sensor=sensor, order="random").validated()
    assert PlanSettings(sensor=sensor, start=(1, 2, 3)).validated().start == (1.0, 2.0, 3.0)


# -- a real object plan ---------------------------------------------------------------------------------------

def cube():
    v = np.array([[x, y, z] for x in (0, .2) for y in (0, .2) for z in (0, .2)], float)
    f = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                  [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
    return TargetMesh.from_arrays(v, f, name="cube")


@pytest.fixture(scope="module")
def object_plans():
    mesh = cube()
    caster = make_caster("numpy", mesh.vertices, mesh.faces)
    runs = {}
    for order in ("tour", "coverage"):
        settings = PlanSettings(sensor=preset("desktop-triangulation"), samples=600, candidates=300, order=order,
                                start=(0.5, -0.4, 0.3))
        runs[order] = plan_scan(mesh, settings, caster)
    return runs


def test_object_tour_keeps_the_rule_and_is_shorter_than_the_coverage_order(object_plans):
    toured, covering = object_plans["tour"], object_plans["coverage"]
    doc = toured.document
    assert "tour" not in covering.document and covering.tour is None
    # The same views, in another order.
    assert sorted(v["candidate"] for v in doc["views"]) == sorted(v["candidate"] for v in covering.document["views"])
    views = [v["candidate"] for v in doc["views"]]
    assert len(views) >= 6 and toured.tour.moved > 0
    # The rule, recomputed from the matrix: sigma = shared samples / the largest column.
    m = toured.matrix
    m_s = max(len(m.column(j)) for j in range(m.n_cols))
    cols = [set(m.column(j).tolist()) for j in views]
    t_r = doc["solver"]["registration_threshold"]
    for i in range(1, len(views)):
        earlier = [k for k in range(i) if len(cols[i] & cols[k]) / m_s >= t_r]
        assert earlier and doc["views"][i]["registers_with"] == earlier
    # Straight lines from the start through the views; its length, and the coverage order's from that start.
    t = doc["tour"]
    assert t["metric"] == "euclidean" and t["start"] == [0.5, -0.4, 0.3]
    assert t["path"] == [t["start"]] + [v["position"] for v in doc["views"]]
    assert t["length"] == pytest.approx(length(t["path"]), rel=1e-12)
    coverage = length([t["start"]] + [v["position"] for v in covering.document["views"]])
    assert t["coverage_order_length"] == pytest.approx(coverage, rel=1e-12)
    assert t["length"] < coverage
    # Coverage recounted in the tour's order.
    covered = set()
    for view, c in zip(doc["views"], cols):
        assert view["new_points"] == len(c - covered)
        covered |= c
    assert doc["coverage"] == covering.document["coverage"]
    validate_document(doc)


def test_tour_block_rules(object_plans):
    import copy
    doc = object_plans["tour"].document
    cases = [
        (lambda d: d["tour"]["path"].pop(3), r"tour.path: does not pass through view 2"),
        (lambda d: d["tour"].update(length=d["tour"]["length"] + 0.01), r"tour.length: .* is not the length"),
        (lambda d: d["tour"]["path"].__setitem__(0, [9.0, 9.0, 9.0]), r"tour.path\[0\]: must be the start"),
        (lambda d: d["tour"].update(metric="flying"), r"tour.metric: must be one of euclidean, walking"),
        (lambda d: d["views"][1].update(registers_with=[]), r"views\[1\].registers_with: is empty: on a tour"),
        (lambda d: d["tour"].pop("path"), r"missing the key 'tour.path'"),
    ]
    for mutate, message in cases:
        bad = copy.deepcopy(doc)
        mutate(bad)
        with pytest.raises(PlanInputError, match=message):
            validate_document(bad)


def test_views_that_do_not_register_keep_the_coverage_order_or_are_refused():
    mesh = TargetMesh.from_arrays(*merge(box((0, 0, 0), (0.1, 0.1, 0.1)), box((3, 0, 0), (3.1, 0.1, 0.1))),
                                  name="two cubes")
    caster = make_caster("numpy", mesh.vertices, mesh.faces)
    base = dict(sensor=preset("desktop-triangulation"), samples=300, candidates=200, solver="greedy")
    result = plan_scan(mesh, PlanSettings(**base), caster)
    assert not result.connected and result.tour is None and "tour" not in result.document
    assert result.document["diagnostics"]["tour"].startswith(f"no tour: the plan's {len(result.cover.selected)} "
                                                             "views do not register")
    parent = list(range(len(result.cover.selected)))

    def root(i):
        while parent[i] != i:
            i = parent[i]
        return i
    for a, b, _ in result.edges:
        parent[root(a)] = root(b)
    parts = len({root(i) for i in range(len(parent))})
    with pytest.raises(tour.TourError, match=f"registration graph falls into {parts} parts"):
        plan_scan(mesh, PlanSettings(**base, tour_required=True), caster)


# -- walking ----------------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def rooms():
    mesh = two_rooms()
    caster = make_caster("numpy", mesh.vertices, mesh.faces)
    return mesh, WalkingSpace(FeasibleSpace(mesh, caster, (1.2, 1.8), 0.6, encloses=True))


def through_door(a, b, clearance=0.0):
    """The shortest way from a to b (3D) through the doorway with `clearance` from its jambs (sampled)."""
    ys = np.linspace(DOOR[0] + clearance, DOOR[1] - clearance, 401)
    return min(math.dist(a, (4.0, y, 1.5)) + 0.15 + math.dist((4.15, y, 1.5), b) for y in ys)


def test_walk_between_two_rooms_goes_through_the_doorway(rooms):
    mesh, walk = rooms
    a, b = np.array([0.8, 0.6, 1.5]), np.array([7.2, 0.7, 1.45])
    path = walk.route_path(a, b[None], [0])
    assert np.allclose(path[0], a) and np.allclose(path[-1], b)
    assert not segments_hit(mesh, path[:-1], path[1:]).any()
    # Each crossing of the wall lies in the doorway.
    crossings = [(p, q) for p, q in zip(path, path[1:]) if (p[0] - 4.075) * (q[0] - 4.075) < 0]
    assert len(crossings) == 1
    p, q = crossings[0]
    y = p[1] + (q[1] - p[1]) * (4.075 - p[0]) / (q[0] - p[0])
    assert DOOR[0] + 0.2 - 0.1 <= y <= DOOR[1] - 0.2 + 0.1
    # Close to the shortest way through the door with the walking clearance, and never shorter than without it.
    walked = length(path)
    assert through_door(a, b) <= walked <= 1.02 * through_door(a, b, clearance=0.2)
    d = walk.distances(a, b[None])
    assert through_door(a, b) <= d[0, 1] <= 1.09 * through_door(a, b, clearance=0.2)
    # The straight line would cross the wall.
    assert segments_hit(mesh, a[None], b[None])[0]


def test_walk_goes_round_the_cabinet_and_in_sight_is_straight(rooms):
    mesh, walk = rooms
    a, b = np.array([1.5, 2.0, 1.5]), np.array([1.5, 3.2, 1.5])        # the cabinet (y 2.4-3.0) between them
    path = walk.route_path(a, b[None], [0])
    assert not segments_hit(mesh, path[:-1], path[1:]).any()
    assert len(path) > 2 and length(path) > math.dist(a, b)
    c = np.array([3.0, 0.5, 1.5])
    d = walk.distances(a, c[None])
    assert d[0, 1] == pytest.approx(math.dist(a, c))
    assert np.allclose(walk.route_path(a, c[None], [0]), [a, c])


def test_bad_starts_for_a_walk(rooms):
    _, walk = rooms
    with pytest.raises(PlanInputError, match=r"the start 1.5 2.7 0.5 is inside solid geometry of 'two rooms'"):
        walk.check_start([1.5, 2.7, 0.5])
    with pytest.raises(PlanInputError, match=r"the start 12 1 1.5 is outside 'two rooms': a walk starts inside"):
        walk.check_start([12.0, 1.0, 1.5])
    walk.check_start([1.0, 1.0, 1.5])


def test_a_plan_in_rooms_is_walked_and_a_start_in_solid_is_refused_before_measuring(tmp_path):
    mesh = two_rooms()
    caster = make_caster("auto", mesh.vertices, mesh.faces)
    settings = PlanSettings(sensor=preset("phase-shift-tls"), samples=600, candidates=60, start=(0.8, 0.6, 1.5))
    result = plan_scan(mesh, settings, caster)
    doc = result.document
    t = doc["tour"]
    assert t["metric"] == "walking" and t["start"] == [0.8, 0.6, 1.5]
    path = np.array(t["path"])
    assert not segments_hit(mesh, path[:-1], path[1:]).any()
    assert t["length"] == pytest.approx(length(t["path"]), rel=1e-12)
    assert t["length"] <= t["coverage_order_length"]
    validate_document(doc)
    sides = {int(v["position"][0] > 4.075) for v in doc["views"]}
    assert sides == {0, 1}                                   # views in both rooms: the walk passes the door
    stages = []
    bad = PlanSettings(sensor=preset("phase-shift-tls"), samples=600, candidates=60, start=(1.5, 2.7, 0.5))
    with pytest.raises(PlanInputError, match="inside solid geometry"):
        plan_scan(mesh, bad, caster, progress=lambda f, text: stages.append(text.split(":")[0]))
    assert "measurability" not in stages


# -- stations ---------------------------------------------------------------------------------------------------

def direction_and_up(heading, pitch, roll):
    """The view's direction and up from the stations' angles (the inverse of their definitions)."""
    h, p, r = (math.radians(a) for a in (heading, pitch, roll))
    d = np.array([math.sin(h) * math.cos(p), math.cos(h) * math.cos(p), math.sin(p)])
    right = np.array([math.cos(h), -math.sin(h), 0.0])
    level = np.cross(right, d)
    return d, math.cos(r) * level + math.sin(r) * right


def test_stations_rows_match_the_views(object_plans):
    import csv
    import io
    doc = object_plans["tour"].document
    text = stations_csv(doc)
    rows = list(csv.DictReader(io.StringIO(text)))
    assert text.splitlines()[0] == ",".join(COLUMNS) and len(rows) == len(doc["views"])
    sigma = {(a, b): s for a, b, s in doc["registration"]["edges"]}
    previous = 0.0
    for row, view in zip(rows, doc["views"]):
        assert int(row["id"]) == view["id"] and row["name"] == view["name"]
        assert [float(row[k]) for k in "xyz"] == pytest.approx(view["position"], abs=1e-6)
        assert 0 <= float(row["heading"]) < 360 and -90 <= float(row["pitch"]) <= 90
        d, up = direction_and_up(float(row["heading"]), float(row["pitch"]), float(row["roll"]))
        assert d == pytest.approx(view["direction"], abs=1e-5) and up == pytest.approx(view["up"], abs=1e-5)
        if view["id"] == 0:
            assert row["registers_to"] == ""
        else:
            to = int(row["registers_to"])
            assert to in view["registers_with"]
            assert sigma[(to, view["id"])] == max(sigma[(k, view["id"])] for k in view["registers_with"])
        assert float(row["coverage_added"]) == pytest.approx(view["coverage_after"] - previous, abs=1e-6)
        previous = view["coverage_after"]


def test_station_angles_of_levelled_and_vertical_views():
    doc = {"registration": {"edges": []}, "views": [
        {"id": 0, "name": "Scan_000", "position": [1, 2, 3], "direction": [1, 0, 0], "up": [0, 0, 1],
         "registers_with": [], "coverage_after": 0.5},
        {"id": 1, "name": "Scan_001", "position": [1, 2, 3], "direction": [0, 0, -1], "up": [-1, 0, 0],
         "registers_with": [], "coverage_after": 0.75},
        {"id": 2, "name": "Scan_002", "position": [1, 2, 3], "direction": [0, -1, 0], "up": [1, 0, 0],
         "registers_with": [], "coverage_after": 0.8},
        {"id": 3, "name": "Scan_003", "position": [1, 2, 3], "direction": [0, 0, 1], "up": [1, 0, 0],
         "registers_with": [], "coverage_after": 0.8}]}
    rows = station_rows(doc)
    assert [(r["heading"], r["pitch"], r["roll"]) for r in rows] == [
        pytest.approx((90.0, 0.0, 0.0)), pytest.approx((270.0, -90.0, 0.0)), pytest.approx((180.0, 0.0, -90.0)),
        pytest.approx((270.0, 90.0, 0.0))]
    assert [r["coverage_added"] for r in rows] == pytest.approx([0.5, 0.25, 0.05, 0.0])
    for r, view in zip(rows, doc["views"]):
        d, up = direction_and_up(r["heading"], r["pitch"], r["roll"])
        assert d == pytest.approx(view["direction"], abs=1e-12) and up == pytest.approx(view["up"], abs=1e-12)
