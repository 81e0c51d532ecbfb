"""Wall time of a first `tracker demo --no-images` (numba's cache of the chain solver deleted), and of a
second one (cache in place).

    .venv/bin/python benchmarks/first_run.py [--rounds 3] [--tree DIR ...]

Each round deletes ``<tree>/tracker/{geometry,choose,measure}/__pycache__/*.nbi, *.nbc`` (the state of a fresh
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
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _clear_cache(tree: Path) -> int:
    n = 0
    for pkg in ("geometry", "choose", "measure"):   # every package with cached numba kernels
        for p in (tree / "tracker" / pkg / "__pycache__").glob("*.nb[ic]"):
            p.unlink()
            n += 1
    return n


def _demo(tree: Path, out: Path) -> dict:
    env = dict(os.environ, PYTHONPATH=str(tree))
    env.pop("NUMBA_CACHE_DIR", None)
    load = os.getloadavg()[0]
    t0 = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-m", "tracker", "demo", "--no-images", "--out", str(out)], cwd=tree,
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    stamps: list[float] = []   # when each stderr line arrived (s from the start)
    err_lines: list[str] = []

    def read_err() -> None:
        for line in proc.stderr:
            stamps.append(time.perf_counter() - t0)
            err_lines.append(line)
    reader = threading.Thread(target=read_err)
    reader.start()
    stdout = proc.stdout.read()
    proc.wait()
    reader.join()
    wall = time.perf_counter() - t0
    stderr = "".join(err_lines)
    if proc.returncode != 0:
        raise SystemExit(f"{tree}: tracker demo failed ({proc.returncode}): {stderr.strip()[-400:]}")
    times = dict((k, float(v)) for k, v in re.findall(r"(\w+) (\d+\.\d+) s", stdout.split("time:", 1)[-1]))
    # the longest silence while the run waited on the compile: between its first and last notice
    told = [t for t, ln in zip(stamps, err_lines) if "chain solver" in ln]
    gap = max((b - a for a, b in zip(told, told[1:])), default=0.0)
    return {"wall_s": round(wall, 2), "compile_s": times.get("compile", 0.0), "solve_s": times.get("solve"),
            "said_compiling": "compiling the chain solver" in stderr, "compile_lines": len(told),
            "max_compile_silence_s": round(gap, 2), "load_1min": round(load, 2)}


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
