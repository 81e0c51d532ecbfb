"""Why the per-frame refinement ends worse than (e) on some wide real pairs (issue 12, "never worse").

On the shared recording's 12 ordered pairs in ``measurements.joints = "all-views"`` (the pairs are
49-138 degrees apart, so ``experimental.refine = "auto"`` takes ``choose.refine.refine_track``), this
runs ``benchmarks/accuracy.py``'s ``real_pair`` once per pair, keeps the inputs the offline pass
hands to ``run.offline._refine`` (chosen track, smoothed track, measurements, L * m), and re-runs
the refinement with one ingredient changed at a time: the robust loss and its scale, the bone
term's width, the smoothed-track prior's width. Every variant is the product's problem
(``choose.track_fit.Problem``, as ``refine.refine_frames`` builds it); the variants the product's
losses cannot express (huber, per view-joint scales, per joint) are solved by scipy's ``least_squares``
on its raw residuals with their own loss. Per variant it prints (c) / (e) per pair, their
median and max, against two references:

- ``4cam``: the recording's reference, a 4-camera triangulation that includes the pair's own two
  detections (the benchmark's reference);
- ``indep``: the reprojection-minimising triangulation of the two *other* cameras, whose detector
  errors are independent of the pair's (noisier: 28-87 mm from the 4-camera reference, so its
  ratios are pulled towards 1, but it does not reward staying on the pair's own detections).

Run: PYTHONPATH=. .venv/bin/python benchmarks/wide_refine.py [--only SUBSTRING]   (about 2.5 min on 2
     shared cores for the first 18 variants; --only A|B: the variants whose name contains A or B, with
     the choice and the smoothed track)
"""

from __future__ import annotations

import itertools
import json
import logging
import sys
import time
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

import accuracy  # noqa: E402

from tracker.choose import refine, sequence_fit  # noqa: E402
from tracker.choose.kalman import TrackingParams  # noqa: E402
from tracker.choose.track_fit import Problem, check_inputs  # noqa: E402
from tracker.geometry.camera import ViewStack  # noqa: E402
from tracker.geometry.skeleton import Joint  # noqa: E402
from tracker.geometry.triangulation import triangulate  # noqa: E402
from tracker.run import offline  # noqa: E402
from tracker.run.summary import ARM_JOINTS  # noqa: E402

#: name -> keyword arguments of :func:`refine_variant` (None: the start or the smoothed track itself)
VARIANTS = {
    "choice (Viterbi)": "choice",
    "smoothed (RTS)": "smoothed",
    "refined, today (soft_l1 3, bones 1, prior 2)": {},
    "soft_l1, no bones, no prior": {"bone_gain": 1e4, "prior_gain": 0.0},
    "linear loss": {"loss": "linear"},
    "linear, no bones, no prior": {"loss": "linear", "bone_gain": 1e4, "prior_gain": 0.0},
    "linear, no bones": {"loss": "linear", "bone_gain": 1e4},
    "linear, no prior": {"loss": "linear", "prior_gain": 0.0},
    "soft_l1 scale 5": {"f_scale": 5.0},
    "soft_l1 scale 10": {"f_scale": 10.0},
    "huber scale 3": {"loss": "huber"},
    "no bones": {"bone_gain": 1e4},
    "bones x0.5": {"bone_gain": 0.5},
    "bones x3": {"bone_gain": 3.0},
    "prior x0.5": {"prior_gain": 1.0},
    "prior x4": {"prior_gain": 8.0},
    "pixel sigma 8 px": {"pixel_px": 8.0},
    "soft_l1 per joint over its views, scale 3": {"grouped": True},
    # issue 12 "never worse", second look: noise scales per view and joint measured on the data (the robust
    # 1-sigma of today's refined track's reprojection residuals, sequence_fit.pixel_scale), one IRLS pass
    "per view-joint scales: soft_l1 at 3 s_vj px, sigma 2 px": {"vj": "loss"},
    "per view-joint scales: soft_l1 at 3 s_vj px, bones/prior linear": {"vj": "loss", "other_linear": True},
    "per view-joint scales: sigma 2 s_vj / median s, soft_l1 at 3 s_vj px": {"vj": "relative"},
    "per view-joint scales: sigma s_vj px, soft_l1 at 3 s_vj px": {"vj": "absolute"},
    "per joint: linear refinement where today's raises (e)'s cost > 1 s^2": {"fallback": 1.0},
}


