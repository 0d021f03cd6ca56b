"""otsil studio's server: its endpoints, request checks, edits, a short follow and downloads.

The server runs on 127.0.0.1, port 0, in a thread; requests go through
``http.client`` (:class:`otsil.studio.client.Client`).
"""

from __future__ import annotations

import io
import json
import sys

import numpy as np
import pytest
from PIL import Image

from otsil import data, normalize
from otsil.cli import main
from otsil.edit import warp_points
from otsil.io import load_mesh
from otsil.metrics import iou
from otsil.studio import FollowOptions, Session, make_server
from otsil.studio.client import Client, frame_image, running
from otsil.studio.server import MAX_UPLOAD_BYTES
from otsil.studio.session import edit_region, region_iou

RES = 64


@pytest.fixture(scope="module")
def puppet():
    return normalize(data.load("puppet"))


@pytest.fixture(scope="module")
def server(puppet):
    with running(make_server(puppet, RES, name="puppet")) as srv:
        yield srv


@pytest.fixture
def client(server):
    c = Client(server.server_address[1])
    c.start()
    return c


def png(array) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(array).save(buf, format="PNG")
    return buf.getvalue()


def right_arm_box(mask, pad: float = 2.0):
    """The box a user drags around the arm on the image's right (x0, y0, x1, y1), from the mask.

    Right of the torso's edge the silhouette falls into the arm and a leg; the arm is the
    piece that reaches furthest right.
    """
    from scipy.ndimage import find_objects, label

    widths = mask.sum(axis=0)
    x0 = int(np.flatnonzero(widths > 0.5 * widths.max()).max()) + 2  # right of torso and legs
    pieces, _ = label(mask[:, x0:])
    rows, cols = max(find_objects(pieces), key=lambda s: s[1].stop)
    return [float(x0), rows.start - pad, x0 + cols.stop + pad, rows.stop + pad]


# ---------------------------------------------------------------------- page and request checks


def test_page_and_its_files_are_served(server):
    c = Client(server.server_address[1])
    status, headers, body = c.request("GET", "/")
    assert status == 200 and headers["content-type"].startswith("text/html")
    assert b"/static/studio.js" in body and b"Follow" in body
    for name, kind in (("studio.js", "javascript"), ("studio.css", "css")):
        status, headers, body = c.request("GET", f"/static/{name}")
        assert status == 200 and kind in headers["content-type"] and len(body) > 100
    assert c.request("GET", "/static/../server.py")[0] == 404
    assert c.request("GET", "/static/server.py")[0] == 404
    assert c.request("GET", "/nowhere")[0] == 404
    assert c.request("DELETE", "/")[0] == 405


@pytest.mark.parametrize(
    "host", ["evil.example", "evil.example:{port}", "127.0.0.1:1", "localhost.evil.example:{port}"]
)
def test_a_foreign_host_header_is_refused(server, host):
    port = server.server_address[1]
    c = Client(port)
    status, _, body = c.request("GET", "/", headers={"Host": host.format(port=port)})
    assert status == 403 and b"Host" in body
    status, _, _ = c.request("POST", "/api/session", {}, headers={"Host": host.format(port=port)})
    assert status == 403


def test_loopback_host_names_are_accepted(server):
    port = server.server_address[1]
    for host in (f"127.0.0.1:{port}", f"localhost:{port}", f"LOCALHOST:{port}"):
        assert Client(port).request("GET", "/", headers={"Host": host})[0] == 200


def test_other_origins_are_refused(server):
    port = server.server_address[1]
    c = Client(port)
    n = len(server.sessions)
    for headers in (
        {"Origin": "http://evil.example"},
        {"Origin": f"http://evil.example:{port}"},
        {"Origin": "null"},
        {"Origin": f"https://127.0.0.1:{port}.evil.example"},
        {"Sec-Fetch-Site": "cross-site"},
        {"Sec-Fetch-Site": "same-site"},
    ):
        status, h, body = c.request("POST", "/api/session", {}, headers=headers)
        assert status == 403, headers
        assert "access-control-allow-origin" not in h
    assert len(server.sessions) == n  # nothing was created
    status, h, _ = c.request("OPTIONS", "/api/session", headers={"Origin": "http://evil.example"})
    assert status == 403 and "access-control-allow-origin" not in h
    same = {"Origin": f"http://127.0.0.1:{port}", "Sec-Fetch-Site": "same-origin"}
    assert c.request("POST", "/api/session", {}, headers=same)[0] == 200


def test_a_session_is_needed(server):
    c = Client(server.server_address[1], session="not-a-session")
    status, _, body = c.get("/api/mask.png")
    assert status == 404 and b"reload" in body


# ---------------------------------------------------------------------- uploads


