"""Time the offline pass, the Rerun log stage and the read stage on their own, in one process.

    .venv/bin/python benchmarks/offline_stages.py [--recording DIR] [--reps 3] [--set SECTION.KEY=VALUE]

The streaming pass runs once (with images, into a sink that keeps each frame's record); then,
``--reps`` times each:
- ``offline``: ``run_offline`` on the streaming result (the pipeline's ``offline`` stage, main thread);
- ``log``: the kept frame records logged into a fresh ``RerunSink`` (``log_frame`` and ``close``);
- ``read``: every frame read as the prefetch thread reads it (``prefetch.read_frame``: keypoints,
  video decoding, the JPEGs), here alone, without the main thread competing for the interpreter lock.
The minimum CPU and wall seconds of the repetitions are printed as one JSON line. Run it with
``PYTHONPATH`` on another checkout to time that code; alternate the two on a shared machine.
``--recording``: the demo recording of ``benchmarks/pipeline.py`` (default: written in a temporary folder).
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

from tracker.io.config import load_config
from tracker.review.rerun_log import RerunSink
from tracker.run.offline import run_offline
from tracker.run.params import make_params
from tracker.run.pipeline import open_recording
from tracker.run.prefetch import jpeg_encoder, read_frame
from tracker.run.recording import Recording
from tracker.run.stream import stream
from tracker.synthetic.motion import MotionSpec
from tracker.synthetic.rig import RigSpec
from tracker.synthetic.sequence import make_sequence
from tracker.synthetic.writer import write_recording


class _Keeping(RerunSink):
    """A sink that also keeps every frame record it logs (for the log stage's replay)."""

    def __init__(self, *a, **kw) -> None:
        super().__init__(*a, **kw)
        self.kept_init = kw
        self.kept: list = []

    def log_frame(self, rec) -> None:
        self.kept.append(rec)
        super().log_frame(rec)


def _timed(fn) -> tuple[float, float]:
    t0, c0 = time.perf_counter(), time.process_time()
    fn()
    return time.perf_counter() - t0, time.process_time() - c0


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--recording", help="folder of the demo recording (written there once, then reused)")
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="tracker-stages-"))
    rec_dir = Path(args.recording) if args.recording else tmp / "rec"
    cfg_path = rec_dir / "recording.toml"
    if not cfg_path.exists():
        seq = make_sequence(RigSpec(), MotionSpec(frames=300, hidden_hand=(150, 180)), pixel_noise_px=0.5, seed=7)
        cfg_path = write_recording(seq, rec_dir, images=True, name="bench")
    cfg = load_config(cfg_path, args.set)
    rec = open_recording(cfg, images=True, recorded=True)
    params = make_params(cfg, rec.cameras, rec.views)
    cams = list(rec.cameras.values())
    sink = _Keeping(tmp / "stream.rrd", recording_name="stages", cameras=cams, primary=cfg.cameras.primary,
                    stereo=cfg.cameras.stereo, fps=cfg.fps, images=True)
    result, _ = stream(rec, params, sink, keep=True, images=True, n_frames=rec.n_frames)
    rec.close()
    sink.close()
    T = len(result.measurements)

    def offline() -> None:
        run_offline(result.measurements, result.candidates, result.L_warmup or params.cparams.typical_L(), params)

    def log() -> None:
        s = RerunSink(tmp / "replay.rrd", **sink.kept_init)
        for r in sink.kept:
            s.log_frame(r)
        s.close()

    def read() -> None:
        r = Recording(cfg, need_images=True)
        enc = jpeg_encoder([cfg.cameras.primary, cfg.cameras.stereo], int(cfg.output.jpeg_quality))
        for t in range(r.n_frames):
            read_frame(r, t, enc)
        r.close()

    out: dict = {"frames": T}
    for name, fn in (("offline", offline), ("log", log), ("read", read)):
        fn()   # the first call loads what each stage loads once per process
        runs = [_timed(fn) for _ in range(max(1, args.reps))]
        out[f"{name}_wall_s"] = round(min(w for w, _ in runs), 3)
        out[f"{name}_cpu_s"] = round(min(c for _, c in runs), 3)
        out[f"{name}_cpu_ms_per_frame"] = round(1000.0 * out[f"{name}_cpu_s"] / max(T, 1), 2)
    out["load_avg_1min"] = round(os.getloadavg()[0], 2)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
