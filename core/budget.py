"""The memory a planning run needs, estimated before it starts, and the memory the process may use.

`check(mesh, settings, caster)` refuses a run whose estimated peak does not
fit in the memory available to the process (PlanTooLarge, a PlanInputError:
exit status 2 in the command line, a report in Blender), with the estimate and
the sizes that would fit; otherwise it returns a `Budget` whose `check_pairs`
keeps the measurability matrix to what the memory allows while it is built.

The estimate (`estimate`) is arithmetic on the sizes: s samples, v candidates,
F faces and the measurable pairs nnz = fill x s x v. Every term is the size of
the arrays a stage of `core` makes, named below with the code that makes them
(bytes per sample, per candidate, per pair, per face, plus constants for the
blocked and chunked loops), checked against measured resident peaks: on the
bunny, Suzanne and a room, 10 runs of 2 to 32 M measurable pairs, every
solver and both ray casters, the estimate was 1.5-2.7x the measured peak
above the run's start (1.5-2x at the largest sizes; the covering terms are
taken at the most any run needed, RESERVE_BYTES and FRAGMENTATION on top).

The fill is unknown before the matrix exists. A run that fits even with every
pair measurable (fill 1) starts at once. Otherwise a pilot (`pilot`, 0.1-0.3
s) generates a few hundred candidates with the run's own method, draws a few
thousand area-uniform surface points and applies the contract's cheap tests
(range, field of view, incidence, density; `measurability.pair_constraints`)
to every pair, then casts the visibility rays of at most PILOT_RAYS of the
pairs that pass. The fill bound used is
FILL_MARGIN x (cheap share + 3 standard errors) x (visible share + 3 standard
errors): an estimate with a margin, not a proof (a few thousand pairs cannot
be one); without visibility the bound was 4x the fill in a room, whose walls
hide each other. Should the real matrix grow past what the memory holds all
the same, `Budget.check_pairs` stops the measurability stage with the same
kind of message before the matrix is assembled, so no run outgrows it.

Available memory (`available_memory`): the least of the machine's available
memory (/proc/meminfo MemAvailable, else the physical memory), the headroom
under the process's address-space and data limits (RLIMIT_AS, RLIMIT_DATA
against VmSize, VmData) and under its cgroup's memory limit, where present.

Units: bytes; sizes are counts.
"""

from __future__ import annotations

import inspect
import math
import os
import sys
from dataclasses import dataclass, field

import numpy as np

from . import candidates as candidates_mod
from . import measurability, occlusion, registration, sampling
from .covering import exact as exact_mod
from .covering import local_search
from .errors import PlanTooLarge
from .raycast import segments_free

MB = 1_000_000
GB = 1_000_000_000

# -- what stays alive between stages ---------------------------------------------------------------------
SAMPLE_BYTES = 64            # SurfaceSamples: points, normals (3 float64 each), weights (float64), faces (int64)
CANDIDATE_BYTES = 72         # Candidates: position, direction, up (3 float64 each)
MATRIX_PAIR_BYTES = 4        # SparseBoolMatrix.indices, int32 ...
MATRIX_COLUMN_BYTES = 8      # ... and indptr, int64 a column

# -- sampling (sampling.sample_surface) ------------------------------------------------------------------
# Dense points drawn per sample: the sampler's own default, so the estimate follows the code.
OVERSAMPLE = inspect.signature(sampling.sample_surface).parameters["oversample"].default
# uniform_points' peak per dense point: the random draws and faces (4 x 8), the (n, 3, 3) triangle gather
# (72), three (n, 3) temporaries (72) and the points (24); measured 169 B.
DENSE_POINT_BYTES = 200
SAMPLING_FACE_BYTES = 16     # the faces' cumulative areas and their search

# -- candidates (candidates.generate) --------------------------------------------------------------------
CANDIDATE_OVERSAMPLE = 4     # normal_offset samples its base points with oversample=4
# footprint_frames: per point its cell key, order and the cells' runs (NeighbourCells, ~10 int64), its 13
# sums and the (3, 3) moments, projector and eigenvectors (~400 B) ...
NEIGHBOUR_POINT_BYTES = 500
# ... then either dense blocks of 1,000,000 distances (the (k, n, 3) difference, its norm, the float mask:
# ~64 B an entry), or the pairs of 4,096 points at a time against their 27 neighbour cells (indices,
# shifts, both points, their difference and the 13 weighted columns: ~240 B a pair). The sparse path is
# taken only when the neighbourhoods hold at most 1/8 of all pairs (candidates._footprint_sums).
FOOTPRINT_DENSE_BYTES = 64 * 1_000_000
FOOTPRINT_CHUNK_POINTS = 4096
FOOTPRINT_PAIR_BYTES = 240
FOOTPRINT_SPARSE_SHARE = 1 / 8
FOOTPRINT_SHARE_MARGIN = 1.5
VIEW_SPHERE_BYTES = 200      # view_sphere: directions, positions and up vectors with their temporaries
# tripod_grid: 4 grid points a candidate, 26 probe rays each (classify_points: origins, directions, limits,
# hits, the backend's own copies and, for Blender's BVH, Python lists of every coordinate); measured
# 31 kB (Embree) to 44 kB (BVH) a candidate ...
TRIPOD_BYTES = 48_000
# ... and clear_of's triangles, centres and radii with the distances to the nearby ones (~500 B a face).
TRIPOD_FACE_BYTES = 500

