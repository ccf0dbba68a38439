"""Real meshes' troubles found and cleaned (core/mesh_check.py): seams welded, faces turned, sheets two-sided."""

import json

import numpy as np
import pytest

from core.errors import PlanInputError
from core.mesh import TargetMesh
from core.mesh_check import check_mesh, check_orientation
from core.sampling import sample_surface
from core.sensors import preset
from helpers import box, merge, quad

TRI = preset("desktop-triangulation")        # range 0.15 .. 0.35 m
TLS = preset("phase-shift-tls")              # range 0.6 .. 70 m


def sphere(radius=0.05, n_lat=24, n_lon=48, centre=(0, 0, 0), skip_below=None):
    """A UV sphere (outward), optionally without the faces whose centre lies below z = skip_below."""
    lat = np.linspace(0, np.pi, n_lat + 1)[1:-1]
    lon = np.linspace(0, 2 * np.pi, n_lon, endpoint=False)
    t, p = np.meshgrid(lat, lon, indexing="ij")
    v = np.column_stack([np.sin(t).ravel() * np.cos(p).ravel(), np.sin(t).ravel() * np.sin(p).ravel(),
                         np.cos(t).ravel()])
    v = np.vstack([[0, 0, 1], v, [0, 0, -1]]) * radius + centre
    faces = []
    ring = lambda i, j: 1 + i * n_lon + j % n_lon          # noqa: E731
    for j in range(n_lon):
        faces.append((0, ring(0, j), ring(0, j + 1)))
        faces.append((len(v) - 1, ring(n_lat - 2, j + 1), ring(n_lat - 2, j)))
    for i in range(n_lat - 2):
        for j in range(n_lon):
            faces += [(ring(i, j), ring(i + 1, j), ring(i + 1, j + 1)),
                      (ring(i, j), ring(i + 1, j + 1), ring(i, j + 1))]
    f = np.array(faces)
    if skip_below is not None:
        f = f[v[f].mean(axis=1)[:, 2] >= skip_below]
    return v, f


def split_seam(v, f, column=0):
    """Every face gets its own copy of the vertices it uses in `column`: UV seams' split vertices."""
    v2 = np.vstack([v, v[f[:, column]]])
    f2 = f.copy()
    f2[:, column] = len(v) + np.arange(len(f))
    return v2, f2


def test_uv_seam_split_vertices_are_welded_and_counted():
    v, f = box((0, 0, 0), (0.1, 0.1, 0.1))
    v2, f2 = split_seam(v, f)
    mesh = TargetMesh.from_arrays(v2, f2, name="seam")
    # 12 copies of corners, all at existing positions: the copies and the originals they duplicate become 8
    used = len(np.unique(np.concatenate([f2.ravel()])))
    assert mesh.findings.vertices_welded == used - 8
    assert len(mesh.vertices) == 8
    assert mesh.findings.pieces == 1 and mesh.findings.closed_pieces == 1 and mesh.findings.border_edges == 0
    assert f"welded {used - 8} duplicate vertices" in mesh.findings.lines()


def test_stl_triangle_soup_becomes_one_closed_mesh():
    v, f = box((0, 0, 0), (1, 2, 3))
    soup_v = v[f].reshape(-1, 3)
    soup_f = np.arange(len(soup_v)).reshape(-1, 3)
    mesh = TargetMesh.from_arrays(soup_v, soup_f)
    assert mesh.findings.vertices_welded == 36 - 8
    assert mesh.findings.pieces == 1 and mesh.findings.border_edges == 0 and mesh.findings.nonmanifold_edges == 0
    assert not mesh.two_sided.any()


def test_three_flipped_faces_are_turned_and_samples_face_outward():
    v, f = box((-0.05, -0.05, -0.05), (0.05, 0.05, 0.05))
    f = f.copy()
    f[[1, 4, 9]] = f[[1, 4, 9]][:, ::-1]
    mesh = TargetMesh.from_arrays(v, f, name="cube")
    assert mesh.findings.faces_flipped == 3
    assert "turned 3 flipped faces" in mesh.findings.lines()
    assert mesh.findings.orientation_conflicts == 0
    s = sample_surface(mesh, 300, seed=1)
    assert np.all(np.einsum("ij,ij->i", s.points, s.normals) > 0)      # the centre is the origin
    assert s.weights.sum() == pytest.approx(6 * 0.01)


