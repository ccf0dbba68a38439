"""Scan simulation and verified coverage (issue 11, must-haves 2 and 3): core/simulate.py, core/verify.py.

The verified faces of a plan are recomputed here independently (the full scan pattern written out as
loops, every constraint spelled out per ray, NumpyRayCaster) and must equal the module's; a face no view
sees is an uncovered region of the right area; noise and dropouts are reproducible by seed; point clouds
parse back.
"""

import json
import math
import os

import numpy as np
import pytest

from core.errors import PlanInputError
from core.mesh import TargetMesh
from core.plan import validate_document
from core.raycast import NumpyRayCaster
from core.sensors import Sensor
from core.simulate import (View, auto_stride, pattern_size, ply_bytes, scan, scan_pattern, write_ply)
from core.verify import check_overlap, face_pairs, uncovered_regions, verify_plan

from helpers import box, merge, quad

CAMERA = Sensor(type="camera", range=(0.05, 1.0), fov=(60.0, 50.0), max_incidence=80.0, angular_step=0.01,
                frustum_margin=0.05, standoff=0.3).validated()
TRIANGULATION = Sensor(type="triangulation", range=(0.05, 1.0), fov=(40.0, 30.0), max_incidence=75.0,
                       baseline=0.08, angular_step=0.01, frustum_margin=0.05, standoff=0.3).validated()
TLS = Sensor(type="tls", range=(0.1, 10.0), vertical_fov=(0.0, 30.0), max_incidence=85.0, angular_step=0.02,
             standoff=1.0).validated()


def look(position, target=(0.0, 0.0, 0.0), up=(0.0, 0.0, 1.0)):
    """(position, unit direction, unit up) of a view at `position` looking at `target`."""
    o = np.asarray(position, float)
    a = np.asarray(target, float) - o
    a /= np.linalg.norm(a)
    u = np.asarray(up, float)
    if abs(np.dot(u, a)) > 0.99:
        u = np.array([0.0, 1.0, 0.0])
    u = u - np.dot(u, a) * a
    return o, a, u / np.linalg.norm(u)


def make_doc(mesh, sensor, poses, estimated=None):
    """A valid view-plan document with the given views [(position, direction, up)] of `mesh`."""
    n = len(poses)
    estimated = estimated or [(i + 1) / n for i in range(n)]
    views = [{"id": i, "name": f"Scan_{i:03d}", "candidate": i, "position": list(map(float, o)),
              "direction": list(map(float, a)), "up": list(map(float, u)), "new_points": 1,
              "coverage_after": estimated[i], "registers_with": list(range(i))} for i, (o, a, u) in enumerate(poses)]
    doc = {
        "format": "scan-planner/view-plan", "version": 1,
        "generator": {"name": "test", "version": "0"}, "created": "2024-01-01T00:00:00Z", "units": "m",
        "target": {"name": mesh.name, "faces": len(mesh.faces), "area": mesh.area,
                   "bbox_min": list(map(float, mesh.bbox_min)), "bbox_max": list(map(float, mesh.bbox_max)),
                   "scale": 1.0},
        "sensor": sensor.to_json(),
        "sampling": {"count": 100, "seed": 0, "method": "farthest-point"},
        "candidates": {"count": max(n, 1), "method": "hand", "standoff": 0.3},
        "solver": {"method": "greedy", "registration_threshold": 0.2, "target_coverage": 1.0, "normalizer": 1},
        "views": views,
        "registration": {"threshold": 0.2, "edges": [[a, b, 0.5] for a in range(n) for b in range(a + 1, n)],
                         "connected": True},
        "coverage": {"points": 100, "points_coverable": 100, "points_covered": 100,
                     "area_fraction_coverable": 1.0, "area_fraction_covered": 1.0},
        "timing": {"total": 1.0},
    }
    return validate_document(doc)


def cube(size=0.1, centre=(0.0, 0.0, 0.0)):
    c = np.asarray(centre, float)
    return TargetMesh.from_arrays(*box(c - size / 2, c + size / 2), name="cube")