# -- measurability (measurability.compute) ---------------------------------------------------------------
PATCH_BUILD_BYTES = 250      # build_patches: cells, keys, the order and the gathered points and normals
PATCH_BYTES = 24             # Patches kept: the order and the per-patch spheres and cones
# The loop's working set: a culling block of 250,000 (view, patch) entries (~200 B each) or a chunk of
# 100,000 (view, sample) pairs through the exact tests and the rays (~600 B each, the BVH's lists
# included); measured 40 MB (traced), 60 MB resident.
MEASURE_LOOP_BYTES = 80 * MB
LOOP_PAIR_BYTES = 8          # the pairs found so far: a row and a column, int32 each
# occlusion.BlockProofs: an int8 state per (position, patch) and per (position, octant of a patch), each at
# most MAX_BLOCK_STATES; positions taken as v, patches as s / 8 and octants as s / 2 (more than build_patches
# and split_patches make).
BLOCK_STATE_PATCH_SHARE = 1 / 8
BLOCK_STATE_OCTANT_SHARE = 1 / 2
# ... and the occluders' boundary rasters, at most MAX_RASTERS of RASTER_CELLS^2 float32; and the probes'
# discs, an int32 triangle and a float32 radius per (position, patch) while they fit MAX_DISC_STATES.
RASTER_BYTES = 4 * occlusion.MAX_RASTERS * occlusion.RASTER_CELLS ** 2
DISC_BYTES = 8
# mesh.occluders: each triangle's plane, region and corners (112 B) and its boundary pieces.
OCCLUDER_FACE_BYTES = 200
# The hierarchical proofs (measurability.auto_method picks them on the BVH tree at scale): the distance bound,
# the triangle tree and each sample's clearance with their temporaries, measured 200-270 MB above culling on
# the bunny at 2,000^2 to 10,000^2 (benchmarks/hierarchical.py's +MB); and a float32 stop per (position,
# patch of about 8 samples: s / 6.3 patches measured on a sphere), taken as v x s / 6.
HIERARCHICAL_BYTES = 320 * MB
HIERARCHICAL_BLOCK_SHARE = 4 / 6
# Assembling the matrix: the lists and their concatenation (8 + 8), from_pairs' int64 keys and their
# temporaries (8 + 8) and the int32 result (4).
ASSEMBLY_PAIR_BYTES = 36

# -- covering (covering.solve and registration.RegistrationGraph) ----------------------------------------
# col_of_entry, the by-row transpose (int32) and stable_order's radix permutations (int64): measured 24.0 B
# a pair for greedy (Suzanne at 5,000 and 10,000 squared, the bunny at 10,000 squared and 40,000 x 2,000).
COVER_PAIR_BYTES = 26
# With the registration graph, block_overlaps also gathers the entries of every row a batch of candidates
# measures (the columns, their local rows and slots: ~36 B each; nearly every entry when a batch's rows are
# most rows): measured 24.0-36.1 B a pair (the most at 40,000 x 2,000), at most ~48.
GRAPH_PAIR_BYTES = 40
COVER_ROW_BYTES = 64         # per-row state: coverable mask, cover counts, the transpose's row pointers
COVER_COLUMN_BYTES = 64      # per-column state: costs, gains, chosen and labels
# block_overlaps: the dense float32 operands of one chunk of rows (BLOCK_ENTRIES entries together) and, for
# the components' EXPANSION_BATCH candidates, the (batch, v) overlaps and their product's result.
BLOCK_BYTES = 4 * registration.BLOCK_ENTRIES
BLOCK_COLUMN_BYTES = 2 * 4 * registration.EXPANSION_BATCH
# RegistrationGraph._bits (v x s / 8 bytes) with the AND and popcount temporaries of one overlap count; made
# only when a column's sparse count (the degrees of its rows, ~fill^2 v s) would cost more than 12 v s / 64:
# a fill above 0.43 on average; counted from 12 / 64 on, since columns differ.
BITS_FILL = 12 / 64
BITS_COPIES = 4
# best and exact's local search: each allowed column's rows as a Python list of ints (8 B slot + 28 B int;
# the core problem's columns, measured ~9 B a matrix pair on Suzanne at 10,000 squared), the cached row
# entries (int32), the dense 0/1 matrix when it is small, Python objects per row and column.
LOCAL_SEARCH_PAIR_BYTES = 20
ROW_CACHE_BYTES = 4 * local_search.ROW_CACHE_ENTRIES
LOCAL_SEARCH_ITEM_BYTES = 300
# HiGHS (best's LP bound, exact's IPs) only gets instances up to HIGHS_MAX_ENTRIES entries; measured ~35 B
# an entry for its model and presolve.
HIGHS_PAIR_BYTES = 60
# sigma of the plan's views (registration.sigma_matrix: a (k, s) float32 membership, 4 B an entry); k is not
# known before covering: a cover needs about coverable / (fill x s) x log views, at most 1 / fill of them
# disjoint; taken as 64 + 16 / fill, at most v.
PLAN_VIEWS_MIN, PLAN_VIEWS_PER_FILL = 64, 16

