"""The tracker on semi-real rigs: real motion and real detector errors seen by virtual stereo pairs (issue 12).

Builds virtual rigs around the shared recording's reference motion with
``tracker.synthetic.semireal`` (parallel pairs with baselines 6-15 cm at 1.5-4 m, rho 0.5-0.85,
from the side of each real camera, and two wide pairs), writes each into a temporary folder and
runs ``tracker.run.pipeline.run`` on it in ``primary`` and ``all-views`` mode. Per rig and mode:

  (b) the online tracker, (c) the final output (offline + smoothing), median elbow and shoulder
  error in mm against the reference (``summary.arm_errors_mm``, frames and the 4 joints pooled);
  (e) plain pixel DLT of the rig's two views (the virtual cameras have no distortion, so this is
  the projection-matrix DLT on the keypoints as written); (e') the project's
  ``geometry.triangulation.triangulate`` (the reprojection minimum; it replaced the normalised
  ``camera.triangulate`` of the measurements above), for comparison;
  coverage: the share of frames with a reference where all four joints have an estimate;
  the ratios (c)/(e), (b)/(e), (b)/(c).

The parallel rigs run twice: as the generator makes them by default (the second view keeps the
first's mean error per joint, rho mixes what varies about it) and with ``shared_bias=False``
(the whole error mixed, ``rho e1 + sqrt(1 - rho^2) e_other``: the second view's bias is then
1.37-1.41 times the first's), to show how much the figures depend on that assumption
(benchmarks/README.md "Semi-real rigs").

Run: PYTHONPATH=. .venv/bin/python benchmarks/semireal.py [--quick] [--keep DIR]   (one JSON line;
     about 5 min, --quick 4 rigs and no second variant)
     .venv/bin/python benchmarks/semireal.py --markdown FILE   (the README table from a saved line)
"""

from __future__ import annotations

import json
import logging
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from accuracy import _machine, _round  # noqa: E402

from tracker.geometry.triangulation import triangulate  # noqa: E402
from tracker.io.config import load_config  # noqa: E402
from tracker.run import pipeline, summary  # noqa: E402
from tracker.synthetic.semireal import VirtualRig, load_source, make_semireal, write_semireal  # noqa: E402

SHARED = ROOT / ".." / "shared" / "data" / "pose2sim-balancing"
SOURCE = ROOT / "configs" / "pose2sim-balancing.toml"
J = summary.ARM_JOINTS
KP_ARM = [1, 2, 3, 4]  # RElbow, RShoulder, LShoulder, LElbow in KEYPOINT_NAMES (= ARM_JOINTS' order)

#: the rigs: (side, baseline cm, distance m, rho) parallel pairs, then wide pairs (side, other, distance m)
PARALLEL = (
    ("cam_01", 6, 1.5, 0.50), ("cam_01", 12, 3.0, 0.85), ("cam_01", 10, 2.5, 0.70),
    ("cam_02", 8, 2.0, 0.70), ("cam_02", 15, 4.0, 0.60), ("cam_02", 6, 3.0, 0.85),
    ("cam_03", 10, 2.5, 0.75), ("cam_03", 7, 1.7, 0.55),
    ("cam_04", 10, 2.0, 0.80), ("cam_04", 14, 3.5, 0.65),
)
WIDE = (("cam_01", "cam_04", 3.0), ("cam_02", "cam_03", 3.0))
QUICK = (0, 3, 8)


def rigs(quick: bool = False, shared_bias: bool = True) -> list[tuple[int, VirtualRig]]:
    """(seed, rig) pairs; the seed is the rig's index in the full list (so --quick rows match the full run's).
    ``shared_bias=False``: the parallel rigs only, with the whole error mixed."""
    par = [VirtualRig(s, baseline_m=b / 100.0, distance_m=d, rho=r, shared_bias=shared_bias)
           for s, b, d, r in PARALLEL]
    if not shared_bias:
        return list(enumerate(par))
    wide = [VirtualRig(a, wide_with=b, distance_m=d) for a, b, d in WIDE]
    every = list(enumerate(par + wide))
    return [every[i] for i in QUICK + (len(par),)] if quick else every


