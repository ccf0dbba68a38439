"""The numba kernels behind core/compiled.py, which loads this file (only where numba is installed) as one
module whatever package imported core: it imports nothing of the project.

Each kernel but two mirrors a numpy function of core/ operation for operation (float64, the same order of the
additions), so that both give the same answers; `cone_stops`, the hierarchical proofs' exact far parts, and
`shaft_pairs`, the segments they leave decided on their shafts' triangles, have no numpy twin (numpy
sphere-traces a distance bound instead, and casts the rays). They run without the GIL (measurability's
threads) and are cached on disk after their first compilation.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# Sensor kinds of `pair_passes`.
TLS, FRUSTUM, TRIANGULATION = 0, 1, 2


@njit(inline="always", error_model="numpy")
def pair_passes(kind, par, p0, p1, p2, n0, n1, n2, o0, o1, o2, a0, a1, a2, u0, u1, u2):
    """One (view, sample) pair against the contract's tests: measurability.pair_constraints for one row, given
    the sample's point p and normal n and the view's position o, direction a and up u as scalars.

    par : (10,) float64, [lo, hi, cos_max, cos_top, cos_bottom, tan_h, tan_v, baseline, angular_step, min_density]
    """
    w0, w1, w2 = p0 - o0, p1 - o1, p2 - o2
    d = math.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
    if d == 0.0:
        return False                      # numpy: cos_phi is 0/0, nan, and fails
    cos_phi = -(n0 * w0 + n1 * w1 + n2 * w2) / d
    if kind == TLS:
        if not (d >= par[0] and d <= par[1]):
            return False
        cz = w2 / d
        cz = -1.0 if cz < -1.0 else (1.0 if cz > 1.0 else cz)
        if not (cz <= par[3] and cz >= par[4]):
            return False
        r0 = r1 = r2 = 0.0
    else:
        z = w0 * a0 + w1 * a1 + w2 * a2
        if not (z >= par[0] and z <= par[1]):
            return False
        r0 = a1 * u2 - a2 * u1
        r1 = a2 * u0 - a0 * u2
        r2 = a0 * u1 - a1 * u0
        if not (abs(w0 * r0 + w1 * r1 + w2 * r2) <= z * par[5] and abs(w0 * u0 + w1 * u1 + w2 * u2) <= z * par[6]):
            return False
    if not (cos_phi > 0 and cos_phi >= par[2]):
        return False
    if kind == TRIANGULATION:
        b = par[7]
        c0, c1, c2 = w0 - b * r0, w1 - b * r1, w2 - b * r2
        cos_c = -(n0 * c0 + n1 * c1 + n2 * c2) / math.sqrt(c0 * c0 + c1 * c1 + c2 * c2)
        if not (cos_c > 0 and cos_c >= par[2]):
            return False
    if par[9] != 0.0:
        if not (cos_phi / (par[8] * d) >= par[9]):
            return False
    return True


@njit(nogil=True, cache=True, error_model="numpy")
def pairs_pass(kind, par, p, n, o, a, u):
    """(k,) bool: pair_passes on rows of p, n, o, a, u (k, 3)."""
    out = np.empty(len(p), dtype=np.bool_)
    for i in range(len(p)):
        out[i] = pair_passes(kind, par, p[i, 0], p[i, 1], p[i, 2], n[i, 0], n[i, 1], n[i, 2], o[i, 0], o[i, 1],
                             o[i, 2], a[i, 0], a[i, 1], a[i, 2], u[i, 0], u[i, 1], u[i, 2])
    return out


@njit(nogil=True, cache=True, error_model="numpy")
def block_survivors(kind, par, vi, pi, order, start, size, ps, ns, o, a, u,
                    split, pos, sub_state, of_sample, out_view, out_row, out_block):
    """The (view, sample) pairs of the blocks (vi[b], pi[b]) that pass `pair_passes`.

    vi, pi : (k,) int64 the blocks' views and patches; order, start, size : the patches (measurability.Patches)
    ps, ns : (s, 3) float64 the samples' points and normals in patch order (p[order], n[order]: each patch's
        rows contiguous)
    split : (k,) bool, blocks whose sub-patches were probed; pos : (k,) int64 their positions; sub_state :
        (c, K) int8 and of_sample : (s,) int64 (occlusion.BlockProofs): a pair of a split block whose sample's
        sub-patch is proven hidden (state 1) is dropped before its tests
    out_view, out_row, out_block : (>= total pairs,) int64, filled from the front

    Returns (pairs written, pairs dropped as hidden).
    """
    count = 0
    hidden = 0
    for b in range(len(vi)):
        view = vi[b]
        q = pi[b]
        check = split[b]
        o0, o1, o2 = o[view, 0], o[view, 1], o[view, 2]
        a0, a1, a2 = a[view, 0], a[view, 1], a[view, 2]
        u0, u1, u2 = u[view, 0], u[view, 1], u[view, 2]
        for j in range(start[q], start[q] + size[q]):
            row = order[j]
            if check and sub_state[pos[b], of_sample[row]] == 1:
                hidden += 1
                continue
            if pair_passes(kind, par, ps[j, 0], ps[j, 1], ps[j, 2], ns[j, 0], ns[j, 1], ns[j, 2],
                           o0, o1, o2, a0, a1, a2, u0, u1, u2):
                out_view[count] = view
                out_row[count] = row
                out_block[count] = b
                count += 1
    return count, hidden


@njit(nogil=True, cache=True, error_model="numpy")
def scaled_segments(q, p, eps, origin, scale, o32, d32, lim32, todo):
    """The segments q -> p (k, 3) as raycast.segments_free casts them, in an Embree caster's float32 frame.

    Each segment with |p - q| - eps > 0 is written to the front of o32, d32 (k, 3) float32 and lim32 (k,)
    float32, as ((q - origin) * scale, (p - q) / |p - q|, min((|p - q| - eps) * scale, 3e38)), its index to
    `todo` (k,) int64; the others are free without a ray. Returns how many were written.
    """
    count = 0
    for i in range(len(q)):
        w0, w1, w2 = p[i, 0] - q[i, 0], p[i, 1] - q[i, 1], p[i, 2] - q[i, 2]
        length = math.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
        limit = length - eps
        if not limit > 0:
            continue
        o32[count, 0] = (q[i, 0] - origin[0]) * scale
        o32[count, 1] = (q[i, 1] - origin[1]) * scale
        o32[count, 2] = (q[i, 2] - origin[2]) * scale
        d32[count, 0] = w0 / length
        d32[count, 1] = w1 / length
        d32[count, 2] = w2 / length
        lim32[count] = min(limit * scale, 3.0e38)
        todo[count] = i
        count += 1
    return count


@njit(nogil=True, cache=True, error_model="numpy")
def probe_crossings(origin, centre, cell_radius, radius, length, unit, face, normal, offset, eps,
                    out_crossing, out_need, out_index):
    """occlusion.hidden_blocks' tests after its probes: of the probes that hit face[i] (k,), those whose cell
    sphere (origin, cell_radius) and patch sphere (centre, radius) lie apart on either side of the face's
    plane, with where the probe's axis (unit (k, 3), length (k,)) crosses the plane and how far inside its
    region the crossing must lie (the shaft's radius there over the cosine, and 1% of eps).

    Writes the crossing (m, 3), the need (m,) and the probe's index (m,) to the front of the outputs; returns m.
    """
    count = 0
    for i in range(len(face)):
        f = face[i]
        n0, n1, n2 = normal[f, 0], normal[f, 1], normal[f, 2]
        s1 = n0 * origin[i, 0] + n1 * origin[i, 1] + n2 * origin[i, 2] - offset[f]
        s2 = n0 * centre[i, 0] + n1 * centre[i, 1] + n2 * centre[i, 2] - offset[f]
        r1, r2 = cell_radius[i], radius[i]
        if not ((s1 > r1 and s2 < -(r2 + eps)) or (s1 < -r1 and s2 > r2 + eps)):
            continue
        n_dot = n0 * unit[i, 0] + n1 * unit[i, 1] + n2 * unit[i, 2]
        cos_t = abs(n_dot)
        if not cos_t > 0:
            continue
        cross_t = -s1 / n_dot
        along = cross_t / length[i]
        slack = (r1 + r2) / length[i]
        lam = along + (slack if r2 >= r1 else -slack)
        lam = 0.0 if lam < 0.0 else (1.0 if lam > 1.0 else lam)
        shaft = (1 - lam) * r1 + lam * r2
        for j in range(3):
            out_crossing[count, j] = origin[i, j] + cross_t * unit[i, j]
        out_need[count] = shaft / cos_t + 0.01 * eps
        out_index[count] = i
        count += 1
    return count


@njit(inline="always", error_model="numpy")
def edge_distance(x, i, edges, e):
    """The distance from x[i] to segment edges[e] (2, 3): geometry.point_segment_distance for one pair."""
    a0, a1, a2 = edges[e, 0, 0], edges[e, 0, 1], edges[e, 0, 2]
    d0, d1, d2 = edges[e, 1, 0] - a0, edges[e, 1, 1] - a1, edges[e, 1, 2] - a2
    w0, w1, w2 = x[i, 0] - a0, x[i, 1] - a1, x[i, 2] - a2
    dd = d0 * d0 + d1 * d1 + d2 * d2
    t = (w0 * d0 + w1 * d1 + w2 * d2) / dd if dd > 0 else 0.0
    t = 0.0 if not t > 0.0 else (1.0 if t > 1.0 else t)
    o0, o1, o2 = w0 - t * d0, w1 - t * d1, w2 - t * d2
    return math.sqrt(o0 * o0 + o1 * o1 + o2 * o2)


@njit(nogil=True, cache=True, error_model="numpy")
def regions_fit(x, region, need, edge_start, edges, raster_of, meta, shape, data_start, data, out):
    """occlusion.region_fits: out[i] = the distance from x[i] (k, 3) to the nearest boundary edge of its
    region[i] is at least need[i].

    A region with a raster (raster_of[region] = j >= 0; meta[j] = origin (3), axes (2 x 3), corner (2), cell;
    shape[j] = (gu, gv); its distances data[data_start[j]:][:gu * gv], row-major float32) decides where its
    cell's distance is clear of the need by more than half the cell's diagonal; the others are measured
    against the region's edges (e, 2, 3), stopping at the first that comes closer than the need.
    """
    for i in range(len(x)):
        r = region[i]
        j = raster_of[r]
        if j >= 0:
            w0, w1, w2 = x[i, 0] - meta[j, 0], x[i, 1] - meta[j, 1], x[i, 2] - meta[j, 2]
            cell = meta[j, 11]
            fu = math.floor((w0 * meta[j, 3] + w1 * meta[j, 4] + w2 * meta[j, 5] - meta[j, 9]) / cell)
            fv = math.floor((w0 * meta[j, 6] + w1 * meta[j, 7] + w2 * meta[j, 8] - meta[j, 10]) / cell)
            if 0 <= fu < shape[j, 0] and 0 <= fv < shape[j, 1]:
                d = np.float64(data[data_start[j] + int(fu) * shape[j, 1] + int(fv)])
                half = 0.7072 * cell + 1e-6 * abs(d)
                if d - half >= need[i]:
                    out[i] = True
                    continue
                if d + half < need[i]:
                    out[i] = False
                    continue
        fits = True
        for e in range(edge_start[r], edge_start[r + 1]):
            if edge_distance(x, i, edges, e) < need[i]:
                fits = False
                break
        out[i] = fits


@njit(nogil=True, cache=True, error_model="numpy")
def region_margins(x, region, edge_start, edges, out):
    """occlusion.region_margin: out[i] = the distance from x[i] (k, 3) to the nearest boundary edge (e, 2, 3)
    of its region[i] (inf for none)."""
    for i in range(len(x)):
        r = region[i]
        best = np.inf
        for e in range(edge_start[r], edge_start[r + 1]):
            dist = edge_distance(x, i, edges, e)
            if dist < best:
                best = dist
        out[i] = best


@njit(nogil=True, cache=True, error_model="numpy")
def pairs_behind(pos, q, points, positions, patch_centre, disc_face, disc_radius, normal, offset, tilt, eps, out):
    """occlusion.BlockProofs.pairs_behind: out[i] = the segment from positions[pos[i]] to points[i] (k, 3) of
    block (pos[i], q[i]) crosses the plane of the block's disc (its triangle disc_face[pos, q] >= 0, -1 for
    none; centred where the axis to patch_centre[q] crosses the plane, occlusion.disc_centres) inside the
    disc by tilt / sin(the segment's angle to the plane), the sample more than 1.01 eps beyond the plane."""
    for i in range(len(pos)):
        f = disc_face[pos[i], q[i]]
        out[i] = False
        if f < 0:
            continue
        n0, n1, n2 = normal[f, 0], normal[f, 1], normal[f, 2]
        o0, o1, o2 = positions[pos[i], 0], positions[pos[i], 1], positions[pos[i], 2]
        p0, p1, p2 = points[i, 0], points[i, 1], points[i, 2]
        so = n0 * o0 + n1 * o1 + n2 * o2 - offset[f]
        sp = n0 * p0 + n1 * p1 + n2 * p2 - offset[f]
        if not ((so > 0 and sp < -1.01 * eps) or (so < 0 and sp > 1.01 * eps)):
            continue
        a0, a1, a2 = patch_centre[q[i], 0] - o0, patch_centre[q[i], 1] - o1, patch_centre[q[i], 2] - o2
        length = math.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
        u0, u1, u2 = a0 / length, a1 / length, a2 / length
        towards = n0 * u0 + n1 * u1 + n2 * u2
        tc = -so / towards if towards != 0 else 0.0
        t = so / (so - sp)
        w0 = o0 + t * (p0 - o0) - (o0 + tc * u0)
        w1 = o1 + t * (p1 - o1) - (o1 + tc * u1)
        w2 = o2 + t * (p2 - o2) - (o2 + tc * u2)
        s0, s1, s2 = p0 - o0, p1 - o1, p2 - o2
        drift = tilt * math.sqrt(s0 * s0 + s1 * s1 + s2 * s2) / abs(so - sp)
        out[i] = math.sqrt(w0 * w0 + w1 * w1 + w2 * w2) + drift <= np.float64(disc_radius[pos[i], q[i]])


@njit(inline="always", error_model="numpy")
def point_triangle_distance(p0, p1, p2, tri, k):
    """The distance from the point (p0, p1, p2) to triangle tri[k] (3, 3): geometry.point_triangle_distance's
    closest-point regions (Ericson) for one point."""
    a0, a1, a2 = tri[k, 0, 0], tri[k, 0, 1], tri[k, 0, 2]
    ab0, ab1, ab2 = tri[k, 1, 0] - a0, tri[k, 1, 1] - a1, tri[k, 1, 2] - a2
    ac0, ac1, ac2 = tri[k, 2, 0] - a0, tri[k, 2, 1] - a1, tri[k, 2, 2] - a2
    ap0, ap1, ap2 = p0 - a0, p1 - a1, p2 - a2
    d1 = ab0 * ap0 + ab1 * ap1 + ab2 * ap2
    d2 = ac0 * ap0 + ac1 * ap1 + ac2 * ap2
    if d1 <= 0 and d2 <= 0:
        c0, c1, c2 = a0, a1, a2
    else:
        bp0, bp1, bp2 = p0 - tri[k, 1, 0], p1 - tri[k, 1, 1], p2 - tri[k, 1, 2]
        d3 = ab0 * bp0 + ab1 * bp1 + ab2 * bp2
        d4 = ac0 * bp0 + ac1 * bp1 + ac2 * bp2
        cp0, cp1, cp2 = p0 - tri[k, 2, 0], p1 - tri[k, 2, 1], p2 - tri[k, 2, 2]
        d5 = ab0 * cp0 + ab1 * cp1 + ab2 * cp2
        d6 = ac0 * cp0 + ac1 * cp1 + ac2 * cp2
        va = d3 * d6 - d5 * d4
        vb = d5 * d2 - d1 * d6
        vc = d1 * d4 - d3 * d2
        if d3 >= 0 and d4 <= d3:
            c0, c1, c2 = tri[k, 1, 0], tri[k, 1, 1], tri[k, 1, 2]
        elif d6 >= 0 and d5 <= d6:
            c0, c1, c2 = tri[k, 2, 0], tri[k, 2, 1], tri[k, 2, 2]
        elif vc <= 0 and d1 >= 0 and d3 <= 0:
            t = d1 / (d1 - d3)
            c0, c1, c2 = a0 + t * ab0, a1 + t * ab1, a2 + t * ab2
        elif vb <= 0 and d2 >= 0 and d6 <= 0:
            t = d2 / (d2 - d6)
            c0, c1, c2 = a0 + t * ac0, a1 + t * ac1, a2 + t * ac2
        elif va <= 0 and (d4 - d3) >= 0 and (d5 - d6) >= 0:
            t = (d4 - d3) / ((d4 - d3) + (d5 - d6))
            b0, b1, b2 = tri[k, 1, 0], tri[k, 1, 1], tri[k, 1, 2]
            c0, c1, c2 = b0 + t * (tri[k, 2, 0] - b0), b1 + t * (tri[k, 2, 1] - b1), b2 + t * (tri[k, 2, 2] - b2)
        else:
            denom = va + vb + vc
            v = vb / denom
            w = vc / denom
            c0, c1, c2 = a0 + v * ab0 + w * ac0, a1 + v * ab1 + w * ac1, a2 + v * ab2 + w * ac2
    if not (math.isfinite(c0) and math.isfinite(c1) and math.isfinite(c2)):
        c0, c1, c2 = a0, a1, a2
    e0, e1, e2 = p0 - c0, p1 - c1, p2 - c2
    return math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)


