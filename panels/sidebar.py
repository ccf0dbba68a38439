"""The "Scan Plan" tab of the 3D viewport sidebar: a parent panel and one subpanel per step."""


import bpy


CATEGORY = "Scan Plan"


class _Sidebar:
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = CATEGORY


class SCANPLANNER_PT_main(_Sidebar, bpy.types.Panel):
    bl_label = "Scan Planner"
    bl_idname = "SCANPLANNER_PT_main"

    def draw(self, context):
        layout = self.layout
        row = layout.row(align=True)
        row.scale_y = 1.4
        row.operator("scan_planner.plan", icon="VIEW_CAMERA")
        row.operator("scan_planner.clear", text="", icon="TRASH")


class SCANPLANNER_PT_target(_Sidebar, bpy.types.Panel):
    bl_label = "Target"
    bl_parent_id = "SCANPLANNER_PT_main"

    def draw(self, context):
        layout = self.layout
        ob = context.active_object
        if ob is None:
            layout.label(text="No active object", icon="ERROR")
        elif ob.type != "MESH":
            layout.label(text=f"{ob.name} is not a mesh", icon="ERROR")
        else:
            me = ob.data
            layout.label(text=ob.name, icon="MESH_DATA")
            col = layout.column(align=True)
            col.label(text=f"{len(me.polygons)} faces")
            if len(me.polygons) == 0:
                layout.label(text="The mesh has no faces", icon="ERROR")
            else:
                col.label(text=f"{mesh_area(ob):.4g} m² (world space)")
        s = context.scene.scan_planner
        col = layout.column(align=True)
        col.use_property_split = True
        col.prop(s, "rough_faces")
        col.prop(s, "rough_noise")


def mesh_area(ob):
    import numpy as np
    me = ob.data
    areas = np.empty(len(me.polygons))
    me.polygons.foreach_get("area", areas)
    scale = abs(float(np.linalg.det(np.array(ob.matrix_world)[:3, :3]))) ** (2.0 / 3.0)
    return float(areas.sum()) * scale


class SCANPLANNER_PT_sensor(_Sidebar, bpy.types.Panel):
    bl_label = "Sensor"
    bl_parent_id = "SCANPLANNER_PT_main"

    def draw(self, context):
        s = context.scene.scan_planner
        layout = self.layout
        layout.use_property_split = True
        layout.prop(s, "sensor_type")
        row = layout.row(align=True)
        row.prop(s, "preset")
        row.operator("scan_planner.reset_sensor", text="", icon="LOOP_BACK")
        col = layout.column(align=True)
        col.prop(s, "range_min")
        col.prop(s, "range_max")
        layout.prop(s, "standoff")
        col = layout.column(align=True)
        if s.sensor_type == "tls":
            col.prop(s, "vfov_top")
            col.prop(s, "vfov_bottom")
        else:
            col.prop(s, "fov_h")
            col.prop(s, "fov_v")
        layout.prop(s, "max_incidence")
        if s.sensor_type == "triangulation":
            layout.prop(s, "baseline")
        layout.prop(s, "angular_step")
        layout.prop(s, "min_density")
        layout.prop(s, "frustum_margin")


class SCANPLANNER_PT_candidates(_Sidebar, bpy.types.Panel):
    bl_label = "Sampling and Candidates"
    bl_parent_id = "SCANPLANNER_PT_main"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        s = context.scene.scan_planner
        layout = self.layout
        layout.use_property_split = True
        layout.prop(s, "samples")
        layout.prop(s, "candidates")
        layout.prop(s, "candidate_method")
        if s.tripod_grid():
            col = layout.column(align=True)
            col.prop(s, "tripod_height_min", text="Tripod Height Min")
            col.prop(s, "tripod_height_max", text="Max")
            layout.prop(s, "clearance_auto")
            sub = layout.column()
            sub.enabled = not s.clearance_auto
            sub.prop(s, "clearance")
            layout.prop(s, "keep_out")
            layout.prop(s, "scan_area")
        layout.prop(s, "connect_candidates")
        layout.prop(s, "seed")
        layout.prop(s, "backend")


