"""Point-to-plane ICP of simulated scans (issue 11, must-have 4): core/icp.py and verify_plan(registration=...).

Nearest neighbours of both engines (scipy's cKDTree, the numpy voxel grid) against brute force; ICP
recovering a known rigid motion of a simulated scan of a bumpy sheet, the same with either engine; a flat
square's overlap reported free to slide in its plane and turn about its normal; a cylinder's free slide and
turn about its own axis; eigenvalues that do not depend on the units; the registration sub-block of a
verification, reproducible by seed.
"""

import json
import math
import os

import numpy as np
import pytest

from core import icp
from core.errors import PlanInputError
from core.mesh import TargetMesh
from core.raycast import NumpyRayCaster
from core.sensors import Sensor
from core.simulate import View, scan
from core.verify import scan_cloud, verify_plan

from helpers import quad
from test_simulate_verify import look, make_doc

HAVE_KDTREE, KDTREE_MESSAGE = icp.kdtree_status()
ENGINES = ["grid", pytest.param("kdtree", marks=pytest.mark.skipif(not HAVE_KDTREE, reason=KDTREE_MESSAGE))]

# A camera whose scans of a 0.2 m sheet from 0.25 m have ~4,000 points 3-4 mm apart.
CAMERA = Sensor(type="camera", range=(0.05, 1.0), fov=(60.0, 50.0), max_incidence=80.0, angular_step=0.015,
                frustum_margin=0.05, standoff=0.25).validated()


def bumpy_sheet(n=24, size=0.2):
    """A square sheet in z = 0 with bumps of a few millimetres that hold every motion: (vertices, faces)."""
    x, y = np.meshgrid(np.linspace(-size / 2, size / 2, n + 1), np.linspace(-size / 2, size / 2, n + 1))
    z = 0.008 * np.sin(2 * np.pi * x / 0.09) * np.cos(2 * np.pi * y / 0.07) + 0.004 * np.sin(2 * np.pi * (x + y) / 0.13)
    v = np.column_stack([x.ravel(), y.ravel(), z.ravel()])
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    a = (i * (n + 1) + j).ravel()
    f = np.concatenate([np.column_stack([a, a + 1, a + n + 2]), np.column_stack([a, a + n + 2, a + n + 1])])
    return v, f


def two_scans(mesh, offset=0.035):
    """Scans of `mesh` from 0.25 m above (-offset, 0) and (offset, 0.01): [(View, ScanPoints)] x 2."""
    out = []
    for k, (x, y) in enumerate(((-offset, 0.0), (offset, 0.01))):
        o, a, u = look((x, y, 0.25), (x, y, 0.0), up=(0.0, 1.0, 0.0))
        view = View.of(k, o, a, u)
        out.append((view, scan(view, CAMERA, mesh, NumpyRayCaster(mesh.vertices, mesh.faces))))
    return out


@pytest.fixture(scope="module")
def sheet():
    mesh = TargetMesh.from_arrays(*bumpy_sheet(), name="sheet")
    return mesh, two_scans(mesh)


@pytest.fixture(scope="module")
def square():
    mesh = TargetMesh.from_arrays(*quad((0.0, 0.0, 0.0), (0.0, 0.0, 1.0), 0.2), name="square")
    return mesh, two_scans(mesh)


# ---------------------------------------------------------------------------------------------------------------
# Nearest neighbours

def surface_and_volume_points(seed=3):
    rng = np.random.default_rng(seed)
    uv = rng.random((3000, 2)) * 0.1
    sheet = np.column_stack([uv, 0.01 * np.sin(uv[:, 0] * 60)])
    return np.concatenate([sheet, rng.random((400, 3)) * [0.1, 0.1, 0.03]])