def two_boxes():
    """A wide slab and a small box in front of it (it shadows the slab for the laser and the camera)."""
    return TargetMesh.from_arrays(*merge(box((-0.15, -0.15, -0.05), (0.15, 0.15, 0.0)),
                                         box((-0.02, -0.03, 0.0), (0.03, 0.02, 0.05))), name="two boxes")


# --- An independent recomputation: the full pattern as loops, the constraints per ray ---------------------------

def reference_pattern(sensor, o, a, u):
    """Every ray direction of the sensor's full pattern, written out from the definitions in core/simulate.py."""
    s = sensor.angular_step
    r = np.cross(a, u)
    dirs = []
    if sensor.type == "camera":
        h, v = (math.radians(x) / 2 for x in sensor.fov)
        nh, nv = int(math.tan(h) / s + 1e-9), int(math.tan(v) / s + 1e-9)
        for i in range(-nh, nh + 1):
            for j in range(-nv, nv + 1):
                d = a + i * s * r + j * s * u
                dirs.append(d / np.linalg.norm(d))
    elif sensor.type == "triangulation":
        h, v = (math.radians(x) / 2 for x in sensor.fov)
        nh, nv = int(h / s + 1e-9), int(v / s + 1e-9)
        for i in range(-nh, nh + 1):                          # a laser stripe at alpha = i s
            alpha = i * s
            for j in range(-nv, nv + 1):                      # points along it at beta = j s
                beta = j * s
                dirs.append(math.cos(beta) * (math.cos(alpha) * a + math.sin(alpha) * r) + math.sin(beta) * u)
    else:
        top, bottom = (math.radians(x) for x in sensor.vertical_fov)
        psi0 = math.atan2(a[1], a[0])
        for i in range(math.ceil(top / s - 1e-9), int((math.pi - bottom) / s + 1e-9) + 1):
            theta = i * s
            for j in range(math.ceil(2 * math.pi / s - 1e-9)):
                psi = psi0 + j * s
                dirs.append([math.sin(theta) * math.cos(psi), math.sin(theta) * math.sin(psi), math.cos(theta)])
    return np.array(dirs)


def reference_points(sensor, mesh, o, a, u, eps):
    """(faces hit (k,), hit points (k, 3)) that pass every constraint of the contract, ray by ray."""
    caster = NumpyRayCaster(mesh.vertices, mesh.faces)
    dirs = reference_pattern(sensor, o, a, u)
    dist, face = caster.first_hit(np.repeat(o[None], len(dirs), 0), dirs, np.inf)
    lo, hi = sensor.range
    cos_max = math.cos(math.radians(sensor.max_incidence))
    r = np.cross(a, u)
    faces, points = [], []
    for d, t, f in zip(dirs, dist, face):
        if f < 0:
            continue
        p = o + t * d
        n = mesh.face_normals[f]
        w = p - o
        if sensor.type == "tls":
            if not lo <= t <= hi:
                continue
            theta = math.degrees(math.acos(max(-1.0, min(1.0, w[2] / t))))
            if not sensor.vertical_fov[0] <= theta <= 180 - sensor.vertical_fov[1]:
                continue
        else:
            z = w @ a
            if not lo <= z <= hi:
                continue
            if abs(w @ r) > z * math.tan(math.radians(sensor.fov[0]) / 2):
                continue
            if abs(w @ u) > z * math.tan(math.radians(sensor.fov[1]) / 2):
                continue
        cos_phi = -(n @ w) / t
        if not (cos_phi > 0 and cos_phi >= cos_max):
            continue
        if sensor.min_density and cos_phi / (sensor.angular_step * t) < sensor.min_density:
            continue
        if sensor.type == "triangulation":
            c = o + sensor.baseline * r
            wc = p - c
            lc = np.linalg.norm(wc)
            cos_c = -(n @ wc) / lc
            if not (cos_c > 0 and cos_c >= cos_max):
                continue
            first, _ = caster.first_hit(c[None], (wc / lc)[None], np.array([lc - eps]))
            if first[0] < lc - eps:                       # the camera's segment is blocked
                continue
        faces.append(f)
        points.append(p)
    return np.array(faces, dtype=np.int64), np.array(points).reshape(-1, 3)