@njit(inline="always", error_model="numpy")
def sphere_meets_cone(w0, w1, w2, dist, r, x0, x1, x2, sin_d, cos_d):
    """Whether the sphere (apex + w, r) meets the cone from the apex around unit axis x with half-angle d
    (sin_d, cos_d), dist = |w|; with a little slack, so that rounding never rules a sphere out."""
    if dist <= r:
        return True
    sin_b = r / dist
    cos_b = math.sqrt(max(0.0, 1.0 - sin_b * sin_b))
    cos_t = (w0 * x0 + w1 * x1 + w2 * x2) / dist
    return cos_t >= cos_d * cos_b - sin_d * sin_b - 1e-12


@njit(inline="always", error_model="numpy")
def cone_to_sphere(apex, target, radius, q):
    """The cone from apex[q] tangent to the sphere (target[q], radius[q]): (e0, e1, e2, the unit axis x0, x1,
    x2, the length to the centre, sin_d, cos_d of the half-angle); sin_d >= 1 where the apex is in the sphere
    (the axis and cos_d then unset)."""
    e0, e1, e2 = apex[q, 0], apex[q, 1], apex[q, 2]
    x0, x1, x2 = target[q, 0] - e0, target[q, 1] - e1, target[q, 2] - e2
    length = math.sqrt(x0 * x0 + x1 * x1 + x2 * x2)
    if length <= radius[q]:
        return e0, e1, e2, 0.0, 0.0, 0.0, length, 1.0, 0.0
    sin_d = radius[q] / length
    return (e0, e1, e2, x0 / length, x1 / length, x2 / length, length, sin_d,
            math.sqrt(max(0.0, 1.0 - sin_d * sin_d)))


