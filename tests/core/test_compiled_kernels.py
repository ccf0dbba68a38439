"""The compiled kernels (core/compiled.py) give numpy's answers: the same pair tests, the same rays, the same
matrix, the same work counted; and where numba is missing or turned off the planner says so and uses numpy."""

import os
import subprocess
import sys

import numpy as np
import pytest

from core import compiled, measurability
from core.candidates import generate
from core.mesh import TargetMesh
from core.raycast import make_caster, segments_free
from core.sampling import sample_surface
from core.sensors import preset
from helpers import box, merge
from optional_packages import KERNELS, needs_embree, needs_numba
from reference import moller_trumbore_first_hit, reference_matrix
from test_measurability_reference import brick_wall_rooms, probed_blocks, tls_case, two_blocks


def pairs_near_every_limit(sensor, k, seed):
    """(p, n, o, a, u) of k pairs whose distances, angles and incidences straddle the sensor's limits, with
    some zero-length segments and normals at right angles."""
    rng = np.random.default_rng(seed)
    lo, hi = map(float, sensor.range)
    a = rng.normal(size=(k, 3))
    a /= np.linalg.norm(a, axis=1)[:, None]
    u = np.cross(a, rng.normal(size=(k, 3)))
    u /= np.linalg.norm(u, axis=1)[:, None]
    o = rng.normal(size=(k, 3))
    # Distances about the range's ends, directions about the field's edges.
    dist = rng.choice([lo, hi, 0.5 * (lo + hi)], k) * (1 + rng.normal(scale=0.05, size=k))
    w = a + rng.normal(scale=0.3, size=(k, 3))
    w /= np.linalg.norm(w, axis=1)[:, None]
    p = o + dist[:, None] * w
    p[:50] = o[:50]                                         # zero-length: never measurable
    n = -w + rng.normal(scale=0.8, size=(k, 3))
    n /= np.linalg.norm(n, axis=1)[:, None]
    return p, n, o, a, u


@needs_numba
@pytest.mark.parametrize("name, overrides", [("desktop-triangulation", {}), ("phase-shift-tls", {}),
                                             ("dslr-24mp", {"min_density": 300.0, "range": (0.5, 3.0)}),
                                             ("phase-shift-tls", {"min_density": 2000.0})])
def test_the_pair_kernel_is_pair_constraints(name, overrides):
    sensor = preset(name).with_overrides(**overrides) if overrides else preset(name)
    p, n, o, a, u = pairs_near_every_limit(sensor, 200_000, seed=len(name))
    tls = sensor.type == "tls"
    for margin in (None, 0.0):
        expected = measurability.pair_constraints(sensor, p, n, o, None if tls else a, None if tls else u, margin)
        got = compiled.pair_constraints(sensor, p, n, o, None if tls else a, None if tls else u, margin)
        assert 0.05 * len(p) < expected.sum() < 0.95 * len(p)      # both answers are common
        assert not expected[:50].any()
        np.testing.assert_array_equal(got, expected)


@needs_numba
@needs_embree
def test_embree_segments_from_the_kernel_are_segments_free_through_blocked():
    """The kernel's float32 rays are the ones `blocked` is given: the same answers, at the contract's tolerance
    too (a segment shorter than eps is free without a ray)."""
    mesh = TargetMesh.from_arrays(*two_blocks())
    caster = make_caster("embree", mesh.vertices, mesh.faces)
    rng = np.random.default_rng(1)
    samples = sample_surface(mesh, 3000, seed=1)
    q = rng.uniform(-0.2, 0.2, size=(3000, 3)) + [0, 0, 0.1]
    ends = samples.points.copy()
    ends[:20] = q[:20] + 0.5 * mesh.epsilon                  # shorter than eps
    got = segments_free(caster, q, ends, mesh.epsilon, kernels=True)      # through caster.segments_blocked
    expected = segments_free(caster, q, ends, mesh.epsilon)              # numpy's rays, through blocked
    assert got[:20].all() and 0.1 < expected.mean() < 0.9
    np.testing.assert_array_equal(got, expected)


@needs_numba
@pytest.mark.parametrize("sensor_name, method", [("desktop-triangulation", "normal-offset"),
                                                 ("dslr-24mp", "view-sphere")])
