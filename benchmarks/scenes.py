"""Indoor scenes the scale benchmark generates itself: a furnished room and a floor of rooms.

Both are deterministic (the seed only moves furniture and doorways), in metres, world up +Z, and
returned as `core.mesh.TargetMesh`. Surfaces face the space a scanner stands in:

- room shells (floor, ceiling, walls) have their normals pointing *into* the room, as a scanner inside
  sees them; the planner takes face normals for samples, and the tls incidence and the tripod-grid
  classification (front face = normal against the ray) need them towards the scanner;
- furniture (tables with legs, cabinets, open shelves, crates, columns) has outward normals.

Every surface is a union of axis-aligned rectangles, two triangles each; a wall with openings is
split into the rectangles around them, so no face is degenerate. Faces that would lie hidden against
another surface (a leg's top under the table, a column's ends, a crate's bottom) are left out.

    furnished_room(seed=0)    one closed 8 x 6 x 3 m room
    floor_of_rooms(seed=0)    six rooms (2 x 3) with 0.15 m interior walls, joined by doorways 2.1 m high
    write_obj(mesh, path)     an OBJ that Blender's importer (forward -Z, up Y) reads back upright

    .venv/bin/python benchmarks/scenes.py room.obj floor.obj     # write both scenes
"""

from __future__ import annotations

import os
import sys

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)     # a benchmark module: core as a top-level package

from core.mesh import TargetMesh  # noqa: E402  (after the sys.path line)

AXES = {"x": 0, "y": 1, "z": 2}
DOOR_HEIGHT = 2.1


class _Builder:
    """Collects rectangles as triangle pairs with a prescribed normal."""

    def __init__(self):
        self.vertices = []
        self.faces = []

    def rect(self, axis: str, value: float, a: tuple, b: tuple, sign: int):
        """The rectangle on the plane coordinate[axis] = value, spanning intervals `a` and `b` of the two
        other axes (in x, y, z order), with normal sign * e_axis."""
        k = AXES[axis]
        i, j = [m for m in range(3) if m != k]
        (a0, a1), (b0, b1) = a, b
        if a1 - a0 <= 1e-9 or b1 - b0 <= 1e-9:
            return
        corners = []
        for u, v in ((a0, b0), (a1, b0), (a1, b1), (a0, b1)):
            p = [0.0, 0.0, 0.0]
            p[k], p[i], p[j] = value, u, v
            corners.append(p)
        # (e_i x e_j) = +e_k for (i, j, k) cyclic; the counter-clockwise order above then faces +e_k
        # when k is 0 or 2 ((y, z) -> x, (x, y) -> z) and -e_k when k is 1 ((x, z) -> -y).
        ccw_sign = 1 if k in (0, 2) else -1
        if ccw_sign != sign:
            corners = corners[::-1]
        base = len(self.vertices)
        self.vertices.extend(corners)
        self.faces.extend([(base, base + 1, base + 2), (base, base + 2, base + 3)])

    def box(self, lo, hi, outward: bool = True, skip=()):
        """An axis-aligned box; `skip` names faces to leave out: '-x', '+x', '-y', '+y', '-z', '+z'."""
        lo, hi = np.asarray(lo, float), np.asarray(hi, float)
        s = 1 if outward else -1
        for axis, k in AXES.items():
            i, j = [m for m in range(3) if m != k]
            span = ((lo[i], hi[i]), (lo[j], hi[j]))
            if f"-{axis}" not in skip:
                self.rect(axis, lo[k], *span, -s)
            if f"+{axis}" not in skip:
                self.rect(axis, hi[k], *span, s)

    def wall(self, axis: str, value: float, span: tuple, height: float, sign: int, openings=()):
        """A wall on the plane coordinate[axis] = value ('x' or 'y'), horizontal extent `span`, from the
        floor to `height`, normal sign * e_axis, with door openings (start, end, top) from the floor."""
        h0, h1 = span
        cursor = h0
        for start, end, top in sorted(openings):
            start, end = max(start, h0), min(end, h1)
            self._wall_rect(axis, value, (cursor, start), (0.0, height), sign)
            self._wall_rect(axis, value, (start, end), (top, height), sign)
            cursor = end
        self._wall_rect(axis, value, (cursor, h1), (0.0, height), sign)

    def _wall_rect(self, axis, value, horizontal, vertical, sign):
        self.rect(axis, value, horizontal, vertical, sign)

    def mesh(self, name: str) -> TargetMesh:
        return TargetMesh.from_arrays(np.array(self.vertices), np.array(self.faces), name=name,
                                      source=f"generated:{name}")


# Furniture: each writes its surfaces and returns its footprint (xmin, ymin, xmax, ymax).

