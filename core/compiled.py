"""Compiled kernels (numba), an optional accelerator: detected once, numpy where it is missing.

The measurability's per-pair and per-block work (culling the (view, patch) blocks, expanding the survivors into
(view, sample) pairs and testing each against the contract's constraints, the probes' proofs, the samples' local
clearance, Embree's rays in its own frame) is a few dozen flops an item that numpy spreads over a dozen temporaries of the chunk's size;
one loop does each in a pass, without the GIL (`core/kernels.py`), with the same answers as the numpy function
it stands for (the same float64 operations in the same order). The hierarchical proofs' exact shafts
(`kernels.cone_stops`) have no numpy twin: numpy sphere-traces a distance bound instead, which proves fewer
segments (the same matrix, more rays); nor has `kernels.shaft_pairs`, which decides what the shafts leave on
their few triangles in float64 (where a float32 ray would answer otherwise at a triangle's edge, a few pairs in
millions differ). `available()` says whether the kernels can run; `status()` says why not.
"""

from __future__ import annotations

import importlib.util
import math
import os
import sys
import threading

import numpy as np

# Set to 1 to keep the numpy path even where numba is installed (to compare the two, or to rule the kernels out).
DISABLE_VARIABLE = "SCAN_PLANNER_NO_NUMBA"

_STATUS = None
# The first load and the detection happen once, whichever thread asks first (the measurability's cells may).
_LOCK = threading.RLock()
# The kernels' module is loaded under this one name, whatever package imported core ("core" in the tests and
# the command line, the extension's package inside Blender): numba's disk cache records the module's name and
# imports it again when it loads a kernel, and one file must not be cached under two names.
KERNEL_MODULE = "scan_planner_kernels"
# Where numba caches the compiled kernels: None beside core/kernels.py (its __pycache__, the tests' and the
# command line's); the extension sets its user folder when Blender registers it (an installed extension's own
# folder is cleared at each upgrade and may be read-only).
CACHE_DIR = None


def kernels():
    """core/kernels.py as the module KERNEL_MODULE, loaded once (ImportError where numba is missing)."""
    path = os.path.join(os.path.dirname(os.path.abspath(__file__)), "kernels.py")
    module = sys.modules.get(KERNEL_MODULE)
    if module is not None and module.__file__ == path:
        return module
    with _LOCK:
        module = sys.modules.get(KERNEL_MODULE)
        if module is None or module.__file__ != path:   # none yet, or another copy's (an older version's)
            spec = importlib.util.spec_from_file_location(KERNEL_MODULE, path)
            module = importlib.util.module_from_spec(spec)
            from numba.core import config             # ImportError where numba is missing
            # numba picks each kernel's cache folder when it decorates it: ours only, set around the load (the
            # setting is numba's, for the whole process: a kernel another thread decorates meanwhile would
            # take ours too).
            saved = config.CACHE_DIR
            config.CACHE_DIR = CACHE_DIR or saved
            try:
                spec.loader.exec_module(module)
            finally:
                config.CACHE_DIR = saved
            sys.modules[KERNEL_MODULE] = module        # only once whole: no thread sees it half made
    return module


def unload():
    """Forget the loaded kernels and the detection (the extension unregistered: an upgrade in the same session
    loads its own)."""
    global _STATUS
    with _LOCK:
        sys.modules.pop(KERNEL_MODULE, None)
        _STATUS = None


def status():
    """(available, message): whether the numba kernels can be used; detected once."""
    global _STATUS
    if _STATUS is not None:
        return _STATUS
    with _LOCK:
        if _STATUS is not None:
            return _STATUS
        if os.environ.get(DISABLE_VARIABLE, "") not in ("", "0"):
            _STATUS = (False, f"compiled kernels turned off ({DISABLE_VARIABLE} is set): numpy")
        else:
            try:
                kernels()                 # compiles nothing yet: each kernel compiles (or loads) at first use
                _STATUS = (True, "compiled kernels (numba)")
            except Exception as exc:  # ImportError, or an llvmlite that does not load
                _STATUS = (False, f"compiled kernels need the package numba ({exc.__class__.__name__}: {exc}): "
                                  "numpy, slower")
        return _STATUS


