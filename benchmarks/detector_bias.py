"""How much of a real pair's triangulation error is the detector's constant bias, and can the pair find it?

Issue 12's real all-views targets ((c) at most 0.95 times the pair's reprojection-minimising
triangulation (e) on the median of the pairs, at most 1.0 on every pair) are measured against the
shared recording's 4-camera reference. This script separates two questions on that recording
(100 frames at 60 fps, elbows and shoulders, keypoint confidence >= 0.3 as in the config):

1. **In-sample bound.** Per camera and joint, the detector's constant 2D bias: the median over
   the frames of the keypoint minus the reprojected reference. Subtracting it from both views and
   triangulating again gives (e) without the bias. This uses the reference, which the product must
   not: it says how much of (e)'s error a method that knew the bias would remove.
   Beside it, the same bias measured against the two *other* cameras' triangulation (not the
   reference, so not in-sample): what a second rig looking at the same take would give.
2. **What the pair itself identifies.** One least-squares fit over the take with the biases as
   unknowns: every joint of every frame (world metres), a constant 2D bias per view and joint
   (pixels, zero-mean prior of ``sbias`` px), one length per bone (the forearms and the upper arms
   shared by both sides), a smoothness term on second differences. A constant 2D offset is a 3D
   displacement of the joint except through the bones as the arms turn; this measures whether the
   bones make it identifiable on this take. ``sbias = 0`` (no bias unknowns) is the same fit without
   them.

Run: PYTHONPATH=$PWD .venv/bin/python benchmarks/detector_bias.py [--variants 'sbias=0;sbias=3,bone_std=0.03']
    (about 1.5 min for the default variants; one JSON line)
"""

from __future__ import annotations

import itertools
import json
import logging
import sys
import time
from pathlib import Path

import numpy as np
from scipy import sparse
from scipy.optimize import least_squares

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

import bench_common  # noqa: E402
import primary_bound  # noqa: E402

from tracker.geometry import triangulation  # noqa: E402
from tracker.run import summary  # noqa: E402
from tracker.run.recording import Recording  # noqa: E402

ARM = [1, 2, 3, 4]
#: the chain RWrist-RElbow-RShoulder-LShoulder-LElbow-LWrist; bone unknowns forearm, upper arm, shoulder width
BONES = ((0, 1), (1, 2), (2, 3), (3, 4), (4, 5))
BONE_ID = (0, 1, 2, 1, 0)
PIXEL_STD = 6.0      # px, about the detections' spread around their own bias (4-22 px per camera)
BONE_STD = 0.015     # m, about the reference's own bone spread (1.4-2.5 cm)
ACCEL_STD = 0.02     # m per frame^2 at 60 fps
MAX_NFEV = 100       # solver evaluations
#: the fits run by default: ``bias_fit`` keyword arguments, ";" between variants
DEFAULT_VARIANTS = "sbias=0;sbias=1;sbias=2;sbias=3;sbias=8;sbias=3,bone_std=0.03;sbias=3,bone_std=0.008;" \
    "sbias=3,accel=0.005;sbias=3,accel=0.1;sbias=3,pixel=12"


def detections(rec: Recording, min_conf: float) -> dict[str, np.ndarray]:
    """Per view (T, 6, 2) pixels RWrist..LWrist, NaN where unseen or below ``min_conf``."""
    out = {}
    for v, (uv, conf) in primary_bound.arm_keypoints(rec).items():
        uv = uv.astype(float)
        uv[conf < min_conf] = np.nan
        out[v] = uv
    return out


def triangulate(cams, uv: list[np.ndarray]) -> np.ndarray:
    """The reprojection minimum of (T, 6, 2) detections in each camera -> (T, 6, 3) world metres."""
    T = uv[0].shape[0]
    return triangulation.triangulate(cams, np.stack([u.reshape(-1, 2) for u in uv])).reshape(T, 6, 3)


def arm_error_mm(X: np.ndarray, ref: np.ndarray) -> float:
    return float(np.nanmedian(np.linalg.norm(X[:, ARM] - ref[:, ARM], axis=-1))) * 1000.0


def bias_of(cam, uv: np.ndarray, X: np.ndarray) -> np.ndarray:
    """(6, 2) median 2D offset of the detections ``uv`` (T, 6, 2) from ``X`` (T, 6, 3) reprojected."""
    return np.nanmedian(uv - cam.project(X.reshape(-1, 3)).reshape(X.shape[:-1] + (2,)), axis=0)   # NaN stays NaN


def _filled(X: np.ndarray) -> np.ndarray:
    """Joints missing in some frames linearly interpolated over time (the fit's start)."""
    out = X.copy()
    t = np.arange(X.shape[0])
    for j in range(X.shape[1]):
        ok = np.isfinite(X[:, j]).all(-1)
        for k in range(3):
            out[:, j, k] = np.interp(t, t[ok], X[ok, j, k])
    return out


