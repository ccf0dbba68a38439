"""Pictures of a plan (addon/render.py) as a user checks them: `plan --render` shows every scanner as a numbered
marker (an enclosure from above with its ceiling cut away), `plan --map` is a top-down map whose stations lie
at the pixels its own georeference gives, with the cut section, a scale bar of the length it says, and no
`EGL Error` reaches the terminal; a picture leaves the scene as it was."""

import json
import math
import os
import struct

import bpy
import numpy as np
import pytest
from conftest import module, run_cli
from test_tls_building import box, write_zup_obj

ROOM = ((0.0, 0.0, 0.0), (8.0, 5.0, 2.6))
TABLE = ((2.0, 1.5, 0.0), (3.5, 2.3, 0.75))         # below the cut: seen from above
SHELF = ((6.8, 2.0, 0.0), (7.3, 4.0, 2.0))          # taller than the cut: its section is drawn
MARKER_SRGB = np.array([39, 111, 249])              # render.MARKER_COLOUR (0.02, 0.16, 0.95) as sRGB


def read_png(path):
    """The PNG's pixels as (h, w, 3) uint8, the top row first (read by Blender, as a user's viewer would)."""
    img = bpy.data.images.load(str(path))
    try:
        w, h = img.size
        px = np.empty(w * h * img.channels, dtype=np.float32)
        img.pixels.foreach_get(px)
    finally:
        bpy.data.images.remove(img)
    return np.round(px.reshape(h, w, -1)[::-1, :, :3] * 255).astype(np.int64)


def png_texts(path):
    """The PNG's tEXt chunks {keyword: text}, read chunk by chunk."""
    with open(path, "rb") as fh:
        data = fh.read()
    assert data[:8] == b"\x89PNG\r\n\x1a\n", f"{path} is not a PNG"
    pos, texts = 8, {}
    while pos < len(data):
        (n,), kind = struct.unpack(">I", data[pos:pos + 4]), data[pos + 4:pos + 8]
        if kind == b"tEXt":
            key, value = data[pos + 8:pos + 8 + n].split(b"\0", 1)
            texts[key.decode("latin-1")] = value.decode("latin-1")
        pos += 12 + n
    return texts


def note(path):
    return json.loads(png_texts(path)["Note"])


def project(camera, points):
    """Pixel (column, row) of world `points` (k, 3) in a perspective picture whose Note gives its camera."""
    m = np.array(camera["matrix_world"])
    w, h = camera["size"]
    local = (np.c_[points, np.ones(len(points))] @ np.linalg.inv(m).T)[:, :3]
    tan_x = math.tan(camera["angle_x"] / 2)
    tan_y = tan_x * h / w
    x, y = local[:, 0] / -local[:, 2] / tan_x, local[:, 1] / -local[:, 2] / tan_y
    return np.c_[(x + 1) / 2 * w, (1 - y) / 2 * h]


def map_pixel(georef, xy):
    """Pixel (column, row) of world x, y in a map by its own georeference."""
    s = georef["metres_per_pixel"]
    x0, y1 = georef["top_left"]
    return np.c_[(np.asarray(xy)[:, 0] - x0) / s, (y1 - np.asarray(xy)[:, 1]) / s]


def is_marker_blue(px):
    """(..., 3) bool: the markers' blue as Workbench's studio light shades it (blue well above red and green;
    no coverage colour, grey, white, black or the tour's orange is)."""
    r, g, b = px[..., 0], px[..., 1], px[..., 2]
    return (b > 100) & (b > r + 60) & (b > g + 40)


def marker_near(image, col_row, reach=3):
    c, r = (int(round(v)) for v in col_row)
    window = image[max(r - reach, 0):r + reach + 1, max(c - reach, 0):c + reach + 1]
    return bool(is_marker_blue(window).any())


def no_egl(proc):
    assert "EGL" not in proc.stderr, proc.stderr
    assert "Saved:" not in proc.stdout          # the render's line naming the hidden temporary file


def stations_seen(d, doc):
    """(camera note, image, (k,) bool): the overview's camera, its pixels, and whether each view's station
    has a marker where the camera projects it."""
    camera = note(d / "overview.png")
    image = read_png(d / "overview.png")
    stations = np.array([v["position"] for v in doc["views"]])
    return camera, image, np.array([marker_near(image, p) for p in project(camera, stations)])


@pytest.fixture(scope="module")
def room(tmp_path_factory):
    """A furnished room planned with a tls: its plan, overview and map."""
    d = tmp_path_factory.mktemp("room")
    parts = [box(*ROOM, inward=True), box(*TABLE), box(*SHELF)]
    v = np.vstack([p[0] for p in parts])
    f = np.vstack([p[1] + 8 * k for k, p in enumerate(parts)])
    write_zup_obj(d / "room.obj", v, f)
    proc = run_cli("plan", d / "room.obj", "--sensor", "tls", "--samples", "600", "--candidates", "100",
                   "--out", d / "plan.json", "--render", d / "overview.png", "--map", d / "map.png")
    return d, json.loads((d / "plan.json").read_text()), proc