# -- after the run: the scene and the outputs (addon.planning.apply, the matrix dump) ----------------------
OUTPUT_PAIR_BYTES = 8        # the compressed npz in memory and its copy (at most the raw indices each)
OUTPUT_SAMPLE_BYTES = 250    # the coverage colours' KD-tree of the samples (Python lists)
OUTPUT_FACE_BYTES = 300      # the face centres and per-loop colours
# The command line's --render: Workbench's offscreen buffers and EGL context at 1280 x 960 (measured 244 MB).
RENDER_BYTES = 300 * MB

# What the model leaves out (the render, Python objects, the pilot, the allocator's slack), and the share
# of fragmentation on top of the largest stage.
RESERVE_BYTES = 200 * MB
FRAGMENTATION = 1.15
# Under an address-space or data limit, each worker thread still to start: an 8 MB stack and a 64 MB arena.
THREAD_VM_BYTES = 72 * MB
# numpy's brute-force ray caster works in chunks of `chunk` (ray, face) entries of ~160 B.
NUMPY_CAST_ENTRY_BYTES = 160

# -- the pilot -------------------------------------------------------------------------------------------
PILOT_SAMPLES = 1024
PILOT_CANDIDATES = {"normal-offset": 256, "view-sphere": 256, "tripod-grid": 32}
PILOT_BLOCK = 32             # candidates tested together (32 x 1,024 pairs)
PILOT_RAYS = 4096            # passing pairs whose visibility is cast (twice for triangulation)
FILL_MARGIN = 1.10
PILOT_SEED = 104_729


@dataclass(frozen=True)
class Shape:
    """What the estimate needs besides the sizes: how the run generates, casts and covers.

    Attributes
    ----------
    method : str, candidate method (candidates.METHODS)
    solver : str, covering solver (covering.SOLVERS)
    threshold : float, t_r (> 0: the registration graph is built)
    footprint : bool, normal-offset candidates get footprint normals (the sensor has a field of view)
    footprint_share : float, share of all candidate pairs in the footprint's neighbour cells (the pilot's;
        unknown: FOOTPRINT_SPARSE_SHARE, the most the sparse path takes)
    cast_bytes : float, bytes of one ray-casting call's working set beyond the rays (numpy backend)
    caster : str, the ray caster's name ('bvh': the measurability's proofs at scale, measurability.auto_method)
    thread_safe : bool, the caster may be shared between threads (the measurability's view cells then run on
        measurability.workers_for threads, each with its own loop's working set)
    holds_gil : bool, the caster's rays hold the GIL (measurability.workers_for)
    """

    method: str
    solver: str
    threshold: float
    footprint: bool = True
    footprint_share: float = FOOTPRINT_SPARSE_SHARE
    cast_bytes: float = 0.0
    caster: str = ""
    thread_safe: bool = False
    holds_gil: bool = False


@dataclass(frozen=True)
class Estimate:
    """Peak memory of a run above the process's use at its start.

    Attributes
    ----------
    samples, candidates, faces : int
    fill : float in [0, 1], measurable pairs / (samples x candidates) assumed
    pairs : float, measurable pairs assumed (fill x samples x candidates)
    stages : dict str -> float, bytes of each stage's peak (before RESERVE and FRAGMENTATION)
    peak : float, bytes: RESERVE_BYTES + FRAGMENTATION x the largest stage
    """

    samples: int
    candidates: int
    faces: int
    fill: float
    pairs: float
    stages: dict
    peak: float

    @property
    def largest(self) -> str:
        return max(self.stages, key=self.stages.get)


