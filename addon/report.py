"""A plan's report in Blender: the pictures (Workbench) and the figures of one HTML page.

`write_report(doc, objects, mesh, caster, stage)` writes, each through `stage(name, write)` (the command's
staged outputs, so that a failure leaves nothing behind):

    overview.png            the plan (scanners numbered; an enclosure cut below its ceiling), target coloured
                            measured / not measured by the plan's views
    map.png                 top-down, the stations numbered, the tour, a scale bar
    heatmap.png             the target coloured by how many of the plan's views measure it
    views/view_NNN.png      the target through each scanner (the first MAX_VIEW_PICTURES views by default)
    progression.svg         coverage after each view, estimated and verified
    registration.svg        the registration graph, with the ICP results when the verification has them
    gaussian_image.svg      the extended Gaussian image and the view axes
    index.html              the page

The colours come from `core.figures.polygon_views`: the plan's views tested on the target's polygons (a
coarse target is cut into smaller polygons first, so that a wall shows where its coverage changes).
"""

import math

import numpy as np

from ..core import figures, report_page, report_svg
from . import render
from .scene import STATUS_COLOURS

MAX_VIEW_PICTURES = 60
# A coarse target (a polygon wider than COARSE_CELLS cells, a cell the side of a square of 1/REFINED_POLYGONS
# of its area: a room's walls, not a scanned object's faces) is cut on a grid of cells.
REFINED_POLYGONS = 12_000
COARSE_CELLS = 8
NOT_MEASURED, MEASURED = STATUS_COLOURS[1], STATUS_COLOURS[2]
OTHER_VIEWS = (0.55, 0.80, 0.55, 1.0)          # pale green: measured by another view
# The heat map's classes: views measuring a piece of the surface from HEAT_FROM[k] on (a tls sees most of a
# room from many stations, a triangulation scanner a patch from a few).
HEAT_FROM = np.array([0, 1, 2, 3, 4, 6, 10])
HEAT_COLOURS = np.array([NOT_MEASURED, MEASURED, (0.04, 0.55, 0.45, 1.0), (0.04, 0.40, 0.70, 1.0),
                         (0.20, 0.25, 0.80, 1.0), (0.45, 0.20, 0.75, 1.0), (0.75, 0.25, 0.70, 1.0)])
HEAT_LABELS = ("no view", "1 view", "2 views", "3 views", "4-5 views", "6-9 views", "10 or more")
HEAT_RULE = ("How many of the plan's views measure each piece of the surface (the planner's tests: range, field of "
             "view, incidence, density and visibility, with the sensor's frustum margin).")


def asset_names(doc, max_pictures=MAX_VIEW_PICTURES):
    """The files a report of `doc` writes, the page last (views/ holds the pictures through the first
    `max_pictures` scanners)."""
    pictures = [f"views/view_{v['id']:03d}.png" for v in doc["views"][:max(int(max_pictures), 0)]]
    return (["overview.png", "map.png", "heatmap.png"] + pictures
            + ["progression.svg", "registration.svg", "gaussian_image.svg", "index.html"])


def _write_text(text):
    def write(path):
        with open(path, "x", encoding="utf-8") as fh:
            fh.write(text)
    return write


