"""Operators (one user action each): plan, clear, reset the sensor, export/import, select and look through views."""

import bpy

from .plan import SCANPLANNER_OT_clear_plan, SCANPLANNER_OT_plan_scan
from .plan_file import SCANPLANNER_OT_export_plan, SCANPLANNER_OT_import_plan
from .reset_sensor import SCANPLANNER_OT_reset_sensor
from .views import SCANPLANNER_OT_look_through_view, SCANPLANNER_OT_select_view

classes = (SCANPLANNER_OT_plan_scan, SCANPLANNER_OT_clear_plan, SCANPLANNER_OT_reset_sensor,
           SCANPLANNER_OT_export_plan, SCANPLANNER_OT_import_plan, SCANPLANNER_OT_select_view,
           SCANPLANNER_OT_look_through_view)
register, unregister = bpy.utils.register_classes_factory(classes)