def stage_bytes(shape: Shape, samples: int, candidates: int, faces: int, pairs: float) -> dict:
    """Bytes at the peak of each stage for s samples, v candidates, F faces and `pairs` measurable pairs.

    Returns
    -------
    dict with keys 'sampling', 'candidates', 'measurability', 'covering', 'outputs' (float bytes)
    """
    s, v, f, nnz = float(samples), float(candidates), float(faces), float(pairs)
    kept_samples = SAMPLE_BYTES * s
    kept_views = CANDIDATE_BYTES * v
    out = {"sampling": DENSE_POINT_BYTES * OVERSAMPLE * s + SAMPLING_FACE_BYTES * f}

    if shape.method == "normal-offset":
        cand = CANDIDATE_OVERSAMPLE * DENSE_POINT_BYTES * v + SAMPLE_BYTES * v
        if shape.footprint:
            # The pilot's share, 1.5x for its few points; clearly above 1/8 the dense path alone is taken.
            share = float(shape.footprint_share)
            sparse = 0.0 if share > FOOTPRINT_SHARE_MARGIN * FOOTPRINT_SPARSE_SHARE else \
                FOOTPRINT_PAIR_BYTES * min(v, FOOTPRINT_CHUNK_POINTS) * v \
                * min(FOOTPRINT_SHARE_MARGIN * share, FOOTPRINT_SPARSE_SHARE)
            cand += NEIGHBOUR_POINT_BYTES * v + max(FOOTPRINT_DENSE_BYTES, sparse)
    elif shape.method == "tripod-grid":
        cand = TRIPOD_BYTES * v + TRIPOD_FACE_BYTES * f
    else:
        cand = VIEW_SPHERE_BYTES * v
    out["candidates"] = kept_samples + cand + shape.cast_bytes

    kept = kept_samples + kept_views + PATCH_BYTES * s
    measure_method = measurability.auto_method(shape.caster, s, v, with_mesh=True)
    blocks = BLOCK_STATE_PATCH_SHARE * v * s
    states = min(blocks, occlusion.MAX_BLOCK_STATES) \
        + min(BLOCK_STATE_OCTANT_SHARE * v * s, occlusion.MAX_BLOCK_STATES) + RASTER_BYTES + OCCLUDER_FACE_BYTES * f
    states += DISC_BYTES * min(blocks, occlusion.MAX_DISC_STATES)
    if measure_method == "hierarchical":
        states += HIERARCHICAL_BYTES + HIERARCHICAL_BLOCK_SHARE * v * s
    loops = measurability.workers_for(shape.thread_safe, s, v, measure_method, shape.holds_gil) \
        * (MEASURE_LOOP_BYTES + shape.cast_bytes)
    out["measurability"] = kept_samples + kept_views + max(
        PATCH_BUILD_BYTES * s,
        PATCH_BYTES * s + loops + LOOP_PAIR_BYTES * nnz + states,
        PATCH_BYTES * s + ASSEMBLY_PAIR_BYTES * nnz + states)      # the states live until the matrix is made

    matrix = MATRIX_PAIR_BYTES * nnz + MATRIX_COLUMN_BYTES * v
    fill = nnz / max(s * v, 1.0)
    graph = shape.threshold > 0 and shape.solver != "greedy"
    cover = (GRAPH_PAIR_BYTES if graph else COVER_PAIR_BYTES) * nnz + COVER_ROW_BYTES * s + COVER_COLUMN_BYTES * v
    if graph:
        cover += BLOCK_BYTES + BLOCK_COLUMN_BYTES * v
        if fill > BITS_FILL:
            cover += BITS_COPIES * v * 8.0 * math.ceil(s / 64)
    if shape.solver in ("best", "exact"):
        cover += (LOCAL_SEARCH_PAIR_BYTES * nnz + ROW_CACHE_BYTES
                  + min(s * v, float(local_search.DENSE_ENTRIES)) + LOCAL_SEARCH_ITEM_BYTES * (s + v))
        if nnz <= exact_mod.HIGHS_MAX_ENTRIES:
            cover += HIGHS_PAIR_BYTES * nnz
    views = min(v, PLAN_VIEWS_MIN + PLAN_VIEWS_PER_FILL / max(fill, 1e-9))
    sigma = 4.0 * views * s
    out["covering"] = kept + matrix + max(cover, sigma)
    out["outputs"] = (kept_samples + kept_views + matrix + OUTPUT_PAIR_BYTES * nnz
                      + OUTPUT_SAMPLE_BYTES * s + OUTPUT_FACE_BYTES * f + RENDER_BYTES)
    return out


