"""Blender tier: the real bpy wheel, the extension loaded in-process and the CLI run as a user runs it."""

import importlib
import importlib.util
import os
import subprocess
import sys
import types

import bpy  # noqa: F401  (the tier needs the real module; failing to import it is a failure)
import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
CLI = os.path.join(ROOT, "addon", "cli.py")


def launcher():
    """addon/cli.py as a module (its `load_package` loads the extension without touching sys.path)."""
    spec = importlib.util.spec_from_file_location("_scan_planner_launcher", CLI)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="session")
def ext():
    """The extension package with its sub-modules imported."""
    pkg = launcher().load_package("_scan_planner_tests")
    for sub in ("addon.commands", "addon.scene", "addon.target", "addon.raycast_bvh", "core.plan"):
        importlib.import_module(f"{pkg.__name__}.{sub}")
    return pkg


@pytest.fixture(scope="module")
def registered(ext):
    """The extension registered as Blender enables it (its root register()), for one test module."""
    ext.register()
    yield ext
    ext.unregister()


def module(ext, name):
    return importlib.import_module(f"{ext.__name__}.{name}")


def run_cli(*args, status=0, timeout=300, env=None):
    """Run addon/cli.py with this interpreter (the bpy wheel), as a user would; asserts its exit status. `env`:
    variables to set for it."""
    proc = subprocess.run([sys.executable, CLI, *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, cwd=ROOT, env=None if env is None else {**os.environ, **env})
    assert proc.returncode == status, f"exit status {proc.returncode}, expected {status}:\n{proc.stderr[-3000:]}"
    return proc


def write_obj(path, vertices, faces):
    with open(path, "w") as fh:
        fh.writelines(f"v {x:.9g} {y:.9g} {z:.9g}\n" for x, y, z in vertices)
        fh.writelines(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in faces)


def write_ply(path, vertices, faces):
    with open(path, "w") as fh:
        fh.write(f"ply\nformat ascii 1.0\nelement vertex {len(vertices)}\nproperty float x\nproperty float y\n"
                 f"property float z\nelement face {len(faces)}\nproperty list uchar int vertex_indices\nend_header\n")
        fh.writelines(f"{x:.9g} {y:.9g} {z:.9g}\n" for x, y, z in vertices)
        fh.writelines(f"3 {a} {b} {c}\n" for a, b, c in faces)


def torus(major=0.06, minor=0.025, n_major=48, n_minor=24, centre=(0, 0, 0.03)):
    """A torus mesh lying flat (its hole needs views from several sides): vertices, faces."""
    u, v = np.meshgrid(np.linspace(0, 2 * np.pi, n_major, endpoint=False),
                       np.linspace(0, 2 * np.pi, n_minor, endpoint=False), indexing="ij")
    x = (major + minor * np.cos(v)) * np.cos(u)
    y = (major + minor * np.cos(v)) * np.sin(u)
    z = minor * np.sin(v)
    verts = np.column_stack([x.ravel(), y.ravel(), z.ravel()]) + centre
    faces = []
    for i in range(n_major):
        for j in range(n_minor):
            a, b = i * n_minor + j, ((i + 1) % n_major) * n_minor + j
            c, d = ((i + 1) % n_major) * n_minor + (j + 1) % n_minor, i * n_minor + (j + 1) % n_minor
            faces += [(a, b, c), (a, c, d)]
    return verts, np.array(faces)


@pytest.fixture
def empty_scene():
    bpy.ops.wm.read_factory_settings(use_empty=True)
    yield bpy.context.scene


_exit_status = {}


def pytest_sessionfinish(session, exitstatus):
    _exit_status["code"] = int(exitstatus)


def pytest_unconfigure(config):
    # The bpy 4.2 wheel can crash while the interpreter tears down, after every test and the summary
    # have run; end the process with pytest's own status instead of bpy's teardown.
    if "code" in _exit_status:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(_exit_status["code"])


def ui_event(kind):
    """An event as a modal operator's modal() reads it: its type only (the wheel has no event loop)."""
    return types.SimpleNamespace(type=kind, value="PRESS")


def as_in_ui(base):
    """The job operator class `base` as Blender's UI runs it: modal on a window (the wheel is in background
    mode), and INVOKE_DEFAULT reaching invoke (the wheel runs it as execute, having no event state)."""
    class InUI(base):
        def _is_modal(self, context):
            return context.window is not None

        def execute(self, context):
            return self.invoke(context, None)

    InUI.__name__ = InUI.__qualname__ = base.__name__ + "_in_ui"
    return InUI
