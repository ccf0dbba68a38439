"""The report's plots as SVG text, in plain Python (no numpy, no plotting library: Blender has none).

    progression_chart(estimated, verified)       coverage after each view (Scott et al.'s Figure 7)
    graph_drawing(points, edges, labels, ...)    the registration graph as nodes and links
    gaussian_image(grid, axes)                   the extended Gaussian image with the view axes (Figure 11)

Each returns a standalone SVG document (UTF-8 text, no external reference: fonts are the viewer's sans-serif).
"""

from __future__ import annotations

import math
from html import escape

FONT = "font-family=\"DejaVu Sans, Arial, sans-serif\""
ESTIMATED_COLOUR = "#1f4fd8"
VERIFIED_COLOUR = "#1a9e3a"
AXIS_COLOUR = "#444"
GRID_COLOUR = "#ddd"
NODE_COLOUR = "#0829f2"        # the pictures' marker blue (linear 0.02, 0.16, 0.95 as sRGB)
# An edge by its registration: none run, converged, converged leaving a motion unconstrained, failed.
EDGE_COLOURS = {None: "#777", True: "#1a9e3a", "weak": "#ff9900", False: "#d8231a"}
AXIS_DOT_COLOUR = "#ff7a00"
# The Gaussian image's ramp, from no area to the densest bin (sRGB).
RAMP = ((255, 255, 255), (198, 219, 239), (107, 174, 214), (33, 113, 181), (8, 48, 107))


def _f(x):
    """A coordinate as short text."""
    return f"{x:.2f}".rstrip("0").rstrip(".")


def document(width, height, body, title):
    """An SVG document of `width` x `height` pixels holding `body` (SVG elements) and a <title>."""
    return (f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" '
            f'viewBox="0 0 {width} {height}" {FONT} font-size="13">\n<title>{escape(title)}</title>\n'
            f'<rect width="{width}" height="{height}" fill="#fff"/>\n{body}</svg>\n')


def _text(x, y, text, anchor="middle", size=None, extra=""):
    s = f' font-size="{size}"' if size else ""
    return f'<text x="{_f(x)}" y="{_f(y)}" text-anchor="{anchor}"{s}{extra}>{escape(str(text))}</text>\n'


def nice_step(span, count=6):
    """A 1, 2 or 5 x 10^k step giving about `count` ticks over `span` (> 0)."""
    raw = span / max(count, 1)
    k = math.floor(math.log10(raw))
    return min((m * 10 ** k for m in (1, 2, 5, 10) if m * 10 ** k >= raw), default=10 ** (k + 1))


def progression_chart(estimated, verified=None, width=680, height=380):
    """Coverage (percent of the area) after each view: the plan's estimate and, when given, the verified one.

    Parameters
    ----------
    estimated : list of float, the fraction covered after views 1..n (the plan's coverage_after)
    verified : list of float or None, the same from the verification
    """
    left, right, top, bottom = 62, 20, 34, 52
    w, h = width - left - right, height - top - bottom
    n = max(len(estimated), 1)

    def x(i):
        return left + w * i / n

    def y(fraction):
        return top + h * (1 - fraction)

    body = []
    for pct in range(0, 101, 20):
        yy = y(pct / 100)
        body.append(f'<line x1="{left}" y1="{_f(yy)}" x2="{left + w}" y2="{_f(yy)}" stroke="{GRID_COLOUR}"/>\n')
        body.append(_text(left - 8, yy + 4, f"{pct} %", anchor="end"))
    step = max(1, nice_step(n, 10))
    for i in range(0, n + 1, int(step)):
        body.append(f'<line x1="{_f(x(i))}" y1="{top + h}" x2="{_f(x(i))}" y2="{top + h + 5}" stroke="{AXIS_COLOUR}"/>\n')
        body.append(_text(x(i), top + h + 19, i))
    body.append(f'<rect x="{left}" y="{top}" width="{w}" height="{h}" fill="none" stroke="{AXIS_COLOUR}"/>\n')
    body.append(_text(left + w / 2, height - 10, "views scanned"))
    body.append(_text(16, top + h / 2, "area covered", extra=f' transform="rotate(-90 16 {_f(top + h / 2)})"'))
    series = [("estimated (plan)", ESTIMATED_COLOUR, estimated, "")]
    if verified:
        series.append(("verified (simulated scans)", VERIFIED_COLOUR, verified, ' stroke-dasharray="6 3"'))
    for k, (label, colour, values, dash) in enumerate(series):
        pts = [(x(0), y(0.0))] + [(x(i + 1), y(min(max(v, 0.0), 1.0))) for i, v in enumerate(values)]
        body.append(f'<polyline points="{" ".join(f"{_f(a)},{_f(b)}" for a, b in pts)}" fill="none" '
                    f'stroke="{colour}" stroke-width="2"{dash}/>\n')
        body += [f'<circle cx="{_f(a)}" cy="{_f(b)}" r="2.6" fill="{colour}"/>\n' for a, b in pts[1:]]
        lx = left + 10 + 230 * k
        body.append(f'<line x1="{lx}" y1="{top - 14}" x2="{lx + 24}" y2="{top - 14}" stroke="{colour}" '
                    f'stroke-width="2"{dash}/>\n')
        body.append(_text(lx + 30, top - 10, label, anchor="start"))
    return document(width, height, "".join(body), "Coverage after each view")