def estimate(shape: Shape, samples: int, candidates: int, faces: int, fill: float,
             pairs: float | None = None) -> Estimate:
    """The peak of a run of `samples` x `candidates` on `faces` faces whose matrix has fill `fill`.

    `pairs` overrides fill x samples x candidates (the measurable pairs).
    """
    total = max(float(samples) * float(candidates), 1.0)
    fill = float(min(max(fill, 0.0), 1.0)) if pairs is None else float(pairs) / total
    nnz = fill * total if pairs is None else float(pairs)
    stages = stage_bytes(shape, samples, candidates, faces, nnz)
    peak = RESERVE_BYTES + FRAGMENTATION * max(stages.values())
    return Estimate(int(samples), int(candidates), int(faces), fill, nnz, stages, peak)


# -- what the process may use ----------------------------------------------------------------------------
@dataclass(frozen=True)
class Available:
    """Bytes the process may still allocate, and what limits it.

    Attributes
    ----------
    bytes : float or None, None when nothing could be read (the check is then skipped)
    source : str, e.g. 'available memory', 'address-space limit (ulimit -v)'
    all : dict str -> float, every limit that was found
    """

    bytes: float | None
    source: str
    all: dict = field(default_factory=dict)


def _proc_number(path: str, key: str) -> float | None:
    """The number of a 'Key:  123 kB' (or 'Key:  123') line of a /proc file, or None."""
    try:
        with open(path) as fh:
            for line in fh:
                if line.startswith(key + ":"):
                    return float(line.split()[1])
    except (OSError, ValueError, IndexError):
        return None
    return None


def _proc_kib(path: str, key: str) -> float | None:
    """A 'Key:  123 kB' value of a /proc file in bytes, or None."""
    value = _proc_number(path, key)
    return None if value is None else 1024.0 * value


def _read_number(path: str) -> float | None:
    try:
        with open(path) as fh:
            text = fh.read().strip()
        return None if text in ("", "max") else float(text)
    except (OSError, ValueError):
        return None


def _cgroup_headroom() -> float | None:
    """Bytes left under the process's cgroup memory limit (v2 memory.max or v1 limit_in_bytes), or None."""
    try:
        with open("/proc/self/cgroup") as fh:
            lines = fh.read().splitlines()
    except OSError:
        return None
    for line in lines:
        parts = line.split(":", 2)
        if len(parts) != 3:
            continue
        hierarchy, controllers, path = parts
        if hierarchy == "0" and controllers == "":
            roots, names = ["/sys/fs/cgroup", "/sys/fs/cgroup/unified"], ("memory.max", "memory.current",
                                                                          "inactive_file")
        elif "memory" in controllers.split(","):
            roots, names = ["/sys/fs/cgroup/memory"], ("memory.limit_in_bytes", "memory.usage_in_bytes",
                                                       "total_inactive_file")
        else:
            continue
        limit_name, usage_name, cache_key = names
        for root in roots:
            for folder in (os.path.join(root, path.lstrip("/")), root):      # inside a container: its root
                limit = _read_number(os.path.join(folder, limit_name))
                if limit is None or limit >= 2.0 ** 60:
                    continue
                usage = _read_number(os.path.join(folder, usage_name)) or 0.0
                # The usage counts the page cache; its inactive part is given back before the limit bites.
                cache = _stat_value(os.path.join(folder, "memory.stat"), cache_key) or 0.0
                return max(limit - usage + min(cache, usage), 0.0)
    return None


def _stat_value(path: str, key: str) -> float | None:
    """The value of a 'key value' line of a cgroup memory.stat file, or None."""
    try:
        with open(path) as fh:
            for line in fh:
                name, _, value = line.partition(" ")
                if name == key:
                    return float(value)
    except (OSError, ValueError):
        return None
    return None


def _physical_memory() -> float | None:
    """Available (or, failing that, total) physical memory where /proc/meminfo is missing."""
    if sys.platform == "win32":
        try:
            import ctypes

            class _Status(ctypes.Structure):
                _fields_ = [("length", ctypes.c_ulong), ("load", ctypes.c_ulong),
                            ("total_phys", ctypes.c_ulonglong), ("avail_phys", ctypes.c_ulonglong),
                            ("total_page", ctypes.c_ulonglong), ("avail_page", ctypes.c_ulonglong),
                            ("total_virtual", ctypes.c_ulonglong), ("avail_virtual", ctypes.c_ulonglong),
                            ("avail_extended", ctypes.c_ulonglong)]

            status = _Status()
            status.length = ctypes.sizeof(_Status)
            if ctypes.windll.kernel32.GlobalMemoryStatusEx(ctypes.byref(status)):
                return float(status.avail_phys)
        except (OSError, AttributeError, ValueError):
            return None
        return None
    for name in ("SC_AVPHYS_PAGES", "SC_PHYS_PAGES"):
        try:
            pages = os.sysconf(name)
            if pages > 0:
                return float(pages) * float(os.sysconf("SC_PAGE_SIZE"))
        except (ValueError, OSError, AttributeError):
            continue
    return None


