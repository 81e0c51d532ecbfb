"""What the review entities (reference, error series, fit, reprojection series, summary) cost.

Runs ``tracker run configs/pose2sim-balancing-video.toml --no-images`` and ``tracker demo``
with this checkout and with a checkout of an older revision (``--base DIR``, e.g. made with
``git archive REV | tar -x -C DIR``), alternating, a few times each, and prints per case the
median wall time of each side, their ratio and the ``.rrd`` sizes. The base runs with this
checkout's configs (their ``../shared`` paths resolve against this repository).

    git archive 18d6633 | (mkdir -p /tmp/base && tar -x -C /tmp/base)
    .venv/bin/python benchmarks/review_cost.py --base /tmp/base --runs 3

Then, in this process (numba warm), the same code with and without the evaluation's logging
(``pipeline._log_evaluation`` replaced by a no-op), alternating, on the demo (120 frames,
images, offline), a long keypoints-only synthetic recording (``--long-frames``, online, no
images) and the shared recording: wall ratio, the time of ``_evaluate`` and ``_log_evaluation``
alone, and the .rrd sizes. ``--in-process-only`` skips the first part. One warm-up run per side
first. About 6 minutes with ``--runs 3`` on the project's 2-core machine.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SHARED_CFG = REPO / "configs" / "pose2sim-balancing-video.toml"


def _timed(root: Path, args: list[str]) -> float:
    env = dict(os.environ, PYTHONPATH=str(root))
    t0 = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "tracker", *args], cwd=root, env=env, capture_output=True, text=True)
    dt = time.perf_counter() - t0
    if done.returncode != 0:
        raise SystemExit(f"review_cost: {' '.join(args)} failed in {root}:\n{done.stderr.strip()[-2000:]}")
    return dt


def _cases(tmp: Path, side: str) -> dict[str, tuple[list[str], Path]]:
    cases = {"demo": (["demo", "--out", str(tmp / f"demo-{side}.rrd")], tmp / f"demo-{side}.rrd")}
    if SHARED_CFG.is_file() and (REPO.parent / "shared" / "data").is_dir():
        out = tmp / f"shared-{side}.rrd"
        cases["shared --no-images"] = (["run", str(SHARED_CFG), "--no-images", "--no-progress", "--out", str(out)],
                                       out)
    return cases


def _long_config(tmp: Path, frames: int) -> Path:
    from tracker.synthetic.motion import MotionSpec
    from tracker.synthetic.rig import RigSpec
    from tracker.synthetic.writer import write_keypoints_only

    return write_keypoints_only(RigSpec(), MotionSpec(frames=frames), tmp / "long", seed=5, name="long")


def in_process(configs: dict[str, tuple[Path, bool, bool]], runs: int) -> list[str]:
    """Same code with and without the evaluation's logging (``pipeline._log_evaluation`` a no-op), alternating.

    configs : name -> (config, offline, images). Returns one line per case: wall times, their
    ratio, the time of ``_evaluate`` and ``_log_evaluation`` alone, and the .rrd sizes.
    """
    from tracker.io.config import load_config
    from tracker.run import pipeline

    ev_f, log_f = pipeline._evaluate, pipeline._log_evaluation
    spent = {"evaluate": 0.0, "log": 0.0}

    def timed(key, f):
        def g(*a, **k):
            t0 = time.perf_counter()
            try:
                return f(*a, **k)
            finally:
                spent[key] += time.perf_counter() - t0
        return g

    lines = []
    with tempfile.TemporaryDirectory() as tmp_s:
        tmp = Path(tmp_s)
        for name, (cfg_path, offline, images) in configs.items():
            cfg = load_config(cfg_path)
            wall = {"with": [], "without": []}
            cost = {"evaluate": [], "log": []}
            size = {}
            for k in range(runs + 1):  # the first pair is a warm-up
                for side in ("without", "with"):
                    spent.update(evaluate=0.0, log=0.0)
                    pipeline._evaluate = timed("evaluate", ev_f)
                    pipeline._log_evaluation = timed("log", log_f) if side == "with" else (lambda sink, ev: None)
                    out = tmp / f"{side}.rrd"
                    try:
                        t0 = time.perf_counter()
                        res = pipeline.run_to_files(cfg, out=out, exports=[], offline=offline, images=images,
                                                    progress=False)
                        dt = time.perf_counter() - t0
                    finally:
                        pipeline._evaluate, pipeline._log_evaluation = ev_f, log_f
                    size[side] = out.stat().st_size
                    if k:
                        wall[side].append(dt)
                        if side == "with":
                            cost["evaluate"].append(spent["evaluate"])
                            cost["log"].append(spent["log"])
            n = len(res.frames)
            ratios = [w / wo for w, wo in zip(wall["with"], wall["without"])]
            ev_ms, log_ms = (1000 * statistics.median(cost[k]) for k in ("evaluate", "log"))
            lines.append(
                f"{name} ({n} frames, {len(res.views)} views): without {statistics.median(wall['without']):.2f} s, "
                f"with {statistics.median(wall['with']):.2f} s, ratio median {statistics.median(ratios):.3f} "
                f"(runs {', '.join(f'{r:.3f}' for r in ratios)}); evaluate {ev_ms:.1f} ms + log {log_ms:.1f} ms = "
                f"{(ev_ms + log_ms) / n:.3f} ms per frame, {100 * (ev_ms + log_ms) / 1000 / statistics.median(wall['with']):.1f} % "
                f"of the run; .rrd {size['without'] / 1e6:.2f} -> {size['with'] / 1e6:.2f} MB "
                f"(+{100 * (size['with'] / size['without'] - 1):.0f} %)")
    return lines


def subprocess_runs(base: Path, runs: int) -> list[str]:
    """Whole commands, this checkout against ``base``, alternating; one line per case."""
    sides = {"base": base, "new": REPO}
    times: dict[tuple[str, str], list[float]] = {}
    sizes: dict[tuple[str, str], int] = {}
    with tempfile.TemporaryDirectory() as tmp_s:
        tmp = Path(tmp_s)
        for side, root in sides.items():  # warm-up (numba cache, file cache)
            for cmd, _ in _cases(tmp, side).values():
                _timed(root, cmd)
        for _ in range(runs):
            for side, root in sides.items():
                for name, (cmd, out) in _cases(tmp, side).items():
                    times.setdefault((name, side), []).append(_timed(root, cmd))
                    sizes[(name, side)] = out.stat().st_size
    lines = []
    for name in dict.fromkeys(n for n, _ in times):
        b, n = times[(name, "base")], times[(name, "new")]
        ratios = [y / x for x, y in zip(b, n)]
        lines.append(f"{name}: base {statistics.median(b):.2f} s ({', '.join(f'{x:.2f}' for x in b)}), "
                     f"new {statistics.median(n):.2f} s ({', '.join(f'{x:.2f}' for x in n)}), "
                     f"ratio new/base median {statistics.median(ratios):.3f} "
                     f"(runs {', '.join(f'{r:.3f}' for r in ratios)}); "
                     f".rrd {sizes[(name, 'base')] / 1e6:.2f} -> {sizes[(name, 'new')] / 1e6:.2f} MB")
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", type=Path, help="a checkout of the revision to compare against")
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--long-frames", type=int, default=3000, help="frames of the long synthetic case")
    ap.add_argument("--in-process-only", action="store_true", help="skip the subprocess runs against --base")
    args = ap.parse_args(argv)
    if args.base is None and not args.in_process_only:
        ap.error("--base DIR is needed (or --in-process-only)")
    if not args.in_process_only:
        for line in subprocess_runs(args.base.resolve(), args.runs):
            print(line, flush=True)
    from tracker.run.demo import make_demo

    with tempfile.TemporaryDirectory() as tmp_s:
        tmp = Path(tmp_s)
        configs = {"demo (images, offline)": (make_demo(tmp / "demo", 120), True, True),
                   f"synthetic {args.long_frames} frames (keypoints, --online --no-images)":
                       (_long_config(tmp, args.long_frames), False, False)}
        if SHARED_CFG.is_file() and (REPO.parent / "shared" / "data").is_dir():
            configs["shared --no-images (offline)"] = (SHARED_CFG, True, False)
        for line in in_process(configs, args.runs):
            print(line, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
