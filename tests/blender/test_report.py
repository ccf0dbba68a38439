"""`report PLAN.json --out DIR` as a user checks it: one HTML page whose every asset is a file beside it, opened
in a real headless Chromium (the Debian package) through the DevTools protocol on a pipe: no request fails, none
leaves the folder, no console message is an error, every image decodes; the pictures show the plan (markers in
the marker blue, the heat map's colours, a picture through each scanner); the numbers are the plan's; the
verification and its registration show when the plan has them; bad input is refused with one line and nothing
written."""

import fcntl
import json
import math
import os
import re
import select
import shutil
import subprocess
import time
from html.parser import HTMLParser

import numpy as np
import pytest
from conftest import module, run_cli, torus, write_obj
from test_render import marker_near, note, project, read_png

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"


def chromium_missing():
    return not (os.path.isfile(CHROMIUM) and os.access(CHROMIUM, os.X_OK))


needs_chromium = pytest.mark.skipif(chromium_missing(), reason="Chromium is not installed (apt-get install chromium)")


class DevTools:
    """Chromium headless, driven through the DevTools protocol on a pipe (--remote-debugging-pipe: commands on
    its fd 3, answers and events on its fd 4, each a JSON text ended by a NUL byte)."""

    def __init__(self, profile):
        to_child, self.commands = os.pipe()
        self.answers, from_child = os.pipe()
        # The child's ends above fd 9, so that putting them on fds 3 and 4 cannot overwrite one with the other.
        to_child, from_child = (self._above_9(fd) for fd in (to_child, from_child))
        args = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                "--disable-background-networking", "--disable-component-update", "--disable-sync",
                "--remote-debugging-pipe", f"--user-data-dir={profile}", "about:blank"]
        # bash puts the pipe's ends on the child's fds 3 and 4 (dash takes no fd above 9).
        self.proc = subprocess.Popen(["bash", "-c", f'exec "$0" "$@" 3<&{to_child} 4>&{from_child}', *args],
                                     pass_fds=(to_child, from_child), stdout=subprocess.DEVNULL,
                                     stderr=subprocess.DEVNULL)
        os.close(to_child)
        os.close(from_child)
        self.buffer, self.next_id, self.events = b"", 0, []

    @staticmethod
    def _above_9(fd):
        high = fcntl.fcntl(fd, fcntl.F_DUPFD, 10)
        os.close(fd)
        return high

    def _read(self, deadline):
        while b"\0" not in self.buffer:
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError("Chromium did not answer")
            ready, _, _ = select.select([self.answers], [], [], left)
            if ready:
                chunk = os.read(self.answers, 1 << 16)
                if not chunk:
                    raise ConnectionError("Chromium closed its DevTools pipe")
                self.buffer += chunk
        message, self.buffer = self.buffer.split(b"\0", 1)
        return json.loads(message)

    def send(self, method, params=None, session=None, timeout=30):
        self.next_id += 1
        message = {"id": self.next_id, "method": method, "params": params or {}}
        if session:
            message["sessionId"] = session
        os.write(self.commands, json.dumps(message).encode() + b"\0")
        deadline = time.monotonic() + timeout
        while True:
            answer = self._read(deadline)
            if answer.get("id") == self.next_id:
                if "error" in answer:
                    raise RuntimeError(f"{method}: {answer['error']}")
                return answer.get("result", {})
            self.events.append(answer)

    def wait_for(self, method, timeout=60):
        deadline = time.monotonic() + timeout
        while not any(e.get("method") == method for e in self.events):
            self.events.append(self._read(deadline))

    def drain(self, seconds):
        deadline = time.monotonic() + seconds
        try:
            while True:
                self.events.append(self._read(deadline))
        except TimeoutError:
            pass

    def close(self):
        try:
            self.send("Browser.close", timeout=10)
        except (OSError, RuntimeError, TimeoutError, ConnectionError):
            pass
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        os.close(self.commands)
        os.close(self.answers)


