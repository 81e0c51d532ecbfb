"""Hand depth: the patch matcher against centroid triangulation, on rendered narrow-baseline scenes and the real pairs.

Three parts (all by default; ``--only scenes|demo|real``):

Rendered scenes (``benchmarks/hand_scenes.py``, ``tracker.synthetic.hand_scene``): baselines
6, 10, 15 cm (and wider ones, for the crossover of ``HandDepthParams(method="auto")``, the pipeline's fixed method) at
1.5, 2.5 and 4 m, seeds 0..S-1: median |disparity error| in px against the known disparity and
median |depth error| in mm, for the patch matcher and the centroids, and the matcher's coverage.

The demo (``tracker demo``'s recording: flat-coloured renders of a 12 cm rig): hand depth error
against the true hand centres, per method.

Real pairs: ../shared/data/pose2sim-balancing (4 cameras, 100 frames, BODY_25B keypoints
through ``tracker.io.keypoints.OpenPoseSequence``, a 4-camera triangulated reference). Per
ordered pair (the patch matcher's template comes from the primary view, so order matters):
the hand depth (along the primary axis) of the centroids and of the patch matcher, against
the reference wrist and against a stand-in hand centre (8 cm beyond the reference wrist along
the reference forearm); coverage over the wrist-frames whose wrist keypoint is seen in both
views, with a count per reason for the others; the wrist keypoints' own two-view depth as the
baseline; the detector and matcher times.

    .venv/bin/python benchmarks/hand_depth.py [--only scenes|real] [--quick] [--frames N] [--pairs cam_01:cam_04,...]

Prints one JSON line.
"""

from __future__ import annotations

import argparse
import collections
import itertools
import json
import sys
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from hand_scenes import measure_scene  # noqa: E402

from tracker.io.calibration import load_toml_calibration  # noqa: E402
from tracker.io.keypoints import OpenPoseSequence  # noqa: E402
from tracker.measure.detectors import detect_hands  # noqa: E402
from tracker.measure.hand_depth import HandDepthParams, measure_hands  # noqa: E402
from tracker.measure.hand_stereo import rectify_pair  # noqa: E402
from tracker.measure.stereo import keypoint_depth  # noqa: E402
from tracker.synthetic.hand_scene import HandSceneSpec  # noqa: E402

DATA = ROOT / ".." / "shared" / "data" / "pose2sim-balancing"
CAMS = ("cam_01", "cam_02", "cam_03", "cam_04")
MIN_CONF = 0.3  # keypoints_io's default
HAND_OFFSET_M = 0.08  # stand-in hand centre beyond the wrist


def _med(v, scale=1.0, nd=3):
    v = np.asarray(v, dtype=float)
    v = v[np.isfinite(v)]
    return round(scale * float(np.median(np.abs(v))), nd) if v.size else None


# ---------------------------------------------------------------------------------------------- scenes
def run_scenes(baselines, distances, seeds) -> dict:
    groups = {}
    all_rows = []
    t0 = time.perf_counter()
    for b in baselines:
        rows_b = []
        for D in distances:
            for s in seeds:
                rows_b.append(measure_scene(HandSceneSpec(baseline_m=b, distance_m=D), s))
        all_rows += [r for r in rows_b if b <= 0.15]
        groups[f"{round(100 * b)}cm"] = _summary(rows_b)
        groups[f"{round(100 * b)}cm"]["by_distance"] = {
            f"{D}m": _summary([r for r in rows_b if r["distance_m"] == D], short=True) for D in distances}
        groups[f"{round(100 * b)}cm"]["_rows"] = rows_b
    every = [r for g in groups.values() for r in g.pop("_rows")]
    edges = (0, 5, 10, 15, 20, 30, 50, 90)
    by_vergence = {f"{a}-{b}deg": _summary([r for r in every if a <= r["vergence_deg"] < b])
                   for a, b in zip(edges[:-1], edges[1:]) if any(a <= r["vergence_deg"] < b for r in every)}
    return {"scenes_per_baseline": len(distances) * len(seeds), "by_vergence": by_vergence,
            "image_wh": list(HandSceneSpec().image_wh),
            "focal_px": HandSceneSpec().focal_px, "narrow_6_15cm": _summary(all_rows), "by_baseline": groups,
            "seconds": round(time.perf_counter() - t0, 1)}


def _summary(rows, short=False) -> dict:
    pe = np.array([r["patch_err_px"] for r in rows])
    ce = np.array([r["centroid_err_px"] for r in rows])
    out = {"patch_disp_median_px": _med(pe), "centroid_disp_median_px": _med(ce),
           "patch_depth_median_mm": _med([r["patch_depth_err_mm"] for r in rows], 1, 1),
           "centroid_depth_median_mm": _med([r["centroid_depth_err_mm"] for r in rows], 1, 1)}
    if short:
        return out
    z = pe / np.array([r["patch_std_px"] for r in rows])
    out.update({
        "patch_disp_p90_px": round(float(np.nanpercentile(np.abs(pe), 90)), 3) if np.isfinite(pe).any() else None,
        "centroid_disp_p90_px": round(float(np.nanpercentile(np.abs(ce), 90)), 3) if np.isfinite(ce).any() else None,
        "patch_median_abs_z": _med(z), "patch_coverage": round(float(np.isfinite(pe).mean()), 3),
        "centroid_coverage": round(float(np.isfinite(ce).mean()), 3), "n": len(rows),
        "patch_reasons": dict(collections.Counter(r["patch_reason"] for r in rows if r["patch_reason"] != "ok")),
    })
    return out


