"""Plan and Clear: the planner run on the active mesh, modal with progress and Esc in the UI."""

import threading

import bpy

from ..addon import planning, scene
from ..addon.job import PlanJob
from ..addon.target import kind_of
from ..core import budget
from ..core.errors import PlanInputError
from .poll import check


def target_problem(context):
    """Why the active object cannot be planned, or None."""
    ob = context.active_object
    if ob is None:
        return "No active object: select the mesh to plan"
    if ob.type != "MESH":
        return f"Active object '{ob.name}' is {kind_of(ob)}, not a mesh"
    if context.mode != "OBJECT":
        return "Switch to Object Mode to plan"
    if ob.get(scene.OWNED):
        return f"'{ob.name}' belongs to the plan; select the target mesh"
    if len(ob.data.polygons) == 0:
        return f"Mesh '{ob.name}' has no faces"
    return None


class SCANPLANNER_OT_plan_scan(bpy.types.Operator):
    """Plan scanner views that cover the active mesh and register with each other"""

    bl_idname = "scan_planner.plan"
    bl_label = "Plan Scan"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        # In the UI the button is disabled with the reason; a script call gets the reason as a report.
        return context.area is None or check(cls, target_problem(context))

    def _is_modal(self, context):
        """Modal (a worker thread, progress, Esc) only with a user interface; blocking in background mode."""
        return not bpy.app.background and context.window is not None

    def _start(self, context):
        problem = target_problem(context)
        if problem:
            self.report({"ERROR"}, problem)
            return False
        settings = context.scene.scan_planner
        try:
            plan_settings = settings.to_plan_settings()
            self.objects = [context.active_object]
            mesh, caster = planning.prepare(self.objects, context.active_object.name, "",
                                            settings.resolved_backend(context))
            # Sizes that would not fit in memory are refused here, before a worker starts (under a second).
            memory = budget.check(mesh, plan_settings, caster)
        except PlanInputError as exc:
            self.report({"ERROR"}, str(exc))
            return False
        self.job = PlanJob(mesh, plan_settings, caster, bpy.app.version_string, memory)
        return True

    def _finish(self, context):
        job = self.job
        if job.cancel_requested:        # Esc (or Blender's cancel): even a run that has just ended is dropped
            self.report({"WARNING"}, "Planning cancelled; the scene is unchanged")
            return {"CANCELLED"}
        if job.error:
            self.report({"ERROR"}, job.error)
            return {"CANCELLED"}
        doc = planning.apply(job.result, self.objects, context.scene)
        space = context.space_data
        if space is not None and space.type == "VIEW_3D":
            space.shading.color_type = "VERTEX"       # Solid mode shows the scan_coverage colours
        self.report({"INFO"}, f"{planning.summary_line(doc)}; {100 * doc['coverage']['area_fraction_covered']:.1f}% "
                              f"of the area covered, registration "
                              f"{'connected' if doc['registration']['connected'] else 'NOT connected'}")
        hint = planning.coverage_hint(doc)
        if hint:
            self.report({"WARNING"}, hint[0].upper() + hint[1:])
        return {"FINISHED"}

    def execute(self, context):
        # Blocking: background mode, or called from a script.
        if not self._start(context):
            return {"CANCELLED"}
        self.job.run()
        return self._finish(context)

    def invoke(self, context, event):
        if not self._is_modal(context):
            return self.execute(context)
        if not self._start(context):
            return {"CANCELLED"}
        self.thread = threading.Thread(target=self.job.run, name="scan-planner", daemon=True)
        wm = context.window_manager
        self.timer = wm.event_timer_add(0.1, window=context.window)
        wm.progress_begin(0.0, 1.0)
        wm.modal_handler_add(self)
        self.thread.start()
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        job = self.job
        if event.type == "ESC":
            job.cancel_requested = True
        if event.type != "TIMER" and not job.cancel_requested:
            return {"PASS_THROUGH"}
        context.window_manager.progress_update(job.progress)
        context.workspace.status_text_set(f"Scan Planner: {job.text} ({100 * job.progress:.0f}%), Esc to cancel")
        if self.thread.is_alive():
            return {"RUNNING_MODAL"}
        self._end_modal(context)
        return self._finish(context)

    def cancel(self, context):
        # Blender ends the modal operator (file closed, window gone): stop the worker, change nothing.
        self.job.cancel_requested = True
        self.thread.join()
        self._end_modal(context)

    def _end_modal(self, context):
        if self.timer is None:          # ended already
            return
        wm = context.window_manager
        wm.event_timer_remove(self.timer)
        self.timer = None
        wm.progress_end()
        if context.workspace is not None:
            context.workspace.status_text_set(None)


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
        self.report({"INFO"}, "Plan cleared")
        return {"FINISHED"}
