"""Visible proofs (core/visibility_proofs.py, core/distance_field.py, core/triangle_tree.py): each piece against
a brute-force computation, and the hierarchical matrix against the independent reference (tests/reference.py)."""

import math

import numpy as np
import pytest

from core import measurability
from core.candidates import generate
from core.distance_field import DistanceBound
from core.geometry import nearest_triangle_distance
from core.mesh import TargetMesh
from core.raycast import NumpyRayCaster
from core.sampling import sample_surface
from core.sensors import preset
from core.triangle_tree import TriangleTree
from core.visibility_proofs import AZIMUTH_BINS, LocalClearance, max_sin_elevation
from helpers import box, merge, quad
from reference import moller_trumbore_first_hit, reference_matrix
from optional_packages import KERNELS, needs_numba
from test_measurability_reference import against_reference, two_blocks


def test_max_elevation_of_a_triangle_is_the_largest_over_its_points():
    rng = np.random.default_rng(3)
    k = 400
    s = rng.normal(size=(k, 3))
    n = rng.normal(size=(k, 3))
    n /= np.linalg.norm(n, axis=1)[:, None]
    tri = s[:, None, :] + rng.normal(scale=0.7, size=(k, 3, 3))
    exact = max_sin_elevation(s, n, tri)
    assert (exact == 1.0).sum() > 5                          # some triangles lie straight above their point
    # Brute force: a barycentric grid over each triangle, finer where the elevation peaks sharply.
    for steps in (61, 801):
        brute = np.array([_grid_max_elevation(s[i], n[i], tri[i], steps) for i in range(k)])
        assert (brute <= exact + 1e-12).all()                   # never below a point's elevation
        close = np.abs(exact - brute) < 0.01                     # and attained (within the grid's spacing)
        s, n, tri, exact = s[~close], n[~close], tri[~close], exact[~close]
        k = len(s)
    assert k == 0


def _grid_max_elevation(s, n, tri, steps):
    g = np.linspace(0, 1, steps)
    u, v = np.meshgrid(g, g)
    keep = u + v <= 1
    pts = tri[0] + u[keep][:, None] * (tri[1] - tri[0]) + v[keep][:, None] * (tri[2] - tri[0])
    w = pts - s
    return float((w @ n / np.linalg.norm(w, axis=1)).max())


def test_distance_bound_never_exceeds_the_true_distance_and_stops_cones_at_the_surface():
    mesh = TargetMesh.from_arrays(*two_blocks())
    field = DistanceBound.of(mesh.vertices, mesh.faces, 0.004)
    rng = np.random.default_rng(0)
    x = rng.uniform(mesh.vertices.min(axis=0) - 0.05, mesh.vertices.max(axis=0) + 0.05, size=(3000, 3))
    true = nearest_triangle_distance(x, mesh.vertices[mesh.faces])
    bound = field.bound(x)
    assert (bound <= true + 1e-12).all()
    assert (bound > 0.5 * true - 3 * field.voxel).mean() > 0.95          # and not uselessly low
    # Cones from above at surface points of the top of the tall box: nothing proven empty reaches the surface.
    target = np.column_stack([rng.uniform(-0.025, 0.015, 200), rng.uniform(-0.025, 0.025, 200), np.full(200, 0.06)])
    apex = target + np.array([0.0, 0.0, 0.3]) + rng.normal(scale=0.05, size=(200, 3))
    free = field.cone_free(apex, target, np.full(200, 0.002))
    length = np.linalg.norm(target - apex, axis=1)
    assert (free < length).all() and (free > 0.5 * length).all()


def corner():
    """A 2 x 2 m floor with a 1 m wall along its x = 1 edge, facing back over the floor."""
    return TargetMesh.from_arrays(*merge(quad((0, 0, 0), (0, 0, 1), 2.0), quad((1, 0, 0.5), (-1, 0, 0), 2.0)))


