"""Walking distances for a terrestrial scanner inside an enclosure: the crew carries the tripod through the free
space at tripod height, round furniture and through doorways, never through a wall.

The floor is a grid of square cells (`WALK_CELL`, 0.1 m, coarser when the floor would have more than
`MAX_CELLS`) at the walking height: the preferred tripod height above the target's lowest point (the
feasible space's, core/feasible.py). A cell is *walkable* when, at its centre at that height,

- the floor below (the first surface straight down, `FeasibleSpace.floor_below`) lies within the tripod
  heights: over a table, a crate or a cabinet it does not, and under solid there is no floor;
- no surface of the target lies within `clearance` (`WALK_CLEARANCE`, 0.2 m: half a person's width, at
  least one cell), measured exactly against the triangles that reach that height.

Walkable cells are joined to their eight neighbours (a diagonal step needs both cells beside it walkable).
As the cell is no wider than the clearance, every point of a walkable cell lies clear of every surface, so a
step never crosses one; a straight segment is *clear* when points along it every quarter cell all lie in
walkable cells, and then it crosses none either.

`distances` gives the walking distance between a start and the stations: grid shortest paths (all sources at
once, a label-correcting wavefront in numpy), a straight line where the two see each other across clear
floor. `route_path` gives the polyline of a route: each leg's grid path pulled tight (from each turn, the
farthest later cell in clear sight), at the walking height between the stations, each segment ray cast
against the target to make sure. Costs: cells x stations per distance field, computed
`FIELD_ENTRIES` at a time.
"""

from __future__ import annotations

import math

import numpy as np

from .candidates import classify_points
from .errors import PlanInputError
from .geometry import point_triangle_distance