@pytest.mark.parametrize("sensor", [CAMERA, TRIANGULATION], ids=["camera", "triangulation"])
def test_verified_faces_equal_an_independent_recomputation(sensor):
    mesh = two_boxes()
    poses = [look((0.25, 0.1, 0.3)), look((-0.3, -0.1, 0.25)), look((0.05, -0.35, 0.2)), look((0.0, 0.0, 0.4))]
    doc = make_doc(mesh, sensor, poses)
    eps = 1e-4 * mesh.diagonal
    result = verify_plan(doc, mesh, NumpyRayCaster(mesh.vertices, mesh.faces), stride=1)
    verified = np.zeros(len(mesh.faces), dtype=bool)
    fractions, total_points = [], 0
    for o, a, u in poses:
        f, p = reference_points(sensor, mesh, o, a, u, eps)
        verified[f] = True
        total_points += len(f)
        fractions.append(mesh.face_areas[verified].sum() / mesh.area)
    assert verified.any() and not verified.all()
    np.testing.assert_array_equal(result.verified, verified)
    block = result.block
    assert block["area_fraction_verified"] == pytest.approx(fractions[-1], abs=1e-12)
    assert [p["verified"] for p in block["progression"]] == pytest.approx(fractions, abs=1e-12)
    assert [p["estimated"] for p in block["progression"]] == [v["coverage_after"] for v in doc["views"]]
    assert block["simulation"]["points"] == total_points
    # The unverified area is the regions' area.
    assert sum(r["area"] for r in block["uncovered"]["regions"]) == pytest.approx(
        mesh.area * (1 - fractions[-1]), rel=1e-9)


def test_triangulation_needs_the_camera_to_see_each_point():
    """Points the laser measures but the camera (baseline to the right) cannot see are not measured."""
    mesh = two_boxes()
    o, a, u = look((0.0, 0.0, 0.3))
    view = View.of(0, o, a, u)
    caster = NumpyRayCaster(mesh.vertices, mesh.faces)
    with_camera = scan(view, TRIANGULATION, mesh, caster)
    no_baseline = scan(view, Sensor(**{**TRIANGULATION.__dict__, "baseline": 0.0}).validated(), mesh, caster)
    assert 0 < len(with_camera) < len(no_baseline)
    f, p = reference_points(TRIANGULATION, mesh, o, a, u, mesh.epsilon)
    assert len(with_camera) == len(f)
    assert with_camera.rays > len(scan_pattern(TRIANGULATION, view, 1, (mesh.bbox_min, mesh.bbox_max)))


def test_face_outside_every_frustum_is_an_uncovered_region_of_its_area():
    mesh = cube(0.1)
    poses = [look(p) for p in ((0.3, 0, 0), (-0.3, 0, 0), (0, 0.3, 0), (0, -0.3, 0), (0, 0, 0.3))]
    doc = make_doc(mesh, CAMERA, poses)
    block = verify_plan(doc, mesh, NumpyRayCaster(mesh.vertices, mesh.faces), stride=1).block
    assert block["fine_faces"] == 12
    assert block["area_fraction_verified"] == pytest.approx(5 / 6)
    assert [p["verified"] for p in block["progression"]] == pytest.approx([1 / 6, 2 / 6, 3 / 6, 4 / 6, 5 / 6])
    (region,) = block["uncovered"]["regions"]
    assert region["faces"] == 2
    assert region["area"] == pytest.approx(0.01)
    assert region["centroid"] == pytest.approx([0.0, 0.0, -0.05])
    assert block["uncovered"] == {"faces": 2, "area": pytest.approx(0.01), "regions": [region]}


