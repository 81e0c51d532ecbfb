"""Rendered narrow-baseline hand scenes: disparity and depth error of the patch matcher and of centroid triangulation.

Helper of ``benchmarks/hand_depth.py`` (``--scenes``): each scene is
``tracker.synthetic.hand_scene.render_hand_scene`` (skin texture, clutter with skin-coloured
objects, motion blur, sensor noise, JPEG, gain and white balance differing between the views).
The hand is detected in both views (``detect_hand``, guided by the true wrist and elbow with
3 px of keypoint noise), then
- centroid: the two blob centroids' rectified disparity; depth by ``stereo_depths`` (reprojection
  minimum) at the primary centroid;
- patch: ``hand_patch_depth`` with the primary blob's mask, searched around the centroids'
  disparity (``hand_depth.measure_hands``' "patch" method, as the pipeline runs it).
Truth: where the primary ray through the measured pixel meets the hand's plane; its disparity
in the rectified pair and its depth along the primary axis.
"""

from __future__ import annotations

import numpy as np

from tracker.measure.detectors import HandDetection, detect_hand
from tracker.measure.hand_depth import HandDepthParams, patch_hand
from tracker.measure.hand_stereo import raw_to_rectified, rectified_to_raw, rectify_pair
from tracker.measure.stereo import stereo_depths
from tracker.synthetic.hand_scene import HandSceneSpec, render_hand_scene


def _true_disparity(pair, scene, uv_rect_p: np.ndarray) -> tuple[float, float]:
    """(signed rectified disparity px, primary depth m) of the hand's plane at a rectified primary pixel."""
    raw = rectified_to_raw(pair, 0, uv_rect_p)
    X = scene.hand_point(raw)
    rs = raw_to_rectified(pair, 1, scene.cameras[1].project(X))
    return float(rs[pair.axis] - uv_rect_p[pair.axis] - pair.offset_px), float(scene.cameras[0].depth(X))


def measure_scene(spec: HandSceneSpec, seed: int, params: HandDepthParams = HandDepthParams(method="patch"),
                  kp_noise_px: float = 3.0) -> dict:
    """One scene: the centroid's and the patch's disparity and depth errors (NaN = no measurement)."""
    scene = render_hand_scene(spec, seed)
    rng = np.random.default_rng(10_000 + seed)
    pair = rectify_pair(*scene.cameras)
    dets = []
    for v, cam in enumerate(scene.cameras):
        w = cam.project(scene.wrist) + rng.normal(0, kp_noise_px, 2)
        e = cam.project(scene.elbow) + rng.normal(0, kp_noise_px, 2)
        dets.append(detect_hand(scene.images[v], w, e))
    hp, hs = dets
    c0, c1 = (cam.center for cam in scene.cameras)
    a, b = c0 - scene.hand_centre, c1 - scene.hand_centre
    vergence = float(np.degrees(np.arccos(a @ b / np.linalg.norm(a) / np.linalg.norm(b))))
    out = {"seed": seed, "vergence_deg": vergence, "baseline_m": spec.baseline_m, "distance_m": spec.distance_m,
           "centroid_err_px": np.nan, "centroid_depth_err_mm": np.nan, "patch_err_px": np.nan,
           "patch_depth_err_mm": np.nan, "patch_std_px": np.nan, "patch_reason": "not-detected",
           "found": bool(hp.found and hs.found)}
    if not hp.found:
        return out
    # the primary centroid's 2D error against the palm centre, metres in the hand's plane: along the
    # forearm's image direction (elbow -> wrist) and across it (benchmarks/semireal_hands.py draws it)
    cam0 = scene.cameras[0]
    z_h = float(cam0.depth(scene.hand_centre))
    err = (hp.centroid_px - cam0.project(scene.hand_centre)) * z_h / float(cam0.K[0, 0])
    ax = cam0.project(scene.wrist) - cam0.project(scene.elbow)
    ax = ax / np.linalg.norm(ax)
    out["centroid_2d_along_m"], out["centroid_2d_across_m"] = float(err @ ax), float(err @ [-ax[1], ax[0]])
    out["hand_depth_m"] = z_h
    if hs.found:
        cp, cs = raw_to_rectified(pair, 0, hp.centroid_px), raw_to_rectified(pair, 1, hs.centroid_px)
        d_true, _ = _true_disparity(pair, scene, cp)
        out["centroid_err_px"] = float(cs[pair.axis] - cp[pair.axis] - pair.offset_px) - d_true
        m = stereo_depths(scene.cameras[0], scene.cameras[1], hp.centroid_px[None], hs.centroid_px[None],
                          pixel_std_px=1.0)[0]
        z_true = float(scene.cameras[0].depth(scene.hand_point(hp.centroid_px)))
        out["centroid_depth_err_mm"] = 1000 * (m.depth_m - z_true) if m.valid else np.nan
    meas, reason, hsr = patch_hand(pair, *scene.images, hp, hs if hs.found else HandDetection.none(),
                              hp.centroid_px, params)
    out["patch_reason"] = reason
    if meas is not None:
        ci = hsr.centre_rect
        d_true, z_true = _true_disparity(pair, scene, ci)
        d_meas = pair.shift_px * 1.0 / _rect_depth(pair, ci, meas.depth_m)
        out["patch_err_px"] = abs(d_meas) * np.sign(d_true) - d_true
        out["patch_depth_err_mm"] = 1000 * (meas.depth_m - z_true)
        out["patch_std_px"] = hsr.disparity_std_px
    return out


def _rect_depth(pair, ci: np.ndarray, depth_primary: float) -> float:
    """Rectified-frame depth of the point at primary depth ``depth_primary`` on the ray of rectified pixel ci."""
    Pk = pair.P[0][:, :3]
    ray = np.array([(ci[0] - Pk[0, 2]) / Pk[0, 0], (ci[1] - Pk[1, 2]) / Pk[1, 1], 1.0])
    z_cam = (ray @ pair.R_rect[0])[2]  # primary-camera z of the rectified ray at rectified depth 1
    return depth_primary / z_cam