@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("radius", [0.0015, 0.004, 0.03])
def test_nearest_within_a_radius_is_the_brute_force_nearest(engine, radius):
    points = surface_and_volume_points()
    rng = np.random.default_rng(7)
    queries = np.concatenate([rng.random((500, 3)) * [0.12, 0.12, 0.05] - 0.01,      # some beyond the grid
                              points[:50] + 1e-4, [[5.0, 5.0, 5.0], [-3.0, 0.0, 0.0]]])
    d = np.linalg.norm(queries[:, None] - points[None], axis=2)
    best = d.argmin(axis=1)
    near = d[np.arange(len(queries)), best] <= radius
    dist, index = icp.neighbour_index(points, engine).nearest(queries, radius)
    assert np.array_equal(index, np.where(near, best, -1))
    assert np.allclose(dist[near], d[np.arange(len(queries)), best][near], rtol=0, atol=1e-12)
    assert np.all(np.isinf(dist[~near]))
    assert near.sum() > 50 and (~near).sum() >= 2


@pytest.mark.parametrize("engine", ENGINES)
def test_k_nearest_within_a_radius_are_the_brute_force_ones_in_order(engine):
    points = surface_and_volume_points()
    queries = points[::37]
    radius, k = 0.004, 6
    d = np.linalg.norm(queries[:, None] - points[None], axis=2)
    found = icp.neighbour_index(points, engine).within(queries, radius, k)
    for row, got in zip(d, found):
        expected = [j for j in np.argsort(row, kind="stable")[:k] if row[j] <= radius]
        assert got[:len(expected)].tolist() == expected and np.all(got[len(expected):] == -1)


@pytest.mark.parametrize("engine", ENGINES)
def test_point_spacing_of_a_regular_grid_is_its_step(engine):
    g = np.arange(40) * 0.0025
    x, y = np.meshgrid(g, g)
    points = np.column_stack([x.ravel(), y.ravel(), 0.3 * x.ravel()])       # a tilted plane: step 0.0025 x 1.044
    assert icp.point_spacing(points, icp.neighbour_index(points, engine)) == pytest.approx(0.0025)


@pytest.mark.parametrize("engine", ENGINES)
def test_pca_normals_of_a_sphere_point_outwards_to_the_scanner(engine):
    rng = np.random.default_rng(1)
    d = rng.normal(size=(4000, 3))
    d[:, 2] = np.abs(d[:, 2]) + 1.0                                          # a cap about +z
    d /= np.linalg.norm(d, axis=1)[:, None]
    points = 0.05 * d
    normals = icp.pca_normals(points, (0.0, 0.0, 0.3), icp.neighbour_index(points, engine), 0.006)
    found = np.all(np.isfinite(normals), axis=1)                            # NaN: fewer than 3 neighbours
    assert found.mean() > 0.95
    angle = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", normals[found], d[found]), -1, 1)))
    assert np.percentile(angle, 95) < 3.0 and angle.max() < 10.0


# ---------------------------------------------------------------------------------------------------------------
# ICP

def face_normals(mesh, scan_points):
    return mesh.face_normals[scan_points.faces] * np.where(scan_points.back, -1.0, 1.0)[:, None]


def test_icp_recovers_a_known_rigid_motion_of_a_scan_alike_with_both_neighbour_engines(sheet):
    mesh, ((_, a), (_, b)) = sheet
    assert len(a) > 2000 and len(b) > 2000
    motion = icp.rotation_matrix(np.radians(3.0) * np.array([0.6, -0.48, 0.64]))
    shift = np.array([0.004, -0.002, 0.003])
    results = {}
    for engine in [e if isinstance(e, str) else e.values[0] for e in ENGINES]:
        if engine == "kdtree" and not HAVE_KDTREE:
            continue
        target = icp.Cloud(a.points, face_normals(mesh, a), engine)
        # scan b moved away by (motion, shift): ICP from the identity must find the inverse
        moved = icp.Cloud(b.points @ motion.T + shift, face_normals(mesh, b) @ motion.T, engine)
        res = icp.icp(moved, target, np.eye(3), np.zeros(3), start_distance=0.02,
                      rng=np.random.default_rng(0))
        back_rotation = res.rotation @ motion
        back_shift = res.rotation @ shift + res.translation
        centre = b.points.mean(axis=0)
        # well within the 1 mm and 0.1 degree of --register (the rest: point-to-plane on 8 mm facets)
        assert math.degrees(icp.rotation_angle(back_rotation)) < 0.01
        assert np.linalg.norm(back_rotation @ centre + back_shift - centre) < 1e-5          # metres
        assert res.rms < 0.1 * target.spacing and res.pairs > 500 and res.iterations < 100
        assert res.eigenvalues[0] > 1e-3                                                     # constrained
        results[engine] = res
    if len(results) == 2:
        grid, tree = results["grid"], results["kdtree"]
        assert grid.iterations == tree.iterations and grid.pairs == tree.pairs
        assert np.allclose(grid.rotation, tree.rotation, atol=1e-12)
        assert np.allclose(grid.translation, tree.translation, atol=1e-12)
        assert np.allclose(grid.eigenvalues, tree.eigenvalues, atol=1e-12)


