"""The view plan and its JSON document, version 1 (DESIGN.md, "View-plan JSON").

`build_document` assembles the contract's document from a planning run;
`save_document` writes it atomically; `load_document` / `validate_document`
read one back and check it completely before anything is built from it: the
type and shape of every key the format defines (schema/view-plan-1.json
describes the same), finite numbers, unit vectors, and the rules that join
blocks (view ids, candidate indices, registration edges, the sensor). A
refusal is a PlanFormatError naming the key path and the value; unknown keys
are ignored, a newer version is refused.
"""

from __future__ import annotations

import datetime as _dt
import itertools
import json
import math
import os
import re
import sys
import tempfile

from . import __version__
from .errors import PlanFormatError, PlanInputError
from .sensors import SENSOR_TYPES, Sensor

FORMAT = "scan-planner/view-plan"
VERSION = 1

# Required keys of each block (contract); optional ones (baseline, fov | vertical_fov, ...) are not listed.
REQUIRED = {
    "": ("format", "version", "generator", "created", "units", "target", "sensor", "sampling", "candidates",
         "solver", "views", "registration", "coverage", "timing"),
    "generator": ("name", "version"),
    "target": ("name", "faces", "area", "bbox_min", "bbox_max", "scale"),
    "sensor": ("type", "range", "max_incidence", "angular_step", "frustum_margin"),
    "sampling": ("count", "seed", "method"),
    "candidates": ("count", "method", "standoff"),
    "solver": ("method", "registration_threshold", "target_coverage", "normalizer"),
    "registration": ("threshold", "edges", "connected"),
    "coverage": ("points", "points_coverable", "points_covered", "area_fraction_coverable",
                 "area_fraction_covered"),
    "timing": ("total",),
}
VIEW_KEYS = ("id", "name", "candidate", "position", "direction", "up", "new_points", "coverage_after",
             "registers_with")


def view_name(view_id: int) -> str:
    return f"Scan_{view_id:03d}"


def utc_now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).replace(microsecond=0).isoformat().replace("+00:00", "Z")


def _vec(x):
    return [float(c) for c in x]


def _fraction(x):
    """A ratio of weight sums as a fraction in [0, 1] (a sum over a subset can round a last bit above the whole)."""
    return min(1.0, max(0.0, float(x)))


def build_document(*, mesh, scale, sensor, settings, samples, candidates, matrix, cover, sigma, edges,
                   connected, timing, blender_version=None, created=None, costs=None, home=None,
                   tour=None) -> dict:
    """The view-plan document of one planning run (plain JSON types only); with `tour` (a core.tour.Tour whose
    order `cover` already follows) its `tour` block."""
    import numpy as np

    w = samples.weights
    total = float(w.sum())
    coverable = matrix.coverable()
    covered = np.zeros(matrix.n_rows, dtype=bool)
    threshold = float(settings.registration_threshold)
    views = []
    for i, j in enumerate(cover.selected):
        covered[matrix.column(j)] = True
        views.append({
            "id": i, "name": view_name(i), "candidate": int(j),
            "position": _vec(candidates.position[j]), "direction": _vec(candidates.direction[j]),
            "up": _vec(candidates.up[j]), "new_points": int(cover.new_points[i]),
            "coverage_after": _fraction(w[covered].sum() / total),
            "registers_with": [k for k in range(i) if sigma[i, k] >= threshold],
            "bridge": bool(cover.bridges[i]),
            "cost": 1.0 if costs is None else float(costs[j]),
        })
    doc = {
        "format": FORMAT, "version": VERSION,
        "generator": {"name": "scan_planner", "version": __version__, "blender": blender_version},
        "created": created or utc_now(), "units": "m",
        "target": {"name": mesh.name, "source": mesh.source, "faces": int(len(mesh.faces)),
                   "area": mesh.area, "bbox_min": _vec(mesh.bbox_min), "bbox_max": _vec(mesh.bbox_max),
                   "scale": float(scale), "degenerate_faces_dropped": int(mesh.degenerate_dropped)},
        "sensor": sensor.to_json(),
        "sampling": {"count": int(len(samples)), "seed": int(settings.seed), "method": settings.sampling_method},
        "candidates": {"count": int(len(candidates)), "method": candidates.method,
                       "standoff": float(candidates.standoff), "layout": candidates.layout,
                       "connecting": int(candidates.connecting), **_tripod_keys(candidates, settings, sensor)},
        "solver": {"method": settings.solver, "registration_threshold": threshold,
                   "target_coverage": float(settings.target_coverage), "normalizer": int(matrix.column_counts().max()
                                                                                         if matrix.n_cols else 0),
                   "seconds": float(cover.seconds), "optimal": bool(cover.optimal),
                   "lower_bound": None if cover.lower_bound is None else float(cover.lower_bound),
                   "cost": float(cover.cost), "time_limit": float(settings.time_limit),
                   "view_cost": {"mode": settings.view_cost, "cost_per_metre": float(settings.cost_per_metre),
                                 "home": _vec(home) if home is not None and settings.view_cost == "distance"
                                 else None},
                   "target_met": bool(cover.target_met), "message": cover.message},
        "views": views,
        "registration": {"threshold": threshold, "edges": edges, "connected": bool(connected)},
        "coverage": {"points": int(matrix.n_rows), "points_coverable": int(coverable.sum()),
                     "points_covered": int(covered.sum()),
                     "area_fraction_coverable": _fraction(w[coverable].sum() / total),
                     "area_fraction_covered": _fraction(w[covered].sum() / total)},
        "timing": {k: float(v) for k, v in timing.items()},
    }
    if tour is not None:
        doc["tour"] = tour.to_json()
    return doc


