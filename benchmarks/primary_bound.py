"""How far one view can go on the shared real recording: bounds for issue 4's primary-mode targets.

Two measurements, both using the reference (``reference/triangulated-4cam.trc``) in ways the
product must not, to separate what the data allows from what the tracker does:

1. Per camera, the 2D detections against the reference reprojected into that camera: the median
   pixel error per joint, and the elbows' and shoulders' as millimetres at the subject's depth
   (the lateral error a one-view method inherits whatever it does along the ray).
2. Per ordered pair, ``measurements.joints = "primary"`` through the real pipeline with the
   reference's own median bone lengths as the proportions (``experimental.calibrate = false``) and
   the height range narrowed to 176-184 cm around L = 1: (c) the final output, (d) the per-frame
   oracle among its candidates, (e) the two-view reprojection-minimising triangulation (and plain
   pixel DLT beside it), and (d)/(e). (d) bounds any choice among
   these candidates: where (d)/(e) >= 2 no chooser meets "(c) under 2 times (e) on every pair".

Run: .venv/bin/python benchmarks/primary_bound.py   (about 1 min; prints one JSON line)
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

from tracker.io.config import load_config  # noqa: E402
from tracker.run import summary  # noqa: E402
from tracker.run.recording import Recording  # noqa: E402

ARM = [1, 2, 3, 4]


def reference_bones_cm(ref: np.ndarray) -> dict:
    """Median forearm, upper arm (both sides pooled) and shoulder width of the reference, cm."""
    def length(a, b):
        return np.linalg.norm(ref[:, a] - ref[:, b], axis=-1)

    fa = np.r_[length(0, 1), length(5, 4)]
    ua = np.r_[length(1, 2), length(4, 3)]
    sw = length(2, 3)
    out = {k: round(100.0 * float(np.nanmedian(v)), 2) for k, v in (("forearm", fa), ("upper_arm", ua),
                                                                   ("shoulder_width", sw))}
    out["std_cm"] = {k: round(100.0 * float(np.nanstd(v)), 2) for k, v in (("forearm", fa), ("upper_arm", ua),
                                                                          ("shoulder_width", sw))}
    return out


def four_view_config():
    """The shared recording's config with its four views, or None (printed as skipped) without ../shared."""
    if not accuracy.SHARED.is_dir():
        print(json.dumps({"skipped": f"{accuracy.SHARED} not found"}))
        return None
    return load_config(accuracy.REAL_CONFIG, ['cameras.views=["cam_01", "cam_02", "cam_03", "cam_04"]'])


def arm_keypoints(rec: Recording) -> dict:
    """Per view: ((T, 6, 2) raw pixels of the keypoints RWrist..LWrist, NaN unseen; (T, 6) their
    confidences), every frame of the recording."""
    out = {}
    for v in rec.views:
        reads = [rec.keypoints[v].read_safe(t) for t in range(rec.n_frames)]
        out[v] = (np.stack([r[0][:6] for r in reads]), np.stack([r[1][:6] for r in reads]))
    return out


def keypoint_errors(rec: Recording, ref: np.ndarray) -> dict:
    """Per view: ((T, 6) px error of each detected keypoint RWrist..LWrist against the reference
    ``ref`` (T, 7, 3) reprojected into that view, NaN unseen; (T, 6) their confidences)."""
    out = {}
    for v, (uv, conf) in arm_keypoints(rec).items():
        pr = np.stack([rec.cameras[v].project(ref[t, :6]) for t in range(rec.n_frames)])
        out[v] = (np.linalg.norm(uv - pr, axis=-1), conf)
    return out


def detection_errors(cfg) -> dict:
    """Per camera: median 2D error (px) per joint RWrist..LWrist, and the arm joints' in mm."""
    rec = Recording(cfg, need_images=False)
    T = rec.n_frames
    ref = summary.load_reference(cfg, T)
    out = {}
    for v, (e, _) in keypoint_errors(rec, ref).items():
        cam = rec.cameras[v]
        depth = float(np.nanmedian([cam.depth(ref[t, 2]) for t in range(T)]))
        arm_px = float(np.nanmedian(e[:, ARM]))
        out[v] = {"median_px": [round(float(x), 1) for x in np.nanmedian(e, axis=0)],
                  "arm_median_px": round(arm_px, 1),
                  "arm_lateral_mm": round(arm_px * depth / float(cam.K[0, 0]) * 1000.0, 1),
                  "depth_m": round(depth, 2)}
    rec.close()
    return out


def main() -> None:
    logging.basicConfig(level=logging.ERROR)
    cfg = four_view_config()
    if cfg is None:
        return
    ref = summary.load_reference(cfg, Recording(cfg, need_images=False).n_frames)
    bones = reference_bones_cm(ref)
    extra = (f"skeleton.forearm_cm={bones['forearm']}", f"skeleton.upper_arm_cm={bones['upper_arm']}",
             f"skeleton.shoulder_width_cm={bones['shoulder_width']}", "experimental.calibrate=false",
             "skeleton.height_min_cm=176", "skeleton.height_max_cm=184")
    rows = {}
    for p, s in itertools.permutations(accuracy.CAMS, 2):
        r = accuracy.real_pair(p, s, "primary", extra)
        rows[f"{p}+{s}"] = {k: round(float(r[k]), 3) for k in ("c_offline_final", "d_oracle", "e_reproj", "dlt", "L",
                                                              "c_picks_oracle")}
        rows[f"{p}+{s}"]["d_over_e"] = round(r["d_oracle"] / r["e_reproj"], 3)
        rows[f"{p}+{s}"]["c_over_e"] = round(r["c_over_e"], 3)
    d_e = np.array([r["d_over_e"] for r in rows.values()])
    c_e = np.array([r["c_over_e"] for r in rows.values()])
    print(json.dumps({"date": time.strftime("%Y-%m-%d"), "machine": bench_common.machine(),
                      "reference_bones_cm": bones, "detections": detection_errors(cfg),
                      "primary_with_reference_bones": {"pairs": rows,
                                                       "median_d_over_e": round(float(np.median(d_e)), 3),
                                                       "max_d_over_e": round(float(np.max(d_e)), 3),
                                                       "median_c_over_e": round(float(np.median(c_e)), 3),
                                                       "max_c_over_e": round(float(np.max(c_e)), 3)}}))


if __name__ == "__main__":
    main()