def test_an_upload_of_the_right_size_replaces_the_mask(client):
    original = client.mask("original")
    new = np.zeros((RES, RES), np.uint8)
    new[10:40, 20:30] = 255
    status, _, body = client.post("/api/upload", png(new), content_type="image/png")
    assert status == 200
    stats = json.loads(body)
    assert stats["foreground"] == 300 and stats["changed"] == int(((new > 0) ^ original).sum())
    assert np.array_equal(client.mask(), new > 0)


@pytest.mark.parametrize(
    "body, content_type, status, words",
    [
        (b"GIF89a not a png", "image/png", 400, "not a PNG"),
        (b"\x89PNG\r\n\x1a\n" + b"\0" * 64, "image/png", 400, "cannot be read"),
        (png(np.full((32, 48), 255, np.uint8)), "image/png", 400, "48x32 pixels"),
        (png(np.zeros((RES, RES), np.uint8)), "image/png", 400, "empty"),
        (png(np.full((RES, RES), 255, np.uint8)), "application/json", 415, "image/png"),
    ],
)
def test_bad_uploads_are_refused_with_a_message(client, body, content_type, status, words):
    before = client.mask()
    got, _, answer = client.post("/api/upload", body, content_type=content_type)
    assert got == status
    assert words in json.loads(answer)["error"]
    assert np.array_equal(client.mask(), before)


def test_an_oversized_upload_is_refused_before_it_is_read(client):
    import http.client

    conn = http.client.HTTPConnection("127.0.0.1", client.port, timeout=30)
    try:  # announce a body over the limit and send none: the server must not wait for it
        conn.putrequest("POST", client.url("/api/upload"))
        conn.putheader("Content-Type", "image/png")
        conn.putheader("Content-Length", str(MAX_UPLOAD_BYTES + 1))
        conn.endheaders()
        response = conn.getresponse()
        assert response.status == 413
        assert "limit" in json.loads(response.read())["error"]
    finally:
        conn.close()


@pytest.mark.parametrize(
    "body, words",
    [
        (b"{not json", "not valid JSON"),
        (b"[1, 2]", "JSON object"),
        (b'{"kind": "melt"}', "unknown edit kind"),
        (b'{"kind": "warp", "src": [[1, 2]], "dst": [[1e9, 2]]}', "outside"),
        (b'{"kind": "warp", "src": [[1, 2]], "dst": [[1, "a"]]}', "finite number"),
        (b'{"kind": "warp", "src": [[1, 2]], "dst": [[3, 2]], "radius": 3}', "unknown fields"),
        (b'{"kind": "rotate", "box": [0, 0, 3, 3], "pivot": [1, 1], "angle": 10}', "no part"),
    ],
)
def test_bad_edits_are_refused_with_a_message(client, body, words):
    status, _, answer = client.post("/api/edit", body)
    assert status == 400
    assert words in json.loads(answer)["error"]
    assert client.ok("POST", "/api/undo")["edits"] == 0


def test_a_json_body_over_the_limit_is_refused(client):
    status, _, answer = client.post(
        "/api/edit", b'{"kind": "warp", "pad": "' + b"x" * 70_000 + b'"}'
    )
    assert status == 413 and "limit" in json.loads(answer)["error"]


# ---------------------------------------------------------------------- edits


def test_dragging_a_handle_moves_the_outline_there(client):
    original = client.mask("original")
    handles = client.ok("GET", "/api/handles", n=12)["handles"]
    assert len(handles) == 12
    # a handle sits on the outline: inside and outside pixels within a pixel of it
    for x, y in handles:
        i, j = int(y), int(x)
        patch = original[max(i - 1, 0) : i + 2, max(j - 1, 0) : j + 2]
        assert patch.any() and not patch.all()
    k = int(np.argmax([x for x, _ in handles]))  # the right hand
    src = [list(p) for p in handles]
    dst = [list(p) for p in handles]
    dst[k][1] -= 8.0  # 8 px up
    preview = client.ok("POST", "/api/preview", {"kind": "warp", "src": src, "dst": dst})
    assert np.array_equal(client.mask(), original)  # a preview keeps nothing
    stats = client.ok("POST", "/api/edit", {"kind": "warp", "src": src, "dst": dst})
    edited = client.mask()
    assert stats["changed"] == int((edited ^ original).sum()) > 0 and stats["edits"] == 1
    assert np.array_equal(np.array(Image.open(io.BytesIO(preview))) > 127, edited)
    assert np.array_equal(edited, warp_points(original, src, dst))
    # the hand went up: foreground appeared above it, nothing changed far from it
    x, y = handles[k]
    above = (slice(int(y) - 9, int(y) - 3), slice(int(x) - 3, int(x) + 1))
    assert edited[above].sum() > original[above].sum()
    far = np.zeros_like(original)
    far[:, : int(RES * 0.3)] = True
    assert not (edited ^ original)[far].any()
    client.ok("POST", "/api/undo")
    assert np.array_equal(client.mask(), original)