def _thread_reserve() -> float:
    """Address space the worker threads not started yet will take: THREAD_VM_BYTES for each CPU beyond the
    process's threads (Embree and BLAS start one a CPU; each has a stack and reserves a malloc arena)."""
    running = _proc_number("/proc/self/status", "Threads") or 1.0
    return THREAD_VM_BYTES * max((os.cpu_count() or 1) - running, 0.0)


def available_memory() -> Available:
    """The bytes this process may still allocate: the least of the limits found (see the module docstring)."""
    found = {}
    avail = _proc_kib("/proc/meminfo", "MemAvailable")
    if avail is None:
        avail = _physical_memory()
    if avail is not None:
        found["available memory"] = avail
    try:
        import resource
    except ImportError:         # Windows
        resource = None
    if resource is not None:
        for limit, status_key, name in ((resource.RLIMIT_AS, "VmSize", "address-space limit (ulimit -v)"),
                                        (getattr(resource, "RLIMIT_DATA", None), "VmData",
                                         "data-segment limit (ulimit -d)")):
            if limit is None:
                continue
            try:
                soft = resource.getrlimit(limit)[0]
            except (OSError, ValueError):
                continue
            if soft == resource.RLIM_INFINITY or soft < 0:
                continue
            used = _proc_kib("/proc/self/status", status_key) or 0.0
            found[name] = max(float(soft) - used - _thread_reserve(), 0.0)
    cgroup = _cgroup_headroom()
    if cgroup is not None:
        found["cgroup memory limit"] = cgroup
    if not found:
        return Available(None, "unknown", {})
    source = min(found, key=found.get)
    return Available(found[source], source, found)


# -- the pilot -------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Pilot:
    """What a small run says about the large one.

    Attributes
    ----------
    fill : float, the pilot's estimate of the run's fill: cheap x visible
    fill_bound : float, FILL_MARGIN x (cheap + 3 standard errors) x (visible + 3 standard errors), at most 1
    footprint_share : float, share of candidate pairs in the footprint's neighbour cells (1/8 without one)
    samples, candidates : int, the pilot's sizes
    cheap : float, the share of pairs passing range, field of view, incidence and density
    visible : float, the share of those whose segments are free (from at most PILOT_RAYS of them)
    """

    fill: float
    fill_bound: float
    footprint_share: float
    samples: int
    candidates: int
    cheap: float = 0.0
    visible: float = 1.0


def footprint_radius(sensor) -> float | None:
    """The radius normal_offset takes the footprint frames over (the footprint at standoff), None without a fov."""
    if sensor.fov is None:
        return None
    return float(sensor.standoff) * math.tan(math.radians(min(map(float, sensor.fov))) / 2)


def pilot(mesh, settings, caster) -> Pilot:
    """The fill bound and the footprint share of `settings`' run from a small one (about 0.1 s).

    Candidates come from the run's own method (PILOT_CANDIDATES of them), the
    points are area-uniform (PILOT_SAMPLES); every pair gets the contract's
    range, field-of-view, incidence and density tests. The standard error
    is the two-way one of a mean over candidates x points: the spread of the
    candidates' fractions over their count, the points' over theirs, and the
    binomial interaction term.
    """
    sensor, method = settings.sensor, settings.method
    rng = np.random.default_rng(int(settings.seed) + PILOT_SEED)
    points, face = sampling.uniform_points(mesh, PILOT_SAMPLES, rng)
    normals = mesh.face_normals[face]
    count = int(min(settings.candidates, PILOT_CANDIDATES.get(method, 256)))
    cands = candidates_mod.generate(method, mesh, sensor, count, int(settings.seed), caster,
                                    tripod_heights=settings.tripod_heights, clearance=settings.clearance,
                                    keep_out=settings.keep_out, scan_area=settings.scan_area)
    v, s = len(cands), len(points)
    by_view, by_sample = np.zeros(v), np.zeros(s)
    passing = []
    for c0 in range(0, v, PILOT_BLOCK):
        c1 = min(v, c0 + PILOT_BLOCK)
        view = np.repeat(np.arange(c0, c1), s)
        row = np.tile(np.arange(s), c1 - c0)
        ok = measurability.pair_constraints(sensor, points[row], normals[row], cands.position[view],
                                            cands.direction[view], cands.up[view])
        passing.append(np.flatnonzero(ok) + c0 * s)
        ok = ok.reshape(c1 - c0, s)
        by_view[c0:c1] = ok.mean(axis=1)
        by_sample += ok.sum(axis=0)
    by_sample /= max(v, 1)
    cheap = float(by_view.mean()) if v else 0.0
    # Two-way sampling error of the mean: the candidates' spread, the points' spread, their interaction.
    if v > 1:
        error = math.sqrt(by_view.var(ddof=1) / v + by_sample.var(ddof=1) / s + cheap * (1.0 - cheap) / (s * v))
    else:
        error = 1.0
    visible, visible_error = _visible_share(sensor, points, cands, np.concatenate(passing), s, mesh, caster, rng)
    fill = cheap * visible
    bound = min(1.0, FILL_MARGIN * (cheap + 3.0 * error) * min(1.0, visible + 3.0 * visible_error))
    share = FOOTPRINT_SPARSE_SHARE
    radius = footprint_radius(sensor)
    if method == "normal-offset" and radius is not None and v > 1:
        base = cands.position + float(cands.standoff) * cands.direction
        # Pairs in the neighbour cells grow as v^2 at a fixed spread: their share is the run's.
        share = sampling.NeighbourCells(base, radius).candidate_pairs() / float(v * v)
    return Pilot(fill, bound, share, s, v, cheap, visible)


