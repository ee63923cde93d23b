"""uwrange view's server over real HTTP on 127.0.0.1, its session, list folder and command.

Data: the bundled scene ``water_0.80`` resampled to 640x480 (area average) with the true
calibration of the rig its ``truth.json`` records, scaled to that size (the radial model):
small enough that the calibration's tables build in about a second. Known answers: the
epipolar curve against the rig's exact projection of 3D points; a measurement through HTTP
against :func:`uwrange.points.measure_length` / :func:`~uwrange.points.measure_points` on the
same pixels (equal numbers: the same function on the same images); security and errors
against what the page must refuse.
"""

from __future__ import annotations

import http.client
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner
from conftest import CALIB_DATA, ROOT, require

from uwrange.calib.file import read_calibration, write_calibration
from uwrange.cli import main
from uwrange.errors import InputError
from uwrange.io.images import read_image
from uwrange.points import length_to_json, measure_length, measure_points, point_to_json
from uwrange.points.files import read_length_rows
from uwrange.synth.rig import rig_from_dict
from uwrange.synth.truth import truth_water_calibration
from uwrange.view import (
    MeasurementStore,
    SessionStopping,
    ViewServer,
    ViewSession,
    ViewSettings,
)
from uwrange.view.epipolar import epipolar_curve

SCENE = CALIB_DATA / "scenes" / "water_0.80"
SIZE = (640, 480)
# Two points on the pipe's textured surface (raw left pixels at 640x480), 0.8 m away.
FROM_UV, TO_UV = (310.0, 150.0), (331.5, 350.0)
SETTINGS = ViewSettings(min_distance_m=0.3, max_distance_m=3.0)


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    require(SCENE)
    root = tmp_path_factory.mktemp("view")
    rig = rig_from_dict(json.loads((SCENE / "truth.json").read_text())["rig"]).scaled(SIZE)
    calib = write_calibration(truth_water_calibration(rig), root / "calib.yaml")
    for side in ("left", "right"):
        image = read_image(SCENE / f"{side}.jpg")
        cv2.imwrite(str(root / f"{side}.png"), cv2.resize(image, SIZE, interpolation=cv2.INTER_AREA))
    return {"root": root, "rig": rig, "calib": calib, "left": root / "left.png",
            "right": root / "right.png"}


@pytest.fixture(scope="module")
def served(data):
    store = MeasurementStore(data["root"] / "list")
    session = ViewSession(data["left"], data["right"], data["calib"], store, settings=SETTINGS)
    session.prepared()
    server = ViewServer(session)
    server.serve_in_thread()
    yield {"server": server, "session": session, "store": store, **data}
    server.shutdown()
    server.server_close()


def _request(server, method, path, *, body=None, token=True, headers=None):
    """(status, parsed JSON or raw bytes, content type) of one request over a new connection."""
    conn = http.client.HTTPConnection("127.0.0.1", server.port, timeout=30)
    h = dict(headers or {})
    if token is True:
        h.setdefault("X-Uwrange-Token", server.token)
    if body is not None and not isinstance(body, bytes):
        body = json.dumps(body).encode()
    conn.request(method, path, body=body, headers=h)
    res = conn.getresponse()
    data = res.read()
    kind = res.getheader("Content-Type", "")
    conn.close()
    return res.status, (json.loads(data) if kind.startswith("application/json") else data), kind


# ---------------------------------------------------------------------- security
def test_a_request_without_the_token_is_refused(served):
    server = served["server"]
    for path in ("/", "/api/info", "/static/app.js", "/api/frame/0/left.png", "/api/measurements"):
        status, doc, kind = _request(server, "GET", path, token=False)
        assert status == 403 and kind == "application/json"
        assert "token" in doc["error"] and "Traceback" not in doc["error"]
    status, doc, _ = _request(server, "GET", "/api/info", token=False,
                              headers={"X-Uwrange-Token": server.token[:-1] + "x"})
    assert status == 403 and "another one" in doc["error"]
    status, doc, _ = _request(server, "POST", "/api/measure", token=False,
                              body={"left": [list(FROM_UV), list(TO_UV)]})
    assert status == 403
    assert served["session"].measurements() == [] or all(
        m["left"] != [list(FROM_UV), list(TO_UV)] for m in served["session"].measurements())


