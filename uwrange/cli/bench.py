"""``uwrange bench [DATASET_DIR]``: speed and accuracy against ground truth."""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

import click

from uwrange.cli.options import NameList, echo_json, examples, guarded, json_option, output_folder
from uwrange.io.progress import Progress
from uwrange.stereo.matching import MATCHER_MODES

__all__ = ["bench"]

DEFAULT_ROOT = Path("calib_data")


def _expected_steps(root: Path, options) -> int:
    """Progress messages run_bench will send: 2 calibrations, one per scene, one per matcher
    mode, one for the dataset section; with --calib one per folder (for the ETA; the count
    only has to be close)."""
    if options.scenes_calibration is not None:
        from uwrange.bench.stream import is_sequence_folder

        if is_sequence_folder(root):
            return options.repeats  # a rendered sequence: one message per pass
        return sum(1 for p in root.iterdir() if p.is_dir())
    bundled = all((root / d).is_dir() for d in ("air", "water", "scenes"))
    n = 0
    if bundled and {"paper", "speed", "stream"} & set(options.sections):
        n += 2
        if "paper" in options.sections:
            n += sum(1 for p in (root / "scenes").iterdir() if (p / "truth.json").is_file())
        if "speed" in options.sections:
            n += len(options.modes)
        if "stream" in options.sections:
            n += options.repeats
    if bundled and "lengths" in options.sections:
        # three calibrations, the rendered set (when calib_data has no lengths/), its scenes
        n += 3 + (0 if (root / "lengths").is_dir() else 14) + 14
    return n + ("datasets" in options.sections)


@click.command("bench", epilog=examples(
    "uwrange bench --section paper --out bench_out",
    "uwrange bench --calib water.yaml my_scenes"))
@guarded()
@click.argument("dataset_dir", required=False, type=click.Path(file_okay=False, path_type=Path))
@click.option("--repeats", type=click.IntRange(1, 100), default=3, show_default=True,
              help="Timed runs per configuration, after one warm-up.")
@click.option("--modes", default="sgbm3way,sgbm,bm", show_default=True,
              type=NameList(MATCHER_MODES, "matcher modes"),
              help="Matcher modes of the speed section (comma-separated; hh and hh4 are slow).")
@click.option("--section", "sections", multiple=True, type=click.Choice(["paper", "speed", "datasets", "lengths", "stream"]),
              help="Run only these sections (repeatable); default paper, speed and datasets "
                   "(lengths: rendered known lengths, uwrange against the OpenCV glue; stream: "
                   "a 48-frame folder stream's frames per second against the glue; both only "
                   "when named).")
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path),
              callback=output_folder, help="Write bench.json, plots and the calibrations here.")
@click.option("--calib", "calib_path", type=click.Path(dir_okay=False, path_type=Path),
              help="Time every scene folder of DATASET_DIR (left.jpg + right.jpg) with this "
                   "calibration against the plain OpenCV glue, and nothing else.")
@click.option("--masks", "use_masks", is_flag=True,
              help="With --calib: each folder's target_mask.png as the target, not the model's.")
@json_option("Print the report as JSON on stdout.")
def bench(dataset_dir, repeats, modes, sections, out_dir, calib_path, use_masks, as_json) -> None:
    """Benchmark on DATASET_DIR (default: ./calib_data, the bundled data).

    On a calib_data-like folder (air/, water/, scenes/) it calibrates, reproduces the paper's
    Tables 3-4 with our refraction models as extra rows, times ROI vs full-frame matching and
    evaluates disparity/depth metrics; on any other folder (Middlebury, KITTI or rendered
    layout) it evaluates the metrics only. With --calib it times your own scenes (one folder
    per pair) against the OpenCV glue, or a rendered sequence (uwrange synth
    sequence) streamed with and without the carry-over, judged by its truth. --section lengths measures rendered known lengths
    (scale bars, fish-like bodies) with uwrange and with the plain OpenCV glue;
    --section stream times a 48-frame folder stream of the water scenes (frames per second,
    uwrange's sequence path against the glue in one process).

    \b
    Examples:
      uwrange bench --out bench_out
      uwrange bench --section lengths --out lengths_out
    """
    from uwrange.bench.options import BenchOptions
    from uwrange.bench.run import format_report, run_bench, write_plots
    from uwrange.errors import DatasetError, InputError
    from uwrange.io.formats import write_json
    from uwrange.viz.html import bench_page, write_page

    root = dataset_dir or DEFAULT_ROOT
    if not root.is_dir():
        raise DatasetError(f"expected a dataset folder, {root} does not exist (run from the repo "
                           "root for the bundled calib_data, or pass DATASET_DIR)")
    if use_masks and calib_path is None:
        raise InputError("expected --masks with --calib FILE (it times scene folders with that "
                         "calibration), got --masks alone")
    if calib_path is not None and sections:
        raise InputError("expected --calib without --section: --calib times the scene folders "
                         "and runs no other section")
    options = BenchOptions(repeats=repeats, modes=modes,
                           sections=tuple(sections) or BenchOptions().sections,
                           scenes_calibration=calib_path, use_masks=use_masks)
    work = Path(tempfile.mkdtemp(prefix="uwrange-bench-")) if out_dir is None else out_dir
    steps = Progress("bench", _expected_steps(root, options), unit="steps", min_interval_s=0)
    try:
        # run_bench announces a step when it starts: the previous one is then done.
        doc = run_bench(root, work_dir=work, options=options,
                        progress=lambda msg: steps.update(1 if steps.message else 0, message=msg))
        steps.update(1)
        steps.finish()
        if out_dir is not None:
            write_json(out_dir / "bench.json", doc)
            plots = write_plots(doc, out_dir)
            write_page(out_dir / "report.html", bench_page(doc, plots=plots))
    finally:
        steps.close()
        if out_dir is None:
            shutil.rmtree(work, ignore_errors=True)
    echo_json(doc) if as_json else click.echo(format_report(doc))