def _tripod_keys(candidates, settings, sensor) -> dict:
    """The tripod-grid candidates' optional keys: tripod_heights [h_min, h_max], clearance (m), keep_out (how
    many volumes), scan_area (its name or null); {} for other methods."""
    if candidates.method != "tripod-grid":
        return {}
    from .feasible import DEFAULT_HEIGHTS, default_clearance
    clearance = getattr(settings, "clearance", None)
    area = getattr(settings, "scan_area", None)
    return {"tripod_heights": _vec(getattr(settings, "tripod_heights", DEFAULT_HEIGHTS)),
            "clearance": float(default_clearance(sensor) if clearance is None else clearance),
            "keep_out": len(getattr(settings, "keep_out", ()) or ()),
            "scan_area": None if area is None else area.name}


# ---------------------------------------------------------------------------------------------------------------
# Reading a plan back: every key the format defines is checked before anything is built from it.

class PlanRuleError(PlanFormatError):
    """A document of the right shape that breaks a rule JSON Schema cannot state: a view id out of order, an
    index naming a view or candidate that does not exist, an edge with a >= b or listed twice, a vector that is
    not unit length or an up parallel to its direction, a sensor whose values contradict each other, nesting
    deeper than MAX_DEPTH, text that is not Unicode, a number JSON has no spelling for (NaN, infinity), or a tour
    whose path misses the start or a view, whose length is not its path's, or on which a view registers with
    no earlier one."""


# Limits of what is imported (the contract leaves them open; Blender needs them).
INT32_MAX = 2 ** 31 - 1          # view ids, candidate indices and new_points become 32-bit Blender properties
COORDINATE_LIMIT = 1e9           # metres: positions and the bounding box, finite in Blender's float32 transforms
UNIT_TOLERANCE = 1e-3            # | |v| - 1 | of direction and up
PARALLEL_SINE = 1e-3             # |direction x up| below this: up does not fix the roll (under ~0.06 degrees)
MAX_DEPTH = 64                   # arrays and objects inside each other, unknown keys included
MAX_FILE_BYTES = 256 * 2 ** 20   # a plan of 10,000 views and a million edges is under 60 MB
FLOAT_MAX = sys.float_info.max
VIEW_COST_MODES = ("unit", "distance", "given")
TIMING_KEYS = ("total", "sampling", "candidates", "measurability", "connecting", "covering", "tour")
TOUR_METRICS = ("euclidean", "walking")
TOUR_TOLERANCE = 1e-6            # metres (relative to the plan's size) a tour's path may miss a view, or its length
_PLAIN_KEY = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


