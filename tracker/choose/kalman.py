"""The Kalman filter of the temporal stage: settings, state layout, filter building, candidate scoring.

One frame alone cannot say which branch is the pose; every decision that links frames
(:mod:`tracker.choose.online`, :mod:`tracker.choose.viterbi`, :mod:`tracker.choose.smoothing`)
uses the settings, the state layout and the costs owned here.
Pure: numpy + filterpy, no IO, no rerun, no cv2.

State layout (written once, used everywhere in the temporal stage)
-------------------------------------------------------------------
The 7 joints in ``skeleton.JOINT_NAMES`` order, flattened joint-major: coordinate ``c`` of
joint ``j`` is ``p[3 j + c]`` (world metres). The motion model is constant velocity: the
state is ``x = [p (21), v (21), L]`` (dim 43). ``L`` (body scale, height / 180 cm) is a
constant: one person's size, with a tiny random-walk process noise. The measurement space
is ``z = [p (21), L]`` (22); a candidate that leaves joints NaN measures only its finite
rows (H has rows only for the estimated joints).

Noise models (per coordinate, ``dt = 1 / fps``)
-----------------------------------------------
- Process noise, discrete white-noise acceleration of std ``accel_std_m_s2``:
  ``Q = sigma_a^2 [[dt^4/4, dt^3/2], [dt^3/2, dt^2]]`` (``Q_discrete_white_noise(dim=2)``).
- L: ``Q_L = L_drift_std^2 dt`` (L_drift_std per sqrt(second)).
- Measurement noise of a candidate joint: a pixel error ``sigma_px`` at depth ``Z`` with
  focal ``f`` moves a point by ``sigma_px Z / f`` across the ray; the chain propagates it
  along the chain and into depth, hence ``sigma_m = chain_gain * sigma_px * Z / f`` (isotropic).
  The candidate's L is measured with std ``L_std``.

Costs
-----
``score_candidates`` returns, per candidate k (lower is better), the negative log-likelihood
of the candidate under the prediction plus the single-frame evidence:
``d2_k + log det(2 pi S_k) + (residual_k / residual_std_m)^2 + reproj_weight (reproj_k /
pixel_noise_px)^2 + implausible_cost [not plausible]``, with ``S_k = H P H^T + R`` built from
the prior (never filterpy's ``log_likelihood_of``, which reuses the S of the last update).
The gate keeps candidates whose squared Mahalanobis distance ``d2_k`` is below the
chi-square quantile ``chi2.ppf(gate_chi2, m_k)`` for ``m_k`` measured dimensions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from filterpy.common import Q_discrete_white_noise
from filterpy.kalman import KalmanFilter
from scipy.stats import chi2

from tracker.errors import ConfigError
from tracker.types import FrameCandidates

N_J = 7
N_P = 3 * N_J   # 21 position coordinates
N_Z = N_P + 1   # measurement space: positions + L


# ============================================================================ parameters
@dataclass(frozen=True)
class TrackingParams:
    """Settings of the temporal stage (one recording).

    fps : frames per second (dt = 1 / fps).
    pixel_noise_px, focal_px, depth_m : detection noise (1-sigma, pixels), focal length (px) and
        typical subject depth (m); with ``chain_gain`` they give the measurement noise in metres.
    accel_std_m_s2 : process noise (joint acceleration std).
    gate_chi2 : gate probability in (0, 1): threshold ``chi2.ppf(gate_chi2, m)`` on d2.
    max_gap_frames : longest run of coasting frames before the track is dropped and re-initialised.
    startup_frames : minimum number of frames a bank of hypotheses runs before the tracker
        locks on the lowest cumulative cost; it keeps running (up to ``startup_max_frames``)
        while the best leads the next distinct hypothesis by less than ``lock_margin``
        (a log-likelihood ratio: 20 = e^10 : 1).
    chain_gain : inflation from the lateral pixel error to the chain's 3D error.
    L_std : 1-sigma of a candidate's L. L_drift_std : random walk of L per sqrt(s).
    residual_std_m : scale of the closing residual in the cost.
    reproj_weight : weight of the reprojection term. implausible_cost : added when not plausible.
    init_velocity_std_m_s : velocity prior of a new track.
    max_hypotheses : size of the start-up bank. coast_cost : start-up cost of a frame a
        hypothesis has to coast through (no candidate in its gate).
    velocity_std_m_s : offline only, first-order cost of the first step of a segment.
    """

    fps: float
    pixel_noise_px: float = 2.0
    focal_px: float = 1000.0
    depth_m: float = 3.0
    accel_std_m_s2: float = 8.0
    gate_chi2: float = 0.9999
    max_gap_frames: int = 15
    startup_frames: int = 5
    startup_max_frames: int = 30
    lock_margin: float = 20.0
    chain_gain: float = 3.0
    L_std: float = 0.02
    L_drift_std: float = 1e-3
    residual_std_m: float = 0.01
    reproj_weight: float = 1.0
    implausible_cost: float = 9.0
    init_velocity_std_m_s: float = 1.0
    max_hypotheses: int = 16
    coast_cost: float = 30.0
    velocity_std_m_s: float = 2.0

    def __post_init__(self) -> None:
        pos = ("fps", "pixel_noise_px", "focal_px", "depth_m", "accel_std_m_s2", "chain_gain",
               "L_std", "residual_std_m", "init_velocity_std_m_s", "velocity_std_m_s")
        for name in pos:
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise ConfigError(f"must be a positive finite number, got {v!r}", field=f"tracking.{name}")
        for name in ("L_drift_std", "reproj_weight", "implausible_cost", "coast_cost", "lock_margin"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise ConfigError(f"must be a finite number >= 0, got {v!r}", field=f"tracking.{name}")
        if not (0.0 < self.gate_chi2 < 1.0):
            raise ConfigError(f"gate probability must lie in (0, 1), got {self.gate_chi2!r}",
                              field="tracking.gate_chi2")
        for name in ("max_gap_frames", "startup_frames", "startup_max_frames", "max_hypotheses"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < (0 if name == "max_gap_frames" else 1):
                raise ConfigError(f"must be a positive integer, got {v!r}", field=f"tracking.{name}")
        if self.startup_max_frames < self.startup_frames:
            raise ConfigError(f"must be >= startup_frames ({self.startup_frames}), got {self.startup_max_frames}",
                              field="tracking.startup_max_frames")

    @property
    def dt_s(self) -> float:
        return 1.0 / self.fps

    @property
    def meas_std_m(self) -> float:
        """1-sigma of a candidate joint in metres: ``chain_gain * pixel_noise_px * depth_m / focal_px``."""
        return self.chain_gain * self.pixel_noise_px * self.depth_m / self.focal_px

    def gate(self, dof: np.ndarray | int) -> np.ndarray:
        """Chi-square gate threshold on d2 for ``dof`` measured dimensions."""
        dof = np.maximum(np.asarray(dof, dtype=int), 1)
        table = _gate_table(self.gate_chi2, int(dof.max()) if dof.size else 1)
        return table[dof]


@lru_cache(maxsize=64)
def _gate_table(prob: float, max_dof: int) -> np.ndarray:
    """chi2.ppf(prob, k) for k = 0..max_dof (index 0 unused); scipy's ppf costs ~0.1 ms a call."""
    table = chi2.ppf(prob, np.maximum(np.arange(max_dof + 1), 1))
    table.setflags(write=False)
    return table


