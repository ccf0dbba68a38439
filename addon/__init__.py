"""Blender glue: settings, mesh extraction, the BVH ray caster, scene building, the planning job, the CLI.

Imports point downward only (panels -> operators -> addon -> core): nothing here imports operators/ or
panels/, so the command line (cli.py, commands.py) loads no UI class. The extension root registers this
package first, then operators/ and panels/.
"""

from . import properties


def register():
    properties.register()


def unregister():
    properties.unregister()
