"""Are the exports of two versions of the tracker byte-identical?

Runs the same cases (the demo, and the shared recording in primary, all-views, online and video
mode) with the current checkout and with another git revision, through the ``tracker`` command
line, and compares every export (CSV, JSON, TRC) byte for byte. A layout change must report
``identical`` for every file.

    .venv/bin/python benchmarks/export_diff.py --before main~3      # builds a worktree of that revision
    .venv/bin/python benchmarks/export_diff.py --write DIR          # only write this checkout's exports
    .venv/bin/python benchmarks/export_diff.py --compare A B        # compare two written dirs

The worktree is made beside the repository (so its configs' ``../shared`` paths resolve) and
removed afterwards. Cases that need ``../shared`` are skipped, with a note, when it is absent.
About 2 to 4 minutes a side on the project's 2-core machine.
"""

from __future__ import annotations

import argparse
import filecmp
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared" / "data" / "pose2sim-balancing"
EXPORTS = (".csv", ".json", ".trc")

# name -> (tracker arguments after `run`, needs ../shared); the demo is a case of its own
CASES = {
    "shared-primary": (["configs/pose2sim-balancing.toml"], True),
    "shared-all-views": (["configs/pose2sim-balancing.toml", "--set", "measurements.joints=all-views"], True),
    "shared-online": (["configs/pose2sim-balancing.toml", "--online"], True),
    "shared-video": (["configs/pose2sim-balancing-video.toml"], True),
}


def _tracker(root: Path, args: list[str]) -> None:
    env = dict(os.environ, PYTHONPATH=str(root))
    cmd = [sys.executable, "-m", "tracker", *args]
    done = subprocess.run(cmd, cwd=root, env=env, capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"export_diff: {' '.join(args)} failed in {root} (exit {done.returncode}):\n"
                         f"{done.stderr.strip()[-2000:]}")


def write_exports(root: Path, out: Path) -> list[str]:
    """Write every case's exports of the tracker checked out at ``root`` into ``out``; returns the cases run."""
    out.mkdir(parents=True, exist_ok=True)
    ran = []
    with tempfile.TemporaryDirectory() as tmp:
        demo_rrd = Path(tmp) / "demo.rrd"
        _tracker(root, ["demo", "--out", str(demo_rrd), "--no-images"])
        shutil.copy(demo_rrd.with_suffix(".csv"), out / "demo.csv")
        demo_cfg = demo_rrd.parent / "demo" / "recording.toml"
        _tracker(root, ["run", str(demo_cfg), "--no-images", "--no-progress", "--out", str(Path(tmp) / "d2.rrd"),
                        *sum((["--export", str(out / f"demo-run{e}")] for e in EXPORTS), [])])
        ran.append("demo")
        for name, (args, shared) in CASES.items():
            if shared and not SHARED.is_dir():
                print(f"export_diff: {name} skipped: {SHARED} is absent")
                continue
            _tracker(root, ["run", *args, "--no-images", "--no-progress", "--out", str(Path(tmp) / f"{name}.rrd"),
                            *sum((["--export", str(out / f"{name}{e}")] for e in EXPORTS), [])])
            ran.append(name)
    return ran


def compare(a: Path, b: Path) -> int:
    """Print identical / DIFFERENT / missing per file; returns the number of files that differ."""
    names = sorted({p.name for p in a.iterdir()} | {p.name for p in b.iterdir()})
    bad = 0
    for n in names:
        pa, pb = a / n, b / n
        if not (pa.is_file() and pb.is_file()):
            print(f"  {n}: missing in {'before' if not pa.is_file() else 'after'}")
            bad += 1
        elif filecmp.cmp(pa, pb, shallow=False):
            print(f"  {n}: identical ({pa.stat().st_size} bytes)")
        else:
            print(f"  {n}: DIFFERENT")
            bad += 1
    print(f"{len(names) - bad} of {len(names)} files identical")
    return bad


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    g = ap.add_mutually_exclusive_group(required=True)
    g.add_argument("--before", metavar="REV", help="git revision to compare the working tree against")
    g.add_argument("--write", metavar="DIR", type=Path, help="write this checkout's exports to DIR")
    g.add_argument("--compare", nargs=2, metavar=("A", "B"), type=Path)
    args = ap.parse_args(argv)
    if args.write:
        write_exports(REPO, args.write)
        return 0
    if args.compare:
        return 1 if compare(*args.compare) else 0
    tree = REPO.parent / f".export-diff-{os.getpid()}"
    subprocess.run(["git", "-C", str(REPO), "worktree", "add", "--detach", str(tree), args.before],
                   check=True, capture_output=True)
    try:
        with tempfile.TemporaryDirectory() as tmp:
            before, after = Path(tmp) / "before", Path(tmp) / "after"
            write_exports(tree, before)
            write_exports(REPO, after)
            return 1 if compare(before, after) else 0
    finally:
        subprocess.run(["git", "-C", str(REPO), "worktree", "remove", "--force", str(tree)], capture_output=True)


if __name__ == "__main__":
    sys.exit(main())
