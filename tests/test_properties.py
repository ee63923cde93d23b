"""Property-based tests (hypothesis) over the command line's options and the file readers.

For any input: exit status 0, 1, 2 or 3, at most one ``uwrange:`` line, never a traceback,
never an internal error, and no file changed outside the command's output. The runs are
bounded (few examples, no deadline) so that the module stays fast; the examples are drawn
from values that people mistype (NaN, infinities, negative, huge, units in the wrong place,
text, empty) and from random bytes for the readers.
"""

import hashlib
import json
import os
import shutil
import string

import pytest
from click.testing import CliRunner

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from uwrange.calib.file import read_calibration, write_calibration  # noqa: E402
from uwrange.cli import main  # noqa: E402
from uwrange.errors import UwrangeError  # noqa: E402
from uwrange.io.images import read_image  # noqa: E402
from uwrange.pipeline.config import load_run_config  # noqa: E402
from uwrange.synth.bundle import write_scene  # noqa: E402
from uwrange.synth.rig import default_rig  # noqa: E402
from uwrange.synth.scenes import PipeSceneSpec  # noqa: E402
from uwrange.synth.truth import truth_air_calibration, truth_water_calibration  # noqa: E402

#: 12 examples per test in CI; UWRANGE_PROPERTY_EXAMPLES=300 for a long exploration (random).
_EXAMPLES = int(os.environ.get("UWRANGE_PROPERTY_EXAMPLES", "12"))
BOUNDED = settings(max_examples=_EXAMPLES, deadline=None, derandomize=_EXAMPLES <= 12,
                   suppress_health_check=[HealthCheck.function_scoped_fixture,
                                          HealthCheck.too_slow])

#: What people type into a number: numbers of every size and sign, special values, units,
#: text, separators in the wrong place.
NUMBERS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(min_value=-10**12, max_value=10**12).map(str),
    st.sampled_from(["nan", "inf", "-inf", "", " ", "1e309", "-0", "0", "1,5", "10mm", "8 cm",
                     "0x10", "1_000", "½", "１２", "--", "None"]),
    st.text(alphabet=string.printable, max_size=6),
)
LENGTHS = st.one_of(NUMBERS, st.builds(lambda v, u: f"{v}{u}", NUMBERS,
                                       st.sampled_from(["mm", "cm", "m", "km", "in", " mm", ""])))


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    root = tmp_path_factory.mktemp("prop")
    rig = default_rig((96, 72))
    write_scene(root / "s", rig.in_medium(1.34), PipeSceneSpec(0.7, "clear", seed=3),
                supersample=1)
    air = write_calibration(truth_air_calibration(rig), root / "air.yaml")
    water = write_calibration(truth_water_calibration(rig.in_medium(1.34)), root / "water.yaml")
    return {"root": root, "air": air, "water": water, "scene": root / "s"}


def _digest(folder):
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def _clean(res):
    """The command line's contract for any input."""
    assert res.exit_code in (0, 1, 2, 3), (res.exit_code, res.output)
    assert "Traceback" not in res.output, res.output
    lines = [ln for ln in res.stderr.splitlines() if ln.startswith("uwrange:")
             and "warning" not in ln]
    assert len(lines) <= 1, res.stderr
    assert "internal error" not in res.stderr, res.stderr
    if res.exit_code:
        assert len(lines) == 1, res.stderr


def _run(args):
    return CliRunner().invoke(main, [str(a) for a in args])


@BOUNDED
@given(which=st.sampled_from(["--port-distance", "--glass-thickness", "--glass-index"]),
       value=st.one_of(LENGTHS, NUMBERS),
       water=st.sampled_from([("--water", "sea"), ("--water-index", "1.34"),
                              ("--salinity", "35", "--temperature", "nan")]))
def test_refract_any_numbers(world, tmp_path_factory, which, value, water):
    """One option drawn, the others valid (so that an accepted nonsense value shows)."""
    out = tmp_path_factory.mktemp("r") / "w.yaml"
    before = _digest(world["root"])
    opts = {"--port-distance": "10mm", "--glass-thickness": "8mm", "--glass-index": "1.52",
            which: value}
    res = _run(["refract", world["air"], "-o", out, *water,
                *(x for kv in opts.items() for x in kv)])
    _clean(res)
    assert _digest(world["root"]) == before
    assert out.exists() == (res.exit_code == 0)
    if res.exit_code == 0:  # accepted: then the values written are physical ones
        water = read_calibration(out)
        assert 0 < water.port_distance_m <= 0.5 and 0 < water.port_thickness_m <= 0.05
        assert 1.3 <= water.port_glass_index <= 2.0


@BOUNDED
@given(opt=st.sampled_from(["--prune-k", "--min-views", "--jobs", "--water-index",
                            "--glass-index", "--glass-thickness"]), value=NUMBERS)