def test_square_plane_is_a_sheet_sampled_on_both_sides():
    mesh = TargetMesh.from_arrays(*quad((0, 0, 0), (0, 0, 1), 1.0), name="plane")
    assert mesh.two_sided.all()
    assert mesh.findings.sheets == 1 and mesh.findings.sheet_area == pytest.approx(1.0)
    assert mesh.findings.border_length == pytest.approx(4.0) and mesh.findings.border_loops == 1
    assert "1 sheet (1 m²) planned on both sides" in mesh.findings.lines()
    for count in (201, 200):                         # an odd count too: the sides are not twinned
        s = sample_surface(mesh, count, seed=2)
        assert len(s) == count
        assert s.weights.sum() == pytest.approx(2.0, rel=1e-12)
        up = s.normals[:, 2] > 0
        np.testing.assert_array_equal(up, ~s.back)
        assert abs(int(up.sum()) - count / 2) <= 0.05 * count
        # each side carries its own area
        assert s.weights[up].sum() == pytest.approx(1.0, rel=0.05)
    again = sample_surface(mesh, 200, seed=2)
    np.testing.assert_array_equal(again.points, s.points)
    np.testing.assert_array_equal(again.normals, s.normals)


def test_a_sheet_beside_a_solid_keeps_the_solid_one_sided():
    mesh = TargetMesh.from_arrays(*merge(box((0, 0, 0), (0.1, 0.1, 0.1)), quad((0.5, 0, 0), (0, 0, 1), 0.2)))
    assert mesh.two_sided.sum() == 2 and mesh.two_sided[-2:].all()
    s = sample_surface(mesh, 400, seed=0)
    assert s.weights.sum() == pytest.approx(0.06 + 2 * 0.04)
    box_samples = s.faces < 12
    assert not s.back[box_samples].any()


def test_closed_sphere_with_a_small_hole_is_a_solid_not_a_sheet():
    v, f = sphere(skip_below=-0.0495)              # a small hole at the bottom, like the bunny's base
    mesh = TargetMesh.from_arrays(v, f, name="bunny-like")
    assert mesh.findings.border_edges > 0 and mesh.findings.border_loops == 1
    assert mesh.findings.sheets == 0 and not mesh.two_sided.any()
    assert mesh.findings.inward_pieces == 0


def test_hemisphere_shell_is_a_sheet_and_a_lid_on_a_pot_is_not():
    bowl = sphere(skip_below=0.0)                   # an open bowl modelled as one shell (upside down)
    assert TargetMesh.from_arrays(*bowl).findings.sheets == 1
    # the same dome as a lid, its rim resting on the open top of a pot (a cylinder whose top ring it meets)
    v, f = sphere(radius=0.05, skip_below=0.0)
    rim = np.flatnonzero(np.abs(v[:, 2]) < 1e-12)
    pot_v, pot_f = [], []
    ring = v[rim]
    k = len(ring)
    order = np.argsort(np.arctan2(ring[:, 1], ring[:, 0]))
    ring = ring[order]
    low = ring - [0, 0, 0.08]
    pot_v = np.vstack([ring, low, [[0, 0, -0.08]]])
    for j in range(k):
        a, b = j, (j + 1) % k
        pot_f += [(a, k + a, k + b), (a, k + b, b), (2 * k, k + b, k + a)]
    pot_f = np.array(pot_f)
    mesh = TargetMesh.from_arrays(*merge((v, f), (pot_v, pot_f)), objects=2)
    assert mesh.findings.sheets == 0, mesh.findings
    assert "2 objects" in mesh.findings.lines()


def test_two_objects_and_pieces_are_counted():
    mesh = TargetMesh.from_arrays(*merge(box((0, 0, 0), (1, 1, 1)), box((2, 0, 0), (3, 1, 1))), objects=2)
    assert mesh.findings.objects == 2 and mesh.findings.pieces == 2 and mesh.findings.closed_pieces == 2
    assert mesh.findings.lines() == ["2 objects"]