def _table(b: _Builder, x, y, w, d, h=0.75, top=0.04, leg=0.05):
    b.box((x, y, h - top), (x + w, y + d, h))
    inset = 0.04
    for lx in (x + inset, x + w - inset - leg):
        for ly in (y + inset, y + d - inset - leg):
            b.box((lx, ly, 0.0), (lx + leg, ly + leg, h - top), skip=("-z", "+z"))


def _cabinet(b: _Builder, x, y, w, d, h):
    b.box((x, y, 0.0), (x + w, y + d, h), skip=("-z",))


def _shelf(b: _Builder, x, y, w, d, h, along: str, back_at_low: bool, boards=4, t=0.02):
    """An open shelf unit: two sides, a back, a top and `boards` shelves; open towards the room."""
    if along == "x":            # runs along x, depth along y
        b.box((x, y, 0.0), (x + t, y + d, h), skip=("-z",))
        b.box((x + w - t, y, 0.0), (x + w, y + d, h), skip=("-z",))
        by = (y, y + t) if back_at_low else (y + d - t, y + d)
        b.box((x + t, by[0], 0.0), (x + w - t, by[1], h), skip=("-x", "+x", "-z"))
        levels = np.linspace(0.1, h - t, boards + 1)
        for z in levels:
            y0, y1 = (y + t, y + d) if back_at_low else (y, y + d - t)
            b.box((x + t, y0, z), (x + w - t, y1, z + t), skip=("-x", "+x", "-y" if back_at_low else "+y"))
    else:                       # runs along y, depth along x
        b.box((x, y, 0.0), (x + d, y + t, h), skip=("-z",))
        b.box((x, y + w - t, 0.0), (x + d, y + w, h), skip=("-z",))
        bx = (x, x + t) if back_at_low else (x + d - t, x + d)
        b.box((bx[0], y + t, 0.0), (bx[1], y + w - t, h), skip=("-y", "+y", "-z"))
        levels = np.linspace(0.1, h - t, boards + 1)
        for z in levels:
            x0, x1 = (x + t, x + d) if back_at_low else (x, x + d - t)
            b.box((x0, y + t, z), (x1, y + w - t, z + t), skip=("-y", "+y", "-x" if back_at_low else "+x"))


def _column(b: _Builder, x, y, size, height):
    b.box((x, y, 0.0), (x + size, y + size, height), skip=("-z", "+z"))


class _Placer:
    """Rejection placement of footprints inside a rectangle, apart from each other and from keep-out zones."""

    def __init__(self, rng, lo, hi, gap=0.5, keep_out=()):
        self.rng, self.lo, self.hi, self.gap = rng, np.asarray(lo, float), np.asarray(hi, float), gap
        self.taken = [tuple(k) for k in keep_out]

    def free(self, fp):
        x0, y0, x1, y1 = fp
        if x0 < self.lo[0] - 1e-9 or y0 < self.lo[1] - 1e-9 or x1 > self.hi[0] + 1e-9 or y1 > self.hi[1] + 1e-9:
            return False
        g = self.gap
        return all(x1 + g <= a0 or a1 + g <= x0 or y1 + g <= b0 or b1 + g <= y0 for a0, b0, a1, b1 in self.taken)

    def centre(self, w, d, margin=0.8, tries=200):
        """(x, y) of a free w x d footprint at least `margin` from the walls, or None."""
        for _ in range(tries):
            x = self.rng.uniform(self.lo[0] + margin, self.hi[0] - margin - w)
            y = self.rng.uniform(self.lo[1] + margin, self.hi[1] - margin - d)
            if self.free((x, y, x + w, y + d)):
                self.taken.append((x, y, x + w, y + d))
                return x, y
        return None

    def against_wall(self, w, d, gap=0.03, tries=200):
        """(x, y, wall) of a free footprint w long, d deep, backed against a wall; wall in '-x +x -y +y'."""
        for _ in range(tries):
            wall = ("-x", "+x", "-y", "+y")[int(self.rng.integers(4))]
            if wall in ("-y", "+y"):
                x = self.rng.uniform(self.lo[0] + 0.1, self.hi[0] - 0.1 - w)
                y = self.lo[1] + gap if wall == "-y" else self.hi[1] - gap - d
                fp = (x, y, x + w, y + d)
            else:
                y = self.rng.uniform(self.lo[1] + 0.1, self.hi[1] - 0.1 - w)
                x = self.lo[0] + gap if wall == "-x" else self.hi[0] - gap - d
                fp = (x, y, x + d, y + w)
            if self.free(fp):
                self.taken.append(fp)
                return fp[0], fp[1], wall
        return None


