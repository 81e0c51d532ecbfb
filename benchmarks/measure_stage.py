"""Time per frame of the streaming pass's measure stage alone, and a digest of what it measured.

    .venv/bin/python benchmarks/measure_stage.py [--recording DIR] [--frames 300] [--passes 2]

The frames (keypoints and decoded images) of the demo recording that ``benchmarks/pipeline.py``
writes (``--recording``, e.g. /tmp/pipe_rec) are read into memory once; then
``stages.measure_images`` and ``measure_keypoints`` (+ ``offset_neck``, as ``stream.StreamPass.step`` calls them) runs over
them ``--passes`` times after a warm-up pass. Prints one JSON line: wall and CPU ms per frame of
each pass, and a SHA-1 of every Measurement field, the frame flags, the detections and the
hand outcomes, bit for bit. Run it with ``PYTHONPATH`` on two checkouts, alternating: the same
digest means the stage measured the same numbers.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import pickle
import time
from collections import Counter

import numpy as np

from tracker.io.config import load_config
from tracker.measure.neck import offset_neck
from tracker.run.recording import Recording
from tracker.run.stages import measure_images, measure_keypoints


def _digest(outs: list, outcomes: dict) -> str:
    rows = []
    for m, flags, dets in outs:
        fields = {k: getattr(m, k) for k in m.__dataclass_fields__}
        rows.append(({k: (v.tobytes() + str(v.shape).encode() if isinstance(v, np.ndarray) else repr(v))
                      for k, v in fields.items()}, flags,
                     {v: {k: a.tobytes() for k, a in d.items()} for v, d in dets.items()}))
    rows.append(dict(outcomes))
    return hashlib.sha1(pickle.dumps(rows)).hexdigest()


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--recording", required=True, help="folder of the demo recording (benchmarks/pipeline.py --recording)")
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--passes", type=int, default=2)
    args = ap.parse_args()
    cfg = load_config(os.path.join(args.recording, "recording.toml"))
    rec = Recording(cfg, need_images=True)
    frames = [rec.read(t) for t in range(min(args.frames, rec.n_frames))]
    primary = rec.cameras[cfg.cameras.primary]
    outcomes: Counter = Counter()

    def one_pass() -> list:
        outs = []
        for t, (kp, imgs, flags) in enumerate(frames):
            dets: dict = {}
            fl = list(flags)
            im = measure_images(rec, t, kp, imgs, fl, dets)
            outcomes.update(im.hand_outcomes)
            outs.append((offset_neck(primary, measure_keypoints(rec, t, kp, im), cfg.measurements.eye_neck_offset_m),
                         fl, dets))
        return outs

    one_pass()   # warm-up: the numba kernels, the rectification, the cascades
    wall, cpu = [], []
    for _ in range(args.passes):
        outcomes.clear()
        t0, c0 = time.perf_counter(), time.process_time()
        outs = one_pass()
        wall.append(round(1000.0 * (time.perf_counter() - t0) / len(frames), 2))
        cpu.append(round(1000.0 * (time.process_time() - c0) / len(frames), 2))
    print(json.dumps({"frames": len(frames), "wall_ms_per_frame": wall, "cpu_ms_per_frame": cpu,
                      "digest": _digest(outs, outcomes), "load_avg_1min": round(os.getloadavg()[0], 2)}))


if __name__ == "__main__":
    main()