def pixel_dlt(cameras, uv_px: np.ndarray) -> np.ndarray:
    """Plain pixel DLT: (C, ..., 2) undistorted pixels -> (..., 3) world, NaN unless every view sees the point.

    Rows ``u P3 - P1`` and ``v P3 - P2`` of ``P = K [R | t]``, no normalisation, smallest singular vector.
    """
    uv = np.asarray(uv_px, dtype=np.float64)
    lead = uv.shape[1:-1]
    flat = uv.reshape(len(cameras), -1, 2)
    rows = []
    for cam, p in zip(cameras, flat):
        P = cam.projection_matrix()
        rows += [p[:, 0:1] * P[2] - P[0], p[:, 1:2] * P[2] - P[1]]
    A = np.stack(rows, axis=1)
    ok = np.all(np.isfinite(A), axis=(1, 2))
    out = np.full((A.shape[0], 3), np.nan)
    if ok.any():
        X = np.linalg.svd(A[ok])[2][:, -1, :]
        out[ok] = X[:, :3] / X[:, 3:4]
    return out.reshape(lead + (3,))


def _med(est: np.ndarray, ref: np.ndarray) -> float:
    e = summary.arm_errors_mm(est, ref)
    return float(np.nanmedian(e)) if np.any(np.isfinite(e)) else float("nan")


def _coverage(est: np.ndarray, ref: np.ndarray) -> float:
    has = np.all(np.isfinite(ref[:, J]), axis=(1, 2))
    return float(np.mean(np.all(np.isfinite(est[has][:, J]), axis=(1, 2))))


def _joints(arm_xyz: np.ndarray) -> np.ndarray:
    """(T, 4, 3) elbows and shoulders -> (T, 7, 3) with only those set."""
    out = np.full((arm_xyz.shape[0], 7, 3), np.nan)
    out[:, J] = arm_xyz
    return out


def evaluate(rig: VirtualRig, source, folder: Path, seed: int) -> dict:
    rec = make_semireal(source, rig, seed=seed)
    cfg_path = write_semireal(rec, folder / rig.label, name=f"sr{seed}")
    ref = rec.joints
    uv = rec.uv_px[:, :, KP_ARM]
    dlt = _joints(pixel_dlt(rec.cameras, uv))
    tri = _joints(triangulate(list(rec.cameras), uv))
    info = rec.info()
    row = {"rig": rig.label, "error_from": "+".join(rec.real), "shift": rec.shift,
           "median_arm_px": info["median_arm_error_px"], "e_dlt": _med(dlt, ref), "e_project_triangulate": _med(tri, ref),
           "coverage_e": _coverage(dlt, ref)}
    for mode in ("all-views", "primary"):
        cfg = load_config(cfg_path, [f"measurements.joints={mode}"])
        t0 = time.perf_counter()
        res = pipeline.run(cfg, sink=None, offline=True, images=False)
        r = {"b_online": _med(res.online, ref), "c_final": _med(res.final, ref),
             "coverage_b": _coverage(res.online, ref), "coverage_c": _coverage(res.final, ref),
             "L": float(res.L), "time_s": round(time.perf_counter() - t0, 1)}
        r["c_over_e"] = r["c_final"] / row["e_dlt"]
        r["b_over_e"] = r["b_online"] / row["e_dlt"]
        r["b_over_c"] = r["b_online"] / r["c_final"]
        row[mode] = r
    return row


def _stats(rows: list[dict], mode: str) -> dict:
    out = {}
    for k in ("c_over_e", "b_over_e", "b_over_c", "coverage_c"):
        v = np.array([r[mode][k] for r in rows])
        out[k] = {"median": float(np.median(v)), "min": float(np.min(v)), "max": float(np.max(v))}
    out["c_worse_than_e"] = int(sum(r[mode]["c_over_e"] > 1.0 for r in rows))
    return out


