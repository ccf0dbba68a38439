"""The patch-culled measurability matrix against an independent evaluation of the contract (tests/reference.py)."""

import os

import numpy as np
import pytest

from core import measurability, occlusion
from core.candidates import generate
from core.mesh import TargetMesh
from core.measurability import compute
from core.raycast import NumpyRayCaster, make_caster, segments_free
from core.sampling import sample_surface
from core.sensors import preset
from core.sparse import run_indices
from helpers import box, merge
from optional_packages import CORE_BACKENDS, KERNELS
from reference import moller_trumbore_first_hit, reference_matrix


def two_blocks():
    """A floor plate with a box standing on it and a smaller one beside: occlusion and cavities."""
    return merge(box((-0.1, -0.1, -0.01), (0.1, 0.1, 0.0)), box((-0.03, -0.03, 0.0), (0.02, 0.03, 0.06)),
                 box((0.04, -0.02, 0.0), (0.07, 0.05, 0.025)))


def against_reference(sensor_name, candidate_method, n_samples, n_candidates, method=None, kernels=None):
    """(matrix, the reference's dense matrix) of two_blocks() seen by a preset's views, in small chunks (with
    `method`, "culling" or "hierarchical", given the mesh too); a camera's range and density set for the blocks'
    size."""
    mesh = TargetMesh.from_arrays(*two_blocks())
    sensor = preset(sensor_name)
    if sensor.type == "camera":
        sensor = sensor.with_overrides(range=(0.1, 0.5), min_density=2000.0)
    samples = sample_surface(mesh, n_samples, seed=2)
    cands = generate(candidate_method, mesh, sensor, n_candidates, seed=2)
    caster = NumpyRayCaster(mesh.vertices, mesh.faces)
    extra = {} if method is None else {"mesh": mesh, "method": method}
    m = measurability.compute(samples, cands, sensor, caster, mesh.epsilon, block_entries=97, chunk_pairs=301,
                              kernels=kernels, **extra)
    expected = reference_matrix(samples.points, samples.normals, cands.position, cands.direction, cands.up,
                                sensor.to_json(), moller_trumbore_first_hit(mesh.vertices, mesh.faces), mesh.epsilon)
    return m, expected


@pytest.mark.parametrize("sensor_name, method", [("desktop-triangulation", "normal-offset"),
                                                 ("desktop-triangulation", "view-sphere"),
                                                 ("dslr-24mp", "view-sphere")])
@pytest.mark.parametrize("kernels", KERNELS)
def test_matrix_equals_independent_evaluation(sensor_name, method, kernels):
    m, expected = against_reference(sensor_name, method, 150, 40, kernels=kernels)
    got = m.to_dense()
    assert expected.sum() > 100          # the case is not trivially empty
    assert (got != expected).sum() == 0
    # culling removed work without changing the answer
    assert m.stats["pairs_after_culling"] < m.stats["pairs_total"]


@pytest.mark.parametrize("kernels", KERNELS)
def test_tls_matrix_equals_independent_evaluation(kernels):
    v, f = box((-2, -3, 0), (2, 3, 2.5), inward=True)          # a room, normals facing in
    v2, f2 = box((0.5, 0.5, 0), (1.2, 1.4, 0.8))                # a block in it
    mesh = TargetMesh.from_arrays(*merge((v, f), (v2, f2)))
    sensor = preset("phase-shift-tls").with_overrides(vertical_fov=(10.0, 40.0), max_incidence=75.0)
    samples = sample_surface(mesh, 200, seed=4)
    cands = generate("tripod-grid", mesh, sensor, 12, seed=4, caster=NumpyRayCaster(mesh.vertices, mesh.faces))
    assert cands.layout == "inside"
    caster = NumpyRayCaster(mesh.vertices, mesh.faces)
    m = measurability.compute(samples, cands, sensor, caster, mesh.epsilon, kernels=kernels)
    expected = reference_matrix(samples.points, samples.normals, cands.position, cands.direction, cands.up,
                                sensor.to_json(), moller_trumbore_first_hit(mesh.vertices, mesh.faces), mesh.epsilon)
    assert expected.sum() > 200
    assert (m.to_dense() != expected).sum() == 0


