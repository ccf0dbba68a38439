"""The plan report's HTML page (plain Python): the figures beside it and the plan's numbers.

`page(doc, figures, summary=...)` returns index.html's text. Everything it references is a file in the same
folder (`figures` names them); it loads nothing from the network, runs no script and holds its style sheet.
"""

from __future__ import annotations

import math
from html import escape

STYLE = """
body { font-family: "DejaVu Sans", Arial, sans-serif; margin: 24px auto; max-width: 1320px; color: #222; }
h1 { font-size: 24px; margin-bottom: 4px; } h2 { font-size: 19px; margin-top: 34px; border-bottom: 1px solid #ccc; }
p.meta { color: #666; margin-top: 0; }
table { border-collapse: collapse; margin: 8px 0; font-size: 14px; }
td, th { border: 1px solid #ccc; padding: 3px 8px; text-align: left; vertical-align: top; }
th { background: #f2f2f2; } td.n { text-align: right; font-variant-numeric: tabular-nums; }
figure { margin: 10px 0; } figcaption { color: #555; font-size: 13px; max-width: 1000px; }
img.wide { max-width: 100%; height: auto; border: 1px solid #ddd; }
div.views { display: flex; flex-wrap: wrap; gap: 10px; }
div.views figure { width: 330px; margin: 0; } div.views img { width: 320px; height: auto; border: 1px solid #ddd; }
span.swatch { display: inline-block; width: 14px; height: 14px; border: 1px solid #555; vertical-align: middle;
  margin: 0 4px 0 12px; }
"""


def _pct(x):
    return f"{100 * float(x):.2f} %"


def _num(x, digits=4):
    return f"{float(x):.{digits}g}"


def _rows(pairs):
    return "".join(f"<tr><th>{escape(k)}</th><td>{v}</td></tr>\n" for k, v in pairs)


def _figure(name, caption, alt, cls="wide"):
    return (f'<figure><img class="{cls}" src="{escape(name)}" alt="{escape(alt)}">'
            f"<figcaption>{caption}</figcaption></figure>\n")


def _srgb(linear):
    """'#rrggbb' of a linear RGB(A) colour (the pictures' Standard view transform)."""
    def encode(c):
        c = min(max(float(c), 0.0), 1.0)
        return 12.92 * c if c <= 0.0031308 else 1.055 * c ** (1 / 2.4) - 0.055
    return "#" + "".join(f"{round(255 * encode(c)):02x}" for c in linear[:3])


def legend(entries):
    """Colour swatches: entries (label, linear RGB(A))."""
    return "".join(f'<span class="swatch" style="background:{_srgb(c)}"></span>{escape(label)}' for label, c in entries)


def numbers(doc, summary):
    """The plan's figures as table rows."""
    t, s, cov, reg, timing = doc["target"], doc["sensor"], doc["coverage"], doc["registration"], doc["timing"]
    size = [hi - lo for lo, hi in zip(t["bbox_min"], t["bbox_max"])]
    fov = (f"vertical blind angles {s['vertical_fov'][0]:g}° / {s['vertical_fov'][1]:g}°" if s["type"] == "tls"
           else f"field of view {s['fov'][0]:g}° x {s['fov'][1]:g}°")
    coverable = cov["area_fraction_coverable"]
    rows = [
        ("target", f"{escape(t['name'])}: {t['faces']:,} faces, {_num(t['area'])} m², "
                   f"{' x '.join(_num(x, 3) for x in size)} m (scale {t['scale']:g})"),
        ("sensor", f"{escape(s['type'])} ({escape(str(s.get('preset') or 'custom'))}): range {s['range'][0]:g}-"
                   f"{s['range'][1]:g} m, {fov}, incidence up to {s['max_incidence']:g}°"),
        ("views", escape(summary or f"{len(doc['views'])} views")
         + f" ({escape(doc['solver']['method'])}; {sum(bool(v.get('bridge')) for v in doc['views'])} bridge views)"),
        ("candidates", f"{doc['candidates']['count']:,} ({escape(doc['candidates']['method'])})"),
        ("coverable", f"{_pct(coverable)} of the area ({cov['points_coverable']:,} of {cov['points']:,} samples)"),
        ("covered", f"{_pct(cov['area_fraction_covered'])} of the area, "
                    f"{_pct(cov['area_fraction_covered'] / coverable if coverable > 0 else 0.0)} of the coverable"),
        ("registration", f"{'connected' if reg['connected'] else 'NOT connected'} at t_r = {reg['threshold']:g} "
                         f"({len(reg['edges'])} edges)"),
        ("planning time", ", ".join(f"{k} {float(v):.2f} s" for k, v in timing.items())),
    ]
    if not doc["solver"].get("target_met", True):
        rows.append(("target coverage not met", escape(str(doc["solver"].get("message", "")))))
    tour = doc.get("tour")
    if isinstance(tour, dict) and isinstance(tour.get("length"), (int, float)) and math.isfinite(tour["length"]):
        rows.append(("tour", f"{_num(tour['length'])} m ({escape(str(tour.get('metric', '')))}), the views in its "
                             "order"))
    return rows


