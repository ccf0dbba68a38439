"""Reset Sensor: the sensor back to the default preset of the add-on preferences."""

import bpy

from ..addon.properties import default_preset
from .poll import check


class SCANPLANNER_OT_reset_sensor(bpy.types.Operator):
    """Set the sensor to the default preset of the add-on preferences"""

    bl_idname = "scan_planner.reset_sensor"
    bl_label = "Reset Sensor"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        name = default_preset(context)
        return check(cls, f"The sensor is already the default preset '{name}'"
                     if context.scene.scan_planner.preset == name else None)

    def execute(self, context):
        name = default_preset(context)
        context.scene.scan_planner.preset = name
        self.report({"INFO"}, f"Sensor set to {name}")
        return {"FINISHED"}
