"""--offset on the commands that read two free-running videos: refused where it means nothing.

The pairing itself is tested on real video files in tests/test_sequence_sources.py.
"""

import pytest
from click.testing import CliRunner

from uwrange.cli import main

from conftest import CALIB_DATA, require


@pytest.mark.parametrize("command, message", [
    ("measure", "expected a sequence"),
    ("length", "expected two videos"),
])
def test_offset_with_two_images_is_one_line_exit_2(command, message, tmp_path):
    d = require(CALIB_DATA / "scenes" / "water_0.80")
    calib = tmp_path / "c.yaml"
    from uwrange.bench.truth import read_truth, rig_from_truth, truth_calibration
    from uwrange.calib.file import write_calibration

    write_calibration(truth_calibration(rig_from_truth(read_truth(d))), calib)
    args = [command, str(d / "left.jpg"), str(d / "right.jpg"), "--calib", str(calib),
            "--offset", "2"]
    if command == "length":
        args += ["--from", "600,300", "--to", "660,700"]
    res = CliRunner().invoke(main, args)
    assert res.exit_code == 2, res.output
    assert message in res.output and len(res.output.strip().splitlines()) == 1


@pytest.mark.parametrize("value", ["two", "nan"])
def test_offset_must_be_a_number_or_auto(value):
    res = CliRunner().invoke(main, ["measure", "a.avi", "b.avi", "--offset", value])
    assert res.exit_code == 2 and "--offset" in res.output
