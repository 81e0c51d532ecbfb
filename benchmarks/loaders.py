"""Loader speed on the shared recording: OpenPose JSON, video frames (sequential vs seeking), config.

Run: .venv/bin/python benchmarks/loaders.py   (prints one JSON line; needs ../shared/data/pose2sim-balancing)
The machine is shared and noisy: the figure to compare is the ratio measured in the same run.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from tracker.io.config import load_config  # noqa: E402
from tracker.io.frames import FrameSource  # noqa: E402
from tracker.io.keypoints import open_keypoints  # noqa: E402

SHARED = REPO / ".." / "shared" / "data" / "pose2sim-balancing"


def best_of(fn, n: int = 3) -> float:
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main() -> None:
    if not SHARED.is_dir():
        print(json.dumps({"skipped": "../shared/data/pose2sim-balancing not found"}))
        return
    cfg_path = REPO / "configs" / "pose2sim-balancing-video.toml"
    t_cfg = best_of(lambda: load_config(cfg_path))
    cfg = load_config(cfg_path)

    def read_keypoints():
        for seq in open_keypoints(cfg.keypoints, cfg.views).values():
            for t in range(len(seq)):
                seq.read(t)

    t_kp = best_of(read_keypoints)
    n_kp = sum(len(s) for s in open_keypoints(cfg.keypoints, cfg.views).values())
    video = cfg.video.paths["cam_01"]

    def sequential():
        with FrameSource(video) as src:
            for t in range(len(src)):
                src.read(t)

    order = np.random.default_rng(0).permutation(100)

    def seeking():  # every read a seek (random order)
        with FrameSource(video) as src:
            for t in order:
                src.read(int(t))

    t_seq = best_of(sequential)
    t_seek = best_of(seeking, 1)
    print(json.dumps({
        "config_load_ms": round(1e3 * t_cfg, 2),
        "openpose_ms_per_file": round(1e3 * t_kp / n_kp, 3),
        "openpose_files": n_kp,
        "video_sequential_ms_per_frame": round(1e3 * t_seq / 100, 2),
        "video_seek_ms_per_frame": round(1e3 * t_seek / 100, 2),
        "seek_over_sequential": round(t_seek / t_seq, 2),
    }))


if __name__ == "__main__":
    main()
