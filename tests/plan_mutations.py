"""Valid view-plan documents and mutations of them, for the property tests of both tiers and
benchmarks/fuzz_plan_files.py: the same generator, driven by Hypothesis in the tests and by a seeded
`random.Random` in the benchmark.

    case = make_case(RandomSource(random.Random(seed)), bases=[a_real_plan])
    case.data      # the bytes of a plan file (mutated or not)
    case.doc       # the document it holds, or None when the mutation was of the file itself
    case.kinds     # what was done to it: ["valid"] or mutation names

It shares no code with core/: what is valid is decided by the reader under test, not here.
"""

from __future__ import annotations

import copy
import json
import math
from dataclasses import dataclass, field


class RandomSource:
    """The generator's choices from a seeded random.Random (the benchmark)."""

    def __init__(self, rnd):
        self.rnd = rnd

    def integer(self, lo, hi):
        return self.rnd.randint(lo, hi)

    def real(self, lo, hi):
        return self.rnd.uniform(lo, hi)

    def choice(self, options):
        return options[self.rnd.randrange(len(options))]

    def chance(self, p):
        return self.rnd.random() < p


class HypothesisSource:
    """The same choices drawn from Hypothesis's `data` (tests; shrinks towards fewer and smaller mutations)."""

    def __init__(self, data):
        from hypothesis import strategies as st
        self.data, self.st = data, st

    def integer(self, lo, hi):
        return self.data.draw(self.st.integers(lo, hi))

    def real(self, lo, hi):
        return self.data.draw(self.st.floats(lo, hi, allow_nan=False, allow_infinity=False))

    def choice(self, options):
        return options[self.data.draw(self.st.integers(0, len(options) - 1))]

    def chance(self, p):
        return self.data.draw(self.st.integers(0, 999)) >= round(1000 * (1 - p))


@dataclass
class Case:
    data: bytes
    doc: dict | None
    kinds: list = field(default_factory=list)


# ---------------------------------------------------------------------------------------------------------------
# Valid plans

def _unit(src):
    while True:
        v = [src.real(-1, 1) for _ in range(3)]
        n = math.sqrt(sum(c * c for c in v))
        if n > 0.1:
            return [c / n for c in v]


def _perpendicular(src, a):
    while True:
        v = _unit(src)
        d = sum(x * y for x, y in zip(v, a))
        u = [x - d * y for x, y in zip(v, a)]
        n = math.sqrt(sum(c * c for c in u))
        if n > 0.1:
            return [c / n for c in u]


def _sensor(src):
    kind = src.choice(["triangulation", "tls", "camera"])
    lo = src.real(0, 5)
    hi = lo + src.real(0.01, 50)
    s = {"type": kind, "range": [lo, hi], "max_incidence": src.real(1, 90), "angular_step": src.real(1e-5, 1e-2),
         "min_density": src.choice([None, 0.0, src.real(0, 1000)]), "frustum_margin": src.real(0, 0.9),
         "preset": src.choice([None, "desktop-triangulation", "my scanner"])}
    if kind == "tls":
        s["vertical_fov"] = [src.real(0, 89), src.real(0, 89)]
    else:
        s["fov"] = [src.real(1, 179), src.real(1, 179)]
    if kind == "triangulation":
        s["baseline"] = src.real(0, 0.5)
    if src.chance(0.8):
        s["standoff"] = src.real(lo, hi)
    return s


