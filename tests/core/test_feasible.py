"""The feasible view volume (core/feasible.py) and building-scale tripod-grid planning: every candidate at a
tripod height above the floor below it, clear of every surface, out of keep-out volumes, inside the scan area;
rooms joined by a doorway register through it; the bad inputs. Every check recomputes the rule itself
(rays straight down, exact distances to every triangle, box tests), never through the module under test."""

import json
import os

import numpy as np
import pytest

from core.candidates import distance_to_mesh, generate
from core.errors import PlanInputError
from core.feasible import FeasibleSpace
from core.mesh import TargetMesh
from core.pipeline import PlanSettings, plan_scan
from core.plan import PlanRuleError, load_document, save_document
from core.raycast import NumpyRayCaster
from core.sensors import preset
from helpers import box, merge

TLS = preset("phase-shift-tls")           # minimum range 0.6 m: the default clearance


def rect(axis, value, a, b, sign):
    """The rectangle coordinate[axis] = value spanning intervals `a`, `b` of the other two axes (in x, y, z
    order), facing sign x e_axis: (vertices (4, 3), faces (2, 3))."""
    others = [k for k in range(3) if k != axis]
    v = np.zeros((4, 3))
    v[:, axis] = value
    v[:, others[0]] = [a[0], a[1], a[1], a[0]]
    v[:, others[1]] = [b[0], b[0], b[1], b[1]]
    f = np.array([[0, 1, 2], [0, 2, 3]])
    n = np.cross(v[1] - v[0], v[2] - v[0])
    if np.sign(n[axis]) != sign:
        f = f[:, ::-1]
    return v, f


def wall(axis, value, span, height, sign, door=None):
    """A wall on coordinate[axis] = value (axis 0 or 1) from the floor to `height`, with a door (start, end, top)."""
    parts = []
    if door is None:
        pieces = [(span, (0.0, height))]
    else:
        s, e, top = door
        pieces = [((span[0], s), (0.0, height)), ((s, e), (top, height)), ((e, span[1]), (0.0, height))]
    for horizontal, vertical in pieces:
        parts.append(rect(axis, value, horizontal, vertical, sign))
    return parts


def shell(lo, hi, height, z0=0.0, doors=None):
    """The inward floor, ceiling and walls of [lo, hi] x [z0, z0 + height]; doors {'+x': (start, end, top)}."""
    doors = doors or {}
    (x0, y0), (x1, y1) = lo, hi
    parts = [rect(2, z0, (x0, x1), (y0, y1), +1), rect(2, z0 + height, (x0, x1), (y0, y1), -1)]
    for side, axis, value, span, sign in (("-x", 0, x0, (y0, y1), +1), ("+x", 0, x1, (y0, y1), -1),
                                          ("-y", 1, y0, (x0, x1), +1), ("+y", 1, y1, (x0, x1), -1)):
        for v, f in wall(axis, value, span, height, sign, doors.get(side)):
            parts.append((v + [0, 0, z0], f))
    return parts


def two_rooms_with_a_doorway():
    """Rooms x in [0, 4] and [4.15, 8.15], y in [0, 3], 2.6 m high, a 0.9 x 2.1 m doorway through the wall."""
    door = (1.0, 1.9, 2.1)
    parts = shell((0.0, 0.0), (4.0, 3.0), 2.6, doors={"+x": door})
    parts += shell((4.15, 0.0), (8.15, 3.0), 2.6, doors={"-x": door})
    parts += [rect(1, 1.0, (4.0, 4.15), (0.0, 2.1), +1), rect(1, 1.9, (4.0, 4.15), (0.0, 2.1), -1),
              rect(2, 2.1, (4.0, 4.15), (1.0, 1.9), -1), rect(2, 0.0, (4.0, 4.15), (1.0, 1.9), +1)]
    return TargetMesh.from_arrays(*merge(*parts), name="two rooms")


def empty_room(size=(6.0, 4.0, 3.0), name="room"):
    return TargetMesh.from_arrays(*box((0, 0, 0), size, inward=True), name=name)


def numpy_caster(mesh):
    return NumpyRayCaster(mesh.vertices, mesh.faces)