def test_local_clearance_is_the_distance_to_the_wall_in_its_azimuths_only():
    mesh = corner()
    tree = TriangleTree.of(mesh.vertices, mesh.faces)
    points = np.array([[0.6, 0.0, 0.0], [-0.5, 0.3, 0.0]])
    normals = np.array([[0.0, 0.0, 1.0]] * 2)
    floor = [f for f in range(len(mesh.faces)) if mesh.face_normals[f, 2] > 0.9]
    faces = np.array([next(f for f in floor if _inside(mesh, f, p)) for p in points])
    clearance = LocalClearance.of(tree, points, normals, faces, max_incidence=80.0, limit=1.0)
    # Towards the wall (+x) the first sample is 0.4 m from it; away from it nothing rises within the limit.
    towards = np.array([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]])
    bins = np.floor((np.arctan2(np.einsum("ij,ij->i", towards, clearance.frame[:, 1]),
                                np.einsum("ij,ij->i", towards, clearance.frame[:, 0])) + math.pi)
                    / (2 * math.pi) * AZIMUTH_BINS).astype(int)
    assert clearance.reach[0, bins[0]] == pytest.approx(0.4)
    assert clearance.reach[0, bins[1]] == np.inf
    assert np.isinf(clearance.reach[1]).all()                   # 1.5 m from the wall: beyond the limit
    # A segment leaving the first sample away from the wall is free; one through the wall's reach is not.
    up_away = np.array([[-0.5, 0.0, 0.5]]) / math.sqrt(0.5)
    up_towards = np.array([[0.5, 0.0, 0.5]]) / math.sqrt(0.5)
    assert clearance.near_free(np.array([0]), up_away, np.array([0.9]))[0]
    assert not clearance.near_free(np.array([0]), up_towards, np.array([0.9]))[0]
    assert clearance.near_free(np.array([0]), up_towards, np.array([0.3]))[0]


def _inside(mesh, face, p):
    a, b, c = mesh.vertices[mesh.faces[face]]
    m = np.array([b - a, c - a]).T
    uv = np.linalg.lstsq(m, p - a, rcond=None)[0]
    return uv.min() >= 0 and uv.sum() <= 1


@pytest.mark.parametrize("sensor_name, method", [("desktop-triangulation", "normal-offset"),
                                                 ("dslr-24mp", "view-sphere")])
@pytest.mark.parametrize("kernels", KERNELS)
def test_hierarchical_matrix_equals_independent_evaluation(sensor_name, method, kernels):
    """(With the kernels the far parts are the exact cone stops, kernels.cone_stops, not the distance bound's,
    and what they leave is decided on the shafts' triangles where few: the blocks' large faces, the laser's
    segments of a position's rolls once.)"""
    m, expected = against_reference(sensor_name, method, 300, 60, method="hierarchical", kernels=kernels)
    assert expected.sum() > 300
    assert (m.to_dense() != expected).sum() == 0
    assert (m.stats["segments_decided"] > 300) == kernels
    culled, _ = against_reference(sensor_name, method, 300, 60, method="culling")
    # Segments proven free took no ray: the same matrix for fewer rays.
    assert m.stats["segments_proven"] > 0.3 * expected.sum()
    assert m.stats["rays_cast"] < culled.stats["rays_cast"]


@pytest.mark.parametrize("kernels", KERNELS)
def test_hierarchical_matrix_in_a_room_equals_independent_evaluation(kernels):
    v, f = box((-2, -3, 0), (2, 3, 2.5), inward=True)
    v2, f2 = box((0.5, 0.5, 0), (1.2, 1.4, 0.8))
    mesh = TargetMesh.from_arrays(*merge((v, f), (v2, f2)))
    sensor = preset("phase-shift-tls").with_overrides(vertical_fov=(10.0, 40.0), max_incidence=75.0)
    samples = sample_surface(mesh, 400, seed=4)
    caster = NumpyRayCaster(mesh.vertices, mesh.faces)
    cands = generate("tripod-grid", mesh, sensor, 12, seed=4, caster=caster)
    m = measurability.compute(samples, cands, sensor, caster, mesh.epsilon, mesh=mesh, method="hierarchical",
                              kernels=kernels)
    expected = reference_matrix(samples.points, samples.normals, cands.position, cands.direction, cands.up,
                                sensor.to_json(), moller_trumbore_first_hit(mesh.vertices, mesh.faces), mesh.epsilon)
    assert expected.sum() > 400
    assert (m.to_dense() != expected).sum() == 0
    assert m.stats["segments_proven"] > 0.3 * expected.sum()


def test_unknown_method_is_refused():
    mesh = TargetMesh.from_arrays(*two_blocks())
    samples = sample_surface(mesh, 20, seed=0)
    sensor = preset("desktop-triangulation")
    cands = generate("view-sphere", mesh, sensor, 4, seed=0)
    with pytest.raises(ValueError, match="unknown measurability method 'fast'"):
        measurability.compute(samples, cands, sensor, NumpyRayCaster(mesh.vertices, mesh.faces), mesh.epsilon,
                              method="fast")


