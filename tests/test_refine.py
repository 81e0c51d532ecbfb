"""Tests of tracker.choose.refine: least squares lowers the error of a noisy chosen candidate."""

from __future__ import annotations

import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tracker.choose.refine import bones6, refine_frame
from tracker.errors import InputError
from tracker.geometry.camera import Camera
from tracker.geometry.skeleton import BONES, Proportions

L_TRUE = 0.95
F_PX = 800.0


def _look(center: np.ndarray, target: np.ndarray, name: str, k1: float = 0.0) -> Camera:
    """RDF camera at center looking at target (world Y up is -y of the image)."""
    z = (target - center) / np.linalg.norm(target - center)
    x = np.cross([0.0, 1.0, 0.0], z)  # world y is "down" here, as in the camera frame of the origin camera
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    K = np.array([[F_PX, 0, 320.0], [0, F_PX, 240.0], [0, 0, 1]])
    return Camera(name, K, np.array([k1, 0, 0, 0, 0.0]), R, -R @ center, (640, 480))


def skeleton(rng: np.random.Generator) -> np.ndarray:
    """(7, 3) a random arm pose with bones exactly L * m, about 3 m in front of the origin."""
    m = Proportions().chain_m() * L_TRUE
    N = np.array([0.0, 0.0, 3.0]) + rng.normal(0, 0.05, 3)
    yaw = rng.uniform(-0.4, 0.4)
    half = 0.5 * m[2] * np.array([np.cos(yaw), 0.0, -np.sin(yaw)])
    SR, SL = N - half, N + half

    def unit(v):
        return v / np.linalg.norm(v)
    ER = SR + m[1] * unit(rng.normal([-0.3, 0.8, -0.3], 0.3))
    EL = SL + m[3] * unit(rng.normal([0.3, 0.8, -0.3], 0.3))
    WR = ER + m[0] * unit(rng.normal([0.2, 0.0, -0.8], 0.4))
    WL = EL + m[4] * unit(rng.normal([-0.2, 0.0, -0.8], 0.4))
    return np.stack([WR, ER, SR, SL, EL, WL, N])


CAMS = (_look(np.zeros(3), np.array([0, 0, 3.0]), "c0", k1=-0.05),
        _look(np.array([2.1, 0, 0.9]), np.array([0, 0, 3.0]), "c1"))


def frame(rng, cams, px_noise=2.0, depth_err=0.04, lateral=0.005):
    """truth, noisy pixels (V, 7, 2), and a 'chosen candidate': the truth moved along the
    primary rays by depth_err (the chain's depth error) plus lateral noise."""
    sk = skeleton(rng)
    uv = np.stack([c.project(sk) for c in cams]) + rng.normal(0, px_noise, (len(cams), 7, 2))
    ray = sk - cams[0].center
    ray /= np.linalg.norm(ray, axis=1, keepdims=True)
    x0 = sk + ray * rng.normal(0, depth_err, (7, 1)) + rng.normal(0, lateral, (7, 3))
    x0[6] = 0.5 * (x0[2] + x0[3])
    return sk, uv, x0


def bone_err(P):
    b = bones6(Proportions().chain_m() * L_TRUE)
    return np.array([np.linalg.norm(P[a] - P[c]) for a, c in BONES]) - b


def test_bones6_layouts():
    m = Proportions().chain_m()
    assert np.allclose(bones6(m), [m[0], m[1], m[2] / 2, m[2] / 2, m[3], m[4]])
    assert np.allclose(bones6(bones6(m)), bones6(m))
    with pytest.raises(InputError, match="bone_m"):
        bones6(np.ones(4))