def _show(value, room=60):
    """`value` as it would read in the JSON file, cut short (huge arrays and strings are never spelled out)."""
    if value is None or isinstance(value, bool):
        return json.dumps(value)
    if isinstance(value, int):
        if abs(value) < 10 ** 30:
            return str(value)
        return f"a number of {int(abs(value).bit_length() * 0.30103) + 1} digits"
    if isinstance(value, float):
        if math.isfinite(value):
            return repr(value)
        return "NaN" if math.isnan(value) else "Infinity" if value > 0 else "-Infinity"
    if isinstance(value, str):
        text = value if len(value) <= room else value[:room] + "..."
        return json.dumps(text, ensure_ascii=not _is_unicode(text))
    if isinstance(value, list):
        parts, used = [], 0
        for item in value[:8]:
            parts.append(_show(item, room=max(8, room - used)))
            used += len(parts[-1]) + 2
            if used > room:
                break
        more = len(value) - len(parts)
        return "[" + ", ".join(parts) + (f", ... ({len(value)} items)" if more else "") + "]"
    if isinstance(value, dict):
        keys = list(itertools.islice(value, 3))
        inner = ", ".join(f"{_show(k, 20)}: ..." for k in keys)
        return "{" + inner + (", ..." if len(value) > len(keys) else "") + "}"
    return repr(value)[:room]


def _is_unicode(text):
    if text.isascii():
        return True
    try:
        text.encode("utf-8")
        return True
    except UnicodeEncodeError:      # a lone surrogate, as JSON's "\ud800" reads
        return False


def _join(path, key):
    """The path of `key` inside `path`: views[3].up, target["odd key"]."""
    if isinstance(key, int):
        return f"{path}[{key}]"
    if _PLAIN_KEY.fullmatch(key):
        return f"{path}.{key}" if path else key
    return f"{path}[{json.dumps(key, ensure_ascii=not _is_unicode(key))}]"


def _fail(path, problem, rule=False):
    raise (PlanRuleError if rule else PlanFormatError)(f"view plan {path}: {problem}")


def _interval(lo, hi, lo_open, hi_open):
    lo, hi = (x if x is None or isinstance(x, int) else f"{x:g}" for x in (lo, hi))
    if lo is not None and hi is not None:
        return f"in {'(' if lo_open else '['}{lo}, {hi}{')' if hi_open else ']'}"
    if lo is not None:
        return f"{'>' if lo_open else '>='} {lo}"
    return f"{'<' if hi_open else '<='} {hi}"


def _bounded(value, path, lo, hi, lo_open, hi_open):
    if ((lo is not None and (value < lo or (lo_open and value == lo)))
            or (hi is not None and (value > hi or (hi_open and value == hi)))):
        _fail(path, f"must be {_interval(lo, hi, lo_open, hi_open)}, got {_show(value)}")
    return value


def _number(value, path, lo=None, hi=None, lo_open=False, hi_open=False):
    """A finite JSON number (not true/false) within the bounds."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        _fail(path, f"must be a number, got {_show(value)}")
    if isinstance(value, float) and not math.isfinite(value):
        _fail(path, f"must be a finite number, got {_show(value)}", rule=True)
    if abs(value) > FLOAT_MAX:
        _fail(path, f"must be a number of ordinary size, got {_show(value)}")
    return _bounded(value, path, lo, hi, lo_open, hi_open)


def _whole(value, path, lo=0, hi=None):
    """A whole number; JSON's 3.0 is the integer 3 (as JSON Schema counts it) and is returned as 3."""
    if isinstance(value, float) and value.is_integer():
        value = int(value)
    if isinstance(value, bool) or not isinstance(value, int):
        _fail(path, f"must be a whole number, got {_show(value)}")
    return _bounded(value, path, lo, hi, False, False)