def _check_stops(mesh, apex, centre, radius, points, first, count, stops, eps):
    """No segment from an apex to a sample of its patch (points[first:][:count]) meets a triangle nearer than
    min(stop, its length - eps / 2) (NumpyRayCaster's first hit); returns the stops' lower bounds: the
    distance to the nearest triangle whose own bounding sphere meets the cone to the sphere, out to the
    sphere's near side (the kernel rules out more triangles: those whose shadow misses the samples)."""
    tri = mesh.vertices[mesh.faces]
    t_centre = 0.5 * (tri.min(axis=1) + tri.max(axis=1))
    reach = np.linalg.norm(tri - t_centre[:, None, :], axis=2).max(axis=1)
    caster = NumpyRayCaster(mesh.vertices, mesh.faces)
    lower = np.empty(len(apex))
    for q in range(len(apex)):
        axis = centre[q] - apex[q]
        length = np.linalg.norm(axis)
        w = t_centre - apex[q]
        dist = np.linalg.norm(w, axis=1)
        angle = np.arccos(np.clip(w @ axis / (dist * length), -1, 1))
        meets = (dist <= reach) | (angle <= np.arcsin(radius[q] / length) + np.arcsin(np.minimum(reach / dist, 1)))
        lower[q] = min(length - radius[q], nearest_triangle_distance(apex[q][None], tri[meets])[0]) \
            if meets.any() else length - radius[q]
        assert stops[q] <= max(length - radius[q], 0.0)
        d = points[first[q]:first[q] + count[q]] - apex[q]
        span = np.linalg.norm(d, axis=1)
        hit, _ = caster.first_hit(np.repeat(apex[q][None], len(d), axis=0), d / span[:, None], span)
        assert (hit >= np.minimum(stops[q], span - 0.5 * eps)).all()
    return lower


@needs_numba
def test_cone_stops_are_the_nearest_triangle_whose_shadow_may_hold_the_patch():
    """kernels.cone_stops on the two blocks from random apexes to random patches on the surface (a sample and
    three points within the sphere around it: in its face's plane, or anywhere in the sphere): no segment
    from the apex to a point of the patch meets a triangle nearer than the stop but within eps / 2 of its
    end; and the stop is at least the distance to the nearest triangle whose own bounding sphere meets the
    cone (the tree may rule out more: a triangle lies in its node's sphere, its bounding sphere need not; so
    may the shadows)."""
    from core import compiled
    mesh = TargetMesh.from_arrays(*two_blocks())
    flat = compiled.flat_tree(TriangleTree.of(mesh.vertices, mesh.faces))
    rng = np.random.default_rng(7)
    q = 400
    samples = sample_surface(mesh, q, seed=7)
    apex = samples.points + samples.normals * rng.uniform(0.02, 0.3, (q, 1)) + rng.normal(scale=0.05, size=(q, 3))
    radius = rng.uniform(0.001, 0.02, q)
    offsets = rng.normal(size=(q, 3, 3))
    planar = np.arange(q) < 300                      # most patches planar, in their face's plane
    offsets[planar] -= np.einsum("qkj,qj->qk", offsets[planar], samples.normals[planar])[..., None] \
        * samples.normals[planar][:, None, :]
    offsets *= (radius[:, None] * rng.uniform(0, 1, (q, 3)) / np.linalg.norm(offsets, axis=2))[..., None]
    points = np.concatenate([samples.points[:, None, :], samples.points[:, None, :] + offsets], axis=1).reshape(-1, 3)
    first, count = 4 * np.arange(q), np.full(q, 4)
    stops = compiled.cone_stops(flat, compiled.triangle_planes(flat), apex, samples.points, radius, points,
                                first, count, mesh.epsilon)
    lower = _check_stops(mesh, apex, samples.points, radius, points, first, count, stops, mesh.epsilon)
    length = np.linalg.norm(samples.points - apex, axis=1)
    assert (lower * (1 - 1e-9) <= stops).all()
    # Many cones meet something before their sphere (another block, the floor), and the stop says so...
    assert 0.1 * q < (stops < length - radius - 1e-9).sum()
    # ...and the planar patches' own faces, which the cones meet at once, no longer stop a third of them.
    assert (stops[planar] > lower[planar] * (1 + 1e-6)).sum() > 0.3 * planar.sum()


