"""Blender's BVH tree, Embree and the numpy reference caster give the same matrix on a real mesh."""

import os

import bpy
import numpy as np

from conftest import module


def test_bvh_embree_and_numpy_agree_on_suzanne(ext, empty_scene):
    target = module(ext, "addon.target")
    bvh = module(ext, "addon.raycast_bvh")
    core = lambda name: module(ext, f"core.{name}")   # noqa: E731
    bpy.ops.mesh.primitive_monkey_add(size=0.2)
    ob = bpy.context.active_object
    ob.modifiers.new("smooth", "SUBSURF").levels = 1       # modifiers are applied in the planned triangles
    mesh = target.target_mesh([ob], "Suzanne")
    assert len(mesh.faces) == 2 * 1968      # subdivided once: a quad per corner of its 500 faces (modifier applied)
    sensor = core("sensors").preset("desktop-triangulation")
    samples = core("sampling").sample_surface(mesh, 400, seed=1)
    cands = core("candidates").generate("normal-offset", mesh, sensor, 150, seed=1)
    raycast = core("raycast")
    matrices = {}
    for caster in (bvh.BVHRayCaster(mesh.vertices, mesh.faces), raycast.EmbreeRayCaster(mesh.vertices, mesh.faces),
                   raycast.NumpyRayCaster(mesh.vertices, mesh.faces)):
        m = core("measurability").compute(samples, cands, sensor, caster, mesh.epsilon)
        matrices[caster.name] = m.to_dense()
    assert matrices["numpy"].sum() > 2000
    # Float32 (BVH, Embree) against float64 (numpy) may differ on grazing rays only.
    for name in ("bvh", "embree"):
        differ = (matrices[name] != matrices["numpy"]).sum()
        assert differ <= 1e-4 * matrices["numpy"].size, (name, differ)
    assert (matrices["bvh"] != matrices["embree"]).sum() <= 1e-4 * matrices["numpy"].size


def test_bvh_first_hit_distances(ext):
    bvh = module(ext, "addon.raycast_bvh")
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float)
    caster = bvh.BVHRayCaster(v, [[0, 1, 2]])
    dist, face = caster.first_hit(np.array([[0.2, 0.2, 1.0], [0.2, 0.2, 1.0], [2.0, 2.0, 1.0]]),
                                  np.array([[0, 0, -1.0], [0, 0, -1.0], [0, 0, -1.0]]), np.array([5.0, 0.5, 5.0]))
    np.testing.assert_allclose(dist[:1], [1.0])
    assert np.isinf(dist[1:]).all() and face.tolist() == [0, -1, -1]
    # blocked: a hit closer than the limit (1.0 here), on both sides of it and unlimited.
    origins = np.repeat([[0.2, 0.2, 1.0]], 5, axis=0)
    down = np.repeat([[0, 0, -1.0]], 5, axis=0)
    limits = np.array([0.5, 0.999, 1.001, 3.0, np.inf])
    assert caster.blocked(origins, down, limits).tolist() == [False, False, True, True, True]
    assert caster.blocked(np.array([[2.0, 2.0, 1.0]]), down[:1], np.array([np.inf])).tolist() == [False]


def test_the_bvh_tree_at_scale_takes_the_hierarchical_proofs_with_the_same_matrix(ext, empty_scene, monkeypatch):
    """`compute(method="auto")`, as the planner calls it: on Blender's BVH tree from HIERARCHICAL_MIN_PAIRS
    on (lowered here to this small case) the hierarchical proofs, with culling's matrix and fewer rays; on
    Embree culling; on every core from PARALLEL_MIN_PAIRS (lowered too), but for culling on the BVH tree,
    whose rays take turns holding the GIL (the hierarchical shafts run alongside them)."""
    target = module(ext, "addon.target")
    bvh = module(ext, "addon.raycast_bvh")
    core = lambda name: module(ext, f"core.{name}")   # noqa: E731
    measurability = core("measurability")
    bpy.ops.mesh.primitive_monkey_add(size=0.2)
    mesh = target.target_mesh([bpy.context.active_object], "Suzanne")
    sensor = core("sensors").preset("desktop-triangulation")
    samples = core("sampling").sample_surface(mesh, 600, seed=1)
    cands = core("candidates").generate("normal-offset", mesh, sensor, 200, seed=1)
    caster = bvh.BVHRayCaster(mesh.vertices, mesh.faces)
    monkeypatch.setattr(measurability, "HIERARCHICAL_MIN_PAIRS", len(samples) * len(cands))
    monkeypatch.setattr(measurability, "PARALLEL_MIN_PAIRS", 1)
    auto = measurability.compute(samples, cands, sensor, caster, mesh.epsilon, mesh=mesh, method="auto")
    culling = measurability.compute(samples, cands, sensor, caster, mesh.epsilon, mesh=mesh, method="culling")
    assert auto.stats["method"] == "hierarchical" and culling.stats["method"] == "culling"
    cores = min(measurability.MAX_WORKERS, len(os.sched_getaffinity(0)))
    assert auto.stats.get("workers", 1) == cores and culling.stats.get("workers", 1) == 1
    np.testing.assert_array_equal(auto.indptr, culling.indptr)
    np.testing.assert_array_equal(auto.indices, culling.indices)
    assert auto.stats["segments_proven"] > 0 and auto.stats["rays_cast"] < culling.stats["rays_cast"]
    embree = core("raycast").EmbreeRayCaster(mesh.vertices, mesh.faces)
    on_embree = measurability.compute(samples, cands, sensor, embree, mesh.epsilon, mesh=mesh, method="auto")
    assert on_embree.stats["method"] == "culling"
    assert on_embree.stats.get("workers", 1) == cores