def graph_drawing(points, edges, labels, connected=None, width=680, height=520, caption=""):
    """The registration graph: a numbered node per view at `points` (k, 2) and a link per edge.

    Parameters
    ----------
    points : list of (x, y), the views' layout (metres; the drawing keeps their proportions)
    edges : list of (a, b, sigma, registered): registered True (converged), "weak" (converged, a motion left
        unconstrained), False (failed) after a registration, None without one
    labels : list of str, a node's text
    connected : bool or None, shown in the title
    """
    margin = 30
    if points:
        xs, ys = [p[0] for p in points], [p[1] for p in points]
        x0, x1, y0, y1 = min(xs), max(xs), min(ys), max(ys)
    else:
        x0 = x1 = y0 = y1 = 0.0
    span = max(x1 - x0, y1 - y0, 1e-9)
    scale = min((width - 2 * margin) / max(x1 - x0, span * 1e-3), (height - 2 * margin - 24) / max(y1 - y0, span * 1e-3))
    ox = (width - scale * (x1 - x0)) / 2
    oy = 24 + (height - 24 - scale * (y1 - y0)) / 2
    spots = _spread([(ox + scale * (p[0] - x0), oy + scale * (y1 - p[1])) for p in points], 11.0)
    body = []
    for a, b, sigma, converged in edges:
        (xa, ya), (xb, yb) = spots[a], spots[b]
        width_px = 0.8 + 4.0 * min(max(float(sigma), 0.0), 1.0)
        body.append(f'<line x1="{_f(xa)}" y1="{_f(ya)}" x2="{_f(xb)}" y2="{_f(yb)}" '
                    f'stroke="{EDGE_COLOURS[converged]}" stroke-width="{_f(width_px)}" stroke-opacity="0.8">'
                    f'<title>{escape(f"{labels[a]} - {labels[b]}: sigma {float(sigma):.3f}")}</title></line>\n')
    for (cx, cy), label in zip(spots, labels):
        body.append(f'<circle cx="{_f(cx)}" cy="{_f(cy)}" r="9" fill="{NODE_COLOUR}" stroke="#000"/>\n')
        body.append(_text(cx, cy + 4, label, size=10, extra=' fill="#fff"'))
    state = "" if connected is None else ("connected" if connected else "NOT connected")
    title = "Registration graph" + (f" ({state})" if state else "")
    body.append(_text(width / 2, 16, title + (f": {caption}" if caption else ""), size=13))
    return document(width, height, "".join(body), title)