def test_regions_are_connected_patches_largest_first():
    """Two separate unseen boxes: two regions, the larger first, each with its own area and centroid."""
    mesh = TargetMesh.from_arrays(*merge(box((-0.1, -0.1, -0.1), (0.1, 0.1, 0.1)), box((0.9, -0.05, -0.05),
                                                                                      (1.0, 0.05, 0.05))))
    regions = uncovered_regions(mesh, np.zeros(24, dtype=bool))
    assert [r["faces"] for r in regions] == [12, 12]
    assert [r["area"] for r in regions] == pytest.approx([6 * 0.04, 6 * 0.01])
    assert regions[0]["centroid"] == pytest.approx([0, 0, 0], abs=1e-12)
    assert regions[1]["centroid"] == pytest.approx([0.95, 0, 0])
    seen = np.zeros(24, dtype=bool)
    seen[[0, 1, 12]] = True                      # one side of the first box, one triangle of the second
    regions = uncovered_regions(mesh, seen)
    assert [r["faces"] for r in regions] == [10, 11]
    fa, fb = face_pairs(mesh.faces)
    assert len(fa) == 36 and not np.any((fa < 12) != (fb < 12))      # 18 edges a box, never across
    assert uncovered_regions(mesh, np.ones(24, dtype=bool)) == []


def test_a_sheet_has_two_sides_each_verified_on_its_own():
    """An open sheet is surface on both sides (as the planner samples it): seen from above, its back stays
    an uncovered region of its whole area."""
    mesh = TargetMesh.from_arrays(*quad((0, 0, 0), (0, 0, 1), 0.2), name="sheet")
    assert mesh.two_sided.all()
    doc = make_doc(mesh, CAMERA, [look((0.0, 0.05, 0.3))])
    result = verify_plan(doc, mesh, NumpyRayCaster(mesh.vertices, mesh.faces))
    np.testing.assert_array_equal(result.verified, [True, True, False, False])
    assert result.block["area_fraction_verified"] == pytest.approx(0.5)
    (back,) = result.block["uncovered"]["regions"]
    assert back["faces"] == 2 and back["area"] == pytest.approx(0.04)
    below = make_doc(mesh, CAMERA, [look((0.0, 0.05, 0.3)), look((0.0, 0.05, -0.3))])
    assert verify_plan(below, mesh, NumpyRayCaster(mesh.vertices, mesh.faces)).verified.all()


def grid(size, cells, z=0.0):
    """A square grid of 2 x cells^2 triangles in the plane z, facing +Z."""
    x = np.linspace(-size / 2, size / 2, cells + 1)
    xx, yy = np.meshgrid(x, x, indexing="ij")
    v = np.column_stack([xx.ravel(), yy.ravel(), np.full(xx.size, z)])
    idx = np.arange(v.shape[0]).reshape(cells + 1, cells + 1)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    return v, np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])])


def test_tls_sphere_leaves_the_blind_cone_below_unverified():
    """A TLS 0.5 m above a floor, blind within 30 degrees of the nadir: the disc under it stays unverified."""
    mesh = TargetMesh.from_arrays(*grid(2.0, 16), name="floor")
    m = len(mesh.faces)
    o = np.array([0.0, 0.0, 0.5])
    tls = Sensor(**{**TLS.__dict__, "angular_step": 0.03}).validated()
    doc = make_doc(mesh, tls, [(o, np.array([1.0, 0, 0]), np.array([0, 0, 1.0]))])
    caster = NumpyRayCaster(mesh.vertices, mesh.faces)
    result = verify_plan(doc, mesh, caster, stride=1)
    front = result.verified[:m]
    assert not result.verified[m:].any()                     # the floor is a sheet: its back is never seen
    centre = mesh.vertices[mesh.faces].mean(axis=1)
    radius = np.linalg.norm(centre[:, :2], axis=1)
    blind = 0.5 * math.tan(math.radians(30))                 # 0.289 m
    cell = 0.125 * math.sqrt(2)
    assert not front[radius < blind - cell].any()
    assert front[(radius > blind + cell) & (radius < 0.8)].all()   # farther, rays hit the floor > 5 cm apart
    back, disc = result.block["uncovered"]["regions"][:2]   # then single triangles far out, between rays
    assert back["area"] == pytest.approx(4.0) and back["faces"] == m
    assert disc["centroid"] == pytest.approx([0, 0, 0], abs=0.02)
    assert math.pi * (blind - cell) ** 2 < disc["area"] < math.pi * (blind + cell) ** 2
    # the same faces as the full spherical pattern cast ray by ray
    f, _ = reference_points(tls, mesh, o, np.array([1.0, 0, 0]), np.array([0, 0, 1.0]), mesh.epsilon)
    expected = np.zeros(m, dtype=bool)
    expected[f] = True
    np.testing.assert_array_equal(front, expected)