@needs_numba
@pytest.mark.parametrize("turn", [0.0, 30.0])
def test_in_a_convex_room_every_shaft_is_empty(turn):
    """From any point inside a box room (along the axes, or turned about the vertical) to a patch on its
    walls, floor or ceiling, no triangle's shadow holds a sample: every stop is the sphere's near side, though
    most cones meet a wall (the patch's own, or the one beside it) well before it."""
    from core import compiled
    v, f = box((-2, -3, 0), (2, 3, 2.5), inward=True)
    c, s_ = math.cos(math.radians(turn)), math.sin(math.radians(turn))
    turning = np.array([[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]])
    mesh = TargetMesh.from_arrays(v @ turning.T, f)
    samples = sample_surface(mesh, 600, seed=3)
    patches = measurability.build_patches(samples.points, samples.normals, samples.weights, target_size=8)
    rng = np.random.default_rng(3)
    P = len(patches.radius)
    apex = rng.uniform((-1.9, -2.9, 0.1), (1.9, 2.9, 2.4), (P, 3)) @ turning.T
    flat = compiled.flat_tree(TriangleTree.of(mesh.vertices, mesh.faces))
    points = samples.points[patches.order]
    stops = compiled.cone_stops(flat, compiled.triangle_planes(flat), apex, patches.centre, patches.radius,
                                points, patches.start, patches.size, mesh.epsilon)
    near_side = np.linalg.norm(patches.centre - apex, axis=1) - patches.radius
    inside = near_side > 0
    assert inside.sum() > 0.9 * P and (patches.size > 1).mean() > 0.8
    np.testing.assert_allclose(stops[inside], near_side[inside], rtol=1e-9)
    lower = _check_stops(mesh, apex[inside], patches.centre[inside], patches.radius[inside], points,
                         patches.start[inside], patches.size[inside], stops[inside], mesh.epsilon)
    assert (lower < 0.5 * near_side[inside]).mean() > 0.5      # where the triangles' own spheres stop short


def _one_triangle_stop(tri, apex, point, radius, eps, reach=math.inf):
    from core import compiled
    flat = compiled.flat_tree(TriangleTree.of(np.asarray(tri, dtype=float), np.array([[0, 1, 2]])))
    point = np.asarray(point, dtype=float)[None]
    return compiled.cone_stops(flat, compiled.triangle_planes(flat), np.asarray(apex, dtype=float)[None], point,
                               np.array([radius]), point, np.zeros(1, dtype=np.int64), np.ones(1, dtype=np.int64),
                               eps, reach)[0]


@needs_numba
@pytest.mark.parametrize("reach, expected", [(math.inf, 1.0), (2.5, 1.0), (1.5, 0.0)])
def test_a_shaft_gives_up_where_the_clearance_could_not_bridge_the_rest(reach, expected):
    """A floor 1 m below the apex, the patch 3 m below it (near side 2.99 m): the stop is the floor's 1 m,
    unless the samples' clearance reaches less than the 1.99 m left, where no pair could be proven and the
    search gives up with 0."""
    floor = [(-10.0, -10.0, 0.0), (10.0, -10.0, 0.0), (0.0, 10.0, 0.0)]
    stop = _one_triangle_stop(floor, (0.0, 0.0, 1.0), (0.0, 0.0, -2.0), 0.01, 1e-4, reach)
    assert stop == pytest.approx(expected, rel=1e-9, abs=1e-12)


@needs_numba
@pytest.mark.parametrize("fraction, skipped", [(0.4, True), (0.6, False)])
def test_a_patch_just_behind_a_floor_is_skipped_only_within_half_eps(fraction, skipped):
    """A patch a hair below a floor triangle, seen from above it: the segment crosses the floor `fraction` eps
    from its end. Within eps / 2 the crossing is a free hit (the contract frees hits within eps of the end),
    so the floor is skipped and the stop is the sphere's near side; beyond, the floor stops the cone at its
    distance from the apex, as a ray confirms."""
    eps, h, x = 1e-3, 1.0, 3.0
    apex = np.array([0.0, 0.0, h])
    # The crossing of the segment from the apex to (x, 0, -depth) lies |segment| depth / (h + depth) from
    # its end: that is fraction * eps at the fixed point.
    depth = 0.0
    for _ in range(20):
        depth = fraction * eps * (h + depth) / math.hypot(x, h + depth)
    point = np.array([x, 0.0, -depth])
    floor = [(-10.0, -10.0, 0.0), (10.0, -10.0, 0.0), (0.0, 10.0, 0.0)]
    stop = _one_triangle_stop(floor, apex, point, 1e-7, eps)
    span = np.linalg.norm(point - apex)
    hit, _ = NumpyRayCaster(np.array(floor), np.array([[0, 1, 2]])).first_hit(
        apex[None], ((point - apex) / span)[None], np.array([span]))
    assert hit[0] == pytest.approx(span - fraction * eps, abs=1e-9)
    if skipped:
        assert stop == pytest.approx(span - 1e-7, rel=1e-9)
    else:
        assert stop == pytest.approx(h, rel=1e-9)