def synthetic_plan(src, max_views=6):
    """A valid plan made up from scratch: every block, most optional keys, 0..max_views views."""
    k = src.integer(0, max_views)
    n_candidates = src.integer(max(k, 1), 5000)
    edges = [[a, b, src.real(0, 1)] for b in range(k) for a in range(b) if src.chance(0.4)]
    views, after = [], 0.0
    for i in range(k):
        a = _unit(src)
        after = min(1.0, after + src.real(0, 0.4))
        view = {"id": i, "name": f"Scan_{i:03d}", "candidate": src.integer(0, n_candidates - 1),
                "position": [src.real(-20, 20) for _ in range(3)], "direction": a, "up": _perpendicular(src, a),
                "new_points": src.integer(0, 1000), "coverage_after": after,
                "registers_with": [e[0] for e in edges if e[1] == i]}
        if src.chance(0.7):
            view["bridge"] = src.chance(0.2)
            view["cost"] = src.real(0, 10)
        views.append(view)
    lo = [src.real(-5, 5) for _ in range(3)]
    points = src.integer(0, 100000)
    coverable = src.integer(0, points)
    doc = {
        "format": "scan-planner/view-plan", "version": 1,
        "generator": {"name": "scan_planner", "version": "0.1.0", "blender": src.choice([None, "5.0.1"])},
        "created": "2025-01-31T12:00:00Z", "units": "m",
        "target": {"name": src.choice(["Suzanne", "target", "Büste", "no such object"]),
                   "source": src.choice(["", "builtin:suzanne", None]), "faces": src.integer(0, 10 ** 6),
                   "area": src.real(0, 100), "bbox_min": lo, "bbox_max": [c + src.real(0, 10) for c in lo],
                   "scale": src.real(0.001, 100), "degenerate_faces_dropped": src.integer(0, 10)},
        "sensor": _sensor(src),
        "sampling": {"count": points, "seed": src.integer(0, 2 ** 40), "method": "farthest-point"},
        "candidates": {"count": n_candidates, "method": src.choice(["normal-offset", "view-sphere", "tripod-grid"]),
                       "standoff": src.real(0, 10), "layout": src.choice(["", "around", "inside"])},
        "solver": {"method": src.choice(["greedy", "registration-greedy", "best", "exact"]),
                   "registration_threshold": src.real(0, 1), "target_coverage": src.choice([1.0, src.real(0.01, 1)]),
                   "normalizer": src.integer(0, 5000), "seconds": src.real(0, 100), "optimal": src.chance(0.3),
                   "lower_bound": src.choice([None, src.real(0, 50)]), "cost": src.real(0, 100),
                   "time_limit": src.real(0.1, 100),
                   "view_cost": {"mode": src.choice(["unit", "distance", "given"]), "cost_per_metre": src.real(0, 5),
                                 "home": src.choice([None, [src.real(-5, 5) for _ in range(3)]])},
                   "target_met": src.chance(0.7), "message": ""},
        "views": views,
        "registration": {"threshold": src.real(0, 1), "edges": edges, "connected": src.chance(0.5)},
        "coverage": {"points": points, "points_coverable": coverable, "points_covered": src.integer(0, coverable),
                     "area_fraction_coverable": src.real(0, 1), "area_fraction_covered": src.real(0, 1)},
        "timing": {key: src.real(0, 100) for key in ("total", "sampling", "candidates", "measurability", "covering")},
    }
    if src.chance(0.6):
        doc["diagnostics"] = {"backend": src.choice(["bvh", "embree", "numpy"]),
                              "measurability": {"rays_cast": src.integer(0, 10 ** 9),
                                                "pairs_measurable": src.integer(0, 10 ** 9), "seconds": 0.5},
                              "registration_graph": {"components": src.integer(0, 10)}}
    return doc


def first_views(doc, k):
    """`doc` cut to its first k views (edges and registers_with follow)."""
    doc["views"] = doc["views"][:k]
    doc["registration"]["edges"] = [e for e in doc["registration"]["edges"] if e[1] < k]
    return doc


def valid_plan(src, bases=()):
    """A real plan from `bases` (often cut short, so that Blender builds it quickly) or a synthetic one."""
    if bases and src.chance(0.4):
        doc = copy.deepcopy(src.choice(list(bases)))
        if doc["views"] and src.chance(0.7):
            first_views(doc, src.integer(0, min(8, len(doc["views"]))))
        return doc
    return synthetic_plan(src)


# ---------------------------------------------------------------------------------------------------------------
# Mutations

OTHER_VALUES = [None, True, False, 0, -1, 1, 2.5, -1e300, 10 ** 20, "", "x", "1", [], [0], [1, 2, 3], [[0, 1, 0.5]],
                {}, {"a": 1}]
NONFINITE = [float("nan"), float("inf"), float("-inf")]
EDGE_VALUES = [0, -0.0, 1, -1, 1 + 1e-9, -1e-9, 89.999, 90, 90.001, 179.9, 180, 360, 400, 2 ** 31 - 1, 2 ** 31,
               2 ** 63, 1e9, 1e10, 1e308, 1e-320, 10 ** 400]


