"""Every refractive calibration route on a rendered rig, and its ranging with truth masks.

Usage (from the repository root, renders first; docs/refractive-calibration.md):

    uwrange synth dataset RIG_DIR --rig rig.yaml --views 16 \\
        --scene water_0.30 --scene water_0.90 --scene water_3.00
    python docs/examples/refractive_routes.py RIG_DIR rig.yaml OUT.json [ROUTE ...]

An air set through the ports (`uwrange synth calib RIG_DIR/air --rig rig.yaml --medium air`)
adds the through-port routes. For the 28-view sets of the doc, render 12 more per set with
`uwrange synth calib --rig rig.yaml --views 12 --max-tilt 45` (water: `--distance-range 0.7,1.5 --seed 12`; bare lenses: `--medium
air --bare --distance-range 0.35,0.9 --seed 13`) and link them into RIG_DIR/water and
RIG_DIR/air_bare as pairs 17-28.

Writes one JSON record per route: d and n_w (estimate, stated sd, truth), the refusal message
if any, and the median depth error of each scene's target (truth mask) with `measure`.
"""

import json
import subprocess
import sys
from pathlib import Path

import yaml

BOARD = ["--corners", "10x7", "--square", "22mm"]


def cli(*args):
    run = subprocess.run([sys.executable, "-m", "uwrange", *map(str, args)], capture_output=True,
                         text=True)
    return run.returncode, run.stdout, run.stderr.strip().splitlines()[-1:] or [""]


def routes(root: Path, spec: dict, work: Path) -> dict:
    t = f"{spec['glass_thickness_m'] * 1e3:g}mm"
    n_g = f"{spec['glass_index']:g}"
    d = f"{spec['port_distance_m'] * 1e3:g}mm"
    bare = work / "bare.yaml"
    air = ["--air-calib", bare]                       # its lenses held (the default)
    air_prior = air + ["--air-lenses", "prior"]        # re-fitted with the file as a prior
    joint = ["--air-views", root / "air_bare", "--air-views-bare"]
    # The housing's datasheet: glass within 0.5 mm and 0.01, the port within 3 mm of the
    # rig's own value ("10 mm port prior": the same 10 +- 3 mm on every rig, wrong but for A).
    datasheet = ["--glass-thickness", t + "+-0.5mm", "--glass-index", n_g + "+-0.01",
                 "--port-distance", d + "+-3mm"]
    return {
        "air-calib, datasheet priors": air + datasheet,
        "air-calib prior, datasheet priors": air_prior + datasheet,
        "joint bare, datasheet priors": joint + datasheet,
        # The joint route drops the air views it finds far worse than the others; this keeps
        # them (the route as it was before that default).
        "joint bare, datasheet priors, keep air outliers": joint + datasheet
        + ["--keep-air-outliers"],
        "air-calib prior, t free, datasheet d": air_prior + ["--glass-index", n_g,
                                                             "--port-distance", d + "+-3mm"],
        "air-calib exact, t free": air + ["--air-lenses", "exact", "--glass-index", n_g],
        "air-calib exact, t given": air + ["--air-lenses", "exact", "--glass-thickness", t,
                                           "--glass-index", n_g],
        "air-calib, t free, datasheet d": air + ["--glass-index", n_g,
                                                 "--port-distance", d + "+-3mm"],
        "air-calib, 10 mm port prior": air + ["--glass-thickness", t + "+-0.5mm",
                                              "--glass-index", n_g + "+-0.01",
                                              "--port-distance", "10mm+-3mm"],
        "air-calib prior, t free": air_prior + ["--glass-index", n_g],
        "air-calib prior, t given": air_prior + ["--glass-thickness", t, "--glass-index", n_g],
        # Refused where d's sd is over 1 mm; --accept-loose-port writes it anyway.
        "air-calib prior, t given, accepted": air_prior + ["--glass-thickness", t,
                                                           "--glass-index", n_g,
                                                           "--accept-loose-port"],
        "water alone, t given": ["--water-index", f"{spec['water_index']:g}",
                                 "--glass-thickness", t, "--glass-index", n_g],
        "water alone, t given, accepted": ["--water-index", f"{spec['water_index']:g}",
                                           "--glass-thickness", t, "--glass-index", n_g,
                                           "--accept-loose-port"],
        "air-calib prior, 10 mm port prior": air_prior + ["--glass-thickness", t + "+-0.5mm",
                                                          "--glass-index", n_g + "+-0.01",
                                                          "--port-distance", "10mm+-3mm"],
        "air-calib prior, d prior from datasheet": air_prior + ["--glass-thickness", t,
                                                                "--glass-index", n_g,
                                                                "--port-distance", d + "+-1mm"],
        "joint bare, t free": joint + ["--glass-index", n_g],
        "joint bare, t given": joint + ["--glass-thickness", t, "--glass-index", n_g],
        "joint bare, 10 mm port prior": joint + ["--glass-thickness", t + "+-0.5mm",
                                               "--glass-index", n_g + "+-0.01",
                                               "--port-distance", "10mm+-3mm"],
        "joint through-port, t given": ["--air-views", root / "air", "--glass-thickness", t,
                                        "--glass-index", n_g],
        # An air set shot through the ports, its plate taken out (calibrate --through-port).
        "air-calib through-port, t given": ["--air-calib", work / "through_port.yaml",
                                            "--glass-thickness", t, "--glass-index", n_g],
    }


