"""The stations of a plan as a table for the crew: `plan --stations FILE.csv` and Blender's Export Stations.

One row per view in `views` order (the tour's, when the plan has one):

    id, name, x, y, z, heading, pitch, roll, registers_to, coverage_added

- x, y, z: the scanner's position, metres (the plan's world frame, +Z up);
- heading: the compass angle of the viewing direction in the XY plane, degrees in [0, 360), from +Y (north)
  clockwise towards +X (east); a view looking straight down takes the heading of its up vector, one looking
  straight up that of its down vector (the limits of views pitched down or up to the vertical);
- pitch: the direction's elevation above the horizontal plane, degrees in [-90, 90] (positive up);
- roll: the turn of the up vector about the direction from the level up (the world's +Z made perpendicular
  to the direction), degrees in (-180, 180], positive when the top of the view turns to its right (clockwise
  as seen from behind the scanner); 0 for a view looking straight up or down;
- registers_to: the id of the earlier view this one registers to (the one it overlaps most, largest sigma),
  empty for the first;
- coverage_added: the fraction of the target's area this view covers first (coverage_after minus the previous
  view's).
"""

from __future__ import annotations

import csv
import io
import math

COLUMNS = ("id", "name", "x", "y", "z", "heading", "pitch", "roll", "registers_to", "coverage_added")
_VERTICAL = 1.0 - 1e-9


def angles(direction, up):
    """(heading, pitch, roll) in degrees of a view looking along `direction` with `up` (unit 3-vectors)."""
    dx, dy, dz = (float(c) for c in direction)
    ux, uy, uz = (float(c) for c in up)
    pitch = math.degrees(math.asin(max(-1.0, min(1.0, dz))))
    if abs(dz) >= _VERTICAL:
        # The limit of level views pitched down (up) to the vertical: the heading of up (of down), roll 0.
        s = -1.0 if dz > 0 else 1.0
        return math.degrees(math.atan2(s * ux, s * uy)) % 360.0, pitch, 0.0
    heading = math.degrees(math.atan2(dx, dy)) % 360.0
    # The level frame: right = direction x Z, level up = right x direction.
    rx, ry = dy, -dx
    norm = math.hypot(rx, ry)
    rx, ry = rx / norm, ry / norm
    lx, ly, lz = ry * dz, -rx * dz, rx * dy - ry * dx
    roll = math.degrees(math.atan2(ux * rx + uy * ry, ux * lx + uy * ly + uz * lz))
    return heading, pitch, 180.0 if roll == -180.0 else roll


def station_rows(doc) -> list:
    """[dict of COLUMNS] for every view of the view-plan document `doc`, in its order."""
    sigma = {}
    for a, b, s in doc["registration"]["edges"]:
        sigma[(a, b)] = s
    rows = []
    previous = 0.0
    for view in doc["views"]:
        heading, pitch, roll = angles(view["direction"], view["up"])
        i = view["id"]
        earlier = view["registers_with"]
        # The largest sigma first; the lowest id among equals.
        to = max(earlier, key=lambda k: (sigma.get((min(k, i), max(k, i)), 0.0), -k)) if earlier else None
        x, y, z = view["position"]
        rows.append({"id": i, "name": view["name"], "x": x, "y": y, "z": z, "heading": heading, "pitch": pitch,
                     "roll": roll, "registers_to": to,
                     "coverage_added": max(0.0, view["coverage_after"] - previous)})
        previous = view["coverage_after"]
    return rows


def _fixed(value, digits, turn=None):
    """`value` to `digits` decimals, without a "-0.0000"; an angle of `turn` degrees written as 0."""
    value = round(float(value), digits) + 0.0
    if turn is not None and value >= turn:
        value -= turn
    return f"{value:.{digits}f}"


def stations_csv(doc) -> str:
    """The CSV text of `station_rows(doc)`: a header of COLUMNS, metres to 1e-6, degrees to 1e-4."""
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(COLUMNS)
    for r in station_rows(doc):
        writer.writerow([r["id"], r["name"], _fixed(r["x"], 6), _fixed(r["y"], 6), _fixed(r["z"], 6),
                         _fixed(r["heading"], 4, turn=360.0), _fixed(r["pitch"], 4), _fixed(r["roll"], 4),
                         "" if r["registers_to"] is None else r["registers_to"], _fixed(r["coverage_added"], 6)])
    return out.getvalue()


def write_stations(doc, path):
    """Write the stations CSV of `doc` to `path` (a new file; callers stage it or write it atomically)."""
    with open(path, "w", encoding="utf-8", newline="") as fh:
        fh.write(stations_csv(doc))