def _visible_share(sensor, points, cands, pairs, s, mesh, caster, rng):
    """(share, standard error) of `pairs` (flat view * s + point indices) whose segments are free (contract
    visibility, from the camera too for triangulation), from at most PILOT_RAYS of them; (1, 0) without a
    caster."""
    if caster is None or len(pairs) == 0:
        return 1.0, 0.0
    if len(pairs) > PILOT_RAYS:
        pairs = rng.choice(pairs, PILOT_RAYS, replace=False)
    view, row = pairs // s, pairs % s
    o, p = cands.position[view], points[row]
    free = segments_free(caster, o, p, mesh.epsilon)
    if sensor.type == "triangulation":
        cam = measurability.camera_positions(sensor, o[free], cands.direction[view[free]], cands.up[view[free]])
        free[free] = segments_free(caster, cam, p[free], mesh.epsilon)
    share = float(free.mean())
    return share, math.sqrt(max(share * (1.0 - share), 1.0 / len(free)) / len(free))


# -- the check -------------------------------------------------------------------------------------------
def shape_of(settings, caster=None, footprint_share: float = FOOTPRINT_SPARSE_SHARE) -> Shape:
    """The Shape of a run of `settings` (a PlanSettings) with `caster`."""
    cast = 0.0
    if getattr(caster, "name", None) == "numpy":
        cast = NUMPY_CAST_ENTRY_BYTES * float(getattr(caster, "chunk", 2_000_000))
    return Shape(method=settings.method, solver=settings.solver, threshold=float(settings.registration_threshold),
                 footprint=settings.sensor.fov is not None, footprint_share=footprint_share, cast_bytes=cast,
                 caster=str(getattr(caster, "name", "")), thread_safe=bool(getattr(caster, "thread_safe", False)),
                 holds_gil=bool(getattr(caster, "holds_gil", False)))


def format_bytes(n: float) -> str:
    """'41 GB', '2.6 GB', '850 MB' (decimal units)."""
    if n >= 10 * GB:
        return f"{n / GB:,.0f} GB"
    if n >= GB:
        return f"{n / GB:.1f} GB"
    return f"{max(n, 0) / MB:,.0f} MB"


def round_down(n: float) -> int:
    """`n` rounded down to two significant digits (4,123,456 -> 4,100,000)."""
    n = int(n)
    if n < 100:
        return n
    unit = 10 ** (len(str(n)) - 2)
    return n // unit * unit


def largest_fitting(fits, high: int) -> int:
    """The largest k in [1, high] with fits(k) (fits is monotone), or 0 when not even 1 fits."""
    if high < 1 or not fits(1):
        return 0
    lo, hi = 1, int(high)
    while lo < hi:
        mid = (lo + hi + 1) // 2
        if fits(mid):
            lo = mid
        else:
            hi = mid - 1
    return lo