def test_the_token_in_the_url_or_a_header_is_accepted(served):
    server = served["server"]
    status, page, kind = _request(server, "GET", f"/?token={server.token}", token=False)
    assert status == 200 and kind.startswith("text/html")
    assert server.token.encode() in page and b"{{TOKEN}}" not in page
    for headers in ({"Authorization": f"token {server.token}"}, {"X-Uwrange-Token": server.token}):
        status, doc, _ = _request(server, "GET", "/api/info", token=False, headers=headers)
        assert status == 200 and doc["image_size"] == list(SIZE) and doc["frames"] == [0]
    assert server.url.startswith("http://127.0.0.1:") and server.url.endswith(server.token)
    assert server.server_address[0] == "127.0.0.1"


def test_another_host_is_refused(served):
    status, doc, _ = _request(served["server"], "GET", "/api/info",
                              headers={"Host": "evil.example:80"})
    assert status == 403 and "evil.example" in doc["error"]


@pytest.mark.parametrize("path", [
    "/static/../../../../etc/passwd", "/static/%2e%2e%2f%2e%2e%2fcalib.yaml", "/etc/passwd",
    "/static/index.html", "/static/", "/api/frame/0/../../calib.yaml", "/api/frame/1/left.png",
    "/api/frame/-1/left.png", "/api/frame/0/calib.yaml", "/calib.yaml", "/left.png",
    "/api/frame/%30/left.png",
])
def test_a_path_outside_the_given_files_is_refused(served, path):
    status, doc, kind = _request(served["server"], "GET", path)
    assert status == 404 and kind == "application/json", path
    assert doc["error"].startswith("expected") and "root:" not in doc["error"]


def test_the_frames_served_are_the_pixels_measured(served):
    for side in ("left", "right"):
        status, png, kind = _request(served["server"], "GET", f"/api/frame/0/{side}.png")
        assert status == 200 and kind == "image/png"
        served_image = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
        assert np.array_equal(served_image, read_image(served[side]))
    status, js, kind = _request(served["server"], "GET", "/static/app.js")
    assert status == 200 and kind.startswith("text/javascript") and b"uwrangeLatencies" in js


# ---------------------------------------------------------------------- bad requests
@pytest.mark.parametrize("body, words", [
    (b"{not json", "invalid JSON"),
    (b"[1, 2]", "got list"),
    ({"frame": 0}, "'left' as a list"),
    ({"frame": 0, "left": [[1, 2], [3, 4], [5, 6]]}, "got 3"),
    ({"frame": 0, "left": [[1, "a"]]}, "[u, v]"),
    ({"frame": 0, "left": [[1e9, 5]]}, "inside the 640x480"),
    ({"frame": 0, "left": [[10, 10]], "right": [[1, 2], [3, 4]]}, "as many 'right'"),
    ({"frame": "0", "left": [[10, 10]]}, "frame"),
    ({"frame": 0, "left": [[10, 10]], "label": 5}, "label as text"),
    ({"frame": 0, "left": [[10, 10]], "label": "x" * 201}, "at most 200 characters"),
    (b'{"frame": 0, "left": [[NaN, 10]]}', "finite pixel coordinates"),
])
def test_a_bad_measurement_request_gets_400_and_a_message(served, body, words):
    before = len(served["session"].measurements())
    status, doc, kind = _request(served["server"], "POST", "/api/measure", body=body)
    assert status == 400 and kind == "application/json", doc
    assert words in doc["error"] and "Traceback" not in doc["error"]
    assert len(served["session"].measurements()) == before


