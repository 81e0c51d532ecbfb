"""Primary mode with and without the shoulder width in the scale choice, in one run (issue 12).

For each of the 12 ordered real pairs of the shared recording and the 12 semi-real rigs of
``benchmarks/semireal.py``: the streaming pass once (``run.stream``, as ``pipeline.run`` does; it
does not use the width), then the offline pass (``run.offline.run_offline``) twice on its output,
with ``experimental.shoulder_width`` off (before) and on (after). Prints one JSON line: per
recording (c) = the median elbow and shoulder error of the final track (mm, against the
reference), (e) = the pair's reprojection-minimising triangulation (mm), (c)/(e) and L, before
and after; the medians and maxima of (c)/(e) over the real pairs and the 10 parallel rigs.

Run: PYTHONPATH=. .venv/bin/python benchmarks/shoulder_width.py [--keep DIR] [--pairs a+b,...]
     [--rigs 0,1,...] [--markdown]   (about 15 min on the loaded machine; --keep reuses the rigs
     written there); --from FILE prints the tables of a saved JSON line
"""

from __future__ import annotations

import itertools
import json
import logging
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

import semireal  # noqa: E402
from bench_common import SHARED, machine, round_floats  # noqa: E402

from tracker.geometry.triangulation import triangulate  # noqa: E402
from tracker.io.config import load_config  # noqa: E402
from tracker.run import offline, pipeline, summary  # noqa: E402
from tracker.run.params import make_params  # noqa: E402
from tracker.run.stream import stream  # noqa: E402

CAMS = ("cam_01", "cam_02", "cam_03", "cam_04")
J = summary.ARM_JOINTS


def _opt(argv: list[str], name: str) -> list[str]:
    return [argv[i + 1] for i, a in enumerate(argv) if a == name and i + 1 < len(argv)]


def _median_mm(est: np.ndarray, ref: np.ndarray) -> float:
    e = summary.arm_errors_mm(est, ref)
    return float(np.nanmedian(e)) if np.any(np.isfinite(e)) else float("nan")


#: the offline pass's ``[measurements]`` settings of the two columns
BEFORE, AFTER = {"shoulder_width": False}, {"shoulder_width": True}


def _bones_cm(track: np.ndarray) -> tuple[float, float]:
    """Median forearm and upper arm of a (T, 7, 3) track over both arms, cm."""
    arms = ((0, 1, 2), (5, 4, 3))
    f = np.nanmedian([np.linalg.norm(track[:, w] - track[:, e], axis=1) for w, e, _ in arms])
    u = np.nanmedian([np.linalg.norm(track[:, e] - track[:, s], axis=1) for _, e, s in arms])
    return 100.0 * float(f), 100.0 * float(u)


def compare(cfg, before: dict = BEFORE, after: dict = AFTER) -> dict:
    """(c) before and after, (e), L and the track's bones of one primary-mode config (one streaming
    pass, two offline passes with the ``[measurements]`` settings ``before`` and ``after``)."""
    rec = pipeline.open_recording(cfg, images=False, recorded=False)
    params = make_params(cfg, rec.cameras, rec.views)
    res, _ = stream(rec, params, None, keep=True, images=False, n_frames=rec.n_frames)
    rec.close()
    T = len(res.frames)
    ref = summary.load_reference(cfg, T)
    views = tuple(rec.views)
    ip, is_ = views.index(cfg.cameras.primary), views.index(cfg.cameras.stereo)
    pair = [rec.cameras[cfg.cameras.primary], rec.cameras[cfg.cameras.stereo]]
    uv = np.stack([np.stack([m.uv_px[ip, J], m.uv_px[is_, J]]) for m in res.measurements], axis=1)
    tri = np.full((T, 7, 3), np.nan)
    tri[:, J] = triangulate(pair, uv)
    out = {"e": _median_mm(tri, ref), "ref_bones_cm": _bones_cm(ref)}
    for key, settings in (("before", before), ("after", after)):
        c_on = replace(cfg, measurements=replace(cfg.measurements, **settings))
        off = offline.run_offline(res.measurements, res.candidates, res.L_warmup or params.cparams.typical_L(),
                                  replace(params, cfg=c_on))
        c = _median_mm(off.smoothed, ref)
        out[key] = {"c": c, "c_over_e": c / out["e"], "L": off.L, "bones_cm": _bones_cm(off.smoothed),
                    "coverage": float(np.mean(np.all(np.isfinite(off.smoothed[:, J]), axis=(1, 2))))}
    return out


