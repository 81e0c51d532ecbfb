"""A long keypoints-only recording streamed through `tracker run --online` into an .rrd + CSV:
peak RSS growth from frame 1,000 to the end, and frames per second per window.

    .venv/bin/python benchmarks/long_run.py [--frames 100000]

Target (issue 6): RSS growth under 100 MB from frame 1,000 to frame 100,000, steady fps.
Prints one JSON line. Baseline in the same run: the fps of the first window.
"""

from __future__ import annotations

import argparse
import json
import resource
import tempfile
import time
from pathlib import Path

from tracker.io.config import load_config
from tracker.run.pipeline import run_to_files
from tracker.synthetic.motion import MotionSpec
from tracker.synthetic.rig import RigSpec
from tracker.synthetic.writer import write_keypoints_only


def rss_mb() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=100_000)
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="tracker-long-"))
    t0 = time.perf_counter()
    cfg_path = write_keypoints_only(RigSpec(), MotionSpec(frames=args.frames), tmp / "rec",
                                    seed=11, name="long")
    write_s = time.perf_counter() - t0
    cfg = load_config(cfg_path)
    marks = sorted({1000, 10_000, 50_000, args.frames - 1} & set(range(args.frames)))
    window = max(args.frames // 10, 1)
    rss, fps, last = {}, [], [time.perf_counter()]

    def on_frame(t: int) -> None:
        if t in marks:
            rss[t] = round(rss_mb(), 1)
        if (t + 1) % window == 0:
            now = time.perf_counter()
            fps.append(round(window / (now - last[0]), 1))
            last[0] = now

    t0 = time.perf_counter()
    res = run_to_files(cfg, out=tmp / "long.rrd", exports=[tmp / "long.csv"], offline=False, images=False,
                       progress=False, on_frame=on_frame)
    wall = time.perf_counter() - t0
    first = rss.get(1000, float("nan"))
    print(json.dumps({
        "frames": len(res.frames), "write_recording_s": round(write_s, 1), "run_s": round(wall, 1),
        "fps_mean": round(len(res.frames) / wall, 1), "fps_per_window": fps,
        "fps_last_over_first_window": round(fps[-1] / fps[0], 2) if fps else None,
        "rss_mb_at_frame": rss, "rss_growth_mb_from_1000": round(max(rss.values()) - first, 1),
        "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0, 1),
        "rrd_mb": round((tmp / "long.rrd").stat().st_size / 1e6, 1),
    }))


if __name__ == "__main__":
    main()
