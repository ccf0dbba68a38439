"""The defaults of the sidebar and of the command line, read from core's dataclasses (their one source).

`PLAN` holds `core.pipeline.PlanSettings`' field defaults; the default sensor is a preset of
`core.sensors`. addon/properties.py and addon/commands.py take their defaults from here.
"""

import dataclasses

from ..core.pipeline import PlanSettings
from ..core.sensors import DEFAULT_PRESET, PRESETS

PLAN = {f.name: f.default for f in dataclasses.fields(PlanSettings)
        if f.init and f.default is not dataclasses.MISSING}
SENSOR_TYPE = "triangulation"               # without --sensor or --preset
PRESET = DEFAULT_PRESET[SENSOR_TYPE]
SENSOR = PRESETS[PRESET]
TLS_SENSOR = PRESETS[DEFAULT_PRESET["tls"]]
BACKEND = "auto"                            # Embree when installed, else Blender's BVH tree
