"""The sidebar's operators headless, as a script drives them: plan, clear, export, import, views, refusals;
and the modal Plan as the sidebar's button runs it: invoke, timer steps, Esc, Blender's cancel."""

import json
import time
import types

import bpy
import pytest

from conftest import as_in_ui, module, ui_event as event
from scene_checks import user_visible


@pytest.fixture
def suzanne(registered):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.mesh.primitive_monkey_add(size=0.25)
    ob = bpy.context.active_object
    s = bpy.context.scene.scan_planner
    s.samples, s.candidates = 500, 250
    cube = bpy.data.objects.new("User Empty", None)          # the user's own object
    bpy.context.scene.collection.objects.link(cube)
    bpy.context.view_layer.objects.active = ob
    ob.select_set(True)
    return ob




def test_plan_builds_the_contract_scene_and_records_results(suzanne):
    assert bpy.ops.scan_planner.plan() == {"FINISHED"}
    s = bpy.context.scene.scan_planner
    coll = bpy.data.collections["Scan Plan"]
    views = [ob for ob in coll.objects if ob.name.startswith("Scan_")]
    assert len(views) == len(s.views) > 3
    assert [v.name for v in s.views] == sorted(ob.name for ob in views)
    assert sum(v.gain for v in s.views) == pytest.approx(s.area_covered)
    assert s.views[-1].coverage_after == pytest.approx(s.area_covered)
    assert s.connected and s.summary.startswith(f"{len(s.views)} views")
    assert "scan_coverage" in suzanne.data.color_attributes
    assert "User Empty" in bpy.data.objects


def test_planning_twice_leaves_one_plan_and_clear_keeps_user_objects(suzanne):
    bpy.ops.scan_planner.plan()
    bpy.context.scene.scan_planner.seed = 5
    bpy.context.view_layer.objects.active = suzanne
    bpy.ops.scan_planner.plan()
    second = sorted(ob.name for ob in bpy.data.collections["Scan Plan"].objects)
    assert len([n for n in second if n == "Registration Graph"]) == 1
    assert not [ob for ob in bpy.data.objects if ob.name.startswith("Scan_") and "." in ob.name]
    assert len(bpy.data.cameras) == len([n for n in second if n.startswith("Scan_")])
    assert bpy.ops.scan_planner.clear() == {"FINISHED"}
    assert len(bpy.data.collections["Scan Plan"].objects) == 0
    assert sorted(ob.name for ob in bpy.data.objects) == ["Suzanne", "User Empty"]
    assert len(bpy.context.scene.scan_planner.views) == 0
    assert "scan_plan.json" not in bpy.data.texts and not bpy.ops.scan_planner.export_plan.poll()


def test_export_then_import_gives_the_same_plan(suzanne, tmp_path):
    bpy.ops.scan_planner.plan()
    path = tmp_path / "plan.json"
    assert bpy.ops.scan_planner.export_plan(filepath=str(path)) == {"FINISHED"}
    doc = json.loads(path.read_text())
    before = [(ob.name, tuple(round(c, 6) for c in ob.location)) for ob in bpy.data.collections["Scan Plan"].objects]
    bpy.ops.scan_planner.clear()
    assert bpy.ops.scan_planner.import_plan(filepath=str(path)) == {"FINISHED"}
    after = [(ob.name, tuple(round(c, 6) for c in ob.location)) for ob in bpy.data.collections["Scan Plan"].objects]
    assert sorted(after) == sorted(before)
    assert len(bpy.context.scene.scan_planner.views) == len(doc["views"])
    graph = bpy.data.objects["Registration Graph"].data
    assert len(graph.edges) == len(doc["registration"]["edges"])


@pytest.mark.parametrize("content, message", [
    ('{"format": "scan-planner/view-plan", "version": 9}', "view plan version 9 is newer"),
    ('{"format": "something-else", "version": 1}', "not a view plan"),
    ('{"format": "scan-planner/view-plan", "version": 1, "views": [', "is not valid JSON"),
])
def test_refused_import_changes_nothing(suzanne, tmp_path, content, message):
    bpy.ops.scan_planner.plan()
    before = user_visible()
    path = tmp_path / "bad.json"
    path.write_text(content)
    with pytest.raises(RuntimeError, match=message):       # an ERROR report raises in a script call
        bpy.ops.scan_planner.import_plan(filepath=str(path))
    assert user_visible() == before


