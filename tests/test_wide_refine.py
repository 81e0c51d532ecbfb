"""Tests of benchmarks/wide_refine.py's per view-joint scaled refinement (the variants of issue 12's
"never worse" look): with uniform scales it is the product's refinement (``refine.refine_frames``, soft-l1
on every residual), and its per-residual soft_l1 loss is scipy's."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT / "benchmarks"))

wide_refine = pytest.importorskip("wide_refine")

from test_refine import CAMS, L_TRUE, frame  # noqa: E402

from tracker.choose.refine import depth_arrays, refine_frames  # noqa: E402
from tracker.geometry.skeleton import Proportions  # noqa: E402


@settings(max_examples=20, deadline=None)
@given(z=st.lists(st.floats(0.0, 1e4), min_size=1, max_size=20), c=st.floats(0.1, 50.0))
def test_per_residual_soft_l1_is_scipys(z, c):
    z = np.array(z)
    rho = wide_refine._soft_l1_per_residual(np.full(z.size, c))(z)
    u = z / c ** 2
    assert rho.shape == (3, z.size)
    assert np.allclose(rho[0], 2 * c ** 2 * (np.sqrt(1 + u) - 1))
    assert np.allclose(rho[1], 1 / np.sqrt(1 + u))
    assert np.allclose(rho[2], -0.5 / (c ** 2 * (1 + u) ** 1.5))
    lin = wide_refine._soft_l1_per_residual(np.full(z.size, np.inf))(z)
    assert np.allclose(lin, np.stack([z, np.ones_like(z), np.zeros_like(z)]))


def _inputs(seed):
    rng = np.random.default_rng(seed)
    sk, uv, x0 = frame(rng, CAMS)
    bl = Proportions().chain_m() * L_TRUE
    prior = sk + rng.normal(0, 0.03, (7, 3))
    prior[6] = 0.5 * (prior[2] + prior[3])
    return sk, uv, x0, bl, prior, np.tile(np.eye(3) * 0.03 ** 2, (7, 1, 1))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_uniform_scales_are_the_product_refinement(seed):
    sk, uv, x0, bl, prior, cov = _inputs(seed)
    depth = [(0, CAMS[0], CAMS[0].depth(sk[0]), 0.02)]
    z, zs = depth_arrays([depth], CAMS[0])
    ref = refine_frames(x0[None], CAMS, uv[None], 2.0, bl, 0.01, CAMS[0], z, zs, prior[None], cov,
                        loss="soft_l1_each", f_scale=3.0)[0]
    s = np.full((2, 7), 2.0)
    out = wide_refine.scaled_frame(x0, CAMS, uv, s, 3 * s, bl, 0.01, depth, prior, cov, 3.0)
    assert out.shape == (7, 3)
    assert np.abs(out - ref).max() < 1e-4   # metres: scipy's budget against the product's convergence


def test_wide_scale_on_a_bad_view_follows_the_good_one():
    sk, uv, x0, bl, prior, cov = _inputs(5)
    uv = uv.copy()
    uv[1, 1] += [60.0, -40.0]             # view 1's right elbow far off (a biased detector)
    tight = np.full((2, 7), 2.0)
    wide = tight.copy()
    wide[1, 1] = 40.0                     # its measured scale says so
    a = wide_refine.scaled_frame(x0, CAMS, uv, tight, 3 * tight, bl, 0.01, [], prior, cov, np.inf)
    b = wide_refine.scaled_frame(x0, CAMS, uv, wide, 3 * wide, bl, 0.01, [], prior, cov, np.inf)
    # view 0's reprojection of that elbow is kept tighter, and the elbow is closer to the truth
    r_a = np.linalg.norm(CAMS[0].project(a[1]) - uv[0, 1])
    r_b = np.linalg.norm(CAMS[0].project(b[1]) - uv[0, 1])
    assert r_b < r_a
    assert np.linalg.norm(b[1] - sk[1]) < np.linalg.norm(a[1] - sk[1])
