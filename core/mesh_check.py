"""What a real mesh holds besides its triangles, found and cleaned before planning.

`check_mesh(vertices, faces)` takes the raw triangles of a target (after its
degenerate faces are dropped) and returns cleaned arrays, a per-face
`two_sided` mask and a `MeshFindings` record for the summary and the plan's
diagnostics. Steps, all vectorised:

1. Weld vertices at the same position (a grid of `WELD_TOLERANCE` x the bounding-box
   diagonal): UV seams, split normals, STL's separate triangles.
2. Drop faces that collapse when welded and repeated faces (same three vertices).
3. Edges: open border edges (one face) and their length, non-manifold edges (three
   or more faces).
4. Pieces: faces connected across manifold edges (exactly two faces).
5. Orientation: within each piece faces are turned to agree across its manifold
   edges (two faces on an edge traverse it in opposite directions); the faces of
   the minority orientation are the ones flipped (on a tie: the orientation with
   the positive volume, else that of the piece's first face).
6. What each piece is. A closed piece (no border) whose signed volume is negative
   faces inwards: an enclosure seen from inside, or an object inside out; that is
   recorded, not flipped (`check_orientation` decides with the sensor). An open piece
   is a *sheet* (both of its sides are surface: a plane, a leaf, a thin shell) or a
   *solid with holes* (only its outside is surface: a scan with holes in its base,
   a part whose open end rests against another). See `classify_pieces` for the rule.

Measured on the test meshes (border loops' vector area / piece area): the bunny's
five scan holes 0.018 (solid); the Utah teapot's body 0.16, spout 0.17, handle 0.06
(solids: the spout's and handle's ends are buried in the body) and lid 0.79, whose
rim lies on the body's opening (closed off: solid), so all four pieces are one-sided,
as the pot is closed; Suzanne's eyes 0.61, their open backs inside the head (solid);
a square 1, a hemisphere shell 0.5 (sheets); the Cornell box's light 1 (a sheet), its
room 0.2 (an open box: one-sided). The rooms of benchmarks/scenes.py, rectangles that
meet at T-junctions, have every border on another face: one-sided, none changes.
Igea (269k faces) takes about 0.25 s.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

import numpy as np

from .errors import PlanInputError
from .geometry import point_triangle_distance
from .registration import connected_roots
from .sparse import run_indices

WELD_TOLERANCE = 2.0 ** -21
"""Vertices in one grid cell of this side times the bounding-box diagonal (4.8e-7: 0.5 um on a 1 m object)
are one; the cell numbers then pack in one 63-bit key."""

SHEET_HOLE_RATIO = 0.25
"""An open piece whose open border loops span at least this share of its area is a sheet (both sides surface):
above the teapot's body (0.16) and spout (0.17), below a hemisphere shell (0.5)."""

SEALED_SHARE = 0.5
"""A border loop with at least this share of its length on other faces (or of its cap's points on or inside
another piece) is closed off: it is no opening."""

SEAL_TOLERANCE = 1e-5
"""A border edge lies on another face when its midpoint is within this times the diagonal of one."""

SMALL_HOLES = 0.05
"""An open piece whose border loops span less than this share of its area is a solid with holes (a scan)
whose normals can be said to point in or out (the bunny: 0.018)."""

FLAT = 1e-4
"""A piece whose |signed volume| is below this times its area^1.5 is flat: it has no inside to face."""


@dataclass(frozen=True)
class InwardPiece:
    """A piece whose normals point into the volume it encloses (signed volume < 0).

    faces : number of faces; volume : signed volume, m^3 (< 0); size : (3,) bounding-box sides, m;
    closed : whether it has no border (else the volume is that with its holes capped);
    objects : names of the objects its faces came from (when the caller gave them).
    """

    faces: int
    volume: float
    size: tuple
    closed: bool
    objects: tuple = ()