def test_duplicate_collapsed_and_non_manifold_faces():
    v, f = box((0, 0, 0), (1, 1, 1))
    fin_v = np.vstack([v, [[0.5, -1.0, 0.5]], v[:1] + 1e-9])       # a fin on an edge; a vertex 1e-9 from another
    a, b = f[0][:2]
    fin = [[a, b, 8]]
    collapsed = [[0, 9, 3]]
    mesh = TargetMesh.from_arrays(fin_v, np.vstack([f, f[:2][:, ::-1], fin, collapsed]))
    fnd = mesh.findings
    assert fnd.duplicate_faces == 2                   # same three vertices, either orientation
    assert fnd.faces_collapsed == 1
    assert fnd.nonmanifold_edges == 1 and fnd.pieces == 2
    assert len(mesh.faces) == 13


def test_all_faces_collapse_when_welded():
    v = np.array([[0, 0, 0], [1e-9, 0, 0], [0, 1e-9, 0], [1, 0, 0], [1, 1e-9, 1e-9], [1, 1e-9, 0]], float)
    f = np.array([[1, 2, 3], [3, 4, 0], [5, 3, 2]])         # slivers 1e-9 wide: not of zero area
    with pytest.raises(PlanInputError, match=r"mesh 'slivers': all 3 faces are degenerate \(collapsed once "
                                             r"vertices closer than 4.77e-07 m are welded\)"):
        TargetMesh.from_arrays(v, f, name="slivers")
    with pytest.raises(PlanInputError, match=r"all 4 faces are degenerate \(1 of zero area, 3 collapsed once"):
        TargetMesh.from_arrays(v, np.vstack([f, [[0, 0, 1]]]), name="slivers")


def test_inward_cube_is_refused_for_an_object_scanner_and_accepted_as_a_room_for_tls():
    small = TargetMesh.from_arrays(*box((0, 0, 0), (0.1, 0.1, 0.1), inward=True), name="cube",
                                   object_names=["Cube"], face_objects=np.zeros(12, int))
    assert small.findings.inward_pieces == 1 and small.findings.inward_faces == 12
    assert small.findings.inward_volume == pytest.approx(-0.001)
    with pytest.raises(PlanInputError) as err:
        check_orientation(small, TRI)
    message = str(err.value)
    assert message.startswith("object 'Cube': the normals of 12 faces point inwards")
    assert "signed volume -0.001 m³" in message and "Shift+N in Edit Mode" in message
    room = TargetMesh.from_arrays(*box((-3, -2, 0), (3, 2, 2.6), inward=True), name="room")
    check_orientation(room, TLS)
    check_orientation(room, TRI)                     # 2.6 m across: a triangulation scanner fits inside too
    assert "1 enclosure (normals inward, 12 faces) planned from inside" in room.findings.lines()
    check_orientation(TargetMesh.from_arrays(*box((0, 0, 0), (0.1, 0.1, 0.1))), TRI)     # outward: nothing


def test_moebius_strip_is_reported_not_fatal():
    n = 40
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    v = []
    for s in (-0.1, 0.1):
        v.append(np.column_stack([(1 + s * np.cos(t / 2)) * np.cos(t), (1 + s * np.cos(t / 2)) * np.sin(t),
                                  s * np.sin(t / 2)]))
    v = np.vstack(v)
    f = []
    for i in range(n):
        j = (i + 1) % n
        a, b, c, d = i, j, n + j, n + i
        if j == 0:                                   # the half twist joins the strip's sides crossed
            b, c = n + j, j
        f += [(a, b, c), (a, c, d)]
    mesh = TargetMesh.from_arrays(v, np.array(f))
    assert mesh.findings.orientation_conflicts >= 1
    assert mesh.findings.pieces == 1


def test_findings_json_is_plain_numbers_and_clean_mesh_has_no_lines():
    mesh = TargetMesh.from_arrays(*box((0, 0, 0), (1, 1, 1)))
    assert mesh.findings.lines() == []
    doc = json.loads(json.dumps(mesh.findings.to_json()))
    assert doc["pieces"] == 1 and doc["closed_pieces"] == 1 and doc["vertices_welded"] == 0
    assert all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in doc.values())


def test_check_keeps_face_order_and_positions():
    v, f = sphere()
    checked = check_mesh(v, f)
    np.testing.assert_array_equal(checked.kept, np.arange(len(f)))
    np.testing.assert_array_equal(checked.vertices[checked.faces], v[f])
