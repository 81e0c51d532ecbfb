"""Per-frame least-squares refinement of a chosen skeleton (scipy.optimize.least_squares; the offline
pass solves all its frames at once with the same cost: ``tracker.choose.refine_batch``).

The chain solver satisfies noisy equations exactly, which overfits the noise. After the
temporal choice, this step moves the frame's joints to minimise, all in units of their own
1-sigma (so the sum of squares is a negative log-likelihood):

- reprojection error of every joint in every view that sees it: ``(project(P_j) - uv) / sigma_px``,
- bone-length deviation from ``L * m``: ``(|P_a - P_b| - l_ab) / bone_std_m``,
- the wrist and N depth measurements: ``(depth_cam(P_j) - z) / std`` (camera-z depth),
- the distance to the filter's prediction, whitened by its covariance:
  ``C^-1 (P - prior_mean)`` with ``prior_cov = C C^T``.

Parametrisation: the free joints are those with a finite start (``x0``, filled from the
prior where NaN). When both shoulders are free, N is not a parameter but their midpoint (the
paper's model), and the shoulder bones become one shoulder-width bone. Jacobian: analytic for
bones, depths and prior; the projection's 2 x 3 derivative per point by central differences
of ``Camera.project`` (distortion included), all points of a view in one call. Method "trf".
Pure: numpy + scipy; frames world metres, pixels raw.
"""

from __future__ import annotations

import logging
from typing import NamedTuple, Sequence

import numpy as np
from scipy.optimize import least_squares

from tracker.errors import InputError
from tracker.geometry.camera import Camera
from tracker.geometry.skeleton import BONES, Joint

log = logging.getLogger(__name__)

N_J = 7
_H_FD = 1e-6  # metres, central-difference step of the projection derivative
#: (7, 3) metres: the point itself, then +_H_FD and -_H_FD along x, y, z
_FD_STEPS = np.concatenate([np.zeros((1, 3)), _H_FD * np.eye(3), -_H_FD * np.eye(3)])
#: refinement: bounds of a bone length's 1-sigma relative to its length (see :func:`bone_rel_std`)
REFINE_BONE_REL_STD = (0.02, 0.15)
#: refinement: 1-sigma of the smoothed-track prior, in units of the pixel-noise joint std
REFINE_PRIOR_GAIN = 2.0
#: refinement: robust loss of the least squares and its scale in sigma units (a detector's
#: keypoint can be far off: cam_03's right elbow and shoulder on the shared recording sit a median
#: 44 px from the reference's reprojection, against 5-10 px elsewhere)
REFINE_LOSS = ("soft_l1", 3.0)


def bones6(bone_m: np.ndarray) -> np.ndarray:
    """(6,) lengths in ``skeleton.BONES`` order from (6,) as is or (5,) chain bones
    (forearm, upper arm, shoulder width, upper arm, forearm; the width is split at N)."""
    b = np.asarray(bone_m, dtype=np.float64).ravel()
    if b.shape == (6,):
        return b
    if b.shape == (5,):
        return np.array([b[0], b[1], b[2] / 2, b[2] / 2, b[3], b[4]])
    raise InputError(f"bone_m must have 5 (chain) or 6 (skeleton.BONES) lengths, got shape {b.shape}")


def _prior_blocks(prior_cov: np.ndarray) -> np.ndarray:
    """(21, 21) covariance from (21, 21) or per-joint (7, 3, 3)."""
    c = np.asarray(prior_cov, dtype=np.float64)
    if c.shape == (N_J, 3, 3):
        full = np.zeros((21, 21))
        for j in range(N_J):
            full[3 * j:3 * j + 3, 3 * j:3 * j + 3] = c[j]
        return full
    if c.shape == (21, 21):
        return c
    raise InputError(f"prior_cov must be (21, 21) or (7, 3, 3), got {c.shape}")