def open_page(path, profile):
    """Load file `path` in Chromium; returns what a user's browser would complain about: failed requests,
    requests outside the file system, console errors and exceptions, images that did not decode."""
    browser = DevTools(profile)
    try:
        target = browser.send("Target.createTarget", {"url": "about:blank"})["targetId"]
        session = browser.send("Target.attachToTarget", {"targetId": target, "flatten": True})["sessionId"]
        for domain in ("Page", "Runtime", "Log", "Network"):
            browser.send(f"{domain}.enable", session=session)
        browser.send("Page.navigate", {"url": "file://" + os.path.abspath(path)}, session=session)
        browser.wait_for("Page.loadEventFired")
        browser.drain(0.5)           # late console messages
        broken = browser.send("Runtime.evaluate", {"expression": "JSON.stringify(Array.from(document.images)"
                                                   ".filter(i => !(i.complete && i.naturalWidth > 0)).map(i => i.src))",
                                                   "returnByValue": True}, session=session)["result"]["value"]
        images = browser.send("Runtime.evaluate", {"expression": "document.images.length", "returnByValue": True},
                              session=session)["result"]["value"]
    finally:
        browser.close()
    requests, problems = {}, []
    for e in browser.events:
        method, p = e.get("method"), e.get("params", {})
        if method == "Network.requestWillBeSent":
            requests[p["requestId"]] = p["request"]["url"]
            if not p["request"]["url"].startswith(("file://", "data:")):
                problems.append(f"request outside the folder: {p['request']['url']}")
        elif method == "Network.loadingFailed":
            problems.append(f"failed request {requests.get(p['requestId'], '?')}: {p.get('errorText')}")
        elif method == "Runtime.consoleAPICalled" and p.get("type") in ("error", "assert"):
            problems.append(f"console {p['type']}: {p.get('args')}")
        elif method == "Runtime.exceptionThrown":
            problems.append(f"exception: {p.get('exceptionDetails', {}).get('text')}")
        elif method == "Log.entryAdded" and p.get("entry", {}).get("level") == "error":
            problems.append(f"log error: {p['entry'].get('text')} {p['entry'].get('url', '')}")
    problems += [f"image did not decode: {src}" for src in json.loads(broken)]
    return problems, images, sorted(set(requests.values()))


class Assets(HTMLParser):
    """Every src and href of a page, and its images."""

    def __init__(self):
        super().__init__()
        self.links, self.images = [], []

    def handle_starttag(self, tag, attrs):
        for key, value in attrs:
            if key in ("src", "href") and value is not None:
                self.links.append(value)
                if tag == "img":
                    self.images.append(value)


def assets_of(html):
    parser = Assets()
    parser.feed(html)
    return parser


def is_png(path):
    with open(path, "rb") as fh:
        return fh.read(8) == b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def plan(tmp_path_factory):
    """A torus planned and verified, with the registration results (ICP) another stage adds, and its report."""
    d = tmp_path_factory.mktemp("report")
    write_obj(d / "torus.obj", *torus())
    run_cli("plan", d / "torus.obj", "--samples", "150", "--candidates", "80", "--out", d / "plan.json", "--quiet")
    run_cli("verify", d / "plan.json", d / "torus.obj", "--max-rays", "3000", "--out", d / "verified.json",
            "--quiet")
    doc = json.loads((d / "verified.json").read_text())
    edges = doc["registration"]["edges"]
    # As `verify --register` writes it (core/icp.py), with two malformed edges the page must survive.
    icp = [{"views": [a, b], "converged": k % 3 != 2, "translation_error": 0.001 * (k + 1),
            "rotation_error_deg": 0.1 * (k + 1), "unconstrained": "sliding along x" if k == 3 else None,
            "reason": None if k % 3 != 2 else "ended too far"} for k, (a, b, _) in enumerate(edges)]
    doc["verification"]["registration"] = {"edges": icp + [{"views": "x"}, 7], "converged": sum(
        e["converged"] for e in icp), "total": len(icp), "unconstrained": 1, "connected": False}
    if "tour" not in doc:         # a plan made without one (its views registering in order): the straight tour
        path = [v["position"] for v in doc["views"]]
        length = sum(math.dist(a, b) for a, b in zip(path, path[1:]))
        doc["tour"] = {"metric": "euclidean", "length": length, "start": path[0], "path": path}
    (d / "verified.json").write_text(json.dumps(doc))
    proc = run_cli("report", d / "verified.json", "--out", d / "report", "--view-pictures", "4", "--quiet")
    return d, doc, proc


@needs_chromium
def test_the_page_loads_in_chromium_with_every_asset_and_no_error(plan, tmp_path):
    d, doc, proc = plan
    assert "EGL" not in proc.stderr and proc.stderr == "", proc.stderr
    page = d / "report" / "index.html"
    html = page.read_text()
    found = assets_of(html)
    assert found.links, "the page references nothing"
    for link in found.links:
        assert not re.match(r"^[a-z][a-z0-9+.-]*:", link, re.IGNORECASE) and not link.startswith("//"), link   # files only
        assert os.path.isfile(d / "report" / link), f"missing asset {link}"
    assert "url(" not in html and "<script" not in html
    problems, images, requests = open_page(page, tmp_path / "profile")
    assert problems == []
    assert images == len(found.images) == 6 + min(len(doc["views"]), 4)
    assert all(r.startswith("file://") for r in requests)


