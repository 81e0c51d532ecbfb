"""Tests of the temporal stage (tracker.choose.kalman, .online, .viterbi, .smoothing): online tracking,
Viterbi, RTS smoothing, CV vs CA.

Sequences are built here: a true moving skeleton seen by a camera at the origin (world =
camera frame), plus wrong-branch distractors obtained by mirroring elbows/shoulders along
their camera rays (the other root of the ray/sphere intersection), plus noise.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tracker.choose.kalman import TrackingParams, kf_update, make_filter, score_candidates, state_dim, unary_costs
from tracker.choose.online import OnlineTracker, track_online
from tracker.choose.smoothing import filter_track, smooth_track, smooth_track_std
from tracker.choose.viterbi import choose_offline, chosen_joints
from tracker.errors import ConfigError, InputError
from tracker.geometry.skeleton import Proportions
from tracker.types import FrameCandidates

FPS = 60.0
L_TRUE = 0.95


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def arm_track(T: int, fps: float = FPS, L: float = L_TRUE, speed: float = 1.0) -> np.ndarray:
    """(T, 7, 3) a smooth upper-limb motion about 3 m in front of a camera at the origin (RDF)."""
    t = np.arange(T) / fps * speed
    m = Proportions().chain_m() * L
    fore, upper, width = m[0], m[1], m[2]
    N = np.stack([0.05 * np.sin(2 * np.pi * 0.3 * t), 0.1 + 0.02 * np.sin(2 * np.pi * 0.5 * t),
                  3.0 + 0.05 * np.cos(2 * np.pi * 0.2 * t)], axis=-1)
    yaw = 0.2 * np.sin(2 * np.pi * 0.25 * t)
    half = 0.5 * width * np.stack([np.cos(yaw), np.zeros_like(yaw), -np.sin(yaw)], axis=-1)
    SR, SL = N - half, N + half
    uR = _unit(np.stack([-0.3 - 0.3 * np.sin(2 * np.pi * 0.7 * t), 0.8 + 0.2 * np.cos(2 * np.pi * 0.4 * t),
                         -0.5 + 0.4 * np.sin(2 * np.pi * 0.6 * t + 1.0)], axis=-1))
    uL = _unit(np.stack([0.3 + 0.3 * np.sin(2 * np.pi * 0.5 * t + 0.5), 0.7 + 0.2 * np.cos(2 * np.pi * 0.6 * t),
                         -0.4 + 0.4 * np.sin(2 * np.pi * 0.45 * t)], axis=-1))
    fR = _unit(np.stack([0.2 + 0.4 * np.sin(2 * np.pi * 0.9 * t), 0.3 - 0.5 * np.cos(2 * np.pi * 0.5 * t),
                         -0.8 + 0.3 * np.cos(2 * np.pi * 0.8 * t)], axis=-1))
    fL = _unit(np.stack([-0.2 - 0.4 * np.sin(2 * np.pi * 0.8 * t), 0.3 - 0.5 * np.sin(2 * np.pi * 0.6 * t),
                         -0.7 + 0.3 * np.sin(2 * np.pi * 0.7 * t)], axis=-1))
    ER, EL = SR + upper * uR, SL + upper * uL
    WR, WL = ER + fore * fR, EL + fore * fL
    return np.stack([WR, ER, SR, SL, EL, WL, N], axis=1)


def mirror(point: np.ndarray, center: np.ndarray) -> np.ndarray:
    """The other intersection of the camera ray through ``point`` with the sphere about ``center``."""
    k = np.linalg.norm(point)
    d = point / k
    return (2.0 * d @ center - k) * d


def distractors(sk: np.ndarray) -> list[np.ndarray]:
    """Wrong-branch skeletons of one frame: elbows / shoulders mirrored along their rays."""
    out = []
    a = sk.copy(); a[1] = mirror(sk[1], sk[0]); out.append(a)                      # R elbow
    b = sk.copy(); b[4] = mirror(sk[4], sk[5]); out.append(b)                      # L elbow
    c = sk.copy(); c[2] = mirror(sk[2], sk[1]); c[6] = 0.5 * (c[2] + c[3]); out.append(c)   # R shoulder
    d = sk.copy(); d[3] = mirror(sk[3], sk[4]); d[6] = 0.5 * (d[2] + d[3]); out.append(d)   # L shoulder
    e = a.copy(); e[4] = b[4]; out.append(e)                                        # both elbows
    return out


def make_seq(truth: np.ndarray, seed: int = 0, noise_m: float = 0.01, residual_std: float = 0.005,
             drop_rate: float = 0.02) -> tuple[list[FrameCandidates], np.ndarray]:
    """Candidates per frame (shuffled) and the index of the true candidate per frame.

    As the chain solver's wrong branches do (see the branch L printout in the report), a
    wrong branch closes the chain at another body scale that changes with the pose: its L
    is off by 2 to 6 % plus 3 to 6 % oscillating at 0.7 to 1.5 Hz, and it exists only
    intermittently (runs of 5 to 15 frames missing). Every candidate's closing residual is
    random (|N(0, 5 mm)|), so the smallest residual of a frame is the truth only about one
    time in six. The true L is measured with 0.5 % noise.
    """
    rng = np.random.default_rng(seed)
    T = truth.shape[0]
    nd = 5
    off = rng.uniform(0.02, 0.06, nd) * rng.choice([-1, 1], nd)
    amp = rng.uniform(0.03, 0.06, nd)
    freq = rng.uniform(0.7, 1.5, nd)
    phase = rng.uniform(0, 2 * np.pi, nd)
    absent = np.zeros(nd, int)
    seq, true_idx = [], np.zeros(T, int)
    for t in range(T):
        absent = np.maximum(absent - 1, 0)
        start = (absent == 0) & (rng.random(nd) < drop_rate)
        absent[start] = rng.integers(5, 16, start.sum())
        present = np.r_[True, absent == 0]
        noisy = truth[t] + rng.normal(0, noise_m, (7, 3))
        joints = np.stack([noisy] + distractors(noisy))   # joints a branch does not move are shared
        L = np.r_[L_TRUE * (1 + rng.normal(0, 0.005)),
                  L_TRUE * (1 + off + amp * np.sin(2 * np.pi * freq * t / FPS + phase))]
        res = np.abs(rng.normal(0, residual_std, nd + 1))
        ids = np.flatnonzero(present)
        perm = ids[rng.permutation(ids.size)]
        K = perm.size
        true_idx[t] = int(np.flatnonzero(perm == 0)[0])
        seq.append(FrameCandidates(t, joints[perm], L[perm], res[perm], np.ones(K, bool),
                                   tuple(f"b{k}" for k in perm), tuple(() for _ in perm), np.zeros(K), "chain4"))
    return seq, true_idx


def joint_error(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(T,) max joint distance per frame (NaN where a has no joint)."""
    d = np.linalg.norm(a - b, axis=-1)
    return np.where(np.isfinite(d).any(axis=-1), np.nanmax(np.where(np.isfinite(d), d, -1.0), axis=-1), np.nan)


