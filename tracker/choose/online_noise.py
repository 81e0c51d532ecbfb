"""Anisotropic measurement noise of a chosen candidate's joints, for the online filter.

A joint triangulated from a narrow rig is placed across its rays to a few millimetres and along its
depth to tens of centimetres; a chain joint sits on the primary ray at a depth the chain gives. The
filter's isotropic ``meas_std_m`` treats both directions alike. :func:`joint_covariances` gives each
joint its (3, 3) covariance from the views' geometry: the information ``J^T J / sigma_px^2`` of every
view that places it (``J`` the 2 x 3 derivative of its projection, distortion included), plus, for a
joint placed on the primary ray at a measured or chain depth, ``u u^T / sigma_d^2`` along the ray
``u``. Pure: numpy; world metres, raw pixels.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from tracker.geometry.camera import Camera, ViewStack
from tracker.geometry.skeleton import Joint

N_J = 7
_RW, _LW, _NECK = int(Joint.R_WRIST), int(Joint.L_WRIST), int(Joint.NECK)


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