def available() -> bool:
    """Whether the numba kernels can be used."""
    return status()[0]


def sensor_parameters(sensor, margin=None):
    """(kind, par (10,) float64): the sensor's tests as `kernels.pair_passes` takes them, from the same
    expressions as measurability.pair_constraints."""
    k = kernels()
    lo, hi = map(float, sensor.range)
    cos_top = cos_bottom = tan_h = tan_v = 0.0
    if sensor.type == "tls":
        kind = k.TLS
        top, bottom = (math.radians(float(x)) for x in sensor.vertical_fov)
        cos_top, cos_bottom = math.cos(top), math.cos(math.pi - bottom)
    else:
        kind = k.TRIANGULATION if sensor.type == "triangulation" else k.FRUSTUM
        tan_h, tan_v = (math.tan(x) for x in sensor.planning_half_angles(margin))
    par = np.array([lo, hi, math.cos(math.radians(float(sensor.max_incidence))), cos_top, cos_bottom, tan_h, tan_v,
                    float(sensor.baseline or 0.0), float(sensor.angular_step or 0.0),
                    float(sensor.min_density) if sensor.min_density else 0.0])
    return kind, par


def pair_constraints(sensor, p, n, o, a, u, margin=None):
    """measurability.pair_constraints by the kernel: (k,) bool for rows of p, n, o, a, u (k, 3); a and u may be
    None for a TLS."""
    pairs_pass = kernels().pairs_pass
    kind, par = sensor_parameters(sensor, margin)
    if a is None:
        a = u = np.zeros_like(o)
    return pairs_pass(kind, par, *(np.ascontiguousarray(x, dtype=np.float64) for x in (p, n, o, a, u)))


def block_survivors(sensor, margin, vi, pi, patches, p, n, o, a, u, split=None, pos=None, prover=None,
                    sorted_samples=None):
    """The (view, row, block) of the pairs of blocks (vi, pi) that pass the contract's tests, and how many
    pairs of split blocks were dropped as hidden (prover.sub_state) before them.

    Parameters
    ----------
    vi, pi : (k,) int the blocks' views and patches; patches : measurability.Patches
    p, n : (s, 3) samples; o, a, u : (v, 3) views
    split : (k,) bool or None, blocks whose sub-patches were probed; pos : (k,) their positions; prover :
        occlusion.BlockProofs (its sub_state and sub.of_sample)
    sorted_samples : (p[patches.order], n[patches.order]) when the caller keeps them across calls

    Returns
    -------
    view, row, block : (m,) int64, block indexing vi; hidden : int
    """
    kernel = kernels().block_survivors
    kind, par = sensor_parameters(sensor, margin)
    vi = np.ascontiguousarray(vi, dtype=np.int64)
    pi = np.ascontiguousarray(pi, dtype=np.int64)
    total = int(patches.size[pi].sum())
    out = [np.empty(total, dtype=np.int64) for _ in range(3)]
    if split is None or prover is None or prover.sub is None:
        split = np.zeros(len(vi), dtype=np.bool_)
        pos = np.zeros(len(vi), dtype=np.int64)
        sub_state = np.zeros((1, 1), dtype=np.int8)          # never read: no block is split
        of_sample = np.zeros(1, dtype=np.int64)
    else:
        sub_state, of_sample = prover.sub_state, prover.sub.of_sample
    ps, ns = sorted_samples if sorted_samples is not None else (p[patches.order], n[patches.order])
    count, hidden = kernel(kind, par, vi, pi, patches.order, patches.start, patches.size, ps, ns, o, a, u,
                           np.ascontiguousarray(split, dtype=np.bool_), np.ascontiguousarray(pos, dtype=np.int64),
                           sub_state, of_sample, *out)
    return out[0][:count], out[1][:count], out[2][:count], int(hidden)


