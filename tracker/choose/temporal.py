"""Choosing among chain-solver branches over time: Kalman tracking, Viterbi, RTS smoothing.

One frame alone cannot say which branch is the pose. This module owns every decision that
links frames: the online tracker (predict, score, gate, choose, update, coast, re-initialise,
with a small bank of hypotheses at start-up), the offline global choice (Viterbi over the
candidates of the whole sequence) and the Rauch-Tung-Striebel smoother of the chosen track.
Pure: numpy + filterpy, no IO, no rerun, no cv2.

State layout (written once, used everywhere here)
-------------------------------------------------
The 7 joints in ``skeleton.JOINT_NAMES`` order, flattened joint-major: coordinate ``c`` of
joint ``j`` is ``p[3 j + c]`` (world metres). With ``model="cv"`` (constant velocity) the
state is ``x = [p (21), v (21), L]`` (dim 43); with ``model="ca"`` (constant acceleration)
``x = [p (21), v (21), a (21), L]`` (dim 64). ``L`` (body scale, height / 180 cm) is a
constant: one person's size, with a tiny random-walk process noise. The measurement space
is ``z = [p (21), L]`` (22); a candidate that leaves joints NaN measures only its finite
rows (H has rows only for the estimated joints).

Noise models (per coordinate, ``dt = 1 / fps``)
-----------------------------------------------
- CV process noise, discrete white-noise acceleration of std ``accel_std_m_s2``:
  ``Q = sigma_a^2 [[dt^4/4, dt^3/2], [dt^3/2, dt^2]]`` (``Q_discrete_white_noise(dim=2)``).
- CA process noise, white acceleration increments of std ``jerk_std_m_s3 * dt`` per step:
  ``Q = (sigma_j dt)^2 [[dt^4/4, dt^3/2, dt^2/2], [dt^3/2, dt^2, dt], [dt^2/2, dt, 1]]``.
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

import logging
import math
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Sequence

import numpy as np
from filterpy.common import Q_discrete_white_noise
from filterpy.kalman import KalmanFilter
from scipy.stats import chi2

from tracker.errors import ConfigError, InputError
from tracker.types import Choice, FrameCandidates

log = logging.getLogger(__name__)

N_J = 7
N_P = 3 * N_J   # 21 position coordinates
N_Z = N_P + 1   # measurement space: positions + L
MODELS = ("cv", "ca")


# ============================================================================ parameters
@dataclass(frozen=True)
class TrackingParams:
    """Settings of the temporal stage (one recording).

    fps : frames per second (dt = 1 / fps).
    pixel_noise_px, focal_px, depth_m : detection noise (1-sigma, pixels), focal length (px) and
        typical subject depth (m); with ``chain_gain`` they give the measurement noise in metres.
    accel_std_m_s2 : CV process noise (joint acceleration std). jerk_std_m_s3 : CA process noise.
    gate_chi2 : gate probability in (0, 1): threshold ``chi2.ppf(gate_chi2, m)`` on d2.
    max_gap_frames : longest run of coasting frames before the track is dropped and re-initialised.
    startup_frames : minimum number of frames a bank of hypotheses runs before the tracker
        locks on the lowest cumulative cost; it keeps running (up to ``startup_max_frames``)
        while the best leads the next distinct hypothesis by less than ``lock_margin``
        (a log-likelihood ratio: 20 = e^10 : 1).
    model : ``"cv"`` or ``"ca"`` (see tests/test_temporal.py::test_cv_vs_ca for the choice).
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
    model: str = "cv"
    jerk_std_m_s3: float = 400.0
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
        pos = ("fps", "pixel_noise_px", "focal_px", "depth_m", "accel_std_m_s2", "jerk_std_m_s3", "chain_gain",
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
        if self.model not in MODELS:
            raise ConfigError(f"must be one of {MODELS}, got {self.model!r}", field="tracking.model")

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
def _n_derivs(model: str) -> int:
    return 2 if model == "cv" else 3


def state_dim(params: TrackingParams, with_L: bool = True) -> int:
    """43 for CV, 64 for CA (one less without L)."""
    return N_P * _n_derivs(params.model) + (1 if with_L else 0)


def _F_Q(params: TrackingParams, with_L: bool, n_steps: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Transition F and process noise Q over ``n_steps`` frames, in the module's state layout."""
    dt = params.dt_s * n_steps
    nd = _n_derivs(params.model)
    if nd == 2:
        f1 = np.array([[1.0, dt], [0.0, 1.0]])
        q = Q_discrete_white_noise(dim=2, dt=dt, var=params.accel_std_m_s2 ** 2, block_size=N_P, order_by_dim=False)
    else:
        f1 = np.array([[1.0, dt, 0.5 * dt * dt], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
        q = Q_discrete_white_noise(dim=3, dt=dt, var=(params.jerk_std_m_s3 * dt) ** 2, block_size=N_P,
                                   order_by_dim=False)
    F = np.kron(f1, np.eye(N_P))   # [p, v(, a)] blocks of 21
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
    dim_x = state_dim(params, with_L)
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
    if _n_derivs(params.model) == 3:
        var[2 * N_P:3 * N_P] = (params.init_velocity_std_m_s * params.fps / 4.0) ** 2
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


def kf_update(kf: KalmanFilter, z: np.ndarray, rows: np.ndarray) -> None:
    """Partial update on the measurement rows ``rows`` (indices into [p (21), L]).

    z : (m,) values of those rows. Builds H (m, dim_x) and R (m, m) from the filter's full
    ``kf.H`` / ``kf.R`` and passes z shaped like ``kf.x`` (1-D here): filterpy 2.0 does not
    reshape z when H is given, and a column z against a 1-D x would broadcast to (m, m).
    """
    rows = np.asarray(rows, dtype=int)
    if rows.size == 0:
        kf.update(None)
        return
    H = kf.H[rows]
    R = kf.R[np.ix_(rows, rows)]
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


def unary_costs(cands: FrameCandidates, params: TrackingParams) -> np.ndarray:
    """(K,) single-frame evidence: residual, reprojection and plausibility terms (NaN terms count 0)."""
    res = np.nan_to_num(np.asarray(cands.residual, dtype=np.float64), nan=0.0)
    rep = np.nan_to_num(np.asarray(cands.reproj_px, dtype=np.float64), nan=0.0)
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


def score_candidates(pred_mean: np.ndarray, pred_cov: np.ndarray, cands: FrameCandidates,
                     params: TrackingParams) -> np.ndarray:
    """Cost (K,) of every candidate of a frame against a prediction; lower is better.

    Parameters
    ----------
    pred_mean : (22,) predicted [joints (7 x 3 flattened joint-major, world metres), L].
    pred_cov : (22, 22) its covariance ``H P H^T`` (the measurement noise R is added here).
    cands : the frame's candidates.

    Returns
    -------
    (K,) ``d2 + log det(2 pi S) + unary``; see the module docstring. Candidates with no
    joint in common with the prediction get ``+inf``. Gating is separate (``gate_candidates``).
    """
    pm = np.asarray(pred_mean, dtype=np.float64)
    pc = np.asarray(pred_cov, dtype=np.float64)
    if pm.shape != (N_Z,) or pc.shape != (N_Z, N_Z):
        raise InputError(f"pred_mean must be (22,) and pred_cov (22, 22), got {pm.shape} and {pc.shape}")
    d2, logdet, dof = _mahalanobis_terms(pm, pc, _cand_z(cands), _R_diag(params))
    cost = d2 + logdet + unary_costs(cands, params)
    return np.where(dof > 0, cost, np.inf)


def gate_candidates(pred_mean: np.ndarray, pred_cov: np.ndarray, cands: FrameCandidates,
                    params: TrackingParams) -> tuple[np.ndarray, np.ndarray]:
    """(d2 (K,), inside (K,) bool): squared Mahalanobis distances and the chi-square gate."""
    d2, _, dof = _mahalanobis_terms(np.asarray(pred_mean, float), np.asarray(pred_cov, float), _cand_z(cands),
                                    _R_diag(params))
    return d2, (dof > 0) & (d2 <= params.gate(dof))


def _prior(kf: KalmanFilter) -> tuple[np.ndarray, np.ndarray]:
    H = kf.H
    return H @ kf.x.reshape(-1), H @ kf.P @ H.T


# ============================================================================ online tracker
@dataclass(eq=False)
class _Hypothesis:
    kf: KalmanFilter
    cost: float
    coast: int = 0
    n_frames: int = 1
    last_index: int = -1
    last_joints: np.ndarray = field(default_factory=lambda: np.full((N_J, 3), np.nan))
    last_d2: float = np.nan


def _dedupe(z: np.ndarray, order: np.ndarray, tol_m: float, limit: int) -> list[int]:
    """Indices (taken in ``order``) of candidates that differ from every kept one by more than
    tol_m on some joint (or in which joints they estimate); at most ``limit``."""
    keep: list[int] = []
    for k in order:
        pk = z[k, :N_P].reshape(N_J, 3)
        dup = False
        for j in keep:
            pj = z[j, :N_P].reshape(N_J, 3)
            if not np.array_equal(np.isnan(pk[:, 0]), np.isnan(pj[:, 0])):
                continue
            diff = np.linalg.norm(pk - pj, axis=1)
            if np.all(np.isnan(diff)) or np.nanmax(diff) < tol_m:
                dup = True
                break
        if not dup:
            keep.append(int(k))
        if len(keep) >= limit:
            break
    return keep


class OnlineTracker:
    """Frame-by-frame choice among candidates with a Kalman filter (see the module docstring).

    Life cycle: the first frame with candidates starts a bank of hypotheses (one filter per
    distinct candidate, up to ``max_hypotheses``); each hypothesis follows its own best gated
    candidate and accumulates cost (negative log-likelihood); hypotheses that converge are
    merged; after at least ``startup_frames`` frames, once the lowest cumulative cost leads the
    next distinct hypothesis by ``lock_margin`` (or after ``startup_max_frames``), it wins and
    the tracker locks. Locked, each ``step`` predicts, scores every candidate, gates,
    updates on the cheapest gated one, or coasts on the prediction (flag ``"coast"``). After
    more than ``max_gap_frames`` coasting frames the track is dropped (flag ``"lost"``, joints
    NaN) and the next frame with candidates re-initialises a bank (flag ``"reinit"``); the
    body scale L carries over as a prior (one person).
    """

    def __init__(self, params: TrackingParams):
        self.params = params
        self._bank: list[_Hypothesis] | None = None
        self._kf: KalmanFilter | None = None
        self._coast = 0
        self._had_track = False
        self._L_prior: tuple[float, float] | None = None
        self._pred: tuple[np.ndarray, np.ndarray] | None = None
        self._extra: np.ndarray | None = None

    # ------------------------------------------------------------------ state
    @property
    def locked(self) -> bool:
        """True once the start-up bank has decided."""
        return self._kf is not None

    def _active_filter(self) -> KalmanFilter | None:
        if self._kf is not None:
            return self._kf
        if self._bank:
            return min(self._bank, key=lambda h: h.cost).kf
        return None

    def prediction(self) -> tuple[np.ndarray, np.ndarray] | None:
        """Prior of the last step: joints mean (7, 3) metres and covariance (21, 21) m^2, or None."""
        if self._pred is None:
            return None
        m, c = self._pred
        return m[:N_P].reshape(N_J, 3).copy(), c[:N_P, :N_P].copy()

    def posterior(self) -> tuple[np.ndarray, np.ndarray, float, float] | None:
        """Joints (7, 3), their covariance (21, 21), L and its variance after the last step, or None."""
        kf = self._active_filter()
        if kf is None:
            return None
        x = kf.x.reshape(-1)
        return x[:N_P].reshape(N_J, 3).copy(), kf.P[:N_P, :N_P].copy(), float(x[-1]), float(kf.P[-1, -1])

    # ------------------------------------------------------------------ steps
    def _start_bank(self, cands: FrameCandidates) -> Choice:
        p = self.params
        z = _cand_z(cands)
        u = unary_costs(cands, p)
        if self._extra is not None:
            u = u + np.nan_to_num(self._extra, nan=0.0)
        order = np.argsort(u, kind="stable")
        keep = _dedupe(z, order, tol_m=0.5 * p.meas_std_m, limit=p.max_hypotheses)
        self._bank = []
        for k in keep:
            L0, L0_var = float(z[k, -1]), None
            if self._L_prior is not None:
                # fuse the previous track's L (same person) with this candidate's
                Lp, vp = self._L_prior
                vc = p.L_std ** 2
                if np.isfinite(L0):
                    L0, L0_var = (Lp * vc + L0 * vp) / (vp + vc), vp * vc / (vp + vc)
                else:
                    L0, L0_var = Lp, vp
                L0_var = max(L0_var, 1e-8)
            kf = make_filter(p, z[k, :N_P].reshape(N_J, 3), L0, L0_var)
            cost0 = float(u[k])
            if self._L_prior is not None and np.isfinite(z[k, -1]):
                cost0 += (z[k, -1] - self._L_prior[0]) ** 2 / (self._L_prior[1] + p.L_std ** 2)
            self._bank.append(_Hypothesis(kf, cost0, last_index=int(k),
                                          last_joints=np.asarray(cands.joints[k], float).copy()))
        self._pred = None
        flags = ("reinit",) if self._had_track else ()
        self._had_track = True
        return self._bank_choice(flags + ("startup",))

    def _bank_choice(self, flags: tuple[str, ...]) -> Choice:
        best = min(self._bank, key=lambda h: h.cost)
        L = float(best.kf.x.reshape(-1)[-1])
        if best.coast:
            joints = best.kf.x.reshape(-1)[:N_P].reshape(N_J, 3).copy()
            return Choice(-1, joints, L, np.nan, flags + ("coast",))
        return Choice(best.last_index, best.last_joints.copy(), L, best.last_d2, flags)

    def _select(self, kf: KalmanFilter, cands: FrameCandidates) -> tuple[int, float, float]:
        """Predict has been done. Returns (index or -1, d2, cost) of the cheapest gated candidate."""
        if len(cands) == 0:
            return -1, np.nan, np.inf
        pm, pc = _prior(kf)
        d2, logdet, dof = _mahalanobis_terms(pm, pc, _cand_z(cands), _R_diag(self.params))
        cost = d2 + logdet + unary_costs(cands, self.params)
        if self._extra is not None:
            cost = cost + np.nan_to_num(self._extra, nan=0.0)
        inside = (dof > 0) & (d2 <= self.params.gate(dof))
        if not inside.any():
            return -1, np.nan, np.inf
        cost = np.where(inside, cost, np.inf)
        k = int(np.argmin(cost))
        return k, float(d2[k]), float(cost[k])

    def _update(self, kf: KalmanFilter, cands: FrameCandidates, k: int) -> None:
        z = _cand_z(cands)[k]
        rows = np.flatnonzero(np.isfinite(z))
        kf_update(kf, z[rows], rows)

    def start_from(self, seq: Sequence[FrameCandidates], index: Sequence[int], L_ref: float | None = None,
                   L_var: float | None = None) -> list[Choice]:
        """Lock on a track chosen over a warm-up (e.g. by :func:`choose_offline` on the first frames).

        Runs the filter through the chosen candidates ``seq[t].joints[index[t]]`` (index -1: a
        predict-only frame) and leaves the tracker locked on it, as if it had chosen them itself.
        L_ref / L_var : the warm-up's body scale and its variance (default: the first chosen
        candidate's L with variance ``L_std^2``). Returns one Choice per warm-up frame.
        """
        p = self.params
        out: list[Choice] = []
        kf = None
        for cands, k in zip(seq, index):
            k = int(k)
            if kf is None:
                if k < 0:
                    out.append(Choice(-1, np.full((N_J, 3), np.nan), np.nan, np.nan, ("no-candidate",)))
                    continue
                L0 = float(cands.L[k]) if L_ref is None or not np.isfinite(L_ref) else float(L_ref)
                kf = make_filter(p, np.asarray(cands.joints[k], float), L0, L_var)
                self._had_track = True
                out.append(Choice(k, np.asarray(cands.joints[k], float).copy(), L0, np.nan, ("warm-up",)))
                continue
            kf.predict()
            if k < 0:
                kf.update(None)
                out.append(Choice(-1, kf.x.reshape(-1)[:N_P].reshape(N_J, 3).copy(), float(kf.x.reshape(-1)[-1]),
                                  np.nan, ("warm-up", "coast")))
                continue
            self._update(kf, cands, k)
            out.append(Choice(k, np.asarray(cands.joints[k], float).copy(), float(kf.x.reshape(-1)[-1]), np.nan,
                              ("warm-up",)))
        self._kf, self._bank, self._coast, self._pred = kf, None, 0, None
        if kf is not None and L_var is not None:
            kf.P[-1, -1] = min(kf.P[-1, -1], L_var)
        return out

    def step(self, cands: FrameCandidates, extra_unary: np.ndarray | None = None) -> Choice:
        """Process one frame: predict, score, gate, choose, update (or coast and flag).

        extra_unary : optional (K,) costs added to each candidate's (e.g. :func:`neck_depth_costs`
        of this frame); NaN counts 0.
        """
        self._extra = None if extra_unary is None else np.asarray(extra_unary, dtype=np.float64)
        try:
            return self._step(cands)
        finally:
            self._extra = None

    def _step(self, cands: FrameCandidates) -> Choice:
        p = self.params
        if self._kf is None and not self._bank:
            if len(cands) == 0:
                return Choice(-1, np.full((N_J, 3), np.nan), np.nan, np.nan, ("no-candidate",))
            return self._start_bank(cands)

        if self._bank is not None:   # start-up: every hypothesis follows its own best candidate
            survivors = []
            for h in self._bank:
                h.kf.predict()
                k, d2, cost = self._select(h.kf, cands)
                if k < 0:
                    h.kf.update(None)
                    h.coast += 1
                    h.cost += p.coast_cost
                    h.last_index, h.last_d2 = -1, np.nan
                else:
                    self._update(h.kf, cands, k)
                    h.coast = 0
                    h.cost += cost
                    h.last_index, h.last_d2 = k, d2
                    h.last_joints = np.asarray(cands.joints[k], float).copy()
                h.n_frames += 1
                if h.coast <= p.max_gap_frames:
                    survivors.append(h)
            if not survivors:
                return self._drop(cands)
            self._bank = self._merge(survivors)
            best = self._bank[0]
            margin = self._bank[1].cost - best.cost if len(self._bank) > 1 else np.inf
            self._pred = None
            if best.n_frames >= p.startup_max_frames or (best.n_frames >= p.startup_frames
                                                          and margin >= p.lock_margin):
                log.debug("locked after %d frames on a hypothesis of cost %.1f (margin %.1f, bank of %d)",
                          best.n_frames, best.cost, margin, len(self._bank))
                choice = self._bank_choice(())
                self._kf, self._bank = best.kf, None
                self._coast = best.coast
                return choice
            flags = ("startup",) + (("no-candidate",) if len(cands) == 0 else ())
            return self._bank_choice(flags)

        kf = self._kf
        kf.predict()
        self._pred = _prior(kf)
        k, d2, _ = self._select(kf, cands)
        L = float(kf.x.reshape(-1)[-1])
        if k < 0:
            kf.update(None)
            self._coast += 1
            if self._coast > p.max_gap_frames:
                return self._drop(cands)
            flags = ("coast",) + (("no-candidate",) if len(cands) == 0 else ())
            return Choice(-1, kf.x.reshape(-1)[:N_P].reshape(N_J, 3).copy(), L, np.nan, flags)
        self._update(kf, cands, k)
        self._coast = 0
        return Choice(k, np.asarray(cands.joints[k], float).copy(), float(kf.x.reshape(-1)[-1]), d2, ())

    def _merge(self, bank: list[_Hypothesis]) -> list[_Hypothesis]:
        """Sort by cost; drop hypotheses whose joints and L are within the noise of a cheaper one."""
        bank = sorted(bank, key=lambda h: h.cost)
        tol = 2.0 * self.params.meas_std_m
        keep: list[_Hypothesis] = []
        for h in bank:
            xh = h.kf.x.reshape(-1)
            dup = False
            for g in keep:
                xg = g.kf.x.reshape(-1)
                d = np.linalg.norm((xh[:N_P] - xg[:N_P]).reshape(N_J, 3), axis=1)
                if d.max() < tol and abs(xh[-1] - xg[-1]) < 2.0 * self.params.L_std:
                    dup = True
                    break
            if not dup:
                keep.append(h)
        return keep

    def _drop(self, cands: FrameCandidates) -> Choice:
        kf = self._active_filter()
        if kf is not None:
            x = kf.x.reshape(-1)
            self._L_prior = (float(x[-1]), float(kf.P[-1, -1]) + self.params.L_std ** 2)
        self._kf, self._bank, self._coast, self._pred = None, None, 0, None
        log.info("track lost after %d coasting frames", self.params.max_gap_frames)
        flags = ("coast", "lost") + (("no-candidate",) if len(cands) == 0 else ())
        return Choice(-1, np.full((N_J, 3), np.nan), np.nan, np.nan, flags)


def track_online(seq: Sequence[FrameCandidates], params: TrackingParams) -> list[Choice]:
    """Run an :class:`OnlineTracker` over a sequence; one Choice per frame."""
    tr = OnlineTracker(params)
    return [tr.step(c) for c in seq]


# ============================================================================ offline Viterbi
def _first_order(xi: np.ndarray, xj: np.ndarray, gap_s: float, params: TrackingParams) -> np.ndarray:
    """(Ki, Kj) |x_j - x_i|^2 / (2 sigma_m^2 + (v_std gap)^2) summed over coordinates finite in both."""
    d = xj[None, :, :] - xi[:, None, :]
    var = 2.0 * params.meas_std_m ** 2 + (params.velocity_std_m_s * gap_s) ** 2
    return np.nansum(d * d, axis=2) / var


def _L_cost(Li: np.ndarray, Lj: np.ndarray, gap_s: float, params: TrackingParams) -> np.ndarray:
    var = 2.0 * params.L_std ** 2 + params.L_drift_std ** 2 * gap_s
    d = Lj[None, :] - Li[:, None]
    return np.where(np.isfinite(d), d * d / var, 0.0)


def estimate_L_modes(seq: Sequence[FrameCandidates], params: TrackingParams, n_modes: int = 4, *,
                     return_density: bool = False) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """Body scales most candidates of the sequence agree on, best first (empty if no L).

    The true branch closes the chain at the same L in every frame while wrong branches close
    it at an L that wanders with the pose, so the person's L is a peak of the distribution of
    the L of all candidates (a Gaussian kernel density of bandwidth ``L_std``; plausible
    candidates weigh 1, others 0.2). Wrong branches lingering near one L can make a peak too,
    so up to ``n_modes`` local maxima are returned (highest density first), dimensionless.
    With ``return_density`` also their densities (same order, weighted candidate counts).
    """
    Ls, ws = [], []
    for c in seq:
        if len(c):
            Ls.append(np.asarray(c.L, dtype=np.float64))
            ws.append(np.where(np.asarray(c.plausible, bool), 1.0, 0.2))
    empty = (np.zeros(0), np.zeros(0)) if return_density else np.zeros(0)
    if not Ls:
        return empty
    L, w = np.concatenate(Ls), np.concatenate(ws)
    ok = np.isfinite(L)
    if not ok.any():
        return empty
    L, w = L[ok], w[ok]
    h = params.L_std
    grid = np.arange(L.min() - 3 * h, L.max() + 3 * h, h / 10.0)
    dens = np.zeros(grid.size)
    for i in range(0, L.size, 4096):   # chunks keep the (grid, n) kernel matrix small
        dens += np.exp(-0.5 * ((grid[:, None] - L[None, i:i + 4096]) / h) ** 2) @ w[i:i + 4096]
    d = np.r_[-np.inf, dens, -np.inf]
    peaks = np.flatnonzero((d[1:-1] >= d[:-2]) & (d[1:-1] > d[2:]))
    peaks = peaks[np.argsort(-dens[peaks], kind="stable")][:n_modes]
    if return_density:
        return grid[peaks], dens[peaks]
    return grid[peaks]


def smallest_supported_L(seq: Sequence[FrameCandidates], params: TrackingParams, *, support: float = 0.3,
                         n_modes: int = 6) -> float:
    """The smallest body scale among the L modes whose density is at least ``support`` times the
    highest one (NaN if no candidate has an L).

    Why the smallest: the true branch closes near the person's L in every frame, while longer
    bones admit extra closures of wrong branches, which cluster at larger L (with noisy 2D
    detections such a cluster can be denser and smoother than the true one: on the shared
    real recording the densest mode, L = 0.935, is a wrong track, the true one is at 0.83).
    """
    modes, dens = estimate_L_modes(seq, params, n_modes, return_density=True)
    if modes.size == 0:
        return float("nan")
    keep = modes[dens >= support * dens.max()]
    return float(keep.min())


def estimate_L_mode(seq: Sequence[FrameCandidates], params: TrackingParams) -> float:
    """The highest peak of :func:`estimate_L_modes` (NaN if no candidate has an L)."""
    modes = estimate_L_modes(seq, params, 1)
    return float(modes[0]) if modes.size else float("nan")


def _triples(xh: np.ndarray, xi: np.ndarray, xj: np.ndarray, coef: tuple[float, float, float], w: float,
              cap: float) -> np.ndarray:
    """(Kh, Ki, Kj) capped second-order cost ``min(w |c_h x_h + c_i x_i + c_j x_j|^2, cap)`` of
    every triple (NaN coordinates count 0), computed in chunks of h to bound the memory."""
    c_h, c_i, c_j = coef
    Kh, Ki, Kj = xh.shape[0], xi.shape[0], xj.shape[0]
    out = np.empty((Kh, Ki, Kj))
    step = max(1, int(2_000_000 // max(1, Ki * Kj * N_P)))
    ij = c_i * xi[:, None, :] + c_j * xj[None, :, :]                      # (Ki, Kj, 21)
    for h0 in range(0, Kh, step):
        a = c_h * xh[h0:h0 + step, None, None, :] + ij[None]               # (kh, Ki, Kj, 21)
        out[h0:h0 + step] = np.minimum(np.nansum(a * a, axis=3) * w, cap)
    return out


def _step_plan(nz: list[int], p: TrackingParams) -> list[tuple[int, float, bool, tuple | None, float]]:
    """Per step n = 1 .. len(nz) - 1 of the offline path cost (see :func:`choose_offline`):
    ``(n, gap_s, first_order, coef, w)``. A step after a break, or the first of the sequence,
    pays the first-order cost and has no triple (``coef`` None); a break (a gap longer than
    ``max_gap_frames``) has neither (``first_order`` False, ``coef`` None); every other step
    pays the second-order cost of its triple with finite-difference coefficients ``coef`` and
    weight ``w`` (process plus measurement noise of the acceleration)."""
    dt = p.dt_s
    sig_a2 = p.accel_std_m_s2 ** 2
    sm2 = p.meas_std_m ** 2
    plan = []
    prev_break = True
    for n in range(1, len(nz)):
        gap_frames = nz[n] - nz[n - 1]
        gap_s = gap_frames * dt
        brk = gap_frames - 1 > p.max_gap_frames
        coef, w = None, 0.0
        if not brk and not prev_break:
            dt1, dt2 = (nz[n - 1] - nz[n - 2]) * dt, gap_s
            coef = (2.0 / (dt1 * (dt1 + dt2)), -2.0 / (dt1 * dt2), 2.0 / (dt2 * (dt1 + dt2)))
            w = 1.0 / (sig_a2 + sm2 * sum(c * c for c in coef))
        plan.append((n, gap_s, (not brk) and prev_break, coef, w))
        prev_break = brk
    return plan


def _step_terms(X: list[np.ndarray], step: tuple, p: TrackingParams) -> tuple[np.ndarray, np.ndarray | None]:
    """(pair (K_{n-1}, K_n), tri (K_{n-2}, K_{n-1}, K_n) or None) of one planned step."""
    n, gap_s, first_order, coef, w = step
    xi, xj = X[n - 1][:, :N_P], X[n][:, :N_P]
    pair = _L_cost(X[n - 1][:, N_P], X[n][:, N_P], gap_s, p)
    if first_order:
        pair = pair + _first_order(xi, xj, gap_s, p)
    tri = None
    if coef is not None:
        tri = _triples(X[n - 2][:, :N_P], xi, xj, coef, w, float(p.gate(N_P)))
    return pair, tri


def _forward(X: list[np.ndarray], U: list[np.ndarray], nz: list[int], p: TrackingParams, keep: bool = False
             ) -> tuple[list[np.ndarray], np.ndarray, list[np.ndarray]]:
    """Forward pass: ``D[i, j]`` the cheapest cost of a path ending (i at n-1, j at n), with its
    back pointers (h at n-2, -1 where the step has no triple). Returns (back pointers per step,
    the last D, every D when ``keep``). Needs len(nz) >= 2."""
    D = None
    back: list[np.ndarray] = []
    Ds: list[np.ndarray] = []
    for step in _step_plan(nz, p):
        n = step[0]
        pair, tri = _step_terms(X, step, p)
        if n == 1:
            D_new = U[0][:, None] + pair + U[1][None, :]
            bp = np.full(D_new.shape, -1, dtype=int)
        elif tri is None:
            best_h = np.argmin(D, axis=0)            # (Ki,)
            D_new = D[best_h, np.arange(D.shape[1])][:, None] + pair + U[n][None, :]
            bp = np.repeat(best_h[:, None], X[n].shape[0], axis=1)
        else:
            tot = D[:, :, None] + tri                 # (Kh, Ki, Kj)
            bp = np.argmin(tot, axis=0)
            D_new = np.take_along_axis(tot, bp[None], axis=0)[0] + pair + U[n][None, :]
        back.append(bp)
        D = D_new
        if keep:
            Ds.append(D)
    return back, D, Ds


def _viterbi(X: list[np.ndarray], U: list[np.ndarray], nz: list[int], p: TrackingParams
             ) -> tuple[list[int], float]:
    """Second-order Viterbi over the non-empty frames ``nz``; returns (indices, path cost)."""
    if len(nz) == 1:
        k = int(np.argmin(U[0]))
        return [k], float(U[0][k])
    back, D, _ = _forward(X, U, nz, p)
    i, j = np.unravel_index(int(np.argmin(D)), D.shape)
    idx = [0] * len(nz)
    idx[-1], idx[-2] = int(j), int(i)
    for n in range(len(nz) - 1, 1, -1):
        h = int(back[n - 1][idx[n - 1], idx[n]])
        idx[n - 2] = h
    return idx, float(D[i, j])


def _min_marginals(X: list[np.ndarray], U: list[np.ndarray], nz: list[int], p: TrackingParams) -> list[np.ndarray]:
    """Per non-empty frame n, (K_n,) the cheapest cost of a whole path through each candidate.

    Forward tables ``D_n[i, j]`` (every term up to step n) plus backward tables ``B_n[i, j]``
    (the cheapest completion after step n given (i at n-1, j at n)):
    ``B_n[i, j] = min_k U_{n+1}[k] + pair_{n+1}[j, k] + tri_{n+1}[i, j, k] + B_{n+1}[j, k]``.
    """
    if len(nz) == 1:
        return [U[0].copy()]
    _, _, Ds = _forward(X, U, nz, p, keep=True)
    plan = _step_plan(nz, p)                        # plan[n - 1]: step n, between frames n-1 and n
    N = len(nz)
    B = np.zeros_like(Ds[-1])
    mm: list[np.ndarray] = [None] * N  # type: ignore[list-item]
    for n in range(N - 1, 0, -1):
        tot = Ds[n - 1] + B                          # (K_{n-1}, K_n): best path through the pair
        mm[n] = tot.min(axis=0)
        if n == 1:
            mm[0] = tot.min(axis=1)
            break
        # the triples are recomputed here rather than kept from the forward pass (K^3 per frame)
        pair, tri = _step_terms(X, plan[n - 1], p)
        after = pair + U[n][None, :] + B             # (K_{n-1}, K_n): step n's terms and beyond
        if tri is None:
            B = np.broadcast_to(after.min(axis=1)[None, :], (X[n - 2].shape[0], X[n - 1].shape[0])).copy()
        else:
            B = (tri + after[None, :, :]).min(axis=2)  # (K_{n-2}, K_{n-1})
    return mm


def choose_offline(seq: Sequence[FrameCandidates], params: TrackingParams,
                   L_ref: float | None = None, *, extra_unary: Sequence[np.ndarray] | None = None) -> np.ndarray:
    """Global choice of one candidate per frame: second-order Viterbi over the whole sequence.

    L_ref : the person's body scale if known (e.g. from ``tracker.choose.proportions``). By default
        the Viterbi runs once per peak of :func:`estimate_L_modes` and the cheapest path wins
        (a joint minimisation over the path and the constant L).

    The path cost is the sum of
    - the unary evidence of each chosen candidate (``unary_costs``) plus its distance to the
      sequence's body scale ``((L_k - L_ref) / L_std)^2`` (L is constant for one person; the
      frame-to-frame term below alone would let a slowly drifting wrong branch through),
    - the L continuity between consecutive chosen candidates ``(L_j - L_i)^2 / (2 L_std^2 + ...)``,
    - a constant-velocity (second-order) cost on each triple (h, i, j) of consecutive chosen
      candidates: the finite-difference acceleration ``a = 2 [(x_j - x_i)/dt2 - (x_i - x_h)/dt1]
      / (dt1 + dt2)`` per coordinate, scored ``a^2 / (accel_std^2 + var_noise)`` with
      ``var_noise = sigma_m^2 (c_h^2 + c_i^2 + c_j^2)`` the noise the three measurements put in
      ``a``; each triple's cost is capped at ``chi2.ppf(gate_chi2, 21)`` (one bad frame cannot
      dominate); the first step of a segment pays a first-order cost instead.
    Frames without candidates are skipped (dt1, dt2 grow); a run of more than ``max_gap_frames``
    empty frames breaks the motion terms (L continuity stays: one person).

    extra_unary : optional per frame (K,) costs added to the unary evidence (e.g.
        :func:`neck_depth_costs`); NaN counts 0.

    Returns
    -------
    (T,) int chosen index per frame, -1 where the frame has no candidate.
    """
    return choose_offline_cost(seq, params, L_ref, extra_unary=extra_unary)[0]


def choose_offline_cost(seq: Sequence[FrameCandidates], params: TrackingParams, L_ref: float | None = None, *,
                        extra_unary: Sequence[np.ndarray] | None = None) -> tuple[np.ndarray, float, float]:
    """:func:`choose_offline` that also returns the path cost (a negative log-likelihood, lower is
    better; comparable between candidate sets of the same measurements) and the L_ref it used."""
    p = params
    T = len(seq)
    out = np.full(T, -1, dtype=int)
    nz, X, U0 = _path_terms(seq, p, extra_unary)
    if not nz:
        return out, float("inf"), float("nan")
    refs = [L_ref] if L_ref is not None else list(estimate_L_modes(seq, p))
    best: tuple[float, list[int], float] | None = None
    for ref in refs or [np.nan]:
        idx, cost = _viterbi(X, _with_L_ref(X, U0, ref, p), nz, p)
        log.debug("offline choice with L_ref = %.4f: path cost %.1f", ref, cost)
        if best is None or cost < best[0]:
            best = (cost, idx, float(ref))
    for n, t in enumerate(nz):
        out[t] = best[1][n]
    return out, best[0], best[2]


def _path_terms(seq: Sequence[FrameCandidates], p: TrackingParams, extra_unary: Sequence[np.ndarray] | None
                ) -> tuple[list[int], list[np.ndarray], list[np.ndarray]]:
    """The non-empty frames, their candidates' (K, 22) states and unary costs (extra included)."""
    nz = [t for t in range(len(seq)) if len(seq[t]) > 0]
    X = [_cand_z(seq[t]) for t in nz]
    U0 = [unary_costs(seq[t], p) for t in nz]
    if extra_unary is not None:
        U0 = [u + np.nan_to_num(np.asarray(extra_unary[t], dtype=np.float64), nan=0.0) for u, t in zip(U0, nz)]
    return nz, X, U0


def _with_L_ref(X: list[np.ndarray], U0: list[np.ndarray], ref: float, p: TrackingParams) -> list[np.ndarray]:
    """Unary costs plus each candidate's distance to the sequence's body scale, ((L - ref) / L_std)^2."""
    out = []
    for x, u in zip(X, U0):
        dL = (x[:, N_P] - ref) / p.L_std
        out.append(u + np.where(np.isfinite(dL), dL * dL, 0.0))
    return out


def min_marginal_costs(seq: Sequence[FrameCandidates], params: TrackingParams, L_ref: float, *,
                       extra_unary: Sequence[np.ndarray] | None = None) -> list[np.ndarray]:
    """Per frame (K,) the cost of the cheapest whole path (the :func:`choose_offline` objective at
    ``L_ref``) that goes through each candidate; empty arrays for frames without candidates.
    The minimum over any frame's array is the cost of the chosen path."""
    out = [np.zeros(0) for _ in seq]
    nz, X, U0 = _path_terms(seq, params, extra_unary)
    if not nz:
        return out
    mm = _min_marginals(X, _with_L_ref(X, U0, float(L_ref), params), nz, params)
    for n, t in enumerate(nz):
        out[t] = mm[n]
    return out


def choice_margins(seq: Sequence[FrameCandidates], index: Sequence[int], params: TrackingParams, L_ref: float, *,
                   extra_unary: Sequence[np.ndarray] | None = None, distinct_m: float = 0.05) -> np.ndarray:
    """How clearly the offline choice wins in each frame: (T,) cost margins in the path cost's
    units, -2 ln of a likelihood ratio (2 = e^1 : 1 against, 9.2 = 100 : 1).

    For frame t, the cheapest whole path through any candidate whose pose differs from the chosen
    one (some joint more than ``distinct_m`` metres away; near-duplicate roots are the same pose)
    minus the cost of the chosen path. A small margin is an ambiguous frame: another pose explains
    the sequence almost as well. ``inf`` where no distinct alternative exists, NaN where the frame
    has no choice.
    """
    mm = min_marginal_costs(seq, params, L_ref, extra_unary=extra_unary)
    out = np.full(len(seq), np.nan)
    for t, (c, k) in enumerate(zip(seq, index)):
        if k < 0 or len(c) == 0:
            continue
        d = np.linalg.norm(c.joints - c.joints[int(k)][None], axis=-1)          # (K, 7)
        distinct = np.nanmax(np.where(np.isfinite(d), d, 0.0), axis=1) > distinct_m
        out[t] = float(np.min(mm[t][distinct]) - mm[t][int(k)]) if distinct.any() else np.inf
    return out


def path_cost(seq: Sequence[FrameCandidates], index: Sequence[int], params: TrackingParams,
              L_ref: float) -> float:
    """Cost of one path (one index per non-empty frame, -1 on empty ones) under the
    :func:`choose_offline` objective with a given L_ref: a slow reference for tests."""
    p = params
    nz = [t for t in range(len(seq)) if len(seq[t]) > 0]
    X = [_cand_z(seq[t])[int(index[t])] for t in nz]
    total = 0.0
    for n, t in enumerate(nz):
        dL = (X[n][N_P] - L_ref) / p.L_std
        total += float(unary_costs(seq[t], p)[int(index[t])]) + (float(dL * dL) if np.isfinite(dL) else 0.0)
    dt = p.dt_s
    cap = float(chi2.ppf(p.gate_chi2, N_P))
    prev_break = True
    for n in range(1, len(nz)):
        gap = nz[n] - nz[n - 1]
        brk = gap - 1 > p.max_gap_frames
        total += float(_L_cost(X[n - 1][None, N_P], X[n][None, N_P], gap * dt, p)[0, 0])
        if not brk and prev_break:
            total += float(_first_order(X[n - 1][None, :N_P], X[n][None, :N_P], gap * dt, p)[0, 0])
        elif not brk:
            dt1, dt2 = (nz[n - 1] - nz[n - 2]) * dt, gap * dt
            c_h, c_i, c_j = 2.0 / (dt1 * (dt1 + dt2)), -2.0 / (dt1 * dt2), 2.0 / (dt2 * (dt1 + dt2))
            a = c_h * X[n - 2][:N_P] + c_i * X[n - 1][:N_P] + c_j * X[n][:N_P]
            w = 1.0 / (p.accel_std_m_s2 ** 2 + p.meas_std_m ** 2 * (c_h ** 2 + c_i ** 2 + c_j ** 2))
            total += min(float(np.nansum(a * a)) * w, cap)
        prev_break = brk
    return total


def chosen_joints(seq: Sequence[FrameCandidates], index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(T, 7, 3) joints of the chosen candidates (NaN where index is -1) and valid (T,) bool."""
    T = len(seq)
    out = np.full((T, N_J, 3), np.nan)
    for t, k in enumerate(np.asarray(index)):
        if k >= 0:
            out[t] = seq[t].joints[k]
    return out, np.asarray(index) >= 0


# ============================================================================ filtering / RTS
def filter_track(joints: np.ndarray, valid: np.ndarray, params: TrackingParams
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Forward Kalman filter over a chosen track (no L in the state).

    joints : (T, 7, 3) world metres, NaN joints = not measured; valid : (T,) bool.
    Returns Xs (T, dim_x) posterior means, Ps (T, dim_x, dim_x), started (T,) bool (False before
    the first valid frame, where Xs/Ps are meaningless). Invalid frames are predict-only steps.
    """
    J = np.asarray(joints, dtype=np.float64)
    v = np.asarray(valid, dtype=bool)
    if J.ndim != 3 or J.shape[1:] != (N_J, 3) or v.shape != (J.shape[0],):
        raise InputError(f"joints must be (T, 7, 3) and valid (T,), got {J.shape} and {v.shape}")
    T = J.shape[0]
    dim_x = state_dim(params, with_L=False)
    Xs, Ps = np.zeros((T, dim_x)), np.zeros((T, dim_x, dim_x))
    started = np.zeros(T, dtype=bool)
    kf = None
    for t in range(T):
        z = J[t].reshape(N_P)
        has = v[t] and np.isfinite(z).any()
        if kf is None:
            if not has:
                continue
            kf = make_filter(params, J[t], with_L=False)
        else:
            kf.predict()
            if has:
                rows = np.flatnonzero(np.isfinite(z))
                kf_update(kf, z[rows], rows)
            else:
                kf.update(None)
        Xs[t], Ps[t], started[t] = kf.x.reshape(-1), kf.P, True
    return Xs, Ps, started


def smooth_track(joints: np.ndarray, valid: np.ndarray, params: TrackingParams) -> np.ndarray:
    """RTS-smoothed joints (T, 7, 3) of a chosen track.

    joints : (T, 7, 3) world metres (NaN joints not measured); valid : (T,) bool.
    Gaps are predict-only steps of the forward filter (filterpy ``rts_smoother`` then fills
    them smoothly); a gap longer than ``max_gap_frames`` splits the track into independent
    segments, and frames outside every segment (before the first / after the last valid
    frame, inside long gaps) are NaN, as are joints never measured in a segment.
    """
    J = np.asarray(joints, dtype=np.float64)
    v = np.asarray(valid, dtype=bool)
    if J.ndim != 3 or J.shape[1:] != (N_J, 3) or v.shape != (J.shape[0],):
        raise InputError(f"joints must be (T, 7, 3) and valid (T,), got {J.shape} and {v.shape}")
    T = J.shape[0]
    out = np.full((T, N_J, 3), np.nan)
    good = v & np.isfinite(J.reshape(T, -1)).any(axis=1)
    frames = np.flatnonzero(good)
    if frames.size == 0:
        return out
    # segments of valid frames separated by more than max_gap_frames missing frames
    cuts = np.flatnonzero(np.diff(frames) - 1 > params.max_gap_frames)
    starts = np.r_[frames[0], frames[cuts + 1]]
    ends = np.r_[frames[cuts], frames[-1]]
    F, Q = _F_Q(params, with_L=False)
    for a, b in zip(starts, ends):
        seg = slice(int(a), int(b) + 1)
        Xs, Ps, _ = filter_track(J[seg], good[seg], params)
        kf = KalmanFilter(dim_x=Xs.shape[1], dim_z=N_P)
        kf.F, kf.Q = F, Q
        xs, _, _, _ = kf.rts_smoother(Xs, Ps)
        pos = xs[:, :N_P].reshape(-1, N_J, 3)
        seen = np.isfinite(J[seg][good[seg]]).any(axis=0)  # (7, 3) measured somewhere in the segment
        out[seg] = np.where(seen[None], pos, np.nan)
    return out