def test_plan_refusals_change_nothing(suzanne):
    before = user_visible()
    bpy.context.view_layer.objects.active = bpy.data.objects["User Empty"]
    with pytest.raises(RuntimeError, match="Active object 'User Empty' is an empty, not a mesh"):
        bpy.ops.scan_planner.plan()
    bpy.context.view_layer.objects.active = None
    with pytest.raises(RuntimeError, match="No active object"):
        bpy.ops.scan_planner.plan()
    empty_mesh = bpy.data.objects.new("Flat", bpy.data.meshes.new("Flat"))
    bpy.context.scene.collection.objects.link(empty_mesh)
    bpy.context.view_layer.objects.active = empty_mesh
    with pytest.raises(RuntimeError, match="Mesh 'Flat' has no faces"):
        bpy.ops.scan_planner.plan()
    bpy.data.meshes.remove(empty_mesh.data)
    bpy.context.view_layer.objects.active = suzanne
    bpy.ops.object.mode_set(mode="EDIT")
    with pytest.raises(RuntimeError, match="Switch to Object Mode"):
        bpy.ops.scan_planner.plan()
    bpy.ops.object.mode_set(mode="OBJECT")
    assert user_visible() == before


def test_bad_settings_are_reported(suzanne):
    s = bpy.context.scene.scan_planner
    s.range_min, s.range_max = 0.5, 0.2
    before = user_visible()
    with pytest.raises(RuntimeError, match="range must satisfy 0 <= MIN < MAX"):
        bpy.ops.scan_planner.plan()
    assert user_visible() == before


def test_cancelled_planning_leaves_the_scene_unchanged(registered, suzanne):
    """The modal Plan's worker, cancelled from another thread as Esc does: nothing in the scene changes."""
    import threading
    import time
    planning = module(registered, "addon.planning")
    job_mod = module(registered, "addon.job")
    before = user_visible()
    settings = bpy.context.scene.scan_planner
    settings.samples, settings.candidates = 6000, 3000        # long enough to be cancelled mid-way
    mesh, caster = planning.prepare([suzanne], "Suzanne", "", "bvh")
    job = job_mod.PlanJob(mesh, settings.to_plan_settings(), caster, bpy.app.version_string)
    worker = threading.Thread(target=job.run)
    worker.start()
    while job.progress < 0.15 and worker.is_alive():
        time.sleep(0.02)
    job.cancel_requested = True
    worker.join(timeout=30)
    assert not worker.is_alive()
    assert job.error == "cancelled" and job.result is None
    assert 0 < job.progress < 1 and job.text
    assert user_visible() == before


def test_presets_fill_parameters_and_edits_mark_custom(registered, suzanne):
    import math
    s = bpy.context.scene.scan_planner
    s.preset = "phase-shift-tls"
    assert s.sensor_type == "tls" and s.range_max == pytest.approx(70.0)
    assert math.degrees(s.vfov_bottom) == pytest.approx(30.0)
    assert s.to_sensor().preset == "phase-shift-tls"
    s.range_max = 50.0
    assert s.preset == "CUSTOM" and s.to_sensor().preset is None
    s.sensor_type = "camera"
    assert s.preset == "dslr-24mp" and math.degrees(s.fov_h) == pytest.approx(54.4)
    assert bpy.ops.scan_planner.reset_sensor() == {"FINISHED"}     # the preferences' default preset
    assert s.preset == "desktop-triangulation" and s.range_max == pytest.approx(0.35)
    assert not bpy.ops.scan_planner.reset_sensor.poll()               # nothing left to reset: disabled, saying why
    with pytest.raises(RuntimeError, match="The sensor is already the default preset 'desktop-triangulation'"):
        bpy.ops.scan_planner.reset_sensor()