@njit(inline="always", error_model="numpy")
def sphere_in_cone(centre, sphere_radius, g, e0, e1, e2, x0, x1, x2, sin_d, cos_d, limit):
    """Whether sphere g (centre[g], sphere_radius[g]) may meet the cone from e (axis x, half-angle d) nearer
    than `limit` from e."""
    w0, w1, w2 = centre[g, 0] - e0, centre[g, 1] - e1, centre[g, 2] - e2
    dist = math.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
    r = sphere_radius[g]
    return dist - r < limit and sphere_meets_cone(w0, w1, w2, dist, r, x0, x1, x2, sin_d, cos_d)


@njit(inline="always", error_model="numpy")
def patch_low(n0, n1, n2, off, points, first, count):
    """The least n . y - off (n of any length) over a patch's samples: points[first:first + count]."""
    low = math.inf
    for i in range(first, first + count):
        v = n0 * points[i, 0] + n1 * points[i, 1] + n2 * points[i, 2] - off
        if v < low:
            low = v
    return low


@njit(inline="always", error_model="numpy")
def triangle_kept_off(e0, e1, e2, tri, k, n0, n1, n2, off, points, first, count, far, eps):
    """Whether no segment from the apex e to a sample of the patch (points[first:first + count]) meets
    triangle tri[k] (plane n . y = off, n of any length) but within eps / 2 of its end: the samples outside
    the triangle's shadow from e, as one of four planes shows.

    - The triangle's plane: the samples on e's side of it (a wall or floor the patch lies on, a wall behind
      the apex), or so little beyond that a segment, at most `far` long, crosses it within eps / 2 of its end
      (where the contract calls a hit free).
    - The plane through e and an edge: the triangle on one side of it, the samples strictly on the other (a
      wall beside the line of sight, a wall of another room in the plane of this one's seen through a door).
    """
    # Each rule needs its plane's side of e and of the triangle clear of the rounding of the products that
    # decide it, at the scene's scale: not for an emitter on (or next to) the triangle's plane or an edge's
    # line, nor for a sliver whose computed normal is not its plane's.
    scale = max(far, abs(e0), abs(e1), abs(e2))
    length = math.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
    ab0, ab1, ab2 = tri[k, 1, 0] - tri[k, 0, 0], tri[k, 1, 1] - tri[k, 0, 1], tri[k, 1, 2] - tri[k, 0, 2]
    ac0, ac1, ac2 = tri[k, 2, 0] - tri[k, 0, 0], tri[k, 2, 1] - tri[k, 0, 1], tri[k, 2, 2] - tri[k, 0, 2]
    if length < 1e-8 * math.sqrt((ab0 * ab0 + ab1 * ab1 + ab2 * ab2) * (ac0 * ac0 + ac1 * ac1 + ac2 * ac2)):
        return False
    se = n0 * e0 + n1 * e1 + n2 * e2 - off
    if abs(se) <= 1e-10 * length * scale:
        return False
    # The samples' least height on e's side of the plane.
    sg = 1.0 if se > 0.0 else -1.0
    low = patch_low(sg * n0, sg * n1, sg * n2, sg * off, points, first, count)
    if low >= 0.0 or -low * far <= 0.5 * eps * abs(se):
        return True
    for i in range(3):
        j, m = (i + 1) % 3, (i + 2) % 3
        a0, a1, a2 = tri[k, i, 0], tri[k, i, 1], tri[k, i, 2]
        d0, d1, d2 = tri[k, j, 0] - a0, tri[k, j, 1] - a1, tri[k, j, 2] - a2
        w0, w1, w2 = e0 - a0, e1 - a1, e2 - a2
        m0, m1, m2 = d1 * w2 - d2 * w1, d2 * w0 - d0 * w2, d0 * w1 - d1 * w0
        # m's error is about 1e-16 |d| |w| whatever its length (e near the edge's line: m short, its
        # direction loose), so both sides are judged against that.
        size = math.sqrt((d0 * d0 + d1 * d1 + d2 * d2) * (w0 * w0 + w1 * w1 + w2 * w2))
        g0, g1, g2 = tri[k, m, 0] - a0, tri[k, m, 1] - a1, tri[k, m, 2] - a2
        side = m0 * g0 + m1 * g1 + m2 * g2
        if abs(side) <= 1e-10 * size * math.sqrt(g0 * g0 + g1 * g1 + g2 * g2):
            continue
        if side > 0.0:
            m0, m1, m2 = -m0, -m1, -m2
        if patch_low(m0, m1, m2, m0 * a0 + m1 * a1 + m2 * a2, points, first, count) > 1e-10 * size * scale:
            return True
    return False