class _Problem(NamedTuple):
    """The fixed structure of one frame's least squares (built once, read by every residual and
    Jacobian evaluation).

    M : (21, n_th) linear map from the parameters theta (n_th,) to the joints (21,), world metres.
    cameras : the V cameras. uv : (V, 7, 2) raw pixels. obs_by_view : per view the joint indices
    it sees. inv_px : 1 / pixel_std_px, 1/pixels. bones : (a, b, length_m) bone terms.
    bone_std_m : metres. depths : (joint, camera, depth_m, std_m) terms. W : (P, P) whitening
    1/metres of the prior (or None), prior_rows : (P,) its rows of the (21,) joints, mu : (P,) its
    mean, world metres.
    """
    M: np.ndarray
    cameras: Sequence[Camera]
    uv: np.ndarray
    obs_by_view: list
    inv_px: float
    bones: list
    bone_std_m: float
    depths: list
    W: np.ndarray | None
    prior_rows: np.ndarray | None
    mu: np.ndarray | None


def _checked_inputs(x0, cameras, uv_px, pixel_std_px, bone_m, bone_std_m, prior_mean, prior_cov):
    """Validate :func:`refine_frame`'s inputs; returns x0 (7, 3) and uv (V, 7, 2) as float arrays,
    the (6,) ``skeleton.BONES`` lengths in metres and prior_mean (7, 3) world metres (or None).
    Raises InputError as :func:`refine_frame` documents."""
    x0 = np.asarray(x0, dtype=np.float64)
    uv = np.asarray(uv_px, dtype=np.float64)
    V = len(cameras)
    if x0.shape != (N_J, 3):
        raise InputError(f"x0 must have shape (7, 3), got {x0.shape}")
    if uv.shape != (V, N_J, 2):
        raise InputError(f"uv_px must have shape ({V}, 7, 2) for {V} cameras, got {uv.shape}")
    for name, v in (("pixel_std_px", pixel_std_px), ("bone_std_m", bone_std_m)):
        if not (np.isfinite(v) and v > 0):
            raise InputError(f"{name} must be a positive finite number, got {v!r}")
    bl = bones6(bone_m)
    pm = None
    if prior_mean is not None:
        pm = np.asarray(prior_mean, dtype=np.float64)
        if pm.shape != (N_J, 3):
            raise InputError(f"prior_mean must have shape (7, 3), got {pm.shape}")
        if prior_cov is None:
            raise InputError("prior_cov is required with prior_mean")
    return x0, uv, bl, pm


def _start_of(x0: np.ndarray, pm: np.ndarray | None) -> np.ndarray:
    """(7, 3) start, world metres: a copy of x0 with its NaN joints taken from pm (7, 3) where
    that is finite."""
    start = x0.copy()
    if pm is not None:
        fill = ~np.isfinite(start).all(axis=1) & np.isfinite(pm).all(axis=1)
        start[fill] = pm[fill]
    return start


def _theta_map(free: list, avail: np.ndarray, derived_neck: bool) -> tuple[np.ndarray, np.ndarray]:
    """The (21, 3 len(free)) linear map theta -> joints (21,) for the free joints (N the
    shoulders' midpoint when ``derived_neck``), and the (7,) bool joints it places."""
    n_th = 3 * len(free)
    # linear map theta -> joints (21,), for the available joints
    M = np.zeros((3 * N_J, n_th))
    for i, j in enumerate(free):
        M[3 * j:3 * j + 3, 3 * i:3 * i + 3] = np.eye(3)
    placed = avail.copy()
    if derived_neck:
        placed[Joint.NECK] = True
        for s in (Joint.R_SHOULDER, Joint.L_SHOULDER):
            M[3 * Joint.NECK:3 * Joint.NECK + 3] += 0.5 * M[3 * s:3 * s + 3]
    return M, placed