def test_the_matrix_and_its_work_are_the_same_both_ways(sensor_name, method):
    mesh = TargetMesh.from_arrays(*two_blocks())
    sensor = preset(sensor_name)
    if sensor.type == "camera":
        sensor = sensor.with_overrides(range=(0.1, 0.5), min_density=2000.0)
    samples = sample_surface(mesh, 400, seed=5)
    cands = generate(method, mesh, sensor, 60, seed=5)
    caster = make_caster("numpy", mesh.vertices, mesh.faces)
    runs = [measurability.compute(samples, cands, sensor, caster, mesh.epsilon, block_entries=97, chunk_pairs=301,
                                  kernels=k) for k in (False, True)]
    expected = reference_matrix(samples.points, samples.normals, cands.position, cands.direction, cands.up,
                                sensor.to_json(), moller_trumbore_first_hit(mesh.vertices, mesh.faces), mesh.epsilon)
    assert expected.sum() > 300
    for m in runs:
        assert (m.to_dense() != expected).sum() == 0
    assert [m.stats["kernels"] for m in runs] == ["numpy", "numba"]
    for key in ("pairs_after_culling", "pairs_after_tests", "rays_cast"):
        assert runs[0].stats[key] == runs[1].stats[key], key


@pytest.mark.parametrize("discs", [False, True])
@pytest.mark.parametrize("kernels", KERNELS)
def test_split_blocks_drop_their_hidden_octants_before_the_tests(kernels, discs, monkeypatch):
    """A TLS in rooms of brick walls: octants proven hidden are dropped before the pair tests by either path,
    counted as hidden, and the matrix is the reference's. With the probes' discs (where their slots fit) the
    blocks that keep one are not split, and their pairs behind the disc are dropped after the tests instead,
    by either path alike."""
    if not discs:
        monkeypatch.setattr("core.occlusion.MAX_DISC_STATES", 0)
    mesh = brick_wall_rooms()
    sensor, samples, caster, cands = tls_case(mesh, n_samples=800, n_cands=20)
    m = measurability.compute(samples, cands, sensor, caster, mesh.epsilon, mesh=mesh, kernels=kernels,
                              chunk_pairs=997)
    expected = reference_matrix(samples.points, samples.normals, cands.position, cands.direction, cands.up,
                                sensor.to_json(), moller_trumbore_first_hit(mesh.vertices, mesh.faces), mesh.epsilon)
    assert (m.to_dense() != expected).sum() == 0
    assert m.stats["pairs_hidden"] > 0
    if discs:
        assert m.stats["pairs_behind_discs"] > 1000
    else:
        assert m.stats["sub_blocks_hidden"] > 10 and m.stats["pairs_behind_discs"] == 0
    if kernels:
        numpy_run = measurability.compute(samples, cands, sensor, caster, mesh.epsilon, mesh=mesh, kernels=False,
                                          chunk_pairs=997)
        for key in ("pairs_hidden", "pairs_behind_discs", "pairs_after_tests", "rays_cast"):
            assert m.stats[key] == numpy_run.stats[key], key


def test_without_numba_the_planner_says_so_and_uses_numpy():
    """SCAN_PLANNER_NO_NUMBA turns the kernels off (as a missing numba would): the status says why, and the
    matrix comes from numpy."""
    code = ("import sys; sys.path.insert(0, '.');"
            "from core import compiled; ok, message = compiled.status(); print(ok); print(message)")
    env = dict(os.environ, **{compiled.DISABLE_VARIABLE: "1"})
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    out = subprocess.run([sys.executable, "-c", code], env=env, cwd=root, capture_output=True, text=True,
                         check=True).stdout.splitlines()
    assert out == ["False", f"compiled kernels turned off ({compiled.DISABLE_VARIABLE} is set): numpy"]