def _places(value, path=()):
    """Every (container, key, path) inside `value`, depth first."""
    out, stack = [], [(value, path)]
    while stack:
        obj, p = stack.pop()
        items = obj.items() if isinstance(obj, dict) else enumerate(obj) if isinstance(obj, list) else ()
        for key, item in items:
            out.append((obj, key, p + (key,)))
            if isinstance(item, (dict, list)) and len(p) < 8:
                stack.append((item, p + (key,)))
    return out


def _place(src, doc, want=None):
    """A random place in the document: first a block, then a place inside it (so small blocks get their share)."""
    blocks = [k for k in doc if isinstance(doc.get(k), (dict, list))]
    for _ in range(4):
        root = src.choice(blocks) if blocks and src.chance(0.95) else None
        places = _places(doc[root], (root,)) if root is not None else [(doc, k, (k,)) for k in doc]
        if root is not None:
            places.append((doc, root, (root,)))
        if want is not None:
            places = [p for p in places if want(p[0][p[1]])]
        if places:
            return src.choice(places)
    return None


def _is_number(v):
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _block(doc, key):
    value = doc.get(key)
    return value if isinstance(value, dict) else {}


def m_type(src, doc):
    place = _place(src, doc)
    if place:
        obj, key, _ = place
        obj[key] = copy.deepcopy(src.choice([v for v in OTHER_VALUES if type(v) is not type(obj[key])]))


def m_value(src, doc):
    place = _place(src, doc, _is_number)
    if place:
        obj, key, _ = place
        v = obj[key]
        edge = src.choice(EDGE_VALUES)
        obj[key] = src.choice([-v, 0, v * 1e6, v * 1e-6, v + 1, v - 1, edge, -edge])


def m_nonfinite(src, doc):
    place = _place(src, doc, _is_number)
    if place:
        obj, key, _ = place
        obj[key] = src.choice(NONFINITE)


def m_drop(src, doc):
    place = _place(src, doc)
    if place:
        obj, key, _ = place
        del obj[key]


def m_index(src, doc):
    """An index out of range (or just inside it): edge endpoints, candidates, registers_with, view ids."""
    views, edges = doc.get("views"), _block(doc, "registration").get("edges")
    k = len(views) if isinstance(views, list) else 0
    n = _block(doc, "candidates").get("count", 0)
    n = n if _is_number(n) else 0
    bad = [-1, k, k + 1, 10 ** 6, 2 ** 31, 999, max(0, k - 1), n, max(0, n - 1), n + 1]
    where = src.choice(["edge", "candidate", "registers_with", "id"])
    if where == "edge" and isinstance(edges, list):
        if not edges or src.chance(0.3):
            edges.append([src.integer(0, 3), src.integer(0, 3), 0.5])
        edge = src.choice(edges)
        if isinstance(edge, list) and len(edge) >= 2:
            edge[src.integer(0, 1)] = src.choice(bad)
    elif k and isinstance(views[0], dict):
        view = src.choice(views)
        if not isinstance(view, dict):
            return
        if where == "candidate":
            view["candidate"] = src.choice(bad)
        elif where == "id":
            view["id"] = src.choice(bad)
        else:
            view.setdefault("registers_with", [])
            if isinstance(view["registers_with"], list):
                view["registers_with"].append(src.choice(bad))


def m_vector(src, doc):
    """direction / up zero, parallel, not unit, almost parallel, tiny."""
    views = doc.get("views")
    if not (isinstance(views, list) and views and isinstance(views[0], dict)):
        return
    view = src.choice(views)
    if not isinstance(view, dict):
        return
    a = view.get("direction") if isinstance(view.get("direction"), list) else [0.0, 0.0, 1.0]
    what = src.choice(["zero", "parallel", "antiparallel", "scaled", "tiny", "almost", "short", "long"])
    key = src.choice(["direction", "up"])
    if what == "zero":
        view[key] = [0, 0, 0]
    elif what in ("parallel", "antiparallel"):
        view["up"] = [(c if what == "parallel" else -c) for c in a]
    elif what == "scaled":
        old = view[key] if isinstance(view.get(key), list) else a
        view[key] = [c * src.choice([2, 1e-3, 1.0005, 1e6]) if _is_number(c) else c for c in old]
    elif what == "tiny":
        view[key] = [1e-300, 0, 0]
    elif what == "almost" and len(a) == 3 and all(_is_number(c) for c in a):
        e = src.choice([1e-9, 1e-5, 1e-3, 1e-2])
        u = [a[0] + e, a[1], a[2]]
        n = math.sqrt(sum(c * c for c in u)) or 1
        view["up"] = [c / n for c in u]
    elif what == "short":
        view[key] = [1.0, 0.0]
    else:
        view[key] = [1.0, 0.0, 0.0, 0.0]


