"""Wrist depth from hand detection vs the wrist keypoints' own two-view depth, every camera pair.

Data: ../shared/data/pose2sim-balancing (4 cameras, 100 frames, BODY_25B OpenPose JSON, a
4-camera triangulated reference). For every ordered pair (primary, stereo) and each wrist
with a reference, the error is |depth along the primary axis - reference wrist depth|.

    .venv/bin/python benchmarks/hand_depth.py [--frames N] [--pairs cam_01:cam_04,...]

Prints one JSON line: per pair the median hand-depth error (mm), the share of wrist-frames
with a hand-depth measurement, the same for the keypoint baseline, and the detector time
(ms per image, both hands; the baseline in the same run is one BGR->YCrCb conversion of the
full frame, so the ratio survives the shared machine's noise).
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tracker.io.calibration import load_toml_calibration  # noqa: E402
from tracker.io.keypoints import OpenPoseSequence  # noqa: E402
from tracker.measure.detectors import detect_hands  # noqa: E402
from tracker.measure.stereo import hand_depth_from_detections, keypoint_depth  # noqa: E402

DATA = ROOT / ".." / "shared" / "data" / "pose2sim-balancing"
CAMS = ("cam_01", "cam_02", "cam_03", "cam_04")
MIN_CONF = 0.3  # keypoints_io's default


def load_keypoints(cam: str, n_frames: int) -> tuple[np.ndarray, np.ndarray]:
    """(T, 9, 2), (T, 9) for one camera via tracker.io.keypoints (its subject choice)."""
    seq = OpenPoseSequence(DATA / "pose" / f"cam{cam[-2:]}_json", "BODY_25B", min_confidence=MIN_CONF)
    recs = [seq.read(t) for t in range(n_frames)]
    return np.stack([r[0] for r in recs]), np.stack([r[1] for r in recs])


def load_reference_wrists(n_frames: int) -> np.ndarray:
    """(T, 2, 3) world metres of the right and left reference wrists (world = trc (Z, X, Y))."""
    lines = (DATA / "reference" / "triangulated-4cam.trc").read_text().splitlines()
    names = [n for n in lines[3].split("\t")[2:] if n]
    data = np.array([[float(v) for v in ln.split("\t")[:2 + 3 * len(names)]] for ln in lines[5:5 + n_frames]])
    out = np.full((n_frames, 2, 3), np.nan)
    for s, name in enumerate(("RWrist", "LWrist")):
        j = names.index(name)
        xyz = data[:, 2 + 3 * j: 5 + 3 * j]
        out[:, s] = xyz[:, [2, 0, 1]]
    return out


def run(n_frames: int, pairs: list[tuple[str, str]]) -> dict:
    cams = load_toml_calibration(DATA / "calibration.toml")
    ref = load_reference_wrists(n_frames)
    used = sorted({c for pair in pairs for c in pair})
    kp = {c: load_keypoints(c, n_frames) for c in used}
    caps = {c: cv2.VideoCapture(str(DATA / "videos" / f"cam{c[-2:]}.mp4")) for c in used}
    dets = {c: [] for c in used}
    t_det = []
    t_base = []
    for t in range(n_frames):
        for c in used:
            ok, img = caps[c].read()
            if not ok:
                raise SystemExit(f"{c}: cannot read frame {t}")
            t0 = time.perf_counter()
            cv2.cvtColor(img, cv2.COLOR_BGR2YCrCb)
            t1 = time.perf_counter()
            dets[c].append(detect_hands(img, kp[c][0][t], kp[c][1][t]))
            t2 = time.perf_counter()
            t_base.append(t1 - t0)
            t_det.append(t2 - t1)
    for cap in caps.values():
        cap.release()
    results = {}
    for p, s in pairs:
        err_hand, err_kp = [], []
        n_wf = 0
        for t in range(n_frames):
            for side in (0, 1):
                if not np.all(np.isfinite(ref[t, side])):
                    continue
                n_wf += 1
                z_ref = float(cams[p].depth(ref[t, side]))
                wrist_row = 0 if side == 0 else 5
                m = hand_depth_from_detections(cams[p], cams[s], dets[p][t][side], dets[s][t][side],
                                               kp[p][0][t][wrist_row])
                if m is not None:
                    err_hand.append(abs(m.depth_m - z_ref))
                k = keypoint_depth(cams[p], cams[s], kp[p][0][t], kp[s][0][t], wrist_row,
                                   conf_p=kp[p][1][t], conf_s=kp[s][1][t])
                if k is not None:
                    err_kp.append(abs(k.depth_m - z_ref))
        results[f"{p}+{s}"] = {
            "hand_median_mm": round(1000 * float(np.median(err_hand)), 1) if err_hand else None,
            "hand_p90_mm": round(1000 * float(np.percentile(err_hand, 90)), 1) if err_hand else None,
            "hand_share": round(len(err_hand) / max(n_wf, 1), 3),
            "keypoint_median_mm": round(1000 * float(np.median(err_kp)), 1) if err_kp else None,
            "keypoint_share": round(len(err_kp) / max(n_wf, 1), 3),
            "wrist_frames": n_wf,
        }
    return {
        "benchmark": "hand_depth",
        "frames": n_frames,
        "image_wh": [1080, 1920],
        "detect_hands_ms_per_image_median": round(1000 * float(np.median(t_det)), 3),
        "full_frame_ycrcb_ms_median": round(1000 * float(np.median(t_base)), 3),
        "detect_over_full_frame_ycrcb": round(float(np.median(t_det) / np.median(t_base)), 3),
        "pairs": results,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--pairs", default=None, help="comma-separated primary:stereo (default: all 12 ordered pairs)")
    args = ap.parse_args(argv)
    if not DATA.is_dir():
        print(json.dumps({"benchmark": "hand_depth", "skipped": f"{DATA} not found"}))
        return 0
    pairs = ([tuple(x.split(":")) for x in args.pairs.split(",")] if args.pairs
             else list(itertools.permutations(CAMS, 2)))
    print(json.dumps(run(args.frames, pairs)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