@njit(nogil=True, cache=True, error_model="numpy")
def cone_stops(apex, target, radius, points, first, count, eps, reach, node_centre, node_radius, level_start,
               leaf_centre, leaf_radius, tri, leaf, tri_normal, tri_offset, out):
    """How far from each apex (q, 3) the segments to the samples of its patch (points[first[q]:][:count[q]],
    all within radius (q,) of target (q, 3)) are free of triangles but within eps / 2 of their ends: the
    distance from the apex to the nearest triangle that may meet the cone from the apex tangent to the
    patch's sphere (every segment lies in it) and whose shadow from the apex may hold a sample
    (`triangle_kept_off`), at most to the sphere's near side |target - apex| - radius; 0 where the apex is in
    the sphere, and 0 as soon as a triangle is found nearer than the near side less `reach` (the farthest the
    samples' clearance proves: no segment's near part could be proven then, whatever the stop).

    The triangle tree (core/triangle_tree.py) flattened: level l's node spheres are node_centre, node_radius
    [level_start[l]:level_start[l + 1]], level 0 the leaves (leaf j holds tri[leaf * j:][:leaf]), the last
    level the root; node i of level l has children 2i and 2i + 1 on level l - 1. Each triangle has its own
    bounding sphere (leaf_centre, leaf_radius) and plane (tri_normal, tri_offset: compiled.triangle_planes).
    A node is opened only while it may meet the cone closer than the nearest triangle found so far, nearer
    child first.
    """
    levels = len(level_start) - 1
    stack_level = np.empty(4 * levels + 8, dtype=np.int64)
    stack_node = np.empty(4 * levels + 8, dtype=np.int64)
    m = len(tri)
    for q in range(len(apex)):
        e0, e1, e2, x0, x1, x2, length, sin_d, cos_d = cone_to_sphere(apex, target, radius, q)
        if length <= radius[q]:
            out[q] = 0.0
            continue
        # Out to the sphere's near side: inside it the samples' clearance takes over (searching on to its far
        # side proved almost nothing more on the bunny, 0.2% of the rays, for a third more time).
        best = length - radius[q]
        hopeless = best - reach
        stack_level[0] = levels - 1
        stack_node[0] = 0
        top = 1
        while top > 0:
            top -= 1
            lv = stack_level[top]
            i = stack_node[top]
            if not sphere_in_cone(node_centre, node_radius, level_start[lv] + i, e0, e1, e2, x0, x1, x2, sin_d,
                                  cos_d, best):
                continue
            if lv == 0:
                for k in range(leaf * i, min(leaf * i + leaf, m)):
                    if not sphere_in_cone(leaf_centre, leaf_radius, k, e0, e1, e2, x0, x1, x2, sin_d, cos_d, best):
                        continue
                    dt = point_triangle_distance(e0, e1, e2, tri, k)
                    # The shadow last: only for the few triangles nearer than the nearest so far.
                    if dt < best and not triangle_kept_off(
                            e0, e1, e2, tri, k, tri_normal[k, 0], tri_normal[k, 1], tri_normal[k, 2], tri_offset[k],
                            points, first[q], count[q], length + radius[q], eps):
                        best = dt
                if best < hopeless:
                    break
                continue
            size = level_start[lv] - level_start[lv - 1]
            a, b = 2 * i, 2 * i + 1
            if b < size:
                # The nearer child on top of the stack: it is opened first and may prune the other.
                ga, gb = level_start[lv - 1] + a, level_start[lv - 1] + b
                da = (node_centre[ga, 0] - e0) ** 2 + (node_centre[ga, 1] - e1) ** 2 + (node_centre[ga, 2] - e2) ** 2
                db = (node_centre[gb, 0] - e0) ** 2 + (node_centre[gb, 1] - e1) ** 2 + (node_centre[gb, 2] - e2) ** 2
                if da < db:
                    a, b = b, a
                stack_level[top] = lv - 1
                stack_node[top] = a
                stack_level[top + 1] = lv - 1
                stack_node[top + 1] = b
                top += 2
            elif a < size:
                stack_level[top] = lv - 1
                stack_node[top] = a
                top += 1
        # A hair less than the nearest triangle's distance, for its rounding: relative to the lengths, and to
        # the coordinates' magnitude (the differences of large coordinates round at their scale).
        scale = max(abs(e0), abs(e1), abs(e2), abs(target[q, 0]), abs(target[q, 1]), abs(target[q, 2]))
        out[q] = 0.0 if best < hopeless else max(0.0, best - 1e-12 * (length + radius[q]) - 1e-14 * scale)


