"""`tracker batch` throughput: recordings per minute on 1 and 2 local workers and a 2-worker LocalCluster.

Run: .venv/bin/python benchmarks/batch.py [--recordings 10] [--frames 200] [--repeats 2]
(prints one JSON line). Synthetic keypoints-only recordings are written to a temporary folder
(removed afterwards). Every configuration reruns the whole batch (``force=True``), process or
worker start-up included; the dask cluster is started once, before its timed runs (its start
time is reported apart). The configurations are interleaved over the repeats and the best
time of each is kept: the machine is shared and noisy, so compare the ratios of one run.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from datetime import date
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from tracker.run.batch import run_batch  # noqa: E402
from tracker.synthetic.motion import MotionSpec  # noqa: E402
from tracker.synthetic.rig import RigSpec  # noqa: E402
from tracker.synthetic.writer import write_keypoints_only  # noqa: E402


def cpu_model() -> str:
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, check=False).stdout
    except OSError:
        return platform.processor() or "unknown"
    for line in out.splitlines():
        if line.startswith("Model name:"):
            return line.split(":", 1)[1].strip()
    return "unknown"


def timed_batch(configs, out: Path, overrides, **kw) -> tuple[float, float, float]:
    """(batch wall s, sum of the workers' per-recording wall s, CPU s of reaped child processes)."""
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    rows = run_batch(configs, out, force=True, overrides=overrides, **kw)
    wall = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    bad = [r for r in rows if r["status"] != "ok"]
    if bad:
        raise SystemExit(f"benchmark recording failed: {bad[0]['name']}: {bad[0]['error']}")
    cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
    return wall, sum(float(r["wall_s"]) for r in rows), cpu


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--recordings", type=int, default=10)
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                    help="config override for every recording (e.g. tracking.mode=online)")
    ap.add_argument("--no-dask", action="store_true")
    args = ap.parse_args()

    load_before = os.getloadavg()
    tmp = Path(tempfile.mkdtemp(prefix="tracker-batch-bench-"))
    try:
        configs = [write_keypoints_only(RigSpec(), MotionSpec(frames=args.frames), tmp / f"rec{i}",
                                        pixel_noise_px=0.5, seed=i, name=f"bench{i}")
                   for i in range(args.recordings)]
        # warm the numba on-disk cache once, so no configuration pays the first compilation
        timed_batch(configs[:1], tmp / "warm", args.set, workers=1)
        times: dict[str, list[tuple[float, float, float]]] = {"local_1": [], "local_2": []}
        cluster = None
        cluster_start = None
        if not args.no_dask:
            try:
                from distributed import LocalCluster
            except ImportError:
                print("dask.distributed not installed: skipping the cluster", file=sys.stderr)
            else:
                t0 = time.perf_counter()
                cluster = LocalCluster(n_workers=2, processes=True, host="127.0.0.1", threads_per_worker=1,
                                       dashboard_address=None)
                cluster_start = time.perf_counter() - t0
                times["dask_2"] = []
        try:
            for _ in range(args.repeats):
                times["local_1"].append(timed_batch(configs, tmp / "l1", args.set, workers=1))
                times["local_2"].append(timed_batch(configs, tmp / "l2", args.set, workers=2))
                if cluster is not None:
                    times["dask_2"].append(timed_batch(configs, tmp / "d2", args.set,
                                                          scheduler=cluster.scheduler_address))
        finally:
            if cluster is not None:
                cluster.close()
        best_run = {k: min(v) for k, v in times.items()}  # (wall, worker sum, cpu) of the fastest run
        best = {k: v[0] for k, v in best_run.items()}
        res = {
            "benchmark": "batch", "date": date.today().isoformat(), "machine": cpu_model(),
            "cores": os.cpu_count(), "recordings": args.recordings, "frames": args.frames,
            "repeats": args.repeats, "overrides": args.set, "load_before": [round(x, 2) for x in load_before],
            "load_after": [round(x, 2) for x in os.getloadavg()],
            "wall_s": {k: round(v, 2) for k, v in best.items()},
            "all_wall_s": {k: [round(x[0], 2) for x in v] for k, v in times.items()},
            # per-recording time inside the workers, summed: grows when recordings slow each other down
            "worker_sum_s": {k: round(v[1], 2) for k, v in best_run.items()},
            # CPU of the local lanes (dask workers are not our children: not counted)
            "cpu_s": {k: round(v[2], 2) for k, v in best_run.items() if k.startswith("local")},
            "recordings_per_min": {k: round(60.0 * args.recordings / v, 1) for k, v in best.items()},
            "speedup_vs_local_1": {k: round(best["local_1"] / v, 2) for k, v in best.items()},
        }
        if cluster_start is not None:
            res["dask_cluster_start_s"] = round(cluster_start, 2)
        print(json.dumps(res))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
