"""Frames per second of `tracker run` on the demo recording (640x480 stereo), with and without
images in the .rrd, and the .rrd size per minute of recording.

    .venv/bin/python benchmarks/pipeline.py [--frames 300] [--recording DIR] [--runs images_online,...]

Run it with ``PYTHONPATH`` on another checkout (e.g. ``git archive REV | tar -x -C DIR``) to
time that code with the same script; alternate the two to compare on a shared machine.

Baseline in the same run: decoding the two videos alone (cv2.VideoCapture), the floor any
pipeline that reads the frames pays; decoded before each timed run and after the last, the
ratios use the median (``decode_only_s_each`` lists them). Prints one JSON line.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from tracker.io.config import load_config
from tracker.run.pipeline import run_to_files
from tracker.synthetic.motion import MotionSpec
from tracker.synthetic.rig import RigSpec
from tracker.synthetic.sequence import make_sequence
from tracker.synthetic.writer import write_recording


def _decode_only(cfg) -> tuple[float, float]:
    """Wall and CPU seconds (this process, every thread) to decode both videos with cv2.VideoCapture."""
    t0, c0 = time.perf_counter(), time.process_time()
    n = 0
    for p in cfg.video.paths.values():
        cap = cv2.VideoCapture(str(p))
        while cap.read()[0]:
            n += 1
        cap.release()
    return time.perf_counter() - t0, time.process_time() - c0


def _children_cpu() -> float:
    """CPU seconds of this process's reaped children (the image worker process of each run)."""
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--recording", help="folder of the demo recording: written there once, then reused "
                                        "(alternating runs of two checkouts read the same files)")
    ap.add_argument("--runs", default="images_online,no_images_online,images_offline",
                    help="comma-separated runs to time (default all three)")
    args = ap.parse_args()
    runs = [r for r in args.runs.split(",") if r]
    unknown = sorted(set(runs) - {"images_online", "no_images_online", "images_offline"})
    if unknown:
        ap.error(f"--runs: unknown run(s) {', '.join(unknown)}")
    tmp = Path(tempfile.mkdtemp(prefix="tracker-bench-"))
    rec_dir = Path(args.recording) if args.recording else tmp / "rec"
    cfg_path = rec_dir / "recording.toml"
    if not cfg_path.exists():
        seq = make_sequence(RigSpec(), MotionSpec(frames=args.frames,
                                                  hidden_hand=(args.frames // 2, args.frames // 2 + 30)),
                            pixel_noise_px=0.5, seed=7)
        cfg_path = write_recording(seq, rec_dir, images=True, name="bench")
    cfg = load_config(cfg_path)
    minutes = args.frames / cfg.fps / 60.0
    # warm the numba cache, the detectors and the imports (rerun's takes about 0.6 s, once per process)
    run_to_files(cfg, out=tmp / "warm.rrd", exports=[], offline=False, images=False, progress=False)
    out = {"frames": args.frames, "image_wh": list(cfg.load_cameras()["cam0"].size_wh), "fps_recording": cfg.fps}
    # the baseline is the noisiest figure of the run (one pass of 0.4-0.7 s on the shared machine):
    # decoded once before each timed run and once after the last, the ratios take the median
    decodes = [_decode_only(cfg)]
    for label, images, offline in (("images_online", True, False), ("no_images_online", False, False),
                                   ("images_offline", True, True)):
        if label not in runs:
            continue
        rrd = tmp / f"{label}.rrd"
        t0, c0, k0 = time.perf_counter(), time.process_time(), _children_cpu()
        res = run_to_files(cfg, out=rrd, exports=[], offline=offline, images=images, progress=False)
        wall = time.perf_counter() - t0
        cpu = time.process_time() - c0 + _children_cpu() - k0   # with the image worker's (run.measure_worker)
        out[f"{label}_fps"] = round(args.frames / wall, 1)
        # CPU time of the whole process and its image worker (every thread; the rerun SDK's own threads included): on a
        # shared machine it varies less than the wall time, and it shows what threads cost
        out[f"{label}_cpu_ms_per_frame"] = round(1000.0 * cpu / args.frames, 2)
        out[f"{label}_timings_s"] = res.timings_s
        out[f"{label}_rrd_mb_per_min"] = round(rrd.stat().st_size / 1e6 / minutes, 2)
        decodes.append(_decode_only(cfg))
    out["decode_only_s"] = round(float(np.median([w for w, _ in decodes])), 3)
    out["decode_only_cpu_s"] = round(float(np.median([c for _, c in decodes])), 3)
    out["decode_only_s_each"] = [round(w, 3) for w, _ in decodes]
    for label in runs:
        # time per frame of the run over the time per frame of decoding the two videos alone
        out[f"{label}_vs_decode_only"] = round(args.frames / out[f"{label}_fps"] / out["decode_only_s"], 2)
        out[f"{label}_cpu_vs_decode_only"] = round(out[f"{label}_cpu_ms_per_frame"] * args.frames / 1000.0
                                                   / max(out["decode_only_cpu_s"], 1e-9), 2)
    out["machine"] = f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores"
    out["load_avg_1min"] = round(os.getloadavg()[0], 2)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
