"""Each sidebar panel: registered in the right place, and its draw() uses only properties and operators
that exist (checked through a layout that records every call)."""

import types

import bpy
import pytest


class RecordingLayout:
    """Stands in for UILayout: records prop() and operator() calls, returns itself for sub-layouts."""

    def __init__(self, log):
        self.log = log
        self.use_property_split = False
        self.enabled = True
        self.scale_y = 1.0

    def _sub(self, *args, **kwargs):
        return self

    row = column = box = split = _sub

    def prop(self, data, name, **kwargs):
        self.log.append(("prop", data, name))

    def operator(self, idname, **kwargs):
        self.log.append(("operator", idname))
        return types.SimpleNamespace()

    def label(self, **kwargs):
        self.log.append(("label", kwargs.get("text", "")))

    def template_list(self, list_type, list_id, data, prop, active_data, active_prop, **kwargs):
        self.log.append(("template_list", list_type, data, prop, active_data, active_prop))


def panel_classes(ext):
    import importlib
    return importlib.import_module(f"{ext.__name__}.panels.sidebar").classes


def test_panels_live_in_the_scan_plan_tab(registered):
    panels = [c for c in panel_classes(registered) if issubclass(c, bpy.types.Panel)]
    assert len(panels) == 8
    for cls in panels:
        registered_cls = getattr(bpy.types, cls.__name__)
        assert registered_cls.bl_space_type == "VIEW_3D" and registered_cls.bl_region_type == "UI"
        assert registered_cls.bl_category == "Scan Plan"
    children = [c for c in panels if getattr(c, "bl_parent_id", "")]
    assert {c.bl_parent_id for c in children} == {"SCANPLANNER_PT_main"}
    assert {c.bl_label for c in children} == {"Target", "Sensor", "Sampling and Candidates", "Solver", "Results",
                                              "Verification", "Plan File"}


@pytest.mark.parametrize("situation", ["empty", "mesh", "tls", "planned", "verified", "camera"])
def test_draw_uses_only_existing_names(registered, situation):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    if situation != "empty":
        bpy.ops.mesh.primitive_monkey_add(size=0.25)
    if situation == "tls":
        scene.scan_planner.preset = "phase-shift-tls"
    if situation in ("planned", "verified"):
        scene.scan_planner.samples, scene.scan_planner.candidates = 300, 150
        scene.scan_planner.solver = "best"
        bpy.ops.scan_planner.plan()
    if situation == "verified":
        scene.scan_planner.fine_object = bpy.context.active_object      # the target itself, as the fine model
        scene.scan_planner.verify_max_rays = 20_000
        assert bpy.ops.scan_planner.verify() == {"FINISHED"}
    if situation == "camera":
        cam = bpy.data.objects.new("Cam", bpy.data.cameras.new("Cam"))
        scene.collection.objects.link(cam)
        bpy.context.view_layer.objects.active = cam
    log = []
    for cls in panel_classes(registered):
        if issubclass(cls, bpy.types.Panel):
            cls.draw(types.SimpleNamespace(layout=RecordingLayout(log)), bpy.context)
    props = [(d, n) for kind, *rest in log if kind == "prop" for d, n in [rest]]
    assert props, "panels drew no property"
    for data, name in props:
        assert name in data.bl_rna.properties, f"{type(data).__name__} has no property {name!r}"
    for kind, *rest in log:
        if kind == "operator":
            category, op = rest[0].split(".")
            assert hasattr(getattr(bpy.ops, category), op) and getattr(getattr(bpy.ops, category), op).idname()
        if kind == "template_list":
            list_type, data, prop, active_data, active_prop = rest
            assert hasattr(bpy.types, list_type)
            assert prop in data.bl_rna.properties and active_prop in active_data.bl_rna.properties
    labels = [r[0] for k, *r in log if k == "label"]
    if situation == "empty":
        assert "No active object" in labels
    if situation == "camera":
        assert "Cam is not a mesh" in labels
    if situation == "planned":
        assert any(t.endswith("proven optimal") or "more than the optimum" in t for t in labels)
    if situation == "verified":
        assert any(t.startswith("Verified ") and t.endswith("% of Suzanne") for t in labels)
        assert any(" uncovered regions, " in t for t in labels)


def test_disabled_buttons_say_why(registered):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    # No plan: Clear, Export, Select View, Verify and Look Through are disabled, each with its reason.
    for op, reason in ((bpy.ops.scan_planner.clear, "There is no plan to clear"),
                       (bpy.ops.scan_planner.export_plan, "There is no plan to export"),
                       (bpy.ops.scan_planner.select_view, "There is no plan"),
                       (bpy.ops.scan_planner.verify, "There is no plan to verify"),
                       (bpy.ops.scan_planner.look_through, "Select a planned view first")):
        assert not op.poll()
        with pytest.raises(RuntimeError, match=reason):
            op()