@needs_numba
def test_the_probes_prove_the_same_blocks_hidden_both_ways():
    """occlusion.hidden_blocks from every cell of a tripod grid in rooms of brick walls to every patch, and to
    every octant: the kernels prove the same blocks hidden as numpy, and many are."""
    from core import occlusion
    mesh = brick_wall_rooms()
    sensor, samples, caster, cands = tls_case(mesh, n_samples=2000, n_cands=40)
    patches = measurability.build_patches(samples.points, samples.normals, samples.weights)
    sub = measurability.split_patches(samples.points, patches)
    positions = np.unique(cands.position, axis=0)
    for centre, radius in ((patches.centre, patches.radius), (sub.centre, sub.radius)):
        pos, q = (x.reshape(-1) for x in np.meshgrid(np.arange(len(positions)), np.arange(len(radius)),
                                                     indexing="ij"))
        args = (mesh.occluders, caster, positions[pos], np.full(len(pos), 0.01), centre[q], radius[q],
                mesh.epsilon)
        hidden, hit = occlusion.hidden_blocks(*args)
        hidden_k, hit_k = occlusion.hidden_blocks(*args, kernels=True)
        assert hidden.sum() > 0.2 * len(pos) and ((hit >= 0) & ~hidden).any()
        np.testing.assert_array_equal(hidden_k, hidden)
        np.testing.assert_array_equal(hit_k, hit)


@needs_numba
def test_the_probes_discs_are_the_same_both_ways():
    """The discs' radii (occlusion.region_margin by the kernels) and their pairs behind
    (BlockProofs.pairs_behind by the kernels) are numpy's, from every tripod cell of the brick-wall rooms to
    every patch, each sample of the blocks that kept a disc."""
    from core import occlusion
    mesh = brick_wall_rooms()
    numpy_proofs, _, _ = probed_blocks(mesh, kernels=False)
    proofs, samples, (pos, q, row) = probed_blocks(mesh, kernels=True)
    np.testing.assert_array_equal(proofs.disc_face, numpy_proofs.disc_face)
    np.testing.assert_array_equal(proofs.disc_radius, numpy_proofs.disc_radius)
    cell, patch = np.nonzero(proofs.disc_face >= 0)
    face = proofs.disc_face[cell, patch].astype(np.int64)
    centre, _ = occlusion.disc_centres(proofs.positions[cell], proofs.patches.centre[patch],
                                       mesh.occluders.normal[face], mesh.occluders.offset[face])
    np.testing.assert_array_equal(occlusion.region_margin(mesh.occluders, centre, face, kernels=True),
                                  occlusion.region_margin(mesh.occluders, centre, face))
    behind = proofs.pairs_behind(pos, q, samples.points[row])
    proofs.kernels = False                            # the same discs through numpy's pairs_behind
    np.testing.assert_array_equal(proofs.pairs_behind(pos, q, samples.points[row]), behind)
    assert behind.sum() > 2000


@needs_numba
@pytest.mark.parametrize("name, method", [("desktop-triangulation", "normal-offset"), ("dslr-24mp", "view-sphere"),
                                          ("phase-shift-tls", "tripod-grid")])
def test_the_culling_kernel_keeps_the_blocks_cull_patches_keeps(name, method):
    mesh = TargetMesh.from_arrays(*two_blocks()) if method != "tripod-grid" else brick_wall_rooms()
    sensor = preset(name)
    if sensor.type == "camera":
        sensor = sensor.with_overrides(range=(0.1, 0.5), min_density=2000.0)
    samples = sample_surface(mesh, 3000, seed=1)
    cands = generate(method, mesh, sensor, 300, seed=1, caster=make_caster("numpy", mesh.vertices, mesh.faces))
    patches = measurability.build_patches(samples.points, samples.normals, samples.weights)
    for margin in (None, 0.0):
        keep = measurability.cull_patches(sensor, patches, cands.position, cands.direction, cands.up, margin)
        view, patch = compiled.culled_blocks(sensor, patches, cands.position, cands.direction, cands.up, margin)
        expected = np.nonzero(keep)
        assert 0.01 * keep.size < len(expected[0]) < keep.size
        np.testing.assert_array_equal(view, expected[0])
        np.testing.assert_array_equal(patch, expected[1])


