"""Plans that do not depend on which way the object lies, and connecting views between graph components.

The rolls of normal-offset candidates come from the surface (the footprint's long tangent), never from the
world axes, so turning the target turns its candidates; a thin-walled bowl, whose inside and outside views
share nothing but the rim, gets connecting views until one component reaches the whole coverable area.
"""

import numpy as np
import pytest

from core import connecting, pipeline, registration
from core.candidates import ROLLS, footprint_frames, generate
from core.mesh import TargetMesh
from core.raycast import make_caster
from core.sampling import sample_surface
from core.sensors import preset
from helpers import box, merge, thin_bowl
from optional_packages import needs_embree


def rotation(seed):
    q = np.random.default_rng(seed).normal(size=4)
    w, x, y, z = q / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def bowl(turn=np.eye(3)):
    v, f = thin_bowl(rings=5, segments=16)
    return TargetMesh.from_arrays(v @ turn.T, f, name="bowl")


def as_rows(c, decimals=9):
    """The candidates as a sorted set of rows (position, direction, up): order-free comparison."""
    rows = np.round(np.hstack([c.position, c.direction, c.up]), decimals)
    return rows[np.lexsort(rows.T[::-1])]


def test_each_position_gets_the_sensors_rolls_as_quarter_turns():
    sensor = preset("desktop-triangulation")
    c = generate("normal-offset", bowl(), sensor, 101, seed=0)
    rolls = ROLLS["triangulation"]
    assert rolls == 4 and len(c) == 101          # 26 positions, the last one's rolls cut to the count
    pos, d, up = c.position[:100].reshape(25, 4, 3), c.direction[:100].reshape(25, 4, 3), c.up[:100].reshape(25, 4, 3)
    assert np.ptp(pos, axis=1).max() == 0 and np.ptp(d, axis=1).max() == 0
    np.testing.assert_allclose(np.einsum("pkj,pkj->pk", up, d), 0, atol=1e-12)
    # Consecutive rolls a quarter turn apart about the viewing axis.
    turn = np.einsum("pkj,pkj->pk", np.cross(up[:, :-1], up[:, 1:]), d[:, :-1])
    np.testing.assert_allclose(turn, 1.0, atol=1e-12)


def test_footprint_tangent_follows_a_cylinders_axis():
    # Samples on a long thin strip along x: the footprint's long axis is x, whatever the normal.
    rng = np.random.default_rng(3)
    pts = np.column_stack([rng.uniform(-1, 1, 400), rng.uniform(-0.05, 0.05, 400), np.zeros(400)])
    normals = np.tile([0.0, 0.0, 1.0], (400, 1))
    normal, tangent = footprint_frames(pts, normals, np.ones(400), radius=0.5)
    np.testing.assert_allclose(normal, normals, atol=1e-12)
    assert np.abs(tangent[:, 0]).min() > 0.95


def blocks(turn=np.eye(3)):
    """Three boxes, lopsided along every axis: its principal frame is well defined."""
    v, f = merge(box((0, 0, 0), (0.3, 0.1, 0.05)), box((0, 0, 0.05), (0.1, 0.1, 0.15)),
                 box((0.2, 0.1, 0), (0.3, 0.16, 0.05)))
    return TargetMesh.from_arrays(v @ turn.T, f, name="blocks")


@pytest.mark.parametrize("seed", [1, 2])
@pytest.mark.parametrize("method, shape", [("normal-offset", bowl), ("view-sphere", blocks)])
def test_a_turned_object_gets_the_turned_candidates(seed, method, shape):
    sensor = preset("desktop-triangulation")
    turn = rotation(seed)
    upright = generate(method, shape(), sensor, 200, seed=0)
    turned = generate(method, shape(turn), sensor, 200, seed=0)
    expected = type(upright)(upright.position @ turn.T, upright.direction @ turn.T, upright.up @ turn.T,
                             upright.method, upright.standoff)
    np.testing.assert_allclose(as_rows(turned, 6), as_rows(expected, 6), atol=2e-6)