def floor_height(mesh, points):
    """(n,) height of each point above the first surface straight down (an independent Moeller-Trumbore cast),
    and whether that surface faces up."""
    dist, face = numpy_caster(mesh).first_hit(points, np.tile([0.0, 0.0, -1.0], (len(points), 1)),
                                              np.full(len(points), np.inf))
    assert (face >= 0).all()
    return dist, mesh.face_normals[face, 2] > 0


def in_box(points, lo, hi):
    return np.all((points > np.asarray(lo)) & (points < np.asarray(hi)), axis=1)


def assert_tripods(c, mesh, heights=(1.2, 1.8), clearance=0.6):
    assert len(c) and c.method == "tripod-grid"
    h, up = floor_height(mesh, c.position)
    assert up.all()
    assert (h >= heights[0] - 1e-9).all() and (h <= heights[1] + 1e-9).all(), (h.min(), h.max())
    assert distance_to_mesh(c.position, mesh).min() >= clearance - 1e-9
    np.testing.assert_allclose(c.up, np.tile([0, 0, 1.0], (len(c), 1)))
    np.testing.assert_allclose(c.direction[:, 2], 0, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(c.direction, axis=1), 1)


# -- the rules, point by point and by octree ---------------------------------------------------------------

def test_the_point_test_is_the_rule_in_an_empty_room():
    mesh = empty_room()
    space = FeasibleSpace(mesh, numpy_caster(mesh), (1.2, 1.8), 0.6)
    rng = np.random.default_rng(3)
    pts = rng.uniform([-0.5, -0.5, -0.5], [6.5, 4.5, 3.5], size=(3000, 3))
    # Walls 0.6 m away, 1.2-1.8 m above the floor (and the ceiling 3 m high is farther than 0.6 m above).
    lo, hi = np.array([0.6, 0.6, 1.2]), np.array([5.4, 3.4, 1.8])
    expected = np.all((pts >= lo) & (pts <= hi), axis=1)
    margin = np.minimum(np.abs(pts - lo), np.abs(pts - hi)).min(axis=1)
    clear = margin > 1e-3                       # not on the boundary itself
    np.testing.assert_array_equal(space.contains(pts)[clear], expected[clear])


def test_octree_leaves_fill_the_feasible_volume_with_few_cells():
    mesh = empty_room()
    space = FeasibleSpace(mesh, numpy_caster(mesh), (1.2, 1.8), 0.6)
    size = space.leaf_size(200)
    tree = space.octree(size)
    exact = 4.8 * 2.8 * 0.6                     # (6 - 2 x 0.6) x (4 - 2 x 0.6) x (1.8 - 1.2)
    assert 0.7 * exact <= tree.volume <= exact + 1e-9
    full = tree.centre[tree.full]
    half = 0.5 * tree.size[tree.full][:, None]
    assert np.all(full - half >= [0.6 - 1e-9, 0.6 - 1e-9, 1.2 - 1e-9])
    assert np.all(full + half <= [5.4 + 1e-9, 3.4 + 1e-9, 1.8 + 1e-9])
    assert tree.size[tree.full].max() > size            # whole feasible cells are not split further
    # points drawn in the wholly feasible leaves are feasible
    rng = np.random.default_rng(0)
    pick = rng.integers(len(full), size=500)
    pts = full[pick] + rng.uniform(-1, 1, size=(500, 3)) * half[pick] * 0.999
    assert space.contains(pts).all()
    # hierarchy: far fewer cells tested than the leaf-sized cells of the domain
    domain = np.prod(np.maximum(space.hi - space.lo, size) / size)
    assert tree.cells < 0.5 * domain


def test_candidates_stand_over_the_floor_below_them_at_each_floor_level():
    # Two closed rooms, the second one's floor 0.6 m higher, and a 0.4 m platform in the first.
    low = shell((0.0, 0.0), (4.0, 3.0), 2.8)
    high = shell((4.15, 0.0), (8.15, 3.0), 2.8, z0=0.6)
    platform = box((0.5, 0.5, 0.0), (2.0, 2.5, 0.4))
    mesh = TargetMesh.from_arrays(*merge(*low, *high, platform), name="split level")
    c = generate("tripod-grid", mesh, TLS, 120, seed=0, caster=numpy_caster(mesh))
    assert c.layout == "inside"
    assert_tripods(c, mesh)
    in_high = c.position[:, 0] > 4.15
    assert in_high.sum() >= 20 and (~in_high).sum() >= 20
    # the middle of the range where it fits: 1.5 m above each floor
    h, _ = floor_height(mesh, c.position)
    assert np.median(h) == pytest.approx(1.5)
    np.testing.assert_allclose(np.median(c.position[in_high, 2]), 2.1)
    on_platform = in_box(c.position[:, :2], (0.5, 0.5), (2.0, 2.5))
    if on_platform.any():
        np.testing.assert_allclose(np.median(c.position[on_platform, 2]), 1.9)