def _of_type(kind, what):
    """A check that a value is a `kind` (true and false are bool, not numbers), naming it `what` if not."""
    def check(value, path):
        if not isinstance(value, kind):
            _fail(path, f"must be {what}, got {_show(value)}")
        return value
    return check


_text = _of_type(str, "a string")
_flag = _of_type(bool, "true or false")
_object = _of_type(dict, "an object")
_list = _of_type(list, "a list")


def _numbers(value, path, n, what, lo=None, hi=None, lo_open=False, hi_open=False):
    """A list of `n` finite numbers, each within the bounds."""
    if not (isinstance(value, list) and len(value) == n
            and all(isinstance(c, (int, float)) and not isinstance(c, bool) for c in value)):
        raise PlanFormatError(f"view plan {path} must be {what}, got {_show(value)}")
    for i, c in enumerate(value):
        _number(c, f"{path}[{i}]", lo, hi, lo_open, hi_open)
    return value


def _point(value, path):
    return _numbers(value, path, 3, "three finite numbers", -COORDINATE_LIMIT, COORDINATE_LIMIT)


def _field(obj, path, key, check, *args, required=True, nullable=False, **kw):
    """Check obj[key] with `check` (its result replaces the value); an optional key may be absent."""
    if key not in obj:
        if required:
            raise PlanFormatError(f"view plan is missing the key '{_join(path, key)}'")
        return None
    value = obj[key]
    if value is None and nullable:
        return None
    obj[key] = check(value, _join(path, key), *args, **kw)
    return obj[key]


def _block(doc, key, required=True):
    """The top-level block `key` (an object), or None when an optional one is absent."""
    if key not in doc:
        if required:
            raise PlanFormatError(f"view plan is missing the block '{key}'")
        return None
    value = doc[key]
    if not isinstance(value, dict):
        raise PlanFormatError(f"view plan block '{key}' must be an object, got {_show(value)}")
    return value


def _check_json(doc):
    """Everything in the document, unknown keys included: numbers JSON can spell, Unicode text, bounded nesting.

    A path is spelled out only for a refusal and for the arrays and objects walked into.
    """
    stack = [(doc, "", None, 0)]           # (value, path of its container, its key there, depth)
    while stack:
        value, parent, key, depth = stack.pop()
        if isinstance(value, float):
            if not math.isfinite(value):
                _fail(_join(parent, key), f"must be a finite number, got {_show(value)}", rule=True)
            continue
        if isinstance(value, str):
            if not _is_unicode(value):
                _fail(_join(parent, key), "is not Unicode text (it holds a lone surrogate)", rule=True)
            continue
        path = parent if key is None else _join(parent, key)
        if depth >= MAX_DEPTH:
            _fail(path, f"arrays and objects are nested more than {MAX_DEPTH} deep", rule=True)
        if isinstance(value, dict):
            for k, item in value.items():
                if not isinstance(k, str) or not _is_unicode(k):
                    _fail(_join(path, str(k)), "the key is not Unicode text", rule=True)
                if isinstance(item, (float, str, dict, list)):
                    stack.append((item, path, k, depth + 1))
        else:
            stack.extend((item, path, i, depth + 1) for i, item in enumerate(value)
                         if isinstance(item, (float, str, dict, list)))


def _check_header(doc):
    if not isinstance(doc, dict):
        raise PlanFormatError("not a view plan: the JSON top level must be an object")
    for key in ("format", "version"):
        if key not in doc:
            raise PlanFormatError(f"not a view plan: missing the key '{key}'")
    fmt = doc.get("format")
    if fmt != FORMAT:
        shown = repr(fmt[:60] + ("..." if len(fmt) > 60 else "")) if isinstance(fmt, str) else _show(fmt)
        raise PlanFormatError(f"not a view plan: format is {shown}, expected {FORMAT!r}")
    version = doc.get("version")
    if isinstance(version, float) and version.is_integer():
        version = doc["version"] = int(version)
    if not isinstance(version, int) or isinstance(version, bool):
        raise PlanFormatError(f"view plan version must be a whole number, got {_show(version)}")
    if version > VERSION:
        raise PlanFormatError(f"view plan version {_show(version)} is newer than this Scan Planner reads "
                              f"(version {VERSION})")
    if version < 1:
        raise PlanFormatError(f"view plan version {_show(version)} is not a known version")