def test_other_bad_requests_get_a_4xx_and_a_message(served):
    server = served["server"]
    cases = [
        ("GET", "/api/epipolar?frame=0&u=abc&v=3", None, 400, "u as a number"),
        ("GET", "/api/epipolar?frame=0&u=3", None, 400, "'v'"),
        ("GET", "/api/epipolar?frame=0&u=nan&v=3", None, 400, "finite"),
        ("GET", "/api/epipolar?frame=0&u=-20&v=3", None, 400, "inside the 640x480"),
        ("GET", "/api/epipolar?frame=7&u=3&v=3", None, 404, "frame position"),
        ("POST", "/api/measure", b"x" * 70000, 413, "at most"),
        ("PUT", "/api/measure", b"{}", 405, "got PUT"),
        ("OPTIONS", "/api/measure", None, 405, "got OPTIONS"),
        ("PATCH", "/api/measurements/999", {"label": "x"}, 404, "got 999"),
        ("DELETE", "/api/measurements/999", None, 404, "got 999"),
        ("DELETE", "/api/measurements/abc", None, 404, "integer"),
        ("TRACE", "/", None, 501, "refused"),
        ("PATCH", "/api/measurements/{id}", {"colour": "red"}, 400, "'label' and/or 'right'"),
        ("PATCH", "/api/measurements/{id}", {}, 400, "got nothing"),
        ("PATCH", "/api/measurements/{id}", {"right": [None]}, 400, "expected 2 'right'"),
    ]
    _, made, _ = _request(server, "POST", "/api/measure",
                          body={"frame": 0, "left": [list(FROM_UV), list(TO_UV)]})
    for method, path, body, status, words in cases:
        path = path.replace("{id}", str(made["id"]))
        got, doc, kind = _request(server, method, path, body=body)
        assert (got, kind) == (status, "application/json"), (method, path, doc)
        assert words in doc["error"], (method, path, doc)
    conn = http.client.HTTPConnection("127.0.0.1", server.port, timeout=30)
    conn.putrequest("POST", "/api/measure")
    conn.putheader("X-Uwrange-Token", server.token)
    conn.putheader("Content-Length", "lots")
    conn.endheaders()
    res = conn.getresponse()
    assert res.status == 400 and "numeric Content-Length" in json.loads(res.read())["error"]
    conn.close()


# ---------------------------------------------------------------------- measurements
def test_a_length_over_http_is_the_library_function(served):
    status, rec, _ = _request(served["server"], "POST", "/api/measure",
                              body={"frame": 0, "left": [list(FROM_UV), list(TO_UV)],
                                    "right": [None, None], "label": "  pipe   axis "})
    assert status == 200 and rec["kind"] == "length" and rec["label"] == "pipe axis"
    left, right = read_image(served["left"]), read_image(served["right"])
    calib = read_calibration(served["calib"])
    direct = measure_length(left, right, calib, FROM_UV, TO_UV, min_distance_m=0.3,
                            max_distance_m=3.0, label="pipe axis")
    assert rec["result"] == json.loads(json.dumps(length_to_json(direct)))
    # A length on the pipe, found in the right image and accepted: a real number, not NaN.
    assert rec["result"]["checks"]["accepted"], rec["result"]["checks"]
    assert 0.2 < rec["result"]["length_m"] < 0.4
    assert all(e["right_found"] for e in rec["result"]["ends"])
    # Saved as it was made: the JSON Lines line and a lengths.csv that length --points reads.
    folder = served["store"].path
    lines = [json.loads(x) for x in (folder / "lengths.jsonl").read_text().splitlines()]
    assert {"frame": 0, **rec["result"]} in lines
    rows, errors = read_length_rows(folder / "lengths.csv")
    assert not errors and any(r.from_uv == FROM_UV and r.to_uv == TO_UV for r in rows)


def test_a_point_over_http_is_the_library_function(served):
    status, rec, _ = _request(served["server"], "POST", "/api/measure",
                              body={"frame": 0, "left": [list(FROM_UV)]})
    assert status == 200 and rec["kind"] == "point"
    direct = measure_points(read_image(served["left"]), read_image(served["right"]),
                            read_calibration(served["calib"]), [FROM_UV], min_distance_m=0.3,
                            max_distance_m=3.0)[0]
    assert rec["result"] == json.loads(json.dumps(point_to_json(direct)))
    assert 0.7 < rec["result"]["depth_m"] < 0.9
    lines = (served["store"].path / "points.jsonl").read_text().splitlines()
    assert {"frame": 0, "label": None, **rec["result"]} in [json.loads(x) for x in lines]


