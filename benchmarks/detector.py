"""The embedded 2D detector against OpenPose's keypoints on the shared take (issue 27, item 1).

Writes two copies of configs/pose2sim-balancing-video.toml to a work folder (default
/tmp/tracker-bench-detector; paths made absolute, images off): one reading the shipped OpenPose
JSON (``keypoints.format = "openpose"``), one detecting in the videos (``"detect"``). Then:

1. detection: ``tracker.run.detect.ensure_detected`` from scratch (``force``), its wall time and
   CPU per frame against the detector alone (decoding and mediapipe's Pose on every frame, nothing else), the person found per view, and a second call that must reuse every view;
2. 2D: per camera, the arm keypoints' median error against the reference reprojected into the view
   (``primary_bound.detection_errors``), and the detected keypoints' median distance to OpenPose's;
3. ``pipeline.run`` (offline, no sink) with each source in primary mode (the config's cam_01 +
   cam_04, four views), all-views with the four cameras, and (not with --quick) all-views on each of
   the 6 camera pairs: the summary's median elbow/shoulder error of the final track (``smoothed``),
   the final wrists/elbows/shoulders/neck medians, the run's time (warm: one untimed run of each source
   first; the detect run reads the cached detections), and detect / openpose ratios;
4. left/right flips: per view, the frames where the detector's own labels (the stored ones with the
   manifest's recorded swaps undone) are flipped against OpenPose's (nearer to its mirror), and how
   many of them each run flagged ``lr-swap:<view>`` (the detection stage swapped them back: with 4
   views after the detection, with 2 in each pair run), with the flagged frames that were not flipped.

Run: PYTHONPATH=. .venv/bin/python benchmarks/detector.py [--quick] [--work DIR]
     (needs ../shared and the detector: pip install --no-deps -r constraints-detect.txt; prints a table
     and one JSON line)
"""

from __future__ import annotations

import argparse
import itertools
import json
import logging
import re
import sys
import time
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

import bench_common  # noqa: E402
import primary_bound  # noqa: E402

from tracker.io.config import load_config  # noqa: E402
from tracker.io.keypoints import OpenPoseSequence  # noqa: E402
from tracker.run import detect, pipeline  # noqa: E402

SOURCE_CONFIG = ROOT / "configs" / "pose2sim-balancing-video.toml"
CAMS = ("cam_01", "cam_02", "cam_03", "cam_04")


def write_configs(work: Path) -> dict[str, Path]:
    """The two configs (``openpose``, ``detect``) in ``work``, their relative paths made absolute."""
    work.mkdir(parents=True, exist_ok=True)
    text = SOURCE_CONFIG.read_text()
    shared = (ROOT / ".." / "shared").resolve()
    text = text.replace('"../shared', f'"{shared}')
    text = re.sub(r"(?m)^images = true", "images = false", text)
    out = {}
    for fmt in ("openpose", "detect"):
        t = re.sub(r'(?m)^name = ".*"', f'name = "p2s-{fmt}"', text)
        t = re.sub(r'(?m)^format = "openpose"', f'format = "{fmt}"', t)
        path = work / f"{fmt}.toml"
        path.write_text(t)
        out[fmt] = path
    return out


def detection_cost(cfg) -> dict:
    """Detection from scratch and the reuse after it."""
    t0 = time.perf_counter()
    found = detect.ensure_detected(cfg, force=True)
    wall = time.perf_counter() - t0
    frames = sum(d.frames for d in found.values())
    t1 = time.perf_counter()
    again = detect.ensure_detected(cfg)
    reuse = time.perf_counter() - t1
    return {"wall_s": round(wall, 2), "frames": frames, "processes": min(len(found), detect.usable_cores()),
            "cpu_ms_per_frame": round(1000 * sum(d.cpu_s for d in found.values()) / max(frames, 1), 1),
            "found": {v: f"{d.found}/{d.frames}" for v, d in found.items()},
            "reused_all": all(d.reused for d in again.values()), "reuse_s": round(reuse, 3),
            "_folders": {v: d.folder for v, d in found.items()}}