def test_calibrate_any_number_is_refused_or_runs(world, tmp_path_factory, opt, value):
    """A folder without images: every value ends cleanly (a bad one before the folder)."""
    work = tmp_path_factory.mktemp("c")
    res = _run(["calibrate", work / "none", "--corners", "10x7", "--square", "22mm", opt, value,
                "-o", work / "c.yaml"])
    _clean(res)
    assert res.exit_code == 2 and not (work / "c.yaml").exists()


@BOUNDED
@given(opt=st.sampled_from(["--min-distance", "--max-distance", "--block-size", "--every",
                            "--jobs", "--roi", "--point", "--target-at", "--start"]),
       value=NUMBERS)
def test_measure_any_option_value(world, tmp_path_factory, opt, value):
    s = world["scene"]
    out = tmp_path_factory.mktemp("m") / "out"
    before = _digest(world["root"])
    res = _run(["measure", s / "left.jpg", s / "right.jpg", "--calib", world["water"], "--mask",
                s / "target_mask.png", "--out", out, "--quiet", opt, value])
    _clean(res)
    assert _digest(world["root"]) == before  # inputs untouched, whatever happened


@BOUNDED
@given(modes=st.text(alphabet=string.ascii_lowercase + ",3 ", max_size=20),
       repeats=NUMBERS)
def test_bench_any_modes(world, modes, repeats):
    res = _run(["bench", world["root"] / "nothing", "--modes", modes, "--repeats", repeats])
    _clean(res)
    assert res.exit_code == 2


@BOUNDED
@given(which=st.sampled_from(["--distance", "--water-index", "--aim"]),
       value=st.one_of(NUMBERS, st.text(alphabet="0123456789.,-naif", max_size=8)))
def test_synth_scene_any_numbers(tmp_path_factory, which, value):
    out = tmp_path_factory.mktemp("s") / "out"
    opts = {"--distance": "0.8", "--water-index": "1.34", "--aim": "0.5,0.5", which: value}
    res = _run(["synth", "scene", out, *(x for kv in opts.items() for x in kv), "--width", "64",
                "--height", "48"])
    _clean(res)
    assert out.exists() == (res.exit_code == 0)
    if res.exit_code == 0:  # accepted: a finite distance in range, a finite medium index
        truth = json.loads((out / "truth.json").read_text())
        assert 0 < truth["target"]["nominal_distance_m"] <= 6.5
        assert 1.0 <= truth["water_index"] <= 1.8


# --- the readers -----------------------------------------------------------------------------

PNG_HEAD = b"\x89PNG\r\n\x1a\n"
JPEG_HEAD = b"\xff\xd8\xff"


@BOUNDED
@given(head=st.sampled_from([b"", PNG_HEAD, JPEG_HEAD, b"BM", b"II*\x00"]),
       body=st.binary(max_size=300))
def test_read_image_any_bytes(tmp_path_factory, head, body):
    p = tmp_path_factory.mktemp("img") / "x.png"
    p.write_bytes(head + body)
    try:
        read_image(p)
    except UwrangeError:
        pass


@BOUNDED
@given(cut=st.integers(min_value=0, max_value=4000), junk=st.binary(max_size=40))
def test_read_calibration_any_truncation(world, tmp_path_factory, cut, junk):
    text = world["water"].read_bytes()
    p = tmp_path_factory.mktemp("cal") / "c.yaml"
    p.write_bytes(text[:cut] + junk)
    try:
        read_calibration(p)
    except UwrangeError:
        pass


YAML_VALUES = st.recursive(
    st.one_of(st.none(), st.booleans(), st.floats(), st.integers(), st.text(max_size=5)),
    lambda kids: st.one_of(st.lists(kids, max_size=3),
                           st.dictionaries(st.text(max_size=8), kids, max_size=3)),
    max_leaves=8)


@BOUNDED
@given(doc=st.dictionaries(st.sampled_from(["min_distance_m", "max_distance_m", "matcher",
                                            "segmentation", "calibration", "model", "x"]),
                           YAML_VALUES, max_size=4))
def test_run_config_any_document(tmp_path_factory, doc):
    p = tmp_path_factory.mktemp("cfg") / "uwrange.yaml"
    p.write_text(json.dumps(doc))  # JSON is YAML
    try:
        load_run_config(p)
    except UwrangeError:
        pass


@BOUNDED
@given(body=st.binary(max_size=200))
def test_measure_any_image_bytes(world, tmp_path_factory, body):
    work = tmp_path_factory.mktemp("mb")
    shutil.copy(world["scene"] / "right.jpg", work / "right.jpg")
    (work / "left.jpg").write_bytes(JPEG_HEAD + body)
    before = _digest(work)
    res = _run(["measure", work / "left.jpg", work / "right.jpg", "--calib", world["water"],
                "--roi", "10,10,40,30", "--quiet"])
    _clean(res)
    assert res.exit_code == 2 and _digest(work) == before
