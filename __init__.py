"""Scan Planner: plan 3D scans of a known model (Blender extension root).

Registration only, as Blender's node_wrangler: each layer registers its own classes, in order (addon's
settings and preferences, then the operators, then the panels that call them), and unregisters in reverse.
"""

from . import addon, operators, panels

_packages = (addon, operators, panels)


def register():
    for package in _packages:
        package.register()


def unregister():
    for package in reversed(_packages):
        package.unregister()