# ============================================================================ filter building
def state_dim(with_L: bool = True) -> int:
    """43 (42 without L): positions, velocities and L."""
    return 2 * N_P + (1 if with_L else 0)


def _F_Q(params: TrackingParams, with_L: bool) -> tuple[np.ndarray, np.ndarray]:
    """Transition F and process noise Q over one frame, in the module's state layout."""
    dt = params.dt_s
    q = Q_discrete_white_noise(dim=2, dt=dt, var=params.accel_std_m_s2 ** 2, block_size=N_P, order_by_dim=False)
    F = np.kron(np.array([[1.0, dt], [0.0, 1.0]]), np.eye(N_P))   # [p, v] blocks of 21
    if not with_L:
        return F, q
    n = F.shape[0] + 1
    F2, Q2 = np.eye(n), np.zeros((n, n))
    F2[:-1, :-1], Q2[:-1, :-1] = F, q
    Q2[-1, -1] = params.L_drift_std ** 2 * dt
    return F2, Q2


def _H_full(dim_x: int, with_L: bool) -> np.ndarray:
    """(22, dim_x) (or (21, dim_x) without L): picks [p, L] out of the state."""
    H = np.zeros((N_Z if with_L else N_P, dim_x))
    H[np.arange(N_P), np.arange(N_P)] = 1.0
    if with_L:
        H[N_P, dim_x - 1] = 1.0
    return H


