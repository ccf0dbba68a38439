"""Plan and Clear: the planner run on the active mesh, modal with progress and Esc in the UI (`modal`)."""

import bpy

from ..addon import planning, scene
from ..addon.job import PlanJob
from ..core import budget
from ..core.errors import PlanInputError
from .modal import JobOperator
from .poll import check, mesh_problem


def target_problem(context):
    """Why the active object cannot be planned, or None."""
    ob = context.active_object
    if ob is None:
        return "No active object: select the mesh to plan"
    return mesh_problem(context, ob, "Active object", "plan", "select the target mesh")


class SCANPLANNER_OT_plan_scan(JobOperator, bpy.types.Operator):
    """Plan scanner views that cover the active mesh and register with each other"""

    bl_idname = "scan_planner.plan"
    bl_label = "Plan Scan"
    bl_options = {"REGISTER", "UNDO"}
    cancelled_message = "Planning cancelled; the scene is unchanged"

    @classmethod
    def poll(cls, context):
        # In the UI the button is disabled with the reason; a script call gets the reason as a report.
        return context.area is None or check(cls, target_problem(context))

    def _start(self, context):
        problem = target_problem(context)
        if problem:
            self.report({"ERROR"}, problem)
            return False
        settings = context.scene.scan_planner
        try:
            plan_settings = settings.to_plan_settings()
            rough = settings.to_rough()
            self.objects = [context.active_object]
            # A rough copy (Rough Faces, Rough Noise) is made of the target's triangles; the object is untouched.
            mesh, caster, self.rough = planning.prepare_rough(self.objects, context.active_object.name, "",
                                                              settings.resolved_backend(context), rough,
                                                              "Rough Faces")
            # Sizes that would not fit in memory are refused here, before a worker starts (under a second).
            memory = budget.check(mesh, plan_settings, caster)
        except PlanInputError as exc:
            self.report({"ERROR"}, str(exc))
            return False
        self.job = PlanJob(mesh, plan_settings, caster, bpy.app.version_string, memory)
        return True

    def _apply(self, context):
        doc = planning.apply(self.job.result, self.objects, context.scene, rough=self.rough)
        space = context.space_data
        if space is not None and space.type == "VIEW_3D":
            space.shading.color_type = "VERTEX"       # Solid mode shows the scan_coverage colours
        rough = doc["target"].get("rough")
        on = f" (on a rough copy of {doc['target']['faces']} faces)" if rough else ""
        self.report({"INFO"}, f"{planning.summary_line(doc)}; {100 * doc['coverage']['area_fraction_covered']:.1f}% "
                              f"of the area covered{on}, registration "
                              f"{'connected' if doc['registration']['connected'] else 'NOT connected'}")
        hint = planning.coverage_hint(doc)
        if hint:
            self.report({"WARNING"}, hint[0].upper() + hint[1:])
        if self.job.result.tour_note:
            self.report({"WARNING"}, f"No tour, the views are in coverage order: {self.job.result.tour_note}")
        return {"FINISHED"}


class SCANPLANNER_OT_clear_plan(bpy.types.Operator):
    """Remove the plan (the "Scan Plan" collection's contents); nothing else is touched"""

    bl_idname = "scan_planner.clear"
    bl_label = "Clear Plan"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        coll = bpy.data.collections.get(scene.COLLECTION)
        return check(cls, "There is no plan to clear" if coll is None or not coll.objects else None)

    def execute(self, context):
        scene.clear_plan()
        text = bpy.data.texts.get(scene.PLAN_TEXT)
        if text is not None:
            bpy.data.texts.remove(text)
        settings = context.scene.scan_planner
        settings.views.clear()
        settings.summary = ""
        settings.tour_summary = ""
        settings.verified = False
        self.report({"INFO"}, "Plan cleared")
        return {"FINISHED"}