def test_select_view_and_look_through(suzanne):
    bpy.ops.scan_planner.plan()
    assert bpy.ops.scan_planner.select_view(index=2) == {"FINISHED"}
    assert bpy.context.view_layer.objects.active.name == "Scan_002"
    assert bpy.context.scene.camera.name == "Scan_002"
    assert bpy.ops.scan_planner.look_through() == {"FINISHED"}
    with pytest.raises(RuntimeError, match="there is no view 999"):
        bpy.ops.scan_planner.select_view(index=999)
    bpy.context.scene.scan_planner.show_frustums = False
    assert all(ob.hide_viewport for ob in bpy.data.collections["Scan Plan"].objects if ob.name.startswith("Scan_"))


def test_tls_plan_from_the_sidebar_settings(suzanne):
    bpy.ops.object.delete()
    v = [(-3, -2, 0), (3, -2, 0), (3, 2, 0), (-3, 2, 0), (-3, -2, 2.5), (3, -2, 2.5), (3, 2, 2.5), (-3, 2, 2.5)]
    f = [(0, 1, 2, 3), (4, 7, 6, 5), (0, 4, 5, 1), (1, 5, 6, 2), (2, 6, 7, 3), (3, 7, 4, 0)]   # normals inward
    me = bpy.data.meshes.new("Room")
    me.from_pydata(v, [], f)
    room = bpy.data.objects.new("Room", me)
    bpy.context.scene.collection.objects.link(room)
    bpy.context.view_layer.objects.active = room
    s = bpy.context.scene.scan_planner
    s.preset = "phase-shift-tls"
    s.candidates = 30
    assert bpy.ops.scan_planner.plan() == {"FINISHED"}
    marker = bpy.data.objects["Scan_000"]
    assert marker.type == "MESH" and marker["scan_view_id"] == 0
    assert abs(marker.matrix_world.translation.z - 1.5) < 1e-6
    assert s.area_covered > 0.95


# The modal Plan. What the bpy module (5.0.1 wheel) can and cannot do, checked here:
# - it runs in background mode (bpy.app.background), where Plan runs blocking, as under `blender --background`;
# - its window has no event state, so Blender runs bpy.ops.scan_planner.plan('INVOKE_DEFAULT') as execute;
# - it has no event loop: timers from event_timer_add never fire (nor bpy.app.timers), Window.event_simulate
#   needs --enable-event-simulate (bpy.app.use_event_simulate can only be turned off), and Python cannot
#   create a bpy.types.Event.
# So the real operator is registered again, as scan_planner.plan, with the two differences of Blender's UI
# (not background mode, and a window event state so that INVOKE_DEFAULT reaches invoke); Blender invokes it
# on the real window: the real worker thread, 0.1 s timer, progress and modal handler, after which Blender
# holds the operator in window.modal_operators. The test then calls that instance's modal() with the events
# Blender would send it: a stand-in carrying the event's type, the only thing modal() reads.

@pytest.fixture
def plan_in_ui(registered):
    """scan_planner.plan as Blender's UI runs it, for one test; then the add-on's own operator again."""
    base = module(registered, "operators.plan").SCANPLANNER_OT_plan_scan

    SCANPLANNER_OT_plan_scan_in_ui = as_in_ui(base)

    def swap(old, new):
        bpy.utils.unregister_class(old)
        bpy.utils.register_class(new)

    def use_ui():
        swap(base, SCANPLANNER_OT_plan_scan_in_ui)

    yield types.SimpleNamespace(base=base, use_ui=use_ui)
    bpy.ops.wm.read_factory_settings(use_empty=True)   # Blender ends what is still modal (calls its cancel)
    if SCANPLANNER_OT_plan_scan_in_ui.is_registered:
        swap(SCANPLANNER_OT_plan_scan_in_ui, base)


def invoke_modal():
    """Invoke the Plan operator as the sidebar's button does; returns the running operator Blender holds."""
    assert bpy.ops.scan_planner.plan("INVOKE_DEFAULT") == {"RUNNING_MODAL"}
    op = bpy.context.window.modal_operators[-1]
    assert op.bl_idname == "SCAN_PLANNER_OT_plan"
    assert isinstance(op.timer, bpy.types.Timer) and op.timer.time_step == pytest.approx(0.1)
    return op