def _bone_terms(bl: np.ndarray, placed: np.ndarray, derived_neck: bool) -> list:
    """(a, b, length_m) for every bone of ``skeleton.BONES`` (lengths bl (6,) metres) whose both
    joints are placed; with ``derived_neck`` the two half shoulder bones become one shoulder width."""
    bones = []
    for (a, b), length in zip(BONES, bl):
        if derived_neck and Joint.NECK in (a, b):
            continue
        if placed[a] and placed[b]:
            bones.append((a, b, length))
    if derived_neck:
        bones.append((Joint.R_SHOULDER, Joint.L_SHOULDER, bl[2] + bl[3]))
    return bones


def _depth_terms(depth_meas: Sequence[tuple], placed: np.ndarray) -> list:
    """(joint, camera, depth_m, std_m) of the usable depth measurements (finite, std > 0) of
    placed joints."""
    depths = []
    for item in depth_meas:
        j, cam, z, sd = item
        if not (np.isfinite(z) and np.isfinite(sd) and sd > 0):
            continue
        if placed[int(j)]:
            depths.append((int(j), cam, float(z), float(sd)))
    return depths


def _prior_whitening(pm: np.ndarray | None, prior_cov, placed: np.ndarray) -> tuple:
    """(W, prior_rows, mu) of the prior term ``W (P[prior_rows] - mu)``: W (P, P) 1/metres the
    inverse Cholesky factor of prior_cov (21, 21) or (7, 3, 3) m^2 on the placed joints with a
    finite pm (7, 3) world metres, prior_rows (P,) their rows of the (21,) joints, mu (P,) metres;
    (None, None, None) without a prior."""
    W, prior_rows, mu = None, None, None
    if pm is not None:
        cov = _prior_blocks(prior_cov)
        pj = [j for j in range(N_J) if placed[j] and np.all(np.isfinite(pm[j]))]
        if pj:
            prior_rows = np.concatenate([np.arange(3 * j, 3 * j + 3) for j in pj])
            C = cov[np.ix_(prior_rows, prior_rows)]
            try:
                Lc = np.linalg.cholesky(C)
            except np.linalg.LinAlgError:
                raise InputError("prior_cov is not positive definite on the refined joints") from None
            W = np.linalg.inv(Lc)          # r = W (P - mu): r^T r = (P - mu)^T C^-1 (P - mu)
            mu = pm.reshape(-1)[prior_rows]
    return W, prior_rows, mu


def _start_kept(start: np.ndarray, derived_neck: bool, placed: np.ndarray) -> np.ndarray:
    """(7, 3) world metres: the start itself as the result (N the shoulders' midpoint when
    derived, NaN where not placed)."""
    out = start.copy()
    if derived_neck:
        out[Joint.NECK] = 0.5 * (out[Joint.R_SHOULDER] + out[Joint.L_SHOULDER])
    out[~placed] = np.nan
    return out


def _joints_of(theta: np.ndarray, M: np.ndarray) -> np.ndarray:
    """(7, 3) joints, world metres, of the parameters theta (n_th,) through M (21, n_th)."""
    return (M @ theta).reshape(N_J, 3)


def _residuals(theta: np.ndarray, pb: _Problem) -> np.ndarray:
    """(n_res,) residuals in sigma units: reprojection (2 per observation), bones, depths, prior."""
    P = _joints_of(theta, pb.M)
    r = []
    for v, js in enumerate(pb.obs_by_view):
        if js:
            r.append(((pb.cameras[v].project(P[js]) - pb.uv[v, js]) * pb.inv_px).ravel())
    for a, b, length in pb.bones:
        r.append(np.array([(np.linalg.norm(P[a] - P[b]) - length) / pb.bone_std_m]))
    for j, cam, z, sd in pb.depths:
        r.append(np.array([(cam.depth(P[j]) - z) / sd]))
    if pb.W is not None:
        r.append(pb.W @ (P.reshape(-1)[pb.prior_rows] - pb.mu))
    return np.concatenate(r)