# ---------------------------------------------------------------------------------------------- real
def load_keypoints(cam: str, n_frames: int) -> tuple[np.ndarray, np.ndarray]:
    """(T, 9, 2), (T, 9) for one camera via tracker.io.keypoints (its subject choice)."""
    seq = OpenPoseSequence(DATA / "pose" / f"cam{cam[-2:]}_json", "BODY_25B", min_confidence=MIN_CONF)
    recs = [seq.read(t) for t in range(n_frames)]
    return np.stack([r[0] for r in recs]), np.stack([r[1] for r in recs])


def load_reference(n_frames: int) -> tuple[np.ndarray, np.ndarray]:
    """(T, 2, 3) right/left reference wrists and (T, 2, 3) elbows, world metres (world = trc (Z, X, Y))."""
    lines = (DATA / "reference" / "triangulated-4cam.trc").read_text().splitlines()
    names = [n for n in lines[3].split("\t")[2:] if n]
    data = np.array([[float(v) for v in ln.split("\t")[:2 + 3 * len(names)]] for ln in lines[5:5 + n_frames]])
    out = np.full((2, n_frames, 2, 3), np.nan)
    for k, joints in enumerate((("RWrist", "LWrist"), ("RElbow", "LElbow"))):
        for s, name in enumerate(joints):
            j = names.index(name)
            out[k, :, s] = data[:, 2 + 3 * j: 5 + 3 * j][:, [2, 0, 1]]
    return out[0], out[1]


def _seen(kp, t, row) -> bool:
    return bool(np.all(np.isfinite(kp[0][t][row])) and np.nan_to_num(kp[1][t][row]) >= MIN_CONF)


def run_real(n_frames: int, pairs: list[tuple[str, str]]) -> dict:
    cams = load_toml_calibration(DATA / "calibration.toml")
    wr, el = load_reference(n_frames)
    fore = wr - el
    hand_ref = wr + HAND_OFFSET_M * fore / np.linalg.norm(fore, axis=-1, keepdims=True)
    used = sorted({c for pair in pairs for c in pair})
    kp = {c: load_keypoints(c, n_frames) for c in used}
    caps = {c: cv2.VideoCapture(str(DATA / "videos" / f"cam{c[-2:]}.mp4")) for c in used}
    rect = {(p, s): rectify_pair(cams[p], cams[s]) for p, s in pairs}
    methods = {"centroid": HandDepthParams(method="centroid"), "patch": HandDepthParams(method="patch"),
               "auto": HandDepthParams(method="auto")}
    acc = {pair: {m: {"wrist": [], "hand": [], "n": 0, "reasons": collections.Counter()} for m in methods}
           for pair in pairs}
    kp_err = {pair: [] for pair in pairs}
    n_both = {pair: 0 for pair in pairs}
    t_det, t_patch = [], []
    for t in range(n_frames):
        imgs, dets = {}, {}
        for c in used:
            ok, img = caps[c].read()
            if not ok:
                raise SystemExit(f"{c}: cannot read frame {t}")
            imgs[c] = img
            t1 = time.perf_counter()
            dets[c] = detect_hands(img, kp[c][0][t], kp[c][1][t])
            t_det.append(time.perf_counter() - t1)
        for p, s in pairs:
            wrists = kp[p][0][t][[0, 5]]
            for name, prm in methods.items():
                t1 = time.perf_counter()
                res = measure_hands(cams[p], cams[s], rect[(p, s)], imgs[p], imgs[s], dets[p], dets[s], wrists, prm)
                if name == "patch":
                    t_patch.append(time.perf_counter() - t1)
                a = acc[(p, s)][name]
                for side, (m, reason) in enumerate(res):
                    row = 0 if side == 0 else 5
                    if not (_seen(kp[p], t, row) and _seen(kp[s], t, row)) or not np.all(np.isfinite(wr[t, side])):
                        continue
                    a["n"] += 1
                    a["reasons"][reason] += 1
                    if m is not None:
                        a["wrist"].append(m.depth_m - float(cams[p].depth(wr[t, side])))
                        a["hand"].append(m.depth_m - float(cams[p].depth(hand_ref[t, side])))
            for side in (0, 1):
                row = 0 if side == 0 else 5
                if not (_seen(kp[p], t, row) and _seen(kp[s], t, row)) or not np.all(np.isfinite(wr[t, side])):
                    continue
                n_both[(p, s)] += 1
                k = keypoint_depth(cams[p], cams[s], kp[p][0][t], kp[s][0][t], row, conf_p=kp[p][1][t],
                                   conf_s=kp[s][1][t])
                if k is not None:
                    kp_err[(p, s)].append(k.depth_m - float(cams[p].depth(wr[t, side])))
    for cap in caps.values():
        cap.release()
    results = {}
    for (p, s), per in acc.items():
        row = {"angle_deg": round(rect[(p, s)].angle_deg, 1), "wrist_frames_seen_in_both": n_both[(p, s)],
               "keypoint_wrist_median_mm": _med(kp_err[(p, s)], 1000, 1)}
        for name, a in per.items():
            row[name] = {"wrist_median_mm": _med(a["wrist"], 1000, 1), "hand_median_mm": _med(a["hand"], 1000, 1),
                         "coverage": round(a["reasons"]["ok"] / max(a["n"], 1), 3),
                         "reasons": {k: v for k, v in sorted(a["reasons"].items()) if k != "ok"}}
        results[f"{p}+{s}"] = row
    return {"frames": n_frames, "image_wh": [1080, 1920], "pairs": results,
            "detect_hands_ms_per_image_median": round(1000 * float(np.median(t_det)), 2),
            "patch_measure_hands_ms_per_frame_median": round(1000 * float(np.median(t_patch)), 2)}


