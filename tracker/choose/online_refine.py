"""The online filter's measurement update with real uncertainties and learned bones.

Without it the online tracker reports the chosen candidate as it is and updates its Kalman filter
with an isotropic noise; on a narrow rig that candidate is tens of centimetres off along its depth
and millimetres across it. :class:`OnlineUpdate` gives the update two causal steps:

1. the candidate enters the filter with each joint's own (3, 3) covariance from the views' geometry
   (:func:`joint_covariances`: the information ``J^T J / sigma_px^2`` of every view that places the
   joint, plus ``u u^T / sigma_d^2`` along the primary ray ``u`` for a joint placed on it at a
   measured or chain depth);
2. the posterior is moved onto this person's bone lengths as far as its covariance allows
   (:func:`project_bones`), the lengths learned from the frames seen so far (:class:`BoneLengths`:
   per bone the larger of an upper quantile of its length across the primary ray, which noise along
   the depth cannot lengthen, and a lower quartile of its 3D length, for a bone pointing at the camera).

The tracker reports the result (its filter state is the unconstrained posterior). It uses the
current frame and the past only. Pure: numpy; world metres, raw pixels.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import partial
from types import SimpleNamespace
from typing import Sequence

import numpy as np

from tracker.choose.bone_gn_kernel import bone_gn
from tracker.geometry.camera import Camera, ViewStack
from tracker.geometry.skeleton import BONES, Joint

N_J = 7
#: keypoint 1-sigma (px) of the online update's covariances; chosen on the 12 semi-real rigs
#: (benchmarks/README.md "Online tracker")
ONLINE_PIXEL_STD_PX = 5.0
#: 1-sigma of a learned bone length relative to the mean bone (chosen there too)
ONLINE_BONE_REL_STD = 0.08
#: Gauss-Newton steps of :func:`project_bones`
GN_STEPS = 4
#: quantile of the lateral lengths taken as the bone's length (0.9: within about 10 % of the
#: reference on the semi-real rigs' first 30 frames, benchmarks/README.md "Online tracker")
LATERAL_QUANTILE = 90.0
#: quantile of the 3D lengths (the lower bound's companion, see the module docstring)
LENGTH_QUANTILE = 25.0
#: fewer lateral lengths than this: no estimate
MIN_SAMPLES = 10
#: past this many frames the quantiles are recomputed every REFRESH_FRAMES frames (for speed)
REFRESH_AFTER = 100
REFRESH_FRAMES = 10
_IA = np.array([b[0] for b in BONES])   # each bone's first and second joint
_IB = np.array([b[1] for b in BONES])
_RW, _LW, _NECK = int(Joint.R_WRIST), int(Joint.L_WRIST), int(Joint.NECK)


# ============================================================================ measurement noise
def _ray_depth_infos(joints: np.ndarray, center: np.ndarray, var_m2: np.ndarray) -> np.ndarray:
    """(n, 3, 3) 1/m^2: information ``u u^T / var_m2`` along each unit ray from ``center`` to
    ``joints`` (n, 3) world metres; var_m2 (n,) the depth variances."""
    u = joints - center
    # each ray's length as np.linalg.norm of one vector takes it (a BLAS dot: its own summation order)
    norm = np.array([max(math.sqrt(v.dot(v)), 1e-9) for v in u])
    u = u / norm[:, None]
    return (u[:, :, None] * u[:, None, :]) / var_m2[:, None, None]


def joint_covariances(joints: np.ndarray, meas, cameras: Sequence[Camera], view_index: Sequence[int],
                      primary: int, pixel_std_px: float, chain_std_m: float, fallback_std_m: float,
                      views: ViewStack | None = None) -> np.ndarray:
    """(7, 3, 3) covariance of each joint of a chosen candidate, world m^2.

    Parameters
    ----------
    joints : (7, 3) world metres, the candidate (NaN = not estimated: identity * fallback_std_m^2).
    meas : the frame's ``Measurement``: ``uv_px`` (V_all, 7, 2) raw pixels, ``fixed`` (7, 3) the
        triangulated joints (all-views), ``wrist_std_m`` (2,) and ``neck_std_m`` the depth 1-sigmas.
    cameras : the views that may place a triangulated joint; view_index : their rows of ``uv_px``;
        primary : the position of the primary camera in ``cameras``.
    pixel_std_px : 1-sigma of a keypoint, pixels. chain_std_m : depth 1-sigma of a chain joint
        along the primary ray, metres. fallback_std_m : isotropic 1-sigma of a joint no view pins.
    views : ``ViewStack(cameras)`` built once by a caller that calls every frame (else built here).

    A joint with a finite ``meas.fixed`` takes every view of ``cameras`` that sees it (the
    triangulation); any other joint takes the primary view across its ray and a depth 1-sigma along
    it: the wrist's stereo ``wrist_std_m``, N's ``neck_std_m`` (when measured), else ``chain_std_m``.
    """
    x = np.asarray(joints, dtype=np.float64)
    out = np.tile(np.eye(3) * fallback_std_m ** 2, (N_J, 1, 1))
    ok = np.isfinite(x).all(axis=1)
    if not ok.any():
        return out
    uv = np.asarray(meas.uv_px, dtype=np.float64)[list(view_index)]         # (V, 7, 2)
    stack = views if views is not None else ViewStack(cameras)
    _, _, J = stack.project(np.where(ok[:, None], x, 0.0), jacobian=True)  # (7, V, 2, 3)
    seen = np.isfinite(uv).all(axis=-1).T                                     # (7, V)
    JtJ = np.einsum("jvai,jvak->jvik", J, J) / pixel_std_px ** 2             # (7, V, 3, 3)
    fixed = np.isfinite(np.asarray(meas.fixed, float)).all(axis=1).tolist()
    center = cameras[primary].center
    idx = np.flatnonzero(ok)
    idx_l = idx.tolist()
    # fixed joints: the information of every view that sees them, summed view after view (as a
    # sum over the seen views alone: adding an unseen view's 0 changes no value)
    info = np.where(seen[idx, :, None, None], JtJ[idx], 0.0).sum(axis=1)    # (n, 3, 3)
    chain = [n for n, j in enumerate(idx_l) if not fixed[j]]
    if chain:
        # chain joints: the primary view across the ray, a depth 1-sigma along it; per-joint scalars
        # as Python values (an IntEnum or numpy scalar look-up costs more than the arithmetic)
        cj = idx[chain]
        seen_p = seen[cj, primary]
        inf_c = np.where(seen_p[:, None, None], JtJ[cj, primary], np.eye(3) / fallback_std_m ** 2)
        sd_w = [float(v) for v in meas.wrist_std_m]
        sd_n = float(meas.neck_std_m)
        var = []
        for j in cj.tolist():
            sd = chain_std_m
            if j == _RW and math.isfinite(sd_w[0]):
                sd = sd_w[0]
            elif j == _LW and math.isfinite(sd_w[1]):
                sd = sd_w[1]
            elif j == _NECK and math.isfinite(sd_n):
                sd = sd_n
            var.append(max(sd, 1e-6) ** 2)
        info[chain] = inf_c + _ray_depth_infos(x[cj], center, np.array(var))
    info += np.eye(3) * 1e-12
    try:
        out[idx] = np.linalg.inv(info)        # one batched call; a singular one: joint by joint
    except np.linalg.LinAlgError:
        for n, j in enumerate(idx):
            try:
                out[j] = np.linalg.inv(info[n])
            except np.linalg.LinAlgError:
                pass
    return out


# ============================================================================ learned bones
def lateral_lengths(joints: np.ndarray, center: np.ndarray) -> np.ndarray:
    """(6,) metres: each ``skeleton.BONES`` bone of joints (7, 3) world metres projected across the
    ray from ``center`` (3,) (the primary camera) through its midpoint; NaN where a joint is NaN."""
    x = np.asarray(joints, dtype=np.float64)
    a = x[_IA]
    b = x[_IB]
    d = a - b
    u = 0.5 * (a + b) - np.asarray(center, dtype=np.float64)
    u = u / np.maximum(np.linalg.norm(u, axis=-1, keepdims=True), 1e-9)
    return np.linalg.norm(d - np.sum(d * u, axis=-1, keepdims=True) * u, axis=-1)


def nan_percentile_columns(a: np.ndarray, q: float) -> np.ndarray:
    """(k,) the q-th percentile (0..100) of each column of ``a`` (n, k) over its finite values, NaN
    for a column without one: ``np.nanpercentile(a, q, axis=0)`` (its "linear" method, the same
    bits) with one sort for all columns instead of a Python call per column (0.5 ms instead of 4)."""
    s = np.sort(a, axis=0)                                   # NaN sorts last
    cnt = np.sum(np.isfinite(a), axis=0)
    v = (cnt - 1) * (q / 100.0)                              # numpy's virtual index
    lo = np.floor(v)
    t = v - lo
    top = np.maximum(cnt - 1, 0)
    lo = np.clip(lo, 0, top).astype(np.intp)
    hi = np.minimum(lo + 1, top)
    k = np.arange(a.shape[1])
    a_lo, a_hi = s[lo, k], s[hi, k]
    diff = a_hi - a_lo
    out = np.where(t >= 0.5, a_hi - diff * (1.0 - t), a_lo + diff * t)   # numpy's _lerp
    out[cnt == 0] = np.nan
    return out


class BoneLengths:
    """Running estimate of the six ``skeleton.BONES`` lengths from the frames seen so far.

    ``add(joints)`` takes one frame's joints (7, 3) world metres; ``lengths()`` is (6,) metres, per
    bone the larger of the :data:`LATERAL_QUANTILE` percentile of its lateral lengths and the
    :data:`LENGTH_QUANTILE` percentile of its 3D lengths (NaN with fewer than :data:`MIN_SAMPLES`). The buffer keeps the last ``max_frames`` frames (memory stays flat); past
    :data:`REFRESH_AFTER` frames the estimate is recomputed every :data:`REFRESH_FRAMES` frames.
    """

    def __init__(self, center: np.ndarray, max_frames: int = 3000, quantile: float = LATERAL_QUANTILE):
        self.center = np.asarray(center, dtype=np.float64)
        self.quantile = float(quantile)
        self._buf = np.full((max_frames, 2, len(BONES)), np.nan)   # lateral, 3D
        self._n = 0
        self._cache: np.ndarray | None = None
        self._cache_n = 0

    def add(self, joints: np.ndarray) -> None:
        x = np.asarray(joints, dtype=np.float64)
        ln = lateral_lengths(x, self.center)
        if np.isfinite(ln).any():
            self._buf[self._n % len(self._buf), 0] = ln
            self._buf[self._n % len(self._buf), 1] = np.linalg.norm(x[_IA] - x[_IB], axis=-1)
            self._n += 1

    def lengths(self) -> np.ndarray:
        n = self._n
        if self._cache is None or (n != self._cache_n and (n < REFRESH_AFTER or n - self._cache_n >= REFRESH_FRAMES)):
            buf = self._buf[:min(self._n, len(self._buf))]
            out = np.full(len(BONES), np.nan)
            ok = np.sum(np.isfinite(buf[:, 0]), axis=0) >= MIN_SAMPLES
            if ok.any():
                lat = nan_percentile_columns(buf[:, 0][:, ok], self.quantile)
                full = nan_percentile_columns(buf[:, 1][:, ok], LENGTH_QUANTILE)
                out[ok] = np.maximum(lat, full)
            self._cache, self._cache_n = out, n
        return self._cache


# ============================================================================ the update
def _nanmean(b: np.ndarray) -> float:
    """``float(np.nanmean(b))`` of a 1-D array with a finite value, the same bits (numpy's sum of the
    values with NaN as 0, over their count) without its overheads."""
    nan = np.isnan(b)
    return float(np.where(nan, 0.0, b).sum() / (b.size - int(nan.sum())))


def bone_problem(x0: np.ndarray, cov: np.ndarray, bones6: np.ndarray):
    """:func:`project_bones`' problem: (free joint indices, mu (3 F,) metres, the inverse covariance
    (3 F, 3 F) regularised, bone ends ia, ib at F-positions, lengths lb metres), or None where nothing
    is to be moved (no bone with both joints estimated, or a singular covariance)."""
    ok = np.isfinite(x0).all(axis=1)
    b = np.asarray(bones6, dtype=np.float64)
    use = ok[_IA] & ok[_IB] & np.isfinite(b)
    if not use.any():
        return None
    free = np.flatnonzero(ok)
    pos = -np.ones(N_J, int)
    pos[free] = np.arange(free.size)
    rows = (3 * free[:, None] + np.arange(3)).ravel()
    C = np.asarray(cov, dtype=np.float64)
    C = np.array(C) if free.size == N_J else C[np.ix_(rows, rows)]
    try:
        Ci = np.linalg.inv(C + np.eye(rows.size) * 1e-12 * max(np.trace(C), 1e-12))
    except np.linalg.LinAlgError:
        return None
    return free, x0[free].ravel(), Ci, pos[_IA[use]], pos[_IB[use]], b[use]


def project_bones(joints: np.ndarray, cov: np.ndarray, bones6: np.ndarray, bone_std_m: float) -> np.ndarray:
    """An estimate moved onto bone lengths, as far as its covariance allows.

    Parameters
    ----------
    joints : (7, 3) world metres, the filter's posterior (NaN = not estimated).
    cov : (21, 21) m^2, its covariance (joint-major).
    bones6 : (6,) ``skeleton.BONES`` lengths, metres (a NaN bone has no term).
    bone_std_m : 1-sigma of a bone length, metres (> 0).

    Returns
    -------
    (7, 3) world metres: ``argmin_P (P - joints)^T cov^-1 (P - joints) + sum_b ((|P_a - P_b| - l_b) /
    bone_std_m)^2`` over the estimated joints, by ``GN_STEPS`` Gauss-Newton steps from ``joints``, each
    halved until the cost does not rise
    (NaN exactly where ``joints`` is NaN; unchanged when no bone has both joints, or when ``cov`` is
    not positive semi-definite). The steps run in ``bone_gn_kernel`` (Cholesky); its plain-numpy
    reference (LU) is ``tests/oracles.py``, the two agree to rounding.
    """
    x0 = np.asarray(joints, dtype=np.float64)
    pb = bone_problem(x0, cov, bones6)
    if pb is None:
        return x0.copy()
    free, mu, Ci, ia, ib, lb = pb
    th, ok_k = bone_gn(mu, Ci, ia, ib, lb, 1.0 / bone_std_m, GN_STEPS)
    if not ok_k:
        # a Cholesky pivot not positive: the covariance is not positive semi-definite, so the cost has
        # no minimum to move to; the estimate stays as it is, as with a singular covariance
        return x0.copy()
    out = x0.copy()
    out[free] = th.reshape(-1, 3)
    return out


@dataclass(eq=False)
class OnlineUpdate:
    """The online measurement update of one run (see the module docstring).

    cameras : the views that may place a triangulated joint (every view read); primary : the
    primary camera's position in ``cameras``. chain_std_m : depth 1-sigma of a chain joint along the
    primary ray (the filter's ``meas_std_m``). pixel_std_px, bone_rel_std : see the module constants.
    bones : the running bone lengths (fed by :meth:`observe` with each chosen candidate).
    """

    cameras: tuple[Camera, ...]
    primary: int
    chain_std_m: float
    pixel_std_px: float = ONLINE_PIXEL_STD_PX
    bone_rel_std: float = ONLINE_BONE_REL_STD
    bones: BoneLengths = field(default=None)  # type: ignore[assignment]

    def __post_init__(self) -> None:
        if self.bones is None:
            self.bones = BoneLengths(self.cameras[self.primary].center)

    def noise(self, joints: np.ndarray, meas) -> np.ndarray:
        """(7, 3, 3) m^2: the covariance of each joint of a chosen candidate (7, 3) of frame ``meas``."""
        views = self.__dict__.get("_views")
        if views is None:   # the cameras stacked once, for every frame's Jacobians
            views = self.__dict__["_views"] = ViewStack(self.cameras)
        return joint_covariances(joints, meas, self.cameras, range(len(self.cameras)), self.primary,
                                 self.pixel_std_px, self.chain_std_m, self.chain_std_m, views=views)

    def constrain(self, joints: np.ndarray, cov: np.ndarray) -> np.ndarray:
        """(7, 3) world metres: the posterior (7, 3) with covariance (21, 21) on the learned bones."""
        b = self.bones.lengths()
        if not np.isfinite(b).any():
            return np.asarray(joints, dtype=np.float64).copy()
        return project_bones(joints, cov, b, self.bone_rel_std * _nanmean(b))

    def observe(self, joints: np.ndarray) -> None:
        """Feed one frame's chosen candidate (7, 3) world metres to the bone lengths."""
        self.bones.add(joints)

    def bound(self, meas) -> SimpleNamespace:
        """This update bound to one frame's measurement (``OnlineTracker.step``'s ``update``):
        ``noise(joints)`` and ``constrain(joints, cov)``."""
        return SimpleNamespace(noise=partial(self.noise, meas=meas), constrain=self.constrain)


def make_update(cameras: dict[str, Camera], views: Sequence[str], primary: str, chain_std_m: float) -> OnlineUpdate:
    """The online update of a run: every view read may place a triangulated joint."""
    return OnlineUpdate(tuple(cameras[v] for v in views), list(views).index(primary), float(chain_std_m))