def _spread(spots, radius):
    """Spots (list of (x, y) pixels) closer than 2 `radius` to an earlier one (a sensor's rolls at one position)
    moved onto a circle of `radius` around it, so that each node shows."""
    out, groups = list(spots), []
    for i, (x, y) in enumerate(spots):
        group = next((g for g in groups if math.dist(spots[g[0]], (x, y)) < 2 * radius), None)
        if group is None:
            groups.append([i])
        else:
            group.append(i)
    for g in groups:
        if len(g) > 1:
            cx, cy = spots[g[0]]
            r = radius * max(1.0, len(g) / 3)
            for k, i in enumerate(g):
                angle = 2 * math.pi * k / len(g)
                out[i] = (cx + r * math.cos(angle), cy + r * math.sin(angle))
    return out


def _ramp(t):
    """sRGB hex of the ramp at t in [0, 1]."""
    t = min(max(t, 0.0), 1.0) * (len(RAMP) - 1)
    i = min(int(t), len(RAMP) - 2)
    f = t - i
    return "#" + "".join(f"{round(a + f * (b - a)):02x}" for a, b in zip(RAMP[i], RAMP[i + 1]))


def gaussian_image(grid, axes, width=760, height=330):
    """The extended Gaussian image in the Lambert cylindrical equal-area projection, and the view axes.

    Parameters
    ----------
    grid : list of rows (top row z = +1) of area per solid angle, column 0 at azimuth -180 degrees
    axes : list of (azimuth radians, z, label): each view's axis (towards the scanner: -direction)
    """
    left, right, top, bottom = 70, 24, 28, 54
    w, h = width - left - right, height - top - bottom
    rows, cols = len(grid), len(grid[0]) if grid else 0
    peak = max((v for row in grid for v in row), default=0.0) or 1.0
    body = []
    cw, ch = w / max(cols, 1), h / max(rows, 1)
    for r, row in enumerate(grid):
        for c, v in enumerate(row):
            if v > 0:
                # Square root: a few dominant planes (a room's floor) would leave the rest white.
                body.append(f'<rect x="{_f(left + c * cw)}" y="{_f(top + r * ch)}" width="{_f(cw + 0.3)}" '
                            f'height="{_f(ch + 0.3)}" fill="{_ramp(math.sqrt(v / peak))}"/>\n')
    for deg in range(-180, 181, 60):
        xx = left + w * (deg + 180) / 360
        body.append(f'<line x1="{_f(xx)}" y1="{top}" x2="{_f(xx)}" y2="{top + h}" stroke="{GRID_COLOUR}"/>\n')
        body.append(_text(xx, top + h + 17, f"{deg}°"))
    for deg in (-90, -60, -30, 0, 30, 60, 90):
        yy = top + h * (1 - math.sin(math.radians(deg))) / 2
        body.append(f'<line x1="{left}" y1="{_f(yy)}" x2="{left + w}" y2="{_f(yy)}" stroke="{GRID_COLOUR}"/>\n')
        body.append(_text(left - 6, yy + 4, f"{deg}°", anchor="end"))
    body.append(f'<rect x="{left}" y="{top}" width="{w}" height="{h}" fill="none" stroke="{AXIS_COLOUR}"/>\n')
    for azimuth, z, label in axes:
        cx, cy = left + w * (azimuth + math.pi) / (2 * math.pi), top + h * (1 - z) / 2
        body.append(f'<circle cx="{_f(cx)}" cy="{_f(cy)}" r="4.5" fill="{AXIS_DOT_COLOUR}" stroke="#000">'
                    f'<title>{escape(str(label))}</title></circle>\n')
        body.append(_text(cx + 6, cy - 5, label, anchor="start", size=10))
    body.append(_text(left + w / 2, height - 12, "azimuth of the normal (equal-area: height is the sine of the "
                                                 "elevation)"))
    body.append(_text(14, top + h / 2, "elevation", extra=f' transform="rotate(-90 14 {_f(top + h / 2)})"'))
    body.append(_text(left + w / 2, 17, "Surface area by normal direction; dots: the view axes (towards the scanner)"))
    return document(width, height, "".join(body), "Extended Gaussian image")