def test_segments_free_is_the_contract_tolerance():
    v, f = box((0, 0, 0), (1, 1, 1))
    caster = NumpyRayCaster(v, f)
    o = np.array([[0.5, 0.5, 3.0]])
    on_top = np.array([[0.5, 0.5, 1.0]])        # first hit exactly at |q - p|: free
    below = np.array([[0.5, 0.5, 0.0]])         # behind the top face: blocked
    assert segments_free(caster, o, on_top, 1e-4)[0]
    assert not segments_free(caster, o, below, 1e-4)[0]


def test_matrix_memory_stays_bounded_for_many_pairs():
    import tracemalloc
    mesh = TargetMesh.from_arrays(*two_blocks())
    sensor = preset("desktop-triangulation")
    samples = sample_surface(mesh, 3000, seed=0)
    cands = generate("view-sphere", mesh, sensor, 3000, seed=0)

    class NoOcclusion:            # visibility is not what this test measures
        name = "none"

        def first_hit(self, o, d, m):
            return np.full(len(o), np.inf), np.full(len(o), -1)

    tracemalloc.start()
    m = measurability.compute(samples, cands, sensor, NoOcclusion(), mesh.epsilon)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    # 9 M pairs: a dense float64 views x samples x 3 array alone would be 216 MB.
    assert m.stats["pairs_total"] == 9_000_000
    assert peak < 150e6, f"peak {peak / 1e6:.0f} MB"


def two_rooms_behind_a_wall():
    """A 12 x 4 x 3 m room split by a solid wall: scanners on one side see nothing of the other."""
    room = box((-6, -2, 0), (6, 2, 3), inward=True)
    wall = box((-0.1, -2, 0), (0.1, 2, 3))
    return TargetMesh.from_arrays(*merge(room, wall), name="two rooms")


@pytest.mark.parametrize("backend", CORE_BACKENDS)
def test_blocks_proven_hidden_behind_a_wall_leave_the_matrix_unchanged(backend):
    mesh = two_rooms_behind_a_wall()
    sensor = preset("phase-shift-tls")
    samples = sample_surface(mesh, 1500, seed=0)
    caster = make_caster(backend, mesh.vertices, mesh.faces)
    cands = generate("tripod-grid", mesh, sensor, 40, seed=0, caster=caster)
    plain = compute(samples, cands, sensor, caster, mesh.epsilon)
    probed = compute(samples, cands, sensor, caster, mesh.epsilon, mesh=mesh)
    np.testing.assert_array_equal(probed.indptr, plain.indptr)
    np.testing.assert_array_equal(probed.indices, plain.indices)
    assert probed.stats["blocks_hidden"] > 0 and probed.stats["pairs_hidden"] > 0
    # What was proven hidden took one probe a block instead of a ray a sample.
    assert probed.stats["rays_cast"] < plain.stats["rays_cast"]
    # Nothing across the wall is measurable: every pair joins a scanner and a sample on the same side.
    side_view = np.sign(cands.position[:, 0])[probed.col_of_entry]
    side_sample = np.sign(samples.points[probed.indices, 0])
    across = side_view * side_sample < 0
    assert not across.any()


def wall_of_small_quads():
    """Two 6 x 4 x 3 m rooms (normals facing in) either side of a 0.2 m wall whose two faces are each a 6 x 6
    12 x 12 grid of 0.33 x 0.25 m quads, edge-connected, with the middle four quads at the bottom missing on both faces
    (a doorway, lined by its jambs and lintel): no single quad of the wall is as large as a patch's shaft."""
    grid = 12
    ys, zs = np.linspace(-2, 2, grid + 1), np.linspace(0, 3, grid + 1)
    door = {(5, 0), (6, 0), (5, 1), (6, 1)}
    parts = []
    for lo, hi, side in (((-6, -2, 0), (-0.1, 2, 3), -0.1), ((0.1, -2, 0), (6, 2, 3), 0.1)):
        v, f = box(lo, hi, inward=True)
        parts.append((v, f[~np.isclose(v[f].mean(axis=1)[:, 0], side)]))     # the wall's face comes below
    for x, facing in ((-0.1, -1.0), (0.1, 1.0)):
        v = np.array([[x, y, z] for y in ys for z in zs])
        f = []
        for i in range(grid):
            for j in range(grid):
                if (i, j) in door:
                    continue
                a, b, c, d = i * (grid + 1) + j, (i + 1) * (grid + 1) + j, (i + 1) * (grid + 1) + j + 1, \
                    i * (grid + 1) + j + 1
                f += [(a, b, c), (a, c, d)] if facing < 0 else [(a, c, b), (a, d, c)]
        parts.append((v, np.array(f)))
    return TargetMesh.from_arrays(*merge(*parts), name="wall of small quads")


