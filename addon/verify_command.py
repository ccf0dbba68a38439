"""The `verify` sub-command behind addon/cli.py: a plan's scans simulated on the fine model.

    python addon/cli.py verify PLAN.json FINE_MESH [--scale S] --out VERIFIED.json [--scans DIR] [--register]

writes the plan with its `verification` block (core/verify.py) and, with --scans, one point cloud a view
(DIR/scan_NNN.ply, binary little-endian, x y z float and an int `view`); with --register the scans of every
registration edge are registered by point-to-plane ICP from a perturbed start (core/icp.py) and the block gets
its `registration` sub-block. Exit status as `plan`: 0 done, 2 invalid input (one line on stderr, nothing
written), 130 interrupted, 1 internal error.
"""

import math
import os
import time

from ..core.errors import PlanInputError
from ..core.icp import AUTO_FRACTION, AUTO_TRANSLATION, RegistrationSettings
from ..core.plan import load_document, save_document
from ..core.simulate import DEFAULT_MAX_RAYS, write_ply
from ..core.verify import check_overlap, verify_plan
from . import planning, target
from .commands import Outputs, ProgressBar, load_targets
from .defaults import BACKEND

# The ICP settings' defaults (core's dataclass); the options left at None were not given.
_DEFAULT = RegistrationSettings()
REGISTRATION_OPTIONS = ("perturb_translation", "perturb_rotation", "max_translation_error", "max_rotation_error",
                        "min_eigenvalue", "normals")


