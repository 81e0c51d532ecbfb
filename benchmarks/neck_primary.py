"""Primary mode on the semi-real rigs and the real pairs with a given N measurement (issue 12).

The primary-mode rows of benchmarks/accuracy.py's semi-real and real-pairs sections (``figures.evaluate``:
(a) to (e), coverage, L; no aniposelib column), for ``measurements.neck`` and any other ``--set``
overrides, so the N source can be compared rig by rig without the whole accuracy run.

Run: PYTHONPATH=. .venv/bin/python benchmarks/neck_primary.py [--set measurements.neck=eyes ...]
     [--rigs 7,8,9] [--pairs cam_04+cam_01,...] [--keep DIR]   (one JSON line; all 12 rigs and 12
     pairs by default, about 10 min on the loaded machine; --keep reuses the rigs written there)
"""

from __future__ import annotations

import itertools
import json
import logging
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

import figures  # noqa: E402
import semireal  # noqa: E402
from bench_common import SHARED, machine, round_floats  # noqa: E402

from tracker.io.config import load_config  # noqa: E402

KEYS = ("a_smallest_residual", "b_online", "c_offline_final", "d_oracle", "e_reproj", "c_over_e", "coverage_b",
        "coverage_c", "L")
CAMS = ("cam_01", "cam_02", "cam_03", "cam_04")


def _opt(argv: list[str], name: str) -> list[str]:
    return [argv[i + 1] for i, a in enumerate(argv) if a == name and i + 1 < len(argv)]


def main(argv: list[str]) -> None:
    logging.basicConfig(level=logging.ERROR)
    if not SHARED.is_dir():
        print(json.dumps({"skipped": f"{SHARED} not found"}))
        return
    sets = _opt(argv, "--set")
    every = semireal.rigs()
    rig_ids = [int(i) for r in _opt(argv, "--rigs") for i in r.split(",")] or list(range(len(every)))
    pairs = [p for r in _opt(argv, "--pairs") for p in r.split(",")] or \
        [f"{p}+{s}" for p, s in itertools.permutations(CAMS, 2)]
    if "--no-pairs" in argv:
        pairs = []
    out: dict = {"machine": machine(), "date": time.strftime("%Y-%m-%d"), "set": sets, "rigs": [], "pairs": []}
    keep = _opt(argv, "--keep")
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(keep[0]) if keep else Path(tmp)
        for rig, cfg_path in semireal.rig_configs(every, rig_ids, folder):
            r = figures.evaluate(load_config(cfg_path, ["measurements.joints=primary"] + sets))
            out["rigs"].append({"rig": rig.label, **{k: r[k] for k in KEYS}})
        for pair in pairs:
            p, s = pair.split("+")
            cfg = load_config(semireal.SOURCE, [f"cameras.primary={p}", f"cameras.stereo={s}",
                                                f'cameras.views=["{p}", "{s}"]', "measurements.joints=primary"] + sets)
            r = figures.evaluate(cfg)
            out["pairs"].append({"pair": pair, **{k: r[k] for k in KEYS}})
    print(json.dumps(round_floats(out), default=str))


if __name__ == "__main__":
    from bench_common import exit_on_help
    exit_on_help(__doc__)
    main(sys.argv[1:])