def bias_fit(cams, uv: list[np.ndarray], sbias: float, pixel: float = PIXEL_STD, bone_std: float = BONE_STD,
             accel: float = ACCEL_STD) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The sequence fit with a constant bias per view and joint (module docstring, question 2).

    ``sbias`` px: the biases' zero-mean prior 1-sigma (0: no bias unknowns); ``pixel`` px, ``bone_std`` m,
    ``accel`` m per frame^2: the other terms' 1-sigma. Returns ((T, 6, 3) joints, world metres, NaN where
    the pair did not triangulate the joint; (2, 6, 2) biases, px; (3,) bones forearm, upper arm, shoulder
    width, metres)."""
    X0 = triangulate(cams, uv)
    T = X0.shape[0]
    seen = np.stack([np.isfinite(u).all(-1) for u in uv])         # (2, T, 6)
    U = np.nan_to_num(np.stack(uv))
    n_x, n_b = T * 18, (24 if sbias > 0 else 0)
    lengths = [np.nanmedian(np.linalg.norm(X0[:, a] - X0[:, b], axis=-1)) for a, b in BONES[:3]]
    p0 = np.r_[_filled(X0).ravel(), np.zeros(n_b), lengths]

    def residuals(p):
        X = p[:n_x].reshape(T, 6, 3)
        b = p[n_x:n_x + n_b].reshape(2, 6, 2) if n_b else np.zeros((2, 6, 2))
        bone = p[n_x + n_b:]
        parts = []
        for i, cam in enumerate(cams):
            r = (cam.project(X.reshape(-1, 3)).reshape(T, 6, 2) + b[i] - U[i]) / pixel
            parts.append(np.where(seen[i][..., None], r, 0.0).ravel())
        if n_b:
            parts.append(b.ravel() / sbias)
        for (a, c), k in zip(BONES, BONE_ID):
            parts.append((np.linalg.norm(X[:, a] - X[:, c], axis=-1) - bone[k]) / bone_std)
        parts.append(((X[2:] - 2.0 * X[1:-1] + X[:-2]) / accel).ravel())
        return np.concatenate(parts)

    # the Jacobian's sparsity: which parameters each residual row depends on
    rows, cols = [], []
    row = 0
    xcol = lambda t, j: (t * 6 + j) * 3                          # noqa: E731
    for i in range(2):
        for t in range(T):
            for j in range(6):
                for k in range(2):
                    rows += [row] * 3
                    cols += [xcol(t, j), xcol(t, j) + 1, xcol(t, j) + 2]
                    if n_b:
                        rows.append(row)
                        cols.append(n_x + (i * 6 + j) * 2 + k)
                    row += 1
    for q in range(n_b):
        rows.append(row)
        cols.append(n_x + q)
        row += 1
    for (a, c), k in zip(BONES, BONE_ID):
        for t in range(T):
            for j in (a, c):
                rows += [row] * 3
                cols += [xcol(t, j), xcol(t, j) + 1, xcol(t, j) + 2]
            rows.append(row)
            cols.append(n_x + n_b + k)
            row += 1
    for t in range(T - 2):
        for j in range(6):
            for k in range(3):
                for dt in range(3):
                    rows.append(row)
                    cols.append(xcol(t + dt, j) + k)
                row += 1
    jac = sparse.coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(row, p0.size)).tocsr()
    sol = least_squares(residuals, p0, jac_sparsity=jac, method="trf", x_scale="jac", max_nfev=MAX_NFEV)
    X = sol.x[:n_x].reshape(T, 6, 3)
    X[~np.isfinite(X0).all(-1)] = np.nan
    b = sol.x[n_x:n_x + n_b].reshape(2, 6, 2) if n_b else np.zeros((2, 6, 2))
    return X, b, sol.x[n_x + n_b:]


def main(argv: list[str]) -> None:
    bench_common.exit_on_help(__doc__, argv)
    spec = argv[argv.index("--variants") + 1] if "--variants" in argv else DEFAULT_VARIANTS
    variants = {v: {k: float(x) for k, x in (kv.split("=") for kv in v.split(","))} for v in spec.split(";")}
    logging.basicConfig(level=logging.ERROR)
    cfg = primary_bound.four_view_config()
    if cfg is None:
        return
    rec = Recording(cfg, need_images=False)
    ref = summary.load_reference(cfg, rec.n_frames)
    uv = detections(rec, cfg.keypoints.min_confidence)
    cams = rec.cameras
    bias = {v: bias_of(cams[v], uv[v], ref[:, :6]) for v in rec.views}
    pairs = {}
    for pair in itertools.combinations(rec.views, 2):
        others = [v for v in rec.views if v not in pair]
        pc = [cams[v] for v in pair]
        e = arm_error_mm(triangulate(pc, [uv[v] for v in pair]), ref)
        oracle = arm_error_mm(triangulate(pc, [uv[v] - bias[v] for v in pair]), ref)
        X_other = triangulate([cams[v] for v in others], [uv[v] for v in others])
        other = arm_error_mm(triangulate(pc, [uv[v] - bias_of(cams[v], uv[v], X_other) for v in pair]), ref)
        row = {"e_mm": e, "oracle_bias_ratio": oracle / e, "other_pair_bias_ratio": other / e}
        for name, kw in variants.items():
            X, b, bones = bias_fit(pc, [uv[v] for v in pair], **kw)
            row[f"fit[{name}]_ratio"] = arm_error_mm(X, ref) / e
            row[f"fit[{name}]_bones_cm"] = [100.0 * x for x in bones]
            row[f"fit[{name}]_max_bias_px"] = float(np.abs(b).max())
        pairs["+".join(pair)] = row
    summ = {k: {"median": float(np.median([r[k] for r in pairs.values()])),
                "max": float(np.max([r[k] for r in pairs.values()]))}
            for k in next(iter(pairs.values())) if k.endswith("_ratio")}
    rec.close()
    print(json.dumps(bench_common.round_floats({
        "date": time.strftime("%Y-%m-%d %H:%M"), "machine": bench_common.machine(),
        "bias_px": {v: bias[v][ARM].tolist() for v in rec.views}, "pairs": pairs, "summary": summ})))


if __name__ == "__main__":
    main(sys.argv[1:])