def m_huge(src, doc):
    """A huge array: in place of a small one, as edges, as registers_with, as an unknown key, or many views."""
    size = src.choice([1000, 20000, 100000])
    what = src.choice(["list", "edges", "registers_with", "unknown", "views"])
    views = doc.get("views") if isinstance(doc.get("views"), list) else []
    if what == "list":
        place = _place(src, doc, lambda v: isinstance(v, list))
        if place:
            obj, key, _ = place
            item = obj[key][0] if obj[key] else 0
            obj[key] = [copy.deepcopy(item) for _ in range(min(size, 2000))] if isinstance(item, (dict, list)) \
                else [item] * size
    elif what == "edges" and isinstance(doc.get("registration"), dict):
        doc["registration"]["edges"] = [[0, 1, 0.5]] * size
    elif what == "registers_with" and views and isinstance(views[-1], dict):
        views[-1]["registers_with"] = list(range(size))
    elif what == "unknown":
        doc["huge_" + str(size)] = [src.real(-1, 1)] * size
    elif views and isinstance(views[0], dict):
        # many views, valid ones: ids renumbered, a few hundred so that Blender builds them in a second or so
        count = src.choice([50, 300])
        many = [dict(copy.deepcopy(views[i % len(views)]), id=i, name=f"Scan_{i:03d}", registers_with=[])
                for i in range(count)]
        doc["views"] = many


def m_sensor(src, doc):
    s = doc.get("sensor")
    if not isinstance(s, dict):
        return
    what = src.choice(["fov400", "inverted", "vertical", "switch", "standoff", "incidence", "margin", "baseline",
                       "negative", "range3"])
    if what == "fov400":
        s["fov"] = [400, 20] if src.chance(0.5) else [30, 400]
    elif what == "inverted" and isinstance(s.get("range"), list) and len(s["range"]) == 2:
        s["range"] = list(reversed(s["range"]))
    elif what == "vertical":
        s["vertical_fov"] = src.choice([[100, 80], [90, 90], [-1, 10], [0, 180], [179, 0.5]])
    elif what == "switch":
        s["type"] = src.choice(["triangulation", "tls", "camera", "lidar", "TLS"])
    elif what == "standoff":
        s["standoff"] = src.choice([-1, 0, 1e6, None])
    elif what == "incidence":
        s["max_incidence"] = src.choice([0, 90, 91, -5, 1e-9])
    elif what == "margin":
        s["frustum_margin"] = src.choice([1, 0.999, -0.1, 0])
    elif what == "baseline":
        s["baseline"] = src.choice([None, -0.1, 0, 1e9])
    elif what == "negative":
        s["range"] = [-1, 2]
    else:
        s["range"] = [0.1, 0.2, 0.3]


def m_header(src, doc):
    what = src.choice(["version", "format", "units"])
    if what == "version":
        doc["version"] = src.choice([2, 0, -1, 1.0, 1.5, "1", None, True, 10 ** 30])
    elif what == "format":
        doc["format"] = src.choice(["scan-planner/view-plan ", "something/else", None, 1])
    else:
        doc["units"] = src.choice(["mm", "M", None, 1])


def m_unknown(src, doc):
    """Unknown keys, allowed and ignored: anywhere in an object, with ordinary or deep content."""
    place = _place(src, doc, lambda v: isinstance(v, dict))
    obj = place[0][place[1]] if place else doc
    content = src.choice([1, "text", None, [1, 2], {"x": {"y": [1.5]}}, "deep"])
    if content == "deep":
        depth = src.choice([10, 40, 63, 64, 100, 400])
        content = []
        for _ in range(depth):
            content = [content]
    obj["from_the_future_" + str(src.integer(0, 9))] = content