# --- The pattern: windows, strides --------------------------------------------------------------------------------

@pytest.mark.parametrize("sensor", [CAMERA, TRIANGULATION, TLS], ids=["camera", "triangulation", "tls"])
def test_window_keeps_every_ray_that_can_hit(sensor):
    """Cutting the pattern to the mesh's box loses no point: the same scan as with the whole pattern."""
    mesh = two_boxes()
    caster = NumpyRayCaster(mesh.vertices, mesh.faces)
    for position in ((0.25, 0.1, 0.3), (0.6, -0.4, 0.1), (0.0, 0.0, 0.2)):
        view = View.of(0, *look(position))
        cut = scan(view, sensor, mesh, caster)
        whole = scan(view, sensor, mesh, caster, bbox=(np.full(3, -1e3), np.full(3, 1e3)))
        np.testing.assert_array_equal(np.sort(cut.faces), np.sort(whole.faces))
        assert len(cut) == len(whole)
        if len(cut):
            key = np.lexsort(cut.points.T)
            np.testing.assert_allclose(cut.points[key], whole.points[np.lexsort(whole.points.T)], atol=1e-12)
        assert pattern_size(sensor, view, 1, (mesh.bbox_min, mesh.bbox_max)) <= len(scan_pattern(sensor, view))
    if sensor.type != "tls":                                  # looking away from the mesh: not a ray cast
        away = scan(View.of(0, *look((0.0, 0.0, 0.3), target=(0.0, 0.0, 1.0))), sensor, mesh, caster)
        assert away.rays == 0 and len(away) == 0


def test_stride_subsamples_the_full_pattern_and_density_uses_the_real_step():
    view = View.of(0, *look((0.0, 0.0, 0.3)))
    full = scan_pattern(TRIANGULATION, view, 1)
    third = scan_pattern(TRIANGULATION, view, 3)
    assert set(np.round(third.rows / TRIANGULATION.angular_step).astype(int)) <= set(
        np.round(full.rows / TRIANGULATION.angular_step).astype(int))
    assert all(round(x / TRIANGULATION.angular_step) % 3 == 0 for x in third.rows)
    assert len(third) < len(full) / 8
    assert len(full) == (2 * int(math.radians(20) / 0.01 + 1e-9) + 1) * (2 * int(math.radians(15) / 0.01 + 1e-9) + 1)
    k = auto_stride(TRIANGULATION, view, max_rays=200)
    assert pattern_size(TRIANGULATION, view, k) <= 200 < pattern_size(TRIANGULATION, view, k - 1)
    # Density from the real angular step: a wall at 0.3 m measured at 1 / (0.01 x 0.3) = 333 points a metre.
    wall = TargetMesh.from_arrays(*grid(0.4, 4), name="wall")
    caster = NumpyRayCaster(wall.vertices, wall.faces)
    for needed, measured in ((300.0, True), (340.0, False)):
        dense = Sensor(**{**TRIANGULATION.__dict__, "min_density": needed, "baseline": 0.0}).validated()
        points = [len(scan(view, dense, wall, caster, stride=k)) for k in (1, 4)]
        assert (points[0] > 0) is measured and (points[1] > 0) is measured
        assert points[1] < points[0] / 10 or not measured