def tls_case(mesh, n_samples=1500, n_cands=30):
    """(sensor, samples, caster, candidates): the phase-shift TLS on `mesh`'s tripod grid, the numpy caster."""
    sensor = preset("phase-shift-tls")
    samples = sample_surface(mesh, n_samples, seed=0)
    caster = NumpyRayCaster(mesh.vertices, mesh.faces)
    return sensor, samples, caster, generate("tripod-grid", mesh, sensor, n_cands, seed=0, caster=caster)


def plain_and_probed(mesh):
    """The matrix without and with the mesh's occlusion proofs (checked equal), and the samples."""
    sensor, samples, caster, cands = tls_case(mesh)
    plain = compute(samples, cands, sensor, caster, mesh.epsilon)
    probed = compute(samples, cands, sensor, caster, mesh.epsilon, mesh=mesh)
    np.testing.assert_array_equal(probed.indices, plain.indices)
    np.testing.assert_array_equal(probed.indptr, plain.indptr)
    return plain, probed, samples


def test_a_wall_of_many_coplanar_triangles_is_one_occluder():
    _, probed, samples = plain_and_probed(wall_of_small_quads())
    # The shafts are wider than any one quad of the wall (patches of 32 samples here are about 1 m across),
    # so only the wall's face as one region proves blocks hidden.
    assert np.median(measurability.build_patches(samples.points, samples.normals, samples.weights).radius) > 0.5
    assert probed.stats["blocks_hidden"] > 200           # 409 of 1,800 probes (none with one quad an occluder)


def brick_wall_rooms():
    """Two 6 x 4 x 3 m rooms either side of a 0.2 m wall whose faces are laid like bricks: rows of 0.5 x 0.25 m
    rectangles, each row shifted by half a brick, every rectangle with its own four corners. No two bricks
    share a whole edge (each brick's long edges meet two bricks of the next row: T-junctions), and an opening
    of 1 x 0.5 m is left out at the bottom of both faces."""
    parts = []
    for lo, hi, side in (((-6, -2, 0), (-0.1, 2, 3), -0.1), ((0.1, -2, 0), (6, 2, 3), 0.1)):
        v, f = box(lo, hi, inward=True)
        parts.append((v, f[~np.isclose(v[f].mean(axis=1)[:, 0], side)]))
    for x, facing in ((-0.1, -1.0), (0.1, 1.0)):
        for row in range(12):
            z0, z1 = row * 0.25, (row + 1) * 0.25
            cuts = np.r_[-2.0, np.arange(-2.0 + (0.25 if row % 2 else 0.5), 2.0, 0.5), 2.0]
            if z1 <= 0.5:
                cuts = np.union1d(cuts, [-0.5, 0.5])
            for y0, y1 in zip(cuts[:-1], cuts[1:]):
                if -0.5 <= y0 and y1 <= 0.5 and z1 <= 0.5:
                    continue                                       # the opening
                v = np.array([[x, y0, z0], [x, y1, z0], [x, y1, z1], [x, y0, z1]])
                f = np.array([[0, 1, 2], [0, 2, 3]]) if facing > 0 else np.array([[0, 2, 1], [0, 3, 2]])
                parts.append((v, f))
    return TargetMesh.from_arrays(*merge(*parts), name="brick walls")


