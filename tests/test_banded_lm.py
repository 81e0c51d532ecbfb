"""Tests of tracker.choose.banded_lm (the banded Cholesky solve per block) and of the Levenberg-Marquardt
built on it (tracker.choose.track_fit.solve) on a problem of its own."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import sparse

from tracker.choose.banded_lm import band_solve
from tracker.choose.track_fit import solve


def _banded_spd(n: int, u: int, seed: int):
    rng = np.random.default_rng(seed)
    B = sparse.diags([rng.normal(size=n - k) for k in range(u + 1)], [-k for k in range(u + 1)])
    return (B @ B.T + 0.1 * sparse.identity(n)).toarray(), rng.normal(size=n)


def _band(A: np.ndarray, u: int) -> np.ndarray:
    """The lower band W (n, u + 1), ``W[i, k] = A[i, i - k]``."""
    n = A.shape[0]
    W = np.zeros((n, u + 1))
    for k in range(u + 1):
        W[k:, k] = np.diagonal(A, -k)
    return W


@pytest.mark.parametrize("n, u", [(1, 0), (7, 2), (200, 15)])
def test_banded_solve_matches_dense(n, u):
    A, b = _banded_spd(n, u, n)
    x, ok = band_solve(_band(A, u), b, np.array([0, n]), np.ones(1, bool))
    assert ok.all()
    np.testing.assert_allclose(x, np.linalg.solve(A, b), rtol=1e-8, atol=1e-10)


def test_blocks_are_solved_on_their_own():
    """Two blocks: each as solved alone; a block not asked for is 0, an indefinite one NaN and not ok."""
    A1, b1 = _banded_spd(9, 3, 1)
    A2, b2 = _banded_spd(6, 3, 2)
    W = np.vstack([_band(A1, 3), _band(A2, 3)])
    b = np.concatenate([b1, b2])
    starts = np.array([0, 9, 15])
    x, ok = band_solve(W, b, starts, np.ones(2, bool))
    assert ok.all()
    alone, _ = band_solve(_band(A2, 3), b2, np.array([0, 6]), np.ones(1, bool))
    assert x[9:].tobytes() == alone.tobytes()
    np.testing.assert_allclose(x[:9], np.linalg.solve(A1, b1), rtol=1e-8)
    x, ok = band_solve(W, b, starts, np.array([False, True]))
    assert list(ok) == [False, True] and np.all(x[:9] == 0)
    W[9, 0] = -1.0
    x, ok = band_solve(W, b, starts, np.ones(2, bool))
    assert list(ok) == [True, False] and np.isnan(x[9:]).all() and np.isfinite(x[:9]).all()


class _Rosenbrock:
    """Two independent Rosenbrock problems as ``track_fit.solve``'s components (dense band, u = 1)."""

    def __init__(self, x0):
        self.theta0, self.C = np.asarray(x0, dtype=float), 2
        self.pcomp, self.rcomp = np.array([0, 0, 1, 1]), np.array([0, 0, 1, 1])
        self.starts, self.solvable = np.array([0, 2, 4]), np.ones(2, bool)

    def residuals(self, x):
        return np.concatenate([[10 * (x[2 * k + 1] - x[2 * k] ** 2), 1 - x[2 * k]] for k in range(2)])

    def normal(self, x, r):
        J = np.zeros((4, 4))
        for k in range(2):
            J[2 * k:2 * k + 2, 2 * k:2 * k + 2] = [[-20 * x[2 * k], 10.0], [-1.0, 0.0]]
        return _band(J.T @ J, 1), J.T @ r

    def costs(self, r):
        return np.bincount(self.rcomp, weights=r * r, minlength=2)


def test_levenberg_marquardt_finds_the_rosenbrock_minimum_per_component():
    x = solve(_Rosenbrock([-1.2, 1.0, 2.0, -1.0]), 200, rtol=1e-15)
    np.testing.assert_allclose(x, [1.0, 1.0, 1.0, 1.0], atol=1e-6)
