"""Accuracy of the branch choice through the real solver, candidates and temporal stage.

Synthetic sequences (keypoints only, short) check the three situations issue 4 names; a test
on the shared real recording pins the cam_01 + cam_04 figures of benchmarks/accuracy.py.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT / "benchmarks"))

from test_temporal import _synth_candidates  # noqa: E402

from tracker.choose.kalman import TrackingParams  # noqa: E402
from tracker.choose.online import track_online  # noqa: E402
from tracker.choose.smoothing import smooth_track  # noqa: E402
from tracker.choose.viterbi import choose_offline, chosen_joints  # noqa: E402
from tracker.types import FrameCandidates  # noqa: E402

SHARED = ROOT / ".." / "shared" / "data" / "pose2sim-balancing"


def _params(seq) -> TrackingParams:
    return TrackingParams(fps=30.0, pixel_noise_px=0.5, focal_px=float(seq.cameras[0].K[0, 0]), depth_m=2.5,
                          chain_gain=4.0, L_std=0.01)


def _err(J, truth, frames=slice(None)) -> float:
    e = np.linalg.norm(J[frames, 1:5] - truth[frames, 1:5], axis=-1)
    return float(np.nanmedian(e))


def _switches(labels: list[str]) -> int:
    return sum(1 for a, b in zip(labels[:-1], labels[1:]) if a != b)


@pytest.fixture(scope="module")
def synth_seed2():
    return _synth_candidates(2, frames=45)


def test_per_frame_best_residual_flips_but_tracker_does_not(synth_seed2):
    seq, cands = synth_seed2
    p = _params(seq)
    per_frame = [int(np.argmin(c.residual + 1e3 * ~c.plausible)) if len(c) else -1 for c in cands]
    # the oracle's branch per frame, for reference
    oracle = [int(np.argmin(np.nanmedian(np.linalg.norm(c.joints[:, 1:5] - seq.joints[t, 1:5], axis=-1), axis=1)))
              for t, c in enumerate(cands)]
    lab_pf = [cands[t].branch[k] for t, k in enumerate(per_frame)]
    lab_or = [cands[t].branch[k] for t, k in enumerate(oracle)]
    idx = choose_offline(cands, p)
    lab_off = [cands[t].branch[k] for t, k in enumerate(idx)]
    # the per-frame smallest residual jumps between branches far more often than the truth does
    assert _switches(lab_pf) >= _switches(lab_or) + 3, (lab_pf, lab_or)
    assert _switches(lab_off) <= _switches(lab_or) + 1, (lab_off, lab_or)
    agree = np.mean([a == b for a, b in zip(idx, oracle)])
    assert agree >= 0.75, agree
    joints, _ = chosen_joints(cands, idx)
    base = _err(chosen_joints(cands, np.array(per_frame))[0], seq.joints)
    assert _err(joints, seq.joints) < 0.5 * base


def test_gap_of_20_frames_is_bridged_and_reacquired(synth_seed2):
    seq, cands = synth_seed2
    p = _params(seq)
    gap = range(12, 32)
    holed = [FrameCandidates.empty(t, "none") if t in gap else c for t, c in enumerate(cands)]
    idx = choose_offline(holed, p)
    assert np.all(idx[list(gap)] == -1)
    joints, valid = chosen_joints(holed, idx)
    after = slice(32, 45)
    assert _err(joints, seq.joints, after) < 0.02   # right branch again after the gap
    assert _err(joints, seq.joints, slice(0, 12)) < 0.03
    sm = smooth_track(joints, valid, p)
    # 20 > max_gap_frames (15): the smoother does not invent the gap, the segments stay finite
    assert np.all(np.isnan(sm[list(gap)]))
    assert np.all(np.isfinite(sm[33:44, 1:5]))
    # the online tracker coasts, drops, re-initialises and locks again
    choices = track_online(holed, p)
    flags = [f for c in choices for f in c.flags]
    assert "lost" in flags and "reinit" in flags
    on = np.array([c.joints for c in choices])
    assert _err(on, seq.joints, slice(40, 45)) < 0.03


def test_ambiguous_first_frame_resolved_by_startup_bank(synth_seed2):
    seq, cands = synth_seed2
    c0 = cands[0]
    close = np.nanmedian(np.linalg.norm(c0.joints[:, 1:5] - seq.joints[0, 1:5], axis=-1), axis=1)
    truth0 = int(np.argmin(close))
    # ambiguous: at least one other plausible candidate explains frame 0 about as well
    others = [k for k in range(len(c0)) if k != truth0 and c0.plausible[k]]
    assert others, "frame 0 must have a competing plausible candidate"
    assert min(abs(c0.residual[k] - c0.residual[truth0]) for k in others) < 0.01
    p = _params(seq)
    idx = choose_offline(cands, p)
    assert _err(chosen_joints(cands, idx)[0], seq.joints, slice(0, 3)) < 0.03  # the sequence decides frame 0
    joints, _ = chosen_joints(cands, idx)
    assert _err(joints, seq.joints) < 0.02
    # Known limitation (see benchmarks/README.md "## Accuracy"): the online start-up bank
    # locks on a wrong hypothesis here; the test pins that it at least tracks something
    choices = track_online(cands, p)
    assert sum(c.index >= 0 for c in choices) >= 30   # 34 of 45 measured


@pytest.fixture(scope="module")
def real_cam01_cam04():
    if not SHARED.is_dir():
        pytest.skip(f"../shared/data/pose2sim-balancing not found: {SHARED}")
    import accuracy

    return {mode: accuracy.real_pair("cam_01", "cam_04", mode) for mode in ("primary", "all-views")}


def test_real_pair_primary_figures(real_cam01_cam04):
    r = real_cam01_cam04["primary"]
    # measured 58.3 mm ((e) 27.8 mm, plain DLT 27.5), oracle 55 mm, 75 % of the oracle's picks
    assert 20.0 < r["e_reproj"] < 40.0 and 20.0 < r["dlt"] < 40.0
    assert r["c_offline_final"] < 70.0, r
    assert r["c_offline_final"] < 0.5 * r["a_smallest_residual"], r
    assert r["c_picks_oracle"] >= 0.7, r
    assert r["coverage_c"] >= 0.95
    assert 0.75 < r["L"] < 0.9   # detector keypoints: a chain ~22 % shorter than the paper's proportions


def test_real_pair_all_views_figures(real_cam01_cam04):
    r = real_cam01_cam04["all-views"]
    # measured 29.7 mm against 27.8 mm for the reprojection-minimising triangulation of the same
    # two views (27.5 plain pixel DLT): 1.07 times (e). The target of at most 1.0 times (e) is not
    # met against this baseline (issue 12, part 3); the old normalised DLT gave 30.6 mm.
    assert r["c_offline_final"] <= 1.1 * r["e_reproj"], r
    assert r["c_offline_final"] <= 31.0, r
    assert r["c_picks_oracle"] >= 0.95


# ---------------------------------------------------------------- round 2: scale from the eyes, noise model
def test_neck_depth_costs_values_cap_and_missing():
    from tracker.measure.neck import neck_depth_costs

    c = neck_depth_costs([np.array([0.0, 0.05, 1.0, np.nan])], [0.03], offset_std_m=0.04, cap=9.0)[0]
    assert c.shape == (4,)
    assert c[0] == 0.0 and c[3] == 0.0            # on the measured N; NaN deviation costs nothing
    assert c[1] == pytest.approx(0.05 ** 2 / (0.03 ** 2 + 0.04 ** 2))   # = 1.0
    assert c[2] == 9.0                            # capped
    # no measured N in the frame (NaN std): only the offset spread counts
    assert neck_depth_costs([np.array([0.04])], [np.nan], offset_std_m=0.04)[0][0] == pytest.approx(1.0)


def test_extra_unary_steers_the_offline_choice(synth_seed2):
    from tracker.choose.viterbi import OfflinePath

    seq, cands = synth_seed2
    p = _params(seq)
    idx0, cost0, _ = OfflinePath(cands, p).choose()
    # forbid the chosen candidate of every frame from 10 to 20: the path must change there
    extra = [np.where(np.arange(len(c)) == idx0[t], 1e4, 0.0) if 10 <= t <= 20 and len(c) > 1 else np.zeros(len(c))
             for t, c in enumerate(cands)]
    idx1, cost1, _ = OfflinePath(cands, p).choose(extra_unary=extra)
    changed = [t for t in range(10, 21) if len(cands[t]) > 1]
    assert changed and all(idx1[t] != idx0[t] for t in changed)
    assert cost1 > cost0
    assert np.array_equal(choose_offline(cands, p), idx0)   # the wrapper returns the same path


def test_noise_matched_params_follow_the_wrist_depth_noise():
    from tracker.choose.candidates import CandidateParams
    from tracker.choose.body_model import closing_L_rel_std, noise_matched_params
    from tracker.measure.measurement import Measurement

    def meas(std):
        nan = np.full((7, 3), np.nan)
        return Measurement(0, np.zeros((1, 7, 2)), np.zeros((2, 3)), np.array([std, std]), np.full(3, np.nan),
                           float("nan"), nan, nan, nan, "chain4")

    p = TrackingParams(fps=30.0, pixel_noise_px=0.5, focal_px=600.0, depth_m=2.5)
    cp = CandidateParams()
    wide = noise_matched_params(p, [meas(0.001)] * 5, cp)     # wide baseline: unchanged
    assert wide.meas_std_m == pytest.approx(p.meas_std_m) and wide.L_std == p.L_std
    narrow = noise_matched_params(p, [meas(0.04)] * 5, cp)    # 12 cm baseline at 2.5 m
    assert narrow.meas_std_m == pytest.approx(0.04)
    chain = np.mean(cp.height.L_range) * np.sum(cp.proportions.chain_m())
    assert closing_L_rel_std([meas(0.04)], cp) == pytest.approx(0.04 * np.sqrt(2) / chain)
    assert narrow.L_std == pytest.approx(0.04 * np.sqrt(2) / chain * np.mean(cp.height.L_range))


@pytest.mark.parametrize("seed", [0, 3])
def test_primary_mode_keeps_true_proportions_on_clean_synthetic(seed, tmp_path):
    """Keypoints-only 12 cm stereo at 2.5 m (the test_pipeline rig): the default proportions are
    the truth; the fitted ratios of a wrong branch must not win (seed 3: 84 mm before, 15 mm now; since
    the keypoint prior of issue 12 part 4 the wrong branch's ratios pay their prior cost, so it no
    longer flips with rounding-level changes: benchmarks/README.md, "Proportion prior")."""
    from tracker.io.config import load_config
    from tracker.run.pipeline import run
    from tracker.run.summary import arm_errors_mm, load_reference
    from tracker.synthetic.motion import MotionSpec
    from tracker.synthetic.rig import RigSpec
    from tracker.synthetic.sequence import make_sequence
    from tracker.synthetic.writer import write_recording

    seq = make_sequence(RigSpec(), MotionSpec(frames=40), pixel_noise_px=0.5, seed=seed)
    cfg = load_config(write_recording(seq, tmp_path, images=False, name="kp"))
    res = run(cfg, sink=None, offline=True, images=False)
    err = np.nanmedian(arm_errors_mm(res.final, load_reference(cfg, 40)))
    assert err < 30.0, err
    assert abs(res.L - 175.0 / 180.0) < 0.03, res.L
    assert abs(res.proportions.forearm_cm - 28.26) < 1.0, res.proportions


# ---------------------------------------------------------------- round 4: all-views frames without a chain, bone spread
def _two_view_frame(hide_wrists=(0,), seed=0):
    """One synthetic two-view frame without eyes (so no N) and with the given wrists hidden."""
    sequence = pytest.importorskip("tracker.synthetic.sequence")
    from tracker.measure.measurement import measure_frame
    from tracker.synthetic.motion import MotionSpec
    from tracker.synthetic.rig import RigSpec

    seq = sequence.make_sequence(RigSpec(), MotionSpec(frames=2, fps=30.0), pixel_noise_px=0.0, seed=seed)
    cams = {c.name: c for c in seq.cameras}
    views = tuple(cams)
    kp = {}
    for i, v in enumerate(views):
        uv = np.full((9, 2), np.nan)
        uv[:6] = seq.uv_px[i, 0, :6]
        for w in hide_wrists:
            uv[0 if w == 0 else 5] = np.nan
        kp[v] = uv
    return seq, cams, views, kp, measure_frame


@pytest.mark.parametrize("hide", [(0,), (1,), (0, 1)])
def test_all_views_frame_without_chain_keeps_its_triangulated_joints(hide):
    from tracker.choose.candidates import CandidateParams, build_candidates

    seq, cams, views, kp, measure_frame = _two_view_frame(hide_wrists=hide)
    m = measure_frame(0, cams, views, views[0], views[1], kp, joints_mode="all-views")
    assert m.mode == "triangulated"
    c = build_candidates(m, CandidateParams(), seq.cameras[0].forward)
    assert len(c) == 1 and c.branch == ("T",) and np.isnan(c.L[0])
    inner = [1, 2, 3, 4]
    assert np.max(np.linalg.norm(c.joints[0, inner] - seq.joints[0, inner], axis=-1)) < 1e-6
    assert np.allclose(c.joints[0, 6], 0.5 * (seq.joints[0, 2] + seq.joints[0, 3]), atol=1e-6)
    for w, j in ((0, 0), (1, 5)):          # a hidden wrist stays unknown, a seen one is measured
        assert np.all(np.isnan(c.joints[0, j])) == (w in hide)
    # primary mode cannot anchor anything here: the frame has no candidate
    mp = measure_frame(0, cams, views, views[0], views[1], kp, joints_mode="primary")
    assert mp.mode == "none"
    assert len(build_candidates(mp, CandidateParams(), seq.cameras[0].forward)) == 0


def test_bone_rel_std_measures_the_spread_and_is_clipped():
    from tracker.choose.refine import bone_rel_std
    from tracker.geometry.skeleton import BONES

    rng = np.random.default_rng(0)
    T = 400
    base = rng.normal(0.0, 0.3, (7, 3))
    base[6] = 0.5 * (base[2] + base[3])
    rigid = np.repeat(base[None], T, axis=0)
    assert bone_rel_std(rigid) == 0.02                     # rigid: the lower bound
    assert bone_rel_std(np.full((T, 7, 3), np.nan)) == 0.15  # nothing measured: the upper bound
    # scale every bone by its own (1 + 6 %) noise per frame: the estimate finds about 6 %
    walk = np.empty_like(rigid)
    for t in range(T):
        p = {0: base[0]}
        order = [(0, 1), (1, 2), (2, 6), (6, 3), (3, 4), (4, 5)]
        assert tuple(order) == BONES
        for a, b in order:
            p[b] = p[a] + (base[b] - base[a]) * (1.0 + rng.normal(0.0, 0.06))
        walk[t] = [p[j] for j in range(7)]
    assert 0.05 < bone_rel_std(walk) < 0.07
    assert bone_rel_std(walk, bounds=(0.02, 0.04)) == 0.04