def _check_required(doc):
    for block, keys in REQUIRED.items():
        obj = doc if block == "" else _block(doc, block)
        for key in keys:
            if key not in obj:
                raise PlanFormatError(f"view plan is missing the key '{block + '.' if block else ''}{key}'")


def _check_sensor(s):
    p = "sensor"
    kind = _field(s, p, "type", _text)
    if kind not in SENSOR_TYPES:
        _fail(f"{p}.type", f"must be one of {', '.join(SENSOR_TYPES)}, got {_show(kind)}")
    _field(s, p, "range", _numbers, 2, "two finite numbers [min, max] in metres", 0)
    _field(s, p, "fov", _numbers, 2, "two angles [h, v] in degrees", 0, 180, True, True, required=False)
    _field(s, p, "vertical_fov", _numbers, 2, "two blind angles [top, bottom] in degrees", 0, 180, False, True,
           required=False)
    needed = "vertical_fov" if kind == "tls" else "fov"
    if needed not in s:
        raise PlanFormatError(f"view plan is missing the key 'sensor.{needed}' (a {kind} sensor needs it)")
    _field(s, p, "max_incidence", _number, 0, 90, True, False)
    _field(s, p, "baseline", _number, 0, required=kind == "triangulation", nullable=kind != "triangulation")
    _field(s, p, "angular_step", _number, 0, lo_open=True)
    _field(s, p, "min_density", _number, 0, required=False, nullable=True)
    _field(s, p, "frustum_margin", _number, 0, 1, False, True)
    _field(s, p, "standoff", _number, 0, required=False, nullable=True)
    _field(s, p, "preset", _text, required=False, nullable=True)
    try:                                  # what the planner checks its own settings with, for the rest
        Sensor.from_json(s)
    except PlanInputError as exc:
        raise PlanRuleError(f"view plan sensor: {exc}") from None


