"""The `plan` and `presets` sub-commands behind addon/cli.py.

Exit status: 0 done, 2 invalid input (one line on stderr, nothing written),
130 interrupted, 1 internal error (traceback).
"""

import argparse
import io
import math
import os
import secrets
import stat
import sys
import time
import traceback

import bpy
import numpy as np

from ..core.candidates import METHODS as CANDIDATE_METHODS
from ..core.covering import SOLVERS
from ..core.errors import PlanCancelled, PlanInputError
from ..core.feasible import check_heights
from ..core.pipeline import VIEW_COSTS, PlanSettings, plan_scan
from ..core.plan import save_document
from ..core.rough import RoughModel, parse_faces
from ..core.sensors import DEFAULT_PRESET, PRESETS, SENSOR_TYPES, preset
from ..core.stations import write_stations
from ..core.tour import ORDERS
from . import planning, render, target
from .defaults import BACKEND, PLAN, SENSOR_TYPE
from .planning import summary_line

PROG = "scan-planner"


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        raise PlanInputError(message)


class _AppendTuple(argparse.Action):
    """A repeatable option collected in a tuple (its default, (), is PlanSettings')."""

    def __call__(self, parser, namespace, values, option_string=None):
        setattr(namespace, self.dest, tuple(getattr(namespace, self.dest, None) or ()) + (values,))


class _Order(argparse.Action):
    """--order: given as `tour`, the tour is required (a plan whose views do not register is refused)."""

    def __call__(self, parser, namespace, values, option_string=None):
        setattr(namespace, self.dest, values)
        namespace.tour_required = values == "tour"


