"""benchmarks/detector_bias.py's fit with the detector's bias as unknowns: where the bones make a
planted constant 2D bias identifiable (rigid bones, arms turning widely, a wide pair), it finds it to
within a few pixels and lowers the joints' error.
So its negative result on the shared recording (benchmarks/README.md, "Session 12") is the data's,
not the fit's."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT / "benchmarks"))

detector_bias = pytest.importorskip("detector_bias")

from test_refine import CAMS  # noqa: E402

T = 80
FOREARM, UPPER, WIDTH = 0.26, 0.30, 0.36


def _unit(a, b):
    """(T, 3) unit vectors at azimuth ``a`` and elevation ``b`` (T,) radians, camera-like axes."""
    return np.stack([np.cos(b) * np.cos(a), np.sin(b), np.cos(b) * np.sin(a)], axis=-1)


def _chain() -> np.ndarray:
    """(T, 6, 3) RWrist..LWrist with rigid bones, arms swinging over about 90 degrees, 3 m away."""
    t = np.linspace(0.0, 2.0 * np.pi, T)
    mid = np.stack([0.1 * np.sin(t), np.full(T, -0.2), 3.0 + 0.1 * np.cos(t)], axis=-1)
    side = _unit(0.3 * np.sin(0.5 * t), np.zeros(T))
    rs, ls = mid - 0.5 * WIDTH * side, mid + 0.5 * WIDTH * side
    re = rs + UPPER * _unit(np.pi + 0.8 * np.sin(t), 0.9 * np.cos(t))
    rw = re + FOREARM * _unit(np.pi + 1.0 * np.cos(1.3 * t), 0.8 * np.sin(t))
    le = ls + UPPER * _unit(0.7 * np.cos(t), 0.9 * np.sin(t))
    lw = le + FOREARM * _unit(1.1 * np.sin(1.2 * t), 0.7 * np.cos(t))
    return np.stack([rw, re, rs, ls, le, lw], axis=1)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_a_planted_bias_is_found_where_the_bones_identify_it(seed):
    X = _chain()
    rng = np.random.default_rng(seed)
    planted = np.zeros((2, 6, 2))
    planted[0, 1] = (9.0, -6.0)     # view 0's right elbow
    planted[1, 4] = (-7.0, 8.0)     # view 1's left elbow
    uv = [c.project(X.reshape(-1, 3)).reshape(T, 6, 2) + planted[i] + rng.normal(0, 0.3, (T, 6, 2))
          for i, c in enumerate(CAMS)]
    kw = dict(pixel=0.5, bone_std=0.003, accel=0.05)
    Xb, b, bones = detector_bias.bias_fit(list(CAMS), uv, sbias=20.0, **kw)
    X0, b0, _ = detector_bias.bias_fit(list(CAMS), uv, sbias=0.0, **kw)
    assert Xb.shape == (T, 6, 3) and b.shape == (2, 6, 2) and bones.shape == (3,)
    assert np.all(b0 == 0.0)                                   # no bias unknowns
    err = lambda P: float(np.median(np.linalg.norm(P[:, 1:5] - X[:, 1:5], axis=-1)))  # noqa: E731
    # without the bias unknowns the fit is about 20 mm off; with them 6-17 mm over these draws: even
    # here, with 0.3 px noise, part of a bias looks like a pose
    assert err(Xb) < 0.9 * err(X0), (err(Xb), err(X0))         # metres
    assert np.abs(b - planted).max() < 4.0, np.round(b, 1)    # pixels, of biases about 11 px long
    assert np.allclose(bones, (FOREARM, UPPER, WIDTH), atol=0.015)