PARAMS = TrackingParams(fps=FPS, pixel_noise_px=1.2, L_std=0.01)  # matches make_seq's noise


# ----------------------------------------------------------------------------- filter basics
def test_filter_shapes_stay_1d_after_partial_and_full_updates():
    truth = arm_track(3)
    p = TrackingParams(fps=FPS)
    assert state_dim(with_L=False) == 42 and make_filter(p, truth[0], with_L=False).x.shape == (42,)
    dim = 43
    assert state_dim() == dim
    kf = make_filter(p, truth[0], L_TRUE)
    assert kf.x.shape == (dim,) and kf.P.shape == (dim, dim)
    kf.predict()
    z = np.r_[truth[1].ravel(), L_TRUE]
    kf_update(kf, z, np.arange(22))
    assert kf.x.shape == (dim,) and kf.P.shape == (dim, dim)
    kf.predict()
    rows = np.r_[0:9, 21]  # right arm + L only
    kf_update(kf, z[rows], rows)
    assert kf.x.shape == (dim,) and kf.P.shape == (dim, dim)
    kf.predict()
    kf_update(kf, np.zeros(0), np.zeros(0, int))  # nothing measured: posterior = prior
    assert kf.x.shape == (dim,) and kf.P.shape == (dim, dim)
    assert np.allclose(kf.P, kf.P.T)
    assert np.abs(kf.x[:21] - truth[2].ravel()).max() < 0.05


def test_partial_update_leaves_unmeasured_joints_to_the_prediction():
    truth = arm_track(2)
    kf = make_filter(PARAMS, truth[0], L_TRUE)
    kf.predict()
    prior = kf.x.copy()
    z = truth[1].ravel() + 0.05
    rows = np.arange(9)
    kf_update(kf, z[rows], rows)
    assert np.all(np.abs(kf.x[:9] - prior[:9]) > 1e-3)          # measured joints moved
    assert np.allclose(kf.x[9:21], prior[9:21], atol=1e-12)      # uncorrelated ones did not


def test_score_candidates_matches_hand_computation():
    p = TrackingParams(fps=30.0, pixel_noise_px=1.0, focal_px=1000.0, depth_m=1.0, chain_gain=1.0, L_std=0.1)
    kf = make_filter(p, np.zeros((7, 3)), 0.0)
    kf.x, kf.P = np.zeros(43), np.zeros((43, 43))
    kf.P[:21, :21] = np.eye(21) * 1e-6     # H P H^T + R = 1e-6 + 1e-6 (meas_std 1 mm): S = 2e-6 I on the joints
    joints = np.zeros((2, 7, 3))
    joints[1, 1] = [0.002, 0.0, 0.0]   # 2 mm off on one coordinate
    c = FrameCandidates(0, joints, np.array([0.0, 0.1]), np.array([0.0, 0.01]), np.array([True, False]),
                        ("a", "b"), ((), ("x",)), np.array([0.0, 2.0]), "chain4")
    cost, d2, dof = score_candidates(kf, c, p)
    assert list(dof) == [22, 22] and d2[0] == 0.0
    logdet = 21 * np.log(2 * np.pi * 2e-6) + np.log(2 * np.pi * 0.01)
    assert cost[0] == pytest.approx(logdet, rel=1e-9)
    d2 = 0.002 ** 2 / 2e-6 + 0.1 ** 2 / 0.01
    unary = (0.01 / 0.01) ** 2 + (2.0 / 1.0) ** 2 + 9.0
    assert cost[1] == pytest.approx(logdet + d2 + unary, rel=1e-9)
    assert unary_costs(c, p)[1] == pytest.approx(unary)


