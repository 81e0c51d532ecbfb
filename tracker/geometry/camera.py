"""Pinhole camera with OpenCV distortion: projection (with its derivative), back-projection to rays.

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
    #: per-camera constants computed once (read-only arrays): the centre, K [R | t], whether there
    #: is a distortion, the (k1, k2, p1, p2, k3) row (or None)
    _center: np.ndarray = field(init=False, repr=False)
    _P: np.ndarray = field(init=False, repr=False)
    _has_dist: bool = field(init=False, repr=False)
    _brown: np.ndarray | None = field(init=False, repr=False)
    #: inv(K[:2, :2]).T, for undistorting without a distortion
    _K2_inv_T: np.ndarray = field(init=False, repr=False)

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
        object.__setattr__(self, "_K2_inv_T", np.linalg.inv(self.K[:2, :2]).T)
        w, h = (int(v) for v in self.size_wh)
        object.__setattr__(self, "size_wh", (w, h))
        d = self.dist
        brown = None if d.size > 5 else (d if d.size == 5 else np.append(d, 0.0))
        for name, value in (("_center", -self.R.T @ self.t), ("_P", self.K @ np.hstack([self.R, self.t[:, None]])),
                            ("_brown", brown)):
            if value is not None:
                value = value.copy()
                value.setflags(write=False)
            object.__setattr__(self, name, value)
        object.__setattr__(self, "_has_dist", bool(np.any(d != 0.0)))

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
        """(3,) camera centre in world coordinates, metres (read-only)."""
        return self._center

    @property
    def rvec(self) -> np.ndarray:
        """(3,) Rodrigues vector of R."""
        return cv2.Rodrigues(self.R)[0].ravel()

    @property
    def has_distortion(self) -> bool:
        return self._has_dist

    @property
    def dist_brown(self) -> np.ndarray | None:
        """(5,) (k1, k2, p1, p2, k3) when the model is that one (4 or 5 coefficients), else None (read-only)."""
        return self._brown

    @property
    def forward(self) -> np.ndarray:
        """(3,) unit optical axis (camera +z) in world coordinates."""
        return self.R[2].copy()

    def projection_matrix(self) -> np.ndarray:
        """(3, 4) ``K [R | t]`` for undistorted pixels (read-only)."""
        return self._P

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
        with np.errstate(divide="ignore", invalid="ignore"):   # a point in the centre plane: no pixel
            xy = self._distort(pc[..., :2] / pc[..., 2:3])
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
        return _brown_distort(xy, self.dist_brown)[0]

    def undistort_normalized(self, uv_px: np.ndarray) -> np.ndarray:
        """(..., 2) raw pixels -> (..., 2) undistorted normalised coordinates on the z = 1 plane."""
        uv = np.asarray(uv_px, dtype=np.float64)
        if uv.shape[-1:] != (2,):
            raise InputError(f"pixels must have shape (..., 2), got {uv.shape}")
        if not self.has_distortion:
            return (uv - self.K[:2, 2]) @ self._K2_inv_T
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


def _brown_distort(xy: np.ndarray, d: np.ndarray, jacobian: bool = False) -> tuple[np.ndarray, np.ndarray | None]:
    """OpenCV's (k1, k2, p1, p2, k3) distortion of normalised coordinates.

    xy : (..., 2) undistorted normalised coordinates. d : (..., 5) coefficients, broadcast
    against xy's leading dimensions (one row per camera for several cameras at once).
    Returns the (..., 2) distorted normalised coordinates and, with ``jacobian``, their
    (..., 2, 2) derivative with respect to xy (else None).
    """
    k1, k2, p1, p2, k3 = (d[..., i] for i in range(5))
    x, y = xy[..., 0], xy[..., 1]
    r2 = x * x + y * y
    radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    out = np.stack([xd, yd], axis=-1)
    if not jacobian:
        return out, None
    d_rad = k1 + r2 * (2 * k2 + 3 * k3 * r2)  # d radial / d r2
    jac = np.empty(out.shape + (2,))
    jac[..., 0, 0] = radial + 2 * x * x * d_rad + 2 * p1 * y + 6 * p2 * x
    jac[..., 0, 1] = jac[..., 1, 0] = 2 * x * y * d_rad + 2 * p1 * x + 2 * p2 * y
    jac[..., 1, 1] = radial + 2 * y * y * d_rad + 6 * p1 * y + 2 * p2 * x
    return out, jac


class ViewStack:
    """Several cameras' parameters stacked once, to project points into all of them at once.

    Built by ``ViewStack(cameras)``; :meth:`project` is :func:`project_views` for these cameras.
    """

    def __init__(self, cameras: Sequence[Camera]):
        self.cameras = tuple(cameras)
        brown = [c.dist_brown for c in self.cameras]
        self.brown = all(b is not None for b in brown)
        if self.brown:
            self.R = np.stack([c.R for c in self.cameras])              # (C, 3, 3)
            self.t = np.stack([c.t for c in self.cameras])              # (C, 3)
            self.K2 = np.stack([c.K[:2, :2] for c in self.cameras])     # (C, 2, 2)
            self.pp = np.stack([c.K[:2, 2] for c in self.cameras])      # (C, 2)
            self.dist = np.stack(brown)                                 # (C, 5)
            self.P = np.stack([c.projection_matrix() for c in self.cameras])  # (C, 3, 4)
            self.centres = np.stack([c.center for c in self.cameras])  # (C, 3)

    def project(self, points_world: np.ndarray, *, jacobian: bool = False):
        """See :func:`project_views`."""
        X = np.asarray(points_world, dtype=np.float64).reshape(-1, 3)
        cams = self.cameras
        if self.brown:
            pc = np.einsum("cij,nj->nci", self.R, X) + self.t
            z = pc[..., 2]
            with np.errstate(divide="ignore", invalid="ignore"):   # a point in a camera's centre plane: no pixel
                xy = pc[..., :2] / z[..., None]
                xyd, dd = _brown_distort(xy, self.dist, jacobian)
                uv = np.einsum("cij,ncj->nci", self.K2, xyd) + self.pp
                if not jacobian:
                    return uv, z, None
                # d(x, y) / d(world X) = (R_row_i - x_i R_row_3) / z
                d_xy = (self.R[None, :, :2, :] - xy[..., None] * self.R[None, :, 2:3, :]) / z[..., None, None]
                return uv, z, self.K2[None] @ dd @ d_xy
        uv = np.stack([c.project(X) for c in cams], axis=1)
        z = np.stack([c.depth(X) for c in cams], axis=1)
        if not jacobian:
            return uv, z, None
        J = np.empty((X.shape[0], len(cams), 2, 3))
        for c, cam in enumerate(cams):
            h = 1e-7 * np.maximum(np.abs(z[:, c]), 1e-3)[:, None]  # (n, 1) metres, relative to the depth
            for k in range(3):
                e = np.zeros(3)
                e[k] = 1.0
                J[:, c, :, k] = (cam.project(X + h * e) - cam.project(X - h * e)) / (2 * h)
        return uv, z, J


def project_views(cameras: Sequence[Camera], points_world: np.ndarray, *,
                  jacobian: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Project world points into several cameras at once, optionally with the derivative.

    Parameters
    ----------
    cameras : C cameras.
    points_world : (N, 3) world metres.
    jacobian : also return d(pixels) / d(world point).

    Returns
    -------
    uv : (N, C, 2) raw (distorted) pixels (as ``Camera.project``, to rounding; no culling of z <= 0).
    depth : (N, C) camera-z depths, metres.
    J : (N, C, 2, 3) d(u, v) / d(world X, Y, Z) in pixels per metre, or None. Analytic for the
        (k1, k2, p1, p2[, k3]) model; central differences of ``Camera.project`` (step 1e-7 times
        the depth) for the 8-, 12- and 14-coefficient OpenCV models.
    """
    return ViewStack(cameras).project(points_world, jacobian=jacobian)


