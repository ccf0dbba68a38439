"""core/rough.py: the rough model's settings and their refusals, the weld, the noise along the vertex normals,
and the plan's `target.rough` block as the reader and the schema take it."""

import copy
import json
import os

import numpy as np
import pytest

from core.errors import PlanFormatError, PlanInputError
from core.mesh import TargetMesh
from core.pipeline import PlanSettings, plan_scan
from core.plan import validate_document
from core.raycast import NumpyRayCaster
from core.rough import RoughModel, block, parse_faces, surface_noise, vertex_normals, weld
from core.sensors import preset
from helpers import box


def sphere(n=24):
    """A UV sphere of radius 0.1 with duplicated seam vertices (as a mesh with split UVs has): vertices, faces."""
    u, v = np.meshgrid(np.linspace(0, 2 * np.pi, n + 1), np.linspace(0.1, np.pi - 0.1, n), indexing="ij")
    pts = 0.1 * np.stack([np.sin(v) * np.cos(u), np.sin(v) * np.sin(u), np.cos(v)], axis=-1).reshape(-1, 3)
    faces = []
    for i in range(n):
        for j in range(n - 1):
            a, b, c, d = i * n + j, (i + 1) * n + j, (i + 1) * n + j + 1, i * n + j + 1
            faces += [(a, b, c), (a, c, d)]
    return pts, np.array(faces)


@pytest.mark.parametrize("rough, message", [
    (RoughModel(faces=0), "rough faces must be a whole number >= 1, got 0"),
    (RoughModel(faces=-4), "rough faces must be a whole number >= 1, got -4"),
    (RoughModel(faces=2.5), "rough faces must be a whole number >= 1, got 2.5"),
    (RoughModel(faces=True), "rough faces must be a whole number >= 1, got True"),
    (RoughModel(noise=-1e-3), "rough noise must be a finite number >= 0 (metres), got -0.001"),
    (RoughModel(noise=float("nan")), "rough noise must be a finite number >= 0 (metres), got nan"),
    (RoughModel(noise=float("inf")), "rough noise must be a finite number >= 0 (metres), got inf"),
    (RoughModel(noise=1e-3, seed=-1), "seed must be a whole number >= 0, got -1"),
])
def test_bad_settings_are_refused_naming_the_option(rough, message):
    with pytest.raises(PlanInputError) as err:
        rough.validated()
    assert str(err.value) == message


def test_good_settings_and_the_face_count_check():
    r = RoughModel(faces=500.0, noise=0, seed=3).validated()
    assert r == RoughModel(500, 0.0, 3) and r.active and not RoughModel().validated().active
    r.check_target(500)
    with pytest.raises(PlanInputError, match="--rough-faces 500 is more than the target's 499 faces"):
        r.check_target(499, "--rough-faces")
    assert parse_faces(" 12 ") == 12
    for text in ("0", "-1", "1.5", "x", ""):
        with pytest.raises(PlanInputError, match=f"--rough-faces must be a whole number >= 1, got {text}"):
            parse_faces(text)


def test_weld_joins_a_seam_and_keeps_the_order():
    v, f = sphere()
    wv, wf, kept = weld(v, f)
    assert len(wv) < len(v) and len(kept) == len(f)          # the seam's duplicates are one vertex now
    assert np.allclose(wv[wf], v[f], rtol=0, atol=1e-12)      # the same triangles
    first = np.unique(wf.ravel(), return_index=True)[1]
    assert np.all(np.diff(np.sort(first)) > 0)


def test_noise_moves_each_vertex_along_its_normal_reproducibly():
    v, f = weld(*sphere(48))[:2]
    normals = vertex_normals(v, f)
    radial = v / np.linalg.norm(v, axis=1)[:, None]
    assert np.abs(np.einsum("ij,ij->i", normals, radial)).min() > 0.99       # a sphere's normals are radial
    moved, offset = surface_noise(v, f, 0.002, seed=7)
    again, _ = surface_noise(v, f, 0.002, seed=7)
    other, _ = surface_noise(v, f, 0.002, seed=8)
    assert np.array_equal(moved, again) and not np.allclose(moved, other)
    assert np.allclose(moved - v, offset[:, None] * normals)
    assert np.std(offset) == pytest.approx(0.002, rel=0.1) and abs(np.mean(offset)) < 0.0004
    assert np.array_equal(surface_noise(v, f, 0.0, seed=7)[0], v)


@pytest.fixture(scope="module")
def plan_with_rough():
    mesh = TargetMesh.from_arrays(*box((-0.05, -0.05, 0.0), (0.05, 0.05, 0.06)), name="block")
    doc = plan_scan(mesh, PlanSettings(sensor=preset("desktop-triangulation"), samples=200, candidates=100),
                    NumpyRayCaster(mesh.vertices, mesh.faces)).document
    doc["target"]["rough"] = block(RoughModel(10, 0.001, 0), 12, 10, "blender-decimate-collapse")
    return json.loads(json.dumps(doc))


def test_the_rough_block_is_read_and_checked_like_the_schema(plan_with_rough):
    jsonschema = pytest.importorskip("jsonschema")
    path = os.path.join(os.path.dirname(__file__), "..", "..", "schema", "view-plan-1.json")
    with open(path, encoding="utf-8") as fh:
        schema = jsonschema.Draft202012Validator(json.load(fh))
    assert validate_document(copy.deepcopy(plan_with_rough)) and schema.is_valid(plan_with_rough)
    for key, value, message in [("faces_requested", 0, "target.rough.faces_requested: must be >= 1, got 0"),
                                ("noise", -1.0, "target.rough.noise: must be >= 0, got -1.0"),
                                ("faces", "ten", "target.rough.faces: must be a whole number, got \"ten\""),
                                ("faces", None, "target.rough.faces: must be a whole number, got null")]:
        doc = copy.deepcopy(plan_with_rough)
        doc["target"]["rough"][key] = value
        assert not schema.is_valid(doc)
        with pytest.raises(PlanFormatError, match=message.replace("(", r"\(")):
            validate_document(doc)
    doc = copy.deepcopy(plan_with_rough)
    doc["target"]["rough"]["faces_requested"] = None                 # noise only
    assert validate_document(doc) and schema.is_valid(doc)
    del doc["target"]["rough"]["noise"]
    assert not schema.is_valid(doc)
    with pytest.raises(PlanFormatError, match="missing the key 'target.rough.noise'"):
        validate_document(doc)