def test_params_validation_names_the_field():
    with pytest.raises(ConfigError, match="tracking.fps"):
        TrackingParams(fps=0.0)
    with pytest.raises(ConfigError, match="tracking.gate_chi2"):
        TrackingParams(fps=30.0, gate_chi2=11.34)
    with pytest.raises(ConfigError, match="tracking.max_gap_frames"):
        TrackingParams(fps=30.0, max_gap_frames=-1)


# ----------------------------------------------------------------------------- branch choice
def _correct(seq, idx, truth, tol_m=0.1):
    """(T,) bool: the chosen candidate lies within tol_m of the truth on every joint (a wrong
    branch is 0.2 to 0.5 m off; near a branch crossing a mirror may be closer, and choosing it
    there is harmless)."""
    j, _ = chosen_joints(seq, idx)
    with np.errstate(invalid="ignore"):
        return joint_error(j, truth) < tol_m


def test_tracker_holds_the_branch_while_the_best_residual_flips():
    truth = arm_track(90)
    seq, true_idx = make_seq(truth, seed=1)
    best_res = np.array([int(np.argmin(c.residual)) for c in seq])
    assert np.mean(best_res == true_idx) < 0.4          # the per-frame choice is mostly wrong
    assert np.mean(_correct(seq, best_res, truth)) < 0.5
    assert np.sum(best_res[1:] != best_res[:-1]) > 30   # and it flips between branches
    choices = track_online(seq, PARAMS)
    lock = next(t for t, c in enumerate(choices) if "startup" not in c.flags)
    assert PARAMS.startup_frames - 1 <= lock <= PARAMS.startup_max_frames
    online = np.array([c.index for c in choices])
    assert np.all(_correct(seq, online, truth)[lock:])
    assert not any("coast" in c.flags for c in choices[lock:])
    assert all(np.isfinite(c.mahalanobis) for c in choices[lock:])
    assert abs(choices[-1].L - L_TRUE) < 0.01
    offline = choose_offline(seq, PARAMS)
    assert np.all(_correct(seq, offline, truth))


def test_online_and_offline_over_several_sequences():
    """Aggregate over seeds: the offline choice is right everywhere; online, a track can swap
    onto a wrong branch where it crosses the true one (a known limitation, see the report)."""
    on, off = [], []
    for seed in range(6):
        truth = arm_track(60)
        seq, _ = make_seq(truth, seed=10 + seed)
        choices = track_online(seq, PARAMS)
        lock = next(t for t, c in enumerate(choices) if "startup" not in c.flags)
        on.append(np.mean(_correct(seq, np.array([c.index for c in choices]), truth)[lock:]))
        off.append(np.mean(_correct(seq, choose_offline(seq, PARAMS), truth)))
    assert min(off) > 0.98, off
    assert np.mean(on) > 0.75, on


def test_first_frame_ambiguous_correct_branch_wins_after_startup():
    truth = arm_track(30)
    seq, true_idx = make_seq(truth, seed=2)
    # frame 0: one distractor looks slightly better than the truth (same L, lower residual)
    c0 = seq[0]
    wrong = (true_idx[0] + 1) % len(c0)
    L = c0.L.copy(); L[wrong] = c0.L[true_idx[0]]
    res = c0.residual.copy(); res[wrong] = 0.0; res[true_idx[0]] = 0.002
    seq[0] = FrameCandidates(0, c0.joints, L, res, c0.plausible, c0.branch, c0.reasons, c0.reproj_px, c0.mode)
    assert np.argmin(unary_costs(seq[0], PARAMS)) == wrong       # frame 0 alone picks the distractor
    tr = OnlineTracker(PARAMS)
    choices = [tr.step(c) for c in seq]
    assert choices[0].index == wrong and "startup" in choices[0].flags
    assert tr.locked
    lock = next(t for t, c in enumerate(choices) if "startup" not in c.flags)
    assert PARAMS.startup_frames - 1 <= lock < 20
    assert all("startup" not in c.flags for c in choices[lock:])
    assert [c.index for c in choices[lock:]] == list(true_idx[lock:])
    assert choose_offline(seq, PARAMS)[0] == true_idx[0]    # the global choice gets frame 0 too