def make_filter(params: TrackingParams, joints0: np.ndarray, L0: float = np.nan,
                L0_var: float | None = None, with_L: bool = True) -> KalmanFilter:
    """A filterpy KalmanFilter initialised on one skeleton.

    joints0 : (7, 3) world metres; NaN joints start at 0 with a huge (10 m)^2 variance.
    L0 : initial L (NaN -> 1.0 with a (0.2)^2 variance); L0_var overrides its variance.
    The state ``kf.x`` is 1-D (dim_x,), ``kf.P`` (dim_x, dim_x); update it only with
    :func:`kf_update`, which keeps those shapes (the filterpy 2.0 H-argument bug).
    """
    dim_x = state_dim(with_L)
    kf = KalmanFilter(dim_x=dim_x, dim_z=N_Z if with_L else N_P)
    kf.F, kf.Q = _F_Q(params, with_L)
    kf.H = _H_full(dim_x, with_L)
    kf.R = np.eye(kf.dim_z) * params.meas_std_m ** 2
    if with_L:
        kf.R[-1, -1] = params.L_std ** 2
    p = np.asarray(joints0, dtype=np.float64).reshape(N_P)
    seen = np.isfinite(p)
    x = np.zeros(dim_x)
    x[:N_P] = np.where(seen, p, 0.0)
    var = np.zeros(dim_x)
    var[:N_P] = np.where(seen, params.meas_std_m ** 2, 100.0)
    var[N_P:2 * N_P] = params.init_velocity_std_m_s ** 2
    if with_L:
        if np.isfinite(L0):
            x[-1], var[-1] = L0, params.L_std ** 2
        else:
            x[-1], var[-1] = 1.0, 0.2 ** 2
        if L0_var is not None:
            var[-1] = L0_var
    kf.x = x
    kf.P = np.diag(var)
    return kf


def kf_update(kf: KalmanFilter, z: np.ndarray, rows: np.ndarray, R_full: np.ndarray | None = None) -> None:
    """Partial update on the measurement rows ``rows`` (indices into [p (21), L]).

    z : (m,) values of those rows. Builds H (m, dim_x) and R (m, m) from the filter's full
    ``kf.H`` and ``R_full`` (22, 22) (None: ``kf.R``) and passes z shaped like ``kf.x`` (1-D here): filterpy 2.0 does not
    reshape z when H is given, and a column z against a 1-D x would broadcast to (m, m).
    """
    rows = np.asarray(rows, dtype=int)
    if rows.size == 0:
        kf.update(None)
        return
    H = kf.H[rows]
    R = (kf.R if R_full is None else R_full)[np.ix_(rows, rows)]
    zz = np.asarray(z, dtype=np.float64).reshape(-1) if kf.x.ndim == 1 else np.asarray(z).reshape(-1, 1)
    kf.update(zz, R=R, H=H)


