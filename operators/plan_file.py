"""Export and import of the view-plan JSON."""

import json

import bpy
from bpy_extras.io_utils import ExportHelper, ImportHelper

from ..addon import planning, scene
from ..core.errors import PlanFormatError, PlanInputError
from ..core.plan import dumps, load_document, validate_document, write_atomic
from .poll import check


def plan_present():
    """Whether the scene holds a plan (its text datablock and registration graph), without reading it."""
    text = bpy.data.texts.get(scene.PLAN_TEXT)
    graph = bpy.data.objects.get(scene.GRAPH)
    return text is not None and graph is not None and bool(graph.get(scene.OWNED))


def current_document():
    """The scene's plan (kept as a text datablock when it was built), or None when there is no plan.

    Raises PlanFormatError when that text was edited into something that is not JSON.
    """
    if not plan_present():
        return None
    text = bpy.data.texts[scene.PLAN_TEXT]
    try:
        return json.loads(text.as_string())
    except (ValueError, RecursionError):
        raise PlanFormatError(f"the text '{scene.PLAN_TEXT}' that holds the plan is no longer valid JSON") from None


def export_problem():
    try:
        return "There is no plan to export: plan first" if current_document() is None else None
    except PlanFormatError as exc:
        return str(exc)


class ExportDocument(ExportHelper):
    """An export of the scene's plan, checked whole first, to a file written atomically: a subclass gives
    `text(doc)` and `written(doc)`, the report's words."""

    bl_options = {"REGISTER"}

    @classmethod
    def poll(cls, context):
        return check(cls, export_problem())

    def execute(self, context):
        try:
            doc = validate_document(current_document())
            write_atomic(self.filepath, self.text(doc))
        except (OSError, PlanInputError) as exc:
            self.report({"ERROR"}, f"Could not write {self.filepath}: {getattr(exc, 'strerror', None) or exc}")
            return {"CANCELLED"}
        self.report({"INFO"}, self.written(doc))
        return {"FINISHED"}


class SCANPLANNER_OT_export_plan(ExportDocument, bpy.types.Operator):
    """Write the current plan as a view-plan JSON file"""

    bl_idname = "scan_planner.export_plan"
    bl_label = "Export Plan"
    filename_ext = ".json"
    filter_glob: bpy.props.StringProperty(default="*.json", options={"HIDDEN"})

    def text(self, doc):
        return dumps(doc)

    def written(self, doc):
        return f"Plan written to {self.filepath}"


class SCANPLANNER_OT_import_plan(bpy.types.Operator, ImportHelper):
    """Read a view-plan JSON file and build its scanners and registration graph"""

    bl_idname = "scan_planner.import_plan"
    bl_label = "Import Plan"
    bl_options = {"REGISTER", "UNDO"}
    filename_ext = ".json"
    filter_glob: bpy.props.StringProperty(default="*.json", options={"HIDDEN"})

    def execute(self, context):
        # The file is checked completely before the scene changes; a refusal leaves it as it was.
        try:
            doc = load_document(self.filepath)
            target = bpy.data.objects.get(doc["target"]["name"])
            targets = [target] if target is not None and target.type == "MESH" else []
            scene.build_plan(doc, targets, scene=context.scene)
        except PlanInputError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        planning.record(doc, context.scene)
        self.report({"INFO"}, f"Imported {len(doc['views'])} views from {self.filepath}")
        return {"FINISHED"}