def capture_pairs() -> dict:
    """Per ordered pair: the arguments of ``offline._refine``, the 4-camera reference, (e)."""
    seen: dict = {}
    orig = offline._refine

    def keep(*args, **kw):
        seen["args"] = args
        return orig(*args, **kw)

    offline._refine = keep
    out = {}
    try:
        for p, s in itertools.permutations(accuracy.CAMS, 2):
            seen.clear()
            r = accuracy.real_pair(p, s, "all-views")
            out[f"{p}+{s}"] = {"args": seen["args"], "ref": r["_ref"], "c": r["c_offline_final"]}
    finally:
        offline._refine = orig
    return out


def triangulated(args) -> np.ndarray:
    """(T, 7, 3) world metres: the pair's reprojection-minimising triangulation of the arm joints, (e)."""
    meas, params = args[3], args[4]
    cams = [params.cameras[v] for v in params.views]
    uv = np.stack([m.uv_px for m in meas], axis=1)                     # (2, T, 7, 2)
    out = np.full((uv.shape[1], 7, 3), np.nan)
    out[:, ARM_JOINTS] = triangulate(cams, uv[:, :, ARM_JOINTS])
    return out


def refine_variant(joints, prior, valid, meas, params, L, props, *, loss: str = refine.REFINE_LOSS[0],
                   f_scale: float = refine.REFINE_LOSS[1], bone_gain: float = 1.0,
                   prior_gain: float = refine.REFINE_PRIOR_GAIN, pixel_px: float | None = None,
                   grouped: bool = False, vj: str | None = None, other_linear: bool = False,
                   fallback: float | None = None) -> np.ndarray:
    """``refine.refine_track`` as ``offline._refine`` calls it, with one knob changed: the loss and its
    scale (sigma units; "huber": scipy's on every residual), the bone 1-sigma in units of the measured
    spread, the prior's 1-sigma in units of the pixel-noise joint std (0: no prior), the pixel sigma;
    ``grouped``: the robust loss on each joint's stacked reprojection over its views
    (:func:`grouped_frame`); ``vj``: per view and joint scales s_vj (px) measured on today's refined
    track (:func:`measured_scales`), the loss at ``f_scale * s_vj`` px and the pixel sigma 2 px
    ("loss"), ``2 s_vj / median s`` ("relative") or s_vj ("absolute"; the prior as today);
    ``other_linear``: bones, depths and prior without the robust loss; ``fallback``: per frame and
    joint, today's refinement replaced by the linear-loss one where it raises the joint's
    reprojection cost over (e)'s by more than ``fallback`` in units of s_vj^2 (:func:`fallback_track`).
    (T, 7, 3) world metres."""
    if fallback is not None:
        return fallback_track(joints, prior, valid, meas, params, L, props, fallback)
    if vj is not None or other_linear:
        return scaled_track(joints, prior, valid, meas, params, L, props, vj, f_scale, other_linear)
    cams = [params.cameras[v] for v in params.views]
    primary = params.primary
    cfg = params.cfg
    px = pixel_px or cfg.measurements.pixel_noise_px
    tp = TrackingParams(fps=cfg.fps, pixel_noise_px=cfg.measurements.pixel_noise_px,
                        focal_px=float(abs(primary.K[0, 0])))
    bone = L * props.chain_m()
    bone_std = bone_gain * refine.bone_rel_std(joints) * float(np.mean(bone))
    cov = np.tile(np.eye(3) * (prior_gain * tp.meas_std_m) ** 2, (7, 1, 1))
    with_prior = prior_gain > 0
    out = np.array(prior, copy=True)
    frames = [t for t in range(len(meas)) if valid[t]]
    if not frames:
        return out
    z, zs = refine.depth_arrays([refine.wrist_depth_terms(meas[t], primary) for t in frames], primary)
    if loss in ("linear", "soft_l1_each") and not grouped:     # the product's own losses: its solver
        out[frames] = refine.refine_frames(joints[frames], cams, _uv(meas)[frames], px, bone, bone_std, primary, z,
                                           zs, prior[frames] if with_prior else None, cov if with_prior else None,
                                           loss=loss, f_scale=f_scale)
        return out
    for k, t in enumerate(frames):
        pb = frame_problem(joints[t], cams, meas[t].uv_px, px, bone, bone_std, primary, z[k], zs[k],
                           prior[t] if with_prior else None, cov)
        out[t] = grouped_frame(pb, f_scale) if grouped else scipy_frame(pb, loss, np.full(pb.terms.n_res, f_scale))
    return out