def _jacobian(theta: np.ndarray, pb: _Problem) -> np.ndarray:
    """(n_res, n_th) Jacobian of :func:`_residuals`, per metre of theta: projection by central
    differences (step ``_H_FD``), the other blocks analytic."""
    P = _joints_of(theta, pb.M)
    M = pb.M
    rows = []
    for v, js in enumerate(pb.obs_by_view):
        if not js:
            continue
        pts = P[js][:, None, :] + _FD_STEPS[None]                      # (n, 7, 3)
        uvp = pb.cameras[v].project(pts)                               # (n, 7, 2)
        dproj = (uvp[:, 1:4] - uvp[:, 4:7]) / (2 * _H_FD)              # (n, 3 coords, 2)
        for k, j in enumerate(js):
            rows.append(dproj[k].T * pb.inv_px @ M[3 * j:3 * j + 3])  # (2, n_th)
    for a, b, _ in pb.bones:
        d = P[a] - P[b]
        u = d / max(np.linalg.norm(d), 1e-12)
        rows.append(((u @ M[3 * a:3 * a + 3]) - (u @ M[3 * b:3 * b + 3]))[None] / pb.bone_std_m)
    for j, cam, _, sd in pb.depths:
        rows.append((cam.R[2] @ M[3 * j:3 * j + 3])[None] / sd)
    if pb.W is not None:
        rows.append(pb.W @ M[pb.prior_rows])
    return np.vstack(rows)


def refine_frame(x0: np.ndarray, cameras: Sequence[Camera], uv_px: np.ndarray, pixel_std_px: float,
                 bone_m: np.ndarray, bone_std_m: float, depth_meas: Sequence[tuple] = (),
                 prior_mean: np.ndarray | None = None, prior_cov: np.ndarray | None = None, *,
                 max_nfev: int = 10, loss: str = "linear", f_scale: float = 3.0) -> np.ndarray:
    """Refine one frame's joints.

    Parameters
    ----------
    x0 : (7, 3) world metres, the chosen candidate; NaN joints are taken from prior_mean (if
        finite there) or stay NaN (not refined).
    cameras : V cameras. uv_px : (V, 7, 2) raw pixels per view (Neck = mean of the shoulders), NaN = unseen.
    pixel_std_px : 1-sigma of a detection, pixels (> 0).
    bone_m : (5,) chain or (6,) ``skeleton.BONES`` bone lengths in metres, i.e. ``L * m``.
    bone_std_m : 1-sigma of a bone length, metres (> 0).
    depth_meas : (joint index, camera, depth_m, std_m) tuples: camera-z depth of a joint (the
        wrists from hand stereo, N from the eyes).
    prior_mean : (7, 3) world metres, the filter's prediction (NaN joints: no prior), or None.
    prior_cov : (21, 21) or per-joint (7, 3, 3) m^2, its covariance; required with prior_mean.
    max_nfev : iteration budget of ``least_squares`` (the start is close: a few suffice).
    loss, f_scale : robust loss of ``least_squares`` (in sigma units), e.g. ``"soft_l1"``
        against outlier detections; ``"linear"`` (default) for Gaussian noise.

    Returns
    -------
    (7, 3) refined joints, world metres (N the shoulders' midpoint when both are refined);
    NaN where the joint could not be placed. Falls back to the start if the problem has
    fewer residuals than unknowns.

    Raises
    ------
    InputError : bad shapes or non-positive standard deviations.
    """
    x0, uv, bl, pm = _checked_inputs(x0, cameras, uv_px, pixel_std_px, bone_m, bone_std_m, prior_mean, prior_cov)
    V = len(cameras)
    start = _start_of(x0, pm)
    avail = np.isfinite(start).all(axis=1)
    derived_neck = bool(avail[Joint.R_SHOULDER] and avail[Joint.L_SHOULDER])
    free = [j for j in range(N_J) if avail[j] and not (derived_neck and j == Joint.NECK)]
    if not free:
        return np.full((N_J, 3), np.nan)
    n_th = 3 * len(free)
    M, placed = _theta_map(free, avail, derived_neck)
    theta0 = start[free].ravel()

    # ---- residual blocks (fixed structure)
    obs = [(v, j) for v in range(V) for j in range(N_J) if placed[j] and np.all(np.isfinite(uv[v, j]))]
    bones = _bone_terms(bl, placed, derived_neck)
    depths = _depth_terms(depth_meas, placed)
    W, prior_rows, mu = _prior_whitening(pm, prior_cov, placed)
    n_res = 2 * len(obs) + len(bones) + len(depths) + (0 if W is None else W.shape[0])
    if n_res < n_th:
        log.debug("refine: %d residuals for %d unknowns, keeping the start", n_res, n_th)
        return _start_kept(start, derived_neck, placed)
    obs_by_view = [[j for (vv, j) in obs if vv == v] for v in range(V)]
    inv_px = 1.0 / pixel_std_px
    pb = _Problem(M, cameras, uv, obs_by_view, inv_px, bones, bone_std_m, depths, W, prior_rows, mu)
    res = least_squares(_residuals, theta0, jac=_jacobian, args=(pb,), method="trf", max_nfev=max_nfev, loss=loss,
                        f_scale=f_scale, x_scale=0.05)
    out = _joints_of(res.x, M)
    out[~placed] = np.nan
    return out


