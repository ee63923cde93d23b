"""uwrange view's page in a real browser: headless Chromium driven by Selenium.

The bundled pair ``calib_data/scenes/water_0.80`` (1280x960) with the exact calibration of the
rig its ``truth.json`` records (radial model). Two real clicks at known left pixels (the view
pinned at 1 screen px per image px, so a click lands on an exact pixel) must give the length
that ``uwrange length`` gives on those pixels; the saved list must come back on a reload and
in a reopened run; a request without the token and a path outside the given files are
refused in the browser too. The click-to-number times of 20 lengths are printed (measured,
not asserted; docs/view.md).

Needs ``chromium`` and ``chromedriver`` (Debian: ``apt-get install chromium chromium-driver``;
``.ci/run`` installs them) and ``selenium``; skips cleanly without them. Selenium Manager is
kept offline: the driver is the system's, nothing is downloaded.
"""

from __future__ import annotations

import json
import os
import shutil
import statistics

import pytest
from click.testing import CliRunner
from conftest import CALIB_DATA, require

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
CHROMEDRIVER = shutil.which("chromedriver")
try:
    import selenium  # noqa: F401
    HAVE_SELENIUM = True
except ImportError:
    HAVE_SELENIUM = False

pytestmark = [
    pytest.mark.slow,  # a browser start and the full-size tables: about 20 s on 2 cores
    pytest.mark.skipif(not (CHROMIUM and CHROMEDRIVER and HAVE_SELENIUM),
                       reason="needs chromium, chromedriver and selenium (apt-get install "
                              "chromium chromium-driver; pip install selenium; .ci/run does it)"),
]

SCENE = CALIB_DATA / "scenes" / "water_0.80"
# Two points on the pipe's surface along its axis, raw left pixels, 0.8 m away.
FROM_UV, TO_UV = (620, 300), (663, 700)
RANGE = ["--min-distance", "0.3", "--max-distance", "3"]


@pytest.fixture(scope="module")
def calib(tmp_path_factory):
    from uwrange.calib.file import write_calibration
    from uwrange.synth.rig import rig_from_dict
    from uwrange.synth.truth import truth_water_calibration

    require(SCENE)
    rig = rig_from_dict(json.loads((SCENE / "truth.json").read_text())["rig"])
    # Boards at 0.5-1.0 m, as `calibrate` records them: the pipe at 0.8 m lies inside.
    return write_calibration(truth_water_calibration(rig).replace(board_depth_m=(0.5, 1.0)),
                             tmp_path_factory.mktemp("calib") / "calib.yaml")


def _serve(calib, folder):
    from uwrange.view import MeasurementStore, ViewServer, ViewSession, ViewSettings

    session = ViewSession(SCENE / "left.jpg", SCENE / "right.jpg", calib,
                          MeasurementStore(folder),
                          settings=ViewSettings(min_distance_m=0.3, max_distance_m=3.0))
    session.restore()
    session.prepared()
    server = ViewServer(session)
    server.serve_in_thread()
    return server


@pytest.fixture(scope="module")
def server(calib, tmp_path_factory):
    srv = _serve(calib, tmp_path_factory.mktemp("list") / "view")
    yield srv
    srv.shutdown()
    srv.server_close()


@pytest.fixture(scope="module")
def browser():
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    os.environ["SE_OFFLINE"] = "true"  # Selenium Manager: never download a driver or browser
    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    for arg in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                "--window-size=1600,1000", "--force-device-scale-factor=1"):
        options.add_argument(arg)
    driver = webdriver.Chrome(service=Service(CHROMEDRIVER), options=options)
    yield driver
    driver.quit()


def _wait(driver, script, timeout=60):
    from selenium.webdriver.support.ui import WebDriverWait

    return WebDriverWait(driver, timeout, poll_frequency=0.05).until(
        lambda d: d.execute_script(script))


def _open(driver, url):
    driver.get(url)
    _wait(driver, "return document.body.dataset.ready === '1'")


def _click_length(driver, a, b, label=None):
    """Pin the left view at 1 px per px with ``a`` under a viewport point; click a and b."""
    from selenium.webdriver.common.actions.action_builder import ActionBuilder

    if label is not None:
        box = driver.find_element("id", "label")
        box.clear()
        box.send_keys(label)
    left, top, width, _ = driver.execute_script("return uwrangeTest.rect('left')")
    x0, y0 = int(left + width / 2), int(top + 40)
    driver.execute_script("uwrangeTest.pin('left', 1, arguments[0], arguments[1], arguments[2],"
                          " arguments[3])", a[0], a[1], x0, y0)
    count = driver.execute_script("return window.uwrangeLatencies.length")
    for u, v in (a, b):
        actions = ActionBuilder(driver)
        actions.pointer_action.move_to_location(x0 + u - a[0], y0 + v - a[1]).click()
        actions.perform()
    _wait(driver, f"return window.uwrangeLatencies.length > {count}")
    return driver.execute_script("return window.uwrangeLatencies.slice(-1)[0]")


