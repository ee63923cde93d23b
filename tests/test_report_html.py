"""The HTML report pages, rendered by a real headless Chromium (Debian's package; .ci/run
installs it), with the key numbers found in the rendered DOM and the charts in the pixels."""

from __future__ import annotations

import shutil
import subprocess

import cv2
import numpy as np
import pytest

from test_report import synthetic_views
from uwrange.calib.report import write_report
from uwrange.calib.zhang import calibrate_views
from uwrange.errors import InputError
from uwrange.viz.html import Image, Section, Table, build_page, measurement_page, png_bytes, write_page

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
needs_chromium = pytest.mark.skipif(CHROMIUM is None, reason="chromium not installed "
                                    "(apt-get install chromium; .ci/run does it)")


def _chromium(*args: str) -> subprocess.CompletedProcess:
    # --no-sandbox: CI runs as root, where Chromium's sandbox refuses to start.
    return subprocess.run([CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu",
                           "--hide-scrollbars", *args], capture_output=True, text=True,
                          timeout=120, check=True)


@needs_chromium
def test_calibration_page_in_chromium(tmp_path):
    result = calibrate_views(synthetic_views(0.2, seed=0, n_views=8), prune_k=None)
    write_report(result, tmp_path / "rep")
    page = tmp_path / "rep" / "report.html"
    dom = _chromium("--dump-dom", page.as_uri()).stdout
    c = result.calibration
    for text in (f"<td>{c.rms_px['stereo']:.3f}</td>", f"<td>{c.rms_px['left']:.3f}</td>",
                 f"<td>{1e3 * c.baseline_m:.3f}</td>", "Per-view errors", "Depth error vs distance"):
        assert text in dom, text
    assert dom.count("<img") == 8
    shot = tmp_path / "shot.png"
    _chromium(f"--screenshot={shot}", "--window-size=1400,3000", page.as_uri())
    img = cv2.imread(str(shot))
    assert img is not None and img.shape[:2] == (3000, 1400)
    # The per-view chart's left-camera bars (Okabe-Ito blue #0072B2, BGR 178 114 0) are on the
    # screen: the inline PNGs were decoded, not shown as broken images.
    blue = (np.abs(img.astype(int) - (178, 114, 0)).sum(axis=2) < 30)
    assert blue.sum() > 500


MEASURE_DOC = {
    "format": "uwrange-measure/1", "left": "l.png", "right": "r.png",
    "made_by": {"software": "uwrange", "version": "0.1.0", "created_utc": "2025-01-01T00:00:00+00:00"},
    "calibration": {"path": "water.yaml", "medium": "water", "refraction_model": "watercal",
                    "focal_px": 1210.5, "baseline_m": 0.0601, "image_size": [1280, 960]},
    "matching": "roi", "matched_area_fraction": 0.21, "speedup": 3.1,
    "targets": [{"id": 1, "depth_m": 0.8123, "uncertainty_m": 0.0042, "range_m": 0.8311,
                 "size_m": [0.31, 0.12], "valid_fraction": 0.93, "valid_px": 40211,
                 "reliable": True, "reason": ""}],
    "timing_ms": {"rectify": 8.0, "segment": 31.0, "match": 40.0, "range": 2.0, "total": 81.0},
    "warnings": ["target 1 touches the image border"],
}


@needs_chromium
def test_measurement_page_in_chromium(tmp_path):
    overlay = tmp_path / "overlay.png"
    overlay.write_bytes(png_bytes(np.full((60, 80, 3), (0, 200, 255), np.uint8)))
    page = write_page(tmp_path / "m.html", measurement_page(MEASURE_DOC, images={"overlay": overlay}))
    dom = _chromium("--dump-dom", page.as_uri()).stdout
    for text in ("<td>812.3</td>", "<td>4.2</td>", "<td>60.1</td>", "310.0 x 120.0",
                 "touches the image border", "<td class=\"num\">81</td>"):
        assert text in dom, text
    assert dom.count("<img") == 2                      # overlay + timing chart


def test_page_building_and_errors(tmp_path):
    page = build_page("t <&>", [Section("s", paragraphs=("a < b",),
                                        tables=(Table(("k", "v"), (("x", 1.5), ("n", 3))),),
                                        images=(Image(png_bytes(np.zeros((4, 4), np.uint8))),))])
    assert "t &lt;&amp;&gt;" in page and "a &lt; b" in page and '<td class="num">1.5</td>' in page
    assert "src=\"data:image/png;base64,iVBOR" in page and "http" not in page.split("<body>")[1]
    with pytest.raises(InputError, match="cells in table row 0"):
        Table(("a", "b"), (("x",),))
    with pytest.raises(InputError, match="PNG signature"):
        Image(b"GIF89a")
    with pytest.raises(InputError, match="uint8"):
        png_bytes(np.zeros((4, 4), np.float32))
    with pytest.raises(InputError, match="measure document"):
        measurement_page({"targets": []})
    (tmp_path / "x.jpg").write_bytes(b"\xff\xd8\xff")
    with pytest.raises(InputError, match="not a PNG"):
        measurement_page(MEASURE_DOC, images={"overlay": tmp_path / "x.jpg"})
    with pytest.raises(InputError, match="overlay image"):
        measurement_page(MEASURE_DOC, images={"overlay": tmp_path / "missing.png"})
