"""Export Stations: the plan's stations as a CSV file for the crew (core/stations.py, as `plan --stations`)."""

import bpy

from ..core.stations import stations_csv
from .plan_file import ExportDocument


class SCANPLANNER_OT_export_stations(ExportDocument, bpy.types.Operator):
    """Write the plan's stations as CSV: id, name, x, y, z, heading, pitch, roll (degrees), the view each registers
    to and the coverage it adds"""

    bl_idname = "scan_planner.export_stations"
    bl_label = "Export Stations"
    filename_ext = ".csv"
    filter_glob: bpy.props.StringProperty(default="*.csv", options={"HIDDEN"})

    def text(self, doc):
        return stations_csv(doc)

    def written(self, doc):
        return f"{len(doc['views'])} stations written to {self.filepath}"
