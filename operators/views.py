"""Selecting a planned view and looking through it."""

import bpy

from ..addon import scene
from .poll import check


class SCANPLANNER_OT_select_view(bpy.types.Operator):
    """Select a planned scanner and make it the scene camera"""

    bl_idname = "scan_planner.select_view"
    bl_label = "Select View"
    bl_options = {"REGISTER", "UNDO"}

    index: bpy.props.IntProperty(name="View", default=0, min=0, description="Position in the acquisition order")

    @classmethod
    def poll(cls, context):
        return check(cls, None if scene.plan_views() else "There is no plan: plan first")

    def execute(self, context):
        views = scene.plan_views()
        if self.index >= len(views):
            self.report({"ERROR"}, f"The plan has {len(views)} views; there is no view {self.index}")
            return {"CANCELLED"}
        scene.select_view(context, views[self.index].name)
        context.scene.scan_planner["active_view"] = self.index
        return {"FINISHED"}


def view_problem(ob):
    """Why `ob` cannot be looked through, or None."""
    if ob is None or not ob.get(scene.OWNED) or "scan_view_id" not in ob:
        return "Select a planned view first"
    if ob.type != "CAMERA":
        return "A terrestrial scanner marker has no camera to look through"
    return None


class SCANPLANNER_OT_look_through_view(bpy.types.Operator):
    """Look through the selected planned scanner in the 3D viewport"""

    bl_idname = "scan_planner.look_through"
    bl_label = "Look Through View"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        return check(cls, view_problem(context.active_object))

    def execute(self, context):
        ob = context.active_object
        context.scene.camera = ob
        space = context.space_data
        if space is not None and space.type == "VIEW_3D":
            space.region_3d.view_perspective = "CAMERA"
        self.report({"INFO"}, f"Looking through {ob.name}")
        return {"FINISHED"}