# --- Noise and dropouts -------------------------------------------------------------------------------------------

def test_noise_and_dropout_are_reproducible_by_seed():
    mesh = cube(0.1)
    view = View.of(0, *look((0.3, 0.02, 0.1)))
    caster = NumpyRayCaster(mesh.vertices, mesh.faces)
    clean = scan(view, CAMERA, mesh, caster)
    runs = [scan(view, CAMERA, mesh, caster, rng=np.random.default_rng(seed), noise=0.002, dropout=0.3)
            for seed in (7, 7, 8)]
    np.testing.assert_array_equal(runs[0].points, runs[1].points)
    np.testing.assert_array_equal(runs[0].faces, runs[1].faces)
    assert len(runs[0]) != len(runs[2]) or not np.array_equal(runs[0].points, runs[2].points)
    assert 0.6 < len(runs[0]) / len(clean) < 0.8
    # noise moves points along their rays by about sigma
    only_noise = scan(view, CAMERA, mesh, caster, rng=np.random.default_rng(1), noise=0.002)
    assert len(only_noise) == len(clean)
    np.testing.assert_array_equal(only_noise.faces, clean.faces)
    off = only_noise.range - clean.range
    assert np.std(off) == pytest.approx(0.002, rel=0.1)
    along = np.einsum("ij,ij->i", only_noise.points - view.position, clean.points - view.position)
    np.testing.assert_allclose(along, only_noise.range * clean.range, rtol=1e-9)
    # verify_plan: the same seed the same result; dropout 1 verifies nothing
    doc = make_doc(mesh, CAMERA, [look((0.3, 0.02, 0.1)), look((0, 0, 0.3))])
    a = verify_plan(doc, mesh, caster, noise=0.001, dropout=0.5, seed=3).block
    b = verify_plan(doc, mesh, caster, noise=0.001, dropout=0.5, seed=3).block
    assert a["progression"] == b["progression"] and a["simulation"]["points"] == b["simulation"]["points"]
    none = verify_plan(doc, mesh, caster, dropout=1.0, seed=3).block
    assert none["area_fraction_verified"] == 0.0 and none["simulation"]["points"] == 0
    assert none["uncovered"]["area"] == pytest.approx(mesh.area)
    assert [p["verified"] for p in none["progression"]] == [0.0, 0.0]


def test_bad_noise_or_dropout_is_refused():
    mesh = cube(0.1)
    view = View.of(0, *look((0.3, 0, 0)))
    caster = NumpyRayCaster(mesh.vertices, mesh.faces)
    for kw in ({"noise": -1.0}, {"noise": math.nan}, {"dropout": 1.5}, {"dropout": -0.1}, {"stride": 0}):
        with pytest.raises(PlanInputError):
            scan(view, CAMERA, mesh, caster, **kw)


# --- Point clouds -------------------------------------------------------------------------------------------------

def read_ply(path):
    """A tiny PLY reader: (properties, vertex array) of an ASCII or binary little-endian vertex PLY."""
    with open(path, "rb") as fh:
        data = fh.read()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    header = data[:end].decode("ascii").splitlines()
    assert header[0] == "ply"
    fmt = header[1].split()[1]
    count = next(int(line.split()[2]) for line in header if line.startswith("element vertex"))
    types = {"float": "<f4", "double": "<f8", "int": "<i4", "uint": "<u4", "uchar": "u1"}
    props = [(line.split()[2], types[line.split()[1]]) for line in header if line.startswith("property")]
    if fmt == "ascii":
        rows = data[end:].decode("ascii").split("\n")[:count]
        return [p for p, _ in props], np.array([[float(x) for x in r.split()] for r in rows]).reshape(count, -1)
    assert fmt == "binary_little_endian"
    arr = np.frombuffer(data[end:], dtype=np.dtype(props), count=count)
    assert len(data) == end + count * arr.dtype.itemsize
    return [p for p, _ in props], arr