@pytest.mark.parametrize("views", [1, 2])
def test_refinement_lowers_error_and_keeps_bones(views):
    rng = np.random.default_rng(views)
    cams = CAMS[:views]
    bl = Proportions().chain_m() * L_TRUE
    raw, ref, braw, bref = [], [], [], []
    t0 = time.process_time()   # CPU time: the wall clock also measures the shared machine's other jobs
    n = 30
    for _ in range(n):
        sk, uv, x0 = frame(rng, cams)
        depth = [(0, cams[0], cams[0].depth(sk[0]) + rng.normal(0, 0.02), 0.02),
                 (5, cams[0], cams[0].depth(sk[5]) + rng.normal(0, 0.02), 0.02)]
        prior = sk + rng.normal(0, 0.03, (7, 3))
        prior[6] = 0.5 * (prior[2] + prior[3])
        out = refine_frame(x0, cams, uv[:, :, :], 2.0, bl, 0.01, depth, prior, np.eye(21) * 0.03 ** 2)
        assert out.shape == (7, 3)
        assert np.allclose(out[6], 0.5 * (out[2] + out[3]))
        raw.append(np.linalg.norm(x0 - sk, axis=1).mean())
        ref.append(np.linalg.norm(out - sk, axis=1).mean())
        braw.append(np.abs(bone_err(x0)).max())
        bref.append(np.abs(bone_err(out)).max())
    ms = (time.process_time() - t0) / n * 1e3
    assert np.mean(ref) < 0.7 * np.mean(raw), (np.mean(ref), np.mean(raw))
    assert np.median(bref) < 0.02 and np.median(bref) < 0.5 * np.median(braw)
    assert ms < 40.0   # a few ms on a quiet machine; generous for the shared one


def test_without_prior_and_with_occluded_arm():
    rng = np.random.default_rng(7)
    sk, uv, x0 = frame(rng, CAMS)
    x0[3:6] = np.nan           # left arm not estimated
    uv[:, 3:6] = np.nan
    bl = Proportions().chain_m() * L_TRUE
    depth = [(0, CAMS[0], CAMS[0].depth(sk[0]), 0.01), (6, CAMS[0], CAMS[0].depth(sk[6]), 0.01)]
    out = refine_frame(x0, CAMS, uv, 2.0, bl, 0.01, depth)
    assert np.isnan(out[3:6]).all()
    assert np.isfinite(out[[0, 1, 2, 6]]).all()
    assert np.linalg.norm(out[[0, 1, 2, 6]] - sk[[0, 1, 2, 6]], axis=1).mean() < \
        np.linalg.norm(x0[[0, 1, 2, 6]] - sk[[0, 1, 2, 6]], axis=1).mean()
    # the half shoulder bone R shoulder - N is kept
    assert abs(np.linalg.norm(out[2] - out[6]) - bl[2] / 2) < 0.02
    # a joint missing from x0 but present in the prior gets refined from the prior
    prior = sk.copy()
    out2 = refine_frame(x0, CAMS, uv, 2.0, bl, 0.01, depth, prior, np.tile(np.eye(3) * 1e-4, (7, 1, 1)))
    assert np.isfinite(out2).all()
    assert np.allclose(out2[6], 0.5 * (out2[2] + out2[3]))


@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 10_000))
def test_exact_data_is_a_fixed_point(seed):
    rng = np.random.default_rng(seed)
    sk = skeleton(rng)
    uv = np.stack([c.project(sk) for c in CAMS])
    out = refine_frame(sk, CAMS, uv, 1.0, Proportions().chain_m() * L_TRUE, 0.01,
                       [(0, CAMS[0], CAMS[0].depth(sk[0]), 0.01)], sk, np.eye(21) * 1e-4)
    assert np.abs(out - sk).max() < 1e-6


def test_bad_inputs_raise():
    sk = skeleton(np.random.default_rng(0))
    uv = np.stack([c.project(sk) for c in CAMS])
    bl = Proportions().chain_m()
    with pytest.raises(InputError, match="uv_px"):
        refine_frame(sk, CAMS, uv[:1], 1.0, bl, 0.01)
    with pytest.raises(InputError, match="x0"):
        refine_frame(sk[:6], CAMS, uv, 1.0, bl, 0.01)
    with pytest.raises(InputError, match="pixel_std_px"):
        refine_frame(sk, CAMS, uv, 0.0, bl, 0.01)
    with pytest.raises(InputError, match="prior_cov"):
        refine_frame(sk, CAMS, uv, 1.0, bl, 0.01, (), sk, None)
    with pytest.raises(InputError, match="prior_cov"):
        refine_frame(sk, CAMS, uv, 1.0, bl, 0.01, (), sk, np.eye(20))
