"""Settings and results in the PropertyGroup `scene.scan_planner`, and the add-on preferences."""

import importlib.metadata
import math
import os
import sys

import bpy
from bpy.props import (BoolProperty, CollectionProperty, EnumProperty, FloatProperty, FloatVectorProperty,
                       IntProperty, PointerProperty, StringProperty)

from ..core.candidates import DEFAULT_METHOD, METHODS
from ..core.covering import SOLVERS
from ..core.feasible import default_clearance
from ..core.pipeline import PlanSettings
from ..core.rough import RoughModel
from ..core.sensors import DEFAULT_PRESET, PRESETS, SENSOR_TYPES, Sensor
from ..core.simulate import DEFAULT_MAX_RAYS
from ..core.tour import ORDERS
from . import target
from .defaults import BACKEND, PLAN, PRESET, SENSOR, SENSOR_TYPE, TLS_SENSOR

ADDON_PACKAGE = __package__.rpartition(".")[0]     # the extension's own package (preferences' bl_idname)

SENSOR_ITEMS = [("triangulation", "Laser triangulation", "Laser stripe and camera on a baseline (Scott et al.)"),
                ("tls", "Terrestrial laser scanner", "360 degree scanner on a tripod (Low & Lastra)"),
                ("camera", "Camera", "Photogrammetry camera")]
assert [i[0] for i in SENSOR_ITEMS] == list(SENSOR_TYPES)
PRESET_ITEMS = [("CUSTOM", "Custom", "Parameters set by hand")] + [
    (name, name.replace("-", " ").title(), f"{s.type} preset") for name, s in PRESETS.items()]
BACKEND_ITEMS = [("DEFAULT", "Preferences", "The backend chosen in the add-on preferences"),
                 ("auto", "Auto", "Embree when installed, else Blender's BVH tree"),
                 ("bvh", "BVH tree", "Blender's mathutils BVH tree"),
                 ("embree", "Embree", "Intel Embree through embreex (must be installed)")]
SOLVER_ITEMS = [(s, {"nbv": "Next Best View"}.get(s, s.replace("-", " ").title()), d) for s, d in zip(SOLVERS, (
    "Scott's greedy search (largest new area per cost)",
    "Greedy; each next view registers with a chosen one (Scott's constrained search)",
    "Greedy, Lagrangian column fixing and neighbourhood search, with a lower bound",
    "Integer program solved with HiGHS (highspy must be installed)",
    "Low & Lastra's next-best-view loop: the view adding most sampling density that registers with those before"))]
assert [i[0] for i in SOLVER_ITEMS] == list(SOLVERS)
METHOD_ITEMS = [("DEFAULT", "Sensor default", "Normal offset, or a tripod grid for a terrestrial scanner")] + [
    (m, m.replace("-", " ").title(), m) for m in METHODS]
COST_ITEMS = [("unit", "Unit", "Every view costs 1"),
              ("distance", "Distance", "1 + cost per metre x distance to the home position")]
ORDER_ITEMS = [("tour", "Tour", "A short route from the start on which every view after the first registers with an "
                                "earlier one (walking through the rooms for a scanner inside them)"),
               ("coverage", "Coverage", "The views in the order the solver chose them")]
assert [i[0] for i in ORDER_ITEMS] == list(ORDERS)


def _apply_preset(self, context):
    if self.preset == "CUSTOM" or self.get("_applying"):
        return
    self["_applying"] = True
    try:
        self.load_sensor(PRESETS[self.preset])
    finally:
        self["_applying"] = False


def _mark_custom(self, context):
    if not self.get("_applying") and self.preset != "CUSTOM":
        self["_applying"] = True
        self.preset = "CUSTOM"
        self["_applying"] = False


def _sensor_type_changed(self, context):
    if not self.get("_applying"):
        self.preset = DEFAULT_PRESET[self.sensor_type]


def _select_active_view(self, context):
    from . import scene as scene_mod
    if 0 <= self.active_view < len(self.views):
        scene_mod.select_view(context, self.views[self.active_view].name)


def _visibility_changed(self, context):
    from . import scene as scene_mod
    scene_mod.set_visibility(show_frustums=self.show_frustums, show_graph=self.show_graph,
                             show_path=self.show_path)


def _is_mesh(self, ob):
    return ob.type == "MESH"


