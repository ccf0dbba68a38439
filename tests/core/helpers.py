"""Small hand-built geometry shared by the core tests."""

import numpy as np

from core.candidates import Candidates
from core.mesh import TargetMesh
from core.sampling import SurfaceSamples


def quad(centre, normal, size):
    """Two triangles of a square of side `size` centred at `centre`, facing `normal`."""
    n = np.asarray(normal, float) / np.linalg.norm(normal)
    ref = np.array([1.0, 0, 0]) if abs(n[0]) < 0.9 else np.array([0, 1.0, 0])
    e1 = np.cross(n, ref)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    c = np.asarray(centre, float)
    h = size / 2
    v = np.array([c - h * e1 - h * e2, c + h * e1 - h * e2, c + h * e1 + h * e2, c - h * e1 + h * e2])
    f = np.array([[0, 1, 2], [0, 2, 3]])
    # orient so the face normal is n
    if np.dot(np.cross(v[1] - v[0], v[2] - v[0]), n) < 0:
        f = f[:, ::-1]
    return v, f


def merge(*parts):
    verts, faces, off = [], [], 0
    for v, f in parts:
        verts.append(v)
        faces.append(f + off)
        off += len(v)
    return np.concatenate(verts), np.concatenate(faces)


def box(lo, hi, inward=False):
    """Closed axis-aligned box (12 triangles), normals outward unless `inward`."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    v = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    f = np.array([t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))])
    tri = v[f]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    outward = np.einsum("ij,ij->i", n, tri.mean(axis=1) - (lo + hi) / 2) > 0
    flip = outward == inward
    f[flip] = f[flip][:, ::-1]
    return v, f


def one_sample(point, normal, weight=1.0):
    n = np.asarray(normal, float)
    return SurfaceSamples(np.array([point], float), np.array([n / np.linalg.norm(n)]), np.array([weight]),
                          np.array([0]))


def views(positions, directions, ups):
    return Candidates(np.array(positions, float), np.array(directions, float), np.array(ups, float),
                      "hand", 0.0)


def mesh_of(parts, name="test"):
    v, f = parts
    return TargetMesh.from_arrays(v, f, name=name)


def hemisphere(radius, rings, segments, outward=True):
    """The lower half (z <= 0) of a sphere about the origin, open at z = 0: (vertices, faces).

    Vertices: the pole, then `rings` rings of `segments` vertices, the last on z = 0. Faces face away from
    the centre when `outward`, towards it otherwise.
    """
    polar = np.linspace(0.0, np.pi / 2, rings + 1)[1:]              # from the pole (-z) to the equator
    azimuth = np.linspace(0.0, 2 * np.pi, segments, endpoint=False)
    s, a = np.meshgrid(np.sin(polar), azimuth, indexing="ij")
    c = np.repeat(-np.cos(polar)[:, None], segments, axis=1)
    ring = radius * np.stack([s * np.cos(a), s * np.sin(a), c], axis=-1).reshape(-1, 3)
    v = np.concatenate([[[0.0, 0.0, -radius]], ring])
    idx = 1 + np.arange(rings * segments).reshape(rings, segments)
    nxt = np.roll(idx, -1, axis=1)
    fan = np.column_stack([np.zeros(segments, int), nxt[0], idx[0]])
    quads = [(idx[i, j], nxt[i, j], nxt[i + 1, j], idx[i + 1, j]) for i in range(rings - 1) for j in range(segments)]
    f = np.concatenate([fan, np.array([t for q0, q1, q2, q3 in quads for t in ((q0, q2, q1), (q0, q3, q2))])])
    tri = v[f]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    away = np.einsum("ij,ij->i", n, tri.mean(axis=1)) > 0
    flip = away != outward
    f[flip] = f[flip][:, ::-1]
    return v, f


def thin_bowl(radius=0.08, wall=0.004, rings=8, segments=24):
    """A closed thin-walled bowl (a hemispherical shell open at the top, with its rim): (vertices, faces).

    Views of its inside and of its outside share no surface but the thin rim, the case where the
    candidates' registration graph falls apart into an inside and an outside.
    """
    vo, fo = hemisphere(radius, rings, segments, outward=True)
    vi, fi = hemisphere(radius - wall, rings, segments, outward=False)
    v, f = merge((vo, fo), (vi, fi))
    # The rim: the outer and inner last rings joined by an annulus facing up (+z).
    outer = 1 + (rings - 1) * segments + np.arange(segments)
    inner = len(vo) + outer
    rim = []
    for j in range(segments):
        k = (j + 1) % segments
        rim += [(outer[j], outer[k], inner[k]), (outer[j], inner[k], inner[j])]
    rim = np.array(rim)
    tri = v[rim]
    up = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])[:, 2] > 0
    rim[~up] = rim[~up][:, ::-1]
    return v, np.concatenate([f, rim])
