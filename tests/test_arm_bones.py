"""Primary mode's measured arm bones (measure.arm_bones) and the inner joints' stereo depth cost
(measure.joint_stereo), issue 12 / 13."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tracker.geometry.skeleton import Joint
from tracker.measure.arm_bones import arm_samples, estimate_arm_bones, upper_arms_at, upper_arms_by_sample
from tracker.measure.joint_stereo import joint_depth_costs, stereo_points
from tracker.synthetic.motion import MotionSpec
from tracker.synthetic.rig import RigSpec
from tracker.synthetic.sequence import make_sequence
from tracker.types import FrameCandidates


def _arms(f: float, u: float, n: int, seed: int) -> tuple[np.ndarray, ...]:
    """n exact (wrist, elbow ray, shoulder) samples of an arm with forearm f and upper arm u (metres),
    posed at random 2-3 m in front of a camera at the origin looking along +z."""
    rng = np.random.default_rng(seed)
    S = np.c_[rng.uniform(-0.3, 0.3, n), rng.uniform(-0.3, 0.3, n), rng.uniform(2.0, 3.0, n)]

    def unit(k):
        v = rng.normal(size=(k, 3))
        return v / np.linalg.norm(v, axis=1, keepdims=True)
    E = S + u * unit(n)
    W = E + f * unit(n)
    D = E / np.linalg.norm(E, axis=1, keepdims=True)
    return W, np.zeros((n, 3)), D, S


@settings(max_examples=25, deadline=None)
@given(st.floats(0.20, 0.38), st.floats(0.20, 0.38), st.integers(0, 10_000))
def test_noise_free_arms_give_their_bones(f, u, seed):
    W, O, D, S = _arms(f, u, 60, seed)
    got = estimate_arm_bones(W, O, D, S)
    assert got is not None
    assert got.forearm_m == pytest.approx(f, abs=1.5e-3)
    assert got.upper_arm_m == pytest.approx(u, abs=1.5e-3)
    assert got.n_samples == 60
    assert got.support > 0.95


def test_the_true_forearm_gives_each_sample_its_upper_arm():
    W, O, D, S = _arms(0.26, 0.29, 30, 1)
    u = upper_arms_at(0.26, W, O, D, S)
    # each sample gives the true upper arm at one of its (up to) two elbow points
    assert np.sum(np.abs(u - 0.29) < 1e-9) == 30
    assert upper_arms_at(0.001, W, O, D, S).size == 0     # a sphere that misses every ray


def test_too_few_samples_or_loose_ends_give_none():
    W, O, D, S = _arms(0.26, 0.29, 60, 2)
    assert estimate_arm_bones(W[:30], O[:30], D[:30], S[:30]) is None          # min_samples 40
    assert estimate_arm_bones(W[:30], O[:30], D[:30], S[:30], min_samples=30) is not None
    tight, loose = np.full(60, 0.01), np.full(60, 0.05)                       # the wrists' depth 1-sigma
    assert estimate_arm_bones(W, O, D, S, tight) is not None
    assert estimate_arm_bones(W, O, D, S, loose) is None                       # a narrow rig's wrists
    assert estimate_arm_bones(W, O, D, S, loose, max_end_std_m=0.06) is not None
    rng = np.random.default_rng(3)
    junk = estimate_arm_bones(W, O, D, S + rng.normal(0.0, 0.15, S.shape))    # shoulders 15 cm off
    assert junk is not None and junk.support < 0.5


def _folded_arms(f: float, u: float, n: int, seed: int) -> tuple[np.ndarray, ...]:
    """n exact samples of an arm with forearm f and upper arm u (metres, u <= f) posed so that the
    wrist and the shoulder project to the same point of the elbow ray (the wrist about as deep as
    the shoulder along the ray, as a person facing the camera holds it): the sphere of radius f
    cuts the ray twice, and both elbow points give the same upper arm u."""
    rng = np.random.default_rng(seed)

    def unit(k):
        v = rng.normal(size=(k, 3))
        return v / np.linalg.norm(v, axis=1, keepdims=True)
    S = np.c_[rng.uniform(-0.3, 0.3, n), rng.uniform(-0.3, 0.3, n), rng.uniform(2.0, 3.0, n)]
    a = unit(n)
    E = S - u * a
    D = E / np.linalg.norm(E, axis=1, keepdims=True)
    c = u * np.einsum("ij,ij->i", a, D) / f           # D.(W - E) = D.(S - E); |c| <= u / f <= 1
    w = unit(n)
    w -= np.einsum("ij,ij->i", w, D)[:, None] * D
    w /= np.linalg.norm(w, axis=1, keepdims=True)
    W = E + f * (c[:, None] * D + np.sqrt(1.0 - c * c)[:, None] * w)
    return W, np.zeros((n, 3)), D, S


def test_upper_arms_by_sample_are_the_upper_arms_at_a_forearm():
    W, O, D, S = _arms(0.26, 0.29, 30, 4)
    by = upper_arms_by_sample(0.26, W, O, D, S)
    assert by.shape == (30, 2)
    np.testing.assert_array_equal(by.T.reshape(-1)[np.isfinite(by.T.reshape(-1))], upper_arms_at(0.26, W, O, D, S))
    assert np.all(np.nanmin(np.abs(by - 0.29), axis=1) < 1e-9)     # each sample: the truth at one point
    assert np.isnan(upper_arms_by_sample(0.001, W, O, D, S)).all()


def test_support_counts_a_sample_once_when_both_elbow_points_agree():
    """Issue 26: "138 % agree". Both elbow points of a folded arm give the same upper arm; they were
    counted as two agreeing samples against the n samples (here 200 %)."""
    W, O, D, S = _folded_arms(0.24, 0.22, 60, 0)
    by = upper_arms_by_sample(0.24, W, O, D, S)
    assert np.all(np.abs(by - 0.22) < 1e-9)                         # both points: the true upper arm
    got = estimate_arm_bones(W, O, D, S)
    assert got is not None and got.n_samples == 60
    assert got.support == 1.0
    # half folded, half the usual poses of the same (small) person, and the true bones are found
    W2, O2, D2, S2 = (np.concatenate(p) for p in zip(_arms(0.21, 0.20, 60, 1), _folded_arms(0.21, 0.20, 60, 2)))
    got = estimate_arm_bones(W2, O2, D2, S2)
    assert got.forearm_m == pytest.approx(0.21, abs=1.5e-3) and got.upper_arm_m == pytest.approx(0.20, abs=1.5e-3)
    assert got.n_samples == 120 and got.support == 1.0


@settings(max_examples=60, deadline=None)
@given(f=st.floats(0.15, 0.45), u=st.floats(0.15, 0.45), n_usual=st.integers(0, 60), n_folded=st.integers(0, 60),
       n_junk=st.integers(0, 60), n_missing=st.integers(0, 5), copies=st.integers(1, 3), seed=st.integers(0, 10_000))
def test_support_is_a_share_of_the_samples(f, u, n_usual, n_folded, n_junk, n_missing, copies, seed):
    """Whatever the samples (bones far from the defaults, folded arms, outliers, NaN rows, the
    whole set duplicated), support is the share of the n_samples samples that agree: in [0, 1],
    a whole number of samples, and the same share of a set repeated ``copies`` times."""
    rng = np.random.default_rng(seed)
    f_fold, u_fold = max(f, u), min(f, u)                            # the folded pose needs u <= f
    parts = [_arms(f, u, n_usual, seed), _folded_arms(f_fold, u_fold, n_folded, seed + 1)]
    junk = _arms(f, u, n_junk, seed + 2)
    parts.append((junk[0] + rng.normal(0.0, 0.2, junk[0].shape), junk[1], junk[2],
                  junk[3] + rng.normal(0.0, 0.2, junk[3].shape)))
    parts.append(tuple(np.full((n_missing, 3), np.nan) for _ in range(4)))
    W, O, D, S = (np.concatenate(p) for p in zip(*parts))
    n = len(W)
    got = estimate_arm_bones(W, O, D, S)
    if n < 40:
        assert got is None
        return
    if got is None:                       # no forearm of the grid cuts any elbow ray
        return
    assert got.n_samples == n
    assert 0.0 <= got.support <= 1.0
    k = got.support * got.n_samples
    assert k == pytest.approx(round(k), abs=1e-6)
    if copies > 1:
        rep = estimate_arm_bones(*(np.tile(a, (copies, 1)) for a in (W, O, D, S)))
        assert rep is not None and rep.n_samples == copies * n and 0.0 <= rep.support <= 1.0
        if (rep.forearm_m, rep.upper_arm_m) == (got.forearm_m, got.upper_arm_m):
            assert rep.support == pytest.approx(got.support)


def test_samples_skip_what_is_missing():
    T = 5
    wr = np.ones((T, 2, 3))
    ro = np.zeros((T, 7, 3))
    rd = np.tile(np.array([0.0, 0.0, 2.0]), (T, 7, 1))
    sh = np.ones((T, 2, 3))
    wr[0, 0] = np.nan          # the right wrist of frame 0
    rd[1, Joint.L_ELBOW] = np.nan
    sh[2] = np.nan             # both shoulders of frame 2
    ws = np.full((T, 2), 0.01)
    ws[4, 1] = np.nan
    W, O, D, S, Ws = arm_samples(wr, ws, ro, rd, sh)
    assert W.shape == O.shape == D.shape == S.shape == (2 * T - 4, 3)
    assert Ws.shape == (2 * T - 4,) and np.isnan(Ws).sum() == 1
    np.testing.assert_allclose(np.linalg.norm(D, axis=1), 1.0)


SEQ = make_sequence(RigSpec(baseline_m=0.6, distance_m=2.5), MotionSpec(frames=6, fps=30.0, height_cm=171.0),
                    pixel_noise_px=0.0, seed=3)
P, Q = SEQ.cameras[0], SEQ.cameras[1]
INNER = (int(Joint.R_ELBOW), int(Joint.L_SHOULDER))


def test_stereo_points_and_the_depth_cost():
    uv = [np.stack([SEQ.uv_px[i, t, :7] for i in range(2)]).astype(np.float64) for t in range(6)]
    uv[2][1, Joint.R_ELBOW] = np.nan
    pts, sd = stereo_points(uv, P, Q, 0, 1, INNER, pixel_std_px=5.0)
    assert pts.shape == (6, 2, 3) and sd.shape == (6, 2)
    truth = SEQ.joints[:, list(INNER)]
    ok = np.isfinite(sd)
    assert ok.sum() == 11 and not ok[2, 0]
    assert np.max(np.abs(pts[ok] - truth[ok])) < 1e-6
    assert np.all(sd[ok] > 0)
    # candidates of frame 0: the truth, the elbow pushed 2 sigma deeper, and 10 sigma deeper (capped)
    z_dir = P.R[2] / np.linalg.norm(P.R[2])     # the primary camera's optical axis, world frame
    J = np.repeat(SEQ.joints[0][None], 3, axis=0)
    J[1, Joint.R_ELBOW] += 2.0 * sd[0, 0] * z_dir
    J[2, Joint.R_ELBOW] += 10.0 * sd[0, 0] * z_dir
    c0 = FrameCandidates(0, J, np.ones(3), np.zeros(3), np.ones(3, bool), ("a", "b", "c"), ((), (), ()),
                         np.zeros(3), "chain4")
    empty = FrameCandidates(1, np.zeros((0, 7, 3)), np.zeros(0), np.zeros(0), np.zeros(0, bool), (), (),
                            np.zeros(0), "chain4")
    costs = joint_depth_costs([c0, empty], pts[:2], sd[:2], P, joints=INNER, cap=9.0)
    np.testing.assert_allclose(costs[0], [0.0, 4.0, 9.0], atol=1e-6)
    assert costs[1].shape == (0,)
    # an unmeasured joint costs nothing
    sd_none = sd.copy()
    sd_none[0, 0] = np.nan
    np.testing.assert_allclose(joint_depth_costs([c0], pts[:1], sd_none[:1], P, joints=INNER)[0], 0.0, atol=1e-6)


def test_config_keys_are_validated(tmp_path):
    from tracker.errors import ConfigError
    from tracker.io.config import load_config
    from tracker.synthetic.writer import write_recording

    cfg = write_recording(SEQ, tmp_path / "rec", images=False)
    noise = ["measurements.pixel_noise_px=1.0"]   # the noise-free sequence wrote 0
    on = load_config(cfg, noise)
    assert on.measurements.arm_bones is True and on.measurements.joint_depths is True
    off = load_config(cfg, noise + ["experimental.arm_bones=false", "experimental.joint_depths=false"])
    assert off.measurements.arm_bones is False and off.measurements.joint_depths is False
    for key in ("arm_bones", "joint_depths"):
        with pytest.raises(ConfigError, match=f"experimental.{key}"):
            load_config(cfg, noise + [f'experimental.{key}="yes"'])


def test_a_wide_rig_measures_its_bones_and_says_so(tmp_path):
    """Primary mode on a 0.6 m synthetic rig: the width and the arm bones are measured, the summary's
    scale line says so, and the tracked bones are the true ones within 5 %."""
    from tracker.io.config import load_config
    from tracker.run.pipeline import run
    from tracker.run.summary import format_summary, summarize
    from tracker.synthetic.writer import write_recording

    seq = make_sequence(RigSpec(baseline_m=0.6, distance_m=2.5), MotionSpec(frames=40, fps=30.0, height_cm=171.0),
                        pixel_noise_px=0.5, seed=5)
    cfg = load_config(write_recording(seq, tmp_path / "rec", images=False))
    res = run(cfg, sink=None, offline=True, images=False)
    scale = res.calibration["scale"]
    assert "shoulder width" in scale and "arm bones measured between the fixed ends" in scale
    true_f = np.median(np.linalg.norm(seq.joints[:, Joint.R_WRIST] - seq.joints[:, Joint.R_ELBOW], axis=-1))
    true_u = np.median(np.linalg.norm(seq.joints[:, Joint.R_ELBOW] - seq.joints[:, Joint.R_SHOULDER], axis=-1))
    f, u = (res.L * v / 100.0 for v in (res.proportions.forearm_cm, res.proportions.upper_arm_cm))
    assert f == pytest.approx(true_f, rel=0.05) and u == pytest.approx(true_u, rel=0.05)
    assert "  scale: shoulder width" in format_summary(summarize(res, cfg))
