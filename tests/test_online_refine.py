"""The online tracker's anisotropic update and learned bones (choose/online_refine;
issue 12): geometry of the covariances, the bone projection, causality, accuracy."""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from oracles import project_bones_numpy

from tracker.choose.bone_gn_kernel import bone_gn
from tracker.choose.online_refine import (
    GN_STEPS,
    MIN_SAMPLES,
    BoneLengths,
    OnlineUpdate,
    joint_covariances,
    lateral_lengths,
    project_bones,
)
from tracker.geometry.camera import Camera
from tracker.geometry.skeleton import BONES
from tracker.io.config import load_config
from tracker.measure.measurement import Measurement
from tracker.run.pipeline import run
from tracker.run.summary import arm_errors_mm, load_reference
from tracker.synthetic.motion import MotionSpec
from tracker.synthetic.rig import RigSpec
from tracker.synthetic.sequence import make_sequence
from tracker.synthetic.writer import write_recording

#: a plausible upper-body pose, world metres (Z up, the cameras 2.5 m away along -Y)
POSE = np.array([[-0.35, 0.0, 1.05], [-0.30, 0.05, 1.30], [-0.18, 0.0, 1.45], [0.18, 0.0, 1.45],
                 [0.30, 0.05, 1.30], [0.35, 0.0, 1.05], [0.0, 0.0, 1.45]])


def _pair(baseline_m: float = 0.1) -> list[Camera]:
    """Two parallel cameras at y = -2.5 m looking along +Y, baseline along X (world -> camera)."""
    R = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])
    K = np.array([[1000.0, 0, 640], [0, 1000.0, 360], [0, 0, 1]])
    cams = []
    for i, x in enumerate((0.0, baseline_m)):
        c = np.array([x, -2.5, 1.3])
        cams.append(Camera(f"c{i}", K, np.zeros(5), R, -R @ c, (1280, 720)))
    return cams


def _meas(cams, joints, fixed_all: bool) -> Measurement:
    uv = np.stack([c.project(joints) for c in cams])
    fixed = joints.copy() if fixed_all else np.full((7, 3), np.nan)
    return Measurement(0, uv, joints[[0, 5]], np.array([0.05, 0.05]), np.full(3, np.nan), float("nan"),
                       np.full((7, 3), np.nan), np.full((7, 3), np.nan), fixed, "chain4")


# ------------------------------------------------------------------ covariances
def test_triangulated_joint_is_uncertain_along_its_depth_and_precise_across():
    """A 10 cm rig at 2.5 m, 5 px: the depth 1-sigma is tens of cm, the lateral one a few mm, and the
    long axis points along the primary ray."""
    cams = _pair(0.1)
    cov = joint_covariances(POSE, _meas(cams, POSE, True), cams, [0, 1], 0, 5.0, 0.05, 0.05)
    assert cov.shape == (7, 3, 3)
    for j in range(7):
        w, v = np.linalg.eigh(cov[j])
        assert 0.1 < np.sqrt(w[-1]) < 0.5           # metres along the depth
        assert np.sqrt(w[0]) < 0.02                 # across the rays
        ray = POSE[j] - cams[0].center
        assert abs(v[:, -1] @ ray / np.linalg.norm(ray)) > 0.95


def test_chain_joint_takes_its_depth_std_along_the_ray_and_nan_joints_the_fallback():
    cams = _pair(0.1)
    joints = POSE.copy()
    joints[4] = np.nan
    cov = joint_covariances(joints, _meas(cams, POSE, False), cams, [0, 1], 0, 2.0, 0.07, 0.3)
    ray = POSE[1] - cams[0].center
    ray /= np.linalg.norm(ray)
    assert ray @ cov[1] @ ray == pytest.approx(0.07 ** 2, rel=0.05)   # elbow: the chain's depth std
    assert ray @ cov[0] @ ray == pytest.approx(0.05 ** 2, rel=0.05)   # wrist: its stereo depth std
    np.testing.assert_allclose(cov[4], np.eye(3) * 0.3 ** 2)
    assert np.all(np.isfinite(cov))