# ============================================================================ scoring
def _cand_z(cands: FrameCandidates) -> np.ndarray:
    """(K, 22) [joints flattened, L] of every candidate; NaN = not estimated."""
    K = len(cands)
    z = np.full((K, N_Z), np.nan)
    if K:
        z[:, :N_P] = np.asarray(cands.joints, dtype=np.float64).reshape(K, N_P)
        z[:, N_P] = np.asarray(cands.L, dtype=np.float64)
    return z


def nan_to_zero(a) -> np.ndarray:
    """``np.nan_to_num(a, nan=0.0)`` as float64 (NaN -> 0, +-inf -> the largest finite), without its
    overheads when every value is finite (then ``a`` itself, not a copy)."""
    a = np.asarray(a, dtype=np.float64)
    return a if np.isfinite(a).all() else np.nan_to_num(a, nan=0.0)


def unary_costs(cands: FrameCandidates, params: TrackingParams) -> np.ndarray:
    """(K,) single-frame evidence: residual, reprojection and plausibility terms (NaN terms count 0)."""
    res = nan_to_zero(cands.residual)
    rep = nan_to_zero(cands.reproj_px)
    implaus = ~np.asarray(cands.plausible, dtype=bool)
    return ((res / params.residual_std_m) ** 2 + params.reproj_weight * (rep / params.pixel_noise_px) ** 2
            + params.implausible_cost * implaus)


def _mahalanobis_terms(pred_mean: np.ndarray, pred_cov: np.ndarray, z: np.ndarray,
                       R_diag: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """d2 (K,), log det(2 pi S) (K,), dof (K,) of the candidates z (K, M) against the prediction.

    Candidates that share a pattern of finite rows are solved together.
    """
    K = z.shape[0]
    d2, logdet, dof = np.full(K, np.inf), np.zeros(K), np.zeros(K, int)
    finite = np.isfinite(z) & np.isfinite(pred_mean)[None, :]
    keys: dict[bytes, list[int]] = {}
    for k in range(K):
        keys.setdefault(finite[k].tobytes(), []).append(k)
    for key, ks in keys.items():
        rows = np.flatnonzero(finite[ks[0]])
        if rows.size == 0:
            d2[ks], dof[ks] = 0.0, 0
            continue
        if rows.size == pred_mean.size:   # every row: the same values without the fancy-index copies
            S = pred_cov + np.diag(R_diag)
            y = (z if len(ks) == K else z[ks]) - pred_mean
        else:
            S = pred_cov[np.ix_(rows, rows)] + np.diag(R_diag[rows])
            y = z[np.ix_(ks, rows)] - pred_mean[rows]
        try:
            c = np.linalg.cholesky(S)
        except np.linalg.LinAlgError:
            c = np.linalg.cholesky(S + np.eye(rows.size) * 1e-12 * np.trace(S))
        w = np.linalg.solve(c, y.T)  # (m, n) whitened residuals
        d2[ks] = np.sum(w * w, axis=0)
        logdet[ks] = 2.0 * np.sum(np.log(np.diag(c))) + rows.size * math.log(2.0 * math.pi)
        dof[ks] = rows.size
    return d2, logdet, dof


def _R_diag(params: TrackingParams) -> np.ndarray:
    r = np.full(N_Z, params.meas_std_m ** 2)
    r[-1] = params.L_std ** 2
    return r


def score_candidates(kf: KalmanFilter, cands: FrameCandidates, params: TrackingParams
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every candidate of a frame against the filter's prediction (``H x``, ``H P H^T``; predict done).

    Returns cost (K,) ``d2 + log det(2 pi S) + unary`` (see the module docstring; lower is better,
    ``+inf`` for a candidate with no joint in common with the prediction), d2 (K,) and dof (K,) the
    measured dimensions (gating is separate: ``TrackingParams.gate``).
    """
    H = kf.H
    d2, logdet, dof = _mahalanobis_terms(H @ kf.x.reshape(-1), H @ kf.P @ H.T, _cand_z(cands), _R_diag(params))
    return np.where(dof > 0, d2 + logdet + unary_costs(cands, params), np.inf), d2, dof