@needs_chromium
def test_the_browser_check_sees_a_missing_asset_and_a_console_error(tmp_path):
    (tmp_path / "ok.svg").write_text('<svg xmlns="http://www.w3.org/2000/svg" width="4" height="4"/>')
    (tmp_path / "page.html").write_text('<!DOCTYPE html><html><body><img src="ok.svg"><img src="missing.png">'
                                        '<script>console.error("broken")</script></body></html>')
    problems, images, _ = open_page(tmp_path / "page.html", tmp_path / "profile")
    assert images == 2
    assert any("failed request" in p and "missing.png" in p for p in problems), problems
    assert any("console error" in p and "broken" in p for p in problems), problems
    assert any("image did not decode" in p and "missing.png" in p for p in problems), problems
    assert not any("ok.svg" in p for p in problems), problems


def test_the_pictures_show_the_plan(plan):
    d, doc, _ = plan
    folder = d / "report"
    names = sorted(os.listdir(folder / "views"))
    assert names == [f"view_{v['id']:03d}.png" for v in doc["views"][:4]]
    html = (folder / "index.html").read_text()
    assert f"Pictures of the first 4 views; the other {len(doc['views']) - 4} are left out." in html
    for name in ["overview.png", "map.png", "heatmap.png"] + [f"views/{n}" for n in names]:
        assert is_png(folder / name), name
        image = read_png(folder / name)
        assert image.std() > 8, f"{name} is blank"
    # The overview: a marker at every scanner the object does not hide, by the picture's own camera.
    camera = note(folder / "overview.png")
    overview = read_png(folder / "overview.png")
    stations = np.array([v["position"] for v in doc["views"]])
    assert np.mean([marker_near(overview, p) for p in project(camera, stations)]) >= 0.8
    # The heat map: some of the target in the covered green of faces one view measures (the studio light
    # scales the colour: green well above red and blue).
    heat = read_png(folder / "heatmap.png").reshape(-1, 3)
    assert ((heat[:, 1] > heat[:, 0] + 60) & (heat[:, 1] > heat[:, 2] + 40)).sum() > 200
    # Through a scanner: the surface it measures in bright green fills much of its picture.
    view = read_png(folder / "views" / names[0])
    measured = (view[..., 1] > view[..., 0] + 50) & (view[..., 1] > view[..., 2] + 40)
    assert measured.mean() > 0.05


def test_the_page_gives_the_plans_numbers(plan):
    d, doc, proc = plan
    html = (d / "report" / "index.html").read_text()
    cov = doc["coverage"]
    assert f"{100 * cov['area_fraction_covered']:.2f} % of the area" in html
    assert f"{100 * cov['area_fraction_coverable']:.2f} % of the area ({cov['points_coverable']:,} of" in html
    assert ("connected at t_r" if doc["registration"]["connected"] else "NOT connected") in html
    assert f"({len(doc['registration']['edges'])} edges)" in html
    assert html.count("<td>Scan_") == len(doc["views"])          # the views table, in acquisition order
    assert [int(m) for m in re.findall(r"<td>Scan_(\d+)", html)] == [v["id"] for v in doc["views"]]
    svg = (d / "report" / "progression.svg").read_text()
    assert svg.count("<polyline") == 2 and svg.count("<circle") == 2 * len(doc["views"])   # estimated, verified
    graph = (d / "report" / "registration.svg").read_text()
    assert graph.count("<line") == len(doc["registration"]["edges"])
    assert graph.count("<circle") == len(doc["views"])
    egi = (d / "report" / "gaussian_image.svg").read_text()
    assert egi.count("<circle") == len(doc["views"])                 # a dot per view axis
    assert "report      " in proc.stdout and "index.html" in proc.stdout