def _check_blocks(doc):
    g = _block(doc, "generator")
    _field(g, "generator", "name", _text)
    _field(g, "generator", "version", _text)
    _field(g, "generator", "blender", _text, required=False, nullable=True)
    _field(doc, "", "created", _text)
    if doc["units"] != "m":
        _fail("units", f"must be \"m\" (metres), got {_show(doc['units'])}")

    t = _block(doc, "target")
    _field(t, "target", "name", _text)
    _field(t, "target", "source", _text, required=False, nullable=True)
    _field(t, "target", "faces", _whole)
    _field(t, "target", "area", _number, 0)
    _field(t, "target", "bbox_min", _point)
    _field(t, "target", "bbox_max", _point)
    _field(t, "target", "scale", _number, 0, lo_open=True)
    _field(t, "target", "degenerate_faces_dropped", _whole, required=False)
    rough = _field(t, "target", "rough", _object, required=False)
    if rough is not None:                 # a plan made on a rough copy of the target (core/rough.py)
        for key in ("faces_requested", "faces", "noise"):
            if key not in rough:
                raise PlanFormatError(f"view plan is missing the key 'target.rough.{key}'")
        _field(rough, "target.rough", "faces_before", _whole, required=False)
        _field(rough, "target.rough", "faces_requested", _whole, 1, nullable=True)
        _field(rough, "target.rough", "faces", _whole)
        _field(rough, "target.rough", "noise", _number, 0)
        _field(rough, "target.rough", "seed", _whole, required=False)
        _field(rough, "target.rough", "method", _text, required=False)

    _check_sensor(_block(doc, "sensor"))

    s = _block(doc, "sampling")
    _field(s, "sampling", "count", _whole)
    _field(s, "sampling", "seed", _whole)
    _field(s, "sampling", "method", _text)

    c = _block(doc, "candidates")
    _field(c, "candidates", "count", _whole)
    _field(c, "candidates", "method", _text)
    _field(c, "candidates", "standoff", _number, 0)
    _field(c, "candidates", "layout", _text, required=False)
    _field(c, "candidates", "connecting", _whole, required=False)
    heights = _field(c, "candidates", "tripod_heights", _numbers, 2, "two heights [min, max] in metres", 0,
                     required=False)
    if heights is not None and heights[0] > heights[1]:
        _fail("candidates.tripod_heights", f"h_min {heights[0]:g} m is above h_max {heights[1]:g} m", rule=True)
    _field(c, "candidates", "clearance", _number, 0, required=False)
    _field(c, "candidates", "keep_out", _whole, required=False)
    _field(c, "candidates", "scan_area", _text, required=False, nullable=True)

    v = _block(doc, "solver")
    _field(v, "solver", "method", _text)
    _field(v, "solver", "registration_threshold", _number, 0, 1)
    _field(v, "solver", "target_coverage", _number, 0, 1, True, False)
    _field(v, "solver", "normalizer", _whole)
    _field(v, "solver", "seconds", _number, 0, required=False)
    _field(v, "solver", "optimal", _flag, required=False)
    _field(v, "solver", "lower_bound", _number, required=False, nullable=True)
    _field(v, "solver", "cost", _number, 0, required=False)
    _field(v, "solver", "time_limit", _number, 0, lo_open=True, required=False)
    cost = _field(v, "solver", "view_cost", _object, required=False)
    if cost is not None:
        mode = _field(cost, "solver.view_cost", "mode", _text, required=False)
        if mode is not None and mode not in VIEW_COST_MODES:
            _fail("solver.view_cost.mode", f"must be one of {', '.join(VIEW_COST_MODES)}, got {_show(mode)}")
        _field(cost, "solver.view_cost", "cost_per_metre", _number, 0, required=False)
        _field(cost, "solver.view_cost", "home", _point, required=False, nullable=True)
    _field(v, "solver", "target_met", _flag, required=False)
    _field(v, "solver", "message", _text, required=False)

    r = _block(doc, "registration")
    _field(r, "registration", "threshold", _number, 0, 1)
    _field(r, "registration", "connected", _flag)

    cov = _block(doc, "coverage")
    for key in ("points", "points_coverable", "points_covered"):
        _field(cov, "coverage", key, _whole)
    for key in ("area_fraction_coverable", "area_fraction_covered"):
        _field(cov, "coverage", key, _number, 0, 1)

    timing = _block(doc, "timing")
    for key in TIMING_KEYS:
        _field(timing, "timing", key, _number, 0, required=key == "total")

    d = _block(doc, "diagnostics", required=False)
    if d is not None:
        _field(d, "diagnostics", "backend", _text, required=False)
        m = _field(d, "diagnostics", "measurability", _object, required=False)
        if m is not None:
            _field(m, "diagnostics.measurability", "rays_cast", _whole, required=False)
            _field(m, "diagnostics.measurability", "pairs_measurable", _whole, required=False)
        _field(d, "diagnostics", "registration_graph", _object, required=False)


def _unit(value, path):
    """`value` (three finite numbers) divided by its length, which must be 1 within UNIT_TOLERANCE."""
    c = [float(x) for x in value]
    norm = math.sqrt(c[0] * c[0] + c[1] * c[1] + c[2] * c[2])
    if not abs(norm - 1.0) <= UNIT_TOLERANCE:
        _fail(path, f"must be a unit vector, got {_show(value)} (length {norm:.6g})", rule=True)
    return [x / norm for x in c]