def m_integral_float(src, doc):
    """A whole number written as 3.0 (JSON Schema counts it an integer)."""
    place = _place(src, doc, lambda v: isinstance(v, int) and not isinstance(v, bool))
    if place:
        obj, key, _ = place
        obj[key] = float(obj[key])


def m_text(src, doc):
    place = _place(src, doc, lambda v: isinstance(v, str))
    if place:
        obj, key, _ = place
        obj[key] = src.choice(["\ud800", "a\x00b", "x" * 100000, "Büste ☃", "\n", "Scan_000"])


def m_order(src, doc):
    """Edges swapped, duplicated, a view to itself; views shuffled."""
    edges = _block(doc, "registration").get("edges")
    views = doc.get("views")
    what = src.choice(["swap", "duplicate", "self", "shuffle"])
    if what == "shuffle" and isinstance(views, list) and len(views) > 1:
        i = src.integer(1, len(views) - 1)
        views[0], views[i] = views[i], views[0]
    elif isinstance(edges, list):
        if not edges:
            edges.append([0, 1, 0.5])
        e = src.integer(0, len(edges) - 1)
        edge = edges[e]
        if not (isinstance(edge, list) and len(edge) == 3):
            return
        if what == "swap":
            edges[e] = [edge[1], edge[0], edge[2]]
        elif what == "duplicate":
            edges.append(list(edge))
        else:
            edges[e] = [edge[0], edge[0], edge[2]]


MUTATIONS = {f.__name__[2:]: f for f in (m_type, m_value, m_nonfinite, m_drop, m_index, m_vector, m_huge, m_sensor,
                                          m_header, m_unknown, m_integral_float, m_text, m_order)}


def file_mutation(src, data: bytes):
    """The file itself: cut short, not UTF-8, a byte-order mark, empty, not an object, nested, huge numbers."""
    what = src.choice(["truncate", "latin1", "bom", "empty", "list", "nested", "digits", "garbage", "nul"])
    if what == "truncate":
        return data[:src.integer(0, max(0, len(data) - 1))], what
    if what == "latin1":
        return data.replace(b'"m"', b'"\xb5m"', 1) + b"\xff", what
    if what == "bom":
        return b"\xef\xbb\xbf" + data, what
    if what == "empty":
        return b"", what
    if what == "list":
        return b"[" + data + b"]", what
    if what == "nested":
        depth = src.choice([100, 10000, 100000])
        return data.rstrip()[:-1] + b', "deep": ' + b"[" * depth + b"]" * depth + b"}\n", what
    if what == "digits":
        return data.replace(b'"version": 1', b'"version": 1' + b"0" * src.choice([40, 5000]), 1), what
    if what == "garbage":
        return bytes(src.integer(0, 255) for _ in range(src.integer(1, 64))), what
    return data.replace(b'"units": "m"', b'"units": "m\x00"', 1), what


def encode(doc) -> bytes:
    """A document as a file: NaN and infinities as Python writes them, non-ASCII escaped (surrogates too)."""
    return json.dumps(doc, allow_nan=True).encode("ascii")


def make_case(src, bases=(), mutate=None):
    """A valid plan, mutated `1..3` times (or not at all, about one case in five)."""
    doc = valid_plan(src, bases)
    kinds = []
    if mutate is None:
        mutate = src.chance(0.8)
    if mutate:
        names = list(MUTATIONS)
        for _ in range(src.integer(1, 3)):
            name = src.choice(names)
            MUTATIONS[name](src, doc)
            kinds.append(name)
    data = encode(doc)
    if mutate and src.chance(0.08):
        data, what = file_mutation(src, data)
        return Case(data, None, kinds + ["file-" + what])
    return Case(data, doc, kinds or ["valid"])


def strict_json(doc) -> bool:
    """Whether `doc` is JSON as RFC 8259 has it (no NaN or infinity, Unicode text): what a schema can judge."""
    try:
        json.dumps(doc, allow_nan=False, ensure_ascii=False).encode("utf-8")
        return True
    except (ValueError, UnicodeEncodeError, RecursionError):
        return False