def test_rotating_the_arm_turns_it_about_the_proposed_pivot(client):
    original = client.mask("original")
    box = right_arm_box(original)
    px, py = client.ok("POST", "/api/pivot", {"box": box})["pivot"]
    assert abs(px - (box[0] + 0.5)) <= 1.0  # the seam: the box's edge across the shoulder
    rows = np.flatnonzero(original[:, int(box[0])])
    assert rows.min() <= py <= rows.max() + 1
    client.ok("POST", "/api/edit", {"kind": "rotate", "box": box, "pivot": [px, py], "angle": 45})
    edited = client.mask()
    # counter-clockwise as displayed (y down): the arm that pointed right goes up and right
    j = int(px + 0.7 * (box[2] - px))
    i = int(np.median(np.flatnonzero(original[:, j])))  # a pixel on the arm's axis
    dx, dy = j + 0.5 - px, i + 0.5 - py
    c = np.sqrt(0.5)
    tj, ti = int(px + c * (dx + dy)), int(py + c * (dy - dx))
    assert original[i, j] and not edited[i, j]
    assert edited[ti, tj] and not original[ti, tj]
    left = np.zeros_like(original)
    left[:, : int(box[0]) - 1] = True
    assert not (original & ~edited)[left].any()  # the turned part is laid over the rest
    client.ok("POST", "/api/edit", {"kind": "rotate", "box": box, "pivot": [px, py], "angle": 5})
    assert client.ok("POST", "/api/reset")["edits"] == 0
    assert np.array_equal(client.mask(), original)


# ---------------------------------------------------------------------- following


def edit_arm(client, angle=30.0):
    original = client.mask("original")
    box = right_arm_box(original)
    pivot = client.ok("POST", "/api/pivot", {"box": box})["pivot"]
    client.ok("POST", "/api/edit", {"kind": "rotate", "box": box, "pivot": pivot, "angle": angle})
    return original, client.mask()


def test_the_page_defaults_are_otsil_animates(server):
    """The page offers the animation settings: hybrid at step 0.1, the pixel ones at 0.01."""
    from otsil.cli import build_parser

    info = Client(server.server_address[1]).start()
    animate = build_parser().parse_args(["animate", "m.obj", "e.png", "--out", "o"])
    assert info["strategies"][0] == info["defaults"]["strategy"] == animate.strategy == "hybrid"
    assert info["defaults"]["lr"] == 0.1
    assert info["defaults"]["iterations"] == animate.iters
    assert info["step_sizes"] == {
        name: (0.01 if name.startswith("pixels") else 0.1) for name in info["strategies"]
    }
    assert FollowOptions(strategy="pixels-w1").lr == 0.01
    assert FollowOptions(strategy="pixels-w1", lr=0.2).lr == 0.2


def test_follow_needs_an_edit_and_checks_its_options(client):
    status, _, body = client.post("/api/follow", {})
    assert status == 400 and "not edited" in json.loads(body)["error"]
    edit_arm(client)
    for options, words in (
        ({"strategy": "magic"}, "unknown strategy"),
        ({"lr": -1}, "step size"),
        ({"iterations": 0}, "iterations"),
        ({"iterations": 2.5}, "whole number"),
        ({"speed": 3}, "unknown follow options"),
    ):
        status, _, body = client.post("/api/follow", options)
        assert status == 400 and words in json.loads(body)["error"], options


def test_a_short_follow_streams_frames_and_the_downloads_are_valid(client, puppet, tmp_path):
    original, edited = edit_arm(client)
    started = client.ok("POST", "/api/follow", {"iterations": 4})
    assert started["options"] == {**FollowOptions().to_json(), "iterations": 4}
    events = client.events()
    names = [n for n, _ in events]
    assert names == ["frame", "frame", "frame", "progress", "frame", "done"]
    assert [d["iteration"] for _, d in events[:-1]] == [0, 1, 2, 3, 4]
    first = events[0][1]
    assert first["iou"] == pytest.approx(iou(original, edited))
    region = edit_region(original, edited)
    assert first["region_iou"] == pytest.approx(region_iou(original, edited, region))
    assert first["region_iou"] < first["iou"]  # the edited region is where they differ
    frame = frame_image(first)
    assert frame.shape == (RES, RES, 3)
    red = (frame[..., 0] > 180) & (frame[..., 1] < 80)  # the edited outline
    assert red.sum() > RES
    done = events[-1][1]
    assert done["stopped"] == "iterations" and done["iteration"] == 4 and done["frames"] == 4
    # downloads: the mask, the final mesh, the animation
    status, headers, body = client.get("/api/download/mask.png")
    assert status == 200 and "attachment" in headers["content-disposition"]
    assert np.array_equal(np.array(Image.open(io.BytesIO(body))) > 127, edited)
    status, headers, body = client.get("/api/download/final.obj")
    assert status == 200 and headers["content-disposition"].endswith('puppet-final.obj"')
    (tmp_path / "final.obj").write_bytes(body)
    mesh = load_mesh(tmp_path / "final.obj")
    assert np.array_equal(mesh.faces, puppet.faces)
    assert 0 < np.abs(mesh.vertices - puppet.vertices).max() < 0.5
    status, headers, body = client.get("/api/download/animation.gif")
    assert status == 200 and body.startswith(b"GIF89a")
    import imageio.v3 as iio

    gif = iio.imread(body, index=None, extension=".gif")
    assert gif.shape[0] == 4 and gif.shape[1:3] == (RES, RES)