def test_relabel_drag_and_delete_are_saved(served):
    server, folder = served["server"], served["store"].path
    _, rec, _ = _request(server, "POST", "/api/measure",
                         body={"frame": 0, "left": [list(FROM_UV), list(TO_UV)]})
    ident = rec["id"]
    status, relabelled, _ = _request(server, "PATCH", f"/api/measurements/{ident}",
                                     body={"label": "fork length"})
    assert status == 200 and relabelled["result"]["label"] == "fork length"
    assert relabelled["result"]["length_m"] == rec["result"]["length_m"]
    # The user drags the first match by 0.4 px along the row: it becomes a given point.
    u, v = rec["result"]["ends"][0]["right_uv"]
    status, dragged, _ = _request(server, "PATCH", f"/api/measurements/{ident}",
                                  body={"right": [[u + 0.4, v], None]})
    assert status == 200
    first, second = dragged["result"]["ends"]
    assert not first["right_found"] and first["right_uv"] == [u + 0.4, v]
    assert first["epipolar_residual_px"] is not None and abs(first["epipolar_residual_px"]) < 0.5
    assert second["right_found"]
    assert dragged["result"]["length_m"] != rec["result"]["length_m"]
    saved = [json.loads(x) for x in (folder / "lengths.jsonl").read_text().splitlines()]
    assert {"frame": 0, **dragged["result"]} in saved
    status, _, _ = _request(server, "DELETE", f"/api/measurements/{ident}")
    assert status == 200
    saved = [json.loads(x) for x in (folder / "lengths.jsonl").read_text().splitlines()]
    assert {"frame": 0, **dragged["result"]} not in saved
    assert ident not in [m["id"] for m in served["session"].measurements()]


def test_a_reopened_folder_gives_the_same_numbers(served, data):
    _request(served["server"], "POST", "/api/measure",
             body={"frame": 0, "left": [list(FROM_UV), list(TO_UV)], "label": "reopen"})
    before = served["session"].measurements()
    again = ViewSession(data["left"], data["right"], data["calib"],
                        MeasurementStore(served["store"].path), settings=SETTINGS)
    assert again.restore() == len(before)
    after = again.measurements()
    key = lambda r: (r["kind"], r["label"] or "", json.dumps(r["result"], sort_keys=True))  # noqa: E731
    assert sorted(map(key, after)) == sorted(map(key, before))


def test_a_folder_of_another_source_is_refused(data, tmp_path):
    folder = tmp_path / "list"
    folder.mkdir()
    (folder / "points.jsonl").write_text(json.dumps(
        {"frame": 5, "label": None, "left_uv": [10, 10], "right_uv": [None, None],
         "right_found": True}) + "\n")
    session = ViewSession(data["left"], data["right"], data["calib"], MeasurementStore(folder),
                          settings=SETTINGS)
    with pytest.raises(InputError, match="got frame 5"):
        session.restore()
    (folder / "points.jsonl").write_text("{not json\n")
    with pytest.raises(InputError, match="line 1"):
        MeasurementStore(folder).saved()
    (folder / "points.jsonl").write_bytes(b"\xff\xfe{}\n")
    with pytest.raises(InputError, match="UTF-8"):
        MeasurementStore(folder).saved()
    with pytest.raises(InputError, match="got 5"):
        MeasurementStore(folder).get(5)
    (tmp_path / "file").write_text("x")
    with pytest.raises(InputError, match="got a file"):
        MeasurementStore(tmp_path / "file")


def test_a_session_refuses_bad_input(data):
    store = MeasurementStore(data["root"] / "unused")
    with pytest.raises(InputError, match="click noise"):
        ViewSettings(click_noise_px=0)
    with pytest.raises(InputError, match="--min-distance"):
        ViewSettings(min_distance_m=2.0, max_distance_m=1.0)
    big = data["root"] / "big.png"
    cv2.imwrite(str(big), np.zeros((100, 120, 3), np.uint8))
    with pytest.raises(InputError, match="640x480"):
        ViewSession(big, big, data["calib"], store)
    session = ViewSession(data["left"], data["right"], data["calib"], store, settings=SETTINGS)
    with pytest.raises(InputError, match="frame position"):
        session.frame(3)
    with pytest.raises(InputError, match="side"):
        session.frame_png(0, "middle")


