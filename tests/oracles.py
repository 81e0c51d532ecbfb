"""Plain-numpy references (oracles) of the product's numba kernels, for the tests only.

Each function here is the numpy version a kernel replaced, kept verbatim in behaviour so a test can
compare the product function (which runs only the kernel) with it:

- :func:`project_bones_numpy` / :func:`bone_gn_numpy`: ``tracker.choose.online_refine.project_bones``
  with its Gauss-Newton in numpy (LAPACK's LU), the reference of ``tracker.choose.bone_gn_kernel.bone_gn``
  (Cholesky); the two agree to rounding (tests/test_online_refine.py).
- :func:`path_cost`: the offline Viterbi's objective of one path, summed term by term (the reference of
  ``tracker.choose.viterbi``'s forward and backward passes; tests/test_temporal.py enumerates every path).
- :func:`pose_angles_numpy`: ``tracker.geometry.plausibility.pose_angles`` in numpy, the reference of
  ``tracker.geometry.plausibility_kernel.pose_terms``; the same bits (tests/test_plausibility.py).

Not collected by pytest (no ``test_`` prefix); import it as ``from oracles import ...``.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from scipy.stats import chi2

from tracker.choose.kalman import N_P, TrackingParams, _cand_z, unary_costs
from tracker.choose.online_refine import GN_STEPS, bone_problem
from tracker.choose.viterbi import _first_order, _L_cost
from tracker.geometry.skeleton import Joint
from tracker.types import FrameCandidates

# --- the bone projection (tracker.choose.online_refine / bone_gn_kernel) ---------------------------

def bone_gn_numpy(mu: np.ndarray, Ci: np.ndarray, ia: np.ndarray, ib: np.ndarray, lb: np.ndarray, w: float,
                  steps: int) -> np.ndarray:
    """The plain-numpy reference of ``tracker.choose.bone_gn_kernel.bone_gn``: ``project_bones``'
    Gauss-Newton with numpy's LU. theta (3 F,) from mu (3 F,), inverse covariance Ci, bones at
    F-positions ia, ib with lengths lb (metres), weight w = 1 / bone_std_m."""
    th = mu.copy()

    def terms(t: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        P = t.reshape(-1, 3)
        d = P[ia] - P[ib]
        n = np.sqrt(np.add.reduce(d * d, axis=1))              # np.linalg.norm(d, axis=1), its arithmetic
        np.maximum(n, 1e-9, out=n)
        r = (n - lb) * w                                       # (nb,) bone residuals, sigma units
        e = t - mu
        return r, d / n[:, None] * w, float(e @ Ci @ e + r @ r)

    r, u, cost = terms(th)
    kk = np.arange(lb.size)[:, None]
    ca, cb = 3 * ia[:, None] + np.arange(3), 3 * ib[:, None] + np.arange(3)
    Jb = np.zeros((lb.size, th.size))                          # d r / d theta (a != b: no overlap)
    for _ in range(steps):
        Jb[kk, ca] = u                                         # the same entries every step
        Jb[kk, cb] = -u
        step = np.linalg.solve(Ci + Jb.T @ Jb, Ci @ (th - mu) + Jb.T @ r)
        for _ in range(6):                                     # backtracking: the cost never rises
            r2, u2, c2 = terms(th - step)
            if c2 <= cost:
                th, r, u, cost = th - step, r2, u2, c2
                break
            step = 0.5 * step
        else:
            break
    return th


def project_bones_numpy(joints: np.ndarray, cov: np.ndarray, bones6: np.ndarray, bone_std_m: float,
                        steps: int = GN_STEPS) -> np.ndarray:
    """``tracker.choose.online_refine.project_bones`` with its steps in :func:`bone_gn_numpy` (the
    same problem, ``online_refine.bone_problem``): the reference the kernel path is compared with."""
    x0 = np.asarray(joints, dtype=np.float64)
    pb = bone_problem(x0, cov, bones6)
    if pb is None:
        return x0.copy()
    free, mu, Ci, ia, ib, lb = pb
    out = x0.copy()
    out[free] = bone_gn_numpy(mu, Ci, ia, ib, lb, 1.0 / bone_std_m, steps).reshape(-1, 3)
    return out


# --- the plausibility angles (tracker.geometry.plausibility / plausibility_kernel) -----------------

def unit(v: np.ndarray) -> np.ndarray:
    """v / |v| over the last axis (np.linalg.norm's arithmetic); NaN for a zero vector."""
    with np.errstate(invalid="ignore", divide="ignore"):
        return v / np.linalg.norm(v, axis=-1, keepdims=True)


def angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle between unit vectors (..., 3), degrees; NaN propagates."""
    c = np.clip(np.einsum("...i,...i->...", a, b), -1.0, 1.0)
    return np.degrees(np.arccos(c))


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The cross product of (..., 3) vectors: numpy's own products and differences, bit for bit,
    without its axis handling."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def carry(v: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Apply the smallest rotation taking unit a to unit b (..., 3) to v; NaN where b = -a."""
    axis = cross(a, b)
    c = np.einsum("...i,...i->...", a, b)
    with np.errstate(invalid="ignore", divide="ignore"):
        k = 1.0 / (1.0 + c)
    k = np.where(1.0 + c > 1e-9, k, np.nan)[..., None]
    # Rodrigues for the minimal rotation: R v = v + axis x v + (axis x (axis x v)) / (1 + c)
    axv = cross(axis, v)
    return v + axv + k * cross(axis, axv)


def pose_angles_numpy(J: np.ndarray, fwd: np.ndarray, overhead_skip_deg: float = 25.0) -> dict[str, np.ndarray]:
    """The plain-numpy reference of ``tracker.geometry.plausibility_kernel.pose_terms``:
    ``plausibility.pose_angles`` in numpy. J (K, 7, 3) world metres, fwd (3,) unit (the caller
    checks both; ``pose_angles`` normalises its camera_forward)."""
    rs, ls = J[:, Joint.R_SHOULDER], J[:, Joint.L_SHOULDER]
    s = unit(ls - rs)  # (K, 3) right -> left
    front = unit(-fwd - np.einsum("ki,i->k", s, -fwd)[:, None] * s)
    up = cross(front, s)
    down = -up
    # both sides at once, (K, 2, 3): columns right, left
    u = unit(J[:, [Joint.R_ELBOW, Joint.L_ELBOW]] - J[:, [Joint.R_SHOULDER, Joint.L_SHOULDER]])
    f = unit(J[:, [Joint.R_WRIST, Joint.L_WRIST]] - J[:, [Joint.R_ELBOW, Joint.L_ELBOW]])
    outward = np.stack([-s, s], axis=1)
    out = {"elbow_flexion": angle_deg(u, f), "upper_arm": angle_deg(u, outward)}
    n = carry(np.broadcast_to(front[:, None], u.shape), np.broadcast_to(down[:, None], u.shape), u)
    n = unit(n - np.einsum("...i,...i->...", n, u)[..., None] * u)
    back = np.degrees(np.arcsin(np.clip(-np.einsum("...i,...i->...", f, n), 0.0, 1.0)))
    overhead = np.einsum("...i,...i->...", u, up[:, None]) > math.cos(math.radians(overhead_skip_deg))
    out["elbow_backbend"] = np.where(overhead, np.nan, back)
    out["shoulder_tilt"] = np.degrees(np.arcsin(np.clip(np.abs(s @ fwd), 0.0, 1.0)))
    return out


# --- the offline Viterbi's objective (tracker.choose.viterbi) ---------------------------------------

def path_cost(seq: Sequence[FrameCandidates], index: Sequence[int], params: TrackingParams,
              L_ref: float) -> float:
    """Cost of one path (one index per non-empty frame, -1 on empty ones) under the
    ``tracker.choose.viterbi.choose_offline`` objective with a given L_ref, term by term: the slow
    reference the Viterbi's min-marginals are checked against (tests/test_temporal.py)."""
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