def _covariances_joint_by_joint(joints, meas, cams, primary, px, chain_std, fb):
    """joint_covariances written joint by joint, plainly (the reference of its batched version)."""
    from tracker.geometry.camera import project_views

    x = np.asarray(joints, float)
    out = np.tile(np.eye(3) * fb ** 2, (7, 1, 1))
    ok = np.isfinite(x).all(axis=1)
    uv = np.asarray(meas.uv_px, float)
    _, _, J = project_views(cams, np.where(ok[:, None], x, 0.0), jacobian=True)
    seen = np.isfinite(uv).all(axis=-1).T
    JtJ = np.einsum("jvai,jvak->jvik", J, J) / px ** 2
    fixed = np.isfinite(meas.fixed).all(axis=1)
    for j in np.flatnonzero(ok):
        if fixed[j]:
            info = JtJ[j][seen[j]].sum(axis=0)
        else:
            info = JtJ[j, primary] if seen[j, primary] else np.eye(3) / fb ** 2
            sd = chain_std
            if j in (0, 5) and np.isfinite(meas.wrist_std_m[0 if j == 0 else 1]):
                sd = float(meas.wrist_std_m[0 if j == 0 else 1])
            elif j == 6 and np.isfinite(meas.neck_std_m):
                sd = float(meas.neck_std_m)
            u = x[j] - cams[primary].center
            u = u / max(float(np.linalg.norm(u)), 1e-9)
            info = info + np.outer(u, u) / max(sd, 1e-6) ** 2
        out[j] = np.linalg.inv(info + np.eye(3) * 1e-12)
    return out


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1), st.booleans(), st.integers(0, 3))
def test_joint_covariances_batched_match_joint_by_joint_bit_for_bit(seed, fixed_all, n_hidden):
    """The batched covariances are the per-joint ones' bits: triangulated or chain joints, joints a
    view does not see, NaN joints."""
    rng = np.random.default_rng(seed)
    cams = _pair(0.1 + 0.3 * rng.random())
    joints = POSE + rng.normal(scale=0.03, size=POSE.shape)
    meas = _meas(cams, joints, fixed_all)
    uv = meas.uv_px.copy()
    uv[rng.integers(0, 2, n_hidden), rng.integers(0, 7, n_hidden)] = np.nan   # some unseen keypoints
    meas = dataclasses.replace(meas, uv_px=uv)
    joints[rng.integers(0, 7, n_hidden)] = np.nan
    got = joint_covariances(joints, meas, cams, [0, 1], 0, 5.0, 0.05, 0.3)
    want = _covariances_joint_by_joint(joints, meas, cams, 0, 5.0, 0.05, 0.3)
    assert np.array_equal(got, want)


# ------------------------------------------------------------------ bones
@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(-0.2, 0.2), min_size=21, max_size=21))
def test_lateral_length_never_exceeds_the_bone(offsets):
    joints = POSE + np.reshape(offsets, (7, 3))
    lat = lateral_lengths(joints, np.array([0.0, -2.5, 1.3]))
    full = np.array([np.linalg.norm(joints[a] - joints[b]) for a, b in BONES])
    assert lat.shape == (6,)
    assert np.all(lat <= full + 1e-12)