def verification_rows(block):
    """The verification block's figures as table rows (an empty list without one)."""
    if not isinstance(block, dict):
        return []
    rows = []
    if "area_fraction_verified" in block:
        progression = block.get("progression") or []
        est = progression[-1].get("estimated") if progression and isinstance(progression[-1], dict) else None
        rows.append(("verified", f"{_pct(block['area_fraction_verified'])} of the fine model's area"
                                 + (f" (the plan estimated {_pct(est)})" if isinstance(est, (int, float)) else "")))
    if "fine_faces" in block:
        rows.append(("fine model", f"{block['fine_faces']:,} faces" + (f", {_num(block['fine_area'])} m²"
                                                                        if "fine_area" in block else "")))
    unc = block.get("uncovered")
    if isinstance(unc, dict) and "area" in unc:
        regions = unc.get("regions") or []
        rows.append(("not verified", f"{_num(unc['area'])} m² in {len(regions)} region{'s' if len(regions) != 1 else ''}"))
    sim = block.get("simulation")
    if isinstance(sim, dict) and "points" in sim:
        rows.append(("simulated scans", f"{sim['points']:,} points from {sim.get('rays_cast', 0):,} rays "
                                        f"({escape(str(sim.get('backend', '')))})"))
    if isinstance(block.get("seconds"), (int, float)):
        rows.append(("verification time", f"{block['seconds']:.2f} s"))
    return rows


def _float(x):
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def registration_table(block):
    """The ICP results (`verification.registration`) as HTML: a summary line and a table of the edges; '' when
    there are none.

    Read defensively: an edge is a dict with views [a, b] (or a and b), converged, translation_error (m),
    rotation_error_deg and, when weak or failed, unconstrained or reason; whatever is missing shows as a dash."""
    reg = block.get("registration") if isinstance(block, dict) else None
    edges = reg.get("edges") if isinstance(reg, dict) else None
    if not isinstance(edges, list) or not edges:
        return ""
    out = []
    if _whole(reg.get("converged")) and _whole(reg.get("total")):
        line = f"{reg['converged']} of {reg['total']} edges converged"
        if _whole(reg.get("unconstrained")) and reg["unconstrained"]:
            line += f", {reg['unconstrained']} leaving a motion unconstrained"
        if isinstance(reg.get("connected"), bool):
            line += ("; the converged, constrained edges join every scan" if reg["connected"]
                     else "; the converged, constrained edges do NOT join every scan")
        out.append(f"<p>{escape(line)}" + (f" ({escape(reg['method'])})" if isinstance(reg.get("method"), str)
                                           else "") + ".</p>\n")
    out.append("<table><tr><th>views</th><th>converged</th><th>translation error</th><th>rotation error</th>"
               "<th>note</th></tr>\n")
    for e in edges:
        if not isinstance(e, dict):
            continue
        a, b = edge_views(e)
        conv = e.get("converged")
        note = next((e[k] for k in ("reason", "unconstrained") if isinstance(e.get(k), str) and e[k]), "")
        t = _num(e["translation_error"]) + " m" if _float(e.get("translation_error")) else "-"
        r = _num(e["rotation_error_deg"]) + "°" if _float(e.get("rotation_error_deg")) else "-"
        out.append(f"<tr><td>{'-' if a is None else a} - {'-' if b is None else b}</td>"
                   f"<td>{'yes' if conv is True else 'no' if conv is False else '-'}</td>"
                   f'<td class="n">{t}</td><td class="n">{r}</td><td>{escape(note)}</td></tr>\n')
    out.append("</table>\n")
    return "".join(out)


