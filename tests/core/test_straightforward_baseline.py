"""benchmarks/straightforward.py, the baseline issue 10's speed-ups are measured against: the reference's
matrix, for the triangulation scanner (laser and camera rays) and a terrestrial scanner, on all views and on
a subset of them."""

import os
import sys

import numpy as np
import pytest

from core.candidates import generate
from core.mesh import TargetMesh
from core.raycast import NumpyRayCaster
from core.sampling import sample_surface
from core.sensors import preset
from helpers import box, merge
from reference import moller_trumbore_first_hit, reference_matrix
from test_measurability_reference import two_blocks

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "..", "benchmarks"))
from straightforward import straightforward_matrix  # noqa: E402


@pytest.mark.parametrize("sensor_name, method", [("desktop-triangulation", "normal-offset"),
                                                 ("phase-shift-tls", "tripod-grid")])
def test_straightforward_is_the_reference(sensor_name, method):
    if method == "tripod-grid":
        mesh = TargetMesh.from_arrays(*merge(box((-2, -3, 0), (2, 3, 2.5), inward=True),
                                             box((0.5, 0.5, 0), (1.2, 1.4, 0.8))))
    else:
        mesh = TargetMesh.from_arrays(*two_blocks())
    sensor = preset(sensor_name)
    samples = sample_surface(mesh, 300, seed=1)
    caster = NumpyRayCaster(mesh.vertices, mesh.faces)
    cands = generate(method, mesh, sensor, 40, seed=1, caster=caster)
    expected = reference_matrix(samples.points, samples.normals, cands.position, cands.direction, cands.up,
                                sensor.to_json(), moller_trumbore_first_hit(mesh.vertices, mesh.faces), mesh.epsilon)
    assert expected.sum() > 300
    m = straightforward_matrix(samples, cands, sensor, caster, mesh.epsilon)
    assert (m.to_dense() != expected).sum() == 0
    views = np.array([1, 5, 17])
    part = straightforward_matrix(samples, cands, sensor, caster, mesh.epsilon, views=views)
    np.testing.assert_array_equal(part.to_dense()[:, views], expected[:, views])
    assert part.nnz == expected[:, views].sum()