def test_gap_of_20_frames_coasts_then_reinitialises_without_jump():
    truth = arm_track(80)
    seq, true_idx = make_seq(truth, seed=3)
    g0, g1 = 30, 50  # frames 30..49 have no candidate
    for t in range(g0, g1):
        seq[t] = FrameCandidates.empty(t, "none")
    choices = track_online(seq, PARAMS)
    flags = [c.flags for c in choices]
    mg = PARAMS.max_gap_frames
    assert all("coast" in f for f in flags[g0:g0 + mg + 1])
    assert all("no-candidate" in f for f in flags[g0:g1])
    assert all(c.index == -1 for c in choices[g0:g1])
    # coasting on the prediction for max_gap frames, then lost (NaN)
    for t in range(g0, g0 + mg):
        assert "lost" not in flags[t]
        assert joint_error(choices[t].joints[None], truth[t][None])[0] < 0.25
    assert "lost" in flags[g0 + mg]
    assert all(np.isnan(c.joints).all() for c in choices[g0 + mg:g1])
    assert "reinit" in flags[g1] and "startup" in flags[g1]
    assert sum("reinit" in f for f in flags) == 1
    # the new bank starts from the carried-over L: its first choice agrees with it ...
    assert abs(seq[g1].L[choices[g1].index] - L_TRUE) < 2 * PARAMS.L_std
    # ... and once re-locked it stays on the true branch, no jump to a wrong one
    lock = next(t for t in range(g1, 80) if "startup" not in flags[t])
    assert lock < g1 + 15
    assert [c.index for c in choices[lock:]] == list(true_idx[lock:])
    after = np.stack([c.joints for c in choices[lock:]])
    assert joint_error(after, truth[lock:]).max() < 0.06
    assert abs(choices[-1].L - L_TRUE) < 0.01
    offline = choose_offline(seq, PARAMS)
    assert np.all(offline[g0:g1] == -1)
    keep = offline >= 0
    assert np.all(_correct(seq, offline, truth)[keep])


def test_occluded_frames_with_nan_joints():
    truth = arm_track(60)
    seq, true_idx = make_seq(truth, seed=4)
    for t in range(20, 35):  # left arm unseen: candidates estimate only the right side and N
        c = seq[t]
        j = c.joints.copy()
        j[:, 3:6] = np.nan
        seq[t] = FrameCandidates(t, j, c.L, c.residual, c.plausible, c.branch, c.reasons, c.reproj_px,
                                 "occluded-left")
    tr = OnlineTracker(PARAMS)
    choices = [tr.step(c) for c in seq]
    kf = tr._kf
    assert kf.x.shape == (43,) and kf.P.shape == (43, 43)
    idx = np.array([c.index for c in choices])
    ok = np.ones(60, bool)
    for t in range(20, 35):   # candidates that differ only on the left side are the same here
        ok[t] = np.allclose(np.nan_to_num(seq[t].joints[idx[t]][:3]), np.nan_to_num(seq[t].joints[true_idx[t]][:3]))
    ok[:20] = idx[:20] == true_idx[:20]
    ok[35:] = idx[35:] == true_idx[35:]
    assert np.mean(ok[5:]) > 0.97
    assert np.isnan(choices[25].joints[3:6]).all()


def test_viterbi_beats_greedy_online_on_constructed_case():
    """A distractor that is the cheaper, equally smooth track for the first 12 frames, then
    reveals itself (implausible, L drifting). Online locks on it at start-up and follows it
    until the gate breaks; the global choice sees the whole sequence."""
    T, T_early = 80, 35   # the distractor looks better for longer than the start-up bank runs
    truth = arm_track(T)
    rng = np.random.default_rng(5)
    seq = []
    for t in range(T):
        noisy = truth[t] + rng.normal(0, 0.005, (7, 3))
        joints = np.stack([noisy, distractors(noisy)[0]])
        early = t < T_early
        L = np.array([L_TRUE, L_TRUE if early else L_TRUE * (1 + 0.003 * (t - T_early))])
        res = np.array([0.008, 0.0]) if early else np.array([0.003, 0.004])
        plaus = np.array([True, early])
        seq.append(FrameCandidates(t, joints, L, res, plaus, ("t", "d"), ((), ()), np.zeros(2), "chain4"))
    online = np.array([c.index for c in track_online(seq, PARAMS)])
    offline = choose_offline(seq, PARAMS)
    acc_on, acc_off = np.mean(online == 0), np.mean(offline == 0)
    assert acc_off > 0.98
    assert acc_on < 0.6
    assert acc_off > acc_on + 0.3


@settings(max_examples=8, deadline=None)
@given(seed=st.integers(0, 10_000))
def test_offline_choice_is_invariant_to_candidate_order(seed):
    truth = arm_track(25)
    seq, true_idx = make_seq(truth, seed=seed)
    idx = choose_offline(seq, PARAMS)
    rng = np.random.default_rng(seed + 1)
    seq2, idx_map = [], []
    for c in seq:
        perm = rng.permutation(len(c))
        seq2.append(FrameCandidates(c.frame, c.joints[perm], c.L[perm], c.residual[perm], c.plausible[perm],
                                    tuple(c.branch[k] for k in perm), tuple(c.reasons[k] for k in perm),
                                    c.reproj_px[perm], c.mode))
        idx_map.append(perm)
    idx2 = choose_offline(seq2, PARAMS)
    assert [int(m[i]) for m, i in zip(idx_map, idx2)] == list(idx)