@dataclass(frozen=True)
class MeshFindings:
    """What checking a mesh found; every count is of triangles, vertices or edges; lengths in m, areas in m^2."""

    objects: int = 1
    degenerate_faces: int = 0            # dropped before the check: zero area
    vertices_welded: int = 0             # vertices merged into another at the same position
    faces_collapsed: int = 0             # faces that became degenerate once welded, dropped
    duplicate_faces: int = 0             # faces repeating the three vertices of an earlier one, dropped
    faces_flipped: int = 0               # turned to agree with the rest of their piece
    orientation_conflicts: int = 0       # manifold edges still traversed twice the same way (non-orientable)
    border_edges: int = 0                # edges of one face only
    border_length: float = 0.0
    border_loops: int = 0                # connected chains of border edges
    nonmanifold_edges: int = 0           # edges of three or more faces
    pieces: int = 1                      # faces connected across manifold edges
    closed_pieces: int = 0
    sheets: int = 0                      # open pieces planned on both sides
    sheet_faces: int = 0
    sheet_area: float = 0.0              # one side of them
    inward_pieces: int = 0               # pieces whose normals point inwards (enclosures)
    inward_faces: int = 0
    inward_volume: float = 0.0           # their signed volume, m^3 (< 0)
    inward: tuple = field(default=(), repr=False, compare=False)    # InwardPiece each

    def to_json(self) -> dict:
        """Plain ints and floats, for the plan's diagnostics (`inward` as its counts)."""
        return {f.name: getattr(self, f.name) for f in fields(self) if f.name != "inward"}

    def lines(self) -> list:
        """Short phrases for the summary, only for what was found: ['2 objects', '3 flipped faces', ...]."""
        out = []
        if self.objects > 1:
            out.append(f"{self.objects:,} objects")
        if self.degenerate_faces:
            out.append(f"dropped {_n(self.degenerate_faces, 'degenerate face')}")
        if self.vertices_welded:
            out.append(f"welded {_n(self.vertices_welded, 'duplicate vertex', 'duplicate vertices')}")
        if self.faces_collapsed:
            out.append(f"dropped {_n(self.faces_collapsed, 'face')} collapsed by welding")
        if self.duplicate_faces:
            out.append(f"dropped {_n(self.duplicate_faces, 'duplicate face')}")
        if self.faces_flipped:
            out.append(f"turned {_n(self.faces_flipped, 'flipped face')}")
        if self.orientation_conflicts:
            out.append(f"{_n(self.orientation_conflicts, 'edge')} of non-orientable pieces")
        if self.border_edges:
            out.append(f"open border {_length(self.border_length)} in {_n(self.border_loops, 'loop')}")
        if self.nonmanifold_edges:
            out.append(f"{_n(self.nonmanifold_edges, 'non-manifold edge')}")
        if self.pieces > max(self.objects, 1):
            out.append(f"{self.pieces:,} separate pieces")
        if self.sheets:
            out.append(f"{_n(self.sheets, 'sheet')} ({_area(self.sheet_area)}) planned on both sides")
        if self.inward_pieces:
            out.append(f"{_n(self.inward_pieces, 'enclosure')} (normals inward, {self.inward_faces:,} faces) "
                       f"planned from inside")
        return out


def _n(count, one, many=None):
    return f"{count:,} {one if count == 1 else (many or one + 's')}"


def _length(metres):
    return f"{metres:.3g} m" if metres >= 0.01 else f"{1000 * metres:.3g} mm"


def _area(square_metres):
    return f"{square_metres:.3g} m²" if square_metres >= 1e-3 else f"{1e6 * square_metres:.3g} mm²"


@dataclass(frozen=True)
class CheckedMesh:
    """The cleaned triangles and what was found.

    vertices : (n, 3) float64, only those faces use, in their original order
    faces : (m, 3) int64, in their original order (dropped ones left out), flipped ones turned
    two_sided : (m,) bool, faces of sheets
    piece : (m,) int64, the piece of each face
    kept : (m,) int64, the index in the input faces of each face
    findings : MeshFindings
    pieces : Pieces, what each piece is
    """

    vertices: np.ndarray
    faces: np.ndarray
    two_sided: np.ndarray
    piece: np.ndarray
    kept: np.ndarray
    findings: MeshFindings
    pieces: "Pieces"