def _against(b: _Builder, placer: _Placer, kind: str, w, d, h):
    spot = placer.against_wall(w, d)
    if spot is None:
        return
    x, y, wall = spot
    if kind == "cabinet":
        _cabinet(b, x, y, *((w, d) if wall in ("-y", "+y") else (d, w)), h)
    else:
        along = "x" if wall in ("-y", "+y") else "y"
        _shelf(b, x, y, w, d, h, along, back_at_low=wall in ("-x", "-y"))


def _furnish(b: _Builder, rng, lo, hi, height, tables=2, cabinets=2, shelves=1, crates=2, columns=0,
             keep_out=()):
    placer = _Placer(rng, lo, hi, keep_out=keep_out)
    for _ in range(columns):
        spot = placer.centre(0.4, 0.4, margin=1.5)
        if spot:
            _column(b, *spot, 0.4, height)
    for _ in range(tables):
        w, d = (1.6, 0.8) if rng.random() < 0.5 else (0.8, 1.6)
        spot = placer.centre(w, d)
        if spot:
            _table(b, *spot, w, d)
    for _ in range(cabinets):
        _against(b, placer, "cabinet", float(rng.uniform(0.8, 1.4)), 0.6, float(rng.choice([0.9, 1.2, 2.0])))
    for _ in range(shelves):
        _against(b, placer, "shelf", float(rng.uniform(1.0, 1.6)), 0.35, 2.0)
    for _ in range(crates):
        s = float(rng.uniform(0.4, 0.7))
        spot = placer.centre(s, s, margin=0.6)
        if spot:
            b.box((spot[0], spot[1], 0.0), (spot[0] + s, spot[1] + s, s), skip=("-z",))


def _shell(b: _Builder, lo, hi, height, openings=None):
    """The inward-facing floor, ceiling and four walls of the box [lo, hi] x [0, height]."""
    openings = openings or {}
    (x0, y0), (x1, y1) = lo, hi
    b.rect("z", 0.0, (x0, x1), (y0, y1), +1)
    b.rect("z", height, (x0, x1), (y0, y1), -1)
    b.wall("x", x0, (y0, y1), height, +1, openings.get("-x", ()))
    b.wall("x", x1, (y0, y1), height, -1, openings.get("+x", ()))
    b.wall("y", y0, (x0, x1), height, +1, openings.get("-y", ()))
    b.wall("y", y1, (x0, x1), height, -1, openings.get("+y", ()))


def furnished_room(seed: int = 0, size=(8.0, 6.0, 3.0)) -> TargetMesh:
    """A closed room (inward shell) with two tables, three cabinets, two open shelves, two columns and crates."""
    rng = np.random.default_rng(seed)
    w, d, h = size
    b = _Builder()
    _shell(b, (0.0, 0.0), (w, d), h)
    _furnish(b, rng, (0.0, 0.0), (w, d), h, tables=2, cabinets=3, shelves=2, crates=3, columns=2)
    return b.mesh("furnished room")