@njit(nogil=True, cache=True, error_model="numpy")
def shaft_pairs(apex, target, radius, points, first, count, eps, pair_start, pair_points, node_centre, node_radius,
                level_start, leaf_centre, leaf_radius, tri, leaf, tri_normal, tri_offset, candidates, out):
    """Each segment from apex[g] (g, 3) to pair_points[pair_start[g]:pair_start[g + 1]] (n, 3), samples of a
    patch (points[first[g]:][:count[g]], all within radius[g] of target[g]), decided exactly against the
    triangles of its shaft: out = 1 free, 2 blocked (the first hit nearer than its length less eps, as
    raycast.segments_free; Moeller-Trumbore in float64), 0 undecided.

    The shaft's triangles are those that may meet the cone from the apex tangent to the patch's sphere,
    nearer than the sphere's far side, and whose shadow from the apex may hold a sample
    (`triangle_kept_off`): every triangle any of its segments could hit but within eps / 2 of its end. A
    group whose shaft holds more than len(candidates) of them (or whose apex is in the sphere) is left
    undecided, for the rays. The tree as in `cone_stops`.
    """
    levels = len(level_start) - 1
    stack_level = np.empty(4 * levels + 8, dtype=np.int64)
    stack_node = np.empty(4 * levels + 8, dtype=np.int64)
    m = len(tri)
    most = len(candidates)
    for g in range(len(apex)):
        for j in range(pair_start[g], pair_start[g + 1]):
            out[j] = 0
        e0, e1, e2, x0, x1, x2, length, sin_d, cos_d = cone_to_sphere(apex, target, radius, g)
        if length <= radius[g]:
            continue
        far = length + radius[g]
        found = 0
        stack_level[0] = levels - 1
        stack_node[0] = 0
        top = 1
        while top > 0 and found <= most:
            top -= 1
            lv = stack_level[top]
            i = stack_node[top]
            if not sphere_in_cone(node_centre, node_radius, level_start[lv] + i, e0, e1, e2, x0, x1, x2, sin_d,
                                  cos_d, far):
                continue
            if lv == 0:
                for k in range(leaf * i, min(leaf * i + leaf, m)):
                    if not sphere_in_cone(leaf_centre, leaf_radius, k, e0, e1, e2, x0, x1, x2, sin_d, cos_d, far):
                        continue
                    if triangle_kept_off(e0, e1, e2, tri, k, tri_normal[k, 0], tri_normal[k, 1], tri_normal[k, 2],
                                         tri_offset[k], points, first[g], count[g], far, eps):
                        continue
                    if found < most:
                        candidates[found] = k
                    found += 1
                    if found > most:
                        break
                continue
            size = level_start[lv] - level_start[lv - 1]
            a, b = 2 * i, 2 * i + 1
            if a < size:
                stack_level[top] = lv - 1
                stack_node[top] = a
                top += 1
            if b < size:
                stack_level[top] = lv - 1
                stack_node[top] = b
                top += 1
        if found > most:
            continue
        for j in range(pair_start[g], pair_start[g + 1]):
            d0, d1, d2 = pair_points[j, 0] - e0, pair_points[j, 1] - e1, pair_points[j, 2] - e2
            seg = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
            limit = seg - eps
            if not limit > 0:
                out[j] = 1                       # raycast.segments_free: a segment within eps is free
                continue
            d0, d1, d2 = d0 / seg, d1 / seg, d2 / seg
            blocked = False
            for c in range(found):
                k = candidates[c]
                a0, a1, a2 = tri[k, 0, 0], tri[k, 0, 1], tri[k, 0, 2]
                f0, f1, f2 = tri[k, 1, 0] - a0, tri[k, 1, 1] - a1, tri[k, 1, 2] - a2
                s0, s1, s2 = tri[k, 2, 0] - a0, tri[k, 2, 1] - a1, tri[k, 2, 2] - a2
                h0, h1, h2 = d1 * s2 - d2 * s1, d2 * s0 - d0 * s2, d0 * s1 - d1 * s0
                det = f0 * h0 + f1 * h1 + f2 * h2
                if det == 0.0:
                    continue
                o0, o1, o2 = e0 - a0, e1 - a1, e2 - a2
                u = (o0 * h0 + o1 * h1 + o2 * h2) / det
                q0, q1, q2 = o1 * f2 - o2 * f1, o2 * f0 - o0 * f2, o0 * f1 - o1 * f0
                v = (d0 * q0 + d1 * q1 + d2 * q2) / det
                t = (s0 * q0 + s1 * q1 + s2 * q2) / det
                if u >= 0.0 and v >= 0.0 and u + v <= 1.0 and t > 0.0 and t < limit:
                    blocked = True
                    break
            out[j] = 2 if blocked else 1


