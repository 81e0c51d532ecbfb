"""Pinhole camera with OpenCV distortion: projection, back-projection to rays, triangulation.

Frames and units
- world: the calibration's frame, metres. camera: OpenCV RDF (x right, y down, z forward).
- ``X_cam = R @ X_world + t`` (R, t map world to camera); the camera centre is ``C = -R^T t``.
- pixels: ``uv_px`` raw (distorted) pixels, origin at the top-left pixel's centre as in OpenCV.
  The paper's y-up images are a camera with ``fy < 0`` (``Camera.from_paper``).
- NaN marks a missing pixel or point and propagates; it is never replaced by 0.
All OpenCV camera calls of the project live here.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import cv2
import numpy as np

from tracker.errors import InputError


def _as_array(name: str, value, shape: tuple[int, ...]) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != shape:
        raise InputError(f"{name} must have shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{name} must be finite, got {arr.tolist()}")
    return arr


@dataclass(frozen=True, eq=False)
class Camera:
    """One calibrated view.

    Attributes
    ----------
    name : str
    K : (3, 3) intrinsics, pixels.
    dist : (D,) OpenCV distortion (k1, k2, p1, p2[, k3[, k4, k5, k6]]); zeros = none.
    R : (3, 3) rotation world -> camera.
    t : (3,) translation world -> camera, metres.
    size_wh : (width, height) in pixels.
    """

    name: str
    K: np.ndarray
    dist: np.ndarray
    R: np.ndarray
    t: np.ndarray
    size_wh: tuple[int, int]
    _K_inv: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "K", _as_array(f"camera {self.name} matrix", self.K, (3, 3)))
        dist = np.asarray(self.dist, dtype=np.float64).ravel()
        if dist.size not in (0, 4, 5, 8, 12, 14) or not np.all(np.isfinite(dist)):
            raise InputError(f"camera {self.name} distortions must be 4, 5, 8, 12 or 14 finite numbers, got {dist.tolist()}")
        object.__setattr__(self, "dist", dist if dist.size else np.zeros(5))
        R = _as_array(f"camera {self.name} rotation", self.R, (3, 3))
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
            raise InputError(f"camera {self.name} rotation is not a rotation matrix")
        object.__setattr__(self, "R", R)
        object.__setattr__(self, "t", _as_array(f"camera {self.name} translation", self.t, (3,)))
        if abs(np.linalg.det(self.K)) < 1e-12:
            raise InputError(f"camera {self.name} matrix is singular")
        object.__setattr__(self, "_K_inv", np.linalg.inv(self.K))
        w, h = (int(v) for v in self.size_wh)
        object.__setattr__(self, "size_wh", (w, h))

    # ----------------------------------------------------------------- constructors
    @classmethod
    def from_paper(cls, s: float, cx: float, cy: float, *, y_up: bool = True,
                   size_wh: tuple[int, int] = (384, 288), name: str = "paper") -> "Camera":
        """The paper's camera at the world origin: ``x = cx + s X/Z``, ``y = cy -/+ s Y/Z``.

        With ``y_up`` the image y axis points down while world Y points up, so ``fy = -s``.
        """
        fy = -s if y_up else s
        K = np.array([[s, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
        return cls(name, K, np.zeros(5), np.eye(3), np.zeros(3), size_wh)

    @classmethod
    def from_rodrigues(cls, name: str, K, dist, rvec, tvec, size_wh) -> "Camera":
        """Build from an OpenCV Rodrigues rotation vector (world -> camera) and translation (m)."""
        rvec = _as_array(f"camera {name} rotation", rvec, (3,))
        R, _ = cv2.Rodrigues(rvec)
        return cls(name, K, dist, R, tvec, size_wh)

    # ----------------------------------------------------------------- properties
    @property
    def center(self) -> np.ndarray:
        """(3,) camera centre in world coordinates, metres."""
        return -self.R.T @ self.t

    @property
    def rvec(self) -> np.ndarray:
        """(3,) Rodrigues vector of R."""
        return cv2.Rodrigues(self.R)[0].ravel()

    @property
    def has_distortion(self) -> bool:
        return bool(np.any(self.dist != 0.0))

    @property
    def forward(self) -> np.ndarray:
        """(3,) unit optical axis (camera +z) in world coordinates."""
        return self.R[2].copy()

    def projection_matrix(self) -> np.ndarray:
        """(3, 4) ``K [R | t]`` for undistorted pixels."""
        return self.K @ np.hstack([self.R, self.t[:, None]])

    # ----------------------------------------------------------------- geometry
    def to_camera(self, points_world: np.ndarray) -> np.ndarray:
        """(..., 3) world metres -> (..., 3) camera frame metres."""
        return np.asarray(points_world, dtype=np.float64) @ self.R.T + self.t

    def depth(self, points_world: np.ndarray) -> np.ndarray:
        """(..., 3) world metres -> (...) depth along the optical axis (camera z), metres."""
        return self.to_camera(points_world)[..., 2]

    def project(self, points_world: np.ndarray) -> np.ndarray:
        """(..., 3) world metres -> (..., 2) raw (distorted) pixels. No culling of z <= 0."""
        pc = self.to_camera(points_world)
        xy = pc[..., :2] / pc[..., 2:3]
        xy = self._distort(xy)
        return xy @ self.K[:2, :2].T + self.K[:2, 2]

    def _distort(self, xy: np.ndarray) -> np.ndarray:
        if not self.has_distortion:
            return xy
        d = self.dist
        if d.size > 5:
            flat = xy.reshape(-1, 2)
            ok = np.all(np.isfinite(flat), axis=1)
            out = np.full_like(flat, np.nan)
            if ok.any():
                pts = np.hstack([flat[ok], np.ones((ok.sum(), 1))])
                uv, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), np.eye(3), d)
                out[ok] = uv.reshape(-1, 2)
            return out.reshape(xy.shape)
        k1, k2, p1, p2 = d[:4]
        k3 = d[4] if d.size == 5 else 0.0
        x, y = xy[..., 0], xy[..., 1]
        r2 = x * x + y * y
        radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        return np.stack([xd, yd], axis=-1)

    def undistort_normalized(self, uv_px: np.ndarray) -> np.ndarray:
        """(..., 2) raw pixels -> (..., 2) undistorted normalised coordinates on the z = 1 plane."""
        uv = np.asarray(uv_px, dtype=np.float64)
        if uv.shape[-1:] != (2,):
            raise InputError(f"pixels must have shape (..., 2), got {uv.shape}")
        if not self.has_distortion:
            return (uv - self.K[:2, 2]) @ np.linalg.inv(self.K[:2, :2]).T
        flat = uv.reshape(-1, 2)
        ok = np.all(np.isfinite(flat), axis=1)
        out = np.full_like(flat, np.nan)
        if ok.any():
            crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12)
            und = cv2.undistortPointsIter(flat[ok].reshape(-1, 1, 2), self.K, self.dist, None, None, crit)
            out[ok] = und.reshape(-1, 2)
        return out.reshape(uv.shape)

    def undistort_px(self, uv_px: np.ndarray) -> np.ndarray:
        """(..., 2) raw pixels -> (..., 2) undistorted pixels (same K)."""
        xy = self.undistort_normalized(uv_px)
        return xy @ self.K[:2, :2].T + self.K[:2, 2]

    def rays(self, uv_px: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Back-project raw pixels to world rays.

        Returns origins (..., 3) (the camera centre, metres, world) and unit directions
        (..., 3) in the world frame; NaN pixels give NaN directions.
        """
        xy = self.undistort_normalized(uv_px)
        d_cam = np.concatenate([xy, np.ones(xy.shape[:-1] + (1,))], axis=-1)
        d_world = d_cam @ self.R  # R^T d for each row
        d_world /= np.linalg.norm(d_world, axis=-1, keepdims=True)
        origins = np.broadcast_to(self.center, d_world.shape).copy()
        return origins, d_world

    def point_at_depth(self, uv_px: np.ndarray, depth_m: np.ndarray) -> np.ndarray:
        """(..., 2) raw pixels and (...) camera-z depths in metres -> (..., 3) world points on those rays."""
        xy = self.undistort_normalized(uv_px)
        z = np.asarray(depth_m, dtype=np.float64)[..., None]
        pc = np.concatenate([xy * z, z], axis=-1)
        return (pc - self.t) @ self.R