def bone_rel_std(joints: np.ndarray, bounds: tuple[float, float] = REFINE_BONE_REL_STD) -> float:
    """How much the bone lengths of a track vary, relative to their lengths (dimensionless).

    joints : (T, 7, 3) world metres, NaN = not estimated. Per bone of ``skeleton.BONES`` the
    length in every frame over the bone's median length; the pooled 1.4826 * MAD of those ratios
    around 1, clipped to ``bounds``. A 2D detector's keypoints are not a rigid skeleton (on the
    shared real recording the reference bones vary 1.5 to 2.2 cm, 5 to 9 %, frame to frame), while
    a rigid synthetic one keeps them within the noise; the refinement's bone term takes this width.
    """
    rel = []
    for a, b in BONES:
        ln = np.linalg.norm(joints[:, a] - joints[:, b], axis=-1)
        ln = ln[np.isfinite(ln)]
        if ln.size >= 3 and np.median(ln) > 0:
            rel.append(ln / np.median(ln) - 1.0)
    if not rel:
        return float(bounds[1])
    r = np.concatenate(rel)
    return float(np.clip(1.4826 * np.median(np.abs(r - np.median(r))), *bounds))


def wrist_depth_terms(m, primary: Camera) -> list:
    """(joint, camera, depth_m, std_m) of a frame's measured wrists (a ``Measurement``), depth along
    ``primary``'s axis: the depth terms of :func:`refine_frame` (finite, with a positive 1-sigma)."""
    return [(j, primary, float(primary.depth(m.wrists[s])), float(m.wrist_std_m[s]))
            for s, j in enumerate((Joint.R_WRIST, Joint.L_WRIST))
            if np.all(np.isfinite(m.wrists[s])) and np.isfinite(m.wrist_std_m[s]) and m.wrist_std_m[s] > 0]


def neck_depth_term(m, primary: Camera, offset_std_m: float) -> list:
    """[(Joint.NECK, primary, depth_m, std_m)] of a frame's measured N (a ``Measurement``), depth along
    ``primary``'s axis, 1-sigma its stereo one and the N offset's ``offset_std_m`` (metres) combined;
    [] when N is not measured."""
    if not np.all(np.isfinite(m.neck)):
        return []
    sd = float(m.neck_std_m) if np.isfinite(m.neck_std_m) and m.neck_std_m > 0 else 0.0
    return [(Joint.NECK, primary, float(primary.depth(m.neck)), float(np.hypot(sd, offset_std_m)))]
