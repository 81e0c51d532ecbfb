"""Tests of tracker.choose.refine, the per-frame refinement (``track_fit`` with the prior form): least
squares lowers the error of a noisy chosen candidate, and it ends where the scipy oracle of the same
residuals (tests/fit_oracle.py, the removed ``refine_frame``) ends."""

from __future__ import annotations

import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fit_oracle import refine_frame_oracle, refinement_problem
from tracker.choose.refine import SPLIT_MIN_FRAMES, bones6, depth_arrays, refine_frames
from tracker.errors import InputError
from tracker.geometry.camera import Camera
from tracker.geometry.skeleton import BONES, Joint, Proportions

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


BONE = Proportions().chain_m() * L_TRUE
PRIOR_STD = 0.03
PRIOR_COV = np.tile(np.eye(3) * PRIOR_STD ** 2, (7, 1, 1))


def _depth(terms_per_frame, cam=CAMS[0]):
    """(T, 7) depth and 1-sigma of per-frame (joint, camera, depth, std) terms."""
    return depth_arrays(terms_per_frame, cam)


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
    n = 30
    sk, uv, x0, prior, terms = [], [], [], [], []
    for _ in range(n):
        s, u, x = frame(rng, cams)
        terms.append([(0, cams[0], cams[0].depth(s[0]) + rng.normal(0, 0.02), 0.02),
                      (5, cams[0], cams[0].depth(s[5]) + rng.normal(0, 0.02), 0.02)])
        p = s + rng.normal(0, 0.03, (7, 3))
        p[6] = 0.5 * (p[2] + p[3])
        sk.append(s), uv.append(u), x0.append(x), prior.append(p)
    sk, uv, x0, prior = map(np.array, (sk, uv, x0, prior))
    z, zs = _depth(terms, cams[0])
    t0 = time.process_time()   # CPU time: the wall clock also measures the shared machine's other jobs
    out = refine_frames(x0, cams, uv, 2.0, BONE, 0.01, cams[0], z, zs, prior, PRIOR_COV)
    ms = (time.process_time() - t0) / n * 1e3
    assert out.shape == (n, 7, 3)
    assert np.allclose(out[:, 6], 0.5 * (out[:, 2] + out[:, 3]))
    raw, ref = (np.linalg.norm(a - sk, axis=2).mean(axis=1) for a in (x0, out))
    braw, bref = (np.array([np.abs(bone_err(p)).max() for p in a]) for a in (x0, out))
    assert np.mean(ref) < 0.7 * np.mean(raw), (np.mean(ref), np.mean(raw))
    assert np.median(bref) < 0.02 and np.median(bref) < 0.5 * np.median(braw)
    assert ms < 40.0   # about 1 ms a frame on a quiet machine; generous for the shared one


def test_without_prior_and_with_occluded_arm():
    rng = np.random.default_rng(7)
    sk, uv, x0 = frame(rng, CAMS)
    x0[3:6] = np.nan           # left arm not estimated
    uv[:, 3:6] = np.nan
    z, zs = _depth([[(0, CAMS[0], CAMS[0].depth(sk[0]), 0.01), (6, CAMS[0], CAMS[0].depth(sk[6]), 0.01)]])
    out = refine_frames(x0[None], CAMS, uv[None], 2.0, BONE, 0.01, CAMS[0], z, zs)[0]
    assert np.isnan(out[3:6]).all()
    assert np.isfinite(out[[0, 1, 2, 6]]).all()
    assert np.linalg.norm(out[[0, 1, 2, 6]] - sk[[0, 1, 2, 6]], axis=1).mean() < \
        np.linalg.norm(x0[[0, 1, 2, 6]] - sk[[0, 1, 2, 6]], axis=1).mean()
    # the half shoulder bone R shoulder - N is kept
    assert abs(np.linalg.norm(out[2] - out[6]) - BONE[2] / 2) < 0.02
    # a joint missing from x0 but present in the prior gets refined from the prior
    out2 = refine_frames(x0[None], CAMS, uv[None], 2.0, BONE, 0.01, CAMS[0], z, zs, sk[None],
                         np.tile(np.eye(3) * 1e-4, (7, 1, 1)))[0]
    assert np.isfinite(out2).all()
    assert np.allclose(out2[6], 0.5 * (out2[2] + out2[3]))


