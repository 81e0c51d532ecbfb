"""The online filter's measurement update with real uncertainties and learned bones.

Without it the online tracker reports the chosen candidate as it is and updates its Kalman filter
with an isotropic noise. On a narrow rig that candidate is tens of centimetres off along its depth
and millimetres across it. :class:`OnlineUpdate` gives the update two causal steps:

1. the candidate enters the filter with each joint's own (3, 3) covariance from the views' geometry
   (:func:`tracker.choose.online_noise.joint_covariances`, keypoint 1-sigma ``pixel_std_px``): the
   filter then averages the depth over the frames seen and keeps the lateral placement;
2. the posterior is moved onto this person's bone lengths as far as its covariance allows
   (:func:`project_bones`), the lengths learned from the frames seen so far
   (:class:`tracker.choose.online_bones.BoneLengths`).

The tracker reports the result (its filter state is the unconstrained posterior). It uses the
current frame and the past only. Pure: numpy; world metres, raw pixels.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from tracker.choose.bone_gn_kernel import bone_gn
from tracker.choose.online_bones import BoneLengths
from tracker.choose.online_noise import joint_covariances
from tracker.geometry.camera import Camera, ViewStack
from tracker.geometry.skeleton import BONES

N_J = 7
#: keypoint 1-sigma (px) of the online update's covariances; chosen on the 12 semi-real rigs
#: (benchmarks/README.md "Online tracker")
ONLINE_PIXEL_STD_PX = 5.0
#: 1-sigma of a learned bone length relative to the mean bone (chosen there too)
ONLINE_BONE_REL_STD = 0.08
#: Gauss-Newton steps of :func:`project_bones`
GN_STEPS = 4
_IA = np.array([b[0] for b in BONES])
_IB = np.array([b[1] for b in BONES])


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

    def bound(self, meas) -> "FrameUpdate":
        """This update bound to one frame's measurement (``OnlineTracker.step``'s ``update``)."""
        return FrameUpdate(self, meas)


class FrameUpdate:
    """:class:`OnlineUpdate` bound to one frame: ``noise(joints)`` and ``constrain(joints, cov)``."""

    __slots__ = ("_u", "_meas")

    def __init__(self, update: OnlineUpdate, meas) -> None:
        self._u, self._meas = update, meas

    def noise(self, joints: np.ndarray) -> np.ndarray:
        return self._u.noise(joints, self._meas)

    def constrain(self, joints: np.ndarray, cov: np.ndarray) -> np.ndarray:
        return self._u.constrain(joints, cov)


def make_update(cameras: dict[str, Camera], views: Sequence[str], primary: str, chain_std_m: float) -> OnlineUpdate:
    """The online update of a run: every view read may place a triangulated joint."""
    return OnlineUpdate(tuple(cameras[v] for v in views), list(views).index(primary), float(chain_std_m))