@njit(inline="always", error_model="numpy")
def angle_to(x0, x1, x2, y0, y1, y2):
    """measurability._angle for one pair: the angle between unit x and y (|y| > 0; nan counts as 0)."""
    c = (x0 * y0 + x1 * y1 + x2 * y2) / math.sqrt(y0 * y0 + y1 * y1 + y2 * y2)
    if c != c:
        c = 1.0
    return math.acos(-1.0 if c < -1.0 else (1.0 if c > 1.0 else c))


@njit(inline="always", error_model="numpy")
def sphere_delta(rho, dist):
    """The half-angle a sphere of radius rho subtends at distance dist (pi from inside it)."""
    if dist <= rho:
        return math.pi
    s = rho / dist
    return math.asin(0.0 if not s > 0.0 else (1.0 if s > 1.0 else s))


@njit(nogil=True, cache=True, error_model="numpy")
def culled_blocks(kind, cpar, centre, radius, normal, cone, o, a, u, out_view, out_patch):
    """measurability.cull_patches' (view, patch) blocks that survive, in view-major order (np.nonzero's).

    cpar : (9,) float64, [lo, hi, top, bottom, cone_half, max_incidence, baseline, density_reach (inf: none), 0]
    centre, radius, normal, cone : the patches' spheres and normal cones; o, a, u : (b, 3) the views
    out_view, out_patch : (>= b * P,) int64. Returns how many blocks were written.
    """
    count = 0
    lo, hi, top, bottom, cone_half, max_inc, baseline, reach = (cpar[0], cpar[1], cpar[2], cpar[3], cpar[4],
                                                                 cpar[5], cpar[6], cpar[7])
    for b in range(len(o)):
        o0, o1, o2 = o[b, 0], o[b, 1], o[b, 2]
        a0, a1, a2 = a[b, 0], a[b, 1], a[b, 2]
        r0 = a1 * u[b, 2] - a2 * u[b, 1]
        r1 = a2 * u[b, 0] - a0 * u[b, 2]
        r2 = a0 * u[b, 1] - a1 * u[b, 0]
        k0, k1, k2 = o0 + baseline * r0, o1 + baseline * r1, o2 + baseline * r2
        for p in range(len(radius)):
            rho = radius[p]
            w0, w1, w2 = centre[p, 0] - o0, centre[p, 1] - o1, centre[p, 2] - o2
            dc = math.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
            delta = sphere_delta(rho, dc)
            if kind == TLS:
                if not (dc + rho >= lo and dc - rho <= hi):
                    continue
                zen = angle_to(0.0, 0.0, 1.0, w0, w1, w2)
                if not (zen + delta >= top and zen - delta <= math.pi - bottom):
                    continue
            else:
                zc = w0 * a0 + w1 * a1 + w2 * a2
                if not (zc + rho >= lo and zc - rho <= hi):
                    continue
                if not angle_to(a0, a1, a2, w0, w1, w2) <= cone_half + delta:
                    continue
            n0, n1, n2 = normal[p, 0], normal[p, 1], normal[p, 2]
            if not angle_to(n0, n1, n2, -w0, -w1, -w2) <= max_inc + (cone[p] + delta):
                continue
            if kind == TRIANGULATION:
                c0, c1, c2 = centre[p, 0] - k0, centre[p, 1] - k1, centre[p, 2] - k2
                dcam = math.sqrt(c0 * c0 + c1 * c1 + c2 * c2)
                if not angle_to(n0, n1, n2, -c0, -c1, -c2) <= max_inc + cone[p] + sphere_delta(rho, dcam):
                    continue
            if not dc - rho <= reach:
                continue
            out_view[count] = b
            out_patch[count] = p
            count += 1
    return count


