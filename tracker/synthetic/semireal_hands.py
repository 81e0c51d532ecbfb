"""The hand model's measurement on a semi-real parallel rig (issue 13): what hands mode would measure.

A semi-real recording (``tracker.synthetic.semireal``) has keypoints, no images, so the hand
detector and the patch matcher cannot run on it. This module draws what they would give,
from their measured errors on the rendered narrow-baseline scenes (``benchmarks/hand_depth.py``,
``tracker.synthetic.hand_scene``), for each frame and hand of the rig's primary view:

1. **The hand centre** (the truth): the reference has wrists and elbows, no hand. It is placed on
   the forearm's extension, ``H = W + h (W - E) / |W - E|``, with ``h`` the product's default
   hand length (``choose.hand_segment.DEFAULT_HAND_CM`` = 7.8 cm at L = 1, passed in: the skin
   blob's centroid, about 0.4 of the hand's length from the wrist) times the take's L, here the reference's median forearm over
   the default forearm proportion. An assumption: a straight wrist, one length for the whole take.
2. **Its pixel** in the primary view: the projection of ``H`` plus a drawn centroid error, along
   the forearm's image direction and across it (metres in the hand's plane, scaled by f / Z).
3. **Its depth**: the rig is rectified (both views share R, the baseline along x), so the true
   disparity is ``f b / Z`` (Z the hand centre's depth in the primary view); the measured one
   adds a drawn disparity error, and the depth is ``f b / d``. The truth of the rendered scenes is
   the hand's plane on the measured pixel's ray; here it is taken to be the hand centre's depth.
4. **Its 1-sigma as the product reports it**: the drawn scene's own disparity 1-sigma (the
   matcher's peak curvature and residual) carried to depth by ``Z^2 / (f b)``, with
   ``HandDepthParams.wrist_std_floor_m`` (passed in) in quadrature (``hand_depth.patch_hand`` adds it).

Each (frame, hand) draws one rendered scene (uniformly, seeded) and takes its disparity error,
disparity 1-sigma and centroid error together; draws are independent over frames (the matcher's
error on a moving hand is taken to be uncorrelated in time). A hand is measured where the primary
view's wrist keypoint is seen (the detector is guided by it), the reference wrist and elbow exist,
the hand centre projects into both views and the measured disparity is positive.
World metres, raw pixels (the rig has no distortion).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tracker.errors import InputError
from tracker.geometry.skeleton import Joint, Proportions

#: (wrist, elbow) joints of the right and left side
_SIDES = ((Joint.R_WRIST, Joint.R_ELBOW), (Joint.L_WRIST, Joint.L_ELBOW))


@dataclass(frozen=True, eq=False)
class HandErrors:
    """The patch matcher's measured errors, one row per rendered scene.

    disparity_err_px : (S,) signed disparity error (measured - true, px; > 0 = nearer).
    disparity_std_px : (S,) the matcher's reported disparity 1-sigma, px (> 0).
    along_m, across_m : (S,) the primary centroid's error, metres in the hand's plane, along the
        forearm's image direction (elbow -> wrist) and across it.
    """

    disparity_err_px: np.ndarray
    disparity_std_px: np.ndarray
    along_m: np.ndarray
    across_m: np.ndarray

    def __post_init__(self) -> None:
        arrs = [np.asarray(a, dtype=np.float64) for a in
                (self.disparity_err_px, self.disparity_std_px, self.along_m, self.across_m)]
        if any(a.ndim != 1 for a in arrs) or len({a.size for a in arrs}) != 1 or arrs[0].size == 0:
            raise InputError("HandErrors: the four columns must be 1-D arrays of one length >= 1, got shapes "
                             + ", ".join(str(a.shape) for a in arrs))
        if not all(np.all(np.isfinite(a)) for a in arrs):
            raise InputError("HandErrors: every entry must be a finite number")
        if np.any(arrs[1] <= 0):
            raise InputError("HandErrors.disparity_std_px must be > 0")

    @classmethod
    def from_rows(cls, rows, *, center_along: bool = True) -> HandErrors:
        """From rows (..., disparity_err_px, disparity_std_px, along_mm, across_mm), the last four
        columns used. ``center_along``: subtract the median along-error (the rendered hand's palm
        centre is not its blob's centroid; the hand centre here is the centroid by definition)."""
        a = np.asarray(rows, dtype=np.float64)
        if a.ndim != 2 or a.shape[1] < 4:
            raise InputError(f"HandErrors.from_rows: expected (S, >= 4) rows, got shape {a.shape}")
        along = a[:, -2] / 1000.0
        if center_along:
            along = along - np.median(along)
        return cls(a[:, -4], a[:, -3], along, a[:, -1] / 1000.0)


@dataclass(frozen=True, eq=False)
class SemiRealHands:
    """The drawn hand measurements of a semi-real rig.

    centres : (T, 2, 3) the true hand centres (right, left), world metres. hand_m : their distance
        from the wrist, metres.
    uv_px : (T, 2, 2) the measured primary pixels. depth_m : (T, 2) the measured primary depth;
        depth_std_m : (T, 2) its 1-sigma as the product reports it. points : (T, 2, 3) the
        measured hand centres (world metres: the primary ray through ``uv_px`` at ``depth_m``).
    disparity_err_px : (T, 2) the drawn disparity errors. All NaN where the hand is not measured.
    """

    centres: np.ndarray
    hand_m: float
    uv_px: np.ndarray
    depth_m: np.ndarray
    depth_std_m: np.ndarray
    points: np.ndarray
    disparity_err_px: np.ndarray

    def wrists_override(self, t: int, primary, wrist_px: np.ndarray, *, segment: bool
                        ) -> tuple[np.ndarray, np.ndarray]:
        """Frame ``t``'s hands as ``measure_frame``'s ``wrists_override`` / ``wrist_std_override``.

        ``segment`` (the hand segment): the hand centres themselves; otherwise the hands' depth on
        the primary wrist keypoints' rays (``wrist_px`` (2, 2) raw px, NaN = unseen), as
        ``tracker.run.stages.measure_images`` places them. Returns ((2, 3) world m, (2,) m), NaN = none.
        """
        if segment:
            return self.points[t].copy(), self.depth_std_m[t].copy()
        w = primary.point_at_depth(np.asarray(wrist_px, dtype=np.float64), self.depth_m[t])
        ok = np.all(np.isfinite(w), axis=1)
        return np.where(ok[:, None], w, np.nan), np.where(ok, self.depth_std_m[t], np.nan)


def hand_length_m(joints: np.ndarray, hand_cm: float) -> float:
    """The hand length (wrist -> hand centre) for a reference take, metres.

    joints : (T, 7, 3) reference joints. hand_cm : the length at L = 1, cm. Returns ``hand_cm``
    times the take's L, L = the median forearm length over both sides and frames divided by the
    default forearm proportion.
    """
    fa = [np.linalg.norm(joints[:, w] - joints[:, e], axis=-1) for w, e in _SIDES]
    fa = np.concatenate(fa)
    fa = fa[np.isfinite(fa)]
    if fa.size == 0:
        raise InputError("hand_length_m: the reference has no frame with a wrist and its elbow")
    L = float(np.median(fa)) / (Proportions().forearm_cm / 100.0)
    return hand_cm / 100.0 * L


def hand_centres(joints: np.ndarray, hand_m: float) -> np.ndarray:
    """(T, 7, 3) reference joints -> (T, 2, 3) right/left hand centres ``hand_m`` beyond the wrist
    along the forearm (world metres; NaN where the wrist or elbow is missing)."""
    out = np.full(joints.shape[:1] + (2, 3), np.nan)
    for s, (w, e) in enumerate(_SIDES):
        d = joints[:, w] - joints[:, e]
        with np.errstate(invalid="ignore", divide="ignore"):
            out[:, s] = joints[:, w] + hand_m * d / np.linalg.norm(d, axis=-1, keepdims=True)
    return out


def draw_hands(cameras, joints: np.ndarray, wrist_px: np.ndarray, baseline_m: float, errors: HandErrors, *,
               hand_cm: float, std_floor_m: float, seed: int = 0) -> SemiRealHands:
    """Draw hands mode's measurement of the hand centres for a rectified parallel pair.

    Parameters
    ----------
    cameras : (primary, stereo) of a level parallel rig (``semireal.rig_cameras`` of a rig that
        is not wide): the same R, the stereo view ``baseline_m`` to the primary's right.
    joints : (T, 7, 3) reference joints, world metres.
    wrist_px : (T, 2, 2) the primary view's right/left wrist keypoints (raw px, NaN = unseen).
    errors : the matcher's measured errors (:class:`HandErrors`). seed : the draws'.
    hand_cm : the hand length at L = 1, cm (:func:`hand_length_m`; the product's ``DEFAULT_HAND_CM``).
    std_floor_m : metres added in quadrature to the depth 1-sigma (the product's
        ``HandDepthParams.wrist_std_floor_m``).
    """
    P, S = cameras
    if not (np.allclose(P.R, S.R, atol=1e-9) and np.allclose(P.K, S.K)):
        raise InputError("draw_hands needs a rectified parallel pair (the same R and K in both views)")
    b = float(np.linalg.norm(S.center - P.center))
    if not np.isclose(b, baseline_m, rtol=1e-6) or baseline_m <= 0:
        raise InputError(f"draw_hands: the views are {b:.4f} m apart, not the baseline {baseline_m!r} m")
    joints = np.asarray(joints, dtype=np.float64)
    T = joints.shape[0]
    wrist_px = np.asarray(wrist_px, dtype=np.float64)
    if wrist_px.shape != (T, 2, 2):
        raise InputError(f"draw_hands: wrist_px must be ({T}, 2, 2), got {wrist_px.shape}")
    h = hand_length_m(joints, hand_cm)
    H = hand_centres(joints, h)                                 # (T, 2, 3)
    f = float(P.K[0, 0])
    rng = np.random.default_rng([int(seed), 13])
    k = rng.integers(0, errors.disparity_err_px.size, size=(T, 2))
    e_d = errors.disparity_err_px[k]
    s_d = errors.disparity_std_px[k]
    Z = P.depth(H)
    uv0 = P.project(H)
    # the forearm's image direction at the hand and its normal: the centroid error's axes
    ax = uv0 - P.project(joints[:, [Joint.R_ELBOW, Joint.L_ELBOW]])
    with np.errstate(invalid="ignore", divide="ignore"):
        ax = ax / np.linalg.norm(ax, axis=-1, keepdims=True)
        perp = np.stack([-ax[..., 1], ax[..., 0]], axis=-1)
        uv = uv0 + (errors.along_m[k][..., None] * ax + errors.across_m[k][..., None] * perp) * (f / Z)[..., None]
        d = f * b / Z + e_d
        z_m = f * b / d
        std = np.hypot(z_m ** 2 / (f * b) * s_d, std_floor_m)
    w, hgt = P.size_wh
    uv1 = S.project(H)
    with np.errstate(invalid="ignore"):
        inside = [(u[..., 0] >= -0.5) & (u[..., 0] <= w - 0.5) & (u[..., 1] >= -0.5) & (u[..., 1] <= hgt - 0.5)
                  for u in (uv, uv1)]
        ok = (np.all(np.isfinite(H), axis=-1) & np.all(np.isfinite(wrist_px), axis=-1) & (Z > 0) & (d > 0)
              & inside[0] & inside[1] & np.all(np.isfinite(uv), axis=-1))
    z_m = np.where(ok, z_m, np.nan)
    uv = np.where(ok[..., None], uv, np.nan)
    pts = P.point_at_depth(uv, z_m)
    return SemiRealHands(centres=H, hand_m=h, uv_px=uv, depth_m=z_m, depth_std_m=np.where(ok, std, np.nan),
                         points=pts, disparity_err_px=np.where(ok, e_d, np.nan))
