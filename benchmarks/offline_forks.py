"""The offline pass with and without its forked children (``experimental.image_worker``) on a long
keypoints-only synthetic take: wall time of the offline pass, of the whole run, and peak RSS of the
main process and of its largest child. Each setting runs in its own process, alternating.

    PYTHONPATH=. .venv/bin/python benchmarks/offline_forks.py [--frames 3000] [--rounds 1]

Prints one JSON line per run. Baseline in the same run: ``image_worker = "off"`` (one process).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

ONE_RUN = """
import json, resource, sys, tempfile, time
from pathlib import Path
from tracker.io.config import load_config
from tracker.run.pipeline import run_to_files
cfg = load_config(sys.argv[1], overrides=[f'experimental.image_worker="{sys.argv[2]}"'])
t = time.perf_counter()
r = run_to_files(cfg, out=Path(tempfile.mkdtemp()) / "a.rrd", exports=[], offline=True, images=False, progress=False)
print(json.dumps({"image_worker": sys.argv[2], "offline_s": round(r.timings_s["offline"], 2),
                  "run_s": round(time.perf_counter() - t, 2),
                  "rss_main_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024),
                  "rss_child_mb": round(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024)}))
"""


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=3000)
    ap.add_argument("--rounds", type=int, default=1)
    args = ap.parse_args()
    sys.path.insert(0, str(ROOT))
    from tracker.synthetic.motion import MotionSpec
    from tracker.synthetic.rig import RigSpec
    from tracker.synthetic.writer import write_keypoints_only

    cfg = write_keypoints_only(RigSpec(), MotionSpec(frames=args.frames), Path(tempfile.mkdtemp()), seed=1)
    for _ in range(args.rounds):
        for mode in ("off", "auto"):
            out = subprocess.run([sys.executable, "-c", ONE_RUN, str(cfg), mode], cwd=ROOT, capture_output=True,
                                 text=True, check=True, env={**os.environ, "PYTHONPATH": str(ROOT)})
            line = json.loads(out.stdout.strip().splitlines()[-1])
            print(json.dumps({"frames": args.frames, **line}), flush=True)


if __name__ == "__main__":
    main()