def add_parser(sub):
    """Add the `verify` sub-command to the sub-parsers `sub` of addon/commands.py's build_parser."""
    p = sub.add_parser("verify", help="simulate a plan's scans on the fine model and measure verified coverage")
    p.add_argument("plan", metavar="PLAN.json", help="view-plan JSON (as `plan --out` writes)")
    p.add_argument("mesh", metavar="FINE_MESH", help="the fine model (.obj .ply .stl .glb .gltf .fbx .blend)")
    p.add_argument("--object", help="object name (in a .blend, or of the imported file)")
    p.add_argument("--scale", type=float, default=1.0, help="scale applied to the fine mesh (default 1)")
    p.add_argument("--out", metavar="VERIFIED.json", help="the plan with its verification block")
    p.add_argument("--scans", metavar="DIR", help="write each view's points to DIR/scan_NNN.ply (created if needed)")
    p.add_argument("--stride", default="auto", metavar="K",
                   help="cast every K-th ray of the scan pattern each way (rays at K x angular_step); "
                        "auto: the smallest K with at most --max-rays rays a view (default)")
    p.add_argument("--max-rays", type=int, default=DEFAULT_MAX_RAYS, metavar="N",
                   help="rays per view for --stride auto (default %(default)s)")
    p.add_argument("--range-noise", type=float, default=0.0, metavar="SIGMA",
                   help="Gaussian range noise, metres (default 0)")
    p.add_argument("--dropout", type=float, default=0.0, metavar="P",
                   help="probability that a measured point is lost (default 0)")
    p.add_argument("--seed", type=int, default=0,
                   help="seed of the noise, the dropouts and --register's starts (default 0)")
    p.add_argument("--backend", choices=("auto", "bvh", "embree"), default=BACKEND,
                   help="ray casting: Blender's BVH tree or Embree (auto: Embree when installed)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    r = p.add_argument_group("registration (--register)")
    r.add_argument("--register", action="store_true",
                   help="register the scans of every registration edge (a, b) by point-to-plane ICP, b to a, "
                        "from the true pose perturbed (seeded by --seed); adds verification.registration")
    r.add_argument("--perturb-translation", metavar="M|auto",
                   help=f"the start's displacement, metres; auto: {AUTO_FRACTION:g} x the overlap's RMS radius, "
                        f"at most {AUTO_TRANSLATION:g} m (default auto)")
    r.add_argument("--perturb-rotation", type=float, metavar="DEG",
                   help=f"the start's rotation, degrees (default {_DEFAULT.rotation_deg:g})")
    r.add_argument("--max-translation-error", type=float, metavar="M",
                   help=f"an edge converges when ICP ends within this distance of the true pose "
                        f"(default {_DEFAULT.max_translation_error:g} m)")
    r.add_argument("--max-rotation-error", type=float, metavar="DEG",
                   help=f"and within this angle (default {_DEFAULT.max_rotation_error_deg:g} degrees)")
    r.add_argument("--min-eigenvalue", type=float, metavar="L",
                   help="an eigenvalue of the overlap's scaled point-to-plane normal matrix below L is a motion it "
                        f"leaves unconstrained (default {_DEFAULT.min_eigenvalue:g})")
    r.add_argument("--normals", choices=("faces", "points"),
                   help="the scans' normals: of the fine faces the rays hit, or estimated from the points "
                        f"(default {_DEFAULT.normals})")
    return p



def _stride(text):
    if text == "auto":
        return None
    try:
        k = int(text)
    except ValueError:
        k = 0
    if k < 1:
        raise PlanInputError(f"--stride must be a whole number >= 1 or auto, got {text}")
    return k


def _check_options(args):
    if not (math.isfinite(args.scale) and args.scale > 0):
        raise PlanInputError(f"--scale must be a positive number, got {args.scale:g}")
    if not (math.isfinite(args.range_noise) and args.range_noise >= 0):
        raise PlanInputError(f"--range-noise must be a number >= 0 (metres), got {args.range_noise:g}")
    if not 0 <= args.dropout <= 1:
        raise PlanInputError(f"--dropout must be a probability in [0, 1], got {args.dropout:g}")
    if args.seed < 0:
        raise PlanInputError(f"--seed must be a whole number >= 0, got {args.seed}")
    if args.max_rays < 1:
        raise PlanInputError(f"--max-rays must be a whole number >= 1, got {args.max_rays}")
    return _stride(args.stride), _registration(args)


def _option(name):
    return "--" + name.replace("_", "-")


def _registration(args):
    """The ICP settings of --register (None without it); an ICP option without --register is refused."""
    if not args.register:
        given = [_option(k) for k in REGISTRATION_OPTIONS if getattr(args, k) is not None]
        if given:
            raise PlanInputError(f"{given[0]} needs --register")
        return None
    translation = None
    if args.perturb_translation not in (None, "auto"):
        try:
            translation = float(args.perturb_translation)
        except ValueError:
            translation = math.nan
        if not (math.isfinite(translation) and translation >= 0):
            raise PlanInputError(f"--perturb-translation must be a number >= 0 (metres) or auto, "
                                 f"got {args.perturb_translation}")
    values = {"perturb_rotation": _DEFAULT.rotation_deg, "max_translation_error": _DEFAULT.max_translation_error,
              "max_rotation_error": _DEFAULT.max_rotation_error_deg, "min_eigenvalue": _DEFAULT.min_eigenvalue}
    for key in values:
        x = getattr(args, key)
        if x is not None:
            positive = key != "perturb_rotation"
            if not (math.isfinite(x) and (x > 0 if positive else 0 <= x <= 90)):
                rule = "a positive number" if positive else "a number of degrees in [0, 90]"
                raise PlanInputError(f"{_option(key)} must be {rule}, got {x:g}")
            values[key] = x
    return RegistrationSettings(translation=translation, rotation_deg=values["perturb_rotation"],
                                max_translation_error=values["max_translation_error"],
                                max_rotation_error_deg=values["max_rotation_error"],
                                min_eigenvalue=values["min_eigenvalue"], normals=args.normals or _DEFAULT.normals,
                                seed=args.seed).validated()


def check_folder(path, option):
    """Refuse an output folder (`option` names it) that cannot be written, before any work; returns (its real
    path, whether it exists). verify's --scans and report's --out."""
    full = os.path.realpath(os.path.abspath(path))
    if os.path.exists(full):
        if not os.path.isdir(full):
            raise PlanInputError(f"cannot write {option} {path}: it is not a folder")
        if not os.access(full, os.W_OK | os.X_OK):
            raise PlanInputError(f"cannot write {option} {path}: permission denied")
        return full, True
    parent = os.path.dirname(full)
    if not os.path.isdir(parent):
        raise PlanInputError(f"cannot write {option} {path}: folder {os.path.dirname(os.path.abspath(path))} "
                             "does not exist")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise PlanInputError(f"cannot write {option} {path}: permission denied")
    return full, False


def summary(doc, mesh, block, plan_path, total=None):
    sim, unc = block["simulation"], block["uncovered"]
    estimated = doc["views"][-1]["coverage_after"]
    lo, hi = sim["strides"]
    stride = f"stride {lo}" if lo == hi else f"stride {lo}-{hi}"
    if sim["stride"] == "auto":
        stride += f" (auto, at most {sim['max_rays']} rays a view)"
    lines = [
        f"plan        {plan_path}: {len(doc['views'])} views of {doc['target']['name']}, {doc['sensor']['type']} "
        f"sensor ({doc['sensor'].get('preset') or 'custom'})",
        f"fine mesh   {mesh.name}: {block['fine_faces']} faces, {block['fine_area']:.4g} m²",
        f"scans       {sim['points']} points from {sim['rays_cast']} rays ({sim['backend']}), {stride}"
        + (f", range noise {sim['range_noise']:g} m" if sim["range_noise"] else "")
        + (f", dropout {sim['dropout']:g}" if sim["dropout"] else ""),
        f"verified    {100 * block['area_fraction_verified']:.2f}% of the area (the plan estimated "
        f"{100 * estimated:.2f}%)",
    ]
    regions = unc["regions"]
    if regions:
        big = regions[0]
        lines.append(f"uncovered   {unc['area']:.4g} m² in {len(regions)} region{'s' if len(regions) != 1 else ''}; "
                     f"the largest {big['area']:.3g} m² ({big['faces']} faces) at "
                     f"({', '.join(f'{c:.4g}' for c in big['centroid'])})")
    else:
        lines.append("uncovered   nothing")
    if "registration" in block:
        lines += registration_summary(doc, block["registration"])
    lines.append(f"time        verification {block['seconds']:.2f} s"
                 + (f", total {total:.2f} s (with reading the fine mesh)" if total is not None else ""))
    return "\n".join(lines)


def registration_summary(doc, reg):
    """The summary's registration lines: the count line, then one line per edge that failed or leaves a
    motion unconstrained."""
    th, pert = reg["thresholds"], reg["perturbation"]
    start = (f"{AUTO_FRACTION:g} x the overlap's radius (at most {AUTO_TRANSLATION * 1000:g} mm)"
             if pert["translation"] == "auto" else f"{pert['translation'] * 1000:g} mm")
    done = [e for e in reg["edges"] if e["iterations"] > 0]
    worst = (f"; largest error {max(e['translation_error'] for e in done) * 1000:.3g} mm, "
             f"{max(e['rotation_error_deg'] for e in done):.3g}°" if done else "")
    views = len(doc["views"])
    lines = [f"registration {reg['converged']}/{reg['total']} edges converged within {th['translation'] * 1000:g} mm "
             f"and {th['rotation_deg']:g}° from starts {start} and {pert['rotation_deg']:g}° off{worst}; "
             f"{reg['unconstrained']} unconstrained; the converged, constrained edges "
             + ("connect all " if reg["connected"] else "do not connect the ") + f"{views} scans "
             f"({reg['engine']}, {reg['seconds']:.2f} s)"]
    for e in reg["edges"]:
        if e["converged"] and not e["unconstrained"]:
            continue
        a, b = e["views"]
        state = "converged" if e["converged"] else "failed"
        lines.append(f"  edge {a}-{b} ({doc['views'][a]['name']}, {doc['views'][b]['name']}) {state}: {e['reason']}")
    return lines


def cmd_verify(args):
    began = time.perf_counter()
    stride, registration = _check_options(args)
    outputs = Outputs()
    outputs.add(args.out, "--out")
    scans = check_folder(args.scans, "--scans") if args.scans else None
    doc = load_document(args.plan)
    if not doc["views"]:
        raise PlanInputError(f"plan {args.plan} has no views: nothing to verify")
    if registration is not None and not doc["registration"]["edges"]:
        raise PlanInputError(f"plan {args.plan} has no registration edges: nothing to register (--register)")
    target.check_mesh_file(args.mesh, args.object)
    objects, name, source = load_targets(args)
    mesh, caster = planning.prepare(objects, name, source, args.backend)
    check_overlap(doc, mesh)
    created = None
    try:
        on_scan = None
        if scans is not None:
            folder, exists = scans
            if not exists:
                try:
                    os.mkdir(folder)
                except OSError as exc:
                    raise PlanInputError(f"cannot write --scans {args.scans}: {exc.strerror or exc}") from None
                created = folder

            def write_scan(s):
                path = os.path.join(folder, f"scan_{s.view:03d}.ply")
                option = f"scan {s.view} of --scans"
                outputs.add(path, option)
                outputs.stage(option, lambda temp: write_ply(temp, s))

            on_scan = write_scan

        result = verify_plan(doc, mesh, caster, stride=stride, max_rays=args.max_rays, noise=args.range_noise,
                             dropout=args.dropout, seed=args.seed, on_scan=on_scan,
                             progress=ProgressBar(not args.quiet), registration=registration)
        block = result.block
        block["scale"] = float(args.scale)
        doc["verification"] = block
        if args.out:
            outputs.stage("--out", lambda path: save_document(doc, path))
        outputs.commit()
        created = None
    finally:
        outputs.discard()
        if created is not None:
            try:
                os.rmdir(created)
            except OSError:
                pass
    print(summary(doc, mesh, block, args.plan, time.perf_counter() - began))
    return 0