class ScanPlannerView(bpy.types.PropertyGroup):
    """One planned view, in acquisition order."""

    view_id: IntProperty(name="View", description="Position in the acquisition order")
    new_points: IntProperty(name="New Samples", description="Samples this view measures first")
    gain: FloatProperty(name="Coverage Gain", subtype="FACTOR", description="Area fraction this view adds")
    coverage_after: FloatProperty(name="Coverage After", subtype="FACTOR",
                                  description="Area fraction covered once this view is taken")
    bridge: BoolProperty(name="Bridge", description="Added only to keep the registration graph connected")


def _f(name, description, default, unit_kind=None, **kw):
    kw.setdefault("update", _mark_custom)
    if unit_kind == "DISTANCE":
        return FloatProperty(name=name, description=description, default=default, subtype="DISTANCE",
                             unit="LENGTH", min=0.0, **kw)
    if unit_kind == "ANGLE":
        return FloatProperty(name=name, description=description, default=math.radians(default), subtype="ANGLE",
                             unit="ROTATION", **kw)
    return FloatProperty(name=name, description=description, default=default, **kw)


class ScanPlannerSettings(bpy.types.PropertyGroup):
    """Everything the sidebar sets and shows."""

    sensor_type: EnumProperty(name="Sensor", items=SENSOR_ITEMS, default=SENSOR_TYPE,
                              description="Kind of scanner", update=_sensor_type_changed)
    preset: EnumProperty(name="Preset", items=PRESET_ITEMS, default=PRESET,
                         description="Named instrument; choosing one fills the parameters", update=_apply_preset)
    range_min: _f("Range Min", "Nearest measurable depth (distance for a TLS)", SENSOR.range[0], "DISTANCE")
    range_max: _f("Range Max", "Farthest measurable depth (distance for a TLS)", SENSOR.range[1], "DISTANCE")
    standoff: _f("Standoff", "Optimal scanning distance", SENSOR.standoff, "DISTANCE")
    fov_h: _f("Horizontal FOV", "Horizontal field of view", SENSOR.fov[0], "ANGLE", min=1e-3, max=math.radians(179.9))
    fov_v: _f("Vertical FOV", "Vertical field of view", SENSOR.fov[1], "ANGLE", min=1e-3, max=math.radians(179.9))
    vfov_top: _f("Top Blind Angle", "TLS: blind cone around the zenith", TLS_SENSOR.vertical_fov[0], "ANGLE",
                 min=0.0, max=math.radians(179))
    vfov_bottom: _f("Bottom Blind Angle", "TLS: blind cone below the scanner", TLS_SENSOR.vertical_fov[1], "ANGLE",
                    min=0.0, max=math.radians(179))
    max_incidence: _f("Max Incidence", "Largest angle between the surface normal and the sensor ray",
                      SENSOR.max_incidence, "ANGLE", min=1e-3, max=math.radians(90))
    baseline: _f("Baseline", "Laser to camera distance of a triangulation scanner", SENSOR.baseline, "DISTANCE")
    angular_step: FloatProperty(name="Angular Step", description="Radians between neighbouring measured points",
                                default=SENSOR.angular_step, min=1e-7, max=0.1, precision=6, update=_mark_custom)
    min_density: FloatProperty(name="Min Density", description="Required points per metre (0: no requirement)",
                               default=SENSOR.min_density or 0.0, min=0.0, update=_mark_custom)
    frustum_margin: FloatProperty(name="Frustum Margin", description="Fraction the planning frustum is shrunk by",
                                  default=SENSOR.frustum_margin, min=0.0, max=0.9, subtype="FACTOR",
                                  update=_mark_custom)
    samples: IntProperty(name="Samples", description="Surface samples", default=PLAN["samples"], min=10,
                         max=200000)
    candidates: IntProperty(name="Candidates", description="Candidate views", default=PLAN["candidates"], min=1,
                            max=100000)
    candidate_method: EnumProperty(name="Method", items=METHOD_ITEMS, default="DEFAULT",
                                   description="How candidate views are generated")
    connect_candidates: BoolProperty(name="Connecting Candidates", default=PLAN["connect_candidates"],
                                     description="When the candidates' registration graph falls apart, add views "
                                                 "between its components and plan again")
    tripod_height_min: FloatProperty(name="Tripod Height Min", default=PLAN["tripod_heights"][0], min=0.0,
                                     subtype="DISTANCE", unit="LENGTH",
                                     description="Lowest scanner height above the floor below it")
    tripod_height_max: FloatProperty(name="Tripod Height Max", default=PLAN["tripod_heights"][1], min=0.0,
                                     subtype="DISTANCE", unit="LENGTH",
                                     description="Highest scanner height above the floor below it (the middle of "
                                                 "the range is preferred)")
    clearance_auto: BoolProperty(name="Automatic Clearance", default=PLAN["clearance"] is None,
                                 description="Keep the sensor's minimum range (at least 0.2 m) from every surface")
    clearance: FloatProperty(name="Clearance", default=default_clearance(TLS_SENSOR), min=0.0, subtype="DISTANCE",
                             unit="LENGTH", description="Distance every tripod position keeps from every surface")
    keep_out: PointerProperty(name="Keep Out", type=bpy.types.Collection,
                              description="Closed meshes tripods stay out of (furniture, no-go areas)")
    scan_area: PointerProperty(name="Scan Area", type=bpy.types.Object, poll=_is_mesh,
                               description="A closed mesh (or a flat region on the floor) tripods stay inside")
    solver: EnumProperty(name="Solver", items=SOLVER_ITEMS, default=PLAN["solver"],
                         description="Set-covering method")
    registration_threshold: FloatProperty(name="Registration Threshold", default=PLAN["registration_threshold"],
                                          min=0.0, max=1.0, subtype="FACTOR",
                                          description="Overlap sigma two scans need to register")
    target_coverage: FloatProperty(name="Target Coverage", default=PLAN["target_coverage"], min=0.01, max=1.0,
                                   subtype="FACTOR", description="Fraction of the coverable area the plan must cover")
    seed: IntProperty(name="Seed", default=PLAN["seed"], min=0, description="Same seed, same plan")
    time_limit: FloatProperty(name="Time Limit", default=PLAN["time_limit"], min=0.1, max=3600.0,
                              subtype="TIME_ABSOLUTE", unit="TIME_ABSOLUTE",
                              description="Seconds for the best, exact and nbv solvers")
    view_cost: EnumProperty(name="View Cost", items=COST_ITEMS, default=PLAN["view_cost"],
                            description="Cost of a view (Scott's movement cost)")
    cost_per_metre: FloatProperty(name="Cost per Metre", default=PLAN["cost_per_metre"], min=0.0,
                                  description="Distance cost per metre from the home position")
    order: EnumProperty(name="Order", items=ORDER_ITEMS, default=PLAN["order"],
                        description="The order of the planned views")
    use_start: BoolProperty(name="Tour Start", default=PLAN["start"] is not None,
                            description="Start the tour at the point below (else above the target; for a walk "
                                        "at the first view the solver chose)")
    start: FloatVectorProperty(name="Start", size=3, default=PLAN["start"] or (0.0, 0.0, 0.0), subtype="TRANSLATION",
                               unit="LENGTH", description="Where the tour starts (world coordinates)")
    backend: EnumProperty(name="Ray Casting", items=BACKEND_ITEMS, default="DEFAULT",
                          description="Ray-casting backend")
    rough_faces: IntProperty(name="Rough Faces", default=0, min=0,
                             description="Plan on a copy of the target decimated to about this many faces "
                                         "(triangles; Blender's Decimate, collapse); 0 keeps every face. The "
                                         "target itself is not changed")
    rough_noise: FloatProperty(name="Rough Noise", default=0.0, min=0.0, subtype="DISTANCE", unit="LENGTH",
                               precision=4, step=0.01,
                               description="Move the copy's vertices along their normals by Gaussian noise of "
                                           "this sigma (seeded by Seed); 0: none")
    # verification on a fine model
    fine_object: PointerProperty(name="Fine Model", type=bpy.types.Object, poll=_is_mesh,
                                 description="The detailed mesh the plan's scans are simulated on")
    import_scans: BoolProperty(name="Import Scans", default=False,
                               description="Add each simulated scan as a point cloud object, Scan_NNN_points, "
                                           "in the collection \"Scan Points\" inside \"Scan Plan\"")
    verify_max_rays: IntProperty(name="Rays per View", default=DEFAULT_MAX_RAYS, min=1000, max=100_000_000,
                                 description="The scan pattern is thinned to at most this many rays a view (the "
                                             "density test keeps the real angular step)")
    # results
    views: CollectionProperty(type=ScanPlannerView)
    active_view: IntProperty(name="Active View", default=-1, update=_select_active_view)
    summary: StringProperty(name="Summary", description="Views and optimality of the last plan")
    tour_summary: StringProperty(name="Tour", description="The last plan's tour: its length against the coverage "
                                 "order's, or why it was not made")
    area_coverable: FloatProperty(name="Coverable", subtype="FACTOR")
    area_covered: FloatProperty(name="Covered", subtype="FACTOR")
    connected: BoolProperty(name="Registration Connected")
    connecting_added: IntProperty(name="Connecting Views", description="Views added between the components of "
                                  "the candidates' registration graph in the last plan")
    seconds: FloatProperty(name="Time", unit="TIME_ABSOLUTE", subtype="TIME_ABSOLUTE")
    verified: BoolProperty(name="Verified", description="The last plan has been verified")
    verified_object: StringProperty(name="Verified Object", description="The fine model of the last verification")
    verified_fraction: FloatProperty(name="Verified", subtype="FACTOR",
                                     description="Area fraction of the fine model the simulated scans measure")
    verified_estimated: FloatProperty(name="Estimated", subtype="FACTOR",
                                      description="Area fraction the plan estimated it covers")
    uncovered_regions: IntProperty(name="Uncovered Regions", description="Connected patches not verified")
    uncovered_area: FloatProperty(name="Uncovered Area", unit="AREA", description="Area not verified")
    verify_seconds: FloatProperty(name="Verification Time", unit="TIME_ABSOLUTE", subtype="TIME_ABSOLUTE")
    show_frustums: BoolProperty(name="Frustums", default=True, update=_visibility_changed,
                                description="Show the scanners")
    show_graph: BoolProperty(name="Registration Graph", default=True, update=_visibility_changed,
                             description="Show the registration graph and its sigma labels")
    show_labels: BoolProperty(name="Sigma Labels", default=True, description="Label graph edges with sigma")
    show_path: BoolProperty(name="Path", default=True, update=_visibility_changed,
                            description="Show the tour's path (the \"Scan Path\" curve)")
    show_numbers: BoolProperty(name="View Numbers", default=True,
                               description="Label each scanner with its view number in the viewport")

    def load_sensor(self, sensor: Sensor):
        """Fill the sensor fields from a core Sensor (used by presets)."""
        self.sensor_type = sensor.type
        self.range_min, self.range_max = sensor.range
        self.standoff = sensor.standoff
        if sensor.fov is not None:
            self.fov_h, self.fov_v = (math.radians(a) for a in sensor.fov)
        if sensor.vertical_fov is not None:
            self.vfov_top, self.vfov_bottom = (math.radians(a) for a in sensor.vertical_fov)
        self.max_incidence = math.radians(sensor.max_incidence)
        self.baseline = sensor.baseline or 0.0
        self.angular_step = sensor.angular_step
        self.min_density = sensor.min_density or 0.0
        self.frustum_margin = sensor.frustum_margin

    def to_sensor(self) -> Sensor:
        kind = self.sensor_type
        return Sensor(
            type=kind, range=(self.range_min, self.range_max),
            fov=None if kind == "tls" else (math.degrees(self.fov_h), math.degrees(self.fov_v)),
            vertical_fov=(math.degrees(self.vfov_top), math.degrees(self.vfov_bottom)) if kind == "tls" else None,
            max_incidence=math.degrees(self.max_incidence), baseline=self.baseline if kind == "triangulation" else None,
            angular_step=self.angular_step, min_density=self.min_density or None,
            frustum_margin=self.frustum_margin, standoff=self.standoff,
            preset=None if self.preset == "CUSTOM" else self.preset).validated()

    def tripod_grid(self) -> bool:
        """The candidates are tripod-grid's (a tls sensor's default): the tripod rows apply."""
        method = DEFAULT_METHOD[self.sensor_type] if self.candidate_method == "DEFAULT" else self.candidate_method
        return method == "tripod-grid"

    def to_plan_settings(self) -> PlanSettings:
        keep_out, scan_area = (), None
        if self.tripod_grid():
            # The volumes' world-space triangles now (main thread); a non-mesh is refused naming it.
            if self.keep_out is not None:
                keep_out = target.volume_meshes(self.keep_out.all_objects, "keep-out")
            if self.scan_area is not None:
                scan_area = target.volume_mesh([self.scan_area], "scan area")
        return PlanSettings(sensor=self.to_sensor(), samples=self.samples, candidates=self.candidates,
                            candidate_method=None if self.candidate_method == "DEFAULT" else self.candidate_method,
                            connect_candidates=self.connect_candidates,
                            solver=self.solver, registration_threshold=self.registration_threshold,
                            target_coverage=self.target_coverage, seed=self.seed, time_limit=self.time_limit,
                            view_cost=self.view_cost, cost_per_metre=self.cost_per_metre,
                            tripod_heights=(self.tripod_height_min, self.tripod_height_max),
                            clearance=None if self.clearance_auto else self.clearance, keep_out=keep_out,
                            scan_area=scan_area, order=self.order,
                            start=tuple(self.start) if self.use_start else None).validated()

    def to_rough(self) -> RoughModel:
        """The rough copy to plan on (Rough Faces, Rough Noise, seeded by Seed), checked."""
        noise = self.rough_noise
        noise = float(f"{noise:.6g}") if math.isfinite(noise) else noise    # the float32 property as typed
        return RoughModel(self.rough_faces or None, noise, self.seed).validated("Rough Faces", "Rough Noise")

    def resolved_backend(self, context) -> str:
        if self.backend != "DEFAULT":
            return self.backend
        prefs = preferences(context)
        return prefs.default_backend if prefs else BACKEND