@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 10_000))
def test_exact_data_is_a_fixed_point(seed):
    rng = np.random.default_rng(seed)
    sk = skeleton(rng)
    uv = np.stack([c.project(sk) for c in CAMS])
    z, zs = _depth([[(0, CAMS[0], CAMS[0].depth(sk[0]), 0.01)]])
    out = refine_frames(sk[None], CAMS, uv[None], 1.0, BONE, 0.01, CAMS[0], z, zs, sk[None],
                        np.tile(np.eye(3) * 1e-4, (7, 1, 1)), loss="soft_l1_each")[0]
    assert np.abs(out - sk).max() < 1e-6


def test_bad_inputs_raise():
    sk = skeleton(np.random.default_rng(0))[None]
    uv = np.stack([c.project(sk[0]) for c in CAMS])[None]
    with pytest.raises(InputError, match="uv_px"):
        refine_frames(sk, CAMS, uv[:, :1], 1.0, BONE, 0.01)
    with pytest.raises(InputError, match="x0"):
        refine_frames(sk[:, :6], CAMS, uv, 1.0, BONE, 0.01)
    with pytest.raises(InputError, match="pixel_std_px"):
        refine_frames(sk, CAMS, uv, 0.0, BONE, 0.01)
    with pytest.raises(InputError, match="prior_cov"):
        refine_frames(sk, CAMS, uv, 1.0, BONE, 0.01, prior_mean=sk)
    with pytest.raises(InputError, match="prior_cov"):
        refine_frames(sk, CAMS, uv, 1.0, BONE, 0.01, prior_mean=sk, prior_cov=np.eye(21))
    with pytest.raises(InputError, match="loss"):
        refine_frames(sk, CAMS, uv, 1.0, BONE, 0.01, loss="huber")
    with pytest.raises(InputError, match="same camera"):
        depth_arrays([[(0, CAMS[1], 3.0, 0.01)]], CAMS[0])


def problems(T: int, seed: int):
    """T frames with detector-like errors: 2 px noise, a bias of 3 px per view and joint, one
    point in eight 15-40 px off (a wrong limb), a joint missing from the chosen pose now and then
    (filled from the prior), a view that misses a joint, and wrist depths 3 cm off with their
    1-sigma. Returns (x0 (T, 7, 3), uv (T, 2, 7, 2), depth terms per frame, prior (T, 7, 3))."""
    rng = np.random.default_rng(seed)
    bias = rng.normal(0, 3.0, (2, 7, 2))
    X, U, Dm, Pm = [], [], [], []
    for t in range(T):
        sk, uv, x0 = frame(rng, CAMS, px_noise=2.0)
        uv = uv + bias
        off = rng.random((2, 7)) < 1 / 8
        uv[off] += rng.uniform(15, 40, (int(off.sum()), 1)) * rng.choice([-1, 1], (int(off.sum()), 2))
        if t % 5 == 1:
            uv[1, rng.integers(0, 7)] = np.nan
        prior = sk + rng.normal(0, 0.02, (7, 3))
        if t % 7 == 3:
            x0[rng.choice([Joint.L_WRIST, Joint.L_ELBOW])] = np.nan
        depth = [(j, CAMS[0], float(CAMS[0].depth(sk[j])) + rng.normal(0, 0.03), 0.03)
                 for j in (Joint.R_WRIST, Joint.L_WRIST) if rng.random() < 0.8]
        X.append(x0), U.append(uv), Dm.append(depth), Pm.append(prior)
    return np.array(X), np.array(U), Dm, np.array(Pm)


