"""Whole (position, patch) blocks proven hidden behind one planar occluder, found by one probe ray.

In a floor of rooms most (scanner, patch) pairs that pass the cheap tests lie
behind a wall, and each of their samples used to cost a visibility ray that
then hit the wall (10.3 M rays for 2.9 M measurable pairs at 10,000 x 1,500).
Here one probe ray per (position, patch) block, from the position to the
patch's centre, finds what is in between; when it hits a planar region (the
coplanar triangles joined to the one hit by shared edges: a wall's face around
its doorway, a table top; edges cut where a T-junction meets them, so a wall
modelled as rectangles around its openings is still one region) that the
whole shaft crosses, no sample of the patch
is visible from anywhere in the cell and the block is dropped before its
samples are expanded. The proof is exact and geometric (Low & Lastra's "total
occlusion", without their probabilistic estimate: the probe only proposes the
occluder):

- the cell's sphere (the position, grown by the baseline for a triangulation
  camera) lies strictly on one side of the region's plane, and the patch's
  bounding sphere more than epsilon on the other, so every segment crosses the
  plane, and not within epsilon of its sample;
- where the probe crosses the plane, inside the region, no boundary edge of the
  region comes within r(l) / cos(theta) of the crossing, r(l) the largest
  radius of the cell-to-patch shaft at that point of the axis (its hull lies
  within the linear radius from the cell's radius to the patch's, widened by
  their sum over the axis length), theta the angle between the axis and the
  normal: the disc the shaft cuts from the plane holds a point of the region
  and meets none of its boundary, so it lies inside, and every segment of the
  shaft crosses the plane there.

Cost: one probe ray per distinct (position, patch) block that passes the
patch culling (and per octant of a block whose probe was blocked without a
proof and that kept no disc: `BlockProofs`), and per probe its region's distance to the boundary:
read from the region's raster of that distance where the answer is clear by
more than half a cell (`region_fits`), else measured to every boundary edge.
Blocks not proven are left to the per-pair rays, so the matrix is the per-pair
definition's, but for the pairs a block's disc proves (`BlockProofs`): where the
probe hit a triangle without a proof (the shaft too wide there, a doorway near),
the disc on its plane around the probe's crossing that lies inside the region
blocks each of the block's segments that crosses the plane inside it, more than
epsilon before its sample; such a pair costs a few multiplications, no ray.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import compiled
from .geometry import point_segment_distance, rounded_down_f32, row_cross, row_norms
from .sparse import run_indices


@dataclass(frozen=True)
class Occluders:
    """The planar region each triangle belongs to: the union of the coplanar triangles joined to it by
    shared edges or parts of edges (a wall's face around its doorway, a floor; a T-junction's triangles
    too), and the region's boundary edges.

    Attributes
    ----------
    normal : (m, 3) float64, offset : (m,) float64, each triangle's plane n . x = offset
    region : (m,) int64, each triangle's region
    edge_start : (r + 1,) int64, each region's run of `edges`
    edges : (e, 2, 3) float64, the regions' boundary edges: the pieces of the triangles' edges that no
        coplanar triangle on the other side shares
    corners : (m, 3, 3) float64, each triangle's vertices (for the probes' discs: is a crossing on its hit)
    tilt : how far apart the planes of one region's triangles may lie within the mesh's box (their keys'
        rounding: normals and offsets within KEY_QUANTUM, of a unit and of the diagonal)
    """

    normal: np.ndarray
    offset: np.ndarray
    region: np.ndarray
    edge_start: np.ndarray
    edges: np.ndarray
    corners: np.ndarray
    tilt: float
    # Rasters of the distance to the boundary, made on a region's first probes (`margin_raster`).
    rasters: dict = field(default_factory=dict, compare=False, repr=False)

    @classmethod
    def of(cls, mesh) -> "Occluders":
        f = mesh.faces
        m = len(f)
        normal = mesh.face_normals
        offset = np.einsum("ij,ij->i", normal, mesh.vertices[f[:, 0]])
        scale = max(float(mesh.diagonal), 1e-300)
        plane = mesh.planes[0]
        members = np.bincount(plane)
        # A triangle alone in its plane is its own region, bounded by its own edges (most of a scanned
        # surface); only the triangles that share a plane with others are cut into pieces and joined.
        shared = np.flatnonzero(members[plane] > 1)
        alone = np.flatnonzero(members[plane] == 1)
        # Lines keyed from the box's corner too (int64 keys wherever the mesh is); the pieces moved back.
        corner = mesh.bbox_min
        edge = _plane_line_edges(mesh.vertices - corner, f[shared], normal[shared], plane[shared], scale)
        a, b, piece_face, e, pc, point_t = _elementary_pieces(edge, KEY_QUANTUM * scale)
        region = _components(m, shared[a], shared[b])
        piece_owner, p0, p1 = _merged_boundary(edge, region[shared], piece_face, e, pc, point_t)
        p0, p1 = p0 + corner, p1 + corner
        tri = mesh.vertices[f[alone]]
        owner = np.concatenate([piece_owner, np.repeat(region[alone], 3)])
        starts = np.concatenate([p0, tri.reshape(-1, 3)])
        ends = np.concatenate([p1, tri[:, [1, 2, 0]].reshape(-1, 3)])
        order = np.argsort(owner, kind="stable")
        edge_start = np.searchsorted(owner[order], np.arange(int(region.max(initial=-1)) + 2))
        # Same keys: offsets within KEY_QUANTUM * scale, normals within sqrt(3) KEY_QUANTUM over a diagonal.
        return cls(normal, offset, region, edge_start, np.stack([starts[order], ends[order]], axis=1),
                   mesh.vertices[f], 3.0 * KEY_QUANTUM * scale)


def plane_groups(mesh):
    """(plane (m,) int64, area (g,) float64): the faces grouped by their plane (normal and offset keyed to
    KEY_QUANTUM; the same orientation), and each group's area."""
    normal = mesh.face_normals
    # Offsets from the box's corner: within a diagonal, so the keys stay far inside int64 wherever the mesh is.
    offset = np.einsum("ij,ij->i", normal, mesh.vertices[mesh.faces[:, 0]] - mesh.bbox_min)
    scale = max(float(mesh.diagonal), 1e-300)
    rows = np.column_stack([np.round(normal / KEY_QUANTUM), np.round(offset / (KEY_QUANTUM * scale))])
    plane = _row_labels(rows.astype(np.int64))[0]
    return plane, np.bincount(plane, weights=mesh.face_areas)