def _uv(meas) -> np.ndarray:
    """(T, V, 7, 2) raw pixels of the measurements."""
    return np.stack([m.uv_px for m in meas])


def measured_scales(track: np.ndarray, cams, meas) -> np.ndarray:
    """(V, 7) robust 1-sigma (px) per view and joint of ``track``'s reprojection residuals."""
    return sequence_fit.pixel_scale(track, cams, _uv(meas), dof_views=False)


def _soft_l1_per_residual(c: np.ndarray):
    """A ``least_squares`` loss callable: soft_l1 with its own scale per residual (``c`` (m,), inf = linear)."""
    lin = ~np.isfinite(c)
    c2 = np.where(lin, 1.0, c) ** 2

    def rho(z):
        s = np.sqrt(1 + z / c2)
        return np.stack([np.where(lin, z, 2 * c2 * (s - 1)), np.where(lin, 1.0, 1 / s),
                         np.where(lin, 0.0, -0.5 / (c2 * s ** 3))])
    return rho


#: scipy's evaluations per frame for the variants it solves (the removed ``refine_frame``'s budget was 10)
SCIPY_NFEV = 50


def frame_problem(x0, cams, uv, px, bone, bone_std, depth_cam, z, zs, prior_mean, prior_cov) -> Problem:
    """One frame's refinement problem, as ``refine.refine_frames`` builds it: x0 (7, 3) world metres,
    uv (V, 7, 2) raw pixels, px the pixel 1-sigma (a number or (V, 7) px), z, zs (7,) depths along
    ``depth_cam`` (metres), prior_mean (7, 3) or None with its (7, 3, 3) m^2 covariance."""
    s = refine.refinement_settings(px, bone, bone_std)
    x, v, u, zz, zzs, sig, pr = check_inputs(x0[None], np.ones(1, bool), cams, uv[None], z[None], zs[None], s,
                                             None if prior_mean is None else prior_mean[None],
                                             None if prior_mean is None else prior_cov)
    return Problem(x, v, [ViewStack([c]) for c in cams], u, sig, s, depth_cam, zz, zzs, pr)


def scipy_frame(pb: Problem, loss, c: np.ndarray | None = None, jac="exact") -> np.ndarray:
    """(7, 3) world metres: scipy's ``least_squares`` ("trf", ``SCIPY_NFEV`` evaluations) on ``pb``'s raw
    residuals with ``loss`` (a name at scale ``c[0]``, or a callable); the start where ``pb`` has fewer
    residuals than unknowns, NaN where not placed."""
    if pb.n_th == 0 or not pb.solvable.all():
        return pb.joints(pb.theta0)[0]
    named = isinstance(loss, str)
    fit = least_squares(lambda th: pb.residuals(th, robust=False), pb.theta0, method="trf", max_nfev=SCIPY_NFEV,
                        jac=(lambda th: pb.jacobian(th, robust=False).toarray()) if jac == "exact" else jac,
                        x_scale=0.05, loss=loss, f_scale=float(c[0]) if named and c is not None else 1.0)
    return pb.joints(fit.x)[0]


def _reprojection_rows(pb: Problem, per_view_joint: np.ndarray) -> np.ndarray:
    """(rows,) a (V, 7) per view and joint value on each of ``pb``'s reprojection rows (2 per point, in
    its row order), NaN on the other rows."""
    out = np.full(pb.terms.n_res, np.nan)
    vals = [np.repeat(per_view_joint[v, j], 2) for v, (_, j, _, _) in enumerate(pb.terms.obs)]
    n = sum(a.size for a in vals)
    out[:n] = np.concatenate(vals + [np.zeros(0)])
    return out


