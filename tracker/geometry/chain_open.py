"""The open chain at one known L (occlusion mode, near misses): every sign branch's joints (numba).

One frame: fixed end A (3,), inner joints' ray origins O and unit directions D (n, 3), world
metres; bones m (>= n,) metres at L = 1 (only the first n are used); L > 0 dimensionless. Branch
b's joint i takes the far root (``+``) where bit n-1-i of b is 0, the near one (``-``) where it is
1 (``chain_inputs.branch_labels`` order). Joint i is ``P_i = O_i + k_i D_i`` with
``k_i = -(D_i . w) +/- sqrt((L m_i)^2 - |w - (D_i . w) D_i|^2)``, ``w = O_i - P_{i-1}``.

The arithmetic is ``chain_solver._chain_forward``'s operation for operation (its 3-vector dot
products, ``np.einsum``, add the x and z products first, then y), so the joints are the same bits;
it only skips numpy's call overheads, which cost ~100 times the arithmetic on one frame.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def _dot3(ax, ay, az, bx, by, bz):
    """a . b in np.einsum's order for 3-vectors: (x + z) + y."""
    return (ax * bx + az * bz) + ay * by


@njit(cache=True)
def open_chain_kernel(A, O, D, m, L, J, valid):
    """Fill J (2**n, n, 3) world metres (NaN rows where the branch is absent) and valid (2**n,)."""
    n = O.shape[0]
    nb = 1 << n
    for b in range(nb):
        px, py, pz = A[0], A[1], A[2]
        alive = True
        for i in range(n):
            dx, dy, dz = D[i, 0], D[i, 1], D[i, 2]
            wx, wy, wz = O[i, 0] - px, O[i, 1] - py, O[i, 2] - pz
            dw = _dot3(dx, dy, dz, wx, wy, wz)
            ux, uy, uz = wx - dw * dx, wy - dw * dy, wz - dw * dz
            r = L * m[i]
            disc = r * r - _dot3(ux, uy, uz, ux, uy, uz)
            root = math.sqrt(max(disc, 0.0))
            k = -dw + root if (b >> (n - 1 - i)) & 1 == 0 else -dw + (-root)
            alive = alive and disc >= 0.0 and k > 0.0
            px, py, pz = O[i, 0] + k * dx, O[i, 1] + k * dy, O[i, 2] + k * dz
            J[b, i, 0], J[b, i, 1], J[b, i, 2] = px, py, pz
        valid[b] = alive
        if not alive:
            for i in range(n):
                J[b, i, 0] = J[b, i, 1] = J[b, i, 2] = np.nan


def open_chain(A: np.ndarray, O: np.ndarray, D: np.ndarray, m: np.ndarray, L: float) -> tuple[np.ndarray, np.ndarray]:
    """One frame's open chain: joints (2**n, n, 3) world metres (NaN where absent), valid (2**n,).

    Inputs as in the module docstring, not validated (``chain_solver.solve_open_chain`` is the
    checked entry point): float64 arrays, C-contiguous.
    """
    n = O.shape[0]
    J = np.empty((1 << n, n, 3))
    valid = np.empty(1 << n, dtype=np.bool_)
    open_chain_kernel(A, O, D, m, float(L), J, valid)
    return J, valid