def _table(rows: list[dict], summ: dict) -> list[str]:
    lines = [("| rig | error from | px (v0, v1) | (e) DLT | (e') | all-views (b) | (c) | (c)/(e) | cov (c) "
              "| primary (b) | (c) | (c)/(e) | cov (c) |"),
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        a, p = r["all-views"], r["primary"]
        px = ", ".join(f"{v:.1f}" for v in r["median_arm_px"])
        lines.append(f"| {r['rig']} | {r['error_from']} | {px} | {r['e_dlt']:.0f} | {r['e_project_triangulate']:.0f} "
                     f"| {a['b_online']:.0f} | {a['c_final']:.0f} | {a['c_over_e']:.2f} "
                     f"| {100 * a['coverage_c']:.0f}% | {p['b_online']:.0f} | {p['c_final']:.0f} | {p['c_over_e']:.2f} "
                     f"| {100 * p['coverage_c']:.0f}% |")
    lines.append("")
    for mode in ("all-views", "primary"):
        s = summ[mode]
        lines.append(f"- {mode}: (c)/(e) median {s['c_over_e']['median']:.2f} ({s['c_over_e']['min']:.2f}-"
                     f"{s['c_over_e']['max']:.2f}), worse than DLT on {s['c_worse_than_e']} of {len(rows)}; "
                     f"(b)/(e) median {s['b_over_e']['median']:.2f} ({s['b_over_e']['min']:.2f}-"
                     f"{s['b_over_e']['max']:.2f}); (b)/(c) median {s['b_over_c']['median']:.2f} "
                     f"({s['b_over_c']['min']:.2f}-{s['b_over_c']['max']:.2f}); coverage (c) "
                     f"{100 * s['coverage_c']['min']:.0f}-{100 * s['coverage_c']['max']:.0f}%")
    return lines


def markdown(out: dict) -> str:
    lines = [f"Measured {out['date']} on {out['machine']} (seed = the rig's index in `benchmarks/semireal.py`'s list).",
             "", f"**Default generator (bias shared, rho on what varies): {len(out['rigs'])} rigs**", ""]
    lines += _table(out["rigs"], out["summary"])
    if out.get("rigs_whole"):
        lines += ["", f"**The whole error mixed (`shared_bias=False`): the {len(out['rigs_whole'])} parallel rigs**",
                  ""]
        lines += _table(out["rigs_whole"], out["summary_whole"])
    return "\n".join(lines)


def main(argv: list[str]) -> None:
    logging.basicConfig(level=logging.ERROR)
    if "--markdown" in argv:
        print(markdown(json.loads(Path(argv[argv.index("--markdown") + 1]).read_text())))
        return
    if not SHARED.is_dir():
        print(json.dumps({"skipped": f"{SHARED} not found"}))
        return
    source = load_source(SOURCE)
    keep = Path(argv[argv.index("--keep") + 1]) if "--keep" in argv else None
    out: dict = {"machine": _machine(), "date": time.strftime("%Y-%m-%d")}
    with tempfile.TemporaryDirectory() as tmp:
        folder = keep or Path(tmp)
        quick = "--quick" in argv
        rows = [evaluate(rig, source, folder, seed) for seed, rig in rigs(quick)]
        whole = [] if quick else [evaluate(rig, source, folder, seed) for seed, rig in rigs(shared_bias=False)]
    out["rigs"] = rows
    out["summary"] = {mode: _stats(rows, mode) for mode in ("all-views", "primary")}
    if whole:
        out["rigs_whole"] = whole
        out["summary_whole"] = {mode: _stats(whole, mode) for mode in ("all-views", "primary")}
    print(json.dumps(_round(out)))


if __name__ == "__main__":
    main(sys.argv[1:])
