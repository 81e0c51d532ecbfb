"""Hands mode's wrist depth on the demo's narrow rig (issue 13): the hand's depth alone against the
hand and the wrist keypoints' stereo combined (``experimental.fuse_keypoint_wrists``).

The demo's recording (``tracker.run.demo``: ``RigSpec()``, a 12 cm rig at 2.5 m, rendered hands,
0.5 px keypoint noise) with seeds 7 (the demo's), 8 and 9 is written once per seed under --out,
then ``pipeline.run`` (offline pass) runs on it with
  kp    : ``measurements.wrists = "keypoints"``,
  hands : ``wrists = "hands"``, ``fuse_keypoint_wrists = false`` (the hand's depth is the wrist's),
  fuse  : ``wrists = "hands"``, ``fuse_keypoint_wrists = true``.
Prints per seed and variant the median error (mm) against the truth of the exported wrists, and
of the elbows and shoulders for the smoothed (final) and the online track.

Run: PYTHONPATH=$PWD .venv/bin/python benchmarks/wrist_fusion_demo.py [--seeds 7,8,9] [--frames 120]
     [--out /tmp/wrist_fusion_demo]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tracker.geometry.skeleton import Joint  # noqa: E402
from tracker.io.config import load_config  # noqa: E402
from tracker.run import pipeline, summary  # noqa: E402

VARIANTS = {
    "kp": ("measurements.wrists=keypoints",),
    "hands": ("measurements.wrists=hands", "experimental.fuse_keypoint_wrists=false"),
    "fuse": ("measurements.wrists=hands", "experimental.fuse_keypoint_wrists=true"),
}


def demo_recording(out_dir: Path, seed: int, frames: int) -> Path:
    """The demo's recording (``tracker.run.demo.make_demo``) with another seed; its config path."""
    from tracker.synthetic.motion import MotionSpec
    from tracker.synthetic.rig import RigSpec
    from tracker.synthetic.sequence import make_sequence
    from tracker.synthetic.writer import write_recording

    cfg = out_dir / "demo.toml"
    hidden = (int(0.5 * frames), int(0.6 * frames)) if frames >= 60 else None
    seq = make_sequence(RigSpec(), MotionSpec(frames=frames, hidden_hand=hidden), pixel_noise_px=0.5, seed=seed)
    return write_recording(seq, out_dir, images=True, name="demo") if not cfg.is_file() else cfg


def _median_mm(est, ref, joints) -> float:
    e = 1000.0 * np.linalg.norm(est[:, joints] - ref[:, joints], axis=-1)
    return float(np.nanmedian(e))


def main(argv: list[str]) -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", default="7,8,9")
    ap.add_argument("--frames", type=int, default=120)
    ap.add_argument("--variants", default="kp,hands,fuse")
    ap.add_argument("--out", default="/tmp/wrist_fusion_demo")
    a = ap.parse_args(argv)
    for seed in (int(s) for s in a.seeds.split(",")):
        cfg_path = demo_recording(Path(a.out) / f"seed{seed}", seed, a.frames)
        row = {}
        for v in a.variants.split(","):
            cfg = load_config(cfg_path, list(VARIANTS[v]))
            res = pipeline.run(cfg, sink=None, offline=True, images=False)
            ref = summary.load_reference(cfg, len(res.frames))
            arms = list(summary.ARM_JOINTS)
            row[v] = {"wrists_mm": _median_mm(res.final, ref, [Joint.R_WRIST, Joint.L_WRIST]),
                      "arms_mm": _median_mm(res.final, ref, arms), "online_arms_mm": _median_mm(res.online, ref, arms)}
        print(json.dumps({f"seed{seed}": row}), flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