def timer_steps(op, until=None, timeout=300):
    """Send TIMER events every 0.1 s until modal() ends (or `until(op)`); returns its result, job progress seen."""
    seen, deadline = [], time.monotonic() + timeout
    while time.monotonic() < deadline:
        time.sleep(0.1)
        result = op.modal(bpy.context, event("TIMER"))
        seen.append(op.job.progress)
        if result != {"RUNNING_MODAL"} or (until is not None and until(op)):
            return result, seen
    raise AssertionError(f"the modal Plan still runs after {timeout} s")


def test_invoked_in_background_mode_plan_runs_blocking(suzanne):
    assert bpy.app.background
    assert bpy.ops.scan_planner.plan("INVOKE_DEFAULT") == {"FINISHED"}
    assert len(bpy.context.window.modal_operators) == 0
    assert len(bpy.context.scene.scan_planner.views) > 3


def test_modal_plan_steps_on_timer_events_until_finished(plan_in_ui, suzanne):
    s = bpy.context.scene.scan_planner
    s.samples, s.candidates = 2000, 1000
    before = user_visible()
    plan_in_ui.use_ui()
    op = invoke_modal()
    assert plan_in_ui.base._is_modal(op, bpy.context) is False    # the add-on's own: blocking in background
    assert op.thread.ident is not None and op.thread.daemon
    assert op.modal(bpy.context, event("MOUSEMOVE")) == {"PASS_THROUGH"}     # the UI keeps working meanwhile
    assert user_visible() == before                                   # nothing is built while the worker runs
    result, seen = timer_steps(op)
    assert result == {"FINISHED"}
    assert len(seen) >= 3 and seen == sorted(seen) and seen[0] < seen[-1]
    assert op.timer is None and not op.thread.is_alive()
    views = [ob.name for ob in bpy.data.collections["Scan Plan"].objects if ob.name.startswith("Scan_")]
    assert len(views) == len(s.views) > 3 and s.summary.startswith(f"{len(s.views)} views")
    assert "scan_coverage" in suzanne.data.color_attributes


def test_esc_cancels_the_modal_plan_and_leaves_the_scene_as_it_was(plan_in_ui, suzanne):
    assert bpy.ops.scan_planner.plan() == {"FINISHED"}                # an earlier plan, which must survive
    s = bpy.context.scene.scan_planner
    before, views_before = user_visible(), [(v.name, v.coverage_after) for v in s.views]
    s.samples, s.candidates = 6000, 3000                              # long enough to be cancelled mid-way
    plan_in_ui.use_ui()
    op = invoke_modal()
    result, _ = timer_steps(op, until=lambda op: op.job.progress > 0.05)
    assert result == {"RUNNING_MODAL"}
    pressed = time.monotonic()
    result = op.modal(bpy.context, event("ESC"))
    if result == {"RUNNING_MODAL"}:                                   # the worker stops at its next check
        result, _ = timer_steps(op)
    assert result == {"CANCELLED"}
    assert time.monotonic() - pressed < 10
    assert op.job.error == "cancelled" and op.job.result is None     # stopped by the request, not finished
    assert op.timer is None and not op.thread.is_alive()
    assert user_visible() == before
    assert [(v.name, v.coverage_after) for v in s.views] == views_before


def test_esc_just_after_the_worker_finished_still_cancels(plan_in_ui, suzanne):
    """Esc pressed between the worker's end and the next timer step: the finished plan is dropped."""
    before = user_visible()
    plan_in_ui.use_ui()
    op = invoke_modal()
    op.thread.join(timeout=300)
    assert op.job.result is not None and op.job.error is None
    assert op.modal(bpy.context, event("ESC")) == {"CANCELLED"}
    assert user_visible() == before and len(bpy.context.scene.scan_planner.views) == 0


def test_blender_ending_the_modal_plan_stops_its_worker(plan_in_ui, suzanne):
    s = bpy.context.scene.scan_planner
    s.samples, s.candidates = 6000, 3000
    plan_in_ui.use_ui()
    op = invoke_modal()
    assert timer_steps(op, until=lambda op: op.job.progress > 0.02)[0] == {"RUNNING_MODAL"}
    job, thread = op.job, op.thread
    bpy.ops.wm.read_factory_settings(use_empty=True)                 # the file closes: Blender calls cancel()
    assert job.cancel_requested and not thread.is_alive()
    assert len(bpy.context.window.modal_operators) == 0
    assert "Scan Plan" not in bpy.data.collections