def _cli_length(calib, a, b):
    from uwrange.cli import main

    res = CliRunner().invoke(main, ["length", str(SCENE / "left.jpg"), str(SCENE / "right.jpg"),
                                    "--calib", str(calib), "--from", f"{a[0]},{a[1]}",
                                    "--to", f"{b[0]},{b[1]}", "--json", *RANGE])
    assert res.exit_code == 0, res.output
    return json.loads(res.stdout)["lengths"][0]


def test_the_page_loads_the_bundled_pair(server, browser):
    _open(browser, server.url)
    size = browser.execute_script("return [leftView.image.width, leftView.image.height, "
                                  "rightView.image.width, rightView.image.height]")
    assert size == [1280, 960, 1280, 960]
    assert browser.find_element("id", "status").text == "ready"
    assert browser.find_element("id", "left-name").text == "left.jpg"


def test_two_clicks_give_the_length_of_uwrange_length(server, browser, calib):
    _open(browser, server.url)
    _click_length(browser, FROM_UV, TO_UV, label="pipe axis")
    record = browser.execute_script("return state.current")
    assert record["left"] == [list(FROM_UV), list(TO_UV)]  # the clicks landed on those pixels
    cli = _cli_length(calib, FROM_UV, TO_UV)
    assert record["result"]["length_m"] == cli["length_m"]
    assert record["result"]["length_uncertainty_m"] == cli["length_uncertainty_m"]
    assert [e["right_uv"] for e in record["result"]["ends"]] == [e["right_uv"] for e in cli["ends"]]
    shown = browser.find_element("id", "value").text
    assert shown.startswith(f"{1000 * cli['length_m']:.1f}")
    assert f"± {1000 * cli['length_uncertainty_m']:.1f} mm" in shown
    assert "accepted" in browser.find_element("id", "result").text
    assert "inside / inside" in browser.find_element("id", "result").text


def test_the_saved_list_reloads(server, browser, calib, tmp_path):
    _open(browser, server.url)
    _click_length(browser, (600, 400), (640, 600), label="second")
    rows = [r.text for r in browser.find_elements("css selector", "#rows tr")]
    labels = browser.execute_script(
        "return [...document.querySelectorAll('#rows input')].map(i => i.value)")
    browser.refresh()
    _wait(browser, "return document.body.dataset.ready === '1'")
    assert [r.text for r in browser.find_elements("css selector", "#rows tr")] == rows
    assert browser.execute_script(
        "return [...document.querySelectorAll('#rows input')].map(i => i.value)") == labels
    # A new run on a copy of the folder: measured again, the same rows.
    copy = tmp_path / "copy"
    shutil.copytree(server.session.store.path, copy)
    again = _serve(calib, copy)
    try:
        _open(browser, again.url)
        assert [r.text for r in browser.find_elements("css selector", "#rows tr")] == rows
        assert "pipe axis" in labels and "second" in labels
    finally:
        again.shutdown()
        again.server_close()


def test_the_browser_is_refused_without_the_token_or_outside_the_files(server, browser):
    base = server.url.split("?")[0]
    browser.get(base + "api/info")
    assert "expected the token of this run" in browser.find_element("tag name", "body").text
    browser.get(base + "calib.yaml?token=" + server.token)
    assert "expected one of the page's addresses" in browser.find_element("tag name", "body").text
    _open(browser, server.url)
    status = browser.execute_async_script(
        "const done = arguments[0]; fetch('/api/measurements').then(r => done(r.status));")
    assert status == 403


def test_click_to_number_latency(server, browser, calib, capsys):
    """Median of 20 click-to-number times (the second click to the number on the page)."""
    _open(browser, server.url)
    times = [_click_length(browser, (610 + i, 280 + 5 * i), (655 + i, 650 + 5 * i))
             for i in range(20)]
    served = browser.execute_script("return window.uwrangeServerMs.slice(-20)")
    assert len(times) == len(served) == 20
    assert all(t > s["request"] >= s["measure"] + s["save"] - 0.2 for t, s in zip(times, served))
    median = {k: statistics.median(s[k] for s in served) for k in ("measure", "save", "request")}
    with capsys.disabled():
        print(f"\nuwrange view click-to-number on the 1280x960 pair: median "
              f"{statistics.median(times):.0f} ms (min {min(times):.0f}, max {max(times):.0f}); "
              f"server medians: measure_length {median['measure']:.0f} ms, save "
              f"{median['save']:.0f} ms, request {median['request']:.0f} ms; 20 lengths; "
              f"load average {os.getloadavg()[0]:.1f}")