@needs_numba
def test_the_kernels_cache_goes_where_the_extension_says(tmp_path):
    """With compiled.CACHE_DIR set (the extension sets its user folder), numba caches the kernels there and
    writes nothing beside core/kernels.py; other numba users keep their own cache setting."""
    code = ("import sys; sys.path.insert(0, '.'); import numpy as np;"
            "from core import compiled; compiled.CACHE_DIR = sys.argv[1];"
            "from numba.core import config; before = config.CACHE_DIR;"
            "k = compiled.kernels();"
            "flat = compiled.flat_tree(__import__('core.triangle_tree', fromlist=['x']).TriangleTree.of("
            "np.eye(3), np.array([[0, 1, 2]])));"
            "out = compiled.cone_stops(flat, compiled.triangle_planes(flat), np.zeros((1, 3)), np.ones((1, 3)),"
            " np.full(1, 0.1), np.ones((1, 3)), np.zeros(1, dtype=int), np.ones(1, dtype=int), 1e-4);"
            "assert config.CACHE_DIR == before; print(out[0])")
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    pycache = os.path.join(root, "core", "__pycache__")
    def beside():
        return {f: os.stat(os.path.join(pycache, f)).st_mtime_ns for f in os.listdir(pycache)
                if "cone_stops" in f} if os.path.isdir(pycache) else {}

    before = beside()
    proc = subprocess.run([sys.executable, "-c", code, str(tmp_path)], cwd=root, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    cached = [f for _, _, files in os.walk(tmp_path) for f in files]
    assert any(f.startswith("kernels.cone_stops") and f.endswith(".nbi") for f in cached), cached
    assert beside() == before


@needs_numba
def test_an_older_copys_kernels_are_not_used(monkeypatch):
    """The kernels live under one top-level module name: a module there from another copy of the extension (an
    older version, loaded before an upgrade in the same session) is replaced by this copy's, and `unload` (the
    extension unregistered) forgets them and the detection."""
    import types
    mine = compiled.kernels()
    stale = types.ModuleType(compiled.KERNEL_MODULE)
    stale.__file__ = "/elsewhere/kernels.py"
    monkeypatch.setitem(sys.modules, compiled.KERNEL_MODULE, stale)
    fresh = compiled.kernels()
    assert fresh is not stale and fresh.__file__ == mine.__file__ and hasattr(fresh, "cone_stops")
    compiled.unload()
    assert compiled.KERNEL_MODULE not in sys.modules and compiled._STATUS is None
    assert compiled.available() and sys.modules[compiled.KERNEL_MODULE].__file__ == mine.__file__


@needs_numba
def test_the_local_clearance_kernel_is_numpys_a_hair_less():
    """visibility_proofs.LocalClearance by the kernel on the two blocks and on a bumpy sphere: the same bins
    reached by a triangle, each at numpy's distance or a hair (1e-11 relative) less, never more."""
    from core import visibility_proofs
    from core.triangle_tree import TriangleTree
    lat, lon = np.meshgrid(np.linspace(0.05, np.pi - 0.05, 31), np.linspace(0, 2 * np.pi, 41)[:-1], indexing="ij")
    bump = 0.1 * (1 + 0.08 * np.sin(5 * lat) * np.cos(7 * lon))
    v = np.column_stack([(bump * np.sin(lat) * np.cos(lon)).ravel(), (bump * np.sin(lat) * np.sin(lon)).ravel(),
                         (bump * np.cos(lat)).ravel()])
    f = [(i * 40 + j, (i + 1) * 40 + (j + 1) % 40, i * 40 + (j + 1) % 40) for i in range(30) for j in range(40)] + \
        [(i * 40 + j, (i + 1) * 40 + j, (i + 1) * 40 + (j + 1) % 40) for i in range(30) for j in range(40)]
    for mesh in (TargetMesh.from_arrays(*two_blocks()), TargetMesh.from_arrays(v, np.array(f), name="bumps")):
        samples = sample_surface(mesh, 1500, seed=3)
        tree = TriangleTree.of(mesh.vertices, mesh.faces)
        limit = 0.2 * mesh.diagonal
        args = (tree, samples.points, samples.normals, samples.faces, 60.0, limit)
        plain = visibility_proofs.LocalClearance.of(*args)
        kernel = visibility_proofs.LocalClearance.of(*args, kernels=True)
        reached = np.isfinite(plain.reach)
        assert 0.05 < reached.mean() < 0.95
        np.testing.assert_array_equal(np.isfinite(kernel.reach), reached)
        assert (kernel.reach[reached] <= plain.reach[reached]).all()
        assert (kernel.reach[reached] >= plain.reach[reached] * (1 - 1e-11)).all()
        np.testing.assert_array_equal(kernel.frame, plain.frame)