def _row_labels(rows):
    """(label (n,), first (k,)): rows (n, c) int64 labelled 0..k-1 in sorted order of the distinct rows, and
    the first index of each; np.unique(axis=0)'s inverse and index, by a lexsort (several times faster)."""
    n = len(rows)
    if n == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    order = np.lexsort(rows.T[::-1])
    ordered = rows[order]
    fresh = np.ones(n, dtype=bool)
    fresh[1:] = np.any(ordered[1:] != ordered[:-1], axis=1)
    label = np.empty(n, dtype=np.int64)
    label[order] = np.cumsum(fresh) - 1
    return label, order[fresh]


def could_hide(mesh, radius: float) -> float:
    """At least the share of the surface in planar regions of a disc of `radius` in area or more: only there
    can a shaft that wide cross a region inside its boundary (a scanned object's small curved triangles hide
    nothing, and probing them costs rays that prove nothing). From the planes alone (a region lies in one,
    so this is an upper bound), without building the regions."""
    area = mesh.planes[1]
    return float(area[area >= np.pi * radius ** 2].sum()) / max(float(area.sum()), 1e-300)


# Planes and lines are keyed by their parameters rounded to these fractions of the diagonal (and of a unit
# normal or direction): coplanar (collinear) parts of a modelled wall agree far closer; parts that round
# apart are only not joined, which proves less and never wrongly.
KEY_QUANTUM = 1e-9