def test_point_clouds_parse_back(tmp_path):
    mesh = two_boxes()
    doc = make_doc(mesh, TRIANGULATION, [look((0.25, 0.1, 0.3)), look((-0.3, -0.1, 0.25))])
    written = []

    def save(s):
        path = tmp_path / f"scan_{s.view:03d}.ply"
        write_ply(path, s)
        written.append((path, s))

    verify_plan(doc, mesh, NumpyRayCaster(mesh.vertices, mesh.faces), on_scan=save)
    assert [s.view for _, s in written] == [0, 1]
    for path, s in written:
        names, arr = read_ply(path)
        assert names == ["x", "y", "z", "view"]
        assert len(arr) == len(s) > 0
        assert set(arr["view"].tolist()) == {s.view}
        np.testing.assert_allclose(np.column_stack([arr["x"], arr["y"], arr["z"]]), s.points, atol=1e-6)
    empty = tmp_path / "empty.ply"
    empty.write_bytes(ply_bytes(np.zeros((0, 3)), 5))
    assert len(read_ply(empty)[1]) == 0


# --- Bad input ----------------------------------------------------------------------------------------------------

def test_a_fine_mesh_elsewhere_or_in_other_units_is_refused_with_both_boxes():
    mesh = cube(0.1)
    doc = make_doc(mesh, CAMERA, [look((0.3, 0, 0))])
    check_overlap(doc, mesh)
    check_overlap(doc, cube(0.12, centre=(0.01, 0, 0)))
    for other in (cube(0.1, centre=(5.0, 0, 0)), cube(10.0), cube(0.001)):
        with pytest.raises(PlanInputError) as err:
            verify_plan(doc, other, NumpyRayCaster(other.vertices, other.faces))
        text = str(err.value)
        assert "fine mesh box" in text and "plan target box [-0.05, -0.05, -0.05]..[0.05, 0.05, 0.05] m" in text
        assert "\n" not in text


def test_a_plan_without_views_is_refused():
    mesh = cube(0.1)
    doc = make_doc(mesh, CAMERA, [])
    with pytest.raises(PlanInputError, match="no views"):
        verify_plan(doc, mesh, NumpyRayCaster(mesh.vertices, mesh.faces))


# --- A planned plan, end to end in core -----------------------------------------------------------------------------

def test_a_planned_box_verifies_close_to_its_estimate_and_the_document_stays_valid():
    from core.pipeline import PlanSettings, plan_scan
    mesh = cube(0.1)
    sensor = Sensor(type="triangulation", range=(0.15, 0.6), fov=(40.0, 30.0), max_incidence=70.0, baseline=0.05,
                    angular_step=0.004, frustum_margin=0.05).validated()
    caster = NumpyRayCaster(mesh.vertices, mesh.faces)
    result = plan_scan(mesh, PlanSettings(sensor=sensor, samples=200, candidates=150, solver="greedy"), caster)
    doc = json.loads(json.dumps(result.document))
    v = verify_plan(doc, mesh, caster)
    block = v.block
    prog = block["progression"]
    assert len(prog) == len(doc["views"]) and [p["view"] for p in prog] == list(range(len(prog)))
    assert all(x["verified"] <= y["verified"] for x, y in zip(prog, prog[1:]))
    assert block["area_fraction_verified"] == prog[-1]["verified"]
    assert block["area_fraction_verified"] > 0.9 * doc["coverage"]["area_fraction_covered"]
    doc["verification"] = block
    validate_document(json.loads(json.dumps(doc)))
    jsonschema = pytest.importorskip("jsonschema")
    with open(os.path.join(os.path.dirname(__file__), "..", "..", "schema", "view-plan-1.json")) as fh:
        schema = jsonschema.Draft202012Validator(json.load(fh))
    assert list(schema.iter_errors(json.loads(json.dumps(doc)))) == []
    bad = json.loads(json.dumps(doc))
    bad["verification"]["progression"][0]["verified"] = 1.5
    assert list(schema.iter_errors(bad))
