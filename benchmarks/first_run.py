"""Wall time of a first `tracker demo --no-images` (numba's cache of the chain solver deleted), and of a
second one (cache in place).

    .venv/bin/python benchmarks/first_run.py [--rounds 3] [--tree DIR ...]

Each round deletes ``<tree>/tracker/geometry/__pycache__/*.nbi, *.nbc`` (the state of a fresh
install), runs ``python -m tracker demo --no-images`` from the tree in a fresh process and times it,
then runs it once more with the cache in place. With several ``--tree`` (e.g. a checkout of an
older commit as the baseline), the trees alternate within each round, so load on a shared machine
falls on all of them alike. Prints one JSON line: per tree, the cold and warm wall times (s), the
"compile" and "solve" times of the run's own summary, and whether it said it was compiling.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _clear_cache(tree: Path) -> int:
    n = 0
    for p in (tree / "tracker" / "geometry" / "__pycache__").glob("*.nb[ic]"):
        p.unlink()
        n += 1
    return n


def _demo(tree: Path, out: Path) -> dict:
    env = dict(os.environ, PYTHONPATH=str(tree))
    env.pop("NUMBA_CACHE_DIR", None)
    load = os.getloadavg()[0]
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "tracker", "demo", "--no-images", "--out", str(out)], cwd=tree,
                       env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if r.returncode != 0:
        raise SystemExit(f"{tree}: tracker demo failed ({r.returncode}): {r.stderr.strip()[-400:]}")
    times = dict((k, float(v)) for k, v in re.findall(r"(\w+) (\d+\.\d+) s", r.stdout.split("time:", 1)[-1]))
    return {"wall_s": round(wall, 2), "compile_s": times.get("compile", 0.0), "solve_s": times.get("solve"),
            "said_compiling": "compiling the chain solver" in r.stderr, "load_1min": round(load, 2)}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--tree", action="append", default=[], help="a source tree to run (default: this one)")
    args = ap.parse_args()
    trees = [Path(t).resolve() for t in args.tree] or [REPO]
    tmp = Path(tempfile.mkdtemp(prefix="tracker-first-run-"))
    runs: dict[str, list] = {str(t): [] for t in trees}
    for k in range(args.rounds):
        for i, tree in enumerate(trees):
            out = tmp / f"t{i}" / f"r{k}" / "demo.rrd"
            _clear_cache(tree)
            cold = _demo(tree, out)
            warm = _demo(tree, out)
            runs[str(tree)].append({"cold": cold, "warm": warm})
            print(f"round {k + 1} {tree}: cold {cold['wall_s']} s, warm {warm['wall_s']} s, load {cold['load_1min']}",
                  file=sys.stderr, flush=True)
    out = {"rounds": args.rounds, "runs": runs,
           "median_cold_wall_s": {t: sorted(r["cold"]["wall_s"] for r in v)[len(v) // 2] for t, v in runs.items()},
           "median_warm_wall_s": {t: sorted(r["warm"]["wall_s"] for r in v)[len(v) // 2] for t, v in runs.items()},
           "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores",
           "date": time.strftime("%Y-%m-%d %H:%M")}
    print(json.dumps(out))


if __name__ == "__main__":
    main()
