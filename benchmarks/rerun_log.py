"""Cost of RerunSink.log_frame per frame, with and without 640x480 JPEG images.

Run: .venv/bin/python benchmarks/rerun_log.py  (prints one JSON line)
Baseline measured in the same run: cv2.imencode of one 640x480 frame (JPEG q85), the cost the
pipeline pays anyway to get the bytes; the budget is 1/60 s per frame for the whole pipeline.
"""

from __future__ import annotations

import json
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from test_rerun_log import make_cameras, make_jpeg, make_record  # noqa: E402

from tracker.review.rerun_log import RerunSink  # noqa: E402

N = 300


def run(records, tmp: Path, name: str, *, images: bool, flush_every: int, cams) -> dict:
    path = tmp / f"{name}.rrd"
    sink = RerunSink(path, recording_name=name, cameras=cams, primary="cam0", stereo="cam1", fps=60.0,
                     images=images, flush_every=flush_every)
    t0 = time.perf_counter()
    for r in records:
        sink.log_frame(r)
    t1 = time.perf_counter()
    sink.close()
    t2 = time.perf_counter()
    return {"ms_per_frame": 1000 * (t1 - t0) / len(records), "close_ms": 1000 * (t2 - t1),
            "mb": path.stat().st_size / 1e6}


def main() -> None:
    rng = np.random.default_rng(0)
    cams = make_cameras(rng, 2)
    frame_img, jpeg = make_jpeg(rng)
    t0 = time.perf_counter()
    for _ in range(50):
        cv2.imencode(".jpg", frame_img, [cv2.IMWRITE_JPEG_QUALITY, 85])
    encode_ms = 1000 * (time.perf_counter() - t0) / 50
    records = [make_record(rng, cams, f, fps=60.0, jpeg=jpeg, n_candidates=8) for f in range(N)]
    out = {"frames": N, "views": 2, "candidates": 8, "jpeg_kb": len(jpeg) / 1e3, "baseline_imencode_ms": encode_ms}
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        run(records[:20], tmp, "warmup", images=True, flush_every=1, cams=cams)
        for name, images, flush in (("images_flush1", True, 1), ("images_flush10", True, 10),
                                    ("noimages_flush1", False, 1), ("noimages_flush10", False, 10)):
            res = run(records, tmp, name, images=images, flush_every=flush, cams=cams)
            res["ratio_to_imencode"] = res["ms_per_frame"] / encode_ms
            res["share_of_60fps_budget"] = res["ms_per_frame"] / (1000 / 60)
            out[name] = {k: round(v, 3) for k, v in res.items()}
    print(json.dumps(out))


if __name__ == "__main__":
    main()