def fixation_point(a: "Camera", b: "Camera") -> np.ndarray | None:
    """(3,) world metres: the midpoint of the closest approach of two cameras' optical axes, where both
    look; None when the axes are parallel or that point is not in front of both cameras."""
    da, db = a.forward, b.forward
    w = a.center - b.center
    A, B, C = float(da @ da), float(da @ db), float(db @ db)
    den = A * C - B * B
    if den < 1e-12:
        return None
    s = (B * float(db @ w) - C * float(da @ w)) / den
    t = (A * float(db @ w) - B * float(da @ w)) / den
    if s <= 0.0 or t <= 0.0:
        return None
    return 0.5 * ((a.center + s * da) + (b.center + t * db))


def vergence_at_track_deg(cameras: Sequence["Camera"], track: np.ndarray) -> float:
    """:func:`widest_vergence_deg` of the cameras at the person: the median of ``track`` (..., 3)
    world metres over its finite points (NaN when it has none)."""
    return widest_pair_at_track(cameras, track)[0]


def cameras_up(cameras: Sequence["Camera"]) -> np.ndarray:
    """(3,) unit world vector: the cameras' images' up (each camera frame's -y in world
    coordinates), averaged. Upright cameras (a studio's, a tripod's) agree on it: the world's up."""
    v = -np.sum([c.R[1] for c in cameras], axis=0)
    return v / max(float(np.linalg.norm(v)), 1e-12)