def _stats(rows: list[dict], key: str) -> dict:
    r = np.array([row[key]["c_over_e"] for row in rows], dtype=np.float64)
    return {"median": float(np.median(r)), "max": float(np.max(r))} if r.size else {}


def _bones(d: dict, key: str = "bones_cm") -> str:
    b = d.get(key)
    return "-" if b is None else f"{b[0]:.1f} / {b[1]:.1f}"


def markdown(out: dict) -> str:
    lines = ["| recording | (e) mm | (c) mm before -> after | (c)/(e) before -> after | L before -> after "
             "| forearm / upper arm cm before -> after (reference) |", "|---|---|---|---|---|---|"]
    for row in out["pairs"] + out["rigs"]:
        b, a = row["before"], row["after"]
        Lb = "-" if b["L"] is None else f"{b['L']:.3f}"
        La = "-" if a["L"] is None else f"{a['L']:.3f}"
        lines.append(f"| {row['name']} | {row['e']:.0f} | {b['c']:.0f} -> {a['c']:.0f} | "
                     f"{b['c_over_e']:.2f} -> **{a['c_over_e']:.2f}** | {Lb} -> {La} | {_bones(b)} -> "
                     f"{_bones(a)} ({_bones(row, 'ref_bones_cm')}) |")
    for k in ("pairs", "parallel_rigs", "wide_rigs"):
        s = out["summary"].get(k)
        if s:
            lines.append(f"\n{k}: (c)/(e) median {s['before']['median']:.3f} -> {s['after']['median']:.3f}, "
                         f"max {s['before']['max']:.3f} -> {s['after']['max']:.3f}")
    return "\n".join(lines)


def main(argv: list[str], before: dict = BEFORE, after: dict = AFTER) -> None:
    logging.basicConfig(level=logging.ERROR)
    saved = _opt(argv, "--from")
    if saved:   # the tables of a saved JSON line
        print(markdown(json.loads(Path(saved[0]).read_text())))
        return
    if not SHARED.is_dir():
        print(json.dumps({"skipped": f"{SHARED} not found"}))
        return
    every = semireal.rigs()
    rig_ids = [int(i) for r in _opt(argv, "--rigs") for i in r.split(",")] or list(range(len(every)))
    pairs = [p for r in _opt(argv, "--pairs") for p in r.split(",")] or \
        [f"{p}+{s}" for p, s in itertools.permutations(CAMS, 2)]
    out: dict = {"machine": machine(), "date": time.strftime("%Y-%m-%d"), "before": before, "after": after,
                 "pairs": [], "rigs": []}
    t0 = time.perf_counter()
    keep = _opt(argv, "--keep")
    with tempfile.TemporaryDirectory() as tmp:
        for pair in pairs:
            p, s = pair.split("+")
            cfg = load_config(semireal.SOURCE, [f"cameras.primary={p}", f"cameras.stereo={s}",
                                                f'cameras.views=["{p}", "{s}"]', "measurements.joints=primary"])
            out["pairs"].append({"name": pair, **compare(cfg, before, after)})
        folder = Path(keep[0]) if keep else Path(tmp)
        for rig, cfg_path in semireal.rig_configs(every, rig_ids, folder):
            row = compare(load_config(cfg_path, ["measurements.joints=primary"]), before, after)
            out["rigs"].append({"name": rig.label, "wide": rig.label.startswith("wide"), **row})
    groups = {"pairs": out["pairs"], "parallel_rigs": [r for r in out["rigs"] if not r["wide"]],
              "wide_rigs": [r for r in out["rigs"] if r["wide"]]}
    out["summary"] = {k: {"before": _stats(v, "before"), "after": _stats(v, "after")} for k, v in groups.items() if v}
    out["minutes"] = (time.perf_counter() - t0) / 60.0
    out = round_floats(out)
    print(markdown(out) if "--markdown" in argv else json.dumps(out, default=str))


if __name__ == "__main__":
    from bench_common import exit_on_help
    exit_on_help(__doc__)
    main(sys.argv[1:])