def test_a_wall_of_bricks_meeting_at_t_junctions_is_one_occluder():
    mesh = brick_wall_rooms()
    occ = mesh.occluders
    on_face = np.isclose(np.abs(mesh.vertices[mesh.faces].mean(axis=1)[:, 0]), 0.1)
    for x in (-0.1, 0.1):
        face = np.flatnonzero(on_face & np.isclose(mesh.vertices[mesh.faces].mean(axis=1)[:, 0], x))
        assert len(np.unique(occ.region[face])) == 1
        region = occ.region[face[0]]
        edges = occ.edges[occ.edge_start[region]:occ.edge_start[region + 1]]
        # Its boundary is the face's outline and the opening's, nothing inside: 4 + 3 + 3 + 3 + (0.5 + 1 + 0.5) m.
        assert np.linalg.norm(edges[:, 1] - edges[:, 0], axis=1).sum() == pytest.approx(15.0)
        mid = edges.mean(axis=1)
        outline = np.isclose(np.abs(mid[:, 1]), 2) | np.isclose(mid[:, 2], 0) | np.isclose(mid[:, 2], 3)
        opening = (np.isclose(np.abs(mid[:, 1]), 0.5) & (mid[:, 2] <= 0.5)) | (np.isclose(mid[:, 2], 0.5)
                                                                              & (np.abs(mid[:, 1]) <= 0.5))
        assert (outline | opening).all()
    _, probed, _ = plain_and_probed(mesh)
    # A brick (0.5 x 0.25 m) is far smaller than a shaft, so only the face as one region proves blocks hidden.
    assert probed.stats["blocks_hidden"] > 200


def test_blocks_not_proven_hidden_are_split_and_their_octants_proven(monkeypatch):
    """Figure 4's recursion: where a block's probe is blocked but its shaft is too wide for a proof, the
    patch's octants are probed; the matrix stays the per-pair one, with fewer rays than without the split.
    (Without the probes' discs, which take the split's place where their slots fit.)"""
    monkeypatch.setattr(occlusion, "MAX_DISC_STATES", 0)
    mesh = brick_wall_rooms()
    sensor, samples, caster, cands = tls_case(mesh)
    split = compute(samples, cands, sensor, caster, mesh.epsilon, mesh=mesh)
    monkeypatch.setattr(measurability, "SPLIT_PATCHES_OF", 10 ** 9)
    whole = compute(samples, cands, sensor, caster, mesh.epsilon, mesh=mesh)
    np.testing.assert_array_equal(split.indices, whole.indices)
    np.testing.assert_array_equal(split.indptr, whole.indptr)
    assert whole.stats["sub_probes_cast"] == 0
    assert split.stats["sub_blocks_hidden"] > 100
    assert split.stats["pairs_hidden"] > whole.stats["pairs_hidden"]
    assert split.stats["rays_cast"] < whole.stats["rays_cast"]       # probes included


def test_the_probes_discs_prove_pairs_behind_the_wall_beside_a_doorway(monkeypatch):
    """A block seen partly through a doorway keeps its probe's disc on the wall: its pairs whose segments
    cross the wall inside the disc are dropped without rays. The matrix stays the per-pair one (the
    reference's), with fewer rays than the split octants' probes and per-pair rays cost."""
    mesh = brick_wall_rooms()
    sensor, samples, caster, cands = tls_case(mesh)
    with_discs = compute(samples, cands, sensor, caster, mesh.epsilon, mesh=mesh)
    monkeypatch.setattr(occlusion, "MAX_DISC_STATES", 0)
    without = compute(samples, cands, sensor, caster, mesh.epsilon, mesh=mesh)
    expected = reference_matrix(samples.points, samples.normals, cands.position, cands.direction, cands.up,
                                sensor.to_json(), moller_trumbore_first_hit(mesh.vertices, mesh.faces), mesh.epsilon)
    assert (with_discs.to_dense() != expected).sum() == 0
    assert (without.to_dense() != expected).sum() == 0
    assert with_discs.stats["pairs_behind_discs"] > 0.1 * with_discs.stats["pairs_after_tests"]
    assert without.stats["pairs_behind_discs"] == 0
    assert with_discs.stats["rays_cast"] < without.stats["rays_cast"]       # probes included


def probed_blocks(mesh, n_samples=2000, n_cands=40, kernels=False):
    """(BlockProofs with every (tripod cell, patch) block of `mesh` probed, and each sample of the blocks that
    kept a disc: (position, patch, row) (k,) each)."""
    sensor, samples, caster, cands = tls_case(mesh, n_samples=n_samples, n_cands=n_cands)
    patches = measurability.build_patches(samples.points, samples.normals, samples.weights)
    positions = np.unique(cands.position, axis=0)
    proofs = occlusion.BlockProofs(mesh.occluders, caster, positions, 0.0, patches, None, mesh.epsilon, kernels)
    pos, q = (x.reshape(-1) for x in np.meshgrid(np.arange(len(positions)), np.arange(len(patches.start)),
                                                 indexing="ij"))
    proofs.hidden(pos, q)
    with_disc = proofs.disc_face[pos, q] >= 0
    pos, q = pos[with_disc], q[with_disc]
    size = patches.size[q]
    rows = patches.order[run_indices(patches.start[q], size)]
    return proofs, samples, (np.repeat(pos, size), np.repeat(q, size), rows)