def plan(mesh, backend="embree", **kw):
    settings = pipeline.PlanSettings(sensor=preset("desktop-triangulation"), samples=200, candidates=200,
                                     solver="registration-greedy", **kw)
    return pipeline.plan_scan(mesh, settings, make_caster(backend, mesh.vertices, mesh.faces))


def covered_share(result):
    c = result.document["coverage"]
    return c["area_fraction_covered"] / c["area_fraction_coverable"]


@needs_embree
def test_thin_bowl_needs_connecting_views_and_gets_them():
    without = plan(bowl(), connect_candidates=False)
    assert not without.cover.target_met and covered_share(without) < 0.6
    assert "registration graph has" in without.cover.message
    assert "connecting" not in without.document["diagnostics"]

    result = plan(bowl())
    doc, report = result.document, result.document["diagnostics"]["connecting"]
    assert result.cover.target_met and covered_share(result) == 1.0 and doc["registration"]["connected"]
    assert report["added"] > 0 and report["reach_after"] == 1.0 and report["reach_before"] < 0.6
    # The connecting views are the last candidates, counted in the plan, and the matrix has their columns.
    assert doc["candidates"]["count"] == 200 + report["added"] == len(result.candidates) == result.matrix.n_cols
    assert doc["candidates"]["connecting"] == report["added"]
    np.testing.assert_array_equal(result.candidates.position[:200], without.candidates.position)
    # None of them raised the normalizer: every registration the plan relies on is the contract's.
    assert registration.normalizer(result.matrix) == registration.normalizer(without.matrix)
    assert any(v["candidate"] >= 200 for v in doc["views"])
    # The plan's graph, recomputed from the matrix, is connected.
    views = [v["candidate"] for v in doc["views"]]
    sigma = registration.sigma_matrix(result.matrix, views)
    assert registration.is_connected(len(views), registration.registration_edges(sigma, 0.2))


@needs_embree
def test_the_bowl_plans_alike_whichever_way_it_lies():
    upright = plan(bowl())
    for seed in (1, 2, 3):
        turned = plan(bowl(rotation(seed)))
        assert covered_share(turned) >= 0.98 * covered_share(upright)
        assert abs(len(turned.cover.selected) - len(upright.cover.selected)) <= 0.15 * len(upright.cover.selected)


def test_connecting_views_with_numpy_alone():
    # Without Embree the same: the numpy caster on a coarser bowl.
    result = plan(TargetMesh.from_arrays(*thin_bowl(rings=4, segments=12)), backend="numpy")
    assert result.document["diagnostics"]["connecting"]["added"] > 0
    assert result.cover.target_met and result.document["registration"]["connected"]


def test_connecting_is_skipped_when_every_pair_registers():
    result = plan(bowl(), backend="numpy", registration_threshold=0.0)
    assert "connecting" not in result.document["diagnostics"]
    assert result.document["candidates"]["connecting"] == 0


def test_hstack_keeps_columns_and_counts():
    from core.sparse import SparseBoolMatrix, hstack
    a = SparseBoolMatrix.from_dense(np.array([[1, 0], [1, 1], [0, 0]], bool))
    b = SparseBoolMatrix.from_dense(np.array([[0], [0], [1]], bool))
    m = hstack(a, b)
    np.testing.assert_array_equal(m.to_dense(), np.array([[1, 0, 0], [1, 1, 0], [0, 0, 1]], bool))
    assert m.stats["pairs_measurable"] == 4 and m.stats["candidates"] == 3
    # Work adds up, also work only a later part did; how the run was cut is the first part's.
    a.stats.update(rays_cast=5, workers=2, view_cells=8, samples=3)
    b.stats.update(rays_cast=2, workers=2, view_cells=8, samples=3, sub_probes_cast=7)
    m = hstack(a, b)
    assert (m.stats["rays_cast"], m.stats["sub_probes_cast"]) == (7, 7)
    assert (m.stats["workers"], m.stats["view_cells"], m.stats["samples"]) == (2, 8, 3)