# ---------------------------------------------------------------------- epipolar curve
def test_the_epipolar_curve_passes_through_the_true_match(served):
    """The rig's exact projections of 3D points: the curve of the left pixel passes through
    the right pixel within 0.02 px (the radial model is exact in direction; what remains is
    the linear interpolation of the remap table between samples 0.1 px apart)."""
    rig, session = served["rig"], served["session"]
    points = np.array([[0.0, 0.0, 0.8], [-0.25, 0.15, 1.6], [0.12, -0.08, 0.6], [0.1, 0.3, 2.5]])
    for xyz, left_uv, right_uv in zip(points, rig.project("left", points),
                                      rig.project("right", points)):
        curve = epipolar_curve(session.calibration, session.prepared().rectification, left_uv,
                               min_distance_m=0.3, max_distance_m=3.0, samples=400)
        seg_a, seg_b = curve.right_uv[:-1], curve.right_uv[1:]
        ab = seg_b - seg_a
        t = np.clip(np.einsum("ij,ij->i", right_uv - seg_a, ab) / np.einsum("ij,ij->i", ab, ab),
                    0, 1)
        gap = np.linalg.norm(seg_a + t[:, None] * ab - right_uv, axis=1)
        assert gap.min() < 0.02, (xyz, gap.min())
        # ... and at the true depth: the depth of the closest sample is within 2 %.
        nearest = int(np.argmin(np.linalg.norm(curve.right_uv - right_uv, axis=1)))
        assert abs(curve.depth_m[nearest] / xyz[2] - 1) < 0.02
    status, doc, _ = _request(served["server"], "GET", "/api/epipolar?frame=0&u=320&v=240")
    assert status == 200 and len(doc["right_uv"]) == len(doc["depth_m"]) > 10
    assert doc["depth_m"][0] > doc["depth_m"][-1]  # from far to near


def test_the_epipolar_curve_refuses_bad_input(served):
    session = served["session"]
    rect = session.prepared().rectification
    with pytest.raises(InputError, match="inside the 640x480"):
        epipolar_curve(session.calibration, rect, (700, 10), min_distance_m=0.3, max_distance_m=3)
    with pytest.raises(InputError, match="two numbers"):
        epipolar_curve(session.calibration, rect, "ab", min_distance_m=0.3, max_distance_m=3)
    with pytest.raises(InputError, match="min distance"):
        epipolar_curve(session.calibration, rect, (10, 10), min_distance_m=3, max_distance_m=1)


# ---------------------------------------------------------------------- the command
def test_view_help_ends_with_examples():
    res = CliRunner().invoke(main, ["view", "--help"])
    assert res.exit_code == 0
    assert res.output.rstrip().splitlines()[-1].strip().startswith("uwrange view ")


def test_view_refuses_a_port_in_use_and_a_missing_calibration(data, tmp_path, served):
    res = CliRunner().invoke(main, ["view", str(data["left"]), str(data["right"]), "--calib",
                                    str(data["calib"]), "--out", str(tmp_path / "o"),
                                    "--no-browser", "--port", str(served["server"].port)])
    assert res.exit_code == 2 and "in use" in res.output and "Traceback" not in res.output
    res = CliRunner().invoke(main, ["view", str(data["left"]), str(data["right"]), "--calib",
                                    str(tmp_path / "none.yaml"), "--no-browser"])
    assert res.exit_code == 2 and "calibration" in res.output
    res = CliRunner().invoke(main, ["view", str(data["left"]), str(data["right"]), "--calib",
                                    str(data["calib"]), "--host", "192.0.2.77", "--no-browser",
                                    "--out", str(tmp_path / "o")])
    assert res.exit_code == 2 and "address of this machine" in res.output


