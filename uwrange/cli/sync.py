"""``uwrange sync``: the time offset of two free-running videos (flash, sound, image), its drift."""

from __future__ import annotations

import click

from uwrange.cli.options import echo_json, examples, guarded, json_option, output_file
from uwrange.io.progress import Progress

__all__ = ["sync"]


def _summary(result) -> str:
    lines = [f"offset: right frame i {result.offset_frames:+.3f} shows left frame i "
             f"({result.offset_s * 1e3:+.1f} ms at {result.fps:g} fps), method {result.method}, "
             f"confidence {result.confidence:.2f}"]
    for est in result.estimates:
        lines.append(f"  {est.method}: {est.offset_frames:+.3f} frames (confidence "
                     f"{est.confidence:.2f})")
    if result.drift is not None:
        d = result.drift
        lines.append(f"drift: {d['offset_frames_start']:+.3f} at left frame "
                     f"{d['left_frames'][0]:.0f}, {d['offset_frames_end']:+.3f} at "
                     f"{d['left_frames'][1]:.0f}: {d['drift_ppm']:+.0f} ppm, "
                     f"{d['drift_frames_per_minute']:+.3f} frames per minute"
                     + ("" if d["significant"] else " (within the noise: not applied)"))
    if result.geometry is not None:
        g = result.geometry
        cells = ", ".join(f"{o:+.2f}: {r:.2f} px" for o, r in
                          zip(g.offsets_frames, g.vertical_rms_px))
        verdict = "accepted" if g.accepts(result.offset_frames) else "NOT accepted"
        lines.append(f"geometry: vertical residual of {g.features} moving features at offsets "
                     f"{cells}: {verdict}")
    lines += [f"warning: {w}" for w in result.warnings]
    return "\n".join(lines)


@click.command(epilog=examples(
    "uwrange sync left.mp4 right.mp4 --json",
    "uwrange sync left.mp4 right.mp4 --calib rig.yaml -o offset.json"))
@guarded()
@click.argument("left_video", type=click.Path(dir_okay=False))
@click.argument("right_video", type=click.Path(dir_okay=False))
@click.option("--calib", type=click.Path(dir_okay=False), default=None,
              help="The rig's calibration: check the offset by the vertical residual of moving "
                   "features after rectification (chosen offset and its neighbours).")
@click.option("--max-offset", type=click.IntRange(1, None), default=None,
              help="Largest |offset| searched, frames [default: half the shorter video].")
@click.option("--no-audio", is_flag=True, help="Do not use the sound tracks.")
@click.option("-o", "--output", type=click.Path(dir_okay=False), default=None,
              callback=output_file, help="Also write the JSON document to this file.")
@json_option("Print the JSON document on stdout.")
def sync(left_video, right_video, calib, max_offset, no_audio, output, as_json):
    """Offset of RIGHT_VIDEO against LEFT_VIDEO: right frame i + offset shows left frame i.

    From a flash or LED in view of both cameras, from the sound tracks (with PyAV), and from
    the image itself (frame-to-frame change, cross-correlated); with the drift between the
    start and the end of the recording. docs/sync.md.

    \b
    Examples:
      uwrange sync dive/left.mp4 dive/right.mp4
      uwrange sync left.avi right.avi --calib calib.yaml --json -o sync.json
    """
    from uwrange.calib.file import read_calibration
    from uwrange.io.formats import write_json
    from uwrange.sync.run import sync_videos

    calibration = None if calib is None else read_calibration(calib)
    with Progress("reading videos", unit="frames") as progress:
        result = sync_videos(left_video, right_video, calibration=calibration,
                             max_offset=max_offset, audio=not no_audio, progress=progress)
    doc = result.as_dict()
    if output is not None:
        write_json(output, doc)
    if as_json:
        echo_json(doc, indent=2)
    else:
        click.echo(_summary(result))
