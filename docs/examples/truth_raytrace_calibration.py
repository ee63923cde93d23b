"""Write the `raytrace` calibration of a rendered rig's TRUE parameters, or mix them into one.

Usage (from the repository root; RIG.yaml as for `uwrange synth --rig`):

    python docs/examples/truth_raytrace_calibration.py RIG.yaml OUT.yaml
    python docs/examples/truth_raytrace_calibration.py RIG.yaml OUT.yaml EST.yaml lens,port

The first writes the rig's true lenses, extrinsics, ports and water index as a calibration
file that `measure` ranges with (through the ports); ranging a scene with it shows what no
calibration can remove (docs/refractive-calibration.md, "B at 0.3 m"). The second starts from
an estimated calibration EST.yaml and replaces the listed groups (`lens`, `ext`, `port`,
`nw`) by the truth: which of them a ranging error comes from.
"""

import sys

import numpy as np

from uwrange.calib.file import read_calibration, write_calibration
from uwrange.calib.model import StereoCalibration
from uwrange.calib.rectification import stereo_rectify
from uwrange.optics.refraction import FlatPort, virtual_centre_shift_m
from uwrange.synth.rig import read_rig_spec

GROUPS = {"lens": ("K1", "D1", "K2", "D2"), "ext": ("R", "T"), "port": ("pl", "pr"),
          "nw": ("nw",)}


def _parts(c: StereoCalibration) -> dict:
    return dict(K1=c.K_left, D1=np.ravel(c.dist_left), K2=c.K_right, D2=np.ravel(c.dist_right),
                R=c.R, T=np.ravel(c.T), pl=c.port_left, pr=c.port_right, nw=c.water_index)


def main(rig_file, out, estimated=None, groups=""):
    rig, n_w = read_rig_spec(rig_file)
    truth = dict(K1=rig.left.K, D1=np.ravel(rig.left.dist), K2=rig.right.K,
                 D2=np.ravel(rig.right.dist), R=np.asarray(rig.R), T=np.ravel(rig.T),
                 pl=rig.port_left, pr=rig.port_right, nw=n_w)
    v = dict(truth)
    if estimated is not None:
        v = _parts(read_calibration(estimated))
        for group in filter(None, groups.split(",")):
            v.update({k: truth[k] for k in GROUPS[group]})
    mean = FlatPort(0.5 * (v["pl"].distance_m + v["pr"].distance_m),
                    0.5 * (v["pl"].thickness_m + v["pr"].thickness_m), v["pl"].glass_index)
    delta = virtual_centre_shift_m(mean, v["nw"])
    size = tuple(rig.left.image_size)
    R1, R2, P1, P2, Q = stereo_rectify(v["K1"], v["D1"], v["K2"], v["D2"], v["R"], v["T"], size,
                                       refraction_model="raytrace", water_index=v["nw"],
                                       centre_shift_m=delta, alpha=0.0)
    calib = StereoCalibration(
        K_left=v["K1"], dist_left=v["D1"], K_right=v["K2"], dist_right=v["D2"], R=v["R"],
        T=v["T"], image_size=size, medium="water", refraction_model="raytrace", R1=R1, R2=R2,
        P1=P1, P2=P2, Q=Q, calibrated_in="water", water_index=v["nw"],
        port_distance_m=mean.distance_m, port_thickness_m=mean.thickness_m,
        port_glass_index=mean.glass_index, centre_shift_m=delta, port_left=v["pl"],
        port_right=v["pr"], source="rig truth" + (f" mixed into {estimated}" if estimated else ""))
    write_calibration(calib, out)
    print("wrote", out)


if __name__ == "__main__":
    main(*sys.argv[1:])