def scaled_frame(x0, cams, uv, sig_vj, c_vj, bone, bone_std, depth, prior_mean, prior_cov, other_c) -> np.ndarray:
    """The refinement's problem with a pixel sigma ``sig_vj`` (V, 7) px and a soft_l1 scale ``c_vj``
    (V, 7) px per view and joint; bones, depths and prior with soft_l1 at ``other_c`` sigma (inf:
    linear); depth: (joint, camera, depth_m, std_m) terms along one camera. (7, 3) world metres."""
    cam = depth[0][1] if depth else cams[0]
    z, zs = refine.depth_arrays([depth], cam)
    pb = frame_problem(np.asarray(x0, dtype=float), cams, np.asarray(uv, dtype=float), sig_vj, bone, bone_std,
                       cam, z[0], zs[0], prior_mean, prior_cov)
    c = _reprojection_rows(pb, c_vj / sig_vj)
    c[np.isnan(c)] = other_c
    return scipy_frame(pb, _soft_l1_per_residual(c))


def _setup(joints, meas, params, L, props):
    cfg = params.cfg
    """The refinement's cameras, bones L * m (5,) m, bone 1-sigma (m) and prior covariance (7, 3, 3) m^2."""
    cams = [params.cameras[v] for v in params.views]
    tp = TrackingParams(fps=cfg.fps, pixel_noise_px=cfg.measurements.pixel_noise_px,
                        focal_px=float(abs(params.primary.K[0, 0])))
    bone = L * props.chain_m()
    bone_std = refine.bone_rel_std(joints) * float(np.mean(bone))
    cov = np.tile(np.eye(3) * (refine.REFINE_PRIOR_GAIN * tp.meas_std_m) ** 2, (7, 1, 1))
    return cams, bone, bone_std, cov


def scaled_track(joints, prior, valid, meas, params, L, props, vj, f_scale, other_linear) -> np.ndarray:
    """The refinement with per view-joint scales (see :func:`refine_variant`'s ``vj``). (T, 7, 3) metres."""
    cams, bone, bone_std, cov = _setup(joints, meas, params, L, props)
    px = params.cfg.measurements.pixel_noise_px
    s = np.full((len(cams), 7), px)
    if vj is not None:
        s = measured_scales(refine_variant(joints, prior, valid, meas, params, L, props), cams, meas)
    sig = {None: np.full_like(s, px), "loss": np.full_like(s, px), "relative": px * s / np.median(s),
           "absolute": s}[vj]
    out = np.array(prior, copy=True)
    for t, m in enumerate(meas):
        if valid[t]:
            out[t] = scaled_frame(joints[t], cams, m.uv_px, sig, f_scale * (s if vj else sig), bone, bone_std,
                                  refine.wrist_depth_terms(m, params.primary), prior[t], cov,
                                  np.inf if other_linear else f_scale)
    return out


def fallback_track(joints, prior, valid, meas, params, L, props, tau: float) -> np.ndarray:
    """Today's refinement, with the joints of the frames where it raises the reprojection cost over
    (e)'s by more than ``tau`` (units of s_vj^2, s_vj the robust scale of (e)'s residuals per view and
    joint) taken from the linear-loss refinement. (T, 7, 3) world metres."""
    cams = [params.cameras[v] for v in params.views]
    args = (joints, prior, valid, meas, params, L, props)
    today, lin = refine_variant(*args), refine_variant(*args, loss="linear")
    e = triangulated(args)
    s = measured_scales(e, cams, meas)

    def cost(track):
        proj, _, _ = ViewStack(cams).project(track.reshape(-1, 3))
        proj = proj.reshape(track.shape[0], 7, len(cams), 2).transpose(0, 2, 1, 3)
        return np.sum((proj - _uv(meas)) ** 2, axis=-1) / s[None] ** 2          # (T, V, 7)
    bad = np.nansum(cost(today) - cost(e), axis=1) > tau                      # (T, 7)
    out = today.copy()
    out[bad] = lin[bad]
    both = np.isfinite(out[:, Joint.R_SHOULDER]).all(axis=1) & np.isfinite(out[:, Joint.L_SHOULDER]).all(axis=1)
    out[both, Joint.NECK] = 0.5 * (out[both, Joint.R_SHOULDER] + out[both, Joint.L_SHOULDER])
    return out