# ---------------------------------------------------------------------------------------------- demo
def run_demo(frames: int = 120) -> dict:
    """The demo's recording (``tracker demo``'s seeded 12 cm rig, flat-coloured renders): hand depth
    error (mm, along the primary axis, against the true hand centres) per method, and coverage."""
    import tempfile

    from tracker.io.config import load_config
    from tracker.measure.hand_stereo import rectify_pair
    from tracker.run.demo import make_demo
    from tracker.run.recording import Recording

    with tempfile.TemporaryDirectory() as tmp:
        cfg = load_config(make_demo(Path(tmp) / "demo", frames))
        truth = np.load(Path(tmp) / "demo" / "reference.npz")["hands"]
        rec = Recording(cfg, need_images=True)
        P, S = cfg.cameras.primary, cfg.cameras.stereo
        cams = rec.cameras
        pair = rectify_pair(cams[P], cams[S])
        errs = {m: [] for m in ("centroid", "patch")}
        z_scores = []
        reasons = {m: collections.Counter() for m in errs}
        for t in range(rec.n_frames):
            kp, imgs, _ = rec.read(t)
            hp = detect_hands(imgs[P], *kp[P])
            hs = detect_hands(imgs[S], *kp[S])
            for m in errs:
                res = measure_hands(cams[P], cams[S], pair, imgs[P], imgs[S], hp, hs, kp[P][0][[0, 5]],
                                    HandDepthParams(method=m, wrist_std_floor_m=0.0))
                for side, (dm, why) in enumerate(res):
                    if not (np.all(np.isfinite(kp[P][0][5 * side])) and np.all(np.isfinite(kp[S][0][5 * side]))):
                        continue
                    reasons[m][why] += 1
                    if dm is not None:
                        e = dm.depth_m - float(cams[P].depth(truth[t, side]))
                        errs[m].append(e)
                        if m == "patch":
                            z_scores.append(e / dm.depth_std_m)
        rec.close()
    return {"frames": frames, "angle_deg": round(pair.angle_deg, 2), "baseline_m": round(pair.baseline_m, 3),
            **{m: {"depth_median_mm": _med(errs[m], 1000, 1),
                   "depth_p90_mm": round(1000 * float(np.percentile(np.abs(errs[m]), 90)), 1) if errs[m] else None,
                   "coverage": round(reasons[m]["ok"] / max(sum(reasons[m].values()), 1), 3),
                   "reasons": {k: v for k, v in reasons[m].items() if k != "ok"}} for m in errs},
            "patch_median_abs_z": _med(z_scores)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", choices=("scenes", "real", "demo"), default=None)
    ap.add_argument("--quick", action="store_true", help="4 seeds, 30 frames, the 10 cm and 60 cm rigs")
    ap.add_argument("--frames", type=int, default=None)
    ap.add_argument("--seeds", type=int, default=None)
    ap.add_argument("--pairs", default=None, help="comma-separated primary:stereo (default: all 12 ordered pairs)")
    args = ap.parse_args(argv)
    out: dict = {"benchmark": "hand_depth"}
    if args.only in (None, "scenes"):
        seeds = range(args.seeds or (3 if args.quick else 8))
        baselines = (0.10, 0.6) if args.quick else (0.06, 0.10, 0.15, 0.3, 0.6, 1.2)
        out["scenes"] = run_scenes(baselines, (1.5, 2.5, 4.0), seeds)
    if args.only in (None, "demo"):
        out["demo"] = run_demo()
    if args.only in (None, "real"):
        if not DATA.is_dir():
            out["real"] = {"skipped": f"{DATA} not found"}
        else:
            pairs = ([tuple(x.split(":")) for x in args.pairs.split(",")] if args.pairs
                     else list(itertools.permutations(CAMS, 2)))
            out["real"] = run_real(args.frames or (30 if args.quick else 100), pairs)
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
