"""One source of defaults: the sidebar's PropertyGroup and the command line start from core's dataclasses
(PlanSettings' field defaults, the sensor presets), not from literals of their own."""

import dataclasses
import importlib
import math
import sys

import bpy
import pytest

from conftest import launcher, module


def plan_defaults(pipeline):
    return {f.name: f.default for f in dataclasses.fields(pipeline.PlanSettings)
            if f.init and f.default is not dataclasses.MISSING}


def same(got, expected):
    """Equal; floats (and pairs of them) to the float32 precision of Blender's FloatProperty."""
    if isinstance(expected, (tuple, float)):
        return got == pytest.approx(expected, rel=1e-6)
    return got == expected


def assert_same_sensor(got, expected):
    for field in dataclasses.fields(expected):
        assert same(getattr(got, field.name), getattr(expected, field.name)), field.name


def test_sidebar_and_command_line_start_from_plan_settings(registered):
    pipeline, sensors = module(registered, "core.pipeline"), module(registered, "core.sensors")
    commands = module(registered, "addon.commands")
    defaults = plan_defaults(pipeline)
    assert {"samples", "candidates", "solver", "registration_threshold", "target_coverage", "seed", "time_limit",
            "view_cost", "cost_per_metre", "connect_candidates"} <= set(defaults)
    default_sensor = sensors.preset(sensors.DEFAULT_PRESET["triangulation"])

    # The command line: `plan` without options plans with PlanSettings' defaults and the default preset.
    args = commands.build_parser().parse_args(["plan"])
    assert commands.settings_from_args(args) == pipeline.PlanSettings(sensor=default_sensor)
    for name, value in defaults.items():
        assert getattr(args, name) == value, name

    # The sidebar: the PropertyGroup's declared defaults, and what a new scene plans with.
    props = type(bpy.context.scene.scan_planner).bl_rna.properties
    for name in ("samples", "candidates", "solver", "registration_threshold", "target_coverage", "seed",
                 "time_limit", "view_cost", "cost_per_metre", "connect_candidates"):
        assert same(props[name].default, defaults[name]), name
    bpy.ops.wm.read_factory_settings(use_empty=True)
    fresh = bpy.context.scene.scan_planner.to_plan_settings()
    for name, value in defaults.items():
        assert same(getattr(fresh, name), value), name
    assert_same_sensor(fresh.sensor, default_sensor)
    tls = sensors.preset(sensors.DEFAULT_PRESET["tls"])
    assert (math.degrees(props["vfov_top"].default), math.degrees(props["vfov_bottom"].default)) == \
        pytest.approx(tls.vertical_fov)


# Other defaults, each valid and different from today's: what both front ends must follow.
CHANGED = {"samples": 1234, "candidates": 567, "solver": "registration-greedy", "registration_threshold": 0.35,
           "target_coverage": 0.9, "seed": 7, "time_limit": 7.5, "view_cost": "distance", "cost_per_metre": 2.5,
           "connect_candidates": False}


@pytest.fixture
def changed_defaults():
    """A fresh copy of the extension (no UI) whose PlanSettings and default presets were changed first."""
    name = "_scan_planner_changed_defaults"
    pkg = launcher().load_package(name, ui=False)
    pipeline = importlib.import_module(f"{name}.core.pipeline")
    sensors = importlib.import_module(f"{name}.core.sensors")
    for field in dataclasses.fields(pipeline.PlanSettings):
        if field.name in CHANGED:
            assert field.default != CHANGED[field.name]
            field.default = CHANGED[field.name]
    for kind, changes in (("triangulation", dict(range=(0.1, 0.5), fov=(40.0, 26.0), max_incidence=55.0,
                                                  baseline=0.1, angular_step=4e-4, min_density=200.0,
                                                  frustum_margin=0.1, standoff=0.3)),
                          ("tls", dict(vertical_fov=(5.0, 20.0)))):
        preset = sensors.DEFAULT_PRESET[kind]
        sensors.PRESETS[preset] = dataclasses.replace(sensors.PRESETS[preset], **changes)
    yield pkg, sensors
    for mod in [m for m in sys.modules if m == name or m.startswith(name + ".")]:
        del sys.modules[mod]


def test_a_changed_default_moves_the_sidebar_and_the_command_line(changed_defaults):
    pkg, sensors = changed_defaults
    commands = importlib.import_module(f"{pkg.__name__}.addon.commands")
    properties = importlib.import_module(f"{pkg.__name__}.addon.properties")
    args = commands.build_parser().parse_args(["plan"])
    declared = {name: prop.keywords.get("default") for name, prop in
                properties.ScanPlannerSettings.__annotations__.items()}
    for name, value in CHANGED.items():
        assert getattr(args, name) == value, f"--{name.replace('_', '-')}"
        assert declared[name] == value, name
    sensor = sensors.PRESETS[sensors.DEFAULT_PRESET["triangulation"]]
    expected = {"range_min": sensor.range[0], "range_max": sensor.range[1], "standoff": sensor.standoff,
                "fov_h": math.radians(sensor.fov[0]), "fov_v": math.radians(sensor.fov[1]),
                "max_incidence": math.radians(sensor.max_incidence), "baseline": sensor.baseline,
                "angular_step": sensor.angular_step, "min_density": sensor.min_density,
                "frustum_margin": sensor.frustum_margin}
    tls = sensors.PRESETS[sensors.DEFAULT_PRESET["tls"]]
    expected.update(vfov_top=math.radians(tls.vertical_fov[0]), vfov_bottom=math.radians(tls.vertical_fov[1]))
    for name, value in expected.items():
        assert same(declared[name], value), name
    assert commands.sensor_from_args(args) == sensor
