"""How are the offline choice's runner-up margins distributed, and which share of frames does a
``review.uncertain_margin`` threshold flag?

For each case (the demo, and the shared recording in primary, all-views and video mode) the
tracker runs offline without a recording; per frame with a runner-up (a candidate more than
``review.uncertain_distance_m`` from the choice) it takes the margin (``viterbi.runner_ups``,
-2 ln of a likelihood ratio) and prints its percentiles, the share of frames below each
candidate threshold, the runner-up's distance on the flagged frames, and the final track's
elbow/shoulder error against the reference on the flagged frames and on the others (per-frame
median over the four joints, then the median over frames).

    PYTHONPATH=$PWD .venv/bin/python benchmarks/uncertain.py [--thresholds 1 2 4 9.2] [--quick]

``--quick`` runs the demo and the shared primary case only. About 2 minutes on the project's
2-core machine; the shared cases are skipped when ``../shared`` is absent.
"""

from __future__ import annotations

import argparse
import logging
import sys
import tempfile
import warnings
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from tracker.io.config import load_config  # noqa: E402
from tracker.run.pipeline import run  # noqa: E402
from tracker.run.summary import arm_errors_mm, format_ranges, frame_ranges, load_reference  # noqa: E402

SHARED = REPO.parent / "shared" / "data" / "pose2sim-balancing"
CASES = {
    "shared-primary": ("configs/pose2sim-balancing.toml", []),
    "shared-all-views": ("configs/pose2sim-balancing.toml", ["measurements.joints=all-views"]),
    "shared-video": ("configs/pose2sim-balancing-video.toml", []),
}


def report(name: str, result, cfg, thresholds: list[float]) -> None:
    distance_m = cfg.review.uncertain_distance_m
    ref = load_reference(cfg, len(result.frames))
    err = None
    if ref is not None:
        with warnings.catch_warnings():   # frames without an estimate: NaN
            warnings.simplefilter("ignore", RuntimeWarning)
            err = np.nanmedian(arm_errors_mm(result.final, ref), axis=1)
    ru = result.runner_ups
    n = len(result.frames)
    have = ru.index >= 0
    m = ru.margin[have]
    print(f"{name}: {n} frames, {int(have.sum())} with a runner-up "
          f"(> {distance_m:.2f} m away), {int(np.sum(ru.margin == np.inf))} without")
    if not have.any():
        return
    q = np.percentile(m, [0, 5, 10, 25, 50, 75, 90])
    print("  margin percentiles 0/5/10/25/50/75/90: " + " / ".join(f"{v:.2f}" for v in q))
    for th in thresholds:
        flag = ru.uncertain(th)
        d = ru.distance_m[flag]
        dist = f", runner-up {100 * np.median(d):.0f} cm away (median)" if flag.any() else ""
        ranges = format_ranges(frame_ranges(np.flatnonzero(flag)))
        if err is not None and flag.any():
            dist += (f"; final error {np.nanmedian(err[flag]):.0f} mm on them, "
                     f"{np.nanmedian(err[~flag & (result.offline_index >= 0)]):.0f} mm elsewhere")
        print(f"  margin < {th:g}: {int(flag.sum())} frames ({100 * flag.mean():.1f} %){dist}: {ranges or '-'}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--thresholds", type=float, nargs="+", default=[0.25, 0.5, 1.0, 2.0, 4.0, 9.2])
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    from tracker.run.demo import make_demo

    with tempfile.TemporaryDirectory() as tmp:
        cfg = load_config(make_demo(Path(tmp) / "demo", 120, images=True))
        report("demo", run(cfg, sink=None, images=False), cfg, args.thresholds)
    for name, (path, sets) in CASES.items():
        if args.quick and name != "shared-primary":
            continue
        if not SHARED.is_dir():
            print(f"{name}: skipped (no {SHARED})")
            continue
        cfg = load_config(REPO / path, sets)
        report(name, run(cfg, sink=None, images=False), cfg, args.thresholds)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
