"""What ``uwrange bench`` runs: its options and the progress callback type.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

__all__ = ['BenchOptions']
Progress = Callable[[str], None]


@dataclass(frozen=True)
class BenchOptions:
    """What to run.

    repeats : timed runs per configuration (after one warm-up); medians are reported.
    modes : matcher modes of the speed section.
    speed_scene : scene of the speed section (1280x960).
    sections : subset of ('paper', 'speed', 'datasets', 'lengths', 'stream'); 'lengths'
        (rendering and three calibrations, several minutes) and 'stream' (a 48-frame folder
        stream against the glue) run only when named.
    scenes_calibration : a calibration file: time every scene folder of the dataset folder
        with it against the OpenCV glue (``bench --calib``), and nothing else.
    use_masks : with ``scenes_calibration``, the folders' ``target_mask.png`` as targets
        instead of the model's.
    """

    repeats: int = 3
    modes: tuple[str, ...] = ("sgbm3way", "sgbm", "bm")
    speed_scene: str = "water_0.80"
    min_distance_m: float = 0.25
    max_distance_m: float = 5.0
    sections: tuple[str, ...] = ("paper", "speed", "datasets")
    scenes_calibration: Path | None = None
    use_masks: bool = False