def flat_tree(tree):
    """A core/triangle_tree.TriangleTree's arrays as kernels.cone_stops takes them (level by level in one
    array): (node_centre, node_radius, level_start, leaf_centre, leaf_radius, tri, leaf)."""
    from .triangle_tree import LEAF
    sizes = np.array([len(r) for r in tree.radius], dtype=np.int64)
    return (np.ascontiguousarray(np.concatenate(tree.centre)), np.concatenate(tree.radius),
            np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64), np.ascontiguousarray(tree.leaf_centre),
            np.ascontiguousarray(tree.leaf_radius), np.ascontiguousarray(tree.tri), LEAF)


def triangle_planes(flat):
    """((m, 3), (m,)) each triangle of `flat` (`flat_tree`, in its order)'s plane: the normal (b - a) x (c - a),
    not unit, and its offset normal . a."""
    tri = flat[5]
    normal = np.ascontiguousarray(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]))
    return normal, np.einsum("ij,ij->i", normal, tri[:, 0])


def cone_stops(flat, planes, apex, target, radius, points, first, count, eps, reach=math.inf):
    """(q,) how far from each apex (q, 3) every segment to a sample of its patch (points[first[q]:][:count[q]],
    points (s, 3), first and count (q,), all within radius (q,) of target (q, 3)) is free of the triangles of
    `flat` (`flat_tree`, with `triangle_planes`) but for its last eps / 2; 0 where a triangle lies nearer than
    the sphere's near side less `reach` (the samples' clearance limit: no pair of the block could be proven
    then): kernels.cone_stops."""
    out = np.empty(len(apex))
    f64 = lambda x: np.ascontiguousarray(x, dtype=np.float64)
    i64 = lambda x: np.ascontiguousarray(x, dtype=np.int64)
    kernels().cone_stops(f64(apex), f64(target), f64(radius), f64(points), i64(first), i64(count), float(eps),
                         float(reach), *flat, *planes, out)
    return out


def shaft_pairs(flat, planes, apex, target, radius, points, first, count, eps, pair_start, pair_points,
                max_triangles):
    """(n,) int8 each segment of group g (from apex[g] (g, 3) to pair_points[pair_start[g]:pair_start[g + 1]]
    (n, 3), samples of a patch: points[first[g]:][:count[g]] of points (s, 3), all within radius (g,) of
    target (g, 3)) decided against the triangles of its shaft, where it holds at most `max_triangles`:
    1 free, 2 blocked, 0 undecided (kernels.shaft_pairs)."""
    out = np.empty(len(pair_points), dtype=np.int8)
    f64 = lambda x: np.ascontiguousarray(x, dtype=np.float64)
    i64 = lambda x: np.ascontiguousarray(x, dtype=np.int64)
    kernels().shaft_pairs(f64(apex), f64(target), f64(radius), f64(points), i64(first), i64(count), float(eps),
                          i64(pair_start), f64(pair_points), *flat, *planes, np.empty(max_triangles, dtype=np.int64),
                          out)
    return out


def culled_blocks(sensor, patches, o, a, u, margin=None):
    """measurability.cull_patches by the kernel, as the blocks that survive: (view (k,), patch (k,)) int64 in
    view-major order, what np.nonzero of cull_patches' (b, P) gives."""
    k = kernels()
    kind, _ = sensor_parameters(sensor, margin)
    lo, hi = map(float, sensor.range)
    top = bottom = cone_half = 0.0
    if sensor.type == "tls":
        top, bottom = (math.radians(float(x)) for x in sensor.vertical_fov)
    else:
        th, tv = sensor.planning_half_angles(margin)
        cone_half = math.atan(math.hypot(math.tan(th), math.tan(tv)))
    reach = 1.0 / (float(sensor.angular_step) * float(sensor.min_density)) if sensor.min_density else math.inf
    cpar = np.array([lo, hi, top, bottom, cone_half, math.radians(float(sensor.max_incidence)),
                     float(sensor.baseline or 0.0), reach, 0.0])
    n = len(o) * len(patches.radius)
    view, patch = np.empty(n, dtype=np.int64), np.empty(n, dtype=np.int64)
    count = k.culled_blocks(kind, cpar, patches.centre, patches.radius, patches.normal, patches.cone,
                            *(np.ascontiguousarray(x, dtype=np.float64) for x in (o, a, u)), view, patch)
    return view[:count], patch[:count]
