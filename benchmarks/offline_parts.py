"""Where the offline pass's time goes: `run_offline` on the demo's synthetic stereo recording (the one
`benchmarks/pipeline.py` writes: 640x480, 300 frames), by part, CPU and wall milliseconds per frame.

    PYTHONPATH=. .venv/bin/python benchmarks/offline_parts.py [--frames 300] [--recording DIR] [--repeat 3]

The streaming pass runs once (no sink); then the offline pass runs ``--repeat`` times (after one
warm-up) with its parts timed exclusively (a part's time leaves out the parts it calls): the
proportion search, the scale choice, the candidate rebuilds, the Viterbi choices and margins, RTS,
the refinement; "rest" is the pass's time outside them. The medians over the repeats. Run it with
``PYTHONPATH`` on another checkout to time that code with the same script (alternate on a shared
machine). Prints one JSON line.
"""

from __future__ import annotations

import argparse
import functools
import json
import tempfile
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

from tracker.choose import body_model as body_mod
from tracker.choose.viterbi import OfflinePath
from tracker.io.config import load_config
from tracker.run import offline as off_mod
from tracker.run.params import RunParams, make_params
from tracker.run.pipeline import open_recording
from tracker.run.stream import stream
from tracker.synthetic.motion import MotionSpec
from tracker.synthetic.rig import RigSpec
from tracker.synthetic.sequence import make_sequence
from tracker.synthetic.writer import write_recording

#: (part, module, attribute) wrapped for timing; the offline module's own names (it imports them)
PARTS = (
    ("proportion search", off_mod, "calibrate_proportions"),
    ("scale choice", body_mod, "choose_scale"),
    ("candidate rebuilds", RunParams, "candidates"),
    ("viterbi choices (the scale choice's and the pass's)", OfflinePath, "choose"),
    ("viterbi margins", OfflinePath, "min_marginals"),
    ("rts", off_mod, "smooth_track"),
    ("refinement", off_mod, "refine_track"),
)


def _instrument(acc: dict) -> None:
    """Wrap every part so its exclusive (wall, CPU) seconds add up in ``acc``."""
    stack: list[list[float]] = []          # per active part: [child wall, child cpu]

    def wrap(name, fn):
        @functools.wraps(fn)
        def timed(*a, **k):
            t0, c0 = time.perf_counter(), time.process_time()
            stack.append([0.0, 0.0])
            try:
                return fn(*a, **k)
            finally:
                child = stack.pop()
                w, c = time.perf_counter() - t0, time.process_time() - c0
                acc[name][0] += w - child[0]
                acc[name][1] += c - child[1]
                if stack:
                    stack[-1][0] += w
                    stack[-1][1] += c
        return timed

    for name, owner, attr in PARTS:   # a part renamed away must fail here, not vanish from the table
        setattr(owner, attr, wrap(name, getattr(owner, attr)))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--recording", help="folder of the demo recording (written there once, then reused)")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    rec_dir = Path(args.recording) if args.recording else Path(tempfile.mkdtemp(prefix="tracker-off-")) / "rec"
    cfg_path = rec_dir / "recording.toml"
    if not cfg_path.exists():   # the same recording as benchmarks/pipeline.py's
        seq = make_sequence(RigSpec(), MotionSpec(frames=args.frames,
                                                  hidden_hand=(args.frames // 2, args.frames // 2 + 30)),
                            pixel_noise_px=0.5, seed=7)
        cfg_path = write_recording(seq, rec_dir, images=True, name="bench")
    cfg = load_config(cfg_path)
    rec = open_recording(cfg, images=False, recorded=False)
    params = make_params(cfg, rec.cameras, rec.views)
    res, _ = stream(rec, params, None, keep=True, images=False, n_frames=rec.n_frames)
    rec.close()
    T = len(res.measurements)

    def once():
        return off_mod.run_offline(res.measurements, res.candidates, res.L_warmup or params.cparams.typical_L(), params)

    once()                                            # warm: numba kernels loaded, caches filled
    acc: dict = defaultdict(lambda: [0.0, 0.0])
    _instrument(acc)
    runs = []
    for _ in range(args.repeat):
        acc.clear()
        t0, c0 = time.perf_counter(), time.process_time()
        track = once()
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        parts = {k: v[:] for k, v in acc.items()}
        parts["rest"] = [wall - sum(v[0] for v in acc.values()), cpu - sum(v[1] for v in acc.values())]
        runs.append((wall, cpu, parts))
    names = [p for p, _, _ in PARTS if any(p in r[2] for r in runs)] + ["rest"]
    out = {"frames": T, "repeat": args.repeat,
           "offline_wall_ms_per_frame": round(1e3 * float(np.median([r[0] for r in runs])) / T, 2),
           "offline_cpu_ms_per_frame": round(1e3 * float(np.median([r[1] for r in runs])) / T, 2),
           "parts_cpu_ms_per_frame": {n: round(1e3 * float(np.median([r[2].get(n, [0, 0])[1] for r in runs])) / T, 2)
                                      for n in names},
           "parts_wall_ms_per_frame": {n: round(1e3 * float(np.median([r[2].get(n, [0, 0])[0] for r in runs])) / T, 2)
                                       for n in names},
           "chosen_frames": int(np.sum(track.index >= 0))}
    print(json.dumps(out))


if __name__ == "__main__":
    main()