def test_a_flat_square_overlap_slides_in_its_plane_and_turns_about_its_normal(square):
    mesh, scans = square
    settings = icp.RegistrationSettings(translation=0.005, neighbours="grid").validated()
    clouds = [scan_cloud(s, v, mesh, settings) for v, s in scans]
    block = icp.register_edges(clouds, [(0, 1)], ["Scan_000", "Scan_001"], settings)
    edge = block["edges"][0]
    assert edge["overlap_points"] > 1000 and edge["iterations"] > 0
    assert edge["min_eigenvalue"] < 1e-9
    assert np.sum(np.array(edge["eigenvalues"]) < 1e-9) == 3                 # x, y and the turn about z
    assert edge["eigenvalues"][-1] == pytest.approx(1.0, abs=1e-9)           # z: every normal along it
    assert edge["unconstrained"].startswith("slides in the plane normal to z; turns about z through (")
    # the start's slide in the plane stays: not converged, and the report says why
    assert not edge["converged"] and edge["translation_error"] > 0.001
    assert "unconstrained: slides in the plane normal to z" in edge["reason"]
    assert block["unconstrained_scans"] == ["Scan_000", "Scan_001"] and block["connected"] is False
    assert (block["converged"], block["total"], block["unconstrained"]) == (0, 1, 1)


def cylinder_patch(radius=0.04, length=0.1, n=3000, seed=2):
    """Points on a third of a cylinder about the x axis, with their outward normals."""
    rng = np.random.default_rng(seed)
    t = rng.uniform(np.radians(60), np.radians(180), n)
    x = rng.uniform(0, length, n)
    normals = np.column_stack([np.zeros(n), np.cos(t), np.sin(t)])
    return np.column_stack([x, radius * normals[:, 1], radius * normals[:, 2]]), normals


def test_a_cylinder_slides_along_its_axis_and_turns_about_it():
    points, normals = cylinder_patch()
    cloud = icp.Cloud(points, normals, "grid")
    res = icp.icp(cloud, cloud, np.eye(3), np.zeros(3), start_distance=0.001)
    motions = icp.weak_motions(res.eigenvalues, res.eigenvectors, res.centroid, res.radius, 1e-3)
    assert [m.kind for m in motions] == ["slide", "turn"]
    slide, turn = motions
    assert abs(slide.direction[0]) == pytest.approx(1.0, abs=1e-6) and slide.dims == 1
    assert abs(turn.direction[0]) == pytest.approx(1.0, abs=1e-6)
    assert np.allclose(turn.point[1:], 0.0, atol=1e-6) and abs(turn.pitch) < 1e-6      # the cylinder's own axis
    words = icp.describe_motions(motions, res.radius)
    assert words.startswith("slides along x; turns about x through (") and ", 0.0000, 0.0000)" in words