def test_every_pair_behind_a_probes_disc_is_blocked():
    """Every pair a probe's disc proves blocked is blocked for the numpy caster's own rays: each sample of
    every (tripod cell, patch) block of the brick-wall rooms that kept a disc; and many are proven."""
    mesh = brick_wall_rooms()
    proofs, samples, (pos, q, row) = probed_blocks(mesh)
    behind = proofs.pairs_behind(pos, q, samples.points[row])
    free = segments_free(NumpyRayCaster(mesh.vertices, mesh.faces), proofs.positions[pos], samples.points[row],
                         mesh.epsilon)
    assert behind.sum() > 2000 and behind.sum() > 0.5 * (~free).sum()
    assert not (behind & free).any()


@pytest.mark.parametrize("kernels", KERNELS)
def test_a_grazing_segment_under_a_region_tilted_within_its_keys_is_not_behind_the_disc(kernels):
    """Two triangles whose planes differ by 1.4e-10 (within the plane keys' rounding: one region). A segment
    at a grazing angle enters under the tilted one through the region's boundary and crosses the hit
    triangle's plane inside the disc, its sample more than eps beyond: it is free (no triangle on it), so the
    disc must not call it blocked; the disc's margin grows by the region's tilt over the segment's sine.
    (A review's counter-example.)"""
    from types import SimpleNamespace
    length, height, tilt = 1.0, 0.3, 1.4e-10
    v = np.array([[0, 0, 0], [0, length, 0], [tilt, length, height], [0, 0, height]], float)
    mesh = TargetMesh.from_arrays(v, np.array([[0, 1, 3], [1, 2, 3]]), name="tilt")
    occ, eps = mesh.occluders, mesh.epsilon
    assert len(set(occ.region.tolist())) == 1
    flat = int(np.flatnonzero(np.abs(mesh.vertices[mesh.faces][..., 0]).max(axis=1) == 0)[0])
    centre = np.array([0.0, 0.3, 0.2])          # on the flat triangle; the nearest boundary edge at z = 0.3
    entry = np.array([0.0, 0.3, height])
    crossing = entry - np.array([0.0, 0.0, 0.011 * eps])
    sheet = tilt * (entry[1] / length + entry[2] / height - 1)
    u = np.array([-0.5 * sheet / (0.011 * eps), 0.0, -1.0])
    u /= np.linalg.norm(u)
    sample = crossing + 1.03 * eps / abs(u[0]) * u
    position = crossing - (0.011 * eps + 0.05) / abs(u[2]) * u
    patches = SimpleNamespace(centre=(position + 2 * (centre - position))[None], start=np.array([0]),
                              size=np.array([1]), radius=np.array([0.01]))
    caster = NumpyRayCaster(mesh.vertices, mesh.faces)
    proofs = occlusion.BlockProofs(occ, caster, position[None], 0.0, patches, None, eps, kernels)
    proofs._keep_discs(np.array([0]), np.array([0]), np.array([flat]))
    assert proofs.disc_face[0, 0] == flat and np.linalg.norm(crossing - centre) < proofs.disc_radius[0, 0]
    assert segments_free(caster, position[None], sample[None], eps)[0]
    assert not proofs.pairs_behind(np.array([0]), np.array([0]), sample[None])[0]


