"""The vector part of ``plausibility.pose_angles`` in one numba pass over the candidates.

Input: joints (K, 7, 3) world metres (``skeleton.JOINT_NAMES`` order, NaN = unknown), the primary
camera's unit optical axis fwd (3,). Output, per candidate k and side c (0 right, 1 left), the
cosines and dot products the angles are taken from (the arccos / arcsin stay numpy's: its SIMD
versions give other bits than libm's):

- ``flex`` (K, 2): u . f (upper arm, forearm units); ``arm`` (K, 2): u . outward;
- ``back`` (K, 2): -f . n (n the carried neutral direction); ``over`` (K, 2): u . up;
- ``s`` (K, 3): the unit shoulder line (right to left).

Each value is computed as numpy computes it in the plain-numpy reference ``pose_angles_numpy``
(``tests/oracles.py``; tests/test_plausibility.py compares ``pose_angles`` with it bit for bit),
operation for operation (a unit vector is v / sqrt((x^2 + y^2) + z^2), np.linalg.norm's order; a
dot product (x + z) + y, np.einsum's), so the angles are the same bits; the kernel only skips
numpy's call overheads on a few dozen candidates (about 60 calls of a few microseconds each).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

_RW, _RE, _RS, _LS, _LE, _LW = 0, 1, 2, 3, 4, 5


@njit(cache=True, inline="always")
def _dot(ax, ay, az, bx, by, bz):
    return (ax * bx + az * bz) + ay * by


@njit(cache=True, inline="always")
def _unit(x, y, z):
    n = math.sqrt((x * x + y * y) + z * z)
    return x / n, y / n, z / n


@njit(cache=True, inline="always")
def _cross(ax, ay, az, bx, by, bz):
    return ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx


@njit(cache=True, error_model="numpy")
def pose_terms(J, fwd, flex, arm, back, over, s_out):
    """Fill flex, arm, back, over (K, 2) and s_out (K, 3) (module docstring) from J (K, 7, 3)."""
    nfx, nfy, nfz = -fwd[0], -fwd[1], -fwd[2]
    for k in range(J.shape[0]):
        sx, sy, sz = _unit(J[k, _LS, 0] - J[k, _RS, 0], J[k, _LS, 1] - J[k, _RS, 1], J[k, _LS, 2] - J[k, _RS, 2])
        s_out[k, 0], s_out[k, 1], s_out[k, 2] = sx, sy, sz
        c = _dot(sx, sy, sz, nfx, nfy, nfz)
        frx, fry, frz = _unit(nfx - c * sx, nfy - c * sy, nfz - c * sz)
        upx, upy, upz = _cross(frx, fry, frz, sx, sy, sz)
        dnx, dny, dnz = -upx, -upy, -upz
        for side in range(2):
            sh, el, wr = (_RS, _RE, _RW) if side == 0 else (_LS, _LE, _LW)
            ux, uy, uz = _unit(J[k, el, 0] - J[k, sh, 0], J[k, el, 1] - J[k, sh, 1], J[k, el, 2] - J[k, sh, 2])
            fx, fy, fz = _unit(J[k, wr, 0] - J[k, el, 0], J[k, wr, 1] - J[k, el, 1], J[k, wr, 2] - J[k, el, 2])
            flex[k, side] = _dot(ux, uy, uz, fx, fy, fz)
            if side == 0:
                arm[k, side] = _dot(ux, uy, uz, -sx, -sy, -sz)
            else:
                arm[k, side] = _dot(ux, uy, uz, sx, sy, sz)
            # the smallest rotation taking down to u, applied to front (Rodrigues, as the oracle's carry)
            ax, ay, az = _cross(dnx, dny, dnz, ux, uy, uz)
            cc = _dot(dnx, dny, dnz, ux, uy, uz)
            kk = 1.0 / (1.0 + cc)
            if not (1.0 + cc > 1e-9):
                kk = np.nan
            vx, vy, vz = _cross(ax, ay, az, frx, fry, frz)
            wx, wy, wz = _cross(ax, ay, az, vx, vy, vz)
            nx, ny, nz = (frx + vx) + kk * wx, (fry + vy) + kk * wy, (frz + vz) + kk * wz
            d = _dot(nx, ny, nz, ux, uy, uz)
            nx, ny, nz = _unit(nx - d * ux, ny - d * uy, nz - d * uz)
            back[k, side] = -_dot(fx, fy, fz, nx, ny, nz)
            over[k, side] = _dot(ux, uy, uz, upx, upy, upz)