def _plane_line_edges(vertices, faces, normal, plane, scale):
    """The triangles' 3k edges, each with its own line in its triangle's plane.

    Parameters
    ----------
    faces : (k, 3) int, normal : (k, 3) float, plane : (k,) int, each triangle's plane label

    Returns a dict of (3k,) arrays: ``face`` (0..k-1); ``key``, an int64 label shared by the edges on one
    line in one plane; ``t0 < t1``, the edge's ends as parameters along the line's direction ``u`` (3k, 3);
    ``start`` (3k, 3), the point at t0; ``side``, which side of the line (within the plane) the triangle lies
    on (+1, -1; 0 for a sliver). Zero-length edges are left out.
    """
    k = len(faces)
    ia = np.concatenate([faces[:, 0], faces[:, 1], faces[:, 2]])
    ib = np.concatenate([faces[:, 1], faces[:, 2], faces[:, 0]])
    ic = np.concatenate([faces[:, 2], faces[:, 0], faces[:, 1]])
    face = np.tile(np.arange(k), 3)
    pa, pb = vertices[ia], vertices[ib]
    d = pb - pa
    length = np.linalg.norm(d, axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.nan_to_num(d / length[:, None])
    # One direction per line: its largest component positive.
    flip = np.take_along_axis(u, np.argmax(np.abs(u), axis=1)[:, None], axis=1)[:, 0] < 0
    u[flip] *= -1
    ta, tb = np.einsum("ij,ij->i", pa, u), np.einsum("ij,ij->i", pb, u)
    foot = pa - ta[:, None] * u
    key_rows = np.column_stack([plane[face], np.round(u / KEY_QUANTUM),
                                np.round(foot / (KEY_QUANTUM * scale))]).astype(np.int64)
    if len(key_rows):
        key, first = _row_labels(key_rows)
        # One direction for all the edges of a line, so that a point shared by two of them gets one parameter.
        u = u[first][key]
        ta, tb = np.einsum("ij,ij->i", pa, u), np.einsum("ij,ij->i", pb, u)
    else:
        key = face
    side = np.sign(np.einsum("ij,ij->i", np.cross(u, vertices[ic] - pa), normal[face]))
    # A sliver whose edges key to one line has no side: its edges join nothing and bound its region.
    if len(key):
        label = _row_labels(np.column_stack([face, key]))[0]
        side[np.bincount(label)[label] > 1] = 0
    t0, t1 = np.minimum(ta, tb), np.maximum(ta, tb)
    start = np.where((ta <= tb)[:, None], pa, pb)
    keep = length > 0                     # a sliver's edges (side 0) join nothing and stay its boundary
    return {"face": face[keep], "key": key[keep], "t0": t0[keep], "t1": t1[keep], "u": u[keep],
            "start": start[keep], "side": side[keep]}


def _elementary_pieces(edge, tolerance):
    """The edges on each line of each plane cut at every end of another, so that a T-junction's long edge
    falls into as many pieces as the short edges beside it.

    Returns ``a, b`` (k,): the triangle pairs that share a piece, one either side of it (to be joined); and
    the boundary pieces, those not so shared (covered once, or by two triangles on the same side, or by three
    or more): ``face`` (q,), the triangle whose edge it is, ``e`` (q,) that edge, ``pc`` (q,) the piece's
    number (piece i runs from breakpoint i to i + 1 of its line), and ``point_t``, the breakpoints' parameters.
    """
    key, t0, t1 = edge["key"], edge["t0"], edge["t1"]
    n = len(key)
    # The breakpoints of each line (its edges' ends, sorted, those within `tolerance` of the one before
    # taken as the same) and each end's place among them.
    bk, bt = np.concatenate([key, key]), np.concatenate([t0, t1])
    order = np.lexsort((bt, bk))
    fresh = np.ones(2 * n, dtype=bool)
    fresh[1:] = (bk[order][1:] != bk[order][:-1]) | (np.diff(bt[order]) > tolerance)
    place = np.empty(2 * n, dtype=np.int64)
    place[order] = np.cumsum(fresh) - 1
    point_t = bt[order][fresh]
    first, last = place[:n], place[n:]
    # Each edge covers the pieces first .. last - 1 (piece i runs from breakpoint i to i + 1 of its line).
    count = last - first
    owner = np.repeat(np.arange(n), count)
    piece = run_indices(first, count)
    order = np.argsort(piece, kind="stable")
    owner, piece = owner[order], piece[order]
    starts = np.flatnonzero(np.r_[True, piece[1:] != piece[:-1]]) if len(piece) else np.zeros(0, dtype=np.int64)
    runs = np.diff(np.r_[starts, len(piece)])
    pair = starts[runs == 2]
    ea, eb = owner[pair], owner[pair + 1]
    opposite = (edge["side"][ea] * edge["side"][eb] < 0) & (edge["face"][ea] != edge["face"][eb])
    shared = np.zeros(len(piece), dtype=bool)
    shared[pair[opposite]] = shared[pair[opposite] + 1] = True
    e, pc = owner[~shared], piece[~shared]
    return edge["face"][ea[opposite]], edge["face"][eb[opposite]], edge["face"][e], e, pc, point_t


def _merged_boundary(edge, region_of_face, face, e, pc, point_t):
    """The boundary pieces of each region joined where they continue each other on one line (a wall's outline
    cut at every T-junction becomes its few sides again): (owner region (q,), p0 (q, 3), p1 (q, 3)), sorted by
    region. The same points, far fewer segments for `region_margin`."""
    owner = region_of_face[face]
    order = np.lexsort((pc, owner))
    owner, e, pc = owner[order], e[order], pc[order]
    # A run continues while the region is the same and the next piece is this one or the next on its line.
    # (Pieces are numbered along each line, and consecutive numbers on one line are adjacent: the line's key
    # is part of the numbering, since breakpoints were sorted by key first.)
    same_line = np.r_[False, edge["key"][e[1:]] == edge["key"][e[:-1]]]
    step = np.r_[0, np.diff(pc)]
    fresh = ~(same_line & (owner == np.r_[-1, owner[:-1]]) & (step <= 1))
    first = np.flatnonzero(fresh)
    last = np.r_[first[1:], len(pc)] - 1
    e0, e1 = e[first], e[last]
    u, start, base = edge["u"][e0], edge["start"][e0], edge["t0"][e0]
    p0 = start + (point_t[pc[first]] - base)[:, None] * u
    u1, start1, base1 = edge["u"][e1], edge["start"][e1], edge["t0"][e1]
    p1 = start1 + (point_t[pc[last] + 1] - base1)[:, None] * u1
    return owner[first], p0, p1


def _components(n, a, b):
    """(n,) int64 component labels 0.. of the graph on n nodes with edges a-b (label propagation)."""
    label = np.arange(n)
    while True:
        low = np.minimum(label[a], label[b])
        changed = False
        for side in (a, b):
            before = label.copy()
            np.minimum.at(label, side, low)
            changed |= bool((label != before).any())
        label = label[label]                         # jump to the root's label
        if not changed:
            break
    return np.unique(label, return_inverse=True)[1].reshape(-1)


def disc_centres(origin, target, normal, offset):
    """((k, 3), (k,) bool): where each axis from origin (k, 3) towards target (k, 3) crosses the plane
    normal . x = offset (normal (k, 3) unit, offset (k,)), in float64 from the plane, and whether it does
    (the axis not parallel to it)."""
    axis = target - origin
    unit = axis / row_norms(axis)[:, None]
    towards = np.einsum("ij,ij->i", normal, unit)
    ok = towards != 0
    with np.errstate(divide="ignore", invalid="ignore"):
        t = -(np.einsum("ij,ij->i", normal, origin) - offset) / towards
    return origin + np.where(ok, t, 0.0)[:, None] * unit, ok


def on_triangle(corners, normal, x, margin):
    """(n,) bool: x (n, 3), on the planes of triangles `corners` (n, 3, 3) with unit normals `normal` (n, 3)
    ((b - a) x (c - a) over its length), lies inside its triangle by at least `margin` from each edge's line."""
    out = np.ones(len(x), dtype=bool)
    for i in range(3):
        a, b = corners[:, i], corners[:, (i + 1) % 3]
        edge = b - a
        # The signed distance from x to the edge's line, in the plane: positive on the triangle's side.
        side = np.einsum("ij,ij->i", row_cross(edge, x - a), normal) / row_norms(edge)
        out &= side >= margin
    return out


def region_margin(occluders: Occluders, x, face, chunk: int = 1_000_000, kernels: bool = False):
    """(n,) the distance from points x (n, 3), each on its triangle `face` (n,), to the nearest boundary edge
    of that triangle's region (inf for a region without one: a closed plane). In chunks of about `chunk`
    (point, edge) entries; O(n + entries). `kernels`: by core/kernels.py's region_margins (the same answers)."""
    region = occluders.region[face]
    if kernels:
        out = np.empty(len(x))
        compiled.kernels().region_margins(np.ascontiguousarray(x, dtype=np.float64), region, occluders.edge_start,
                                          occluders.edges, out)
        return out
    lo, hi = occluders.edge_start[region], occluders.edge_start[region + 1]
    count = hi - lo
    total = np.cumsum(count)
    out = np.full(len(x), np.inf)
    i = 0
    while i < len(x):
        done = int(total[i - 1]) if i else 0
        j = max(i + 1, int(np.searchsorted(total, done + chunk, side="right")))
        c = count[i:j]
        if c.sum():
            first = np.cumsum(c) - c
            owner = np.repeat(np.arange(i, j), c)
            edge = np.repeat(lo[i:j], c) + np.arange(int(c.sum())) - np.repeat(first, c)
            e0, e1 = occluders.edges[edge, 0], occluders.edges[edge, 1]
            d = e1 - e0
            dist = point_segment_distance(x[owner] - e0, d)
            some = c > 0                         # the entries of each point are one run: a reduceat per chunk
            part = out[i:j]
            part[some] = np.minimum.reduceat(dist, first[some])
        i = j
    return out


# A region gets a raster of its distance to the boundary (the segments' distances at the cells' centres,
# RASTER_CELLS cells along the longer side of its bounding box) once one call brings it RASTER_MIN_PROBES
# crossings, if it has RASTER_MIN_EDGES boundary segments; at most MAX_RASTERS of them (float32, 9 kB each).
RASTER_MIN_EDGES = 4
RASTER_MIN_PROBES = 64
RASTER_CELLS = 48
MAX_RASTERS = 4096


def margin_raster(occluders: Occluders, region: int, face: int):
    """(origin (3,), axes (2, 3), corner (2,), cell, distances (gu, gv)) of a region: the distance from each
    cell centre of a grid over the region's plane to the region's nearest boundary segment. Made once per
    region, on its first probes."""
    cached = occluders.rasters.get(region)
    if cached is not None:
        return cached
    edges = occluders.edges[occluders.edge_start[region]:occluders.edge_start[region + 1]]
    n = occluders.normal[face]
    e1 = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    axes = np.stack([e1, np.cross(n, e1)])
    origin = edges[0, 0]
    uv = (edges.reshape(-1, 3) - origin) @ axes.T                # the boundary encloses the region
    corner, far = uv.min(axis=0), uv.max(axis=0)
    cell = max(float((far - corner).max()) / RASTER_CELLS, 1e-12)
    shape = np.maximum(np.ceil((far - corner) / cell).astype(int), 1)
    gu, gv = np.meshgrid((np.arange(shape[0]) + 0.5) * cell + corner[0],
                         (np.arange(shape[1]) + 0.5) * cell + corner[1], indexing="ij")
    centres = origin + gu.reshape(-1, 1) * axes[0] + gv.reshape(-1, 1) * axes[1]
    distances = _segment_distances(centres, edges).reshape(shape).astype(np.float32)
    occluders.rasters[region] = out = (origin, axes, corner, cell, distances)
    return out


def _segment_distances(points, edges, chunk: int = 1_000_000):
    """(n,) the distance from each point (n, 3) to the nearest of `edges` (e, 2, 3), in chunks of points."""
    out = np.empty(len(points))
    d = edges[:, 1] - edges[:, 0]
    step = max(1, chunk // max(len(edges), 1))
    for i in range(0, len(points), step):
        out[i:i + step] = point_segment_distance(points[i:i + step, None, :] - edges[None, :, 0], d).min(axis=1)
    return out


def region_fits(occluders: Occluders, x, face, need, kernels: bool = False):
    """(n,) bool: region_margin(x, face) >= need, the region's raster deciding where its bound is clear
    (`kernels`: by core/kernels.py's regions_fit, the same answers).

    A cell's centre c is within half a cell's diagonal of any x in it, and the distance to the boundary
    changes no faster than x moves, so dist(x) >= D(c) - half diagonal (and <= D(c) + half diagonal); only
    the points within that band of `need` are measured against every boundary segment.
    """
    region = occluders.region[face]
    if kernels:
        out = np.empty(len(x), dtype=bool)
        compiled.kernels().regions_fit(np.ascontiguousarray(x, dtype=np.float64), region,
                                       np.ascontiguousarray(need, dtype=np.float64), occluders.edge_start,
                                       occluders.edges, *packed_rasters(occluders, region, face), out)
        return out
    count = occluders.edge_start[region + 1] - occluders.edge_start[region]
    out = np.zeros(len(x), dtype=bool)
    exact = np.ones(len(x), dtype=bool)
    big = np.flatnonzero(count >= RASTER_MIN_EDGES)
    if len(big):
        order = big[np.argsort(region[big], kind="stable")]
        runs = np.flatnonzero(np.r_[True, region[order][1:] != region[order][:-1]])
        for lo, hi in zip(runs, np.r_[runs[1:], len(order)]):
            idx = order[lo:hi]
            r = int(region[idx[0]])
            if r not in occluders.rasters and (hi - lo < RASTER_MIN_PROBES or len(occluders.rasters) >= MAX_RASTERS):
                continue                                  # too few crossings to pay for a raster: exact
            origin, axes, corner, cell, dist = margin_raster(occluders, r, int(face[idx[0]]))
            ij = np.floor(((x[idx] - origin) @ axes.T - corner) / cell).astype(np.int64)
            inside = np.all((ij >= 0) & (ij < np.array(dist.shape)), axis=1)
            idx, ij = idx[inside], ij[inside]
            d = dist[ij[:, 0], ij[:, 1]].astype(np.float64)
            # Half the diagonal, and a little for rounding (the raster's float32 too).
            half = 0.7072 * cell + 1e-6 * np.abs(d)
            sure = d - half >= need[idx]
            never = d + half < need[idx]
            out[idx[sure]] = True
            exact[idx[sure | never]] = False
    todo = np.flatnonzero(exact)
    if len(todo):
        out[todo] = region_margin(occluders, x[todo], face[todo]) >= need[todo]
    return out


def packed_rasters(occluders: Occluders, region, face):
    """region_fits' rasters for crossings in `region` (n,) on triangles `face` (n,), made as region_fits makes
    them, packed as kernels.regions_fit takes them: (raster_of (r,) int64, -1 for none; meta (j, 12) float64;
    shape (j, 2) int64; data_start (j,) int64; data float32)."""
    count = occluders.edge_start[region + 1] - occluders.edge_start[region]
    big = np.flatnonzero(count >= RASTER_MIN_EDGES)
    regions, first, runs = np.unique(region[big], return_index=True, return_counts=True)
    raster_of = np.full(len(occluders.edge_start) - 1, -1, dtype=np.int64)
    meta, shape, data = [], [], []
    for r, f, k in zip(regions.tolist(), face[big[first]].tolist(), runs.tolist()):
        if r not in occluders.rasters and (k < RASTER_MIN_PROBES or len(occluders.rasters) >= MAX_RASTERS):
            continue                                  # too few crossings to pay for a raster: exact
        origin, axes, corner, cell, dist = margin_raster(occluders, r, f)
        raster_of[r] = len(meta)
        meta.append(np.concatenate([origin, axes.reshape(-1), corner, [cell]]))
        shape.append(dist.shape)
        data.append(dist.reshape(-1))
    sizes = np.array([len(d) for d in data], dtype=np.int64)
    return (raster_of, np.array(meta, dtype=np.float64).reshape(-1, 12), np.array(shape, dtype=np.int64).reshape(-1, 2),
            np.cumsum(sizes) - sizes, np.concatenate(data) if data else np.zeros(0, dtype=np.float32))


def _hit_proofs(occluders: Occluders, origin, cell_radius, centre, radius, length, unit, face, eps):
    """(k,) bool: hidden_blocks' proofs for probes that hit `face`, by core/kernels.py (the same answers)."""
    n = len(face)
    crossing, need, which = np.empty((n, 3)), np.empty(n), np.empty(n, dtype=np.int64)
    m = compiled.kernels().probe_crossings(origin, centre, cell_radius, radius, length, unit, face,
                                           occluders.normal, occluders.offset, float(eps), crossing, need, which)
    out = np.zeros(n, dtype=bool)
    out[which[:m]] = region_fits(occluders, crossing[:m], face[which[:m]], need[:m], kernels=True)
    return out


def hidden_blocks(occluders: Occluders, caster, origin, cell_radius, centre, radius, eps, kernels: bool = False):
    """Whether the block from the cell sphere (origin, cell_radius) to the patch sphere (centre, radius) is
    proven hidden behind the polygon its probe ray hits first (see the module docstring).

    Parameters
    ----------
    origin, centre : (n, 3) float64; cell_radius, radius : (n,) float64; eps : the contract's epsilon
    kernels : the tests after the probes in core/compiled.py's kernels (the same answers)

    Returns
    -------
    hidden : (n,) bool
    hit : (n,) int64, the triangle the probe hit before the patch's centre, -1 for none (hidden or not, a hit
        suggests occlusion, which smaller patches or its plane's disc (`BlockProofs`) may prove)
    """
    axis = centre - origin
    length = np.linalg.norm(axis, axis=1)
    out = np.zeros(len(origin), dtype=bool)
    hit_face = np.full(len(origin), -1, dtype=np.int64)
    todo = length > cell_radius + radius
    if not todo.any():
        return out, hit_face
    idx = np.flatnonzero(todo)
    unit = axis[idx] / length[idx, None]
    dist, face = caster.first_hit(origin[idx], unit, length[idx])
    hit = face >= 0
    hit_face[idx[hit]] = face[hit]
    idx, dist, face, unit = idx[hit], dist[hit], face[hit], unit[hit]
    if kernels:
        out[idx] = _hit_proofs(occluders, origin[idx], cell_radius[idx], centre[idx], radius[idx], length[idx],
                               unit, face, eps)
        return out, hit_face
    n, d = occluders.normal[face], occluders.offset[face]
    s1 = np.einsum("ij,ij->i", n, origin[idx]) - d
    s2 = np.einsum("ij,ij->i", n, centre[idx]) - d
    r1, r2 = cell_radius[idx], radius[idx]
    apart = ((s1 > r1) & (s2 < -(r2 + eps))) | ((s1 < -r1) & (s2 > r2 + eps))
    n_dot = np.einsum("ij,ij->i", n, unit)
    cos_t = np.abs(n_dot)
    # Where the axis crosses the hit triangle's plane, in float64 from the plane itself (the caster's hit
    # distance may be float32); between the ends when `apart`.
    with np.errstate(divide="ignore", invalid="ignore"):
        cross_t = np.where(cos_t > 0, -s1 / n_dot, dist)
    along = cross_t / length[idx]                                # the crossing's place on the axis, 0..1
    slack = (r1 + r2) / length[idx]
    lam = np.clip(along + np.where(r2 >= r1, slack, -slack), 0.0, 1.0)
    shaft = (1 - lam) * r1 + lam * r2
    # The boundary distances only where the cheap tests leave a proof possible: they cost the most.
    maybe = np.flatnonzero(apart & (cos_t > 0))
    crossing = origin[idx[maybe]] + cross_t[maybe, None] * unit[maybe]
    # A crossing must lie inside the region by the shaft's radius and a hair more (1% of eps), so that no
    # rounding of the hit or the plane lets a segment pass at the region's very edge.
    need = shaft[maybe] / cos_t[maybe] + 0.01 * eps
    out[idx[maybe]] = region_fits(occluders, crossing, face[maybe], need)
    return out, hit_face


@dataclass(frozen=True)
class SubPatches:
    """The level of the patch tree below the patches (measurability.split_patches).

    Attributes
    ----------
    centre : (k, 3) float64, radius : (k,) float64, size : (k,) int64, the sub-patches' spheres and samples
    of_sample : (s,) int64, each sample's sub-patch
    child_start : (P + 1,) int64, each patch's run of sub-patches
    """

    centre: np.ndarray
    radius: np.ndarray
    size: np.ndarray
    of_sample: np.ndarray
    child_start: np.ndarray


# Probes go on only while the samples behind the blocks they proved hidden are at least PROBE_SAVES per
# probe cast (a probe is one ray, a hidden sample at least one ray saved), judged after PROBE_TRIAL probes.
PROBE_TRIAL = 20_000
PROBE_SAVES = 2
# Blocks are probed only while positions x patches int8 states stay within this, and the octants only while
# positions x octants do.
MAX_BLOCK_STATES = 64_000_000
# The probes' discs (BlockProofs.pairs_behind) are kept only while positions x patches stay within this (a
# triangle and a radius, 8 bytes, each).
MAX_DISC_STATES = 16_000_000


class BlockProofs:
    """Which (position, patch) blocks are proven hidden, the patches split once where that is unknown.

    Low & Lastra's recursion (Figure 4) on the occlusion test: a block whose probe is blocked but that is
    not proven hidden (its shaft is wider than the occluder's face around the probe) has the patch, the
    larger of cell and patch, split into its octants, and each (position, sub-patch) block gets its own probe
    and proof. What is still unknown below that is left to the per-pair rays, never assumed.

    States of a block: 0 not probed, 1 proven hidden, 2 not proven, 3 not proven, sub-patches probed.

    A block whose probe hit a triangle without a proof keeps a disc on that triangle's plane: centred where
    the probe's axis crosses it (`disc_centres`, made again from the block when needed), its radius the
    region's distance to its boundary there less 1% of eps (float32, rounded down), kept only where the centre
    lies on the hit triangle. The disc holds a point of the region and meets none of its boundary, so it lies
    inside the region; a segment of the block that crosses the plane inside it, more than eps before its
    sample, is blocked (`pairs_behind`): the pairs of a patch seen through a doorway whose segments meet the
    wall beside it cost no ray, and such a block is not split.

    Parameters
    ----------
    positions : (c, 3) float64, the cells (a candidate position each); cell_radius : float
    patches : measurability.Patches; sub : SubPatches or None
    """

    def __init__(self, occluders, caster, positions, cell_radius, patches, sub, eps, kernels=False):
        self.occluders, self.caster, self.positions, self.eps = occluders, caster, positions, eps
        self.kernels = kernels
        self.cell_radius, self.patches = cell_radius, patches
        self.state = np.zeros((len(positions), len(patches.start)), dtype=np.int8)
        self.sub = sub if sub is not None and len(positions) * len(sub.size) <= MAX_BLOCK_STATES else None
        self.sub_state = np.zeros((len(positions), len(sub.size)), dtype=np.int8) if self.sub is not None \
            else None
        self.probes = self.blocks_hidden = self.sub_probes = self.sub_blocks_hidden = self.samples_behind = 0
        self.active = True
        # Each block's disc: its triangle (-1: none) and radius.
        fit = len(positions) * len(patches.start) <= MAX_DISC_STATES
        self.disc_face = np.full(self.state.shape, -1, dtype=np.int32) if fit else None
        self.disc_radius = np.zeros(self.state.shape, dtype=np.float32) if fit else None

    def _probe(self, bp, centre, radius):
        return hidden_blocks(self.occluders, self.caster, self.positions[bp], np.full(len(bp), self.cell_radius),
                             centre, radius, self.eps, self.kernels)

    def _keep_discs(self, bp, bq, face):
        """The discs of blocks (bp, bq) (k,) whose probes hit `face` (k,) without a proof."""
        if self.disc_face is None:
            return
        normal = self.occluders.normal[face]
        centre, ok = disc_centres(self.positions[bp], self.patches.centre[bq], normal, self.occluders.offset[face])
        # The hit may be float32, so the crossing is kept only where it lies on the triangle by 1% of eps (a
        # grazing probe's crossing can lie well off its hit, beyond the region's boundary, where the distance
        # to the boundary would prove nothing).
        ok[ok] = on_triangle(self.occluders.corners[face[ok]], normal[ok], centre[ok], 0.01 * self.eps)
        radius = region_margin(self.occluders, centre[ok], face[ok], kernels=self.kernels) - 0.01 * self.eps
        keep = np.flatnonzero(ok)[radius > 0]
        self.disc_face[bp[keep], bq[keep]] = face[keep]
        self.disc_radius[bp[keep], bq[keep]] = rounded_down_f32(radius[radius > 0])

    def pairs_behind(self, pos, q, points):
        """(n,) bool: the segment from position pos[i] to points[i], a sample of patch q[i], crosses the plane of
        its block's disc inside the disc, more than eps before the sample (so it is blocked)."""
        out = np.zeros(len(pos), dtype=bool)
        if self.disc_face is None:
            return out
        if self.kernels:
            compiled.kernels().pairs_behind(
                np.ascontiguousarray(pos, dtype=np.int64), np.ascontiguousarray(q, dtype=np.int64),
                np.ascontiguousarray(points, dtype=np.float64), self.positions, self.patches.centre,
                self.disc_face, self.disc_radius, self.occluders.normal, self.occluders.offset,
                float(self.occluders.tilt), float(self.eps), out)
            return out
        face = self.disc_face[pos, q]
        i = np.flatnonzero(face >= 0)
        if not len(i):
            return out
        face = face[i]
        normal, offset = self.occluders.normal[face], self.occluders.offset[face]
        o, p = self.positions[pos[i]], points[i]
        centre, _ = disc_centres(o, self.patches.centre[q[i]], normal, offset)
        so = np.einsum("ij,ij->i", normal, o) - offset
        sp = np.einsum("ij,ij->i", normal, p) - offset
        # On either side, the sample more than eps (and 1%) from the plane: the crossing lies at least that far
        # before it along the segment, so its hit is not the contract's free one.
        apart = ((so > 0) & (sp < -1.01 * self.eps)) | ((so < 0) & (sp > 1.01 * self.eps))
        with np.errstate(divide="ignore", invalid="ignore"):
            x = o + (so / (so - sp))[:, None] * (p - o)
            # The region's other triangles lie within its tilt of this plane: a segment at a grazing angle
            # meets their planes up to tilt / sin(angle) from x.
            drift = self.occluders.tilt * row_norms(p - o) / np.abs(so - sp)
        out[i] = apart & (row_norms(x - centre) + drift <= self.disc_radius[pos[i], q[i]].astype(np.float64))
        return out

    def hidden(self, pos, q):
        """(n,) bool: block (pos[i], q[i]) proven hidden; probes the blocks not probed yet (and, where a
        probe is blocked without a proof, the block's sub-patches)."""
        if not self.active:
            return self.state[pos, q] == 1
        fresh = self.state[pos, q] == 0
        if fresh.any():
            key = np.unique(pos[fresh] * len(self.patches.start) + q[fresh])
            bp, bq = np.divmod(key, len(self.patches.start))
            hidden, face = self._probe(bp, self.patches.centre[bq], self.patches.radius[bq])
            unproven = (face >= 0) & ~hidden
            self._keep_discs(bp[unproven], bq[unproven], face[unproven])
            # A block with a disc is not split: the disc proves most of its hidden pairs without the octants'
            # probes (floor of rooms 20,000 x 3,000: 3.29 M octant probes -> 267, 21.7 M rays -> 19.9 M).
            split = unproven & (self.sub is not None)
            if self.disc_face is not None:
                split &= self.disc_face[bp, bq] < 0
            self.state[bp, bq] = np.where(hidden, 1, np.where(split, 3, 2))
            self.probes += len(key)
            self.blocks_hidden += int(hidden.sum())
            self.samples_behind += int(self.patches.size[bq[hidden]].sum())
            if split.any():
                self._probe_sub_patches(bp[split], bq[split])
            if self.probes + self.sub_probes >= PROBE_TRIAL and \
                    self.samples_behind < PROBE_SAVES * (self.probes + self.sub_probes):
                self.active = False     # probes that seldom prove anything cost more rays than they save
        return self.state[pos, q] == 1

    def _probe_sub_patches(self, bp, bq):
        lo, hi = self.sub.child_start[bq], self.sub.child_start[bq + 1]
        count = hi - lo
        cp = np.repeat(bp, count)
        cq = run_indices(lo, count)
        hidden, _ = self._probe(cp, self.sub.centre[cq], self.sub.radius[cq])
        self.sub_state[cp, cq] = np.where(hidden, 1, 2)
        self.sub_probes += len(cq)
        self.sub_blocks_hidden += int(hidden.sum())
        self.samples_behind += int(self.sub.size[cq[hidden]].sum())

    def split(self, pos, q):
        """(n,) bool: block (pos[i], q[i]) had its sub-patches probed."""
        return self.state[pos, q] == 3

    def sub_hidden(self, pos, sample):
        """(n,) bool: the sub-patch of `sample` is proven hidden from position `pos` (for pairs whose block
        was split)."""
        return self.sub_state[pos, self.sub.of_sample[sample]] == 1