@needs_numba
@pytest.mark.parametrize("case", ["emitter on the triangle", "emitter on an edge's line"])
def test_an_emitter_within_rounding_of_a_triangle_or_its_edge_proves_nothing_through_it(case):
    """Where the emitter lies on a triangle's plane or on the line through one of its edges, up to rounding,
    the side of it that a plane's test needs is the rounding's: the triangle is not skipped, and the stop is
    no farther than the ray's hit (found by a reviewer: the skip had claimed the whole shaft in both)."""
    tri, e, y = {
        "emitter on the triangle": (
            [[-0.2530127419683682, -0.17405873334188893, 0.2660010431458993],
             [-0.9907427522940478, -0.4726864438158914, 0.8714561797183193],
             [-0.1365433482799225, -1.2034346718379445, 0.39569320782523176]],
            [-0.46009961418077955, -0.6167266163319083, 0.5110501435631501],
            [0.5873322278450569, -0.20097217500748316, 2.0464551861214315]),
        "emitter on an edge's line": (
            [[-0.8556359117738742, -0.5171423090193705, 0.17197854941061075],
             [0.13036506334899545, 0.00147607392479468, 0.2659841339741305],
             [-0.6618657131914574, 0.5791906207457423, 0.06947383120713119]],
            [-1.4540964897319117, 1.1569051675666913, -0.1270364715598583],
            [0.9214160687157446, -0.5778534242088635, 0.46250293587476])}[case]
    tri, e, y = np.array(tri), np.array(e), np.array(y)
    span = np.linalg.norm(y - e)
    hit, _ = NumpyRayCaster(tri, np.array([[0, 1, 2]])).first_hit(e[None], ((y - e) / span)[None], np.array([span]))
    assert hit[0] < span - 1e-3                                  # the ray is blocked well before its end
    assert _one_triangle_stop(tri, e, y, 1e-9, 3e-4) <= hit[0]


@needs_numba
@pytest.mark.parametrize("other", ["patching", "kernels"])
def test_proof_geometry_of_other_patches_is_refused(other):
    """The shadow tests read the patches' samples in the patches' order: a ProofGeometry made for another
    patching (of the same count or not), or without the kernels, would give unsound stops or none, so compute
    refuses it."""
    mesh = TargetMesh.from_arrays(*two_blocks())
    samples = sample_surface(mesh, 200, seed=1)
    sensor = preset("desktop-triangulation")
    cands = generate("view-sphere", mesh, sensor, 6, seed=1)
    caster = NumpyRayCaster(mesh.vertices, mesh.faces)
    patches = measurability.patches_for(samples, "hierarchical", kernels=True)
    if other == "patching":
        # The same patches with their samples in another order: the same count, other samples in each.
        mixed = measurability.Patches(patches.order[::-1].copy(), patches.start, patches.size, patches.centre,
                                      patches.radius, patches.normal, patches.cone)
        geometry = measurability.ProofGeometry.of(samples, mesh, sensor, mixed, kernels=True)
    else:
        geometry = measurability.ProofGeometry.of(samples, mesh, sensor, patches, kernels=False)
    assert measurability.ProofGeometry.of(samples, mesh, sensor, patches, kernels=True).made_for(patches, True)
    with pytest.raises(ValueError, match="proof_geometry was made for other patches or kernels"):
        measurability.compute(samples, cands, sensor, caster, mesh.epsilon, mesh=mesh, method="hierarchical",
                              kernels=True, proof_geometry=geometry, patches=patches)