def test_a_low_ceiling_lowers_the_tripods_within_the_range():
    mesh = empty_room((5.0, 4.0, 2.1), name="attic")           # 2.1 - 0.6 clearance: at most 1.5 m
    c = generate("tripod-grid", mesh, TLS.with_overrides(range=(0.8, 70.0)), 60, seed=0,
                 caster=numpy_caster(mesh))                     # 0.8 m clearance: at most 1.3 m
    assert_tripods(c, mesh, clearance=0.8)
    assert c.position[:, 2].max() <= 1.3 + 1e-9 and c.position[:, 2].min() >= 1.2 - 1e-9


def test_one_height_and_a_custom_clearance():
    mesh = TargetMesh.from_arrays(*merge(box((-3, -2, 0), (3, 2, 2.6), inward=True),
                                         box((-0.5, -0.5, 0), (0.5, 0.5, 2))))
    c = generate("tripod-grid", mesh, TLS, 40, seed=0, caster=numpy_caster(mesh), tripod_heights=(1.4, 1.4),
                 clearance=0.9)
    np.testing.assert_allclose(c.position[:, 2], 1.4)
    assert_tripods(c, mesh, (1.4, 1.4), 0.9)


def test_keep_out_volumes_hold_no_candidate():
    mesh = empty_room()
    caster = numpy_caster(mesh)
    sofa = TargetMesh.from_arrays(*box((0.5, 0.5, 0.0), (3.0, 2.0, 2.0)), name="Sofa")      # through tripod height
    shelf = TargetMesh.from_arrays(*box((3.5, 2.0, 1.3), (5.5, 4.0, 1.6), inward=True), name="Shelf")  # either way
    base = box((4.0, 0.2, 0.0), (5.8, 1.6, 2.2))
    bottomless = TargetMesh.from_arrays(base[0], base[1][2:], name="Crate")           # no bottom face
    assert bottomless.findings.border_edges > 0
    c = generate("tripod-grid", mesh, TLS, 150, seed=0, caster=caster, keep_out=(sofa, shelf, bottomless))
    assert_tripods(c, mesh)
    for lo, hi in (((0.5, 0.5, 0.0), (3.0, 2.0, 2.0)), ((3.5, 2.0, 1.3), (5.5, 4.0, 1.6)),
                   ((4.0, 0.2, 0.0), (5.8, 1.6, 2.2))):
        assert not in_box(c.position, lo, hi).any()
    free = generate("tripod-grid", mesh, TLS, 150, seed=0, caster=caster)
    assert in_box(free.position, (0.5, 0.5, 0.0), (3.0, 2.0, 2.0)).any()       # without them some stood there


def test_a_scan_area_keeps_every_candidate_inside():
    mesh = empty_room()
    caster = numpy_caster(mesh)
    half = TargetMesh.from_arrays(*box((-1.0, -1.0, -1.0), (3.0, 5.0, 4.0)), name="West half")
    c = generate("tripod-grid", mesh, TLS, 80, seed=0, caster=caster, scan_area=half)
    assert_tripods(c, mesh)
    assert (c.position[:, 0] <= 3.0).all() and (c.position[:, 0] >= 0.6 - 1e-9).all()
    assert c.position[:, 0].max() > 2.5                   # the area is used up to its edge
    # A flat region drawn on the floor stands for its vertical prism.
    plane = TargetMesh.from_arrays(*rect(2, 0.0, (2.0, 5.0), (1.0, 3.0), +1), name="Plane")
    c = generate("tripod-grid", mesh, TLS, 80, seed=0, caster=caster, scan_area=plane)
    assert_tripods(c, mesh)
    assert in_box(c.position[:, :2], (2.0 - 1e-9, 1.0 - 1e-9), (5.0 + 1e-9, 3.0 + 1e-9)).all()


