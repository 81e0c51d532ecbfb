"""The forearm and upper arm in metres from the stereo-fixed wrist and shoulder (primary mode).

Primary mode fixes each wrist in 3D by stereo; with ``measurements.shoulder_width`` the two
shoulder keypoints also get their stereo depth on their primary rays (``shoulder_points``). The
elbow between them lies on its primary ray ``o + t d``. For the person's forearm length f, the
sphere ``|E - W| = f`` cuts that ray in up to two points, and each gives an upper arm
``u = |E - S|``; with the right f, every frame and arm gives (nearly) the same u, with a wrong f
the u it gives wanders with the pose. So (f, u) is the densest point of those (f, u) pairs over
the sequence: a two-parameter closing condition with both ends fixed, where the whole chain's
closing condition leaves the scale to L and the ratios weakly determined
(``tracker.choose.proportions``). On the shared recording's 12 ordered pairs it lands within
-5..+4 % (forearm) and -7..+7 % (upper arm) of the all-views bones (benchmarks/README.md,
"Arm bones from the fixed ends").

Pure numpy. World metres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tracker.geometry.skeleton import Joint

#: the lengths searched, metres (forearm and upper arm alike; adult keypoint bones are 20-35 cm)
BONE_GRID_M = (0.15, 0.45, 0.002)
#: the kernel's 1-sigma over the upper arms of one forearm, metres (the wrist and shoulder points
#: carry 1-5 cm of error on the shared recording's pairs)
KERNEL_M = 0.015
#: fewest (frame, arm) samples for an estimate
MIN_SAMPLES = 40
#: the ends must be good to a fraction of a bone: the estimate is not made when the median depth
#: 1-sigma of the wrists (``Measurement.wrist_std_m``) exceeds this, metres (the shared recording's
#: pairs: 0.4-1.1 cm; the semi-real 6-15 cm rigs: 9-40 cm; a 12 cm rig at 2.5 m with 0.5 px: about 2 cm)
MAX_END_STD_M = 0.015
#: (wrist, elbow, shoulder) joint indices of each arm
ARMS = ((int(Joint.R_WRIST), int(Joint.R_ELBOW), int(Joint.R_SHOULDER)),
        (int(Joint.L_WRIST), int(Joint.L_ELBOW), int(Joint.L_SHOULDER)))


@dataclass(frozen=True)
class ArmBones:
    """forearm_m, upper_arm_m : the densest (f, u), metres; n_samples : (frame, arm) samples used;
    support : the share of those ``n_samples`` samples with an upper arm at that forearm within
    one kernel sigma of it (0-1: how many frames agree). A sample counts once even where both of
    its elbow points (:func:`upper_arms_at`) agree."""

    forearm_m: float
    upper_arm_m: float
    n_samples: int
    support: float


def arm_samples(wrists: np.ndarray, wrist_std: np.ndarray, ray_o: np.ndarray, ray_d: np.ndarray,
                shoulders: np.ndarray) -> tuple[np.ndarray, ...]:
    """The complete (frame, arm) samples of a sequence.

    wrists : (T, 2, 3) right/left wrist, world metres (``Measurement.wrists``), NaN unmeasured;
    wrist_std : (T, 2) their depth 1-sigma, metres (``Measurement.wrist_std_m``).
    ray_o, ray_d : (T, 7, 3) each joint's primary ray (``Measurement.ray_o / ray_d``), NaN unseen.
    shoulders : (T, 2, 3) right/left shoulder points (``shoulder_points``), NaN unmeasured.
    Returns (W, O, D, S, W_std): (N, 3) wrist, elbow ray origin, unit direction, shoulder, and
    (N,) the wrist's depth 1-sigma (NaN where not known).
    """
    W, O, D, S, Ws = [], [], [], [], []
    for side, (_, e, _) in enumerate(ARMS):
        W.append(wrists[:, side])
        Ws.append(wrist_std[:, side])
        O.append(ray_o[:, e])
        D.append(ray_d[:, e])
        S.append(shoulders[:, side])
    W, O, D, S = (np.concatenate(a).reshape(-1, 3) for a in (W, O, D, S))
    ok = np.isfinite(W).all(1) & np.isfinite(O).all(1) & np.isfinite(D).all(1) & np.isfinite(S).all(1)
    D = D[ok] / np.linalg.norm(D[ok], axis=1, keepdims=True)
    return W[ok], O[ok], D, S[ok], np.concatenate(Ws)[ok]


def upper_arms_by_sample(f: float, W: np.ndarray, O: np.ndarray, D: np.ndarray, S: np.ndarray) -> np.ndarray:
    """The upper arms |E - S| that a forearm ``f`` (metres) gives, sample by sample: (N, 2) metres,
    the near and the far elbow point where the sphere of radius f around W cuts the elbow ray, NaN
    where it misses the ray or the point is behind the camera."""
    q = W - O
    dq = np.einsum("ij,ij->i", D, q)
    disc = dq * dq - np.einsum("ij,ij->i", q, q) + f * f
    ok = disc >= 0.0
    out = np.full((len(W), 2), np.nan)
    r = np.sqrt(disc[ok])
    for k, t in enumerate((dq[ok] - r, dq[ok] + r)):
        E = O[ok] + t[:, None] * D[ok]
        out[ok, k] = np.where(t > 0.0, np.linalg.norm(E - S[ok], axis=1), np.nan)
    return out


def upper_arms_at(f: float, W: np.ndarray, O: np.ndarray, D: np.ndarray, S: np.ndarray) -> np.ndarray:
    """Every upper arm |E - S| that a forearm ``f`` (metres) gives: E where the sphere of radius f
    around W cuts the elbow ray (up to two per sample, in front of the camera). (M,) metres, M <= 2 N."""
    u = upper_arms_by_sample(f, W, O, D, S).T.reshape(-1)
    return u[np.isfinite(u)]


def estimate_arm_bones(W: np.ndarray, O: np.ndarray, D: np.ndarray, S: np.ndarray, W_std: np.ndarray | None = None,
                       *, grid_m: tuple[float, float, float] = BONE_GRID_M, kernel_m: float = KERNEL_M,
                       min_samples: int = MIN_SAMPLES, max_end_std_m: float = MAX_END_STD_M) -> ArmBones | None:
    """The (forearm, upper arm) that the most samples agree on (module docstring), or None with
    fewer than ``min_samples`` samples or with the wrists' median depth 1-sigma ``W_std`` above
    ``max_end_std_m`` (a narrow rig: the ends are too loose to measure a bone; None = not checked).

    W, O, D, S, W_std : as :func:`arm_samples` returns them, world metres.
    The density of a forearm f at upper arm u is the sum over its upper arms (:func:`upper_arms_at`)
    of a Gaussian kernel of ``kernel_m``; the grid's best cell is refined on a grid 10 times finer.
    """
    n = len(W)
    if n < min_samples:
        return None
    if W_std is not None:
        known = W_std[np.isfinite(W_std)]
        if known.size and float(np.median(known)) > max_end_std_m:
            return None
    lo, hi, step = grid_m

    def best_on(fs: np.ndarray, us: np.ndarray) -> tuple[float, float, float]:
        top = (-1.0, np.nan, np.nan)
        for f in fs:
            u = upper_arms_at(float(f), W, O, D, S)
            if u.size == 0:
                continue
            dens = np.exp(-0.5 * ((us[None, :] - u[:, None]) / kernel_m) ** 2).sum(axis=0)
            j = int(np.argmax(dens))
            if dens[j] > top[0]:
                top = (float(dens[j]), float(f), float(us[j]))
        return top

    grid = np.arange(lo, hi + 0.5 * step, step)
    _, f0, u0 = best_on(grid, grid)
    if not np.isfinite(f0):
        return None
    fine = np.arange(-step, step + 0.05 * step, 0.1 * step)
    _, f, u = best_on(f0 + fine, u0 + fine)
    # issue 26: the share counts samples, not elbow points. Each sample gives up to two upper arms
    # (the sphere cuts the ray twice); both agree with u where the wrist and the shoulder project to
    # about the same point of the elbow ray (about equally deep along it: a person facing the camera)
    # or the ray grazes the sphere, and counting the points against the n samples gave shares up
    # to 200 %. A sample now agrees when either of its points is within the kernel's sigma:
    # support <= 1, and unchanged wherever at most one point of each sample agreed (every case the
    # old count was right). No gate reads it (the run's note and log only).
    near = np.abs(upper_arms_by_sample(f, W, O, D, S) - u) <= kernel_m      # NaN compares False
    support = float(np.count_nonzero(near.any(axis=1))) / n
    return ArmBones(f, u, n, support)