@needs_numba
def test_giving_up_proves_the_same_pairs():
    """The shafts that give up where the clearance could not bridge the rest (stop 0) prove the very pairs the
    full search proves, on the two blocks from random apexes to every patch; and some do give up."""
    from core import compiled
    mesh = TargetMesh.from_arrays(*two_blocks())
    samples = sample_surface(mesh, 2000, seed=5)
    sensor = preset("desktop-triangulation")
    patches = measurability.patches_for(samples, "hierarchical", kernels=True)
    geometry = measurability.ProofGeometry.of(samples, mesh, sensor, patches, kernels=True)
    rng = np.random.default_rng(5)
    P = len(patches.radius)
    block = np.repeat(np.arange(P), 6)
    apex = patches.centre[block] + patches.normal[block] * rng.uniform(0.05, 0.4, (len(block), 1)) \
        + rng.normal(scale=0.1, size=(len(block), 3))
    args = (geometry.field, geometry.planes, apex, patches.centre[block], patches.radius[block],
            geometry.sorted_points, patches.start[block], patches.size[block], mesh.epsilon)
    full = compiled.cone_stops(*args)
    early = compiled.cone_stops(*args, geometry.clearance.limit)
    assert ((early == 0) & (full > 0)).sum() >= 10
    # Every pair (block, sample of its patch), proven with each set of stops.
    pair_block = np.repeat(np.arange(len(block)), patches.size[block])
    rows = np.concatenate([patches.order[patches.start[b]:patches.start[b] + patches.size[b]] for b in block])
    points = samples.points[rows]
    proven_full = measurability._near_free(geometry.clearance, points, rows, apex[pair_block], full[pair_block])
    proven_early = measurability._near_free(geometry.clearance, points, rows, apex[pair_block], early[pair_block])
    assert proven_full.sum() > 0.2 * len(rows)
    np.testing.assert_array_equal(proven_early, proven_full)


@needs_numba
@pytest.mark.parametrize("scene", ["two blocks", "brick-wall rooms"])
def test_segments_decided_on_their_shafts_triangles_are_the_rays_answers(scene):
    """compiled.shaft_pairs from random apexes (the two blocks) or the tripod grid (the brick-wall rooms) to
    every sample of every patch: each segment it decides, free or blocked, is what the numpy caster's ray says
    (raycast.segments_free), many are decided each way, and a shaft allowed no triangle decides only
    segments free of every triangle."""
    from core import compiled
    from core.raycast import segments_free
    from test_measurability_reference import brick_wall_rooms, tls_case
    if scene == "two blocks":
        mesh = TargetMesh.from_arrays(*two_blocks())
        samples = sample_surface(mesh, 600, seed=3)
        rng = np.random.default_rng(3)
        apexes = samples.points[rng.choice(len(samples.points), 12)] + rng.uniform(0.05, 0.4, (12, 1)) \
            * samples.normals[rng.choice(len(samples.points), 12)] + np.array([0.0, 0.0, 0.3])
    else:
        mesh = brick_wall_rooms()
        _, samples, _, cands = tls_case(mesh, n_samples=1500, n_cands=12)
        apexes = np.unique(cands.position, axis=0)
    sensor = preset("phase-shift-tls")
    patches = measurability.patches_for(samples, "hierarchical", kernels=True)
    geometry = measurability.ProofGeometry.of(samples, mesh, sensor, patches, kernels=True)
    P = len(patches.start)
    group_apex = np.repeat(np.arange(len(apexes)), P)
    group_patch = np.tile(np.arange(P), len(apexes))
    size = patches.size[group_patch]
    pair_start = np.concatenate([[0], np.cumsum(size)])
    at = np.repeat(patches.start[group_patch], size) + np.arange(int(size.sum())) - np.repeat(pair_start[:-1], size)
    rows = patches.order[at]
    args = (geometry.field, geometry.planes, apexes[group_apex], patches.centre[group_patch],
            patches.radius[group_patch], geometry.sorted_points, patches.start[group_patch], size, mesh.epsilon,
            pair_start, samples.points[rows])
    state = compiled.shaft_pairs(*args, 64)
    free = segments_free(NumpyRayCaster(mesh.vertices, mesh.faces), apexes[np.repeat(group_apex, size)],
                         samples.points[rows], mesh.epsilon)
    decided = state > 0
    np.testing.assert_array_equal(state[decided] == 1, free[decided])
    assert decided.sum() > 0.5 * len(rows) and (state == 1).sum() > 100 and (state == 2).sum() > 100
    none = compiled.shaft_pairs(*args, 0)
    assert (none != 2).all() and free[none == 1].all() and (none == 0).sum() > (state == 0).sum()