def grouped_frame(pb: Problem, f_scale: float) -> np.ndarray:
    """The refinement's problem ``pb`` with soft_l1 applied per joint to the sum of its squared pixel
    residuals over all views (one weight per joint, so the two views' split stays least squares)
    instead of per residual component; finite-difference Jacobian. (7, 3) world metres."""
    group = _reprojection_rows(pb, np.tile(np.arange(7.0), (len(pb.terms.obs), 1)))
    n = int(np.isfinite(group).sum())
    group = group[:n].astype(int)

    def res(theta):
        r = pb.residuals(theta, robust=False)
        s = np.zeros(7)
        np.add.at(s, group, r[:n] ** 2)
        z = s / f_scale ** 2     # soft_l1: rho(z) = 2 (sqrt(1 + z) - 1), carried by scaling the joint's residuals
        k = np.where(s > 0, np.sqrt(2 * (np.sqrt(1 + z) - 1) / np.maximum(z, 1e-300)), 1.0)
        return np.concatenate([r[:n] * k[group], r[n:]])

    if pb.n_th == 0 or not pb.solvable.all():
        return pb.joints(pb.theta0)[0]
    fit = least_squares(res, pb.theta0, jac="2-point", method="trf", max_nfev=SCIPY_NFEV, x_scale=0.05)
    return pb.joints(fit.x)[0]


def _median_mm(est: np.ndarray, ref: np.ndarray) -> float:
    d = 1000.0 * np.linalg.norm(est[:, ARM_JOINTS] - ref[:, ARM_JOINTS], axis=-1)
    return float(np.nanmedian(d))


def main(argv: list[str]) -> None:
    logging.basicConfig(level=logging.ERROR)
    only = argv[argv.index("--only") + 1] if "--only" in argv else None
    data = capture_pairs()
    tri = {k: triangulated(d["args"]) for k, d in data.items()}
    indep = {}
    for k in data:
        others = "+".join(c for c in accuracy.CAMS if c not in k.split("+"))
        indep[k] = tri[others]
    out = {"date": time.strftime("%Y-%m-%d"), "pairs": list(data), "variants": {}}
    for name, kw in VARIANTS.items():
        if only is not None and not any(o in name for o in only.split("|")) and not isinstance(kw, str):
            continue
        t0 = time.perf_counter()
        rows = {}
        for k, d in data.items():
            j, pr = d["args"][0], d["args"][1]
            est = j if kw == "choice" else pr if kw == "smoothed" else refine_variant(*d["args"], **kw)
            rows[k] = (_median_mm(est, d["ref"]) / _median_mm(tri[k], d["ref"]),
                       _median_mm(est, indep[k]) / _median_mm(tri[k], indep[k]))
        four, ind = np.array([r[0] for r in rows.values()]), np.array([r[1] for r in rows.values()])
        out["variants"][name] = {"4cam": [round(float(v), 3) for v in four], "indep": [round(float(v), 3) for v in ind],
                                 "4cam_median": round(float(np.median(four)), 3), "4cam_max": round(float(four.max()), 3),
                                 "indep_median": round(float(np.median(ind)), 3), "indep_max": round(float(ind.max()), 3),
                                 "time_s": round(time.perf_counter() - t0, 1)}
        v = out["variants"][name]
        print(f"{name:46s} 4cam median {v['4cam_median']:.3f} max {v['4cam_max']:.3f} | indep median "
              f"{v['indep_median']:.3f} max {v['indep_max']:.3f}", file=sys.stderr, flush=True)
    print(json.dumps(out))


if __name__ == "__main__":
    from bench_common import exit_on_help
    exit_on_help(__doc__)
    main(sys.argv[1:])