def test_the_conditioning_does_not_depend_on_the_units():
    points, normals = cylinder_patch()
    points[:, 1] += 0.002 * np.sin(points[:, 0] * 90)        # a ripple: every direction held, some weakly
    values = []
    for scale in (1.0, 1000.0):
        cloud = icp.Cloud(points * scale, normals, "grid")
        values.append(icp.icp(cloud, cloud, np.eye(3), np.zeros(3), start_distance=0.001 * scale).eigenvalues)
    assert np.allclose(values[0], values[1], rtol=1e-6, atol=1e-12)
    assert values[0][0] > 0


def test_rotation_vectors_round_trip():
    rng = np.random.default_rng(5)
    small, large = rng.normal(size=(10, 3)) * 0.1, rng.normal(size=(10, 3))
    large *= np.minimum(1.0, 3.0 / np.linalg.norm(large, axis=1))[:, None]         # angles below pi
    for w in np.concatenate([small, large, [[1e-7, 0.0, 0.0], [0.0, 0.0, 2.5]]]):
        r = icp.rotation_matrix(w)
        assert np.allclose(r @ r.T, np.eye(3), atol=1e-12)
        assert np.allclose(icp.rotation_vector(r), w, atol=1e-9)
        assert icp.rotation_angle(r) == pytest.approx(np.linalg.norm(w), rel=1e-9)


def test_a_pose_error_along_the_weakest_motion_is_found_there():
    # a normal matrix whose weakest motion is the turn about x through the centroid (scaled coordinates)
    centre, radius = np.array([0.1, 0.2, 0.3]), 0.05
    values = np.array([1e-4, 0.02, 0.05, 0.2, 0.3, 0.5])
    result = icp.IcpResult(icp.rotation_matrix([np.radians(1.0), 0, 0]), np.zeros(3), 5, 0.0, 100, centre, radius,
                           values, np.eye(6))
    # turning about x through the origin is a turn about x through the centroid and a slide of it
    share, words = icp.error_along_weakest(result)
    along = (np.radians(1.0) * radius) ** 2
    slide = np.linalg.norm(result.rotation @ centre - centre) ** 2
    assert share == pytest.approx(along / (along + slide), rel=1e-6)
    assert words == "turns about x through (0.1000, 0.2000, 0.3000)"
    turned = icp.rotation_matrix([np.radians(1.0), 0, 0])
    about_centre = icp.IcpResult(turned, centre - turned @ centre, 5, 0.0, 100, centre, radius, values, np.eye(6))
    assert icp.error_along_weakest(about_centre)[0] == pytest.approx(1.0)
    moved = icp.IcpResult(np.eye(3), np.array([0.0, 0.001, 0.0]), 5, 0.0, 100, centre, radius, values, np.eye(6))
    assert icp.error_along_weakest(moved)[0] == pytest.approx(0.0)


# ---------------------------------------------------------------------------------------------------------------
# The verification's registration sub-block

