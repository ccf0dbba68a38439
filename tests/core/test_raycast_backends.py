"""Every ray-cast backend core provides (numpy always, Embree where installed) against the reference caster."""

import numpy as np
import pytest

from core.raycast import make_caster, segments_free
from helpers import box, merge, quad
from optional_packages import CORE_BACKENDS, HAVE_EMBREE
from reference import moller_trumbore_first_hit


def scene():
    return merge(box((0, 0, 0), (1, 0.8, 0.6)), quad((0.5, 0.4, 1.5), (0, 0, -1), 0.5))


@pytest.mark.parametrize("backend", CORE_BACKENDS)
def test_first_hit_matches_the_reference(backend):
    v, f = scene()
    rng = np.random.default_rng(1)
    origins = rng.uniform(-2.0, 3.0, size=(500, 3))
    targets = rng.uniform([0.05, 0.05, 0.05], [0.95, 0.75, 1.6], size=(500, 3))
    dirs = (targets - origins) / np.linalg.norm(targets - origins, axis=1)[:, None]
    expected = moller_trumbore_first_hit(v, f)(origins, dirs)
    caster = make_caster(backend, v, f)
    assert caster.name == backend
    dist, face = caster.first_hit(origins, dirs, np.inf)
    assert np.isfinite(expected).sum() > 300
    np.testing.assert_array_equal(np.isfinite(dist), np.isfinite(expected))
    np.testing.assert_array_equal(face >= 0, np.isfinite(expected))
    hit = np.isfinite(expected)
    np.testing.assert_allclose(dist[hit], expected[hit], atol=1e-5)
    # A limit shorter than the first hit reports no hit.
    short, face = caster.first_hit(origins[hit], dirs[hit], 0.5 * expected[hit])
    assert np.isinf(short).all() and (face == -1).all()
    # Segments to points just in front of the first hit are free, to points behind it are not.
    before = origins[hit] + (expected[hit] - 0.01)[:, None] * dirs[hit]
    behind = origins[hit] + (expected[hit] + 0.01)[:, None] * dirs[hit]
    assert segments_free(caster, origins[hit], before, 1e-4).all()
    assert not segments_free(caster, origins[hit], behind, 1e-4).any()


def test_auto_takes_embree_when_installed():
    v, f = scene()
    assert make_caster("auto", v, f).name == ("embree" if HAVE_EMBREE else "numpy")


@pytest.mark.parametrize("backend", CORE_BACKENDS)
def test_blocked_matches_the_reference_across_chunks(backend, monkeypatch):
    """`raycast.blocked` (Embree's own bounded query, split over threads) against the reference's first hits,
    on a scene far from the origin so that the float32 scene's move and scale matter."""
    import core.raycast as raycast
    monkeypatch.setattr(raycast, "EMBREE_CHUNK", 97)  # many chunks, an uneven last one
    v, f = scene()
    v = v * 3.0 + np.array([1000.0, -2000.0, 50.0])
    rng = np.random.default_rng(2)
    origins = rng.uniform([990, -2010, 40], [1010, -1990, 60], size=(2000, 3))
    targets = rng.uniform([1000.2, -1999.8, 50.2], [1002.8, -1997.7, 54.8], size=(2000, 3))
    length = np.linalg.norm(targets - origins, axis=1)
    dirs = (targets - origins) / length[:, None]
    expected = moller_trumbore_first_hit(v, f)(origins, dirs)
    limit = rng.uniform(0.2, 1.2, size=2000) * length
    far_from_limit = np.abs(expected - limit) > 1e-6
    want = expected < limit
    assert 300 < want.sum() < 1700
    got = raycast.blocked(make_caster(backend, v, f), origins, dirs, limit)
    assert got.dtype == bool and got.shape == (2000,)
    np.testing.assert_array_equal(got[far_from_limit], want[far_from_limit])
    assert len(raycast.blocked(make_caster(backend, v, f), origins[:0], dirs[:0], limit[:0])) == 0
