"""``uwrange view LEFT RIGHT --calib C``: measure points and lengths by clicking, in a browser.

Parse -> serve -> print. The page, the server and the list live in :mod:`uwrange.view`.
"""

from __future__ import annotations

import errno
from pathlib import Path

import click

from uwrange.cli.options import (
    Quantity,
    examples,
    frame_selection_options,
    working_range_options,
)

__all__ = ["view"]

#: The list's folder when --out is not given (in the working folder).
DEFAULT_OUT = "uwrange_view"


@click.command("view", epilog=examples(
    "uwrange view left.jpg right.jpg --calib water_calib.yaml",
    "uwrange view dive/left dive/right --calib c.yaml --out dive_lengths --no-browser"))
@click.argument("left", type=click.Path(path_type=Path))
@click.argument("right", type=click.Path(path_type=Path), required=False)
@click.option("--calib", "calib", type=click.Path(path_type=Path),
              help="Calibration file; default ./uwrange_calib.yaml.")
@click.option("-o", "--out", "out_dir", type=click.Path(path_type=Path, file_okay=False),
              default=DEFAULT_OUT, show_default=True,
              help="The measurement list's folder: lengths.csv/.jsonl and points.csv/.jsonl as "
                   "'uwrange length/points --out' write them, rewritten after every change; "
                   "its measurements are measured again when it exists (the job goes on).")
@click.option("--config", "config_path", type=click.Path(path_type=Path),
              help="YAML run config (its calibration and working distances).")
@working_range_options(": a match is searched in this range")
@click.option("--click-noise", type=Quantity("a click noise", "px", 0.0, 50.0), default=0.5,
              show_default=True,
              help="Localisation noise (1 sigma) of a point placed by hand, px.")
@click.option("--side-by-side", is_flag=True, help="One LEFT whose frames hold both halves.")
@frame_selection_options()
@click.option("--host", default="127.0.0.1", show_default=True,
              help="Address to listen on; anything but 127.0.0.1 lets other machines in "
                   "(with the token).")
@click.option("--port", type=click.IntRange(0, 65535), default=0, show_default=True,
              help="Port to listen on; 0 picks a free one.")
@click.option("--no-browser", is_flag=True, help="Print the URL only; do not open a browser.")
def view(left, right, calib, out_dir, config_path, min_distance, max_distance, click_noise, side_by_side,
         every, start, stop, host, port, no_browser) -> None:
    """Open a stereo pair (or a sequence) LEFT RIGHT in a local web page to measure by clicking.

    Click two points on the left image for a length (with its 95 % interval, range, rays'
    miss, direction and the acceptance checks), or one for its 3D position; the match in the
    right image is found on the epipolar line and can be dragged. In target mode a click
    measures the object under it as measure --target-at does. Each measurement is saved
    to --out as it is made. The server listens on this machine only and needs the token
    in the printed URL. Ctrl-C stops it.
    """
    import webbrowser

    from uwrange.errors import InputError
    from uwrange.pipeline.config import find_run_config, resolve_calibration
    from uwrange.view import MeasurementStore, ViewServer, ViewSession, ViewSettings

    cwd = Path.cwd()
    config = find_run_config(config_path, cwd)
    settings = ViewSettings(
        min_distance_m=config.min_distance_m if min_distance is None else min_distance,
        max_distance_m=config.max_distance_m if max_distance is None else max_distance,
        click_noise_px=click_noise)
    store = MeasurementStore(out_dir)
    session = ViewSession(left, right, resolve_calibration(calib, config.calibration, cwd), store,
                          settings=settings, side_by_side=side_by_side, every=every,
                          start=start, stop=stop, run_config=config)
    restored = session.restore()
    try:
        server = ViewServer(session, host=host, port=port)
    except OSError as exc:
        if exc.errno == errno.EADDRINUSE:
            raise InputError(f"expected a free port, got {port} in use; pick another with "
                             "--port, or --port 0 for any free one") from None
        raise InputError(f"expected an address of this machine for --host and a port it "
                         f"may use, got {host}:{port} ({exc.strerror or exc})") from None
    session.start()
    try:
        click.echo(f"uwrange view: {session.description}; measurements saved to {store.path} "
                   f"after each one" + (f" ({restored} reopened, measured again)"
                                        if restored else ""))
        if host not in ("127.0.0.1", "localhost", "::1"):
            click.echo(f"uwrange view: listening on {host}: other machines can reach it (they "
                       "need the token)", err=True)
        click.echo(f"open {server.url}")
        click.echo("Ctrl-C stops it")
        if not no_browser:
            webbrowser.open(server.url)
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        server.server_close()
        _wait_for_work(session)
        store.close()
    click.echo(f"stopped; {len(store.records())} measurements in {store.path}")


def _wait_for_work(session) -> None:
    """Let a measurement in progress (or the warm-up) end before the process exits.

    Exiting while another thread is inside OpenCV or onnxruntime ends the process with
    ``std::terminate`` (exit -6), not the clean stop a user expects from Ctrl-C.
    """
    if session.busy():
        click.echo("uwrange view: waiting for the work in progress to end (a measurement, or "
                   "building the calibration's tables; Ctrl-C again quits at once)", err=True)
    session.stop()