class SCANPLANNER_PT_solver(_Sidebar, bpy.types.Panel):
    bl_label = "Solver"
    bl_parent_id = "SCANPLANNER_PT_main"

    def draw(self, context):
        s = context.scene.scan_planner
        layout = self.layout
        layout.use_property_split = True
        layout.prop(s, "solver")
        layout.prop(s, "registration_threshold")
        layout.prop(s, "target_coverage")
        if s.solver in {"best", "exact", "nbv"}:
            layout.prop(s, "time_limit")
        layout.prop(s, "view_cost")
        if s.view_cost == "distance":
            layout.prop(s, "cost_per_metre")
        layout.prop(s, "order")
        if s.order == "tour":
            layout.prop(s, "use_start")
            sub = layout.column()
            sub.enabled = s.use_start
            sub.prop(s, "start")


class SCANPLANNER_UL_views(bpy.types.UIList):
    """The planned views in acquisition order with the coverage each adds."""

    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index):
        row = layout.row(align=True)
        row.label(text=item.name, icon="LINKED" if item.bridge else "VIEW_CAMERA")
        row.label(text=f"+{100 * item.gain:.1f}%")
        row.label(text=f"{100 * item.coverage_after:.1f}%")


class SCANPLANNER_PT_results(_Sidebar, bpy.types.Panel):
    bl_label = "Results"
    bl_parent_id = "SCANPLANNER_PT_main"

    def draw(self, context):
        s = context.scene.scan_planner
        layout = self.layout
        if not s.views:
            layout.label(text="No plan yet")
            return
        col = layout.column(align=True)
        col.label(text=s.summary, icon="CHECKMARK")
        col.label(text=f"Coverable {100 * s.area_coverable:.1f}%, covered {100 * s.area_covered:.1f}% of the area")
        col.label(text="Registration graph connected" if s.connected else "Registration graph NOT connected",
                  icon="LINKED" if s.connected else "UNLINKED")
        if s.connecting_added:
            col.label(text=f"{s.connecting_added} connecting views added", icon="ADD")
        col.label(text=f"{s.seconds:.2f} s")
        if s.tour_summary:
            col.label(text=f"Tour: {s.tour_summary}", icon="TRACKING")
        layout.template_list("SCANPLANNER_UL_views", "", s, "views", s, "active_view", rows=5)
        row = layout.row(align=True)
        row.operator("scan_planner.look_through", icon="HIDE_OFF")
        row.operator("scan_planner.export_stations", icon="EXPORT")
        row = layout.row(align=True)
        row.prop(s, "show_frustums", toggle=True)
        row.prop(s, "show_graph", toggle=True)
        row.prop(s, "show_labels", toggle=True)
        row = layout.row(align=True)
        row.prop(s, "show_path", toggle=True)
        row.prop(s, "show_numbers", toggle=True)


class SCANPLANNER_PT_verification(_Sidebar, bpy.types.Panel):
    bl_label = "Verification"
    bl_parent_id = "SCANPLANNER_PT_main"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        s = context.scene.scan_planner
        layout = self.layout
        layout.use_property_split = True
        layout.prop(s, "fine_object")
        layout.prop(s, "verify_max_rays")
        layout.prop(s, "import_scans")
        row = layout.row()
        row.scale_y = 1.2
        row.operator("scan_planner.verify", icon="CHECKMARK")
        if not s.verified:
            return
        col = layout.column(align=True)
        col.label(text=f"Verified {100 * s.verified_fraction:.1f}% of {s.verified_object}", icon="CHECKMARK")
        col.label(text=f"Estimated {100 * s.verified_estimated:.1f}%")
        area = s.uncovered_area
        shown = f"{area:.3g} m²" if area >= 1e-3 else f"{1e4 * area:.3g} cm²"
        col.label(text=f"{s.uncovered_regions} uncovered regions, {shown}",
                  icon="ERROR" if s.uncovered_regions else "NONE")
        col.label(text=f"{s.verify_seconds:.2f} s")


class SCANPLANNER_PT_plan_file(_Sidebar, bpy.types.Panel):
    bl_label = "Plan File"
    bl_parent_id = "SCANPLANNER_PT_main"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        row = self.layout.row(align=True)
        row.operator("scan_planner.export_plan", icon="EXPORT")
        row.operator("scan_planner.import_plan", icon="IMPORT")


classes = (SCANPLANNER_PT_main, SCANPLANNER_PT_target, SCANPLANNER_PT_sensor, SCANPLANNER_PT_candidates,
           SCANPLANNER_PT_solver, SCANPLANNER_UL_views, SCANPLANNER_PT_results, SCANPLANNER_PT_verification,
           SCANPLANNER_PT_plan_file)