@njit(inline="always", error_model="numpy")
def max_sin_elevation(s0, s1, s2, n0, n1, n2, tri, k, unit, at):
    """visibility_proofs.max_sin_elevation for one point s, unit normal n and triangle tri[k]; `unit` (3, 3) and
    `at` (3,) are scratch."""
    best = -np.inf
    for v in range(3):
        w0, w1, w2 = tri[k, v, 0] - s0, tri[k, v, 1] - s1, tri[k, v, 2] - s2
        length = math.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
        at[v] = length <= 0
        scale = 1.0 if at[v] else length
        unit[v, 0], unit[v, 1], unit[v, 2] = w0 / scale, w1 / scale, w2 / scale
        e = 0.0 if at[v] else unit[v, 0] * n0 + unit[v, 1] * n1 + unit[v, 2] * n2
        best = max(best, e)
    for i in range(3):
        j = (i + 1) % 3
        a0, a1, a2 = unit[i, 0], unit[i, 1], unit[i, 2]
        b0, b1, b2 = unit[j, 0], unit[j, 1], unit[j, 2]
        m0, m1, m2 = a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0
        ml = math.sqrt(m0 * m0 + m1 * m1 + m2 * m2)
        if not (ml > 1e-12 and not at[i] and not at[j]):
            continue
        h0, h1, h2 = m0 / ml, m1 / ml, m2 / ml
        nm = n0 * h0 + n1 * h1 + n2 * h2
        g0, g1, g2 = n0 - nm * h0, n1 - nm * h1, n2 - nm * h2
        ag = (a1 * g2 - a2 * g1) * h0 + (a2 * g0 - a0 * g2) * h1 + (a0 * g1 - a1 * g0) * h2
        gb = (g1 * b2 - g2 * b1) * h0 + (g2 * b0 - g0 * b2) * h1 + (g0 * b1 - g1 * b0) * h2
        if ag >= 0 and gb >= 0:
            c = 1.0 - nm * nm
            best = max(best, math.sqrt(0.0 if c < 0.0 else (1.0 if c > 1.0 else c)))
    v00, v01, v02 = tri[k, 0, 0], tri[k, 0, 1], tri[k, 0, 2]
    e10, e11, e12 = tri[k, 1, 0] - v00, tri[k, 1, 1] - v01, tri[k, 1, 2] - v02
    e20, e21, e22 = tri[k, 2, 0] - v00, tri[k, 2, 1] - v01, tri[k, 2, 2] - v02
    p0, p1, p2 = n1 * e22 - n2 * e21, n2 * e20 - n0 * e22, n0 * e21 - n1 * e20
    det = e10 * p0 + e11 * p1 + e12 * p2
    inv = 1.0 / det
    t0, t1, t2 = s0 - v00, s1 - v01, s2 - v02
    u = (t0 * p0 + t1 * p1 + t2 * p2) * inv
    q0, q1, q2 = t1 * e12 - t2 * e11, t2 * e10 - t0 * e12, t0 * e11 - t1 * e10
    v = (n0 * q0 + n1 * q1 + n2 * q2) * inv
    t = (e20 * q0 + e21 * q1 + e22 * q2) * inv
    if abs(det) > 1e-300 and u >= 0 and v >= 0 and u + v <= 1 and t > 0:
        return 1.0
    return best


