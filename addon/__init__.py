"""Blender glue: settings, mesh extraction, the BVH ray caster, scene building, the planning job, the CLI.

Imports point downward only (panels -> operators -> addon -> core): nothing here imports operators/ or
panels/, so the command line (cli.py, commands.py) loads no UI class. The extension root registers this
package first, then operators/ and panels/.
"""

import bpy

from . import properties
from ..core import compiled


def register():
    try:
        # numba's cache of the compiled kernels in the extension's user folder, not in the extension's own
        # ("" when Blender could not make it: numba's own choice then).
        compiled.CACHE_DIR = bpy.utils.extension_path_user(__package__.rpartition(".")[0], path="numba-cache",
                                                           create=True) or None
    except ValueError:
        pass                    # not installed as an extension (the tests import it as a plain package)
    properties.register()


def unregister():
    properties.unregister()
    compiled.unload()           # the kernels live under a top-level module name Blender does not clear