def raw_detector_cost(cfg) -> dict:
    """The detector's own cost, the stage's baseline: each video decoded with OpenCV and every frame
    given to mediapipe's video-mode Pose (the same model, nothing else), in this process. CPU ms a
    frame (``time.process_time``: every thread of the process, as the stage's figure), decoding included."""
    import cv2  # noqa: PLC0415

    from tracker.measure.pose_detector import MODEL_COMPLEXITY, import_mediapipe, native_stderr_quiet  # noqa: PLC0415

    mp = import_mediapipe()
    cpu, frames = 0.0, 0
    with native_stderr_quiet():
        for v in CAMS:
            cap = cv2.VideoCapture(str(cfg.video.paths[v]))
            with mp.solutions.pose.Pose(static_image_mode=False, model_complexity=MODEL_COMPLEXITY) as pose:
                c0 = time.process_time()
                while True:
                    ok, bgr = cap.read()
                    if not ok:
                        break
                    pose.process(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
                    frames += 1
                cpu += time.process_time() - c0
            cap.release()
    return {"frames": frames, "cpu_ms_per_frame": round(1000 * cpu / max(frames, 1), 1)}


def vs_openpose(cfg_op, folders: dict) -> dict:
    """Per view: median distance (px) of the detected arm keypoints to OpenPose's, all frames, and the
    share of frames over 100 px (left/right flips, the other person)."""
    out = {}
    for v in CAMS:
        a = OpenPoseSequence(folders[v], "BODY_25", cfg_op.keypoints.min_confidence)
        b = OpenPoseSequence(cfg_op.keypoints.paths[v], cfg_op.keypoints.model, cfg_op.keypoints.min_confidence)
        d = np.array([np.linalg.norm(a.read(t)[0][:6] - b.read(t)[0][:6], axis=1) for t in range(min(len(a), len(b)))])
        with warnings.catch_warnings():   # a frame with no arm joint seen in one of the two is NaN
            warnings.simplefilter("ignore", RuntimeWarning)
            frame = np.nanmedian(d, axis=1)
        out[v] = {"median_px": round(float(np.nanmedian(d)), 1),
                  "first10_median_px": round(float(np.nanmedian(d[:10])), 1),
                  "frames_over_100px": int(np.sum(frame > 100))}
    return out


#: the record's mirror (RWrist RElbow RShoulder LShoulder LElbow LWrist REye LEye Nose)
MIRROR9 = [5, 4, 3, 2, 1, 0, 7, 6, 8]


def flipped_frames(cfg_op, folders: dict) -> dict[str, list[int]]:
    """Per view, the frames whose detector labels are left/right flipped against OpenPose's: the stored
    labels with the manifest's swaps undone nearer (mean of the six arm joints) to OpenPose's mirror."""
    from tracker.io.detections import read_manifest

    out = {}
    for v in CAMS:
        swapped = set((read_manifest(folders[v]) or {}).get("lr_swapped", []))
        a = OpenPoseSequence(folders[v], "BODY_25", cfg_op.keypoints.min_confidence)
        b = OpenPoseSequence(cfg_op.keypoints.paths[v], cfg_op.keypoints.model, cfg_op.keypoints.min_confidence)
        found = []
        for t in range(min(len(a), len(b))):
            uv, ref = a.read(t)[0], b.read(t)[0]
            if t in swapped:
                uv = uv[MIRROR9]
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                keep = np.nanmean(np.linalg.norm(uv[:6] - ref[:6], axis=1))
                flip = np.nanmean(np.linalg.norm(uv[MIRROR9][:6] - ref[:6], axis=1))
            if flip < keep:
                found.append(t)
        out[v] = found
    return out


def run_one(path: Path, overrides: list[str]) -> dict:
    cfg = load_config(path, overrides)
    t0 = time.perf_counter()
    res = pipeline.run(cfg, sink=None, offline=True, images=False, progress=False)
    s = res.summary
    final = (s.get("median_error_mm") or {}).get("final", {})
    return {"arm_mm": s["median_arm_error_mm"].get("final"),
            "final_mm": {k: v for k, v in final.items() if k != "elbows+shoulders"},
            "run_s": round(time.perf_counter() - t0, 2), "read_s": round(s["timings_s"].get("read", float("nan")), 2),
            "lr_swap": {v: [t for t, f in enumerate(res.flags) if f"lr-swap:{v}" in f] for v in CAMS
                        if any(f"lr-swap:{v}" in f for f in res.flags)}}


def runs(paths: dict[str, Path], quick: bool) -> dict:
    setups = {"primary": ["measurements.joints=primary"],
              "all-views 4 cams": ["measurements.joints=all-views"]}
    if not quick:
        for p, q in itertools.combinations(CAMS, 2):
            setups[f"all-views {p}+{q}"] = ["measurements.joints=all-views", f"cameras.primary={p}",
                                            f"cameras.stereo={q}", f'cameras.views=["{p}", "{q}"]']
    out = {}
    for fmt in ("openpose", "detect"):   # untimed: numba's compile and the first reads, so each run below is warm
        run_one(paths[fmt], setups["primary"])
    for name, ov in setups.items():
        row = {fmt: run_one(paths[fmt], ov) for fmt in ("openpose", "detect")}
        row["ratio"] = round(row["detect"]["arm_mm"] / row["openpose"]["arm_mm"], 3)
        row["run_ratio"] = round(row["detect"]["run_s"] / row["openpose"]["run_s"], 3)
        out[name] = row
    pairs = [r for k, r in out.items() if "+" in k]
    if pairs:
        med = {fmt: float(np.median([r[fmt]["arm_mm"] for r in pairs])) for fmt in ("openpose", "detect")}
        out["all-views, median over the 6 pairs"] = {"openpose": {"arm_mm": med["openpose"]},
                                                     "detect": {"arm_mm": med["detect"]},
                                                     "ratio": round(med["detect"] / med["openpose"], 3)}
    return out


def flip_rows(runs_: dict, flipped: dict[str, list[int]]) -> dict:
    """Per run and view with flipped frames or flags: repaired (flagged and flipped) of flipped, false flags."""
    out = {}
    for name, r in runs_.items():
        for fmt in ("openpose", "detect"):
            if "run_s" not in r[fmt]:    # the median over the pairs
                continue
            flagged = r[fmt].get("lr_swap", {})
            for v in CAMS:
                f = set(flagged.get(v, []))
                g = set(flipped[v]) if fmt == "detect" else set()
                in_run = fmt == "openpose" or "+" not in name or v in name
                if in_run and (f or g):
                    out[f"{name} {fmt} {v}"] = {"repaired": len(f & g), "flipped": len(g), "false": len(f - g)}
    return out


def table(res: dict) -> str:
    lines = ["| run | OpenPose mm | detected mm | ratio | OpenPose run s | detect run s (cached) | ratio |",
             "| --- | --- | --- | --- | --- | --- | --- |"]
    for name, r in res["runs"].items():
        lines.append(f"| {name} | {r['openpose']['arm_mm']:.1f} | {r['detect']['arm_mm']:.1f} | {r['ratio']:.2f} | "
                     f"{r['openpose'].get('run_s', '')} | {r['detect'].get('run_s', '')} | {r.get('run_ratio', '')} |")
    lines.append("")
    lines.append("| camera | arm px vs reference, OpenPose | detected | detected vs OpenPose px (first 10) | "
                 "frames > 100 px off |")
    lines.append("| --- | --- | --- | --- | --- |")
    for v in CAMS:
        o, d, x = res["2d_openpose"][v], res["2d_detect"][v], res["detected_vs_openpose"][v]
        lines.append(f"| {v} | {o['arm_median_px']} | {d['arm_median_px']} | {x['median_px']} "
                     f"({x['first10_median_px']}) | {x['frames_over_100px']} |")
    lines.append("")
    lines.append("flipped frames (detector vs OpenPose): "
                 + ", ".join(f"{v} {len(f)}" for v, f in res["flipped"].items()))
    lines.append("| run, source, view | repaired (flagged lr-swap) | of flipped | false flags |")
    lines.append("| --- | --- | --- | --- |")
    for k, x in res["flips"].items():
        lines.append(f"| {k} | {x['repaired']} | {x['flipped']} | {x['false']} |")
    c = res["detection"]
    lines.append("")
    lines.append(f"detection: {c['frames']} frames in {c['wall_s']} s on {c['processes']} processes, "
                 f"{c['cpu_ms_per_frame']} ms CPU a frame (decoding included); person found {c['found']}; "
                 f"rerun reused every view: {c['reused_all']} ({c['reuse_s']} s)")
    raw = res["detector_alone"]
    lines.append(f"the detector alone (decoding + mediapipe's Pose, one process): {raw['cpu_ms_per_frame']} ms CPU a "
                 f"frame; the stage / the detector alone: {c['cpu_ms_per_frame'] / raw['cpu_ms_per_frame']:.2f}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="skip the 6 pairs")
    ap.add_argument("--work", default="/tmp/tracker-bench-detector", help="folder for the configs and detections")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.ERROR)
    if not (ROOT / ".." / "shared" / "data" / "pose2sim-balancing").is_dir():
        print(json.dumps({"skipped": "../shared/data/pose2sim-balancing not found"}))
        return
    paths = write_configs(Path(args.work))
    cfg_op, cfg_det = load_config(paths["openpose"]), load_config(paths["detect"])
    res: dict = {"date": time.strftime("%Y-%m-%d"), "machine": bench_common.machine()}
    res["detection"] = detection_cost(cfg_det)
    res["detector_alone"] = raw_detector_cost(cfg_det)
    res["detected_vs_openpose"] = vs_openpose(cfg_op, res["detection"]["_folders"])
    res["2d_openpose"] = primary_bound.detection_errors(cfg_op)
    res["2d_detect"] = primary_bound.detection_errors(cfg_det)
    res["runs"] = runs(paths, args.quick)
    res["flipped"] = flipped_frames(cfg_op, res["detection"]["_folders"])
    res["flips"] = flip_rows(res["runs"], res["flipped"])
    print(table(res))
    print(json.dumps(bench_common.round_floats(res, 2), default=str))


if __name__ == "__main__":
    main()