@pytest.mark.parametrize("loss, f_scale", [("soft_l1_each", 3.0), ("linear", 1.0)])
def test_refinement_ends_where_the_scipy_oracle_does(loss, f_scale):
    """Every frame at the oracle's converged cost (scipy "trf" on the same residuals, 200 evaluations)
    or lower, to 1e-9 relative, and within 0.1 mm of its solution (the median within 10 micrometres;
    scipy stops at a relative cost change of 1e-8 and the cost is flat along some directions, e.g. an
    elbow around its shoulder-wrist axis)."""
    T = 40
    x0, uv, depth, prior = problems(T, seed=11)
    z, zs = _depth(depth)
    args = (CAMS, uv, 1.5, BONE, 0.02, CAMS[0], z, zs, prior, PRIOR_COV)
    got = refine_frames(x0, *args, loss=loss, f_scale=f_scale)
    assert got.shape == (T, 7, 3)
    want = np.stack([refine_frame_oracle(x0[t], CAMS, uv[t], 1.5, BONE, 0.02, CAMS[0], z[t], zs[t], prior[t],
                                         PRIOR_COV, loss, f_scale) for t in range(T)])
    assert np.array_equal(np.isnan(got), np.isnan(want))
    dist = np.nanmax(np.abs(got - want), axis=(1, 2))
    assert dist.max() < 1e-4 and np.median(dist) < 1e-5, dist
    pb = refinement_problem(x0, *args, loss=loss, f_scale=f_scale)
    c_got, c_want, c_start = (pb.costs(pb.residuals(th)) for th in (pb.theta_of(got), pb.theta_of(want), pb.theta0))
    assert np.all(c_got <= c_want * (1 + 1e-9)), (c_got - c_want) / c_want
    assert np.median(c_got / c_start) < 0.8          # the starts were far from the minimum: the test has teeth


def test_frames_without_a_problem_keep_their_start():
    """No joint at all: NaN; fewer residuals than unknowns (no pixel, no prior, only bones): the
    start (N the shoulders' midpoint), as the oracle returns it."""
    x0, uv, depth, prior = problems(3, seed=2)
    x0[0] = np.nan                           # nothing to refine
    uv[1] = np.nan                           # frame 1: no pixel in any view
    z, zs = _depth([[], [], depth[2]])
    got = refine_frames(x0, CAMS, uv, 1.5, BONE, 0.02, CAMS[0], z, zs)
    assert np.all(np.isnan(got[0]))
    want1 = refine_frame_oracle(x0[1], CAMS, uv[1], 1.5, BONE, 0.02)
    assert np.array_equal(got[1], want1, equal_nan=True)
    want2 = refine_frame_oracle(x0[2], CAMS, uv[2], 1.5, BONE, 0.02, CAMS[0], z[2], zs[2])
    assert np.nanmax(np.abs(got[2] - want2)) < 2e-5


def test_halves_through_a_forked_map_give_the_one_batch_result():
    """``map_fn`` (``run.fork_map``, as the offline pass passes it): the two halves of the frames, the
    second in a forked child, end bit for bit where the one batch ends (each frame is its own problem)."""
    from tracker.run.fork_map import fork_map

    T = 2 * SPLIT_MIN_FRAMES + 3
    x0, uv, depth, prior = problems(T, seed=5)
    z, zs = _depth(depth)
    kw = dict(prior_mean=prior, prior_cov=PRIOR_COV, loss="soft_l1_each", f_scale=3.0)
    calls = []

    def halves(fn, items):
        calls.append(len(items))
        return fork_map(fn, items, min_items=2)

    one = refine_frames(x0, CAMS, uv, 1.5, BONE, 0.02, CAMS[0], z, zs, **kw)
    two = refine_frames(x0, CAMS, uv, 1.5, BONE, 0.02, CAMS[0], z, zs, map_fn=halves, **kw)
    assert calls == [2]
    assert one.tobytes() == two.tobytes()
    # below twice the split size the one batch runs, map_fn unused
    few = refine_frames(x0[:20], CAMS, uv[:20], 1.5, BONE, 0.02, CAMS[0], z[:20], zs[:20], map_fn=halves,
                        **{**kw, "prior_mean": prior[:20]})
    assert calls == [2] and np.isfinite(few).any()
