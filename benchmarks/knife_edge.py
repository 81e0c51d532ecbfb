"""The knife-edge of benchmarks/README.md on the tests' synthetic sequence (seed 3), with and without the prior.

tests/test_pipeline.py's 40-frame 12 cm stereo rig (``RigSpec()``, 0.5 px noise, seed 3): the
world origin is moved by each shift (calibration and reference together: the keypoints do not
change, so a triangulation or a tracker should not care) and ``pipeline.run`` (primary mode,
keypoints) is run with ``experimental.prior`` true and false. Prints per shift the median elbow and
shoulder error (mm), L (truth 0.9722) and the forearm (truth 28.26 cm at L = 1).

Run: PYTHONPATH=. .venv/bin/python benchmarks/knife_edge.py [SEED ...]   (about 1 min a seed)
"""

from __future__ import annotations

import dataclasses
import logging
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tracker.io.config import load_config  # noqa: E402
from tracker.run.pipeline import run  # noqa: E402
from tracker.run.summary import arm_errors_mm, load_reference  # noqa: E402
from tracker.synthetic.motion import MotionSpec  # noqa: E402
from tracker.synthetic.rig import RigSpec  # noqa: E402
from tracker.synthetic.sequence import make_sequence  # noqa: E402
from tracker.synthetic.writer import write_recording  # noqa: E402

SHIFTS = ((0, 0, 0), (1, 0, 0), (0, 0, 1), (-2, 2, 0), (0, 1, 0))


def shifted(seq, s):
    """The sequence with the world origin moved: world points + s, camera t - R s."""
    s = np.asarray(s, dtype=np.float64)
    cams = tuple(dataclasses.replace(c, t=c.t - c.R @ s) for c in seq.cameras)
    return dataclasses.replace(seq, cameras=cams, joints=seq.joints + s, eyes=seq.eyes + s,
                               hands=seq.hands + s, points25=seq.points25 + s)


def main(argv):
    logging.basicConfig(level=logging.ERROR)
    seeds = [int(a) for a in argv] or [3]
    print("| seed | origin moved by (m) | prior: error mm / L / forearm cm | no prior: error mm / L / forearm cm |")
    print("|---|---|---|---|")
    for seed in seeds:
        seq = make_sequence(RigSpec(), MotionSpec(frames=40), pixel_noise_px=0.5, seed=seed)
        for s in SHIFTS:
            cells = []
            for prior in ("true", "false"):
                with tempfile.TemporaryDirectory() as tmp:
                    cfg = load_config(write_recording(shifted(seq, s), Path(tmp), images=False, name="kp"),
                                      [f"experimental.prior={prior}"])
                    res = run(cfg, sink=None, offline=True, images=False)
                    err = float(np.nanmedian(arm_errors_mm(res.final, load_reference(cfg, 40))))
                cells.append(f"{err:.1f} / {res.L:.3f} / {res.proportions.forearm_cm:.2f}")
            print(f"| {seed} | {s} | " + " | ".join(cells) + " |", flush=True)


if __name__ == "__main__":
    from bench_common import exit_on_help
    exit_on_help(__doc__)
    main(sys.argv[1:])