@njit(nogil=True, cache=True, error_model="numpy")
def local_clearance(points, normals, faces, frame, sin_tau, limit, bins, node_centre, node_radius, level_start,
                    leaf_centre, leaf_radius, tri, leaf, tree_face, reach):
    """visibility_proofs.LocalClearance.of's reach (s, bins), filled in place (it starts at inf): for each
    sample, the triangle tree traversed with the same node and leaf tests, and each triangle that rises above
    the elevation limit within `limit` lowers the reach of the azimuth bins it spans to its distance (a hair
    less)."""
    levels = len(level_start) - 1
    stack_level = np.empty(4 * levels + 8, dtype=np.int64)
    stack_node = np.empty(4 * levels + 8, dtype=np.int64)
    unit = np.empty((3, 3))
    at = np.empty(3, dtype=np.bool_)
    xs = np.empty(3)
    ys = np.empty(3)
    angs = np.empty(3)
    m = len(tri)
    width = 2 * math.pi / bins
    tiny = 1e-12 * max(limit, 1e-300)
    for q in range(len(points)):
        s0, s1, s2 = points[q, 0], points[q, 1], points[q, 2]
        n0, n1, n2 = normals[q, 0], normals[q, 1], normals[q, 2]
        stack_level[0] = levels - 1
        stack_node[0] = 0
        top = 1
        while top > 0:
            top -= 1
            lv = stack_level[top]
            i = stack_node[top]
            g = level_start[lv] + i
            w0, w1, w2 = node_centre[g, 0] - s0, node_centre[g, 1] - s1, node_centre[g, 2] - s2
            r = node_radius[g]
            dist = math.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
            height = (w0 * n0 + w1 * n1 + w2 * n2) + r
            gap = dist - r
            if not (gap <= limit and height > 0 and (gap <= 0 or height > sin_tau * gap)):
                continue
            if lv > 0:
                size = level_start[lv] - level_start[lv - 1]
                for c in (2 * i, 2 * i + 1):
                    if c < size:
                        stack_level[top] = lv - 1
                        stack_node[top] = c
                        top += 1
                continue
            for k in range(leaf * i, min(leaf * i + leaf, m)):
                if tree_face[k] == faces[q]:
                    continue
                high = -np.inf
                for v in range(3):
                    h = (tri[k, v, 0] - s0) * n0 + (tri[k, v, 1] - s1) * n1 + (tri[k, v, 2] - s2) * n2
                    high = max(high, h)
                c0, c1, c2 = leaf_centre[k, 0] - s0, leaf_centre[k, 1] - s1, leaf_centre[k, 2] - s2
                lgap = math.sqrt(c0 * c0 + c1 * c1 + c2 * c2) - leaf_radius[k]
                if not (high > 0 and lgap <= limit and high > sin_tau * lgap):
                    continue
                d = point_triangle_distance(s0, s1, s2, tri, k)
                if not (d <= limit and high > sin_tau * d):
                    continue
                if not max_sin_elevation(s0, s1, s2, n0, n1, n2, tri, k, unit, at) > sin_tau:
                    continue
                # The triangle's azimuths around the sample, and the bins they span.
                over = False
                for v in range(3):
                    w0, w1, w2 = tri[k, v, 0] - s0, tri[k, v, 1] - s1, tri[k, v, 2] - s2
                    xs[v] = w0 * frame[q, 0, 0] + w1 * frame[q, 0, 1] + w2 * frame[q, 0, 2]
                    ys[v] = w0 * frame[q, 1, 0] + w1 * frame[q, 1, 1] + w2 * frame[q, 1, 2]
                    angs[v] = math.atan2(ys[v], xs[v])
                    over = over or math.hypot(xs[v], ys[v]) <= tiny
                pos = neg = True
                for v in range(3):
                    cr = xs[v] * ys[(v + 1) % 3] - ys[v] * xs[(v + 1) % 3]
                    pos = pos and cr >= 0
                    neg = neg and cr <= 0
                holds = pos or neg or over
                lo = hi = 0.0
                for v in range(3):
                    rel = (angs[v] - angs[0] + math.pi) % (2 * math.pi) - math.pi
                    if v == 0 or rel < lo:
                        lo = rel
                    if v == 0 or rel > hi:
                        hi = rel
                first = int(math.floor((angs[0] + lo + math.pi) / width))
                last = int(math.floor((angs[0] + hi + math.pi) / width))
                count = bins if holds else min(last - first + 1, bins)
                if holds:
                    first = 0
                # A hair less than the distance: numpy's, summed in another order, may round a few ulp lower.
                near = d * (1 - 1e-12)
                for b in range(count):
                    j = (first + b) % bins
                    if near < reach[q, j]:
                        reach[q, j] = near