def _check_views(doc):
    views = doc["views"]
    if not isinstance(views, list):
        raise PlanFormatError(f"view plan key 'views' must be a list, got {_show(views)}")
    n_candidates = doc["candidates"]["count"]
    for i, view in enumerate(views):
        p = f"views[{i}]"
        if not isinstance(view, dict):
            raise PlanFormatError(f"view plan {p} must be an object, got {_show(view)}")
        for key in VIEW_KEYS:
            if key not in view:
                raise PlanFormatError(f"view plan is missing the key '{p}.{key}'")
        view_id = _field(view, p, "id", _whole, 0, INT32_MAX)
        if view_id != i:
            _fail(f"{p}.id", f"must be {i} (views are numbered 0, 1, ... in acquisition order), got {view_id}",
                  rule=True)
        _field(view, p, "name", _text)
        candidate = _field(view, p, "candidate", _whole, 0, INT32_MAX)
        if candidate >= n_candidates:
            _fail(f"{p}.candidate", f"candidate {candidate} does not exist ({n_candidates} candidates)", rule=True)
        _field(view, p, "position", _point)
        _field(view, p, "direction", _numbers, 3, "three finite numbers")
        _field(view, p, "up", _numbers, 3, "three finite numbers")
        a = _unit(view["direction"], f"{p}.direction")
        u = _unit(view["up"], f"{p}.up")
        cross = (a[1] * u[2] - a[2] * u[1], a[2] * u[0] - a[0] * u[2], a[0] * u[1] - a[1] * u[0])
        if math.sqrt(sum(c * c for c in cross)) < PARALLEL_SINE:
            _fail(f"{p}.up", f"{_show(view['up'])} is parallel to the direction {_show(view['direction'])}",
                  rule=True)
        _field(view, p, "new_points", _whole, 0, INT32_MAX)
        _field(view, p, "coverage_after", _number, 0, 1)
        earlier = _field(view, p, "registers_with", _list)
        seen = set()
        for j, other in enumerate(earlier):
            q = f"{p}.registers_with[{j}]"
            other = earlier[j] = _whole(other, q, 0, INT32_MAX)
            if other in seen:
                _fail(q, f"view {other} is listed twice")
            seen.add(other)
        for j, other in enumerate(earlier):
            if other >= i:
                earlier_ids = "none" if i == 0 else "0" if i == 1 else f"0..{i - 1}"
                _fail(f"{p}.registers_with[{j}]", f"view {other} is not an earlier view (earlier views of view {i}: "
                      f"{earlier_ids})", rule=True)
        _field(view, p, "bridge", _flag, required=False)
        _field(view, p, "cost", _number, 0, required=False)


def _check_edges(doc):
    edges = _field(doc["registration"], "registration", "edges", _list)
    n = len(doc["views"])
    for e, edge in enumerate(edges):
        p = f"registration.edges[{e}]"
        if not (isinstance(edge, list) and len(edge) == 3):
            raise PlanFormatError(f"view plan {p} must be [a, b, sigma], got {_show(edge)}")
        edge[0] = _whole(edge[0], f"{p}[0]", 0, INT32_MAX)
        edge[1] = _whole(edge[1], f"{p}[1]", 0, INT32_MAX)
        _number(edge[2], f"{p}[2]", 0, 1)
    pairs = {}
    for e, (a, b, _) in enumerate(edges):
        p = f"registration.edges[{e}]"
        for k, end in enumerate((a, b)):
            if end >= n:
                _fail(f"{p}[{k}]", f"view {end} does not exist ({n} views)", rule=True)
        if a == b:
            _fail(p, f"joins view {a} to itself", rule=True)
        if a > b:
            _fail(p, f"[{a}, {b}, ...] must name the lower view id first (a < b)", rule=True)
        if (a, b) in pairs:
            _fail(p, f"the pair {a}, {b} is listed twice (also registration.edges[{pairs[a, b]}])", rule=True)
        pairs[a, b] = e


