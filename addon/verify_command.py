"""The `verify` sub-command behind addon/cli.py: a plan's scans simulated on the fine model.

    python addon/cli.py verify PLAN.json FINE_MESH [--scale S] --out VERIFIED.json [--scans DIR]

writes the plan with its `verification` block (core/verify.py) and, with --scans, one point cloud a view
(DIR/scan_NNN.ply, binary little-endian, x y z float and an int `view`). Exit status as `plan`: 0 done,
2 invalid input (one line on stderr, nothing written), 130 interrupted, 1 internal error.
"""

import math
import os
import time

from ..core.errors import PlanInputError
from ..core.plan import load_document, save_document
from ..core.simulate import DEFAULT_MAX_RAYS, write_ply
from ..core.verify import check_overlap, verify_plan
from . import planning, target
from .commands import Outputs, ProgressBar, load_targets
from .defaults import BACKEND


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
    p.add_argument("--seed", type=int, default=0, help="seed of the noise and dropouts (default 0)")
    p.add_argument("--backend", choices=("auto", "bvh", "embree"), default=BACKEND,
                   help="ray casting: Blender's BVH tree or Embree (auto: Embree when installed)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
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
    return _stride(args.stride)


def check_scans_dir(path):
    """Refuse a --scans folder that cannot be written, before any work; returns (folder, whether it exists)."""
    full = os.path.realpath(os.path.abspath(path))
    if os.path.exists(full):
        if not os.path.isdir(full):
            raise PlanInputError(f"cannot write --scans {path}: it is not a folder")
        if not os.access(full, os.W_OK | os.X_OK):
            raise PlanInputError(f"cannot write --scans {path}: permission denied")
        return full, True
    parent = os.path.dirname(full)
    if not os.path.isdir(parent):
        raise PlanInputError(f"cannot write --scans {path}: folder {os.path.dirname(os.path.abspath(path))} "
                             "does not exist")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise PlanInputError(f"cannot write --scans {path}: permission denied")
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
    lines.append(f"time        verification {block['seconds']:.2f} s"
                 + (f", total {total:.2f} s (with reading the fine mesh)" if total is not None else ""))
    return "\n".join(lines)


def cmd_verify(args):
    began = time.perf_counter()
    stride = _check_options(args)
    outputs = Outputs()
    outputs.add(args.out, "--out")
    scans = check_scans_dir(args.scans) if args.scans else None
    doc = load_document(args.plan)
    if not doc["views"]:
        raise PlanInputError(f"plan {args.plan} has no views: nothing to verify")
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
                             progress=ProgressBar(not args.quiet))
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