def nearest_axis(up: np.ndarray) -> tuple[str, float]:
    """The signed world axis (``"+Z"``, ``"-Y"``, ...) nearest the unit vector ``up`` (3,) (e.g.
    :func:`cameras_up`), and the angle between them (degrees)."""
    k = int(np.argmax(np.abs(up)))
    axis = ("-" if up[k] < 0 else "+") + "XYZ"[k]
    return axis, float(np.degrees(np.arccos(min(abs(float(up[k])), 1.0))))


def widest_pair_at_track(cameras: Sequence["Camera"], track: np.ndarray) -> tuple[float, int, int]:
    """(:func:`vergence_at_track_deg`, the pair's two indices into ``cameras``); (NaN, -1, -1) with
    no finite point or fewer than two cameras."""
    pts = np.asarray(track, dtype=np.float64).reshape(-1, 3)
    if not np.isfinite(pts).any():
        return float("nan"), -1, -1
    return _widest_pair(np.stack([c.center for c in cameras]), np.nanmedian(pts, axis=0))


def widest_vergence_deg(centers: np.ndarray, point_world: np.ndarray) -> float:
    """Largest angle (degrees) between the rays from a (3,) world point to any two of the (V, 3)
    camera centres (world metres): how differently the widest pair of views sees the point.
    Near 0 for a narrow stereo rig (its triangulation is uncertain along the depth); NaN for fewer
    than two views or a non-finite point."""
    return _widest_pair(centers, point_world)[0]


def _widest_pair(centers: np.ndarray, point_world: np.ndarray) -> tuple[float, int, int]:
    """:func:`widest_vergence_deg` with the pair's indices into ``centers`` ((NaN, -1, -1): none)."""
    c = np.asarray(centers, dtype=np.float64).reshape(-1, 3)
    p = np.asarray(point_world, dtype=np.float64).reshape(3)
    if len(c) < 2 or not np.all(np.isfinite(p)):
        return float("nan"), -1, -1
    d = c - p
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    cos = np.clip(d @ d.T, -1.0, 1.0)
    i, j = np.unravel_index(int(np.argmin(cos)), cos.shape)
    return float(np.degrees(np.arccos(cos[i, j]))), int(min(i, j)), int(max(i, j))


def fundamental_matrix(a: Camera, b: Camera) -> np.ndarray:
    """(3, 3) F of two cameras for undistorted pixels: ``x_b^T F x_a = 0`` for homogeneous pixels
    ``x = (u, v, 1)`` of one world point seen by a and by b (``Camera.undistort_px``); ``F x_a`` is the
    epipolar line of x_a in b. Scaled to unit Frobenius norm."""
    R = b.R @ a.R.T                       # a's camera frame -> b's
    t = b.t - R @ a.t
    tx = np.array([[0.0, -t[2], t[1]], [t[2], 0.0, -t[0]], [-t[1], t[0], 0.0]])
    F = np.linalg.inv(b.K).T @ tx @ R @ np.linalg.inv(a.K)
    return F / np.linalg.norm(F)


def epipolar_distance_px(a: Camera, b: Camera, uv_a: np.ndarray, uv_b: np.ndarray) -> np.ndarray:
    """Symmetric epipolar distance of point pairs: the mean of the distance of b's point to the
    epipolar line of a's point in b and of a's point to the line of b's point in a.

    uv_a, uv_b : (..., 2) raw (distorted) pixels of a and b, NaN unseen. Returns (...) undistorted
    pixels (about raw pixels away from the image borders); NaN where either point is NaN. 0 for
    the two images of one world point (with exact pixels), whatever its depth."""
    F = fundamental_matrix(a, b)
    xa = np.concatenate([a.undistort_px(uv_a), np.ones(np.shape(uv_a)[:-1] + (1,))], axis=-1)
    xb = np.concatenate([b.undistort_px(uv_b), np.ones(np.shape(uv_b)[:-1] + (1,))], axis=-1)
    line_b = xa @ F.T                     # (..., 3): F x_a, a's point's line in b
    line_a = xb @ F                       # F^T x_b
    num = np.abs(np.sum(xb * line_b, axis=-1))
    return 0.5 * num * (1.0 / np.hypot(line_b[..., 0], line_b[..., 1]) + 1.0 / np.hypot(line_a[..., 0], line_a[..., 1]))
