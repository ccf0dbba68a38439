"""The `report` sub-command behind addon/cli.py: a plan's pictures, figures and numbers as one HTML page.

    python addon/cli.py report PLAN.json [MESH] [--object NAME] [--scale S] [--view-pictures N] --out DIR

writes DIR/index.html and the files it shows beside it (addon/report.py; DIR is made when its parent exists).
The target is the plan's own (`target.source`: the file it was planned on, at the plan's scale, or Blender's
Suzanne) unless MESH is given. Exit status as `plan`: 0 done, 2 invalid input (one line on stderr, nothing
written), 130 interrupted, 1 internal error.
"""

import argparse
import math
import os
import time

from ..core.errors import PlanInputError
from ..core.plan import load_document
from ..core.verify import check_overlap
from . import planning, report, target
from .commands import Outputs, ProgressBar, complete_png, load_targets
from .defaults import BACKEND
from .verify_command import check_folder

BUILTIN_SUZANNE = "builtin:suzanne"


def add_parser(sub):
    """Add the `report` sub-command to the sub-parsers `sub` of addon/commands.py's build_parser."""
    p = sub.add_parser("report", help="write a plan's pictures, figures and numbers as an HTML page")
    p.add_argument("plan", metavar="PLAN.json", help="view-plan JSON (as `plan --out` or `verify --out` write)")
    p.add_argument("mesh", metavar="MESH", nargs="?",
                   help="the target's mesh file (default: the file the plan names as its target.source)")
    p.add_argument("--object", help="object name (in a .blend, or of the imported file)")
    p.add_argument("--scale", type=float, help="scale applied to the mesh (default: the plan's target.scale)")
    p.add_argument("--out", metavar="DIR", required=True,
                   help="folder of the report (index.html and its pictures; made when missing)")
    p.add_argument("--view-pictures", type=int, default=report.MAX_VIEW_PICTURES, metavar="N",
                   help="pictures through the first N scanners (default %(default)s)")
    p.add_argument("--backend", choices=("auto", "bvh", "embree"), default=BACKEND,
                   help="ray casting: Blender's BVH tree or Embree (auto: Embree when installed)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def target_args(args, doc):
    """The mesh, object and scale to load: MESH and its options, else the plan's target.source."""
    t = doc["target"]
    scale = float(t["scale"]) if args.scale is None else args.scale
    if not (math.isfinite(scale) and scale > 0):
        raise PlanInputError(f"--scale must be a positive number, got {scale:g}")
    if args.mesh is not None:
        target.check_mesh_file(args.mesh, args.object)
        return argparse.Namespace(mesh=args.mesh, object=args.object, scale=scale)
    source = t.get("source") or ""
    if source == BUILTIN_SUZANNE:
        return argparse.Namespace(mesh=None, object=None, scale=scale)
    if not source or not os.path.isfile(source):
        where = f"names its target as {source}, which is not a file here" if source else "names no target file"
        raise PlanInputError(f"plan {args.plan} {where}: give the mesh, report {args.plan} MESH --out DIR")
    obj = args.object or (t["name"] if source.lower().endswith(".blend") else None)
    target.check_mesh_file(source, obj)
    return argparse.Namespace(mesh=source, object=obj, scale=scale)


def cmd_report(args):
    began = time.perf_counter()
    if args.view_pictures < 0:
        raise PlanInputError(f"--view-pictures must be a whole number >= 0, got {args.view_pictures}")
    doc = load_document(args.plan)
    if not doc["views"]:
        raise PlanInputError(f"plan {args.plan} has no views: nothing to report")
    folder, _ = check_folder(args.out, "--out")
    load = target_args(args, doc)
    names = report.asset_names(doc, args.view_pictures)
    made = []                       # folders made here, removed again when the report fails
    outputs = Outputs()
    try:
        # Every file checked before any work: its folder made, nothing in the way.
        for sub in [folder] + sorted({os.path.join(folder, os.path.dirname(n)) for n in names if os.path.dirname(n)}):
            if not os.path.isdir(sub):
                try:
                    os.mkdir(sub)
                except OSError as exc:
                    raise PlanInputError(f"cannot write --out {args.out}: {exc.strerror or exc}") from None
                made.append(sub)
        for n in names:
            outputs.add(os.path.join(folder, n), f"{n} of --out")
        objects, _, source = load_targets(load)
        mesh, caster = planning.prepare(objects, doc["target"]["name"], source, args.backend)
        check_overlap(doc, mesh, "the plan's target and this mesh differ: give the mesh it was planned on, "
                                 "see --scale")

        def stage(n, write):
            outputs.stage(f"{n} of --out", write, complete=complete_png if n.endswith(".png") else None)

        progress = ProgressBar(not args.quiet)
        report.write_report(doc, objects, mesh, caster, stage, planning.summary_line(doc), progress,
                            args.view_pictures)
        outputs.commit()
        made = []
    finally:
        outputs.discard()
        for sub in reversed(made):
            try:
                os.rmdir(sub)
            except OSError:
                pass
    shown = min(len(doc["views"]), args.view_pictures)
    print(f"report      {os.path.join(args.out, 'index.html')}: {len(names)} files, {shown} of "
          f"{len(doc['views'])} views pictured ({time.perf_counter() - began:.1f} s)")
    return 0
