"""Left/right flips repaired for any keypoint source (issue 27, item 3): the embedded detector's own
labels, flips included, read as plain OpenPose JSON.

benchmarks/detector.py's detection stage stores the labels repaired, and records in each view's
manifest the frames it swapped (``lr_swapped``: cam_02's 32 whole-body flips on the shared take).
This script writes those detections back with the recorded frames swapped again (the detector's own
labels) into a work folder, then reads them as ``keypoints.format = "openpose"`` (model BODY_25),
the way any other detector's output comes in:

1. the frames ``run.recording.find_source_flips`` finds, per view, in the 4 views and in each of
   the 6 pairs, against the recorded ones;
2. ``pipeline.run`` (offline, no sink) in both modes on the 4 views and on the pairs with cam_02,
   with the repair and without it (``find_source_flips`` replaced by nothing): the final track's
   median elbow/shoulder error, mm.

Run: PYTHONPATH=. .venv/bin/python benchmarks/source_flips.py [--detections DIR] [--work DIR]
     (needs benchmarks/detector.py's detections, default /tmp/tracker-bench-detector/...; about 2 min)
"""

from __future__ import annotations

import argparse
import itertools
import json
import logging
import shutil
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tracker.io.config import load_config  # noqa: E402
from tracker.measure.lr_flips import BODY25_LR_PAIRS  # noqa: E402
from tracker.run import recording  # noqa: E402
from tracker.run.pipeline import run  # noqa: E402

CONFIG = ROOT / "configs" / "pose2sim-balancing.toml"
CAMS = ("cam_01", "cam_02", "cam_03", "cam_04")
DETECTIONS = Path("/tmp/tracker-bench-detector/recordings/keypoints-detected/p2s-detect")


def raw_labels(detections: Path, work: Path) -> dict[str, set[int]]:
    """Write each view's detections with the recorded swaps undone into ``work/<view>``; the swaps."""
    shutil.rmtree(work, ignore_errors=True)
    truth = {}
    for cam in CAMS:
        swapped = set(json.loads((detections / f"{cam}.manifest.json").read_text()).get("lr_swapped", []))
        truth[cam] = swapped
        (work / cam).mkdir(parents=True)
        for t, f in enumerate(sorted((detections / cam).glob("*.json"))):
            d = json.loads(f.read_text())
            if t in swapped:
                for p in d["people"]:
                    k = p["pose_keypoints_2d"]
                    pts = [k[3 * i:3 * i + 3] for i in range(len(k) // 3)]
                    for a, b in BODY25_LR_PAIRS:
                        pts[a], pts[b] = pts[b], pts[a]
                    p["pose_keypoints_2d"] = [x for q in pts for x in q]
            (work / cam / f.name).write_text(json.dumps(d))
    return truth


def views_set(views) -> list[str]:
    return [] if views is None else [f'cameras.views=["{views[0]}","{views[1]}"]', f"cameras.primary={views[0]}",
                                     f"cameras.stereo={views[1]}"]


def main(argv: list[str]) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--detections", type=Path, default=DETECTIONS)
    ap.add_argument("--work", type=Path, default=Path("/tmp/tracker-bench-source-flips"))
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.ERROR)
    if not all((args.detections / f"{c}.manifest.json").is_file() for c in CAMS):
        raise SystemExit(f"{args.detections}: no detections; run PYTHONPATH=. .venv/bin/python benchmarks/detector.py")
    truth = raw_labels(args.detections, args.work)
    base = ["keypoints.model=BODY_25"] + [f"keypoints.paths.{c}={args.work / c}" for c in CAMS]
    print("recorded flips:", {c: len(s) for c, s in truth.items()})
    for views in [None, *itertools.combinations(CAMS, 2)]:
        rec = recording.Recording(load_config(CONFIG, base + views_set(views)), need_images=False)
        found = {v: f"{len(f & truth[v])} of {len(truth[v])} found, {len(f - truth[v])} wrong"
                 for v, f in rec.lr_swapped.items()}
        print(f"{'+'.join(views) if views else '4 views'}: {found or 'none found'}")
    orig = recording.find_source_flips
    print("| views | mode | without the repair, mm | repaired as read, mm |\n|---|---|---|---|")
    for views in (None, ("cam_01", "cam_02"), ("cam_02", "cam_03"), ("cam_02", "cam_04")):
        for mode in ("all-views", "primary"):
            out = []
            for repair in (False, True):
                recording.find_source_flips = orig if repair else (lambda *a, **k: {})
                r = run(load_config(CONFIG, base + views_set(views) + [f"measurements.joints={mode}"]), images=False)
                out.append(r.summary["median_arm_error_mm"]["final"])
            recording.find_source_flips = orig
            print(f"| {'+'.join(views) if views else '4 views'} | {mode} | {out[0]:.1f} | {out[1]:.1f} |", flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