def test_verify_plan_registers_every_edge_and_is_reproducible():
    mesh = TargetMesh.from_arrays(*bumpy_sheet(n=12), name="sheet")            # coarse: a fast numpy caster
    poses = [look((x, y, 0.25), (x, y, 0.0), up=(0.0, 1.0, 0.0)) for x, y in ((-0.035, 0.0), (0.035, 0.01))]
    doc = make_doc(mesh, CAMERA, poses)
    settings = icp.RegistrationSettings(rotation_deg=3.0, neighbours="grid", seed=4)
    caster = NumpyRayCaster(mesh.vertices, mesh.faces)
    blocks = [verify_plan(doc, mesh, caster, registration=settings).block for _ in range(2)]
    reg = blocks[0]["registration"]
    assert [e["views"] for e in reg["edges"]] == [[0, 1]]
    edge = reg["edges"][0]
    assert edge["converged"] and edge["translation_error"] < 1e-4 and edge["rotation_error_deg"] < 0.01
    assert edge["unconstrained"] is None and edge["reason"] is None and reg["connected"] is True
    # the start: 2/10 of the overlap's RMS radius (about 8 cm here: the whole sheet), 3 degrees
    views = [View.of(i, *pose) for i, pose in enumerate(poses)]
    clouds = [scan_cloud(scan(v, CAMERA, mesh, caster), v, mesh, settings) for v in views]
    count, overlap = icp.overlap(clouds[1], clouds[0])
    assert count == edge["overlap_points"] > 1000
    radius = np.sqrt(np.mean(np.sum((overlap - overlap.mean(axis=0)) ** 2, axis=1)))
    assert edge["start_translation"] == pytest.approx(0.2 * radius) and reg["perturbation"]["translation"] == "auto"
    assert reg["perturbation"]["rotation_deg"] == 3.0 and reg["thresholds"]["translation"] == 0.001
    assert "voxel-grid" in reg["engine"] and reg["normals"] == "faces"
    first, second = (dict(b["registration"], seconds=None) for b in blocks)
    assert first == second                                                      # the same seed: the same result
    jsonschema = pytest.importorskip("jsonschema")      # a test-only package (requirements.txt)
    schema = os.path.join(os.path.dirname(__file__), "..", "..", "schema", "view-plan-1.json")
    with open(schema, encoding="utf-8") as fh:
        jsonschema.Draft202012Validator(json.load(fh)).validate({**doc, "verification": blocks[0]})


def test_normals_from_the_points_register_as_well(sheet):
    mesh, ((view_a, a), (view_b, b)) = sheet
    settings = icp.RegistrationSettings(normals="points", neighbours="grid")
    clouds = [scan_cloud(a, view_a, mesh, settings), scan_cloud(b, view_b, mesh, settings)]
    # the estimated normals are those of the facets the points lie on, within a few degrees (8 mm facets)
    index = icp.neighbour_index(a.points, "grid")
    pca = icp.pca_normals(a.points, view_a.position, index, 3 * icp.point_spacing(a.points, index))
    cos = np.einsum("ij,ij->i", pca, face_normals(mesh, a))
    assert np.median(cos) > math.cos(math.radians(8)) and np.isfinite(cos).mean() > 0.99
    assert np.allclose(clouds[0].normals, pca[np.isfinite(cos)])
    edge = icp.register_edges(clouds, [(0, 1)], ["a", "b"], settings)["edges"][0]
    assert edge["converged"] and edge["translation_error"] < 5e-4


def test_a_plan_without_registration_edges_is_refused(sheet):
    mesh, scans = sheet
    doc = make_doc(mesh, CAMERA, [(v.position, v.direction, v.up) for v, _ in scans])
    doc["registration"]["edges"] = []
    with pytest.raises(PlanInputError, match="the plan has no registration edges: nothing to register"):
        verify_plan(doc, mesh, NumpyRayCaster(mesh.vertices, mesh.faces), registration=icp.RegistrationSettings())


@pytest.mark.parametrize("change, message", [
    ({"translation": -1.0}, "the perturbation's translation must be a number >= 0, got -1"),
    ({"rotation_deg": 120.0}, "the perturbation's rotation must be at most 90 degrees, got 120"),
    ({"max_translation_error": 0.0}, "max translation error must be a positive number, got 0"),
    ({"min_eigenvalue": math.nan}, "min eigenvalue must be a positive number, got nan"),
    ({"normals": "mesh"}, "unknown normals 'mesh' (choose from faces, points)"),
    ({"neighbours": "octree"}, "unknown nearest-neighbour engine 'octree'"),
])
def test_bad_registration_settings_are_refused_by_name(change, message):
    with pytest.raises(PlanInputError, match=message.replace("(", r"\(").replace(")", r"\)")):
        icp.RegistrationSettings(**change).validated()


@pytest.mark.skipif(icp.open3d_status()[0], reason="Open3D is installed")
def test_asking_for_open3d_without_it_says_so():
    with pytest.raises(PlanInputError, match="Open3D is not installed"):
        icp.RegistrationSettings(engine="open3d").validated().icp_engine()
    assert icp.RegistrationSettings().validated().icp_engine() == "numpy"