def test_extended_gaussian_image_of_a_box_and_the_view_axes(ext):
    figures = module(ext, "core.figures")
    # A 1 x 2 x 3 box: the faces' areas by normal, the top (+z, area 2) in the top row.
    normals = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)
    areas = np.array([6.0, 6.0, 3.0, 3.0, 2.0, 2.0])
    grid = figures.gaussian_image(normals, areas, bins=(8, 4))
    solid = 4 * math.pi / 32
    assert grid.sum() * solid == pytest.approx(areas.sum())
    assert grid[0].sum() * solid == pytest.approx(2.0) and grid[-1].sum() * solid == pytest.approx(2.0)
    azimuth, z = figures.sphere_coordinates([[0, -2, 0], [0, 0, 1]])
    assert azimuth[0] == pytest.approx(-math.pi / 2) and z.tolist() == pytest.approx([0.0, 1.0])
    layout = figures.graph_layout([[1, 2, 3], [4, 5, 6]], top_down=True)
    assert layout.tolist() == [[1, 2], [4, 5]]


def test_the_verification_and_its_registration_show_when_present(plan):
    d, doc, _ = plan
    html = (d / "report" / "index.html").read_text()
    block = doc["verification"]
    assert "<h2>Verification</h2>" in html
    assert f"{100 * block['area_fraction_verified']:.2f} % of the fine model's area" in html
    icp = block["registration"]["edges"][:-2]
    rows = re.findall(r"<tr><td>(\d+) - (\d+)</td><td>(yes|no)</td>", html)
    assert [(int(a), int(b), c == "yes") for a, b, c in rows] == [(*e["views"], e["converged"]) for e in icp]
    assert f"{sum(e['converged'] for e in icp)} of {len(icp)} edges converged, 1 leaving a motion" in html
    assert "do NOT join every scan" in html and "sliding along x" in html and "ended too far" in html
    tour = doc["tour"]
    assert f"{icp[0]['translation_error']:.4g} m" in html and f"{tour['length']:.4g} m ({tour['metric']})" in html
    graph = (d / "report" / "registration.svg").read_text()
    assert graph.count('stroke="#d8231a"') == sum(not e["converged"] for e in icp)    # failed: red
    assert graph.count('stroke="#ff9900"') == 1                                        # weak: orange
    # The tour's path on the map: the orange at the middle of its first leg.
    georef = note(d / "report" / "map.png")
    image = read_png(d / "report" / "map.png")
    path = np.array(doc["tour"]["path"])
    legs = [k for k in range(len(path) - 1) if np.linalg.norm(path[k + 1, :2] - path[k, :2]) > 0.03]
    k = legs[0]
    mid = (path[k, :2] + path[k + 1, :2]) / 2
    s, (x0, y1) = georef["metres_per_pixel"], georef["top_left"]
    c, r = int((mid[0] - x0) / s), int((y1 - mid[1]) / s)
    window = image[r - 2:r + 3, c - 2:c + 3].reshape(-1, 3)
    assert any(px[0] > 200 and 100 < px[1] < 190 and px[2] < 60 for px in window), window     # the tour's orange


def one_line(proc):
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("scan-planner: error: ") and "Traceback" not in proc.stderr, \
        proc.stderr
    return lines[0]


def test_bad_input_exits_2_with_one_line_and_writes_nothing(plan, tmp_path):
    d, doc, _ = plan
    out = tmp_path / "out"
    line = one_line(run_cli("report", tmp_path / "missing.json", "--out", out, status=2))
    assert "no such plan file" in line
    (tmp_path / "file").write_text("x")
    assert "it is not a folder" in one_line(run_cli("report", d / "plan.json", "--out", tmp_path / "file", status=2))
    assert "does not exist" in one_line(run_cli("report", d / "plan.json", "--out", tmp_path / "a" / "b", status=2))
    moved = dict(doc, target=dict(doc["target"], source="/nonexistent/bunny.obj"))
    (tmp_path / "moved.json").write_text(json.dumps(moved))
    line = one_line(run_cli("report", tmp_path / "moved.json", "--out", out, status=2))
    assert "/nonexistent/bunny.obj, which is not a file here" in line and "MESH --out DIR" in line
    write_obj(tmp_path / "far.obj", *torus(centre=(50, 50, 50)))      # the plan's torus, elsewhere
    assert "does not overlap" in one_line(run_cli("report", d / "plan.json", tmp_path / "far.obj", "--out", out,
                                                  status=2))
    (out.mkdir(), (out / "index.html").mkdir())     # a folder where the page goes: refused before any picture
    line = one_line(run_cli("report", d / "plan.json", "--out", out, status=2))
    assert "index.html" in line and "directory" in line
    assert sorted(os.listdir(tmp_path)) == ["far.obj", "file", "moved.json", "out"]
    assert os.listdir(out) == ["index.html"] and os.listdir(out / "index.html") == []