# ----------------------------------------------------------------------------- motion model, RTS
def _noisy_track(T, noise, seed, speed=1.0):
    truth = arm_track(T, speed=speed)
    rng = np.random.default_rng(seed)
    return truth, truth + rng.normal(0, noise, truth.shape)


def test_filter_beats_the_raw_noise():
    """Filtered (online) error of the constant-velocity model on arm-like motion at 60 fps with
    1 cm noise, at two speeds: below the raw 1 cm on both (filtering helps at all; the constant-
    acceleration model it was once compared with was removed, issue 28)."""
    p = TrackingParams(fps=FPS, pixel_noise_px=1.1)   # meas_std ~ 1 cm
    errs = []
    for seed, speed in ((0, 1.0), (1, 2.0)):
        truth, meas = _noisy_track(240, 0.01, seed, speed)
        Xs, _, _ = filter_track(meas, np.ones(240, bool), p)
        pos = Xs[:, :21].reshape(-1, 7, 3)
        errs.append(np.sqrt(np.mean((pos[20:] - truth[20:]) ** 2)))
    assert max(errs) < 0.01, errs


def _gappy_track():
    """A 120-frame noisy track with a short gap (40-47: smoothed through), a long one (80-99, longer
    than max_gap_frames: the track splits, NaN inside) and partial frames (10-19 miss joints 3-5)."""
    truth, meas = _noisy_track(120, 0.015, seed=7)
    valid = np.ones(120, bool)
    valid[40:48] = False
    valid[80:100] = False
    meas[~valid] = np.nan
    meas[10:20, 3:6] = np.nan
    return truth, meas, valid, TrackingParams(fps=FPS, pixel_noise_px=1.7)


def test_rts_smoothing_lowers_error_and_fills_short_gaps():
    truth, meas, valid, p = _gappy_track()
    sm = smooth_track(meas, valid, p)
    assert sm.shape == (120, 7, 3)
    assert np.isnan(sm[80:100]).all()
    assert np.isfinite(sm[40:48]).all() and np.isfinite(sm[10:20]).all()
    ok = valid.copy()
    raw_err = np.sqrt(np.nanmean((meas[ok] - truth[ok]) ** 2))
    sm_err = np.sqrt(np.mean((sm[ok] - truth[ok]) ** 2))
    Xs, _, _ = filter_track(meas, valid, p)
    f_err = np.sqrt(np.mean((Xs[ok][:, :21].reshape(-1, 7, 3) - truth[ok]) ** 2))
    assert sm_err < 0.6 * raw_err
    assert sm_err < f_err
    gap_err = np.linalg.norm(sm[40:48] - truth[40:48], axis=-1).max()
    assert gap_err < 0.05
    with pytest.raises(InputError, match="joints must be"):
        smooth_track(meas[:, :6], valid, p)


def test_smoother_sigma_per_joint():
    """``smooth_track_std``: the same joints as ``smooth_track`` to the bit, and per frame and joint
    the smoothed covariance's 1-sigma (metres): positive, NaN where the joint is NaN, larger inside a
    short gap (predict-only steps) than next to measured frames, equal to the diagonal's root mean."""
    _, meas, valid, p = _gappy_track()
    meas[100:, 4] = np.nan        # joint 4 never measured in the last segment
    pos, sigma = smooth_track_std(meas, valid, p)
    sm = smooth_track(meas, valid, p)
    assert pos.shape == (120, 7, 3) and sigma.shape == (120, 7)
    np.testing.assert_array_equal(pos, sm)                    # bit for bit, NaN in the same places
    assert pos.tobytes() == sm.tobytes()
    np.testing.assert_array_equal(np.isnan(sigma), ~np.isfinite(pos).all(axis=2))
    assert np.isnan(sigma[80:100]).all() and np.isnan(sigma[100:, 4]).all()
    assert np.all(sigma[np.isfinite(sigma)] > 0)
    assert np.isfinite(sigma[40:48]).all()
    # mid-gap above the measured neighbours, for every joint; the gap's sigma peaks inside it
    assert np.all(sigma[44] > 1.5 * sigma[38]) and np.all(sigma[44] > 1.5 * sigma[50])
    assert np.all(sigma[43:45].max(axis=0) >= sigma[40:48].max(axis=0) - 1e-12)
    # under the measurement noise on measured frames (the smoother averages), the same order of magnitude
    assert np.all(sigma[60] < p.meas_std_m) and np.all(sigma[60] > 0.1 * p.meas_std_m)
    # the root of the mean of the joint's three position variances of the smoothed covariance
    Xs, Ps, _ = filter_track(meas[:80], valid[:80], p)
    from filterpy.kalman import KalmanFilter

    from tracker.choose.kalman import _F_Q
    kf = KalmanFilter(dim_x=Xs.shape[1], dim_z=21)
    kf.F, kf.Q = _F_Q(p, with_L=False)
    _, Pss, _, _ = kf.rts_smoother(Xs, Ps)
    np.testing.assert_allclose(sigma[44, 2], np.sqrt(np.mean(np.diag(Pss[44])[6:9])), rtol=1e-12)
    empty_pos, empty_sigma = smooth_track_std(np.full((5, 7, 3), np.nan), np.zeros(5, bool), p)
    assert np.isnan(empty_pos).all() and np.isnan(empty_sigma).all() and empty_sigma.shape == (5, 7)