def write_report(doc, objects, mesh, caster, stage, summary="", progress=None, max_pictures=MAX_VIEW_PICTURES):
    """Write the report of plan `doc` on target `objects` (their TargetMesh `mesh` and its ray `caster`).

    `stage(name, write)` writes file `name` (one of `asset_names(doc, max_pictures)`) through `write(path)`;
    `progress(fraction, text)` is told each step. Returns the figures' file names by kind.
    """
    say = progress or (lambda fraction, text: None)
    names = asset_names(doc, max_pictures)
    pictures = [n for n in names if n.startswith("views/")]
    made = {}
    with render.Pictures(doc, objects) as pics:
        centres, normals, areas = pics.surface()
        cell = math.sqrt(float(areas.sum()) / REFINED_POLYGONS) if len(areas) else 0.0
        if len(areas) and areas.max() > (COARSE_CELLS * cell) ** 2:
            pics.refine(cell)
            centres, normals, areas = pics.surface()
        say(0.05, "report: views measuring the surface")
        counts, measured = figures.polygon_views(centres, normals, areas, doc, caster)
        pics.paint(np.where((counts > 0)[:, None], MEASURED, NOT_MEASURED))
        say(0.15, "report: overview")
        stage("overview.png", lambda path: pics.overview(path))
        say(0.25, "report: map")
        stage("map.png", lambda path: pics.map(path))
        pics.paint(HEAT_COLOURS[np.searchsorted(HEAT_FROM, counts, side="right") - 1])
        say(0.35, "report: heat map")
        stage("heatmap.png", lambda path: pics.overview(path, plan=False))
        made.update(overview="overview.png", map="map.png", heatmap="heatmap.png")
        if pics.cut is not None:
            made["cut"] = True
        others = np.where((counts > 0)[:, None], OTHER_VIEWS, NOT_MEASURED)
        for k, name in enumerate(pictures):
            say(0.4 + 0.5 * k / max(len(pictures), 1), f"report: view {k + 1}/{len(pictures)}")
            colours = others.copy()
            colours[measured[k]] = MEASURED
            pics.paint(colours)
            stage(name, lambda path, k=k: pics.through(k, path))
    say(0.92, "report: figures")
    verification = doc.get("verification") if isinstance(doc.get("verification"), dict) else {}
    estimated = [v["coverage_after"] for v in doc["views"]]
    stage("progression.svg", _write_text(report_svg.progression_chart(estimated, verified_progression(verification))))
    top_down = render.is_enclosure(doc) or doc["sensor"]["type"] == "tls"
    layout = figures.graph_layout([v["position"] for v in doc["views"]], top_down)
    icp = icp_results(verification)
    edges = [(a, b, s, icp.get((a, b))) for a, b, s in doc["registration"]["edges"]]
    stage("registration.svg", _write_text(report_svg.graph_drawing(
        layout.tolist(), edges, [str(v["id"]) for v in doc["views"]], doc["registration"]["connected"],
        caption=f"{len(edges)} edges at t_r = {doc['registration']['threshold']:g}")))
    grid = figures.gaussian_image(mesh.face_normals, mesh.face_areas, mesh.two_sided)
    azimuth, z = figures.sphere_coordinates(-np.array([v["direction"] for v in doc["views"]], dtype=np.float64))
    axes = [(float(a), float(h), str(v["id"])) for a, h, v in zip(azimuth, z, doc["views"])]
    stage("gaussian_image.svg", _write_text(report_svg.gaussian_image(grid.tolist(), axes)))
    made.update(progression="progression.svg", registration="registration.svg", gaussian_image="gaussian_image.svg",
                graph_top_down=top_down)
    view_pictures = [(v["id"], name) for v, name in zip(doc["views"], pictures)]
    fraction = float(areas[counts > 0].sum() / max(areas.sum(), 1e-300))
    rows = [("measured (report)", f"{100 * fraction:.2f} % of the area by the plan's views, tested on {len(counts):,} "
                                  "pieces of the surface (the heat map's)")]
    html = report_page.page(doc, made, summary, view_pictures, len(doc["views"]) - len(pictures),
                            list(zip(HEAT_LABELS, HEAT_COLOURS.tolist())), HEAT_RULE, rows,
                            "green: measured by at least one of the plan's views, red: by none")
    stage("index.html", _write_text(html))
    say(1.0, "report: done")
    return made


def verified_progression(block):
    """The verified fraction after each view from a verification block, or None (read defensively)."""
    rows = block.get("progression") if isinstance(block, dict) else None
    if not isinstance(rows, list) or not rows:
        return None
    values = [r.get("verified") for r in rows if isinstance(r, dict)]
    ok = [v for v in values if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)]
    return ok if len(ok) == len(rows) else None


def icp_results(block):
    """{(a, b): True (converged), "weak" (converged, a motion unconstrained) or False} of the verification's
    registration edges (a < b), {} without them."""
    reg = block.get("registration") if isinstance(block, dict) else None
    edges = reg.get("edges") if isinstance(reg, dict) else None
    out = {}
    for e in edges if isinstance(edges, list) else []:
        if isinstance(e, dict) and isinstance(e.get("converged"), bool):
            a, b = report_page.edge_views(e)
            if a is not None and b is not None:
                out[(min(a, b), max(a, b))] = "weak" if e["converged"] and e.get("unconstrained") else e["converged"]
    return out