def test_a_disc_is_kept_only_where_its_crossing_lies_on_the_hit_triangle():
    """occlusion.on_triangle: a point of the triangle's plane is on it by the margin inside, not just inside
    or beyond an edge (a grazing probe's float64 crossing can lie off its float32 hit)."""
    corners = np.array([[[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]] * 4)
    normal = np.array([[0.0, 0.0, 1.0]] * 4)
    x = np.array([[0.25, 0.25, 0.0], [0.5, 0.01 + 1e-9, 0.0], [0.5, 0.01 - 1e-9, 0.0], [0.5, -0.2, 0.0]])
    np.testing.assert_array_equal(occlusion.on_triangle(corners, normal, x, 0.01), [True, True, False, False])
    flipped = corners[:, [0, 2, 1]]                # the other winding has the other normal
    np.testing.assert_array_equal(occlusion.on_triangle(flipped, -normal, x, 0.01), [True, True, False, False])


def test_a_curved_object_of_small_triangles_gets_no_probes():
    """A sphere of 3,200 small triangles has no planar region as large as a patch: probing it would cost rays
    that prove nothing, so none is cast, and the matrix is culling's."""
    lat, lon = np.meshgrid(np.linspace(0.05, np.pi - 0.05, 41), np.linspace(0, 2 * np.pi, 41)[:-1], indexing="ij")
    v = 0.1 * np.column_stack([np.sin(lat).ravel() * np.cos(lon).ravel(), np.sin(lat).ravel() * np.sin(lon).ravel(),
                               np.cos(lat).ravel()])
    f = []
    for i in range(40):
        for j in range(40):
            a, b, c, d = i * 40 + j, i * 40 + (j + 1) % 40, (i + 1) * 40 + (j + 1) % 40, (i + 1) * 40 + j
            f += [(a, c, b), (a, d, c)]
    mesh = TargetMesh.from_arrays(v, np.array(f[:-80]), name="sphere")    # the last ring left open
    sensor = preset("desktop-triangulation")
    samples = sample_surface(mesh, 800, seed=0)
    caster = NumpyRayCaster(mesh.vertices, mesh.faces)
    cands = generate("normal-offset", mesh, sensor, 100, seed=0)
    assert occlusion.could_hide(mesh, np.median(measurability.build_patches(
        samples.points, samples.normals, samples.weights).radius)) < measurability.PROBE_AREA_SHARE
    plain = compute(samples, cands, sensor, caster, mesh.epsilon)
    with_mesh = compute(samples, cands, sensor, caster, mesh.epsilon, mesh=mesh)
    assert with_mesh.stats["probes_cast"] == 0 and with_mesh.stats["rays_cast"] == plain.stats["rays_cast"]
    np.testing.assert_array_equal(with_mesh.indices, plain.indices)


@pytest.mark.parametrize("method", ["culling", "hierarchical"])
def test_view_cells_are_independent_and_combine_to_the_whole_matrix(method):
    """Cells of views evaluated one by one, in reverse order (as a distributed engine might return them), then
    combined: the matrix over all views, with each roll set of a position kept in one cell."""
    mesh = two_rooms_behind_a_wall()
    sensor = preset("phase-shift-tls")
    samples = sample_surface(mesh, 600, seed=0)
    caster = NumpyRayCaster(mesh.vertices, mesh.faces)
    cands = generate("tripod-grid", mesh, sensor, 40, seed=0, caster=caster)
    whole = compute(samples, cands, sensor, caster, mesh.epsilon, mesh=mesh, method=method)
    cells = measurability.view_cells(cands, 7)
    assert len(cells) >= 4 and cells[0][0] == 0 and cells[-1][1] == len(cands)
    assert all(a[1] == b[0] for a, b in zip(cells, cells[1:]))
    parts = {cell: measurability.compute_cell(samples, cands, cell, sensor, caster, mesh.epsilon, mesh=mesh,
                                              method=method) for cell in reversed(cells)}
    joined = measurability.combine(parts[cell] for cell in cells)
    np.testing.assert_array_equal(joined.indptr, whole.indptr)
    np.testing.assert_array_equal(joined.indices, whole.indices)
    assert joined.stats["candidates"] == len(cands) and joined.stats["pairs_measurable"] == whole.nnz


@pytest.mark.parametrize("sensor_name, method", [("desktop-triangulation", "normal-offset"),
                                                 ("phase-shift-tls", "tripod-grid")])
@pytest.mark.parametrize("matrix_method", ["culling", "hierarchical"])
@pytest.mark.parametrize("kernels", KERNELS)
def test_threads_give_the_independent_evaluation(sensor_name, method, matrix_method, kernels, monkeypatch):
    """View cells on three threads (with the mesh's probes, in small chunks; the hierarchical proofs' geometry
    made once for all cells): the reference's matrix, and the stats say how the work was cut."""
    mesh = TargetMesh.from_arrays(*two_blocks()) if method == "normal-offset" else two_rooms_behind_a_wall()
    sensor = preset(sensor_name)
    samples = sample_surface(mesh, 300, seed=3)
    caster = NumpyRayCaster(mesh.vertices, mesh.faces)
    cands = generate(method, mesh, sensor, 60, seed=3, caster=caster)
    made = []
    of = measurability.ProofGeometry.of
    monkeypatch.setattr(measurability.ProofGeometry, "of", lambda *args: made.append(1) or of(*args))
    m = compute(samples, cands, sensor, caster, mesh.epsilon, mesh=mesh, workers=3, block_entries=97,
                chunk_pairs=301, method=matrix_method, kernels=kernels)
    assert len(made) == (matrix_method == "hierarchical")
    expected = reference_matrix(samples.points, samples.normals, cands.position, cands.direction, cands.up,
                                sensor.to_json(), moller_trumbore_first_hit(mesh.vertices, mesh.faces), mesh.epsilon)
    assert expected.sum() > 500
    assert (m.to_dense() != expected).sum() == 0
    assert m.stats["workers"] == 3 and m.stats["view_cells"] >= 6
    assert m.stats["candidates"] == len(cands) and m.stats["pairs_measurable"] == expected.sum()
    # By itself, the matrix takes the cores from PARALLEL_MIN_PAIRS on, unless the caster cannot be shared;
    # a caster whose rays hold the GIL only for the hierarchical proofs.
    big = measurability.PARALLEL_MIN_PAIRS
    cores = min(measurability.MAX_WORKERS, len(os.sched_getaffinity(0)))
    assert measurability.workers_for(True, big, 1) == measurability.workers_for(True, big, 1, "hierarchical") == cores
    assert measurability.workers_for(True, big - 1, 1) == 1
    assert measurability.workers_for(False, big, 1) == 1
    assert measurability.workers_for(True, big, 1, "culling", holds_gil=True) == 1
    assert measurability.workers_for(True, big, 1, "hierarchical", holds_gil=True) == cores


def test_threads_report_progress_in_order_and_stop_at_the_first_error():
    """Progress over all cells only grows and ends at 1; a cell whose pairs pass the budget stops the others
    and its own error is raised (not the cancel it caused); a cancel stops every cell."""
    from core.errors import PlanCancelled, PlanTooLarge
    mesh = two_rooms_behind_a_wall()
    sensor = preset("phase-shift-tls")
    samples = sample_surface(mesh, 400, seed=1)
    caster = NumpyRayCaster(mesh.vertices, mesh.faces)
    cands = generate("tripod-grid", mesh, sensor, 48, seed=1, caster=caster)
    seen = []
    whole = compute(samples, cands, sensor, caster, mesh.epsilon, workers=2, chunk_pairs=500,
                    progress=lambda f, text: seen.append(f))
    assert len(seen) > 10 and all(b >= a for a, b in zip(seen, seen[1:])) and seen[-1] == pytest.approx(1.0)

    totals = []

    def budget(found, views_done, views):
        totals.append((found, views_done, views))
        if found > whole.nnz // 2:
            raise PlanTooLarge(f"passed {found} pairs after {views_done} of {views} candidates")

    with pytest.raises(PlanTooLarge, match=f"of {len(cands)} candidates"):
        compute(samples, cands, sensor, caster, mesh.epsilon, workers=2, chunk_pairs=500, check_pairs=budget)
    # The budget saw the pairs of all cells together, never more views than there are.
    assert max(t[0] for t in totals) > whole.nnz // 2 and all(t[1] <= len(cands) for t in totals)
    calls = []
    with pytest.raises(PlanCancelled):
        compute(samples, cands, sensor, caster, mesh.epsilon, workers=2, chunk_pairs=500,
                should_cancel=lambda: calls.append(1) or len(calls) > 5)
    # Ctrl-C while the main thread waits (or starts the threads): KeyboardInterrupt, once every cell has stopped.
    import _thread
    import time
    pressed, seen = [], []

    def press(fraction, text):
        if not pressed:
            pressed.append(fraction)
            _thread.interrupt_main()
        time.sleep(0.02)            # about 2 s in all: long enough to see the cells stop early

    with pytest.raises(KeyboardInterrupt):
        compute(samples, cands, sensor, caster, mesh.epsilon, workers=2, chunk_pairs=500,
                progress=lambda f, text: (seen.append(f), press(f, text)))
    reported = len(seen)
    time.sleep(0.3)
    assert len(seen) == reported and max(seen) < 0.5          # stopped early, and nothing runs on


def test_view_cells_keep_the_rolls_of_a_position_together():
    mesh = TargetMesh.from_arrays(*two_blocks(), name="blocks")
    cands = generate("normal-offset", mesh, preset("desktop-triangulation"), 120, seed=0)
    _, position, rolls = np.unique(cands.position, axis=0, return_inverse=True, return_counts=True)
    assert rolls.max() > 1                                   # positions with several rolls
    cell_of = np.zeros(len(cands), dtype=int)
    cells = measurability.view_cells(cands, 10)
    for k, (start, stop) in enumerate(cells):
        cell_of[start:stop] = k
    assert len(cells) >= 5
    for p in range(len(rolls)):
        assert len(np.unique(cell_of[position.reshape(-1) == p])) == 1


@pytest.mark.parametrize("kernels", KERNELS)
def test_the_boundary_raster_decides_as_the_distance_to_every_boundary_edge(kernels):
    """occlusion.region_fits (a region's raster of distances to its boundary, exact distances only near the
    threshold; in numpy or by the kernel) against the distance to each boundary edge computed here, with
    thresholds on both sides of it and right at it."""
    mesh = brick_wall_rooms()
    occ = mesh.occluders
    rng = np.random.default_rng(5)
    face = rng.integers(0, len(mesh.faces), 20_000)
    tri = mesh.vertices[mesh.faces[face]]
    x = np.einsum("ij,ijk->ik", rng.dirichlet([1, 1, 1], len(face)), tri)
    truth = np.empty(len(x))
    for k in range(len(x)):
        r = occ.region[face[k]]
        e = occ.edges[occ.edge_start[r]:occ.edge_start[r + 1]]
        d = e[:, 1] - e[:, 0]
        t = np.clip(np.einsum("ij,ij->i", x[k] - e[:, 0], d) / np.einsum("ij,ij->i", d, d), 0, 1)
        truth[k] = np.linalg.norm(x[k] - (e[:, 0] + t[:, None] * d), axis=1).min()
    assert (np.diff(occ.edge_start) >= occlusion.RASTER_MIN_EDGES).any()
    for need in (truth * rng.uniform(0.5, 1.5, len(x)), truth + 1e-6, truth - 1e-6, np.full(len(x), 0.3)):
        np.testing.assert_array_equal(occlusion.region_fits(occ, x, face, need, kernels=kernels), truth >= need)
    assert len(occ.rasters) >= 2                       # the two wall faces at least


def test_a_sliver_whose_edges_lie_on_one_line_proves_nothing():
    """A triangle 1e-11 high (kept by the cleaning), sharing its plane with a square: its three edges key to
    one line, and none may pair with another of its own, so its boundary is all of it and a wide shaft
    through it is not proven hidden (found in review: its long and short edges had joined)."""
    v = np.array([[0, 0, 0], [1, 0, 0], [2, 1e-11, 0], [10, 0, 0], [11, 0, 0], [11, 1, 0], [10, 1, 0]], float)
    mesh = TargetMesh.from_arrays(v, np.array([[0, 1, 2], [3, 4, 5], [3, 5, 6]]), name="sliver")
    assert len(mesh.faces) == 3
    occ = mesh.occluders
    sliver = int(np.flatnonzero(np.isclose(mesh.vertices[mesh.faces].mean(axis=1)[:, 0], 1.0))[0])
    assert occlusion.region_margin(occ, np.array([[0.5, 1e-12, 0.0]]), np.array([sliver]))[0] < 1e-9
    caster = NumpyRayCaster(mesh.vertices, mesh.faces)
    hidden, _ = occlusion.hidden_blocks(occ, caster, np.array([[0.5, 1e-12, 5.0]]), np.array([0.0]),
                                        np.array([[0.5, 1e-12, -5.0]]), np.array([0.4]), mesh.epsilon)
    assert not hidden[0]
    assert segments_free(caster, np.array([[0.5, 1e-12, 5.0]]), np.array([[0.5, 0.35, -5.0]]), mesh.epsilon)[0]
