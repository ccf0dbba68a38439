"""Operators (one user action each): plan, clear, reset the sensor, export/import, export the stations, select and
look through views, verify; `modal` the shared modal-or-blocking run of a job, `poll` the shared poll check."""

import bpy

from .plan import SCANPLANNER_OT_clear_plan, SCANPLANNER_OT_plan_scan
from .plan_file import SCANPLANNER_OT_export_plan, SCANPLANNER_OT_import_plan
from .reset_sensor import SCANPLANNER_OT_reset_sensor
from .stations import SCANPLANNER_OT_export_stations
from .verify import SCANPLANNER_OT_verify
from .views import SCANPLANNER_OT_look_through_view, SCANPLANNER_OT_select_view

classes = (SCANPLANNER_OT_plan_scan, SCANPLANNER_OT_clear_plan, SCANPLANNER_OT_reset_sensor,
           SCANPLANNER_OT_export_plan, SCANPLANNER_OT_import_plan, SCANPLANNER_OT_select_view,
           SCANPLANNER_OT_look_through_view, SCANPLANNER_OT_verify, SCANPLANNER_OT_export_stations)
register, unregister = bpy.utils.register_classes_factory(classes)
