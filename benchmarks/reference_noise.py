"""How noisy is the shared recording's reference, and what do the real all-views ratios say against others?

Issue 12's real all-views targets ((c) at most 0.95 times (e) on the median of the 12 ordered pairs, at
most 1.0 on every pair) are measured against ``reference/triangulated-4cam.trc``, Pose2Sim's 4-camera
triangulation. This script measures that reference's own noise and scores the same all-views runs
against two other references made from the same detections (elbows and shoulders, keypoint
confidence >= 0.3 as in the config, world metres):

- **4-view**: this project's reprojection-minimising triangulation of all four cameras' detections
  (``triangulation.triangulate``). Like the Pose2Sim reference it contains the pair's own detections.
- **other two**: the same of the two cameras not in the pair: errors independent of the pair's,
  but a two-view triangulation's noise.

First, what the Pose2Sim reference is: for each of its points, the camera subset whose triangulation
lies nearest. Then per reference: the median |second difference| over frames (mm; a 60 fps take's motion is smooth, so
this is mostly noise), its median distance to the Pose2Sim reference, and for each ordered pair the
final output (c) of ``tracker run`` in all-views (the pair's two views, the product's defaults) over
(e), the pair's reprojection-minimising triangulation.

Run: PYTHONPATH=$PWD .venv/bin/python benchmarks/reference_noise.py   (about 1-2 min; one JSON line)
"""

from __future__ import annotations

import itertools
import json
import logging
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

import accuracy  # noqa: E402
import bench_common  # noqa: E402
import detector_bias  # noqa: E402
import primary_bound  # noqa: E402

from tracker.io.config import load_config  # noqa: E402
from tracker.run import pipeline, summary  # noqa: E402
from tracker.run.recording import Recording  # noqa: E402

ARM = detector_bias.ARM


def roughness_mm(X: np.ndarray) -> float:
    """Median |second difference| over frames of the elbows and shoulders of (T, >=5, 3) metres, mm."""
    A = X[:, ARM]
    return float(np.nanmedian(np.linalg.norm(A[2:] - 2.0 * A[1:-1] + A[:-2], axis=-1))) * 1000.0


def closest_subsets(cams, uv: dict, views: tuple, ref: np.ndarray) -> dict:
    """Which camera subset's triangulation each elbow and shoulder point of ``ref`` (T, 6, 3) lies
    nearest: the share of points per subset (those over 2 %) and the median and 90th percentile of the
    nearest distance, mm. A per-point camera exclusion (Pose2Sim's) shows as a mix of subsets."""
    subsets = [s for k in range(2, len(views) + 1) for s in itertools.combinations(views, k)]
    dist = np.stack([np.linalg.norm(detector_bias.triangulate([cams[v] for v in s], [uv[v] for v in s]) - ref,
                                    axis=-1)[:, ARM] for s in subsets]) * 1000.0
    dist = np.where(np.isfinite(dist), dist, np.inf)
    best, near = np.argmin(dist, axis=0), np.min(dist, axis=0)
    near = near[np.isfinite(near)]
    shares = {"+".join(subsets[i]): float(np.mean(best == i)) for i in range(len(subsets))}
    return {"shares": {k: v for k, v in shares.items() if v > 0.02},
            "nearest_mm": {"median": float(np.median(near)), "p90": float(np.percentile(near, 90))}}


def all_views_final(primary: str, stereo: str) -> np.ndarray:
    """(T, 6, 3) the final track of ``tracker run`` in all-views on one ordered pair, world metres."""
    cfg = load_config(accuracy.REAL_CONFIG, [f"cameras.primary={primary}", f"cameras.stereo={stereo}",
                                             f'cameras.views=["{primary}", "{stereo}"]',
                                             "measurements.joints=all-views"])
    return pipeline.run(cfg, sink=None, offline=True, images=False).final[:, :6]


def main(argv: list[str]) -> None:
    bench_common.exit_on_help(__doc__, argv)
    logging.basicConfig(level=logging.ERROR)
    cfg = primary_bound.four_view_config()
    if cfg is None:
        return
    rec = Recording(cfg, need_images=False)
    pose2sim = summary.load_reference(cfg, rec.n_frames)[:, :6]
    uv = detector_bias.detections(rec, cfg.keypoints.min_confidence)
    cams = rec.cameras
    views = tuple(rec.views)
    rec.close()
    four = detector_bias.triangulate([cams[v] for v in views], [uv[v] for v in views])
    refs = {"pose2sim": pose2sim, "4-view": four}
    out = {"roughness_mm": {"pose2sim": roughness_mm(pose2sim), "4-view": roughness_mm(four)},
           "distance_to_pose2sim_mm": {"4-view": detector_bias.arm_error_mm(four, pose2sim)},
           "pose2sim_closest_subsets": closest_subsets(cams, uv, views, pose2sim),
           "pairs": {}}
    for p, s in itertools.permutations(views, 2):
        pc = [cams[p], cams[s]]
        e = detector_bias.triangulate(pc, [uv[p], uv[s]])
        others = [v for v in views if v not in (p, s)]
        other = detector_bias.triangulate([cams[v] for v in others], [uv[v] for v in others])
        c = all_views_final(p, s)
        row = {"e_roughness_mm": roughness_mm(e), "c_roughness_mm": roughness_mm(c)}
        for name, ref in (*refs.items(), ("other two", other)):
            row[f"{name}: (e) mm"] = detector_bias.arm_error_mm(e, ref)
            row[f"{name}: (c)/(e)"] = detector_bias.arm_error_mm(c, ref) / row[f"{name}: (e) mm"]
        out["pairs"][f"{p}+{s}"] = row
        print(f"{p}+{s}", json.dumps(bench_common.round_floats(row)), file=sys.stderr, flush=True)
    out["summary"] = {k: {"median": float(np.median([r[k] for r in out["pairs"].values()])),
                          "max": float(np.max([r[k] for r in out["pairs"].values()]))}
                      for k in next(iter(out["pairs"].values())) if k.endswith("(c)/(e)") or "roughness" in k}
    print(json.dumps(bench_common.round_floats({"date": time.strftime("%Y-%m-%d %H:%M"),
                                                "machine": bench_common.machine(), **out})))


if __name__ == "__main__":
    main(sys.argv[1:])