def floor_of_rooms(seed: int = 0, widths=(5.0, 4.0, 5.5), depths=(4.5, 5.0), height=3.0, wall=0.15,
                   door_width=0.9, passage_width=1.6) -> TargetMesh:
    """Six rooms, 3 along x by 2 along y, with `wall`-thick interior walls, joined by doorways.

    Each room is an inward shell inset by half a wall from the grid lines; a doorway is an opening in
    both faces of the shared wall and a passage through it (two jambs, a lintel underside, the floor).
    Doors (`door_width` x 2.1 m) join neighbours along x in both rows; between the rows a door under the
    middle column and a wider open passage (`passage_width`, also 2.1 m high) under the first.
    """
    rng = np.random.default_rng(seed)
    xs = np.concatenate([[0.0], np.cumsum(widths)])
    ys = np.concatenate([[0.0], np.cumsum(depths)])
    half = 0.5 * wall
    # room (i, j): x in [xs[i], xs[i+1]], y in [ys[j], ys[j+1]], inset by half a wall at interior lines
    def inner(i, j):
        lo = (xs[i] + (half if i > 0 else 0.0), ys[j] + (half if j > 0 else 0.0))
        hi = (xs[i + 1] - (half if i < len(widths) - 1 else 0.0), ys[j + 1] - (half if j < len(depths) - 1 else 0.0))
        return lo, hi

    openings = {(i, j): {} for i in range(len(widths)) for j in range(len(depths))}
    passages = []        # (axis of the wall normal, wall coordinate, start, end)
    def door(room_a, room_b, axis, width):
        (la, ha), (lb, hb) = inner(*room_a), inner(*room_b)
        k = 1 if axis == "x" else 0             # coordinate along the wall
        lo, hi = max(la[k], lb[k]), min(ha[k], hb[k])
        start = float(rng.uniform(lo + 0.4, hi - 0.4 - width))
        span = (start, start + width, DOOR_HEIGHT)
        openings[room_a].setdefault("+" + axis, []).append(span)
        openings[room_b].setdefault("-" + axis, []).append(span)
        at = ha[AXES[axis]], lb[AXES[axis]]
        passages.append((axis, at, start, start + width))

    for j in range(len(depths)):
        for i in range(len(widths) - 1):
            door((i, j), (i + 1, j), "x", door_width)
    door((0, 0), (0, 1), "y", passage_width)
    door((1, 0), (1, 1), "y", door_width)

    b = _Builder()
    for (i, j), ops in openings.items():
        lo, hi = inner(i, j)
        _shell(b, lo, hi, height, ops)
    for axis, (a0, a1), s0, s1 in passages:
        if axis == "x":            # wall normal along x: jambs on y = s0 (facing +y) and y = s1 (facing -y)
            b.rect("y", s0, (a0, a1), (0.0, DOOR_HEIGHT), +1)
            b.rect("y", s1, (a0, a1), (0.0, DOOR_HEIGHT), -1)
            b.rect("z", DOOR_HEIGHT, (a0, a1), (s0, s1), -1)
            b.rect("z", 0.0, (a0, a1), (s0, s1), +1)
        else:
            b.rect("x", s0, (a0, a1), (0.0, DOOR_HEIGHT), +1)
            b.rect("x", s1, (a0, a1), (0.0, DOOR_HEIGHT), -1)
            b.rect("z", DOOR_HEIGHT, (s0, s1), (a0, a1), -1)
            b.rect("z", 0.0, (s0, s1), (a0, a1), +1)
    # A bit of furniture in each room, kept 1 m clear of its doorways.
    for (i, j), ops in openings.items():
        lo, hi = inner(i, j)
        keep = []
        for side, spans in ops.items():
            for s0, s1, _ in spans:
                if side[1] == "x":
                    x = lo[0] if side[0] == "-" else hi[0]
                    keep.append((x - 1.0, s0 - 0.3, x + 1.0, s1 + 0.3))
                else:
                    y = lo[1] if side[0] == "-" else hi[1]
                    keep.append((s0 - 0.3, y - 1.0, s1 + 0.3, y + 1.0))
        _furnish(b, rng, lo, hi, height, tables=1, cabinets=1, shelves=int(rng.integers(0, 2)), crates=1,
                 keep_out=keep)
    return b.mesh("floor of six rooms")


def write_obj(mesh: TargetMesh, path: str, y_up: bool = True):
    """Write `mesh` as a Wavefront OBJ (triangles, 1-based indices).

    With `y_up` (default) the file uses the OBJ convention Blender's importer assumes (forward -Z, up Y):
    a vertex (x, y, z) of the Z-up world is written as (x, z, -y), so that importing the file into Blender
    (or `addon/cli.py plan FILE`) gives the scene back upright, the floor at z = 0. The rotation keeps the
    winding, hence the normals. `y_up=False` writes the coordinates as they are.
    """
    v = np.asarray(mesh.vertices, dtype=np.float64)
    if y_up:
        v = np.column_stack([v[:, 0], v[:, 2], 0.0 - v[:, 1]]) + 0.0     # + 0.0: no "-0.000000"
    tmp = path + ".tmp"
    with open(tmp, "w") as fh:
        fh.write(f"# {mesh.name}: {len(mesh.vertices)} vertices, {len(mesh.faces)} triangles, metres, "
                 f"{'Y up (Blender import: forward -Z, up Y)' if y_up else 'Z up'}\n")
        fh.write(f"o {mesh.name.replace(' ', '_')}\n")
        fh.write("".join(f"v {x:.6f} {y:.6f} {z:.6f}\n" for x, y, z in v))
        fh.write("".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in np.asarray(mesh.faces)))
    os.replace(tmp, path)


SCENES = {"room": furnished_room, "floor": floor_of_rooms}


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 2:
        raise SystemExit("usage: scenes.py ROOM.obj FLOOR.obj")
    for path, make in zip(argv, (furnished_room, floor_of_rooms)):
        mesh = make()
        write_obj(mesh, path)
        lo, hi = mesh.bbox_min, mesh.bbox_max
        print(f"{path}: {mesh.name}, {len(mesh.faces)} triangles, {mesh.area:.1f} m², "
              f"bbox {np.round(lo, 3).tolist()} .. {np.round(hi, 3).tolist()}")


if __name__ == "__main__":
    main()