def _check_tour(doc):
    """The optional `tour` block: metric, length, start, path; the path starts at the start and passes through
    every view in `views` order, its length is `length`, and every view after the first registers with an
    earlier one."""
    t = _block(doc, "tour", required=False)
    if t is None:
        return
    for key in ("metric", "length", "start", "path"):
        if key not in t:
            raise PlanFormatError(f"view plan is missing the key 'tour.{key}'")
    metric = _field(t, "tour", "metric", _text)
    if metric not in TOUR_METRICS:
        _fail("tour.metric", f"must be one of {', '.join(TOUR_METRICS)}, got {_show(metric)}")
    length = _field(t, "tour", "length", _number, 0)
    start = _field(t, "tour", "start", _point)
    path = _field(t, "tour", "path", _list)
    for i, p in enumerate(path):
        _point(p, f"tour.path[{i}]")
    _field(t, "tour", "coverage_order_length", _number, 0, required=False)
    views = doc["views"]
    if not path:
        _fail("tour.path", "must hold at least the start", rule=True)
    size = max(1.0, math.dist(doc["target"]["bbox_min"], doc["target"]["bbox_max"]))
    tol = TOUR_TOLERANCE * size
    if math.dist(path[0], start) > tol:
        _fail("tour.path[0]", f"must be the start {_show(start)}, got {_show(path[0])}", rule=True)
    k = 0
    for i, view in enumerate(views):
        while k < len(path) and math.dist(path[k], view["position"]) > tol:
            k += 1
        if k == len(path):
            _fail("tour.path", f"does not pass through view {i} at {_show(view['position'])} after the views "
                  "before it (a tour's path goes through every view in views order)", rule=True)
        if i and not view["registers_with"]:
            _fail(f"views[{i}].registers_with", "is empty: on a tour every view after the first registers with "
                  "an earlier one", rule=True)
        k += 1
    measured = sum(math.dist(a, b) for a, b in zip(path, path[1:]))
    if abs(measured - length) > tol + 1e-9 * measured:
        _fail("tour.length", f"{_show(length)} is not the length of the path ({measured:.9g} m)", rule=True)


def validate_document(doc) -> dict:
    """Check a parsed view-plan document completely; returns it or raises PlanFormatError naming the key path
    and the value (PlanRuleError for a rule the JSON Schema cannot state).

    Whole numbers written as 3.0 are replaced by 3 in place; unknown keys are ignored (but must be JSON:
    finite numbers, Unicode text, nesting at most MAX_DEPTH deep).
    """
    _check_header(doc)
    _check_required(doc)
    _check_json(doc)
    _check_blocks(doc)
    _check_views(doc)
    _check_edges(doc)
    _check_tour(doc)
    return doc


def load_document(path) -> dict:
    """Read and validate a view-plan JSON file (UTF-8, at most MAX_FILE_BYTES)."""
    if not os.path.exists(path):
        raise PlanInputError(f"no such plan file: {path}")
    if not os.path.isfile(path):
        raise PlanInputError(f"{path} is not a plan file (it is a folder or a device)")
    too_big = f"{path} is larger than a view plan can be (at most {MAX_FILE_BYTES // 2 ** 20} MB)"
    try:
        if os.path.getsize(path) > MAX_FILE_BYTES:
            raise PlanFormatError(too_big)
        with open(path, "rb") as fh:
            data = fh.read(MAX_FILE_BYTES + 1)
    except OSError as exc:
        raise PlanInputError(f"cannot read {path}: {exc.strerror or exc}") from None
    if len(data) > MAX_FILE_BYTES:
        raise PlanFormatError(too_big)
    try:
        doc = json.loads(data.decode("utf-8-sig"))
    except UnicodeDecodeError:
        raise PlanFormatError(f"{path} is not a UTF-8 text file") from None
    except json.JSONDecodeError as exc:
        raise PlanFormatError(f"{path} is not valid JSON (line {exc.lineno}: {exc.msg})") from None
    except RecursionError:
        raise PlanFormatError(f"{path} is not a view plan: its arrays and objects are nested too deeply") from None
    except ValueError:           # Python's limit on the digits of an integer (4,300)
        raise PlanFormatError(f"{path} is not a view plan: it holds a number with thousands of digits") from None
    return validate_document(doc)


def dumps(doc) -> str:
    return json.dumps(doc, indent=2, allow_nan=False) + "\n"


def write_atomic(path, data, mode="w"):
    """Write a file through a temporary sibling and a rename, so no half-written file is left."""
    directory = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", dir=directory)
    try:
        with os.fdopen(fd, mode, **({"encoding": "utf-8"} if "b" not in mode else {})) as fh:
            fh.write(data)
        # mkstemp makes the file private (0600); give it the permissions a plain open() would.
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def save_document(doc, path):
    write_atomic(path, dumps(validate_document(doc)))