def test_room_map_is_top_down_with_the_stations_at_their_pixels(room):
    d, doc, proc = room
    no_egl(proc)
    georef = note(d / "map.png")
    image = read_png(d / "map.png")
    assert georef["scan_planner_picture"] == "map" and image.shape[1::-1] == tuple(georef["size"])
    assert 0 < georef["cut_height"] < ROOM[1][2]
    stations = np.array([v["position"] for v in doc["views"]])
    assert len(stations) >= 2
    for (c, r), view in zip(map_pixel(georef, stations[:, :2]), doc["views"]):
        centre = image[int(r), int(c)]
        assert np.abs(centre - MARKER_SRGB).max() <= 8, (view["id"], centre)     # the flat map: the colour itself
    # Top-down and cut: the tall shelf's section is black along its side; the low table's top shows.
    (sc, sr), (tc, tr) = map_pixel(georef, [(SHELF[0][0], 3.0), (2.75, 1.9)])
    assert image[int(sr) - 2:int(sr) + 3, int(sc) - 2:int(sc) + 3].max(axis=2).min() < 40
    table_top = image[int(tr), int(tc)]
    assert table_top.max() < 250 and table_top.max() - table_top.min() > 40      # a coverage colour, not white
    (oc, orow), = map_pixel(georef, [(-0.3, 2.5)])                                  # outside the room: background
    assert (image[int(orow), int(oc)] >= 250).all()


def test_room_map_scale_bar_is_as_long_as_it_says(room):
    d, _, _ = room
    georef = note(d / "map.png")
    image = read_png(d / "map.png")
    (_, floor_row), = map_pixel(georef, [(0.0, ROOM[0][1])])
    strip = image[int(floor_row) + 10:].max(axis=2)               # below the room: the bar alone
    black, white = [], []
    for row in strip:
        # Runs of black pixels, and runs of white pixels between black ones (the bar's white half in its frame).
        edges = np.flatnonzero(np.diff(np.r_[0, (row < 40).astype(np.int8), 0]))
        black += list(edges[1::2] - edges[::2])
        white += list(edges[2::2] - edges[1:-1:2])
    bar = georef["scale_bar_m"]
    leading = bar / 10 ** math.floor(math.log10(bar))
    assert min(abs(leading - m) for m in (1, 2, 5)) < 1e-9, bar             # a round length
    px = bar / georef["metres_per_pixel"]
    assert max(black) == pytest.approx(px, abs=6)                         # the frame's edge: the whole bar
    assert max(white) == pytest.approx(px / 2, abs=3)                     # its white half


def test_room_overview_shows_every_station_from_above_through_the_cut_ceiling(room):
    d, doc, _ = room
    camera, image, seen = stations_seen(d, doc)
    assert camera["scan_planner_picture"] == "overview" and camera["cut_height"] < ROOM[1][2]
    assert np.array(camera["matrix_world"])[2, 2] > 0.5              # looking down: the camera's +Z points up
    assert seen.all(), seen


@pytest.fixture(scope="module")
def suzanne(tmp_path_factory):
    d = tmp_path_factory.mktemp("suzanne")
    proc = run_cli("plan", "--scale", "0.1", "--samples", "200", "--candidates", "100", "--out", d / "plan.json",
                   "--render", d / "overview.png")
    return d, json.loads((d / "plan.json").read_text()), proc


def test_render_shows_each_scanner_as_a_marker(suzanne):
    d, doc, proc = suzanne
    no_egl(proc)
    camera, image, seen = stations_seen(d, doc)
    # Around an object a scanner can stand behind it from the overview's side: nearly all show.
    assert seen.mean() >= 0.8, seen
    # The frustum outlines: the middle of the edges from a scanner to its frustum's corners, at the depth drawn.
    depth = camera["frustum_depth"]
    h, v = (math.tan(math.radians(x) / 2) for x in doc["sensor"]["fov"])
    outlined = []
    for view in doc["views"]:
        o, a, u = (np.array(view[k]) for k in ("position", "direction", "up"))
        r = np.cross(a, u)
        mids = [o + 0.5 * depth * (a + sx * h * r + sy * v * u) for sx in (-1, 1) for sy in (-1, 1)]
        outlined.append(sum(marker_near(image, p, reach=2) for p in project(camera, np.array(mids))) >= 2)
    assert np.mean(outlined) >= 0.8, outlined
    assert image.std() > 20                                          # not a blank picture


def test_render_and_map_leave_the_scene_as_it_was(ext, tmp_path, suzanne):
    _, doc, _ = suzanne
    render, scene = module(ext, "addon.render"), module(ext, "addon.scene")
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.mesh.primitive_monkey_add()
    ob = bpy.context.active_object
    ob.scale = (0.1, 0.1, 0.1)
    scene.build_plan(doc, [ob])
    sc = bpy.context.scene
    sc.render.engine, sc.render.resolution_x = "CYCLES", 333

    def state():
        return (sorted((o.name, o.hide_render) for o in bpy.data.objects), sorted(bpy.data.meshes.keys()),
                sorted(bpy.data.collections.keys()), sorted(bpy.data.cameras.keys()), len(bpy.data.curves),
                len(bpy.data.worlds), sc.render.engine, sc.render.resolution_x, sc.camera, sc.world,
                sc.display.shading.light, sc.view_settings.view_transform)

    before = state()
    render.render_plan(str(tmp_path / "o.png"), doc)
    render.render_map(str(tmp_path / "m.png"), doc)
    assert state() == before
    assert sorted(os.listdir(tmp_path)) == ["m.png", "o.png"]


def test_map_that_cannot_be_written_is_refused_before_any_work(tmp_path):
    proc = run_cli("plan", "--scale", "0.1", "--samples", "100", "--candidates", "50", "--out", tmp_path / "p.json",
                   "--map", tmp_path / "missing" / "map.png", status=2)
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("scan-planner: error: cannot write --map "), proc.stderr
    assert os.listdir(tmp_path) == []