def _start_view(data, out, cwd, *extra):
    """``uwrange view`` as a real process; it and the URL it printed (None when none came)."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "uwrange", "view", str(data["left"]), str(data["right"]),
         "--calib", str(data["calib"]), "--out", str(out), "--no-browser", *extra],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env=dict(os.environ, PYTHONPATH=str(ROOT)), cwd=cwd)
    url, deadline = None, time.monotonic() + 60
    while url is None and time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        if line.startswith("open http://127.0.0.1:"):
            url = line.split()[1]
    return proc, url


def _interrupt(proc):
    """Ctrl-C the process: its (stdout, stderr) once it has ended (killed after 60 s)."""
    try:
        proc.send_signal(signal.SIGINT)
        return proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()


@pytest.mark.slow  # a real process: start-up, the calibration's tables, a measurement (5-7 s)
def test_ctrl_c_stops_the_server_cleanly_and_keeps_the_list(data, tmp_path):
    out = tmp_path / "list"
    proc, url = _start_view(data, out, tmp_path, "--min-distance", "0.3", "--max-distance", "3")
    try:
        assert url, "no URL printed"
        port, token = int(url.split(":")[2].split("/")[0]), url.split("token=")[1]
        server = type("S", (), {"port": port, "token": token})
        status, rec, _ = _request(server, "POST", "/api/measure",
                                  body={"frame": 0, "left": [list(FROM_UV), list(TO_UV)]})
        assert status == 200
    finally:
        stdout, stderr = _interrupt(proc)
    assert proc.returncode == 0, stderr
    assert "stopped; 1 measurements" in stdout and "Traceback" not in stderr
    assert json.loads((out / "lengths.jsonl").read_text()) == {"frame": 0, **rec["result"]}
    assert not [p.name for p in tmp_path.iterdir() if p.name.endswith((".tmp", ".lock"))]


def test_stop_waits_for_work_in_progress_and_refuses_new_requests(data, tmp_path):
    """A request (here: a held ``working()`` block) keeps :meth:`stop` waiting; once stopping,
    a new request is refused with 503 and a message, and nothing is measured."""
    session = ViewSession(data["left"], data["right"], data["calib"],
                          MeasurementStore(tmp_path / "list"), settings=SETTINGS)
    server = ViewServer(session)
    server.serve_in_thread()
    entered, release = threading.Event(), threading.Event()

    def hold():
        with session.working():
            entered.set()
            release.wait(30)

    holder = threading.Thread(target=hold)
    holder.start()
    try:
        assert entered.wait(30) and session.busy()
        assert session.stop(timeout_s=0.05) is False  # the held block still runs
        status, doc, _ = _request(server, "POST", "/api/measure",
                                  body={"frame": 0, "left": [list(FROM_UV), list(TO_UV)]})
        assert status == 503 and "stopping" in doc["error"] and "uwrange view" in doc["error"]
        with pytest.raises(SessionStopping, match="stopping"):
            with session.working():
                pass
    finally:
        release.set()
        holder.join(30)
        server.shutdown()
        server.server_close()
    assert session.stop(timeout_s=30) is True and not session.busy()
    assert session.measurements() == []


@pytest.mark.slow  # a real process, stopped while it builds its tables (3-5 s)
def test_ctrl_c_during_the_warm_up_stops_cleanly(data, tmp_path):
    """Ctrl-C at once after start-up, while the calibration's tables and the model are being
    built in a background thread: a clean exit 0, not std::terminate (exit -6)."""
    proc, url = _start_view(data, tmp_path / "list", tmp_path)
    stdout, stderr = _interrupt(proc)
    assert url and proc.returncode == 0, stderr
    assert "stopped; 0 measurements" in stdout and "Traceback" not in stderr


def test_folders_are_stepped_frame_by_frame(data, tmp_path):
    """Two folders of two pairs (the pair and its mirror image): each frame served and
    measured on its own pixels, the frame index saved with the measurement."""
    for side in ("left", "right"):
        (tmp_path / side).mkdir()
        image = read_image(data[side])
        cv2.imwrite(str(tmp_path / side / f"{side}_0000.png"), image)
        cv2.imwrite(str(tmp_path / side / f"{side}_0001.png"), image[::-1].copy())
    session = ViewSession(tmp_path / "left", tmp_path / "right", data["calib"],
                          MeasurementStore(tmp_path / "list"), settings=SETTINGS)
    assert session.frame_indices == (0, 1) and session.info()["frames"] == [0, 1]
    second = cv2.imdecode(np.frombuffer(session.frame_png(1, "left"), np.uint8), cv2.IMREAD_COLOR)
    assert np.array_equal(second, read_image(data["left"])[::-1])
    flipped = (FROM_UV[0], SIZE[1] - 1 - FROM_UV[1])
    record = session.measure(1, [list(flipped)])
    assert record["frame"] == 1 and record["result"]["left_uv"] == list(flipped)
    saved = json.loads((tmp_path / "list" / "points.jsonl").read_text())
    assert saved["frame"] == 1


def test_click_a_target_measures_it_as_measure_target_at(served):
    """The pipe under (321, 250): the pipeline's --target-at distance (within 3 % of the
    truth median depth over the pipe, 0.80 m: the bundled model and ROI matching at
    640x480) and its outline on the raw left image (its pixels mostly on the true mask)."""
    server = served["server"]
    status, found, _ = _request(server, "POST", "/api/target", body={"frame": 0, "at": [321, 250]})
    assert status == 200, found
    truth = json.loads((SCENE / "truth.json").read_text())["target"]["median_depth_m"]
    assert found["target"]["reliable"] and abs(found["target"]["depth_m"] / truth - 1) < 0.03
    mask = cv2.resize(cv2.imread(str(SCENE / "target_mask.png"), cv2.IMREAD_GRAYSCALE), SIZE,
                      interpolation=cv2.INTER_NEAREST) > 0
    drawn = np.zeros(mask.shape, np.uint8)
    cv2.fillPoly(drawn, [np.round(np.array(p)).astype(np.int32) for p in found["outline"]], 1)
    assert (drawn.astype(bool) & mask).sum() / drawn.sum() > 0.8
    status, doc, _ = _request(server, "POST", "/api/target", body={"frame": 0, "at": [40, 30]})
    assert status == 422 and "no measurable disparity" in doc["error"]
    status, doc, _ = _request(server, "POST", "/api/target", body={"frame": 0, "at": [900, 30]})
    assert status == 400 and "inside the 640x480" in doc["error"]


def test_videos_are_stepped_frame_by_frame(data, tmp_path):
    """Two 3-frame MJPG videos: three frames, each read on demand by its index (the video
    decoded from its start), the third one the third frame written."""
    paths = {}
    for side in ("left", "right"):
        paths[side] = tmp_path / f"{side}.avi"
        writer = cv2.VideoWriter(str(paths[side]), cv2.VideoWriter_fourcc(*"MJPG"), 5.0, SIZE)
        assert writer.isOpened()
        image = read_image(data[side])
        for k in range(3):
            writer.write(np.roll(image, 40 * k, axis=1))
        writer.release()
    session = ViewSession(paths["left"], paths["right"], data["calib"],
                          MeasurementStore(tmp_path / "list"), settings=SETTINGS)
    assert session.frame_indices == (0, 1, 2) and session.source_kind == "video"
    index, left, _, label, _ = session.frame(2)
    assert index == 2 and label == str(paths["left"])
    expected = np.roll(read_image(data["left"]), 80, axis=1)
    # MJPG is lossy: the frame matches what was written to within JPEG error, not another one.
    assert np.abs(left.astype(int) - expected).mean() < 4
    assert np.abs(left.astype(int) - read_image(data["left"])).mean() > 10


@pytest.mark.slow  # the command's own tables, then the view's (about 6 s)
def test_a_length_out_folder_opens_for_review(data, tmp_path):
    out = tmp_path / "run"
    res = CliRunner().invoke(main, [
        "length", str(data["left"]), str(data["right"]), "--calib", str(data["calib"]),
        "--from", f"{FROM_UV[0]},{FROM_UV[1]}", "--to", f"{TO_UV[0]},{TO_UV[1]}",
        "--min-distance", "0.3", "--max-distance", "3", "--out", str(out), "--json"])
    assert res.exit_code == 0, res.output
    cli = json.loads(res.stdout)["lengths"][0]
    session = ViewSession(data["left"], data["right"], data["calib"], MeasurementStore(out),
                          settings=SETTINGS)
    assert session.restore() == 1
    (record,) = session.measurements()
    assert record["kind"] == "length" and record["left"] == [list(FROM_UV), list(TO_UV)]
    assert record["result"]["length_m"] == cli["length_m"]
    # A change in the view rewrites the lists and keeps the command's other outputs.
    kept = {p.name: p.read_bytes() for p in out.iterdir() if p.suffix in (".png", ".json")}
    session.update(record["id"], label="reviewed", relabel=True)
    assert {p.name: p.read_bytes() for p in out.iterdir() if p.name in kept} == kept
    assert json.loads((out / "lengths.jsonl").read_text())["label"] == "reviewed"


def test_a_folder_of_other_images_is_not_measured_again(data, tmp_path):
    folder = tmp_path / "list"
    first = ViewSession(data["left"], data["right"], data["calib"], MeasurementStore(folder),
                        settings=SETTINGS)
    first.measure(0, [list(FROM_UV)])
    assert json.loads((folder / "view.json").read_text())["left"] == str(data["left"])
    swapped = ViewSession(data["right"], data["left"], data["calib"], MeasurementStore(folder),
                          settings=SETTINGS)
    with pytest.raises(InputError, match="measured on"):
        swapped.restore()
    again = ViewSession(data["left"], data["right"], data["calib"], MeasurementStore(folder),
                        settings=SETTINGS)
    assert again.restore() == 1
    (folder / "view.json").write_text("{broken")
    with pytest.raises(InputError, match="unreadable view.json"):
        ViewSession(data["left"], data["right"], data["calib"], MeasurementStore(folder),
                    settings=SETTINGS).restore()