def test_bone_lengths_need_samples_and_take_the_larger_estimate():
    """Noise-free frames: every estimate is the bone itself. Frames whose depth noise lengthens the
    3D bones by 30 %: the lateral quantile keeps the estimate near the truth."""
    center = np.array([0.0, -2.5, 1.3])
    true = np.array([np.linalg.norm(POSE[a] - POSE[b]) for a, b in BONES])
    bl = BoneLengths(center)
    for _ in range(MIN_SAMPLES - 1):
        bl.add(POSE)
    assert np.all(np.isnan(bl.lengths()))
    bl.add(POSE)
    bl.add(np.full((7, 3), np.nan))      # an empty frame adds nothing
    np.testing.assert_allclose(bl.lengths(), true)
    rng = np.random.default_rng(0)
    noisy = BoneLengths(center)
    ray = (POSE - center) / np.linalg.norm(POSE - center, axis=1, keepdims=True)
    for _ in range(200):
        noisy.add(POSE + rng.normal(0.0, 0.15, (7, 1)) * ray)   # 15 cm along each joint's ray
    assert np.all(np.abs(noisy.lengths() / true - 1.0) < 0.12), noisy.lengths() / true


@settings(max_examples=30, deadline=None)
@given(st.floats(0.8, 1.25), st.floats(1e-4, 1e-1))
def test_project_bones_moves_towards_the_lengths_as_the_covariance_allows(scale, var):
    """Bones scaled from the pose: a loose prior reaches them, the bone error never grows, and a
    tight prior keeps the estimate."""
    true = np.array([np.linalg.norm(POSE[a] - POSE[b]) for a, b in BONES])
    target = true * scale
    out = project_bones(POSE, np.eye(21) * var, target, 0.005)
    got = np.array([np.linalg.norm(out[a] - out[b]) for a, b in BONES])
    assert np.all(np.abs(got - target) <= np.abs(true - target) + 1e-9)
    if var >= 0.05:
        np.testing.assert_allclose(got, target, atol=0.01)
    tight = project_bones(POSE, np.eye(21) * 1e-10, target, 0.005)
    np.testing.assert_allclose(tight, POSE, atol=1e-3)


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 2**32 - 1), st.floats(1e-6, 1e-2), st.sampled_from([(), (0,), (6,), (1, 4)]))
def test_project_bones_agrees_with_the_numpy_oracle(seed, var, hidden):
    """project_bones (its numba Gauss-Newton, Cholesky) and the plain-numpy oracle (LU) agree to
    rounding, with a correlated covariance, joints far from the bones and hidden joints."""
    rng = np.random.default_rng(seed)
    joints = POSE + rng.normal(scale=0.05, size=POSE.shape)
    joints[list(hidden)] = np.nan
    A = rng.normal(size=(21, 21))
    cov = var * (A @ A.T / 21 + np.eye(21))
    bones = np.array([np.linalg.norm(POSE[a] - POSE[b]) for a, b in BONES]) * rng.uniform(0.8, 1.2, 6)
    got = project_bones(joints, cov, bones, 0.01)
    want = project_bones_numpy(joints, cov, bones, 0.01)
    assert np.array_equal(np.isnan(got), np.isnan(joints))
    # not bit for bit: the kernel's Cholesky and its sums in loops round differently from LAPACK's
    # LU and numpy's BLAS products (~1e-15 m)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
    assert np.abs(got - joints)[np.isfinite(joints)].max() > 1e-6   # it did move


def test_project_bones_keeps_the_estimate_where_the_covariance_is_not_psd():
    """A covariance that is not positive semi-definite: the kernel's Cholesky stops at a pivot
    that is not positive, and the estimate comes back unchanged (its cost has no minimum)."""
    rng = np.random.default_rng(3)
    joints = POSE + rng.normal(scale=0.05, size=POSE.shape)
    bones = np.array([np.linalg.norm(POSE[a] - POSE[b]) for a, b in BONES]) * 1.1
    for cov in (-np.eye(21) * 1e-2, np.diag(np.r_[np.full(20, 1e-3), -1e-4])):
        mu, Ci = joints.ravel(), np.linalg.inv(cov + np.eye(21) * 1e-12 * max(np.trace(cov), 1e-12))
        ia, ib = np.array([a for a, _ in BONES]), np.array([b for _, b in BONES])
        assert not bone_gn(mu, Ci, ia, ib, bones, 100.0, GN_STEPS)[1]   # the kernel gives up
        np.testing.assert_array_equal(project_bones(joints, cov, bones, 0.01), joints)


