"""The hand segment (issue 13): hands mode against keypoint-wrist mode on the shared videos.

For each ordered camera pair (primary, stereo) of ../shared/data/pose2sim-balancing, runs
``pipeline.run`` on ``configs/pose2sim-balancing-video.toml`` with ``cameras.views`` set to the
pair, in
  kp    : ``measurements.wrists = "keypoints"`` (the wrists' two-view keypoint depth; the baseline),
  hands : ``measurements.wrists = "hands"`` with ``experimental.hand_segment = false`` (the hand
          centre used as the wrist, the state before issue 13),
  seg   : ``measurements.wrists = "hands"`` with ``experimental.hand_segment = true`` (the hand
          centre as the chain's end, the wrist keypoint one more inner joint),
  fuse  : ``wrists = "hands"``, ``fuse_keypoint_wrists = true`` (the default: each wrist's depth is
          the hand's and the wrist keypoints' stereo combined by their variances; hands and seg
          set it false),
  segfuse : the hand segment with ``fuse_keypoint_wrists = true``,
  auto  : ``hand_segment = "auto"`` (the default) with the fusion: fuse or segfuse per pair, as
          ``tracker.run.hand_model`` chooses (its line in the output says which and why),
and reports per variant the median error (mm) of the exported wrists against the reference
wrists and of the elbows and shoulders, the ratios of the hands variants to kp, and the
calibrated forearm and upper arm (cm, bone = proportion x L) against the all-views estimate of
the same take (all four views, keypoints only).

Run: PYTHONPATH=$PWD .venv/bin/python benchmarks/hand_segment.py [--pairs cam_01:cam_04,...]
     [--variants kp,hands,seg,fuse]   (prints one JSON line per pair, then the summary line)
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tracker.geometry.skeleton import Joint  # noqa: E402
from tracker.io.config import load_config  # noqa: E402
from tracker.run import pipeline, summary  # noqa: E402

VIDEO_CONFIG = ROOT / "configs" / "pose2sim-balancing-video.toml"
KP_CONFIG = ROOT / "configs" / "pose2sim-balancing.toml"
CAMS = ("cam_01", "cam_02", "cam_03", "cam_04")
WRISTS = [Joint.R_WRIST, Joint.L_WRIST]
VARIANTS = {
    "kp": ("measurements.wrists=keypoints",),
    "hands": ("measurements.wrists=hands", "experimental.hand_segment=false", "experimental.fuse_keypoint_wrists=false"),
    "seg": ("measurements.wrists=hands", "experimental.hand_segment=true", "experimental.fuse_keypoint_wrists=false"),
    "fuse": ("measurements.wrists=hands", "experimental.hand_segment=false", "experimental.fuse_keypoint_wrists=true"),
    "segfuse": ("measurements.wrists=hands", "experimental.hand_segment=true", "experimental.fuse_keypoint_wrists=true"),
    "auto": ("measurements.wrists=hands", "experimental.hand_segment=auto", "experimental.fuse_keypoint_wrists=true"),
}


def _median_mm(est: np.ndarray, ref: np.ndarray, joints: list[int]) -> float:
    e = 1000.0 * np.linalg.norm(est[:, joints] - ref[:, joints], axis=-1)
    return float(np.nanmedian(e)) if np.any(np.isfinite(e)) else float("nan")


def _bones_cm(res) -> dict:
    p = res.proportions
    return {"forearm": p.forearm_cm * res.L, "upper_arm": p.upper_arm_cm * res.L}


def run_variant(primary: str, stereo: str, variant: str) -> dict:
    cfg = load_config(VIDEO_CONFIG, [f"cameras.primary={primary}", f"cameras.stereo={stereo}",
                                     f'cameras.views=["{primary}", "{stereo}"]', *VARIANTS[variant]])
    t0 = time.perf_counter()
    res = pipeline.run(cfg, sink=None, offline=True, images=False)
    ref = summary.load_reference(cfg, len(res.frames))
    out = {"wrists_mm": _median_mm(res.final, ref, WRISTS),
           "arms_mm": _median_mm(res.final, ref, list(summary.ARM_JOINTS)),
           "bones_cm": _bones_cm(res), "time_s": round(time.perf_counter() - t0, 1)}
    if res.hand_model is not None:
        out["hand_model"] = res.hand_model.line()
    hands = getattr(res, "hands", None)
    if hands is not None:
        out["hands_mm"] = _median_mm(hands, ref, [0, 5]) if hands.shape[1] == 7 else float("nan")
    return out


def all_views_bones() -> dict:
    """The take's bones from its four views (keypoints, ``all-views``): the reference for the calibration."""
    cfg = load_config(KP_CONFIG, ["measurements.joints=all-views"])
    return _bones_cm(pipeline.run(cfg, sink=None, offline=True, images=False))


def main(argv: list[str]) -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--pairs", default="", help="comma-separated primary:stereo (default: all 12 ordered pairs)")
    ap.add_argument("--variants", default="kp,hands,seg,fuse")
    a = ap.parse_args(argv)
    pairs = ([tuple(p.split(":")) for p in a.pairs.split(",")] if a.pairs
             else list(itertools.permutations(CAMS, 2)))
    variants = a.variants.split(",")
    ref_bones = all_views_bones()
    print(json.dumps({"all_views_bones_cm": {k: round(v, 2) for k, v in ref_bones.items()}}), flush=True)
    rows = {}
    for p, s in pairs:
        row = {v: run_variant(p, s, v) for v in variants}
        for v in variants:
            if v != "kp" and "kp" in row:
                row[v]["wrists_ratio"] = row[v]["wrists_mm"] / row["kp"]["wrists_mm"]
                row[v]["arms_ratio"] = row[v]["arms_mm"] / row["kp"]["arms_mm"]
            row[v]["bones_rel"] = {k: row[v]["bones_cm"][k] / ref_bones[k] - 1.0 for k in ref_bones}
        rows[f"{p}+{s}"] = row
        print(json.dumps({f"{p}+{s}": row}, default=float), flush=True)
    summ = {}
    for v in variants:
        if v == "kp":
            continue
        summ[v] = {k: float(np.median([r[v][k] for r in rows.values()])) for k in ("wrists_ratio", "arms_ratio")
                   if all(k in r[v] for r in rows.values())}
    print(json.dumps({"median_over_pairs": summ}), flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