def test_smooth_chosen_offline_track_end_to_end():
    truth = arm_track(60)
    seq, true_idx = make_seq(truth, seed=8, noise_m=0.015)
    p = TrackingParams(fps=FPS, pixel_noise_px=1.7, L_std=0.01)   # meas_std 15 mm
    idx = choose_offline(seq, p)
    joints, valid = chosen_joints(seq, idx)
    assert np.all(_correct(seq, idx, truth))
    sm = smooth_track(joints, valid, p)
    assert np.sqrt(np.mean((sm - truth) ** 2)) < 0.7 * np.sqrt(np.mean((joints - truth) ** 2))


# ----------------------------------------------------------------------------- real solver output
def _synth_candidates(seed: int, frames: int = 60, px: float = 0.5, wrist_noise_m: float = 0.003):
    """FrameCandidates from the real measurement + chain solver on a synthetic stereo sequence.

    Two things the candidate builder does not do (yet) are done here, as the temporal stage
    needs them (see the report): ``reproj_px`` is the RMS reprojection error of the arm joints
    over every view (the builder leaves 0), and near-miss candidates whose L sits on the edge
    of the height range (the closest approach of a branch that never closes) are dropped:
    they form a perfectly smooth, constant-L wrong track.
    """
    sequence = pytest.importorskip("tracker.synthetic.sequence")
    from tracker.choose.candidates import CandidateParams, build_candidates
    from tracker.geometry.skeleton import HeightRange
    from tracker.measure.measurement import measure_frame
    from tracker.synthetic.motion import MotionSpec
    from tracker.synthetic.rig import RigSpec

    seq = sequence.make_sequence(RigSpec(), MotionSpec(frames=frames, fps=30.0), pixel_noise_px=px, seed=seed)
    cams = {c.name: c for c in seq.cameras}
    views = tuple(cams)
    rng = np.random.default_rng(seed)
    lo, hi = HeightRange().L_range
    out = []
    for t in range(frames):
        wr = seq.joints[t, [0, 5]] + rng.normal(0, wrist_noise_m, (2, 3))
        meas = measure_frame(t, cams, views, views[0], views[1], {v: seq.uv_px[i, t] for i, v in enumerate(views)},
                             pixel_std_px=px, wrists_override=wr, wrist_std_override=np.full(2, 0.01))
        c = build_candidates(meas, CandidateParams(L_margin=0.0), seq.cameras[0].forward)
        keep = np.flatnonzero((c.L > lo * 1.002) & (c.L < hi / 1.002))
        rep = np.full(keep.size, np.nan)
        for n, k in enumerate(keep):
            e = np.concatenate([np.linalg.norm(cam.project(c.joints[k, :6]) - seq.uv_px[i, t, :6], axis=1)
                                for i, cam in enumerate(seq.cameras)])
            e = e[np.isfinite(e)]
            rep[n] = np.sqrt(np.mean(e ** 2)) if e.size else np.nan
        out.append(FrameCandidates(t, c.joints[keep], c.L[keep], c.residual[keep], c.plausible[keep],
                                   tuple(c.branch[k] for k in keep), tuple(c.reasons[k] for k in keep), rep, c.mode))
    return seq, out


@pytest.mark.parametrize("seed", [2, 3])
def test_offline_choice_on_real_solver_output(seed):
    seq, cands = _synth_candidates(seed)
    truth = seq.joints
    cam = seq.cameras[0]
    p = TrackingParams(fps=30.0, pixel_noise_px=0.5, focal_px=float(cam.K[0, 0]), depth_m=2.5, chain_gain=4.0,
                       L_std=0.01)

    def median_err(J):
        return float(np.nanmedian(np.linalg.norm(J[:, 1:5] - truth[:, 1:5], axis=-1)))

    per_frame = np.array([int(np.argmin(c.residual + 1e3 * ~c.plausible)) if len(c) else -1 for c in cands])
    base = median_err(chosen_joints(cands, per_frame)[0])
    off = median_err(chosen_joints(cands, choose_offline(cands, p))[0])
    assert base > 0.05            # the per-frame choice is wrong often
    assert off < 0.015 and off < 0.3 * base, (off, base)


# ---------------------------------------------------------------- min-marginals and choice margins
def _brute_min_marginals(seq, sizes, p) -> dict:
    """(frame, candidate) -> the cheapest ``path_cost`` (L_ref 1) of every path through it, by enumeration."""
    from oracles import path_cost

    nz = [t for t, k in enumerate(sizes) if k > 0]
    best = {(t, k): np.inf for t in nz for k in range(sizes[t])}
    for combo in itertools.product(*[range(sizes[t]) for t in nz]):
        index = np.full(len(sizes), -1)
        index[nz] = combo
        c = path_cost(seq, index, p, 1.0)
        for t, k in zip(nz, combo):
            best[(t, k)] = min(best[(t, k)], c)
    return best