def test_one_run_at_a_time_and_stop_keeps_what_is_done(client):
    edit_arm(client)
    client.ok("POST", "/api/follow", {"iterations": 200})
    status, _, body = client.post("/api/follow", {})
    assert status == 409 and "already running" in json.loads(body)["error"]
    status, _, body = client.get("/api/download/final.obj")
    assert status == 409  # nothing final yet

    def stop_after_two(name, data):
        if name in ("frame", "progress") and data["iteration"] >= 2:
            client.ok("POST", "/api/stop")

    events = client.events(stop_after_two)
    name, done = events[-1]
    assert name == "done" and done["stopped"] == "stopped"
    assert 2 <= done["iteration"] < 200
    assert done["frames"] == sum(n == "frame" for n, _ in events)
    status, _, body = client.get("/api/download/final.obj")
    assert status == 200 and body.startswith(b"# written by otsil")
    client.ok("POST", "/api/follow", {"iterations": 1})  # a finished run frees the page
    assert client.events()[-1][0] == "done"


def test_events_before_any_run_say_so(client):
    status, _, body = client.get("/api/events")
    assert status == 404 and "Follow" in json.loads(body)["error"]


# ---------------------------------------------------------------------- the state object


def test_region_iou_counts_only_the_region():
    a = np.zeros((4, 4), bool)
    b = np.zeros((4, 4), bool)
    a[0, :2] = True  # 2 pixels
    b[0, 1:3] = True  # 2 pixels, 1 shared
    region = np.zeros((4, 4), bool)
    region[0] = True
    assert region_iou(a, b, region) == pytest.approx(1 / 3)
    a[3, 3] = True  # outside the region: no effect
    assert region_iou(a, b, region) == pytest.approx(1 / 3)
    assert region_iou(a, b, np.zeros_like(region)) == 1.0
    grown = edit_region(a, b, margin=1)
    assert grown[1, 0] and grown[1, 2] and not grown[2, 1]  # 4-neighbours of (0,0),(0,2),(3,3)


def test_a_session_refuses_bad_meshes_and_sizes(puppet):
    with pytest.raises(TypeError, match="Mesh"):
        Session("puppet")
    with pytest.raises(ValueError, match="at least 16"):
        Session(puppet, 8)
    far = puppet.with_vertices(puppet.vertices + [100.0, 0.0, 0.0])  # out of view
    with pytest.raises(ValueError, match="empty"):
        Session(far, 32)


@pytest.mark.parametrize("argv", [["--port", "70000"], ["--res", "8"], ["--res", "0"]])
def test_the_cli_refuses_bad_settings_in_one_line(argv, capsys):
    try:
        status = main(["studio", "puppet", *argv])
    except SystemExit as exit:  # argparse's own refusals
        status = exit.code
    assert status == 2
    err = capsys.readouterr().err
    assert err.startswith("otsil") and len(err.strip().splitlines()) == 1


@pytest.mark.skipif(sys.platform == "win32", reason="sends SIGINT to a child process (POSIX)")
def test_the_cli_serves_until_ctrl_c():
    import signal
    import subprocess
    import urllib.request

    proc = subprocess.Popen(
        [sys.executable, "-m", "otsil", "studio", "sphere", "--port", "0", "--res", "32"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        # Ctrl-C must reach it even when the runner was started with SIGINT ignored
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    try:
        line = proc.stdout.readline()
        assert line.startswith("otsil studio: open http://127.0.0.1:"), line
        url = line.split()[3]
        with urllib.request.urlopen(url, timeout=30) as page:
            assert page.status == 200 and b"studio.js" in page.read()
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    # the one-line notice of a first compile of the transport kernels is not an error
    noise = [ln for ln in err.splitlines() if not ln.startswith("otsil: compiling the transport")]
    assert proc.returncode == 0 and noise == [] and "closing" in out