def build_parser():
    parser = _Parser(prog=PROG, description="Plan 3D scans of a known model.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    p = sub.add_parser("plan", help="plan the views of a scan")
    p.add_argument("mesh", nargs="?", help="mesh file (.obj .ply .stl .glb .gltf .fbx .blend); default: Suzanne")
    p.add_argument("--object", help="object name (in a .blend, or of the imported file)")
    p.add_argument("--scale", type=float, default=1.0, help="scale applied to the target (default 1)")
    p.add_argument("--sensor", choices=SENSOR_TYPES,
                   help=f"sensor type (default: the preset's, else {SENSOR_TYPE})")
    p.add_argument("--preset", help="sensor preset (see the presets command)")
    p.add_argument("--range", type=float, nargs=2, metavar=("MIN", "MAX"), help="working range, metres")
    p.add_argument("--fov", type=float, nargs=2, metavar=("H", "V"), help="field of view, degrees")
    p.add_argument("--vertical-fov", type=float, nargs=2, metavar=("TOP", "BOTTOM"),
                   help="tls blind angles at the top and bottom, degrees")
    p.add_argument("--max-incidence", type=float, metavar="DEG", help="largest incidence angle, degrees")
    p.add_argument("--baseline", type=float, help="triangulation baseline, metres")
    p.add_argument("--angular-step", type=float, help="radians between measured points")
    p.add_argument("--min-density", type=float, help="required points per metre on the surface")
    p.add_argument("--frustum-margin", type=float, help="fraction the planning frustum is shrunk by")
    p.add_argument("--standoff", type=float, help="optimal standoff, metres (default: the preset's)")
    p.add_argument("--samples", type=int, default=PLAN["samples"], help="surface samples (default %(default)s)")
    p.add_argument("--candidates", type=int, default=PLAN["candidates"],
                   help="candidate views (default %(default)s)")
    p.add_argument("--candidate-method", choices=CANDIDATE_METHODS, default=PLAN["candidate_method"],
                   help="candidate generation (default: normal-offset, tripod-grid for tls)")
    heights = PLAN["tripod_heights"]
    p.add_argument("--tripod-heights", type=float, nargs=2, metavar=("MIN", "MAX"), default=heights,
                   help=f"tripod-grid (tls): scanner heights above the floor below, metres (default {heights[0]:g} "
                        f"{heights[1]:g}; the middle is preferred)")
    p.add_argument("--clearance", type=float, metavar="M", default=PLAN["clearance"],
                   help="tripod-grid: metres every position keeps from every surface (default: the sensor's "
                        "minimum range, at least 0.2)")
    p.add_argument("--keep-out", metavar="FILE", action=_AppendTuple, default=PLAN["keep_out"],
                   help="tripod-grid: a mesh file of closed volumes tripods stay out of (furniture, no-go areas); "
                        "repeatable")
    p.add_argument("--scan-area", metavar="FILE", default=PLAN["scan_area"],
                   help="tripod-grid: a mesh file of the closed volume (or flat region on the floor) tripods "
                        "stay inside")
    p.add_argument("--connect-candidates", action=argparse.BooleanOptionalAction, default=PLAN["connect_candidates"],
                   help="when the candidates' registration graph falls apart, add views between its components "
                        "and plan again (default: on)")
    p.add_argument("--rough-faces", metavar="N",
                   help="plan on a rough copy of the target decimated to about N faces (Blender's Decimate, "
                        "collapse); the target itself is not changed")
    p.add_argument("--rough-noise", type=float, default=0.0, metavar="SIGMA",
                   help="move the rough copy's vertices along their normals by Gaussian noise of SIGMA metres "
                        "(seeded by --seed; default 0)")
    p.add_argument("--solver", default=PLAN["solver"],
                   help=f"covering solver: {', '.join(SOLVERS)} (default %(default)s)")
    p.add_argument("--registration-threshold", type=float, default=PLAN["registration_threshold"], metavar="T",
                   help="t_r in [0, 1] (default %(default)s)")
    p.add_argument("--target-coverage", type=float, default=PLAN["target_coverage"], metavar="F",
                   help="fraction of coverable area (default %(default)s)")
    p.add_argument("--seed", type=int, default=PLAN["seed"], help="same seed, same plan (default %(default)s)")
    p.add_argument("--time-limit", type=float, default=PLAN["time_limit"], metavar="S",
                   help="seconds for the best, exact and nbv solvers (default %(default)s)")
    p.add_argument("--view-cost", choices=VIEW_COSTS, default=PLAN["view_cost"],
                   help="cost of a view: unit; distance (1 + --cost-per-metre x distance to --home); "
                        "given (--costs FILE)")
    p.add_argument("--home", type=float, nargs=3, metavar=("X", "Y", "Z"), default=PLAN["home"],
                   help="home pose of the positioner for --view-cost distance (default: above the target)")
    p.add_argument("--cost-per-metre", type=float, default=PLAN["cost_per_metre"],
                   help="for --view-cost distance (default %(default)s)")
    p.add_argument("--costs", metavar="FILE", help="one cost per candidate (.npy, or text) for --view-cost given")
    p.add_argument("--order", choices=ORDERS, default=PLAN["order"], action=_Order,
                   help="the views' order: tour (default), a short route from --start on which every view after "
                        "the first registers with an earlier one (walking through the rooms for a tls inside "
                        "them, else straight lines); coverage, as the solver chose them. Without --order a plan "
                        "whose views do not register keeps the coverage order and says why; --order tour "
                        "refuses it")
    p.set_defaults(tour_required=PLAN["tour_required"])
    p.add_argument("--start", type=float, nargs=3, metavar=("X", "Y", "Z"), default=PLAN["start"],
                   help="where the tour starts (default: --home, else above the target; for a walk the "
                        "coverage order's first view)")
    p.add_argument("--backend", choices=("auto", "bvh", "embree"), default=BACKEND,
                   help="ray casting: Blender's BVH tree or Embree (auto: Embree when installed)")
    p.add_argument("--out", metavar="PLAN.json", help="view-plan JSON to write")
    p.add_argument("--blend", metavar="FILE.blend", help="save the scene with the plan")
    p.add_argument("--render", metavar="FILE.png", help="render a picture of the plan")
    p.add_argument("--map", metavar="FILE.png",
                   help="render a top-down map: the stations numbered, the tour path, a scale bar (a room or a "
                        "floor cut below its ceiling)")
    p.add_argument("--stations", metavar="FILE.csv",
                   help="write the stations: id, name, x, y, z, heading, pitch, roll (degrees), the view each "
                        "registers to and the coverage it adds")
    p.add_argument("--dump-matrix", metavar="FILE.npz", help="write the measurability matrix and its inputs")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    sub.add_parser("presets", help="list the sensor presets and their parameters")
    from . import report_command, verify_command
    verify_command.add_parser(sub)
    report_command.add_parser(sub)
    return parser


def sensor_from_args(args):
    if args.preset is not None:
        sensor = preset(args.preset)
        if args.sensor is not None and args.sensor != sensor.type:
            raise PlanInputError(f"preset '{args.preset}' is a {sensor.type} sensor, not {args.sensor}")
    else:
        sensor = preset(DEFAULT_PRESET[args.sensor or SENSOR_TYPE])
    if args.fov is not None and sensor.type == "tls":
        raise PlanInputError("a tls sensor takes --vertical-fov TOP BOTTOM, not --fov")
    if args.vertical_fov is not None and sensor.type != "tls":
        raise PlanInputError(f"--vertical-fov is for tls sensors; a {sensor.type} sensor takes --fov H V")
    sensor = sensor.with_overrides(range=args.range, fov=args.fov, vertical_fov=args.vertical_fov,
                                   max_incidence=args.max_incidence, baseline=args.baseline,
                                   angular_step=args.angular_step, min_density=args.min_density,
                                   frustum_margin=args.frustum_margin, standoff=args.standoff)
    return sensor.validated()


def read_costs(path):
    """A cost per candidate from a .npy file or a text file of numbers."""
    if not os.path.isfile(path):
        raise PlanInputError(f"no such costs file: {path}")
    try:
        costs = np.load(path) if path.endswith(".npy") else np.loadtxt(path, ndmin=1)
    except ValueError as exc:
        raise PlanInputError(f"cannot read costs from {path}: {exc}") from None
    return np.asarray(costs, dtype=np.float64).ravel()


_KINDS = ((stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
          (stat.S_ISFIFO, "a named pipe"), (stat.S_ISSOCK, "a socket"))


def _not_regular(full):
    """What the existing `full` is when it is not a regular file ('a character device'), else None."""
    try:
        mode = os.stat(full).st_mode
    except FileNotFoundError:
        return None
    if stat.S_ISREG(mode):
        return None
    if stat.S_ISDIR(mode):
        return "a directory"
    return next((kind for test, kind in _KINDS if test(mode)), "not a regular file")


def check_output(path, option):
    """Refuse an output path that cannot be written, before any work is done; returns the file to write.

    A symbolic link is followed (its target is written, as `open` would); a target that exists and is not a
    regular file (a device such as /dev/null or /dev/full, a named pipe) is refused, since a rename would
    replace it.
    """
    if path is None:
        return None
    full = os.path.realpath(os.path.abspath(path))
    folder = os.path.dirname(os.path.abspath(path))
    kind = _not_regular(full)
    if kind == "a directory":
        raise PlanInputError(f"cannot write {option} {path}: it is a directory")
    if kind is not None:
        raise PlanInputError(f"cannot write {option} {path}: it is {kind}, not a regular file")
    if not os.path.isdir(os.path.dirname(full)):
        raise PlanInputError(f"cannot write {option} {path}: folder {folder} does not exist")
    if not os.access(os.path.dirname(full), os.W_OK) or (os.path.exists(full) and not os.access(full, os.W_OK)):
        raise PlanInputError(f"cannot write {option} {path}: permission denied")
    return full


def _reason(exc):
    """The one-line reason of a failed write: the OS's words, or the first line of Blender's error."""
    if isinstance(exc, OSError):
        return exc.strerror or str(exc)
    lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
    text = lines[0] if lines else exc.__class__.__name__
    return text[len("Error: "):] if text.startswith("Error: ") else text


class Outputs:
    """The run's output files: checked before any work, each written completely beside its target, renamed
    over the targets only when all of them are.

    `stage(option, write)` calls write(temporary path) for a hidden file in the target's folder (same file
    system, so the final rename is atomic; same folder, so a .blend's relative paths stay right), checks
    that it exists and flushes it to the disk. A write that fails (no space, a folder that disappeared, a
    file too large, Blender's error) raises PlanInputError with the path and the reason and removes every
    temporary file: no partial file is left and no target is touched. `commit` renames them all.
    """

    def __init__(self):
        self.targets = {}           # option -> (path as given, file to write)
        self.staged = []            # (temporary, file to write, option, path as given)

    def add(self, path, option):
        full = check_output(path, option)
        if full is None:
            return
        for other, (given, existing) in self.targets.items():
            if existing == full:
                raise PlanInputError(f"cannot write {option} {path}: it is the same file as {other} {given}")
        self.targets[option] = (path, full)

    def _fail(self, option, exc):
        path, full = self.targets[option]
        self.discard()
        if not os.path.isdir(os.path.dirname(full)):
            folder = os.path.dirname(os.path.abspath(path))
            raise PlanInputError(f"cannot write {option} {path}: folder {folder} no longer exists") from None
        raise PlanInputError(f"cannot write {option} {path}: {_reason(exc)}") from None

    def stage(self, option, write, suffix=None, complete=None):
        """Write the output of `option` through `write(path)` into a temporary file beside its target.

        `complete(path)`, when given, tells whether the file is whole (Blender does not always say when a
        write fails: its file is then cut short).
        """
        path, full = self.targets[option]
        folder, name = os.path.split(full)
        suffix = suffix if suffix is not None else os.path.splitext(name)[1]
        temp = os.path.join(folder, f".{name}.{secrets.token_hex(4)}.tmp{suffix}")
        self.staged.append((temp, full, option, path))
        try:
            write(temp)
            if not os.path.isfile(temp) or os.path.getsize(temp) == 0:
                raise OSError(0, "nothing was written" + _why_short(folder))
            if complete is not None and not complete(temp):
                raise OSError(0, "the file was written incompletely" + _why_short(folder, os.path.getsize(temp)))
            fd = os.open(temp, os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
        except OSError as exc:
            self._fail(option, exc)
        except RuntimeError as exc:         # Blender's report (whose errno may be a later one): say what we see
            self._fail(option, RuntimeError(_reason(exc) + _why_short(folder)))

    def commit(self):
        """Rename every staged file over its target (a target that became a special file meanwhile is refused)."""
        for _, full, option, path in self.staged:
            kind = _not_regular(full)
            if kind is not None:
                self.discard()
                raise PlanInputError(f"cannot write {option} {path}: it is {kind}, not a regular file")
        while self.staged:
            temp, full, option, _ = self.staged[0]
            try:
                os.replace(temp, full)
            except OSError as exc:
                self._fail(option, exc)
            self.staged.pop(0)

    def discard(self):
        """Remove every staged file that was not renamed yet (and what Blender leaves while saving)."""
        for temp, *_ in self.staged:
            for leftover in (temp, temp + "@"):
                try:
                    os.unlink(leftover)
                except OSError:
                    pass
        self.staged = []


def _why_short(folder, size=None):
    """' (no space left on device)' or ' (the file-size limit, ulimit -f)' when either explains a short write
    (of `size` bytes; None: unknown, any file-size limit is named)."""
    try:
        fs = os.statvfs(folder)
        if fs.f_bavail * fs.f_frsize < 1 << 20:
            return " (no space left on device)"
    except OSError:
        pass
    try:
        import resource
        limit = resource.getrlimit(resource.RLIMIT_FSIZE)[0]
        if limit != resource.RLIM_INFINITY and (size is None or size >= limit):
            return " (the file-size limit, ulimit -f)"
    except (ImportError, OSError, ValueError):
        pass
    return ""


class ProgressBar:
    """A one-line bar on a terminal's stderr (redrawn at most 10 times a second); otherwise a plain line per
    stage on stdout, so that stderr holds nothing but an error: its one line, whichever stage found it."""

    def __init__(self, enabled=True, stream=None):
        self.stream = stream or (sys.stderr if sys.stderr.isatty() else sys.stdout)
        self.enabled = enabled
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.last = 0.0
        self.stage = None

    def __call__(self, fraction, text):
        if not self.enabled:
            return
        stage = text.split(":")[0]
        now = time.monotonic()
        if self.tty:
            if now - self.last < 0.1 and fraction < 1.0:
                return
            filled = int(30 * fraction)
            self.stream.write(f"\r[{'#' * filled}{'-' * (30 - filled)}] {100 * fraction:5.1f}% {text[:40]:<40}")
            if fraction >= 1.0:
                self.stream.write("\n")
        elif stage != self.stage:
            self.stream.write(f"[{100 * fraction:5.1f}%] {stage}\n")
        self.stage, self.last = stage, now
        self.stream.flush()


def load_targets(args):
    """The target objects in a fresh scene: the file's meshes, one named object, or Suzanne."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    if args.mesh is None:
        if args.object:
            raise PlanInputError("--object needs a MESH file")
        bpy.ops.mesh.primitive_monkey_add()
        objects, name, source = [bpy.context.active_object], "Suzanne", "builtin:suzanne"
    else:
        objects = target.import_mesh_file(args.mesh, args.object)
        source = os.path.abspath(args.mesh)
        if args.object and not args.mesh.lower().endswith(".blend"):
            objects = [target.find_object(args.object)]
        name = args.object or os.path.splitext(os.path.basename(args.mesh))[0]
    for ob in objects:
        if ob.parent is None:
            ob.scale = tuple(args.scale * c for c in ob.scale)
            ob.location = tuple(args.scale * c for c in ob.location)
    bpy.context.view_layer.update()
    return objects, name, source


def dump_matrix(path, result):
    """Write the contract's matrix dump to `path` (a new file: cmd_plan stages it beside the target).

    Compressed in memory first: a zip file left half-written by a failing disk would complain on stderr.
    """
    m = result.matrix
    buf = io.BytesIO()
    # Uncompressed: zlib took 11 s of a 57 s run on a 26 M-pair room (106 MB written instead of 37 MB).
    np.savez(
        buf, points=result.samples.points, normals=result.samples.normals, weights=result.samples.weights,
        view_position=result.candidates.position, view_direction=result.candidates.direction,
        view_up=result.candidates.up, view_indptr=m.indptr, view_points=m.indices,
        selected=np.asarray(result.cover.selected, dtype=np.int64),
        mesh_vertices=result.mesh.vertices, mesh_faces=result.mesh.faces)
    with open(path, "xb") as fh:
        fh.write(buf.getbuffer())


def complete_blend(path):
    """Whether the .blend at `path` is whole: an uncompressed file's ENDB block, or zstd's seek-table footer."""
    with open(path, "rb") as fh:
        head = fh.read(12)
        fh.seek(max(os.path.getsize(path) - 32, 0))
        tail = fh.read()
    if head.startswith(b"BLENDER"):
        return b"ENDB" in tail
    if head.startswith(b"\x28\xb5\x2f\xfd"):
        return tail.endswith(b"\xb1\xea\x92\x8f")
    return head.startswith(b"\x1f\x8b")       # gzip (before Blender 3.0): not checked further


def complete_png(path):
    """Whether the PNG at `path` is whole: its signature and, last, the IEND chunk."""
    with open(path, "rb") as fh:
        head = fh.read(8)
        fh.seek(max(os.path.getsize(path) - 12, 0))
        tail = fh.read()
    return head == b"\x89PNG\r\n\x1a\n" and tail == b"\x00\x00\x00\x00IEND\xaeB`\x82"


def save_blend(path):
    """Save the scene to `path` as a copy (the session keeps no file name)."""
    bpy.ops.wm.save_as_mainfile(filepath=path, check_existing=False, copy=True)


def summary(result):
    d = result.document
    cov, reg, t = d["coverage"], d["registration"], d["timing"]
    area = d["target"]["area"]
    stats = result.matrix.stats
    lines = [
        f"target      {d['target']['name']}: {d['target']['faces']} faces, {area:.4g} m², "
        f"{d['sensor']['type']} sensor ({d['sensor'].get('preset') or 'custom'})",
        f"views       {summary_line(d)} ({d['solver']['method']}; "
        f"{sum(v.get('bridge', False) for v in d['views'])} bridge views)",
        f"coverable   {100 * cov['area_fraction_coverable']:.2f}% of the area ({cov['points_coverable']}/"
        f"{cov['points']} samples)",
        f"covered     {100 * cov['area_fraction_covered']:.2f}% of the area, "
        f"{100 * cov['area_fraction_covered'] / max(cov['area_fraction_coverable'], 1e-300):.2f}% of the coverable",
        f"registration graph {'connected' if reg['connected'] else 'NOT connected'} at t_r = {reg['threshold']:g} "
        f"({len(reg['edges'])} edges)",
        f"matrix      {d['candidates']['count']} candidates x {cov['points']} samples, "
        f"{stats['pairs_measurable']} measurable pairs, {stats['rays_cast']} rays ({result.backend}"
        + (f", {stats['workers']} threads" if stats.get("workers", 1) > 1 else "")
        + (", compiled kernels" if stats.get("kernels") == "numba" else "") + ")",
        "time        " + ", ".join(f"{k} {t[k]:.2f} s" for k in ("sampling", "candidates", "measurability",
                                                                   "connecting", "covering", "tour", "total")
                                       if k in t),
    ]
    joined = d.get("diagnostics", {}).get("connecting")
    if joined and joined["added"]:
        rounds = joined["rounds"]
        lines.insert(2, f"candidates  {d['candidates']['count'] - joined['added']} + {joined['added']} connecting "
                        f"views ({rounds} round{'s' if rounds != 1 else ''}; the widest registration component "
                        f"measures {100 * joined['reach_before']:.1f}% -> {100 * joined['reach_after']:.1f}% of the "
                        f"coverable area)")
    rough = d["target"].get("rough")
    if rough:
        parts = []
        if rough["faces_requested"] is not None:
            parts.append(f"decimated {rough['faces_before']} -> {rough['faces']} faces (about "
                         f"{rough['faces_requested']} asked)")
        if rough["noise"]:
            parts.append(f"noise {rough['noise']:g} m along the normals (seed {rough['seed']})")
        lines.insert(1, "rough copy  " + ", ".join(parts))
    # What cleaning the target found (welded seams, flipped faces, open borders, sheets): only when anything was.
    findings = getattr(result.mesh, "findings", None)
    found = findings.lines() if findings is not None else []
    if found:
        lines.insert(1, "mesh        " + ", ".join(found))
    if not d["solver"]["target_met"]:
        lines.append(f"target coverage not met: {d['solver']['message']}")
    tour = planning.tour_line(d)
    if tour:
        lines.insert(next(i for i, line in enumerate(lines) if line.startswith("matrix")), f"tour        {tour}")
    hint = planning.coverage_hint(d)
    if hint:
        lines.append(f"hint: {hint}")
    return "\n".join(lines)


def cmd_presets():
    for name, sensor in PRESETS.items():
        params = ", ".join(f"{k}={v}" for k, v in sensor.to_json().items() if k not in ("preset",))
        print(f"{name}: {params}")
    return 0


def settings_from_args(args):
    """The validated PlanSettings of `plan`'s arguments (keep-out and scan-area files read, at --scale)."""
    sensor = sensor_from_args(args)
    heights = tuple(args.tripod_heights)
    check_heights(heights)                     # before any file is read
    scale = args.scale if math.isfinite(args.scale) and args.scale > 0 else 1.0     # a bad --scale is refused next
    keep_out = tuple(m for path in args.keep_out for m in target.read_volume_file(path, "keep-out", scale))
    scan_area = target.read_volume_file(args.scan_area, "scan area", scale, join=True)[0] if args.scan_area else None
    return PlanSettings(sensor=sensor, samples=args.samples, candidates=args.candidates,
                        candidate_method=args.candidate_method, connect_candidates=args.connect_candidates,
                        solver=args.solver,
                        registration_threshold=args.registration_threshold,
                        target_coverage=args.target_coverage, seed=args.seed, time_limit=args.time_limit,
                        view_cost=args.view_cost, home=args.home, cost_per_metre=args.cost_per_metre,
                        costs=read_costs(args.costs) if args.costs else None, tripod_heights=heights,
                        clearance=args.clearance, keep_out=keep_out, scan_area=scan_area,
                        order=args.order, start=args.start, tour_required=args.tour_required).validated()


def rough_from_args(args):
    """The RoughModel of --rough-faces and --rough-noise (seeded by --seed), checked."""
    faces = None if args.rough_faces is None else parse_faces(args.rough_faces, "--rough-faces")
    return RoughModel(faces, args.rough_noise, args.seed).validated("--rough-faces", "--rough-noise")


def cmd_plan(args):
    settings = settings_from_args(args)
    rough = rough_from_args(args)
    if not (math.isfinite(args.scale) and args.scale > 0):
        raise PlanInputError(f"--scale must be a positive number, got {args.scale:g}")
    outputs = Outputs()
    for path, option in ((args.out, "--out"), (args.blend, "--blend"), (args.render, "--render"),
                         (args.map, "--map"), (args.stations, "--stations"), (args.dump_matrix, "--dump-matrix")):
        outputs.add(path, option)
    if args.mesh is not None:
        target.check_mesh_file(args.mesh, args.object)
    objects, name, source = load_targets(args)
    mesh, caster, rough_block = planning.prepare_rough(objects, name, source, args.backend, rough, "--rough-faces")
    result = plan_scan(mesh, settings, caster, scale=args.scale, progress=ProgressBar(not args.quiet),
                       blender_version=bpy.app.version_string)
    doc = planning.apply(result, objects, rough=rough_block)
    # Every output complete beside its target first, then all renamed: a failure leaves nothing behind.
    try:
        if args.out:
            outputs.stage("--out", lambda path: save_document(doc, path))
        if args.stations:
            outputs.stage("--stations", lambda path: write_stations(doc, path))
        if args.dump_matrix:
            outputs.stage("--dump-matrix", lambda path: dump_matrix(path, result))
        if args.render:
            outputs.stage("--render", lambda path: render.render_plan(path, doc), suffix=".png",
                          complete=complete_png)
        if args.map:
            outputs.stage("--map", lambda path: render.render_map(path, doc), suffix=".png", complete=complete_png)
        if args.blend:
            outputs.stage("--blend", save_blend, suffix=".blend", complete=complete_blend)
        outputs.commit()
    finally:
        outputs.discard()
    print(summary(result))
    return 0


def main(argv=None):
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        args = build_parser().parse_args(argv)
        if args.command == "presets":
            return cmd_presets()
        if args.command == "verify":
            from .verify_command import cmd_verify
            return cmd_verify(args)
        if args.command == "report":
            from .report_command import cmd_report
            return cmd_report(args)
        return cmd_plan(args)
    except PlanInputError as exc:
        sys.stderr.write(f"{PROG}: error: {exc}\n")
        return 2
    except (PlanCancelled, KeyboardInterrupt):
        sys.stderr.write(f"{PROG}: interrupted\n")
        return 130
    except Exception:
        traceback.print_exc()
        return 1
