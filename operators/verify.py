"""Verify: the scene's plan scanned (simulated) on the fine model, modal with progress and Esc in the UI."""

import math

import bpy

from ..addon import planning, scene, verification
from ..addon.job import VerifyJob
from ..core.errors import PlanInputError
from ..core.plan import dumps, validate_document
from ..core.verify import check_overlap
from .modal import JobOperator
from .plan_file import current_document, plan_present
from .poll import check, mesh_problem

OVERLAP_HINT = "check the fine object's location and scale"


def verify_problem(context):
    """Why the plan cannot be verified now, or None."""
    if not plan_present():
        return "There is no plan to verify: plan first (or import one)"
    ob = context.scene.scan_planner.fine_object
    if ob is None:
        return "Choose the fine model to verify against (Verification: Fine Model)"
    return mesh_problem(context, ob, "Fine model", "verify", "choose the fine model")


class SCANPLANNER_OT_verify(JobOperator, bpy.types.Operator):
    """Simulate the plan's scans on the fine model and colour what they measure (scan_verified)"""

    bl_idname = "scan_planner.verify"
    bl_label = "Verify"
    bl_options = {"REGISTER", "UNDO"}
    cancelled_message = "Verification cancelled; the scene is unchanged"

    @classmethod
    def poll(cls, context):
        return check(cls, verify_problem(context))

    def _start(self, context):
        problem = verify_problem(context)
        if problem:
            self.report({"ERROR"}, problem)
            return False
        settings = context.scene.scan_planner
        fine = settings.fine_object
        try:
            doc = validate_document(current_document())
            if not doc["views"]:
                raise PlanInputError("The plan has no views: nothing to verify")
            mesh, caster = planning.prepare([fine], fine.name, "", settings.resolved_backend(context))
            check_overlap(doc, mesh, OVERLAP_HINT)
        except PlanInputError as exc:
            self.report({"ERROR"}, str(exc)[0].upper() + str(exc)[1:])
            return False
        self.doc, self.fine, self.mesh = doc, fine, mesh
        self.job = VerifyJob(doc, mesh, caster, settings.verify_max_rays, keep_scans=settings.import_scans)
        return True

    def _apply(self, context):
        settings = context.scene.scan_planner
        result, doc, fine, keep = self.job.result, self.doc, self.fine, self.job.keep_scans
        if not plan_present():
            self.report({"ERROR"}, "The plan was removed during the verification; nothing was changed")
            return {"CANCELLED"}
        try:                                  # the object may have gone or changed while the worker ran
            verified = verification.polygon_verified(fine, self.mesh, result)
        except (ReferenceError, PlanInputError):
            self.report({"ERROR"}, "The fine model was removed or edited during the verification; nothing "
                                   "was changed")
            return {"CANCELLED"}
        block = dict(result.block, fine_object=fine.name)
        scene.paint_verified(fine, verified)
        t = doc["target"]
        radius = 0.002 * math.dist(t["bbox_min"], t["bbox_max"])
        scene.build_scan_points(self.job.scans if keep else [], context.scene, radius)
        doc["verification"] = block           # Export Plan writes the verified plan, as `verify --out` does
        bpy.data.texts[scene.PLAN_TEXT].from_string(dumps(doc))
        verification.record(settings, block, doc, fine)
        space = context.space_data
        if space is not None and space.type == "VIEW_3D":
            space.shading.color_type = "VERTEX"       # Solid mode shows the scan_verified colours
        unc = block["uncovered"]
        points = sum(len(p) for _, p in self.job.scans) if keep else None
        self.report({"INFO"}, f"Verified {100 * block['area_fraction_verified']:.1f}% of '{fine.name}' (the plan "
                              f"estimated {100 * settings.verified_estimated:.1f}%); {len(unc['regions'])} "
                              f"uncovered regions, {unc['area']:.4g} m²"
                              + (f"; {len(self.job.scans)} scans imported ({points} points)"
                                 if points is not None else ""))
        return {"FINISHED"}