WALK_CELL = 0.1                # metres
WALK_CLEARANCE = 0.2           # metres from every surface at the walking height
MAX_CELLS = 400_000            # the cell grows beyond WALK_CELL for larger floors
FIELD_ENTRIES = 8_000_000      # distance-field entries (float64) computed at once
PAIR_CHUNK = 1 << 18           # (cell, triangle) pairs measured at once
SNAP_RADIUS = 1.0              # metres: a station or the start joins a walkable cell at most this far
SNAP_TRIES = 32
SAMPLES_PER_CELL = 4           # points along a segment per cell width, for clear sight
_MOVES = [(1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (1, -1), (-1, 1), (-1, -1)]


def _fmt(p) -> str:
    return " ".join(f"{float(c):.4g}" for c in p)


class WalkingSpace:
    """The walkable floor of an enclosure (see the module docstring).

    Parameters
    ----------
    space : feasible.FeasibleSpace with encloses=True (the tripod-grid candidates'): the target, its ray
        caster, the tripod heights and the floor below a point
    clearance, cell : metres

    Attributes
    ----------
    z : float, the walking height (world z)
    cell : float, metres; origin : (2,) float64, the grid's corner (x, y)
    shape : (nx, ny); walkable : (nx, ny) bool
    clearance : float, metres (at least `cell`)
    """

    def __init__(self, space, clearance: float = WALK_CLEARANCE, cell: float = WALK_CELL):
        self.space = space
        self.mesh, self.caster = space.mesh, space.caster
        lo, hi = np.asarray(self.mesh.bbox_min, float), np.asarray(self.mesh.bbox_max, float)
        extent = np.maximum(hi[:2] - lo[:2], 1e-9)
        cell = max(float(cell), math.sqrt(float(extent[0] * extent[1]) / MAX_CELLS))
        self.cell = cell
        self.clearance = max(float(clearance), cell)
        self.z = float(space.ground + space.preferred)
        nx, ny = (int(math.ceil(e / cell)) for e in extent)
        self.shape = (nx, ny)
        self.origin = lo[:2] + 0.5 * (extent - np.array([nx, ny]) * cell)        # the grid centred on the box
        gx, gy = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
        centres = np.column_stack([self.origin[0] + (gx.ravel() + 0.5) * cell,
                                   self.origin[1] + (gy.ravel() + 0.5) * cell, np.full(nx * ny, self.z)])
        floor = space.floor_below(centres)
        ok = space.in_band(self.z - floor)
        idx = np.flatnonzero(ok)
        ok[idx] = self._clear(centres[idx])
        self.walkable = ok.reshape(nx, ny)
        # Padded flat grid: a border of unwalkable cells so that no move leaves it.
        self._ny = ny + 2
        pad = np.zeros((nx + 2, ny + 2), dtype=bool)
        pad[1:-1, 1:-1] = self.walkable
        self._free = pad.ravel()
        self._offsets, self._steps, self._allowed = [], [], []
        for di, dj in _MOVES:
            o = di * self._ny + dj
            allowed = self._free & np.roll(self._free, -o)
            if di and dj:
                allowed &= np.roll(self._free, -di * self._ny) & np.roll(self._free, -dj)
            self._offsets.append(o)
            self._steps.append(cell * math.hypot(di, dj))
            self._allowed.append(allowed)
        self._cache = {}

    # -- the grid ----------------------------------------------------------------------------------------------

    def _clear(self, points):
        """(n,) bool: no triangle within the clearance of each point (n, 3) (all at the walking height)."""
        tri = self.space.tri
        c = self.clearance
        lo, hi = tri.min(axis=1), tri.max(axis=1)
        reach = np.flatnonzero((lo[:, 2] <= self.z + c) & (hi[:, 2] >= self.z - c))
        out = np.ones(len(points), dtype=bool)
        if not len(reach) or not len(points):
            return out
        # Each triangle's box, grown by the clearance, over the grid: its (cell, triangle) pairs.
        index = np.full(self.shape, -1, dtype=np.int64)
        flat = np.rint((points[:, 0] - self.origin[0]) / self.cell - 0.5).astype(np.int64) * self.shape[1] + \
            np.rint((points[:, 1] - self.origin[1]) / self.cell - 0.5).astype(np.int64)
        index.ravel()[flat] = np.arange(len(points))
        i0 = np.clip(np.floor((lo[reach, 0] - c - self.origin[0]) / self.cell).astype(np.int64), 0, self.shape[0])
        i1 = np.clip(np.floor((hi[reach, 0] + c - self.origin[0]) / self.cell).astype(np.int64) + 1, 0,
                     self.shape[0])
        j0 = np.clip(np.floor((lo[reach, 1] - c - self.origin[1]) / self.cell).astype(np.int64), 0, self.shape[1])
        j1 = np.clip(np.floor((hi[reach, 1] + c - self.origin[1]) / self.cell).astype(np.int64) + 1, 0,
                     self.shape[1])
        ni, nj = np.maximum(i1 - i0, 0), np.maximum(j1 - j0, 0)
        counts = ni * nj
        for start in range(0, len(reach), 256):
            sl = slice(start, start + 256)
            cnt = counts[sl]
            total = int(cnt.sum())
            if not total:
                continue
            which = np.repeat(np.arange(len(cnt)), cnt)
            k = np.arange(total) - np.repeat(np.cumsum(cnt) - cnt, cnt)
            ci = i0[sl][which] + k // nj[sl][which]
            cj = j0[sl][which] + k % nj[sl][which]
            pi = index[ci, cj]
            ti = reach[sl][which]
            keep = pi >= 0
            pi, ti = pi[keep], ti[keep]
            keep = out[pi]
            pi, ti = pi[keep], ti[keep]
            for s in range(0, len(pi), PAIR_CHUNK):
                p, t = pi[s:s + PAIR_CHUNK], ti[s:s + PAIR_CHUNK]
                near = point_triangle_distance(points[p], tri[t]) < c
                out[p[near]] = False
        return out

    def _cell_of(self, xy):
        """(n,) int64 padded flat index of the cell holding each point (n, 2); -1 outside the grid."""
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        ij = np.floor((xy - self.origin) / self.cell).astype(np.int64)
        inside = np.all((ij >= 0) & (ij < np.array(self.shape)), axis=1)
        out = np.full(len(xy), -1, dtype=np.int64)
        out[inside] = (ij[inside, 0] + 1) * self._ny + ij[inside, 1] + 1
        return out

    def _centre(self, flat):
        """(n, 2) xy of padded flat cells (n,)."""
        flat = np.asarray(flat, dtype=np.int64)
        i, j = flat // self._ny - 1, flat % self._ny - 1
        return np.column_stack([self.origin[0] + (i + 0.5) * self.cell, self.origin[1] + (j + 0.5) * self.cell])

    def clear_sight(self, a, b):
        """(m,) bool: the straight segments a (m, 2) -> b (m, 2) lie on walkable cells all along."""
        a, b = np.asarray(a, float).reshape(-1, 2), np.asarray(b, float).reshape(-1, 2)
        out = np.ones(len(a), dtype=bool)
        lengths = np.linalg.norm(b - a, axis=1)
        steps = np.ceil(lengths * SAMPLES_PER_CELL / self.cell).astype(np.int64) + 1
        budget = 1 << 20
        order = np.argsort(steps)
        s = 0
        while s < len(order):
            k = int(steps[order[s]])
            e = s
            while e < len(order) and (e - s + 1) * int(steps[order[e]]) <= budget:
                e += 1
            e = max(e, s + 1)
            idx = order[s:e]
            k = int(steps[idx].max())
            t = np.linspace(0.0, 1.0, k)
            pts = a[idx, None, :] + t[None, :, None] * (b[idx] - a[idx])[:, None, :]
            cells = self._cell_of(pts.reshape(-1, 2)).reshape(len(idx), k)
            out[idx] = np.all((cells >= 0) & self._free[np.maximum(cells, 0)], axis=1)
            s = e
        return out

    # -- joining points to the grid ------------------------------------------------------------------------------

    def check_start(self, start):
        """PlanInputError unless `start` (3,) lies in the enclosure's free space (not inside solid geometry) and
        joins the walkable floor."""
        enclosed, solid = classify_points(self.mesh, self.caster, np.asarray(start, float)[None])
        if solid[0]:
            raise PlanInputError(f"the start {_fmt(start)} is inside solid geometry of '{self.mesh.name}': a walk "
                                 "starts in the free space")
        if enclosed[0] < 0.5:
            raise PlanInputError(f"the start {_fmt(start)} is outside '{self.mesh.name}': a walk starts inside it")
        self._joined(start, np.zeros((0, 3)))

    def _snap(self, points):
        """(n,) padded flat cell each point (n, 3) joins: its own when walkable, else the nearest walkable cell
        within SNAP_RADIUS that a straight line from it reaches unobstructed; -1 where none."""
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        own = self._cell_of(points[:, :2])
        out = np.where((own >= 0) & self._free[np.maximum(own, 0)], own, -1)
        r = int(math.ceil(SNAP_RADIUS / self.cell))
        walk_i, walk_j = np.nonzero(self.walkable)
        for k in np.flatnonzero(out < 0):
            p = points[k]
            ij = np.floor((p[:2] - self.origin) / self.cell).astype(np.int64)
            near = (np.abs(walk_i - ij[0]) <= r) & (np.abs(walk_j - ij[1]) <= r)
            if not near.any():
                continue
            flat = (walk_i[near] + 1) * self._ny + walk_j[near] + 1
            centres = np.column_stack([self._centre(flat), np.full(len(flat), self.z)])
            dist = np.linalg.norm(centres - p, axis=1)
            best = np.argsort(dist)[:SNAP_TRIES]
            best = best[dist[best] <= SNAP_RADIUS]
            if not len(best):
                continue
            free = self._unobstructed(np.repeat(p[None], len(best), axis=0), centres[best])
            if free.any():
                out[k] = flat[best[np.argmax(free)]]
        return out

    def _unobstructed(self, a, b):
        """(m,) bool: the segments a (m, 3) -> b (m, 3) meet no surface of the target (ray cast)."""
        a, b = np.asarray(a, float).reshape(-1, 3), np.asarray(b, float).reshape(-1, 3)
        v = b - a
        length = np.linalg.norm(v, axis=1)
        out = np.ones(len(a), dtype=bool)
        go = np.flatnonzero(length > 1e-12)
        if len(go):
            _, face = self.caster.first_hit(a[go], v[go] / length[go, None], length[go])
            out[go] = face < 0
        return out

    # -- distance fields -----------------------------------------------------------------------------------------

    def _fields(self, sources):
        """(k, N) float64 grid walking distances from each padded flat cell of `sources` (k,) to every cell.

        Fields are kept per source cell while they fit in FIELD_ENTRIES (a route's legs reuse the distances')."""
        sources = [int(s) for s in sources]
        todo = sorted(set(s for s in sources if s not in self._cache))
        if todo:
            fields = self._wavefront(np.array(todo, dtype=np.int64))
            if (len(self._cache) + len(todo)) * len(self._free) > FIELD_ENTRIES:
                self._cache = {}
            if len(todo) * len(self._free) <= FIELD_ENTRIES:
                self._cache.update(zip(todo, fields))
            else:
                return fields[np.searchsorted(todo, sources)]
        return np.array([self._cache[s] for s in sources])

    def _wavefront(self, sources):
        """(k, N) float64: the grid's shortest-path distances from each of `sources` (k,) padded flat cells,
        all at once: a label-correcting wavefront (each wave relaxes the cells the last one improved)."""
        n_cells = len(self._free)
        k = len(sources)
        dist = np.full(k * n_cells, np.inf)
        front = np.arange(k, dtype=np.int64) * n_cells + sources
        dist[front] = 0.0
        while len(front):
            cells = front % n_cells
            base = dist[front]
            targets, values = [], []
            for o, w, allowed in zip(self._offsets, self._steps, self._allowed):
                ok = allowed[cells]
                t = front[ok] + o
                v = base[ok] + w
                better = v < dist[t]
                targets.append(t[better])
                values.append(v[better])
            t = np.concatenate(targets)
            if not len(t):
                break
            v = np.concatenate(values)
            order = np.lexsort((v, t))            # by cell, the least distance first
            t, v = t[order], v[order]
            first = np.ones(len(t), dtype=bool)
            first[1:] = t[1:] != t[:-1]
            front = t[first]
            dist[front] = v[first]
        return dist.reshape(k, n_cells)

    def _grid_path(self, field, target):
        """(q,) padded flat cells from `target` down `field` (a source's distances) to the source."""
        path = [int(target)]
        here = int(target)
        while field[here] > 0:
            best, best_value = -1, field[here]
            for o, w, allowed in zip(self._offsets, self._steps, self._allowed):
                nb = here - o                      # the move o leads from nb to here (moves are symmetric)
                if allowed[nb] and field[nb] + w <= field[here] + 1e-9 and field[nb] < best_value:
                    best, best_value = nb, field[nb]
            if best < 0:
                raise RuntimeError("walking path lost its way down the distance field")
            here = best
            path.append(here)
        return path[::-1]

    def _joined(self, start, positions):
        """(points (n+1, 3): the start then the stations, their cells (n+1,)); PlanInputError when the start
        joins no walkable cell, TourError when a station does not."""
        from .tour import TourError
        points = np.vstack([np.asarray(start, float)[None], np.asarray(positions, float).reshape(-1, 3)])
        cells = self._snap(points)
        if cells[0] < 0:
            raise PlanInputError(f"the start {_fmt(start)} is not on the walkable floor of '{self.mesh.name}' "
                                 f"(no free cell at tripod height within {SNAP_RADIUS:g} m)")
        lost = np.flatnonzero(cells[1:] < 0)
        if len(lost):
            raise TourError(f"no walking tour: {len(lost)} of the views (the first at {_fmt(points[1 + lost[0]])}) "
                            f"stand off the walkable floor")
        return points, cells

    def distances(self, start, positions) -> np.ndarray:
        """(n+1, n+1) walking distances between the start (row 0) and the stations `positions` (n, 3).

        PlanInputError when the start is not on the walkable floor or no station can be reached from it;
        TourError (core/tour.py) when the stations cannot all be reached from each other.
        """
        from .tour import TourError
        points, cells = self._joined(start, positions)
        n = len(points)
        out = np.empty((n, n))
        step = max(1, FIELD_ENTRIES // len(self._free))
        for s in range(0, n, step):
            field = self._fields(cells[s:s + step])
            out[s:s + step] = field[:, cells]
        # Off the grid: the legs from the stations to the cells they joined.
        offset = np.linalg.norm(np.column_stack([self._centre(cells), np.full(n, self.z)]) - points, axis=1)
        own = self._cell_of(points[:, :2]) == cells
        offset[own] = 0.0
        out += offset[:, None] + offset[None, :]
        np.fill_diagonal(out, 0.0)
        out = 0.5 * (out + out.T)
        if not np.isfinite(out[0, 1:]).any():
            raise PlanInputError(f"the start {_fmt(start)} cannot reach any view on foot in '{self.mesh.name}' "
                                 "(no free path at tripod height)")
        if not np.isfinite(out[0, 1:]).all() or not np.isfinite(out).all():
            raise TourError(f"no walking tour: some views of the plan cannot be reached on foot from the others "
                            f"in '{self.mesh.name}' (no free path at tripod height)")
        # Straight across clear floor where two points see each other.
        a, b = np.triu_indices(n, 1)
        sight = self.clear_sight(points[a, :2], points[b, :2]) & own[a] & own[b]
        straight = np.linalg.norm(points[a] - points[b], axis=1)
        take = sight & (straight < out[a, b])
        out[a[take], b[take]] = out[b[take], a[take]] = straight[take]
        return out

    # -- paths --------------------------------------------------------------------------------------------------

    def route_path(self, start, positions, order) -> np.ndarray:
        """(p, 3) the walking polyline from the start through the stations positions[order] (positions (n, 3))."""
        points, cells = self._joined(start, positions)
        stops = np.concatenate([[0], 1 + np.asarray(order, dtype=np.int64)])
        out = [points[0]]
        step = max(1, FIELD_ENTRIES // len(self._free))
        for s in range(0, len(stops) - 1, step):
            legs = stops[s:s + step + 1]
            fields = self._fields(cells[legs[:-1]])
            for k in range(len(legs) - 1):
                out.extend(self._leg(fields[k], points[legs[k]], cells[legs[k]], points[legs[k + 1]],
                                     cells[legs[k + 1]])[1:])
        return np.array(out)

    def _leg(self, field, a, cell_a, b, cell_b):
        """(q, 3) the polyline a -> b: the grid path pulled tight, at the walking height between a and b."""
        cells = self._grid_path(field, cell_b)
        xy = self._centre(cells)
        own_a = self._cell_of(a[None, :2])[0] == cell_a
        own_b = self._cell_of(b[None, :2])[0] == cell_b
        # A point in its own walkable cell stands for that cell; otherwise it is joined to its cell's centre.
        if own_a:
            xy[0] = a[:2]
        if own_b:
            xy[-1] = b[:2]
        turns = self._pull(xy)
        inner = [np.array([x, y, self.z]) for x, y in xy[turns]]
        if own_a:
            inner[0] = a.copy()
        if own_b:
            inner[-1] = b.copy()
        poly = ([] if own_a else [a]) + inner + ([] if own_b else [b])
        if len(poly) == 1:
            poly = [a, b]
        poly = np.array(poly)
        ok = self._unobstructed(poly[:-1], poly[1:])
        if not ok.all():
            # Unlikely (the grid keeps the clearance): fall back to every cell of the grid path.
            full = [np.array([x, y, self.z]) for x, y in xy]
            if own_a:
                full[0] = a.copy()
            if own_b:
                full[-1] = b.copy()
            poly = np.array(([] if own_a else [a]) + full + ([] if own_b else [b]))
            if not self._unobstructed(poly[:-1], poly[1:]).all():
                raise RuntimeError(f"the walking path from {_fmt(a)} to {_fmt(b)} meets a surface")
        return poly

    def _pull(self, xy):
        """(t,) indices into the path xy (q, 2) of its turns once pulled tight: from each turn the farthest later
        point in clear sight (the first and last always)."""
        q = len(xy)
        turns = [0]
        here = 0
        while here < q - 1:
            later = np.arange(here + 1, q)
            seen = self.clear_sight(np.repeat(xy[here][None], len(later), axis=0), xy[later])
            seen[0] = True                        # the next cell of the path always is
            here = int(later[np.flatnonzero(seen)[-1]])
            turns.append(here)
        return np.array(turns)
