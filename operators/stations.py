"""Export Stations: the plan's stations as a CSV file for the crew (core/stations.py, as `plan --stations`)."""

import bpy
from bpy_extras.io_utils import ExportHelper

from ..core.errors import PlanInputError
from ..core.plan import validate_document, write_atomic
from ..core.stations import stations_csv
from .plan_file import current_document, export_problem
from .poll import check


class SCANPLANNER_OT_export_stations(bpy.types.Operator, ExportHelper):
    """Write the plan's stations as CSV: id, name, x, y, z, heading, pitch, roll (degrees), the view each registers
    to and the coverage it adds"""

    bl_idname = "scan_planner.export_stations"
    bl_label = "Export Stations"
    bl_options = {"REGISTER"}
    filename_ext = ".csv"
    filter_glob: bpy.props.StringProperty(default="*.csv", options={"HIDDEN"})

    @classmethod
    def poll(cls, context):
        return check(cls, export_problem())

    def execute(self, context):
        try:
            doc = validate_document(current_document())
            write_atomic(self.filepath, stations_csv(doc))
        except (OSError, PlanInputError) as exc:
            self.report({"ERROR"}, f"Could not write {self.filepath}: {getattr(exc, 'strerror', None) or exc}")
            return {"CANCELLED"}
        self.report({"INFO"}, f"{len(doc['views'])} stations written to {self.filepath}")
        return {"FINISHED"}