def test_project_bones_keeps_nan_joints_and_nan_bones():
    joints = POSE.copy()
    joints[5] = np.nan
    b = np.array([np.linalg.norm(POSE[a] - POSE[b]) for a, b in BONES]) * 1.1
    out = project_bones(joints, np.eye(21) * 0.01, b, 0.005)
    assert out.shape == (7, 3)
    assert np.all(np.isnan(out[5])) and np.all(np.isfinite(out[:5])) and np.all(np.isfinite(out[6]))
    np.testing.assert_array_equal(project_bones(POSE, np.eye(21), np.full(6, np.nan), 0.01), POSE)
    upd = OnlineUpdate(tuple(_pair()), 0, 0.05)
    np.testing.assert_array_equal(upd.constrain(POSE, np.eye(21)), POSE)   # no bones learned yet


# ------------------------------------------------------------------ through the pipeline
@pytest.fixture(scope="module")
def noisy_narrow(tmp_path_factory):
    """A 90-frame keypoints-only 12 cm stereo recording at 2.5 m with 2 px keypoint noise (the raw
    online candidate is 12 to 15 cm off, mostly along the depth)."""
    seq = make_sequence(RigSpec(baseline_m=0.12, distance_m=2.5), MotionSpec(frames=90), pixel_noise_px=2.0,
                        seed=5)
    return write_recording(seq, tmp_path_factory.mktemp("narrow"), images=False, name="narrow90")


def _online(path, mode: str, refine: bool, frames: int | None = None):
    # the online update alone (the sliding-window fit on top of it: tests/test_online_fit.py)
    cfg = load_config(path, [f"measurements.joints={mode}", f"experimental.online_refine={str(refine).lower()}",
                             "experimental.online_fit=off"])
    res = run(cfg, sink=None, offline=False, images=False, max_frames=frames)
    return res.online, load_reference(cfg, len(res.frames))


@pytest.mark.parametrize("mode", ["all-views", "primary"])
def test_refined_online_estimate_is_closer_to_the_truth_than_the_raw_candidate(noisy_narrow, mode):
    raw, ref = _online(noisy_narrow, mode, False)
    new, _ = _online(noisy_narrow, mode, True)
    assert new.shape == raw.shape == (90, 7, 3)
    e_raw, e_new = np.nanmedian(arm_errors_mm(raw, ref)), np.nanmedian(arm_errors_mm(new, ref))
    assert e_new < 0.75 * e_raw, (e_raw, e_new)   # measured: 153 -> 89 mm all-views, 120 -> 68 primary
    # the refinement places exactly the joints the tracker estimated
    np.testing.assert_array_equal(np.isnan(new), np.isnan(raw))


def test_online_estimate_uses_no_future_frame(noisy_narrow):
    """The first 50 frames of a run stopped at frame 50 equal those of the whole run: what comes
    after frame t does not change (b) at t (past the 30-frame warm-up, its only look-ahead)."""
    whole, _ = _online(noisy_narrow, "all-views", True)
    part, _ = _online(noisy_narrow, "all-views", True, frames=50)
    assert part.shape == (50, 7, 3)
    np.testing.assert_array_equal(part, whole[:50])


@settings(max_examples=80, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 300), st.sampled_from([0.0, 10.0, 25.0, 50.0, 90.0, 100.0]),
       st.floats(0.0, 0.9))
def test_nan_percentile_columns_is_numpys_nanpercentile(seed, n, q, nan_frac):
    from tracker.choose.online_refine import nan_percentile_columns

    rng = np.random.default_rng(seed)
    a = rng.normal(0.3, 0.05, (n, 6))
    a[rng.random((n, 6)) < nan_frac] = np.nan
    a[:, 0] = np.nan  # a column without a value
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        want = np.nanpercentile(a, q, axis=0)
    np.testing.assert_array_equal(nan_percentile_columns(a, q), want)