def _tiny_sequence(rng, sizes, jitter=0.05):
    """Frames of random candidates around a slow straight motion (K_t = sizes[t], 0 = empty), with
    some NaN joints and NaN L."""
    base = rng.normal(0.0, 0.3, (7, 3)) + np.array([0.0, 0.0, 3.0])
    seq = []
    for t, K in enumerate(sizes):
        J = base[None] + 0.01 * t + rng.normal(0.0, jitter, (K, 7, 3))
        L = 1.0 + rng.normal(0.0, 0.03, K)
        J[rng.random((K, 7)) < 0.15] = np.nan           # joints a candidate does not estimate
        L[rng.random(K) < 0.15] = np.nan                # candidates that do not fix L
        seq.append(FrameCandidates(t, J, L, np.abs(rng.normal(0, 0.005, K)), rng.random(K) > 0.3,
                                   tuple("+" * 4 for _ in range(K)), tuple(() for _ in range(K)),
                                   np.abs(rng.normal(0, 1.0, K)), "chain4"))
    return seq


@settings(max_examples=40)
@given(st.integers(0, 2**32 - 1), st.lists(st.integers(0, 3), min_size=1, max_size=6), st.integers(0, 2))
def test_min_marginals_match_enumeration_of_every_path(seed, sizes, max_gap):
    """Every candidate's min-marginal equals the cheapest of all enumerated paths through it
    (``path_cost`` is the slow reference of the objective), gaps and breaks included."""

    from tracker.choose.viterbi import OfflinePath

    rng = np.random.default_rng(seed)
    seq = _tiny_sequence(rng, sizes)
    p = TrackingParams(fps=30.0, max_gap_frames=max_gap)
    nz = [t for t, k in enumerate(sizes) if k > 0]
    mm = OfflinePath(seq, p).min_marginals(1.0)
    assert [m.shape for m in mm] == [(k,) for k in sizes]
    if not nz:
        return
    best = _brute_min_marginals(seq, sizes, p)
    for (t, k), c in best.items():
        assert mm[t][k] == pytest.approx(c, rel=1e-9, abs=1e-9), (t, k)
    _, cost, _ = OfflinePath(seq, p).choose(1.0)
    assert all(np.min(mm[t]) == pytest.approx(cost, rel=1e-9) for t in nz)


def test_choice_margins_measure_how_much_a_whole_alternative_track_loses():
    """Two smooth tracks 40 cm apart (a mirror branch), the mirror's unary cost higher by 1 per
    frame: the best path through a mirror candidate is the whole mirror track, which costs T
    more, so every frame's margin is T (switching tracks costs far more). A near-duplicate of the
    chosen pose is no alternative (inf)."""
    from tracker.choose.kalman import unary_costs
    from tracker.choose.viterbi import OfflinePath, choose_offline, runner_ups

    def choice_margins(seq, idx, p, L_ref):
        return runner_ups(seq, idx, OfflinePath(seq, p).min_marginals(L_ref)).margin

    rng = np.random.default_rng(1)
    T = 8
    truth = np.array([[0.01 * t, 0.0, 3.0] for t in range(T)])[:, None, :] + rng.normal(0, 0.2, (1, 7, 3))
    p = TrackingParams(fps=30.0)

    def frame(t, J, res):
        return FrameCandidates(t, J, np.ones(len(J)), np.asarray(res), np.ones(len(J), bool), ("++++",) * len(J),
                               ((),) * len(J), np.zeros(len(J)), "chain4")

    extra = np.sqrt(1.0) * p.residual_std_m          # a residual that costs exactly 1
    seq = [frame(t, np.stack([truth[t], truth[t] + [0.0, 0.0, 0.4]]), [0.0, extra]) for t in range(T)]
    assert unary_costs(seq[0], p)[1] - unary_costs(seq[0], p)[0] == pytest.approx(1.0)
    idx = choose_offline(seq, p, 1.0)
    assert list(idx) == [0] * T
    m = choice_margins(seq, idx, p, 1.0)
    assert m == pytest.approx(np.full(T, float(T)), rel=1e-9)
    # frame 3's only other candidate is the same pose (1 mm away): no alternative there, and the
    # mirror track now has to jump 40 cm through frame 3, so its other frames lose by far more
    seq[3] = frame(3, np.stack([truth[3], truth[3] + [0.0, 0.0, 1e-3]]), [0.0, extra])
    m = choice_margins(seq, choose_offline(seq, p, 1.0), p, 1.0)
    assert m[3] == np.inf
    assert np.all(m[[0, 1, 2, 4, 5, 6, 7]] > 3 * T), m
    assert np.isnan(choice_margins([FrameCandidates.empty(0, "none")], [-1], p, 1.0)[0])


@settings(max_examples=40)
@given(st.integers(0, 2**32 - 1), st.lists(st.integers(0, 4), min_size=1, max_size=5), st.integers(0, 2),
       st.sampled_from([0.03, 0.08, 0.15]))
