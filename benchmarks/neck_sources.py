"""Which stereo measurement of N's depth the shared recording offers, per ordered camera pair (issue 12).

In primary mode the stereo measurements are the chain's ends: the wrists and N (the shoulders'
midpoint). The paper measures N at the eyes' depth; cam_04 (a side view) never sees the eyes, and
cam_03 rarely does. For each candidate source this triangulates the pair's BODY_25B keypoints
(``geometry.triangulation.triangulate``, confidence > 0.3, the subject = the person with the most
confident arms), takes the depth along the primary camera's axis (the mean over the source's
points, every point required) and compares it with the depth of the reference N (the 4-camera
reference's shoulder midpoint): the median offset (what a per-recording learned offset removes) and
its robust spread, 1.4826 MAD (what it does not), with the share of frames measured.

Sources: eyes (1 LEye, 2 REye), nose (0), each ear (3 LEar, 4 REar), both ears, the upper-neck
keypoint (17), the head top (18), and the two shoulders (5, 6: their own stereo depths averaged).

Run: PYTHONPATH=. .venv/bin/python benchmarks/neck_sources.py   (one JSON line, a few seconds;
     --markdown prints the table)
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from bench_common import SHARED, machine  # noqa: E402

from tracker.geometry.triangulation import triangulate  # noqa: E402
from tracker.io.calibration import load_toml_calibration  # noqa: E402
from tracker.io.reference import load_reference_trc  # noqa: E402

#: source -> BODY_25B indices whose mean depth is the measurement
SOURCES = {"eyes": (1, 2), "nose": (0,), "REar": (4,), "LEar": (3,), "ears": (3, 4), "upper-neck": (17,),
           "head-top": (18,), "shoulders": (5, 6)}
MIN_CONF = 0.3
CAMS = ("cam_01", "cam_02", "cam_03", "cam_04")


def subject_keypoints(folder: Path) -> np.ndarray:
    """(T, 25, 2) pixels of the person with the most confident arms per frame (NaN below MIN_CONF)."""
    out = []
    for f in sorted(folder.glob("*.json")):
        people = json.loads(f.read_text())["people"]
        k = np.full((25, 3), np.nan)
        if people:
            best = max(people, key=lambda p: float(np.sum(np.reshape(p["pose_keypoints_2d"], (-1, 3))[5:11, 2])))
            k = np.reshape(np.asarray(best["pose_keypoints_2d"], dtype=np.float64), (-1, 3)).copy()
            k[~(k[:, 2] > MIN_CONF), :2] = np.nan
        out.append(k[:, :2])
    return np.asarray(out)


def pair_rows(cams: dict, kp: dict, neck: np.ndarray) -> list[dict]:
    """Per ordered pair and source: share of frames, median offset and spread of (reference N depth -
    measured depth) along the primary axis, metres."""
    rows = []
    for p in CAMS:
        for s in CAMS:
            if s == p:
                continue
            P, S = cams[p], cams[s]
            z_ref = P.depth(neck)
            row = {"pair": f"{p}+{s}"}
            for name, ids in SOURCES.items():
                z = np.stack([P.depth(triangulate([P, S], np.stack([kp[p][:, i], kp[s][:, i]]))) for i in ids])
                dev = z_ref - np.where(np.all(np.isfinite(z), axis=0), z.mean(axis=0), np.nan)
                ok = np.isfinite(dev)
                if ok.sum() < 5:
                    row[name] = {"share": float(ok.mean())}
                    continue
                med = float(np.median(dev[ok]))
                row[name] = {"share": float(ok.mean()), "offset_m": med,
                             "spread_m": float(1.4826 * np.median(np.abs(dev[ok] - med)))}
            rows.append(row)
    return rows


def markdown(rows: list[dict]) -> str:
    head = "| pair | " + " | ".join(SOURCES) + " |"
    lines = [head, "|---" * (len(SOURCES) + 1) + "|"]
    for r in rows:
        cells = []
        for name in SOURCES:
            v = r[name]
            cells.append(f"{100 * v['spread_m']:.1f} ({100 * v['offset_m']:+.0f}, {100 * v['share']:.0f}%)"
                         if "spread_m" in v else f"- ({100 * v['share']:.0f}%)")
        lines.append(f"| {r['pair']} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: list[str]) -> None:
    if not SHARED.is_dir():
        print(json.dumps({"skipped": f"{SHARED} not found"}))
        return
    cams = load_toml_calibration(SHARED / "calibration.toml")
    _, names, xyz = load_reference_trc(SHARED / "reference" / "triangulated-4cam.trc")
    names = list(names)
    neck = 0.5 * (xyz[:, names.index("RShoulder")] + xyz[:, names.index("LShoulder")])
    kp = {c: subject_keypoints(SHARED / "pose" / f"cam0{c[-1]}_json") for c in CAMS}
    rows = pair_rows(cams, kp, neck)
    if "--markdown" in argv:
        print(markdown(rows))
        return
    print(json.dumps({"machine": machine(), "date": "2026-12-16", "rows": rows}))


if __name__ == "__main__":
    from bench_common import exit_on_help
    exit_on_help(__doc__)
    main(sys.argv[1:])