def preferences(context):
    """The add-on preferences, or None when the package is registered without being an enabled add-on."""
    addon = context.preferences.addons.get(ADDON_PACKAGE)
    return addon.preferences if addon else None


def default_preset(context) -> str:
    """The preset the preferences name as the default (the Reset Sensor button's)."""
    prefs = preferences(context)
    return prefs.default_preset if prefs else PRESET


class ScanPlannerPreferences(bpy.types.AddonPreferences):
    bl_idname = ADDON_PACKAGE

    default_backend: EnumProperty(name="Ray Casting", items=BACKEND_ITEMS[1:], default=BACKEND,
                                  description="Backend used when a scene's setting is 'Preferences'")
    default_preset: EnumProperty(name="Default Preset", items=PRESET_ITEMS[1:], default=PRESET,
                                 description="Preset the 'Reset Sensor' button applies")

    def draw(self, context):
        layout = self.layout
        layout.prop(self, "default_backend")
        layout.prop(self, "default_preset")
        for ok, text in accelerator_lines():
            layout.label(text=text, icon="CHECKMARK" if ok else "INFO")


def accelerator_lines():
    """The preferences' line on each optional accelerator, Embree, HiGHS, then numba: (available, text). An
    available one names the version found and where: this extension's own wheels (a platform zip bundles them;
    Blender installs them into its extensions' site-packages, `extensions/.local`, when the extension is
    enabled) or another site-packages folder of Blender's Python."""
    from ..core.compiled import status as compiled_status
    from ..core.covering.exact import highs_status
    from ..core.raycast import embree_status
    wheels = os.path.realpath(bpy.utils.user_resource("EXTENSIONS", path=".local"))
    lines = []
    for (ok, message), module in ((embree_status(), "embreex"), (highs_status(), "highspy"),
                                  (compiled_status(), "numba")):
        if not ok:
            lines.append((False, message.split(";")[0]))
            continue
        folder = os.path.dirname(os.path.dirname(os.path.realpath(sys.modules[module].__file__)))
        where = "this extension's wheels" if folder.startswith(wheels + os.sep) else folder
        lines.append((True, f"{message}: {module} {importlib.metadata.version(module)} from {where}"))
    return lines


classes = (ScanPlannerView, ScanPlannerSettings, ScanPlannerPreferences)
_register_classes, _unregister_classes = bpy.utils.register_classes_factory(classes)


def register():
    _register_classes()
    bpy.types.Scene.scan_planner = PointerProperty(type=ScanPlannerSettings)


def unregister():
    del bpy.types.Scene.scan_planner
    _unregister_classes()
