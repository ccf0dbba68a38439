"""The layers of DESIGN.md: imports point downward only (panels -> operators -> addon -> core), the command
line loads no UI class, and the extension root registers each layer in order and unregisters in reverse."""

import ast
import json
import os
import subprocess
import sys

import bpy
import pytest

from conftest import CLI, ROOT

LAYERS = ("core", "addon", "operators", "panels")     # each may import those before it


def own_imports(path):
    """[(line, layer imported)] for every import of the extension's own code in the file at `path`."""
    rel = os.path.relpath(path, ROOT).split(os.sep)
    package = rel[:-1]                                   # the file's package, as folders below the root
    out = []
    for node in ast.walk(ast.parse(open(path).read(), path)):
        if isinstance(node, ast.ImportFrom) and node.level:
            base = package[:len(package) - node.level + 1]
            target = base + (node.module.split(".") if node.module else [])
            names = [target + [alias.name] for alias in node.names] if not target else [target]
            out += [(node.lineno, t[0]) for t in names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] in LAYERS:
            out.append((node.lineno, "absolute import of " + node.module))
        elif isinstance(node, ast.Import):
            out += [(node.lineno, "absolute import of " + a.name) for a in node.names if a.name.split(".")[0] in LAYERS]
    return out


def extension_files():
    for layer in LAYERS:
        for folder, _, files in os.walk(os.path.join(ROOT, layer)):
            yield from (os.path.join(folder, f) for f in sorted(files) if f.endswith(".py"))


def test_imports_point_downward_only():
    wrong = []
    for path in extension_files():
        layer = os.path.relpath(path, ROOT).split(os.sep)[0]
        allowed = LAYERS[:LAYERS.index(layer) + 1]
        for line, target in own_imports(path):
            if target not in allowed:
                wrong.append(f"{os.path.relpath(path, ROOT)}:{line} imports {target}")
    assert not wrong, "\n".join(wrong)


def test_the_extension_never_touches_sys_path():
    for path in [os.path.join(ROOT, "__init__.py"), *extension_files()]:
        for node in ast.walk(ast.parse(open(path).read(), path)):
            assert not (isinstance(node, ast.Attribute) and node.attr == "path" and isinstance(node.value, ast.Name)
                        and node.value.id == "sys"), f"{path}:{node.lineno} uses sys.path"


# Runs addon/cli.py as `blender --python addon/cli.py -- ...` does (as __main__), then reports what it loaded.
_PROBE = """
import json, runpy, sys
script, out, args = sys.argv[1], sys.argv[2], sys.argv[3:]
sys.argv = [script, *args]
try:
    runpy.run_path(script, run_name="__main__")
except SystemExit as exc:
    code = exc.code
import bpy
ours = [m for m in sys.modules if m == "_scan_planner_cli" or m.startswith("_scan_planner_cli.")]
ui_classes = [c.__module__ + "." + c.__name__ for base in (bpy.types.Operator, bpy.types.Panel, bpy.types.UIList)
              for c in base.__subclasses__() if c.__module__.startswith("_scan_planner_cli")]
with open(out, "w") as fh:
    json.dump({"code": code, "modules": ours, "ui_classes": ui_classes}, fh)
"""


@pytest.mark.parametrize("args", [["presets"],
                                  ["plan", "--scale", "0.1", "--samples", "200", "--candidates", "80", "--quiet",
                                   "--out", "{tmp}/plan.json", "--render", "{tmp}/plan.png"]],
                         ids=["presets", "plan"])
def test_the_command_line_loads_no_ui(tmp_path, args):
    report = tmp_path / "loaded.json"
    proc = subprocess.run([sys.executable, "-c", _PROBE, CLI, str(report),
                           *(a.format(tmp=tmp_path) for a in args)], capture_output=True, text=True, cwd=ROOT,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr
    loaded = json.loads(report.read_text())
    assert loaded["code"] == 0, proc.stderr
    modules = loaded["modules"]
    assert "_scan_planner_cli.addon.commands" in modules and "_scan_planner_cli.core.pipeline" in modules
    ui = [m for m in modules if m.split(".")[1:2] in (["operators"], ["panels"])]
    assert not ui, f"the command line imported {ui}"
    assert loaded["ui_classes"] == []


def test_root_registers_each_layer_in_order_and_unregisters_in_reverse(ext):
    def ours(base):
        return sorted(getattr(c, "bl_idname", c.__name__) for c in base.__subclasses__()
                      if c.__module__.startswith(ext.__name__ + ".") and c.is_registered)

    def registered_names():
        return ours(bpy.types.Operator), ours(bpy.types.Panel), hasattr(bpy.types.Scene, "scan_planner")

    before = registered_names()
    assert before == ([], [], False)
    ext.register()
    try:
        operators, panels, settings = registered_names()
        assert settings and "scan_planner.plan" in operators and "scan_planner.reset_sensor" in operators
        assert "SCANPLANNER_PT_main" in panels
        assert [p.__name__.rpartition(".")[2] for p in ext._packages] == ["addon", "operators", "panels"]
    finally:
        ext.unregister()
    assert registered_names() == before
    ext.register()          # and again, as enabling the add-on after disabling it does
    ext.unregister()
    assert registered_names() == before