def suggestion(shape: Shape, samples: int, candidates: int, faces: int, fill: float, available: float) -> str:
    """What would fit in `available` bytes: fewer samples with the candidates, fewer candidates with the samples,
    or both fewer; '' when nothing does."""
    def fits(s, v):
        return estimate(shape, s, v, faces, fill).peak <= available

    options = []
    s_max = largest_fitting(lambda s: fits(s, candidates), samples - 1)
    if s_max:
        options.append(f"at most {round_down(s_max):,} samples with {candidates:,} candidates")
    v_max = largest_fitting(lambda v: fits(samples, v), candidates - 1)
    if v_max:
        options.append(f"at most {round_down(v_max):,} candidates with {samples:,} samples")
    if not options:
        k = largest_fitting(lambda k: fits(max(1, samples * k // 1000), max(1, candidates * k // 1000)), 999)
        if k:
            s_k, v_k = max(1, samples * k // 1000), max(1, candidates * k // 1000)
            options.append(f"at most {round_down(s_k):,} samples and {round_down(v_k):,} candidates")
    if not options:
        return ""
    return "use " + ", or ".join(options)


class Budget:
    """A run that fits: its estimate, what was available, and the largest matrix the memory allows.

    Attributes
    ----------
    estimate : Estimate
    available : Available
    shape : Shape
    fill_source : str, 'worst case' (fill 1) or 'pilot'
    pilot : Pilot or None
    max_pairs : int or None, measurable pairs past which the run would not fit (None: unknown memory)
    """

    def __init__(self, estimate_: Estimate, available: Available, shape: Shape, fill_source: str,
                 pilot_: Pilot | None, max_pairs: int | None):
        self.estimate, self.available, self.shape = estimate_, available, shape
        self.fill_source, self.pilot, self.max_pairs = fill_source, pilot_, max_pairs

    def check_pairs(self, found: int, views_done: int, views: int):
        """Raise PlanTooLarge once `found` measurable pairs pass `max_pairs` (measurability's running count)."""
        if self.max_pairs is None or found <= self.max_pairs:
            return
        e = self.estimate
        fill = max(found / max(float(e.samples) * max(views_done, 1), 1.0), e.fill)
        need = estimate(self.shape, e.samples, e.candidates, e.faces, fill).peak
        hint = suggestion(self.shape, e.samples, e.candidates, e.faces, fill, self.available.bytes)
        raise PlanTooLarge(
            f"the measurability matrix passed {found:,} measurable pairs after {views_done:,} of {views:,} "
            f"candidates (expected at most {int(e.pairs):,}): about {format_bytes(need)} needed, "
            f"{_available_text(self.available)}" + (f": {hint}" if hint else ""))

    def to_json(self) -> dict:
        """The budget for the plan's diagnostics: bytes, the fill assumed and where it came from."""
        e = self.estimate
        return {"estimate_bytes": int(e.peak), "available_bytes": None if self.available.bytes is None
                else int(self.available.bytes), "limited_by": self.available.source,
                "fill_bound": round(e.fill, 6), "fill_source": self.fill_source,
                "pilot_fill": None if self.pilot is None else round(self.pilot.fill, 6),
                "largest_stage": e.largest, "max_pairs": self.max_pairs}


def _available_text(available: Available) -> str:
    text = f"{format_bytes(available.bytes)} available"
    return text if available.source == "available memory" else f"{text} ({available.source})"


def max_pairs_for(shape: Shape, samples: int, candidates: int, faces: int, available: float) -> int:
    """The most measurable pairs whose run still fits in `available` bytes (0 when none does)."""
    total = int(samples) * int(candidates)
    return largest_fitting(lambda p: estimate(shape, samples, candidates, faces, 0.0, pairs=p).peak <= available,
                           total)


def check(mesh, settings, caster=None, available: Available | None = None) -> Budget:
    """Refuse (PlanTooLarge) a run of `settings` on `mesh` that would not fit; else its Budget.

    Parameters
    ----------
    mesh : TargetMesh
    settings : PlanSettings, validated
    caster : the run's ray caster (the pilot's tripod grid casts rays; numpy's chunks count)
    available : Available or None, None reads `available_memory()`
    """
    available = available_memory() if available is None else available
    s, v, faces = int(settings.samples), int(settings.candidates), len(mesh.faces)
    shape = shape_of(settings, caster)
    worst = estimate(shape, s, v, faces, 1.0)
    if available.bytes is None:
        return Budget(worst, available, shape, "worst case", None, None)
    if worst.peak <= available.bytes:
        return Budget(worst, available, shape, "worst case", None, max_pairs_for(shape, s, v, faces,
                                                                                 available.bytes))
    found = pilot(mesh, settings, caster)
    shape = shape_of(settings, caster, found.footprint_share)
    planned = estimate(shape, s, v, faces, found.fill_bound)
    if planned.peak > available.bytes:
        hint = suggestion(shape, s, v, faces, found.fill_bound, available.bytes)
        raise PlanTooLarge(
            f"about {format_bytes(planned.peak)} needed, {_available_text(available)}"
            + (f": {hint}" if hint else ": even one sample and one candidate do not fit")
            + f" (largest stage: {planned.largest}; at most {found.fill_bound:.2g} of the sample x candidate "
              f"pairs measurable, from a pilot)")
    return Budget(planned, available, shape, "pilot", found, max_pairs_for(shape, s, v, faces, available.bytes))