def triangulate(cameras: Sequence[Camera], uv_px: np.ndarray) -> np.ndarray:
    """N-view DLT triangulation of raw pixels.

    Parameters
    ----------
    cameras : C cameras.
    uv_px : (C, ..., 2) raw pixels per camera; NaN = not seen in that view.

    Returns
    -------
    (..., 3) world points in metres; NaN where fewer than two views see the point.
    The DLT runs on undistorted normalised coordinates (rows scaled to unit norm).
    """
    uv = np.asarray(uv_px, dtype=np.float64)
    if uv.ndim < 2 or uv.shape[0] != len(cameras) or uv.shape[-1] != 2:
        raise InputError(f"uv_px must have shape ({len(cameras)}, ..., 2), got {uv.shape}")
    lead = uv.shape[1:-1]
    n = int(np.prod(lead)) if lead else 1
    rows = []
    seen = []
    for cam, uvc in zip(cameras, uv.reshape(len(cameras), n, 2)):
        xy = cam.undistort_normalized(uvc)
        ok = np.all(np.isfinite(xy), axis=1)
        P = np.hstack([cam.R, cam.t[:, None]])  # normalised projection
        xy0 = np.where(ok[:, None], xy, 0.0)
        r1 = xy0[:, 0:1] * P[2] - P[0]
        r2 = xy0[:, 1:2] * P[2] - P[1]
        w = ok[:, None].astype(np.float64)
        rows += [r1 * w, r2 * w]
        seen.append(ok)
    A = np.stack(rows, axis=1)  # (n, 2C, 4)
    A /= np.maximum(np.linalg.norm(A, axis=2, keepdims=True), 1e-300)
    _, _, vt = np.linalg.svd(A)
    X = vt[:, -1, :]
    with np.errstate(divide="ignore", invalid="ignore"):
        pts = X[:, :3] / X[:, 3:4]
    count = np.sum(np.stack(seen), axis=0)
    pts[count < 2] = np.nan
    return pts.reshape(lead + (3,))