def main(root, rig_file, out, *only):
    root, out = Path(root), Path(out)
    spec = yaml.safe_load(Path(rig_file).read_text())
    work = out.with_suffix("")
    work.mkdir(parents=True, exist_ok=True)
    bare = work / "bare.yaml"
    if not bare.exists():
        rc, _, err = cli("calibrate", root / "air_bare", *BOARD, "-o", bare)
        assert rc == 0, err
    through_port = work / "through_port.yaml"
    if (root / "air").is_dir() and not through_port.exists():
        rc, _, err = cli("calibrate", root / "air", *BOARD, "--through-port", "--glass-thickness",
                         f"{spec['glass_thickness_m'] * 1e3:g}mm", "--glass-index",
                         f"{spec['glass_index']:g}", "-o", through_port)
        assert rc == 0, err
    records = json.loads(out.read_text()) if out.exists() else {}
    table = routes(root, spec, work)
    for name in only or table:
        args = table[name]
        calib = work / (name.replace(" ", "_").replace(",", "") + ".yaml")
        summary = calib.with_suffix(".json")
        if calib.exists() and summary.exists():      # calibrated before: range only
            rc, stdout, err = 0, summary.read_text(), [""]
        else:
            calib.unlink(missing_ok=True)
            rc, stdout, err = cli("calibrate", root / "water", *BOARD, "--medium", "water",
                                  "--refractive", *args, "-o", calib, "--json")
            if rc == 0:
                summary.write_text(stdout)
        rec = {"args": [str(a) for a in args], "rc": rc}
        if rc != 0:
            rec["refused"] = err[0]
        else:
            doc = json.loads(stdout)
            rec["n_w"] = [doc["water_index"]["value"], doc["water_index"]["std"],
                          spec["water_index"]]
            rec["d"] = {s: [doc["ports"][s]["d"]["value"], doc["ports"][s]["d"]["std"],
                            spec["port_distance_m"]] for s in ("left", "right")}
            rec["t"] = {s: [doc["ports"][s]["t"]["value"], doc["ports"][s]["t"]["std"]]
                        for s in ("left", "right")}
            rec["notes"] = doc["notes"]
            rec["ranging_pct"] = {}
            for scene in sorted((root / "scenes").iterdir()):
                truth = json.loads((scene / "truth.json").read_text())["target"]
                rc2, so, err2 = cli("measure", scene / "left.jpg", scene / "right.jpg",
                                    "--calib", calib, "--mask", scene / "target_mask.png",
                                    "--min-distance", "0.25", "--max-distance", "3.5", "--json")
                try:
                    z = json.loads(so.splitlines()[-1])["targets"][0]["depth_m"]
                    rec["ranging_pct"][scene.name] = 100 * (z / truth["median_depth_m"] - 1)
                except (IndexError, KeyError, ValueError):
                    rec["ranging_pct"][scene.name] = f"failed: {err2[0]}"
        records[name] = rec
        out.write_text(json.dumps(records, indent=1))
        print(name, json.dumps({k: v for k, v in rec.items() if k not in ("notes", "args")}),
              flush=True)


if __name__ == "__main__":
    main(*sys.argv[1:])