def test_runner_ups_match_enumeration_of_every_path(seed, sizes, max_gap, distinct_m):
    """The runner-up of each frame is, among the candidates more than ``distinct_m`` from the
    choice on some joint, the one whose cheapest enumerated path is cheapest; its margin is that
    path's cost minus the chosen path's, and its distance the largest joint distance to the choice."""

    from tracker.choose.viterbi import OfflinePath, runner_ups

    rng = np.random.default_rng(seed)
    seq = _tiny_sequence(rng, sizes)
    p = TrackingParams(fps=30.0, max_gap_frames=max_gap)
    nz = [t for t, k in enumerate(sizes) if k > 0]
    path = OfflinePath(seq, p)
    idx, cost, _ = path.choose(1.0)
    ru = runner_ups(seq, idx, path.min_marginals(1.0), distinct_m=distinct_m)
    assert ru.index.shape == ru.margin.shape == ru.distance_m.shape == (len(sizes),)
    best = _brute_min_marginals(seq, sizes, p)
    for t in range(len(sizes)):
        if t not in nz:
            assert ru.index[t] == -1 and np.isnan(ru.margin[t]) and np.isnan(ru.distance_m[t])
            continue
        J = seq[t].joints
        far = [max((float(np.linalg.norm(J[k, j] - J[idx[t], j])) for j in range(7)
                    if np.all(np.isfinite(J[k, j])) and np.all(np.isfinite(J[idx[t], j]))), default=0.0)
               for k in range(sizes[t])]
        distinct = [k for k in range(sizes[t]) if far[k] > distinct_m]
        if not distinct:
            assert ru.index[t] == -1 and ru.margin[t] == np.inf and np.isnan(ru.distance_m[t])
            continue
        r = min(distinct, key=lambda k: best[(t, k)])
        assert ru.index[t] == r, (t, distinct, [best[(t, k)] for k in distinct])
        assert ru.margin[t] == pytest.approx(best[(t, r)] - cost, rel=1e-9, abs=1e-9)
        assert ru.distance_m[t] == pytest.approx(far[r], rel=1e-12)
        assert ru.distance_m[t] > distinct_m


def test_runner_ups_uncertain_threshold():
    """``uncertain(m)``: a runner-up exists and its margin is below m (inf and NaN never are)."""
    from tracker.choose.viterbi import RunnerUps

    ru = RunnerUps(np.array([2, -1, -1, 0, 1]), np.array([0.3, np.inf, np.nan, 1.0, 0.99]),
                   np.array([0.4, np.nan, np.nan, 0.1, 0.2]))
    assert ru.uncertain(1.0).tolist() == [True, False, False, False, True]
    assert ru.uncertain(0.0).tolist() == [False] * 5


@settings(max_examples=25)
@given(st.integers(0, 2**32 - 1), st.lists(st.integers(0, 4), min_size=1, max_size=9), st.integers(0, 2),
       st.sampled_from([0, 2_000, 256 << 20]))
def test_offline_path_shares_its_terms_between_choices_to_the_bit(seed, sizes, max_gap, room):
    """One ``OfflinePath`` choosing at several L_ref, with and without extra unary costs, then taking
    the min-marginals, gives exactly (bit for bit) what a fresh computation gives for each call,
    whatever share of the motion terms it keeps (``room`` bytes)."""
    from tracker.choose.viterbi import OfflinePath, _Steps

    rng = np.random.default_rng(seed)
    seq = _tiny_sequence(rng, sizes)
    p = TrackingParams(fps=30.0, max_gap_frames=max_gap)
    extra = [np.where(rng.random(len(c)) < 0.2, np.nan, rng.normal(0.0, 2.0, len(c))) for c in seq]
    shared = OfflinePath(seq, p)
    shared.steps = _Steps(shared.X, shared.nz, p, max_bytes=room)
    for L_ref, ex in ((None, None), (1.0, None), (0.97, extra), (1.04, extra), (1.0, None)):
        fresh = OfflinePath(seq, p)
        fresh.steps = _Steps(fresh.X, fresh.nz, p, max_bytes=0)
        got, want = shared.choose(L_ref, extra_unary=ex), fresh.choose(L_ref, extra_unary=ex)
        assert np.array_equal(got[0], want[0])
        assert np.float64(got[1]).tobytes() == np.float64(want[1]).tobytes()
        assert np.float64(got[2]).tobytes() == np.float64(want[2]).tobytes()
    fresh = OfflinePath(seq, p)
    fresh.steps = _Steps(fresh.X, fresh.nz, p, max_bytes=0)
    for a, b in zip(shared.min_marginals(1.02, extra_unary=extra), fresh.min_marginals(1.02, extra_unary=extra)):
        assert a.shape == b.shape and a.tobytes() == b.tobytes()
    if room == 0:
        assert not shared.steps._kept
    elif room == 256 << 20 and len([k for k in sizes if k]) >= 2:
        assert len(shared.steps._kept) == len(shared.steps.plan)
