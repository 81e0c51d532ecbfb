"""Does the detector's keypoint confidence tell its error? (issue 12, real all-views: a per-keypoint weight)

On the shared recording, per camera and arm joint (elbows, shoulders): the 2D error of each OpenPose
keypoint against the 4-camera reference reprojected into that camera, beside the keypoint's
confidence. Prints one JSON line: per camera and joint the median confidence, the median error (px)
and their Pearson correlation; over all of them, the median and mean error per confidence quintile
and the rank (Spearman) correlation. A weight from the confidence can only help the two-view
refinement if the error falls as the confidence rises.

Run: PYTHONPATH=. .venv/bin/python benchmarks/keypoint_confidence.py   (a few seconds)
"""

from __future__ import annotations

import json
import logging
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

import bench_common  # noqa: E402
from primary_bound import four_view_config, keypoint_errors  # noqa: E402

from tracker.geometry.skeleton import JOINT_NAMES  # noqa: E402
from tracker.run import summary  # noqa: E402
from tracker.run.recording import Recording  # noqa: E402

ARM = (1, 2, 3, 4)


def _ranks(x: np.ndarray) -> np.ndarray:
    return np.argsort(np.argsort(x)).astype(float)


def main() -> None:
    logging.basicConfig(level=logging.ERROR)
    cfg = four_view_config()
    if cfg is None:
        return
    rec = Recording(cfg, need_images=False)
    ref = summary.load_reference(cfg, rec.n_frames)
    per, all_c, all_e = {}, [], []
    for v, (err, conf) in keypoint_errors(rec, ref).items():
        for j in ARM:
            ok = np.isfinite(err[:, j]) & (conf[:, j] > 0)
            per[f"{v} {JOINT_NAMES[j]}"] = {"median_conf": round(float(np.median(conf[ok, j])), 3),
                                            "median_err_px": round(float(np.median(err[ok, j])), 1),
                                            "pearson": round(float(np.corrcoef(conf[ok, j], err[ok, j])[0, 1]), 3)}
            all_c.append(conf[ok, j])
            all_e.append(err[ok, j])
    rec.close()
    c, e = np.concatenate(all_c), np.concatenate(all_e)
    edges = np.quantile(c, np.linspace(0.0, 1.0, 6))
    bins = []
    for k, (a, b) in enumerate(zip(edges[:-1], edges[1:])):
        m = (c >= a) & ((c < b) if k < 4 else (c <= b))
        bins.append({"conf": [round(float(a), 3), round(float(b), 3)], "n": int(m.sum()),
                     "median_err_px": round(float(np.median(e[m])), 1), "mean_err_px": round(float(np.mean(e[m])), 1)})
    print(json.dumps({"date": time.strftime("%Y-%m-%d"), "machine": bench_common.machine(), "per_camera_joint": per,
                      "quintiles": bins, "spearman": round(float(np.corrcoef(_ranks(c), _ranks(e))[0, 1]), 3)}))


if __name__ == "__main__":
    main()
