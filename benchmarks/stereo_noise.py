"""Which stereo depth noise model predicts the real depth errors? (the layout issue's one allowed change)

Two implementations of "depth of a point matched in two views" had grown apart:
- ``formula``: the parallel-rig first-order model ``sigma_Z = Z^2 sqrt(2) sigma_px / (f B)``
  (B = distance between the camera centres), used for the wrist and eye keypoints;
- ``jacobian``: the triangulated depth's numerical derivative with respect to the four pixel
  coordinates, times sigma_px (``tracker.measure.stereo.stereo_depth``), used for hands and eyes
  from images.
Both triangulate the same point; they differ in the 1-sigma they attach to it. On the shared
recording (12 ordered camera pairs, both wrist keypoints, 100 frames, sigma_px = the config's
``measurements.pixel_noise_px``), the error is |depth - reference wrist depth| along the primary
axis. A noise model is good when error / sigma has the same spread on every pair (the pairs'
geometries differ: baselines 1.6 to 4.6 m, angles up to 110 degrees). Reported per model: the
median of |error| / sigma per pair, and the spread of those medians over the pairs (max / min).

    .venv/bin/python benchmarks/stereo_noise.py       # about 5 s
"""

from __future__ import annotations

import itertools
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tracker.io.config import load_config  # noqa: E402
from tracker.io.keypoints import open_keypoints  # noqa: E402
from tracker.measure.measurement import skeleton_pixels  # noqa: E402
from tracker.measure.stereo import stereo_depth  # noqa: E402
from tracker.run.summary import load_reference  # noqa: E402

CONFIG = ROOT / "configs" / "pose2sim-balancing.toml"
WRISTS = ((0, 0), (5, 5))  # (keypoint row, skeleton joint) of the right and left wrist


def formula_std(z: float, base_m: float, focal_px: float, pixel_std_px: float) -> float:
    return float(z**2 * np.sqrt(2.0) * pixel_std_px / max(focal_px * base_m, 1e-12))


def main() -> int:
    if not CONFIG.is_file() or not (ROOT.parent / "shared").is_dir():
        print("stereo_noise: ../shared is absent; nothing to measure")
        return 0
    cfg = load_config(CONFIG)
    cams = cfg.load_cameras()
    views = tuple(cams)
    seqs = open_keypoints(cfg.keypoints, views)
    T = min(len(s) for s in seqs.values())
    kp = {v: np.stack([skeleton_pixels(seqs[v].read_safe(t)[0]) for t in range(T)]) for v in views}
    ref = load_reference(cfg, T)
    sig = cfg.measurements.pixel_noise_px
    rows = {"formula": [], "jacobian": []}
    print(f"pixel sigma {sig} px; |error| / sigma, median per ordered pair (n = wrist-frames seen in both views)")
    print("| pair | n | median error mm | formula | jacobian |")
    print("| --- | --- | --- | --- | --- |")
    for a, b in itertools.permutations(views, 2):
        P, S = cams[a], cams[b]
        base = float(np.linalg.norm(P.center - S.center))
        ratio = {"formula": [], "jacobian": []}
        errs = []
        for t in range(T):
            for _, j in WRISTS:
                m = stereo_depth(P, S, kp[a][t, j], kp[b][t, j], pixel_std_px=sig)
                if not m.valid or not np.all(np.isfinite(ref[t, j])):
                    continue
                e = abs(m.depth_m - float(P.depth(ref[t, j])))
                errs.append(e)
                ratio["jacobian"].append(e / m.depth_std_m)
                ratio["formula"].append(e / formula_std(m.depth_m, base, float(P.K[0, 0]), sig))
        med = {k: float(np.median(v)) for k, v in ratio.items()}
        for k in rows:
            rows[k].append(med[k])
        print(f"| {a}+{b} | {len(errs)} | {1000 * np.median(errs):.1f} | {med['formula']:.2f} | {med['jacobian']:.2f} |")
    for k, v in rows.items():
        v = np.asarray(v)
        print(f"{k}: median over pairs {np.median(v):.2f}, range {v.min():.2f}-{v.max():.2f}, "
              f"spread max/min {v.max() / v.min():.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