def edge_views(edge):
    """(a, b) view ids of an ICP edge dict (keys a and b, or views / pair [a, b]); None where missing."""
    pair = edge.get("views", edge.get("pair"))
    if isinstance(pair, list) and len(pair) == 2:
        a, b = pair
    else:
        a, b = edge.get("a"), edge.get("b")
    return (a if _whole(a) else None), (b if _whole(b) else None)


def _whole(value):
    return isinstance(value, int) and not isinstance(value, bool)


OVERVIEW_COLOURS = "green covered, red not covered, grey not coverable"


def page(doc, figures, summary="", view_pictures=(), views_left_out=0, heat_legend=(), heat_rule="", rows=(),
         overview_colours=OVERVIEW_COLOURS):
    """index.html of a plan report.

    Parameters
    ----------
    doc : dict, the checked view-plan document
    figures : dict of name -> file name of the figures present: overview, map, heatmap, progression,
        registration, gaussian_image
    summary : str, the plan's one-line summary ('21 views, at most 3 more than the optimum')
    view_pictures : list of (view id, file name), the pictures through the scanners
    views_left_out : int, views without a picture (beyond the cap)
    heat_legend : list of (label, linear RGBA) for the heat map
    heat_rule : str, what the heat map counts
    rows : list of (label, HTML text), more numbers (the report's own)
    overview_colours : str, what the overview's target colours say
    """
    t = doc["target"]
    name = escape(t["name"])
    parts = [f"<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n"
             f"<title>Scan plan: {name}</title>\n<style>{STYLE}</style>\n</head>\n<body>\n",
             f"<h1>Scan plan: {name}</h1>\n<p class=\"meta\">{escape(str(doc['generator'].get('name', '')))} "
             f"{escape(str(doc['generator'].get('version', '')))}, planned {escape(str(doc.get('created', '')))}"
             f"{', source ' + escape(str(t.get('source'))) if t.get('source') else ''}</p>\n",
             "<h2>Numbers</h2>\n<table>\n", _rows(numbers(doc, summary) + list(rows)), "</table>\n"]
    enclosure_note = ("cut below the ceiling, " if "cut" in figures else "")
    if "overview" in figures:
        parts.append("<h2>Overview</h2>\n")
        parts.append(_figure(figures["overview"], f"The target ({enclosure_note}{escape(overview_colours)}); the scanners as blue markers numbered "
                             "in acquisition order (their names are Scan_NNN), their frustums or stands, the "
                             "registration graph in grey" + ("; the tour in orange" if doc.get("tour") else "") + ".",
                             "overview of the plan"))
    if "map" in figures:
        parts.append("<h2>Map</h2>\n")
        parts.append(_figure(figures["map"], "Seen from above (orthographic, " + enclosure_note + "north up is +y): "
                             "the stations numbered in acquisition order" + (", the tour" if doc.get("tour") else "")
                             + " and a scale bar.", "top-down map of the stations"))
    if "heatmap" in figures:
        parts.append("<h2>Coverage heat map</h2>\n")
        parts.append(_figure(figures["heatmap"], escape(heat_rule) + "<br>" + legend(heat_legend),
                             "coverage heat map"))
    if "progression" in figures:
        parts.append("<h2>Progression</h2>\n")
        verified = isinstance(doc.get("verification"), dict) and doc["verification"].get("progression")
        parts.append(_figure(figures["progression"], "The area covered after each view in acquisition order, as "
                             "the plan estimates it" + (" and as the simulated scans of the fine model verify it"
                                                        if verified else "") + " (Scott et al., Figure 7).",
                             "coverage progression"))
    if "registration" in figures:
        parts.append("<h2>Registration graph</h2>\n")
        icp = registration_table(doc.get("verification"))
        parts.append(_figure(figures["registration"], "A node per view (seen " + (
            "from above" if figures.get("graph_top_down") else "on the plane of the views' two widest principal "
            "axes") + "), a link per pair that registers, its width the overlap sigma"
            + ("; green: the simulated scans' registration converged, orange: it converged leaving a motion "
               "unconstrained, red: it did not" if icp else "") + ".",
            "registration graph"))
        if icp:
            parts.append("<p>Registration of the simulated scans (ICP):</p>\n" + icp)
    if "gaussian_image" in figures:
        parts.append("<h2>Extended Gaussian image</h2>\n")
        parts.append(_figure(figures["gaussian_image"], "The target's area by the direction of its surface normals "
                             "(equal-area projection, darker: more area), and each view's axis towards the scanner "
                             "(Scott et al., Figure 11): a view sees the surfaces whose normals lie near its dot.",
                             "extended Gaussian image"))
    checked = verification_rows(doc.get("verification"))
    if checked:
        parts += ["<h2>Verification</h2>\n<table>\n", _rows(checked), "</table>\n"]
        regions = (doc["verification"].get("uncovered") or {}).get("regions") or []
        if regions:
            parts.append("<table><tr><th>region</th><th>faces</th><th>area</th><th>centroid</th></tr>\n")
            for i, r in enumerate(regions[:10]):
                if isinstance(r, dict):
                    centroid = ", ".join(_num(c) for c in r.get("centroid", []) if _float(c))
                    parts.append(f"<tr><td class=\"n\">{i + 1}</td><td class=\"n\">{r.get('faces', '-')}</td>"
                                 f"<td class=\"n\">{_num(r['area']) + ' m²' if _float(r.get('area')) else '-'}</td>"
                                 f"<td>({centroid})</td></tr>\n")
            parts.append("</table>\n" + (f"<p>The largest 10 of {len(regions)} regions.</p>\n"
                                         if len(regions) > 10 else ""))
    parts.append("<h2>Views</h2>\n<table><tr><th>view</th><th>position (m)</th><th>new samples</th>"
                 "<th>coverage after</th><th>registers with</th></tr>\n")
    previous = 0.0
    for v in doc["views"]:
        gain = v["coverage_after"] - previous
        previous = v["coverage_after"]
        parts.append(f"<tr><td>{escape(v.get('name') or str(v['id']))}{' (bridge)' if v.get('bridge') else ''}</td>"
                     f"<td>{', '.join(f'{c:.3f}' for c in v['position'])}</td><td class=\"n\">{v['new_points']}</td>"
                     f"<td class=\"n\">{_pct(v['coverage_after'])} (+{100 * gain:.1f})</td>"
                     f"<td>{escape(', '.join(str(k) for k in v['registers_with']))}</td></tr>\n")
    parts.append("</table>\n")
    if view_pictures:
        parts.append("<h2>Through each scanner</h2>\n<p>What each view sees from its position in its field of "
                     "view" + (" (a terrestrial scanner: 100° x 75° along its direction)" if doc["sensor"]["type"] == "tls"
                               else "") + ": bright green the surface it measures, pale green what other views measure, "
                     "red what none does.</p>\n")
        if views_left_out:
            parts.append(f"<p>Pictures of the first {len(view_pictures)} views; the other {views_left_out} are left "
                         "out.</p>\n")
        parts.append('<div class="views">\n')
        for view_id, file in view_pictures:
            parts.append(_figure(file, f"Scan_{view_id:03d}", f"the view through scanner {view_id}", cls="view"))
        parts.append("</div>\n")
    parts.append("</body>\n</html>\n")
    return "".join(parts)
