"""``tracker demo``: a built-in synthetic stereo recording, tracked end to end.

Generates a seeded recording with ``tracker.synthetic`` (rendered images, so the hand and eye
detectors run too) beside the output (``recordings/demo/`` for the default ``recordings/demo.rrd``, git-ignored), runs the
tracker on it, writes ``recordings/demo.rrd`` and prints the summary, which leads with the final
track's error against the ground truth (its median and 90th percentile "vs reference"; each figure once).
"""

from __future__ import annotations

from pathlib import Path

from tracker.errors import ConfigError
from tracker.io.config import load_config
from tracker.run import solver_warmup
from tracker.run.pipeline import outputs_text, run_to_files
from tracker.run.summary import format_summary

DEMO_SEED = 7


def make_demo(out_dir: Path, frames: int, *, images: bool = True, realistic_errors: bool = False) -> Path:
    """Write the demo recording into ``out_dir``; returns its config path.

    realistic_errors : keypoints carry ``DetectorErrors()`` (a 2D detector's biased, time- and
        view-correlated errors with outliers) on top of the 0.5 px noise; default off (unchanged files).
    """
    from tracker.synthetic.detector_errors import DetectorErrors
    from tracker.synthetic.motion import MotionSpec
    from tracker.synthetic.rig import RigSpec
    from tracker.synthetic.sequence import make_sequence
    from tracker.synthetic.writer import write_recording

    rig = RigSpec()
    # one hand hides behind the back for a while, so the occlusion mode (N from the eyes) runs too
    hidden = (int(0.5 * frames), int(0.6 * frames)) if frames >= 60 else None
    motion = MotionSpec(frames=frames, hidden_hand=hidden)
    seq = make_sequence(rig, motion, pixel_noise_px=0.5, seed=DEMO_SEED,
                        detector_errors=DetectorErrors() if realistic_errors else None)
    return write_recording(seq, out_dir, images=images, name="demo")


def command(args) -> int:
    if args.frames < 10:
        raise ConfigError(f"must be at least 10, got {args.frames}", field="--frames")
    out = Path(args.out).resolve()
    if out.suffix != ".rrd":
        raise ConfigError(f"must end in .rrd, got {args.out!r}", field="--out")
    solver_warmup.start()   # compile (first run) or load the solver while the recording is written
    cfg_path = make_demo(out.parent / out.stem, args.frames, realistic_errors=getattr(args, "realistic_errors", False))
    cfg = load_config(cfg_path)
    result = run_to_files(cfg, out=out, exports=[out.with_suffix(".csv")], offline=True,
                          images=not args.no_images, progress=not getattr(args, "no_progress", False))
    print(format_summary(result.summary))   # its errors "vs reference" are against the ground truth
    print(outputs_text(out, [out.with_suffix(".csv")], frames=len(result.frames), fps=cfg.fps,
                       images=not args.no_images))
    return 0