def test_around_an_object_on_its_ground_outside_its_footprint_and_keep_outs():
    mesh = TargetMesh.from_arrays(*box((0, 0, 0), (2.0, 1.0, 2.5)), name="statue")
    keep = TargetMesh.from_arrays(*box((-3.0, -3.0, -1.0), (5.0, 0.0, 4.0)), name="Road")
    c = generate("tripod-grid", mesh, TLS, 60, seed=0, caster=numpy_caster(mesh), keep_out=(keep,))
    assert c.layout == "around"
    np.testing.assert_allclose(c.position[:, 2], 1.5)
    assert not in_box(c.position[:, :2], (0, 0), (2.0, 1.0)).any()
    assert (c.position[:, 1] >= 0).all()
    assert distance_to_mesh(c.position, mesh).min() >= 0.6


# -- planning a floor of rooms ---------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def doorway_plan():
    mesh = two_rooms_with_a_doorway()
    settings = PlanSettings(sensor=TLS, samples=500, candidates=120, seed=0)
    return plan_scan(mesh, settings, numpy_caster(mesh))


def test_two_rooms_register_through_their_doorway(doorway_plan):
    r = doorway_plan
    doc = r.document
    assert doc["candidates"]["layout"] == "inside" and doc["registration"]["connected"]
    assert doc["coverage"]["area_fraction_coverable"] >= 0.9
    assert doc["coverage"]["area_fraction_covered"] == pytest.approx(doc["coverage"]["area_fraction_coverable"])
    room = np.array([0 if v["position"][0] < 4.0 else 1 for v in doc["views"]])
    assert set(room) == {0, 1}
    across = [(a, b) for a, b, _ in doc["registration"]["edges"] if room[a] != room[b]]
    assert across, "no registration edge joins the two rooms"
    # the views across share samples seen through the doorway (each sees into the other room)
    sees_other = [set(r.samples.points[r.matrix.column(doc["views"][a]["candidate"])][:, 0].round(2) > 4.05)
                  for a, _ in across[:1]]
    assert sees_other[0] == {False, True}


def test_the_plan_records_the_tripod_settings(doorway_plan, tmp_path):
    doc = json.loads(json.dumps(doorway_plan.document))
    c = doc["candidates"]
    assert c["tripod_heights"] == [1.2, 1.8] and c["clearance"] == 0.6
    assert c["keep_out"] == 0 and c["scan_area"] is None
    path = tmp_path / "plan.json"
    save_document(doc, path)
    assert load_document(path)["candidates"] == c
    try:
        import jsonschema
    except ImportError:
        jsonschema = None
    if jsonschema is not None:
        with open(os.path.join(os.path.dirname(__file__), "..", "..", "schema", "view-plan-1.json")) as fh:
            jsonschema.Draft202012Validator(json.load(fh)).validate(doc)
    c["tripod_heights"] = [2.0, 1.5]
    path.write_text(json.dumps(doc))
    with pytest.raises(PlanRuleError, match=r"candidates.tripod_heights: h_min 2 m is above h_max 1.5 m"):
        load_document(path)


def test_keep_out_and_scan_area_settings_reach_the_candidates():
    mesh = empty_room()
    sofa = TargetMesh.from_arrays(*box((0.5, 0.5, 0.0), (3.0, 2.0, 2.0)), name="Sofa")
    area = TargetMesh.from_arrays(*box((-1.0, -1.0, -1.0), (4.0, 5.0, 4.0)), name="Area")
    settings = PlanSettings(sensor=TLS, samples=200, candidates=40, keep_out=[sofa], scan_area=area,
                            tripod_heights=(1.3, 1.6), clearance=0.7)
    r = plan_scan(mesh, settings, numpy_caster(mesh))
    c = r.document["candidates"]
    assert c["tripod_heights"] == [1.3, 1.6] and c["clearance"] == 0.7 and c["keep_out"] == 1
    assert c["scan_area"] == "Area"
    pos = r.candidates.position
    assert not in_box(pos, (0.5, 0.5, 0.0), (3.0, 2.0, 2.0)).any() and (pos[:, 0] <= 4.0).all()
    assert_tripods(r.candidates, mesh, (1.3, 1.6), 0.7)