def check_mesh(vertices, faces, objects: int = 1, face_objects=None, object_names=None,
               label: str = "mesh", degenerate: int = 0) -> CheckedMesh:
    """Weld, drop collapsed and duplicate faces, orient, classify; see the module docstring.

    Parameters
    ----------
    vertices : (n, 3) float64, finite
    faces : (m, 3) int64, indices into `vertices`, every face of non-zero area
    objects : int, how many objects the triangles came from
    face_objects : (m,) int or None, the object of each face (an index into `object_names`)
    object_names : sequence of str or None
    label : str, how messages name the mesh ("mesh 'bunny'")
    degenerate : int, faces of zero area the caller dropped already (for the message, and the findings)

    Raises PlanInputError when every face collapses once vertices are welded.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    kept = np.arange(len(f))
    corners = v[f.ravel()]
    lo, hi = corners.min(axis=0), corners.max(axis=0)
    diagonal = float(np.linalg.norm(hi - lo))
    origin = 0.5 * (lo + hi)
    tol = WELD_TOLERANCE * diagonal

    # 1. weld
    rep, welded = weld_vertices(v, f, tol)
    f = rep[f]
    # 2. collapsed and repeated faces
    collapsed = (f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 2] == f[:, 0])
    n_collapsed = int(collapsed.sum())
    if n_collapsed == len(f):
        before = f"{degenerate} of zero area, {len(f)} " if degenerate else ""
        raise PlanInputError(f"{label}: all {len(f) + degenerate} faces are degenerate ({before}collapsed once "
                             f"vertices closer than {tol:.3g} m are welded)")
    if n_collapsed:
        f, kept = f[~collapsed], kept[~collapsed]
    duplicate = first_of_rows(np.sort(f, axis=1), int(f.max()) + 1) != np.arange(len(f))
    if duplicate.any():
        f, kept = f[~duplicate], kept[~duplicate]
    v, f = compact(v, f)

    # 3. edges
    edges = EdgeTable(f)
    # 4-5. pieces and orientation
    piece, parity = orient_pieces(len(f), edges)
    n_pieces = int(piece.max()) + 1
    tri = v[f]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = 0.5 * np.linalg.norm(cross, axis=1)
    face_volume = np.einsum("ij,ij->i", tri[:, 0] - origin, cross) / 6.0     # det(v0, v1, v2) about the origin
    size = np.bincount(piece, minlength=n_pieces)
    ones = np.bincount(piece, weights=parity, minlength=n_pieces)
    border_of_piece = np.bincount(piece[edges.border_faces], minlength=n_pieces) > 0
    volume0 = np.bincount(piece, weights=(1.0 - 2.0 * parity) * face_volume, minlength=n_pieces)  # parity 0 kept
    keep_ones = (ones > size - ones) | ((2 * ones == size) & ~border_of_piece & (volume0 < 0))
    flip = (parity == 1) != keep_ones[piece]
    if flip.any():
        f[flip] = f[flip][:, [0, 2, 1]]
        face_volume[flip] = -face_volume[flip]
        edges.reverse(flip)
    conflicts = edges.inconsistent()

    # 6. what each piece is
    pieces = classify_pieces(v, f, piece, area, face_volume, edges, origin, diagonal)
    two_sided = pieces.sheet[piece]

    inward = []
    if face_objects is not None:
        face_objects = np.asarray(face_objects)[kept]
    for p in np.flatnonzero(pieces.inward):
        mine = piece == p
        corners = v[f[mine].ravel()]
        names = ()
        if face_objects is not None and object_names is not None:
            names = tuple(object_names[i] for i in np.unique(face_objects[mine]))
        inward.append(InwardPiece(faces=int(mine.sum()), volume=float(pieces.volume[p]),
                                  size=tuple(float(s) for s in corners.max(axis=0) - corners.min(axis=0)),
                                  closed=bool(pieces.closed[p]), objects=names))
    findings = MeshFindings(
        objects=int(objects), degenerate_faces=int(degenerate), vertices_welded=int(welded),
        faces_collapsed=n_collapsed,
        duplicate_faces=int(duplicate.sum()), faces_flipped=int(flip.sum()), orientation_conflicts=int(conflicts),
        border_edges=len(edges.border), border_length=float(edges.length(v, edges.border).sum()),
        border_loops=border_loops(len(v), edges.pairs[edges.border]), nonmanifold_edges=int(edges.nonmanifold.sum()),
        pieces=n_pieces, closed_pieces=int(pieces.closed.sum()), sheets=int(pieces.sheet.sum()),
        sheet_faces=int(two_sided.sum()), sheet_area=float(area[two_sided].sum()),
        inward_pieces=len(inward), inward_faces=sum(p.faces for p in inward),
        inward_volume=float(sum(p.volume for p in inward)), inward=tuple(inward))
    return CheckedMesh(v, f, two_sided, piece, kept, findings, pieces)


def weld_vertices(vertices, faces, tol: float):
    """Merge the vertices faces use that fall in one cubic cell of side `tol` (cells counted from the
    lowest corner of the faces' bounding box).

    Returns
    -------
    rep : (n,) int64, each vertex's representative: the lowest index in its cell among used vertices
    welded : int, used vertices merged into another
    """
    n = len(vertices)
    mask = np.zeros(n, dtype=bool)
    mask[faces.ravel()] = True
    used = np.flatnonzero(mask)
    p = vertices[used]
    q = np.floor((p - p.min(axis=0)) / max(tol, np.finfo(np.float64).tiny)).astype(np.int64)
    first = first_of_rows(q, int(q.max()) + 1)
    rep = np.arange(n, dtype=np.int64)
    rep[used] = used[first]
    return rep, int(np.count_nonzero(first != np.arange(len(used))))


def first_of_rows(rows, bound: int) -> np.ndarray:
    """(k,) int64 for each row of `rows` (k, c) of ints in [0, bound) the index of the first row equal to it."""
    rows = np.asarray(rows, dtype=np.int64)
    k, c = rows.shape
    if k == 0:
        return np.zeros(0, dtype=np.int64)
    if bound ** c < 2 ** 63:
        key = rows[:, 0]
        for j in range(1, c):
            key = key * bound + rows[:, j]
        order = np.argsort(key, kind="stable")
        s = key[order]
        new = np.ones(k, dtype=bool)
        new[1:] = s[1:] != s[:-1]
    else:
        order = np.lexsort(rows.T[::-1])           # stable: equal rows keep their order
        s = rows[order]
        new = np.ones(k, dtype=bool)
        new[1:] = np.any(s[1:] != s[:-1], axis=1)
    run = np.cumsum(new) - 1
    out = np.empty(k, dtype=np.int64)
    out[order] = order[new][run]
    return out


def compact(vertices, faces):
    """Only the vertices `faces` use, in their order, and the faces renumbered: (n', 3), (m, 3) int64."""
    mask = np.zeros(len(vertices), dtype=bool)
    mask[faces.ravel()] = True
    index = np.cumsum(mask) - 1
    return vertices[mask], index[faces]


class EdgeTable:
    """The undirected edges of triangles and the half-edges on each.

    Half-edge h = 3 * face + j runs from faces[face, j] to faces[face, (j + 1) % 3].

    Attributes
    ----------
    pairs : (e, 2) int64, the edges' vertices (low, high)
    start, count : (e,) int64, the edge's half-edges are order[start:start + count]
    order : (3m,) int64, half-edges sorted by edge
    edge_of : (3m,) int64, the edge of each half-edge
    border : (b,) int64, edges of one face; border_faces : (b,) their face
    manifold : (e,) bool, edges of exactly two faces; nonmanifold : (e,) bool, of three or more
    """

    def __init__(self, faces):
        m = len(faces)
        a = faces.ravel()
        b = faces[:, [1, 2, 0]].ravel()
        n = int(faces.max()) + 1
        low, high = np.minimum(a, b), np.maximum(a, b)
        key = low * n + high
        self.order = np.argsort(key)
        sk = key[self.order]
        new = np.ones(3 * m, dtype=bool)
        new[1:] = sk[1:] != sk[:-1]
        self.start = np.flatnonzero(new)
        self.count = np.diff(np.append(self.start, 3 * m))
        self.edge_of = np.empty(3 * m, dtype=np.int64)
        self.edge_of[self.order] = np.cumsum(new) - 1
        first = self.order[self.start]
        self.pairs = np.column_stack([low[first], high[first]])
        self.tail = a.copy()           # half-edge h runs tail[h] -> head[h]
        self.head = b
        self.border = np.flatnonzero(self.count == 1)
        self.border_half = first[self.border]
        self.border_faces = self.border_half // 3
        self.manifold = self.count == 2
        self.nonmanifold = self.count >= 3
        s = self.start[self.manifold]
        self.h1, self.h2 = self.order[s], self.order[s + 1]

    def length(self, vertices, edges) -> np.ndarray:
        p = self.pairs[edges]
        return np.linalg.norm(vertices[p[:, 1]] - vertices[p[:, 0]], axis=1)

    def reverse(self, faces_turned) -> None:
        """Swap the direction of the half-edges of the faces turned ((m,) bool): the table stays that of the
        same edges, whatever order the turned face lists its vertices in."""
        h = np.repeat(np.asarray(faces_turned, dtype=bool), 3)
        self.tail[h], self.head[h] = self.head[h], self.tail[h].copy()

    def inconsistent(self) -> int:
        """How many manifold edges are traversed twice in the same direction."""
        return int(np.count_nonzero(self.tail[self.h1] == self.tail[self.h2]))


def orient_pieces(m: int, edges: EdgeTable):
    """Pieces (faces connected across manifold edges) and each face's orientation relative to its piece.

    A union-find that carries a parity: two faces on a manifold edge that traverse it
    the same way have opposite parity (one of them must turn). On a non-orientable
    piece the parity of the faces closing the odd cycle is whichever was found first.

    Returns
    -------
    piece : (m,) int64, pieces numbered 0.. in the order of their first face
    parity : (m,) int64, 1 for faces that would turn to agree with the piece's first face
    """
    fa, fb = edges.h1 // 3, edges.h2 // 3
    rel = (edges.tail[edges.h1] == edges.tail[edges.h2]).astype(np.int8)
    parent = np.arange(m, dtype=np.int64)
    par = np.zeros(m, dtype=np.int8)            # parity of a face relative to its parent
    slot = np.empty(m, dtype=np.int64)
    while True:
        # compress: every face points at its root (pointer jumping, on the faces not there yet)
        idx = np.flatnonzero(parent[parent] != parent)
        while len(idx):
            up = parent[idx]
            par[idx] ^= par[up]
            parent[idx] = parent[up]
            idx = idx[parent[parent[idx]] != parent[idx]]
        ra, rb = parent[fa], parent[fb]
        differ = ra != rb
        if not differ.any():
            break
        fa, fb, rel, ra, rb = fa[differ], fb[differ], rel[differ], ra[differ], rb[differ]
        child, new = np.maximum(ra, rb), np.minimum(ra, rb)
        # one hook per root, the parity of the hook taken: the edge that wrote its slot
        slot[child] = np.arange(len(child))
        take = np.flatnonzero(slot[child] == np.arange(len(child)))
        parent[child[take]] = new[take]
        par[child[take]] = par[fa[take]] ^ par[fb[take]] ^ rel[take]
    _, piece = np.unique(parent, return_inverse=True)
    return piece.astype(np.int64), par.astype(np.int64)


@dataclass(frozen=True)
class Pieces:
    """Per piece (k,): closed (no border), sheet (open, both sides surface), inward (normals into its volume),
    volume (signed, m^3; open pieces with their holes capped), area (m^2), hole_area (the border loops' vector
    areas, m^2), sealed (share of the border length lying on other faces)."""

    closed: np.ndarray
    sheet: np.ndarray
    inward: np.ndarray
    volume: np.ndarray
    area: np.ndarray
    hole_area: np.ndarray
    sealed: np.ndarray


def classify_pieces(v, f, piece, area, face_volume, edges: EdgeTable, origin, diagonal) -> Pieces:
    """Closed or open, sheet or solid, outward or inward, for each piece.

    The boundary of a piece is its half-edges on edges where it has one face (a
    border edge, or one face of a non-manifold edge); its loops are the connected
    chains of those. Their vector areas |0.5 sum p_i x p_i+1| summed (`hole_area`)
    measure how much of the piece is open. An open piece is a **sheet** when
    - less than SEALED_SHARE of its boundary length lies on other faces (a part
      whose open end rests on the floor or inside another part is not a sheet), and
    - hole_area >= SHEET_HOLE_RATIO x its area (a plane or a disc: 1; a hemisphere
      modelled as one shell: 0.5; the bunny's holes in its base: 0.01).
    The signed volume of an open piece is that with each loop capped by a fan to
    its centroid; a piece is **inward** when it is closed or its holes are small
    (hole_area < SMALL_HOLES x its area) and that volume is negative.
    """
    k = int(piece.max()) + 1
    volume = np.bincount(piece, weights=face_volume, minlength=k)
    piece_area = np.bincount(piece, weights=area, minlength=k)

    # boundary half-edges of each piece: its half-edges on border edges, and on non-manifold edges where it
    # has one face (a fin on an edge of a box: the fin's own boundary, not the box's)
    bh = edges.border_half
    nm = np.flatnonzero(edges.nonmanifold)
    if len(nm):
        halves = edges.order[run_indices(edges.start[nm], edges.count[nm])]
        key = edges.edge_of[halves] * k + piece[halves // 3]
        _, first, times = np.unique(key, return_index=True, return_counts=True)
        bh = np.concatenate([bh, halves[first[times == 1]]])
    bpiece = piece[bh // 3]
    closed = np.bincount(bpiece, minlength=k) == 0
    hole_area = np.zeros(k)
    sealed = np.zeros(k)
    if len(bh):
        a, b = edges.tail[bh], edges.head[bh]
        # loops per piece: nodes are (piece, vertex), so pieces touching at a vertex keep their own loops
        nodes, node = np.unique(np.concatenate([bpiece * len(v) + a, bpiece * len(v) + b]), return_inverse=True)
        loop_root = connected_roots(len(nodes), node[:len(bh)], node[len(bh):])[node[:len(bh)]]
        loops, loop = np.unique(loop_root, return_inverse=True)
        nl = len(loops)
        pa, pb = v[a] - origin, v[b] - origin
        vec = 0.5 * np.cross(pa, pb)
        loop_vec = np.column_stack([np.bincount(loop, weights=vec[:, j], minlength=nl) for j in range(3)])
        loop_piece = np.zeros(nl, dtype=np.int64)
        loop_piece[loop] = bpiece
        hole_area = np.bincount(loop_piece, weights=np.linalg.norm(loop_vec, axis=1), minlength=k)
        # caps: a fan from each loop's centroid, traversing the boundary the other way
        weight = np.linalg.norm(pb - pa, axis=1)
        centroid = np.column_stack([np.bincount(loop, weights=weight * (pa[:, j] + pb[:, j]) / 2, minlength=nl)
                                    for j in range(3)]) / np.maximum(np.bincount(loop, weights=weight,
                                                                                 minlength=nl), 1e-300)[:, None]
        c = centroid[loop]
        cap = np.einsum("ij,ij->i", c, np.cross(pb, pa)) / 6.0
        volume = volume + np.bincount(bpiece, weights=cap, minlength=k)
        # Whether a loop is closed off decides only between sheet and solid: test the loops of the pieces
        # the hole ratio would make sheets.
        candidate = ~closed & (hole_area >= SHEET_HOLE_RATIO * piece_area)
        loop_open = np.ones(nl, dtype=bool)
        if candidate.any():
            loop_open = ~closed_off(v, f, piece, origin, diagonal, bh, bpiece, pa, pb, c, loop, loop_piece,
                                    weight, candidate)
        open_area = np.bincount(loop_piece, weights=np.linalg.norm(loop_vec, axis=1) * loop_open, minlength=k)
        sealed = 1.0 - np.bincount(loop_piece, weights=np.linalg.norm(loop_vec, axis=1) * loop_open,
                                   minlength=k) / np.maximum(hole_area, 1e-300)
    else:
        open_area = hole_area
    sheet = ~closed & (open_area >= SHEET_HOLE_RATIO * piece_area)
    # Inward: the normals point into the volume the piece bounds. Only a closed piece, or one with small holes
    # (a scan's), bounds a volume of its own; a concave open piece (a door's reveal, a corner of two walls)
    # bounds free space with its caps, and a flat one nothing (its capped volume is rounding).
    solid = closed | (hole_area < SMALL_HOLES * piece_area)
    inward = solid & (volume < -FLAT * piece_area ** 1.5)
    return Pieces(closed, sheet, inward, volume, piece_area, hole_area, sealed)


def closed_off(v, f, piece, origin, diagonal, bh, bpiece, pa, pb, c, loop, loop_piece, length, candidate):
    """(l,) bool, for each border loop whether other geometry closes it off (its hole is no opening).

    A loop is closed off when at least SEALED_SHARE of its length lies on other faces or
    on another piece's caps (a wall's edge on the floor or on the next wall, a box's open
    bottom on the floor, a lid's rim on the pot's opening), or when most points of its
    own cap lie on another piece or its caps, or inside another piece's capped volume
    (winding number above +1/2: a pot's opening under its lid, an eye whose open
    back is inside the head, a spout whose end is buried in the body). Only the loops of
    `candidate` pieces are tested (others are reported open).

    Parameters: the boundary half-edges `bh` (b,), their piece `bpiece`, ends `pa`, `pb`
    and loop centroid `c` (b, 3) about `origin`, their loop `loop` (b,), each loop's
    piece `loop_piece` (l,), the half-edges' `length` (b,).
    """
    nl = len(loop_piece)
    tol = SEAL_TOLERANCE * diagonal
    out = np.zeros(nl, dtype=bool)
    test = candidate[bpiece]
    own_face = np.concatenate([np.arange(len(f)), np.full(len(bh), -1)])
    own_piece = np.concatenate([np.full(len(f), -1), bpiece])
    tri_piece = np.concatenate([piece, bpiece])
    tris = np.concatenate([v[f] - origin, np.stack([c, pb, pa], axis=1)])
    # 1. the border on other faces or caps
    mine = np.flatnonzero(test)
    on = points_on_triangles(0.5 * (pa[mine] + pb[mine]), tris, tol,
                             exclude=lambda t, q: (own_face[t] == (bh // 3)[mine][q])
                             | (own_piece[t] == bpiece[mine][q]))
    sealed = np.bincount(loop[mine], weights=length[mine] * on, minlength=nl)
    total = np.maximum(np.bincount(loop[mine], weights=length[mine], minlength=nl), 1e-300)
    out |= sealed >= SEALED_SHARE * total
    # 2. the cap on or inside another piece: its centroid and points half-way to up to 8 border midpoints
    left = np.flatnonzero(candidate[loop_piece] & ~out)
    if len(left) == 0:
        return out
    half = np.flatnonzero(np.isin(loop, left))
    half = half[np.argsort(loop[half], kind="stable")]          # the half-edges of each loop together
    runs = np.bincount(loop[half], minlength=nl)
    rank = np.arange(len(half)) - (np.cumsum(runs) - runs)[loop[half]]
    step = np.maximum(runs // 8, 1)[loop[half]]
    pick = half[(rank % step == 0) & (rank // step < 8)]
    first = half[rank == 0]
    points = np.concatenate([c[first], 0.5 * (c[pick] + 0.5 * (pa[pick] + pb[pick]))])
    point_loop = np.concatenate([loop[first], loop[pick]])
    point_piece = loop_piece[point_loop]
    hit = points_on_triangles(points, tris, tol, exclude=lambda t, q: tri_piece[t] == point_piece[q])
    hit |= inside_other_piece(points, point_piece, tris, tri_piece)
    votes = np.bincount(point_loop, weights=hit, minlength=nl)
    count = np.bincount(point_loop, minlength=nl)
    out[left] |= votes[left] > 0.5 * count[left]
    return out


def inside_other_piece(points, point_piece, tris, tri_piece, chunk: int = 1 << 19) -> np.ndarray:
    """(p,) bool, whether each point lies inside a piece other than its own: the generalised winding number
    (the solid angles of the piece's faces and caps, (t, 3, 3), over 4 pi) is above one half. The sign
    matters: inside an enclosure (normals inward) the number is -1, and that space is free, not solid."""
    k = int(max(tri_piece.max(), point_piece.max())) + 1
    w = np.zeros(len(points) * k)
    per = max(chunk // max(len(tris), 1), 1)
    for s in range(0, len(points), per):
        q = np.arange(s, min(s + per, len(points)))
        a = tris[None, :, 0] - points[q, None]
        b = tris[None, :, 1] - points[q, None]
        c = tris[None, :, 2] - points[q, None]
        la, lb, lc = np.linalg.norm(a, axis=2), np.linalg.norm(b, axis=2), np.linalg.norm(c, axis=2)
        num = np.einsum("pti,pti->pt", a, np.cross(b, c))
        den = (la * lb * lc + np.einsum("pti,pti->pt", a, b) * lc + np.einsum("pti,pti->pt", a, c) * lb
               + np.einsum("pti,pti->pt", b, c) * la)
        omega = 2.0 * np.arctan2(num, den)
        index = (q[:, None] * k + tri_piece[None, :]).ravel()
        w += np.bincount(index, weights=omega.ravel(), minlength=len(w))
    w = w.reshape(len(points), k) / (4.0 * np.pi)
    w[np.arange(len(points)), point_piece] = 0.0
    return (w > 0.5).any(axis=1)


def points_on_triangles(points, tri, tol: float, exclude=None, chunk: int = 1 << 21) -> np.ndarray:
    """(p,) bool, whether each point lies within `tol` of one of the triangles (t, 3, 3).

    `exclude(t_idx, p_idx)` -> bool array marks (triangle, point) pairs not to count.
    Candidate pairs come from each triangle's thinnest bounding-box axis: the points
    whose coordinate on that axis lies within the triangle's extent there (one sorted
    list per axis; a wall or a floor then meets only the points in its plane), then
    the two other axes, then the exact distance.
    """
    n = len(points)
    out = np.zeros(n, dtype=bool)
    if n == 0 or len(tri) == 0:
        return out
    lo, hi = tri.min(axis=1) - tol, tri.max(axis=1) + tol
    axis = np.argmin(hi - lo, axis=1)
    for ax in range(3):
        mine = np.flatnonzero(axis == ax)
        if len(mine) == 0:
            continue
        order = np.argsort(points[:, ax], kind="stable")
        coord = points[order, ax]
        s = np.searchsorted(coord, lo[mine, ax], side="left")
        count = np.searchsorted(coord, hi[mine, ax], side="right") - s
        mine, s, count = mine[count > 0], s[count > 0], count[count > 0]
        ends = np.cumsum(count)
        i = 0
        while i < len(mine):
            j = max(int(np.searchsorted(ends, (ends[i - 1] if i else 0) + chunk, side="right")), i + 1)
            t, ss, cc = mine[i:j], s[i:j], count[i:j]
            i = j
            t = np.repeat(t, cc)
            q = order[np.repeat(ss - (np.cumsum(cc) - cc), cc) + np.arange(int(cc.sum()))]
            keep = ~out[q] & np.all((points[q] >= lo[t]) & (points[q] <= hi[t]), axis=1)
            if exclude is not None:
                keep &= ~exclude(t, q)
            t, q = t[keep], q[keep]
            if len(t):
                out[q[point_triangle_distance(points[q], tri[t]) <= tol]] = True
    return out


def _dot(x, y):
    return np.einsum("ij,ij->i", x, y)


def border_loops(n: int, pairs) -> int:
    """How many connected chains the border edges (b, 2) form."""
    if len(pairs) == 0:
        return 0
    roots = connected_roots(n, pairs[:, 0], pairs[:, 1])
    return len(np.unique(roots[pairs[:, 0]]))


def check_orientation(mesh, sensor) -> None:
    """Refuse a target whose normals point inwards while no scanner could stand inside it.

    A piece whose normals point into the volume it encloses is an enclosure (a room
    scanned from inside) when the sensor fits in it: every side of its bounding box is
    at least the sensor's minimum range (so a scanner inside can stand that far from
    the surface it measures). Otherwise it is an object inside out: raises
    PlanInputError naming it, its faces and signed volume, and the fix.
    """
    findings = getattr(mesh, "findings", None)
    if findings is None or not findings.inward:
        return
    near = float(sensor.range[0])
    for p in findings.inward:
        if min(p.size) >= near:
            continue
        who = f"object '{p.objects[0]}'" if len(p.objects) == 1 else f"mesh '{mesh.name}'"
        if len(p.objects) > 1:
            who += f" (objects {', '.join(repr(o) for o in p.objects)})"
        what = "closed" if p.closed else "open"
        raise PlanInputError(
            f"{who}: the normals of {p.faces:,} faces point inwards (a {what} surface of signed volume "
            f"{p.volume:.3g} m³, {_length(max(p.size))} across, too small to hold a {sensor.type} sensor at its "
            f"minimum range {near:g} m): recalculate the normals outside (Shift+N in Edit Mode)")
