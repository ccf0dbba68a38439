"""Headless command line (DESIGN.md, "Headless command line").

    blender --background --python-exit-code 1 --python addon/cli.py -- plan [MESH] [options]
    python addon/cli.py plan [MESH] [options]        # with the bpy wheel installed

Run as a script, this file loads the extension package from the folder above
it (through importlib, without touching sys.path) and calls
`addon.commands.main`; the package's add-on registration (its __init__.py,
which imports operators/ and panels/) is not run, so no UI class is loaded.
"""

import os
import sys


def _script_argv(argv):
    # Under Blender the script's own arguments follow "--".
    return argv[argv.index("--") + 1:] if "--" in argv else argv[1:]


def load_package(name="_scan_planner_cli", ui=True):
    """Import the extension folder above this file as package `name` (once) and return it.

    With `ui` False the package's __init__.py (register/unregister, importing operators/ and panels/)
    is not executed: `core` and `addon` import below it as usual, the UI never does.
    """
    import importlib.util

    if name in sys.modules:
        return sys.modules[name]
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    spec = importlib.util.spec_from_file_location(name, os.path.join(root, "__init__.py"),
                                                  submodule_search_locations=[root])
    package = importlib.util.module_from_spec(spec)
    sys.modules[name] = package
    if ui:
        spec.loader.exec_module(package)
    return package


def _run_as_script():
    import importlib

    package = load_package(ui=False)
    commands = importlib.import_module(package.__name__ + ".addon.commands")
    sys.stdout.flush()
    code = commands.main(_script_argv(sys.argv))
    sys.stdout.flush()
    sys.stderr.flush()
    sys.exit(code)


if __name__ == "__main__":
    _run_as_script()