# -- bad input ------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("changes, message", [
    (dict(tripod_heights=(2.0, 1.5)), "tripod heights: h_min 2 m is above h_max 1.5 m"),
    (dict(tripod_heights=(float("nan"), 1.5)), "tripod heights must be finite"),
    (dict(tripod_heights=(-0.5, 1.5)), "tripod heights must be >= 0 m, got h_min -0.5 m"),
    (dict(tripod_heights=(1.5,)), "tripod heights must be two numbers MIN MAX"),
    (dict(clearance=-1.0), "clearance must be a finite number >= 0 m, got -1"),
    (dict(clearance=float("inf")), "clearance must be a finite number >= 0 m, got inf"),
    (dict(keep_out=("Sofa",)), "keep-out volume 0 must be a mesh, got str"),
    (dict(scan_area="Area"), "the scan area must be a mesh, got str"),
])
def test_bad_settings_are_refused(changes, message):
    with pytest.raises(PlanInputError, match=message.replace("(", r"\(").replace(")", r"\)")):
        PlanSettings(sensor=TLS, **changes).validated()


def test_keep_outs_are_for_tripods():
    sofa = TargetMesh.from_arrays(*box((0, 0, 0), (1, 1, 1)), name="Sofa")
    with pytest.raises(PlanInputError, match="keep-out volumes and a scan area place tripod-grid candidates"):
        PlanSettings(sensor=preset("desktop-triangulation"), keep_out=(sofa,)).validated()


def test_a_room_without_free_space_at_tripod_height():
    mesh = empty_room((4.0, 3.0, 1.0), name="crawl space")
    with pytest.raises(PlanInputError) as err:
        generate("tripod-grid", mesh, TLS, 50, seed=0, caster=numpy_caster(mesh))
    assert str(err.value) == ("no free space at tripod height 1.2-1.8 m with 0.6 m clearance in 'crawl space' "
                              "(bounding box 4 x 3 x 1 m)")
    # through the planner, before any matrix
    with pytest.raises(PlanInputError, match="no free space at tripod height 1.2-1.8 m"):
        plan_scan(mesh, PlanSettings(sensor=TLS, samples=100, candidates=50), numpy_caster(mesh))


def test_a_clearance_larger_than_the_room():
    mesh = empty_room((4.0, 3.0, 2.6), name="room")
    with pytest.raises(PlanInputError) as err:
        generate("tripod-grid", mesh, TLS, 50, seed=0, caster=numpy_caster(mesh), clearance=2.0)
    text = str(err.value)
    assert text.startswith("clearance 2 m is larger than the room: no free point at tripod height 1.2-1.8 m "
                           "in 'room' (bounding box 4 x 3 x 2.6 m) is that far from every surface (the farthest is ")
    far = float(text.rsplit(" ", 2)[-2])
    assert 1.2 <= far <= 1.5                    # 1.5 m to the nearest long wall at best


def test_a_scan_area_outside_the_room():
    mesh = empty_room((4.0, 3.0, 2.6), name="room")
    away = TargetMesh.from_arrays(*box((10, 10, 0), (12, 12, 3)), name="Garden")
    with pytest.raises(PlanInputError, match=r"no free space at tripod height 1.2-1.8 m with 0.6 m clearance in "
                                             r"'room' \(bounding box 4 x 3 x 2.6 m\) inside scan area 'Garden'"):
        generate("tripod-grid", mesh, TLS, 50, seed=0, caster=numpy_caster(mesh), scan_area=away)


def test_same_seed_same_candidates_progress_and_cancel():
    from core.errors import PlanCancelled
    mesh = two_rooms_with_a_doorway()
    caster = numpy_caster(mesh)
    seen = []
    a = generate("tripod-grid", mesh, TLS, 50, seed=3, caster=caster, progress=lambda f, t: seen.append((f, t)))
    b = generate("tripod-grid", mesh, TLS, 50, seed=3, caster=caster)
    np.testing.assert_array_equal(a.position, b.position)
    assert seen and all(0 <= f <= 1 for f, _ in seen) and seen[0][1] == "feasible view octree"
    with pytest.raises(PlanCancelled):
        generate("tripod-grid", mesh, TLS, 50, seed=3, caster=caster, should_cancel=lambda: True)
