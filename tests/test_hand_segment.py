"""The hand segment (issue 13): the measured hand centres end the chain, the wrists are inner joints."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tracker.choose.candidates import CandidateParams, build_candidates
from tracker.choose.hand_segment import (
    DEFAULT_HAND_CM,
    calibrate_hand_cm,
    hand_depth_terms,
    hand_path,
    place_combined_wrists,
    split_forearm,
)
from tracker.geometry.camera import Camera
from tracker.geometry.skeleton import Joint, Proportions
from tracker.measure.measurement import Measurement, combined_sides, wrist_rays_seen

J = Joint
PROPS = Proportions(forearm_cm=26.0, upper_arm_cm=30.0, shoulder_width_cm=36.0)
HAND_CM = 8.0


def _look_at(C, target):
    z = target - C
    z = z / np.linalg.norm(z)
    x = np.cross(-np.array([0.0, 0.0, 1.0]), z)
    x /= np.linalg.norm(x)
    return np.vstack([x, np.cross(z, x), z])


def _unit(v):
    return v / np.linalg.norm(v)


def _pose(rng, L: float, straight: tuple[bool, bool] = (False, False)) -> np.ndarray:
    """(9, 3) a random pose with exact bones at scale L: RHand..LHand chain + N (row 6) in the
    extended layout (7 = RHand, 8 = LHand). ``straight``: that side's hand continues its forearm."""
    f, u, s, h = (L * v / 100.0 for v in (PROPS.forearm_cm, PROPS.upper_arm_cm, PROPS.shoulder_width_cm, HAND_CM))
    P = np.full((9, 3), np.nan)
    P[J.R_SHOULDER] = np.array([0.0, 0.0, 1.4]) + rng.uniform(-0.1, 0.1, 3)
    across = _unit(np.array([1.0, 0.0, 0.0]) + 0.3 * rng.normal(size=3))
    P[J.L_SHOULDER] = P[J.R_SHOULDER] + s * across
    for sh, el, wr, hd, sign in ((J.R_SHOULDER, J.R_ELBOW, J.R_WRIST, 7, -1), (J.L_SHOULDER, J.L_ELBOW, J.L_WRIST, 8, 1)):
        d_up = _unit(np.array([0.3 * sign, 0.0, -1.0]) + 0.6 * rng.normal(size=3))
        P[el] = P[sh] + u * d_up
        d_fore = _unit(d_up + 0.9 * rng.normal(size=3))
        P[wr] = P[el] + f * d_fore
        d_hand = d_fore if straight[0 if hd == 7 else 1] else _unit(d_fore + 0.7 * rng.normal(size=3))
        P[hd] = P[wr] + h * d_hand
    P[J.NECK] = 0.5 * (P[J.R_SHOULDER] + P[J.L_SHOULDER])
    return P


def _camera(rng, centre) -> Camera:
    az = rng.uniform(-0.6, 0.6) - np.pi / 2      # in front of the person (-Y side)
    C = centre + rng.uniform(2.5, 4.0) * np.array([np.cos(az), np.sin(az), 0.0]) + np.array([0, 0, 0.2])
    R = _look_at(C, centre)
    K = np.array([[900.0, 0, 640], [0, 900.0, 360], [0, 0, 1]])
    return Camera("p", K, np.zeros(5), R, -R @ C, (1280, 720))


def _measurement(P: np.ndarray, cam: Camera, *, hide_wrists=(), mode="chain4", hide_hand=None) -> Measurement:
    sk = P[:7].copy()
    uv = cam.project(sk)
    for w in hide_wrists:
        uv[w] = np.nan
    ro, rd = cam.rays(uv)
    hands = P[[7, 8]].copy()
    if hide_hand is not None:
        hands[hide_hand] = np.nan
    neck = P[J.NECK] if mode != "chain4" else np.full(3, np.nan)
    return Measurement(0, uv[None], hands.copy(), np.full(2, 0.02), neck, 0.02 if mode != "chain4" else np.nan,
                       ro, rd, np.full((7, 3), np.nan), mode, (), hands, np.full(2, 0.02))


def _found(cands, P, L, joints) -> bool:
    ok = np.abs(cands.L - L) <= 1e-6 * L
    err = np.abs(cands.joints[:, joints] - P[None, joints]).max(axis=(1, 2))
    return bool(np.any(ok & (err <= 1e-6)))


#: a fine bracketing grid: the 8 cm hand bone puts up to three roots of one branch within 0.01 of L,
#: which the default 64-point grid can merge into one bracket (a limit of the solver's grid, not of
#: the segment; e.g. seed 1, case 1 below: roots at L 0.9749, 0.9794, 0.9824)
PARAMS = CandidateParams(proportions=PROPS, hand_cm=HAND_CM, grid=512)
CASES = [  # (hidden wrist keypoints, mode, hidden hand): n = 6, 5, 4 closed; 3 and 2 from N
    ((), "chain4", None), ((J.R_WRIST,), "chain4", None), ((J.L_WRIST,), "chain4", None),
    ((J.R_WRIST, J.L_WRIST), "chain4", None), ((), "occluded-right", 0), ((J.L_WRIST,), "occluded-right", 0),
    ((), "occluded-left", 1),
]


@settings(max_examples=30, deadline=None, derandomize=True)
@given(seed=st.integers(0, 2**32 - 1), case=st.integers(0, len(CASES) - 1))
def test_true_pose_among_the_roots_for_every_n(seed, case):
    """True joints on their rays, hands as the ends, known bones -> the true pose (and L) is a candidate;
    a side without its wrist keypoint has forearm + hand as one bone (a straight hand there)."""
    hide, mode, hide_hand = CASES[case]
    rng = np.random.default_rng(seed)
    L = rng.uniform(0.88, 1.08)
    P = _pose(rng, L, straight=(J.R_WRIST in hide, J.L_WRIST in hide))
    cam = _camera(rng, P[:7].mean(axis=0))
    m = _measurement(P, cam, hide_wrists=hide, mode=mode, hide_hand=hide_hand)
    cands = build_candidates(m, PARAMS, cam.forward, L_prior=L)
    joints = {"chain4": list(range(6)), "occluded-right": [2, 3, 4, 5], "occluded-left": [0, 1, 2, 3]}[mode]
    assert len(cands) > 0
    assert cands.joints.shape[1:] == (7, 3)
    assert _found(cands, P, L, joints), (seed, hide, mode)


def test_n_six_chain_labels_place_the_wrists():
    rng = np.random.default_rng(3)
    P = _pose(rng, 1.0)
    cam = _camera(rng, P[:7].mean(axis=0))
    cands = build_candidates(_measurement(P, cam), PARAMS, cam.forward)
    assert {len(b) for b in cands.branch} == {6}          # RWrist RElbow RShoulder LShoulder LElbow LWrist
    m4 = _measurement(P, cam, hide_wrists=(J.R_WRIST, J.L_WRIST))
    assert {len(b) for b in build_candidates(m4, PARAMS, cam.forward).branch} == {4}


def test_missing_wrist_keypoint_degrades_to_the_combined_bone():
    """A bent hand, its wrist keypoint missing: the elbows and shoulders still exact when the forearm
    and hand are collinear; with a bent wrist the pose is found at the combined bone's L, not lost."""
    rng = np.random.default_rng(11)
    P = _pose(rng, 0.95, straight=(True, False))
    cam = _camera(rng, P[:7].mean(axis=0))
    cands = build_candidates(_measurement(P, cam, hide_wrists=(J.R_WRIST,)), PARAMS, cam.forward)
    assert _found(cands, P, 0.95, list(range(6)))
    # the wrist is on the elbow -> hand segment at forearm / (forearm + hand)
    k = int(np.argmin(np.abs(cands.joints[:, :6] - P[None, :6]).max(axis=(1, 2))))
    frac = np.linalg.norm(cands.joints[k, J.R_WRIST] - cands.joints[k, J.R_ELBOW]) / np.linalg.norm(
        P[7] - cands.joints[k, J.R_ELBOW])
    assert frac == pytest.approx(PROPS.forearm_cm / (PROPS.forearm_cm + HAND_CM), rel=1e-9)


def test_hand_path_drops_the_missing_wrists():
    rd = np.ones((7, 3))
    full = (0, 1, 2, 3, 4, 5)
    assert hand_path(full, rd) == ((7, 0, 1, 2, 3, 4, 5, 8), ())
    rd[J.L_WRIST] = np.nan
    assert hand_path(full, rd) == ((7, 0, 1, 2, 3, 4, 8), (J.L_WRIST,))
    assert hand_path((5, 4, 3, 6), rd) == ((8, 4, 3, 6), (J.L_WRIST,))


def test_place_combined_wrists_and_split_forearm():
    jts = np.zeros((1, 9, 3))
    jts[0, J.L_ELBOW] = [0, 0, 0]
    jts[0, 8] = [0.34, 0, 0]
    out = place_combined_wrists(jts, PROPS, HAND_CM, (J.L_WRIST,))
    assert out[0, J.L_WRIST] == pytest.approx([0.26, 0, 0])
    assert np.all(out[0, J.R_WRIST] == 0)          # the other side untouched
    assert split_forearm(Proportions(forearm_cm=36.0), 8.0).forearm_cm == pytest.approx(28.0)
    assert split_forearm(Proportions(forearm_cm=12.0), 8.0).forearm_cm == pytest.approx(10.0)


def test_calibrate_hand_cm_prior_and_data():
    rng = np.random.default_rng(0)
    T = 200
    wr = rng.normal(size=(T, 2, 3))
    d = rng.normal(size=(T, 2, 3))
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    hands = wr + 0.06 * d                      # 6 cm in metres
    cm, n = calibrate_hand_cm(hands, wr, L=0.8)
    assert n == 2 * T and cm == pytest.approx(7.5, abs=0.01)     # 6 cm / 0.8
    few = np.full_like(hands, np.nan)
    few[:3] = hands[:3]
    assert calibrate_hand_cm(few, wr, L=0.8) == (DEFAULT_HAND_CM, 6)


def test_hand_depth_terms_need_a_hand_and_a_wrist_keypoint():
    rng = np.random.default_rng(5)
    P = _pose(rng, 1.0)
    cam = _camera(rng, P[:7].mean(axis=0))
    m = _measurement(P, cam, hide_wrists=(J.L_WRIST,))
    terms = hand_depth_terms(m, P[:7], cam)
    assert [t[0] for t in terms] == [J.R_WRIST]
    assert terms[0][2] == pytest.approx(float(cam.depth(P[J.R_WRIST])))
    assert terms[0][3] == pytest.approx(0.02)


# ----------------------------------------------------------------------------- end to end
@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    """A 24-frame rendered synthetic stereo recording (hands mode) and its true hand centres."""
    from tracker.synthetic.motion import MotionSpec
    from tracker.synthetic.rig import RigSpec
    from tracker.synthetic.sequence import make_sequence
    from tracker.synthetic.writer import write_recording

    seq = make_sequence(RigSpec(), MotionSpec(frames=24), pixel_noise_px=0.5, seed=1)
    return write_recording(seq, tmp_path_factory.mktemp("hs"), images=True, name="hs24"), seq


def test_exports_and_recording_carry_the_hands(rendered, tmp_path):
    import csv
    import json

    from test_rerun_log import read_rows, temporal

    from tracker.io.config import load_config
    from tracker.review.entities import HAND_BONES
    from tracker.run.pipeline import run_to_files

    path, seq = rendered
    cfg = load_config(path, ["experimental.hand_segment=true"])
    out, csv_p, json_p = tmp_path / "r.rrd", tmp_path / "r.csv", tmp_path / "r.json"
    res = run_to_files(cfg, out=out, exports=[csv_p, json_p], offline=True, images=False, progress=False)
    assert res.hands is not None and res.hands.shape == (24, 2, 3)
    seen = np.all(np.isfinite(res.hands), axis=2)
    assert seen.mean() > 0.8
    # the measured hand centres are near the true ones (rendered blobs, 12 cm stereo)
    err = np.linalg.norm(res.hands - seq.hands, axis=-1)[seen]
    assert np.median(err) < 0.05, np.median(err)
    rows = list(csv.DictReader(csv_p.open()))
    assert len(rows) == 24 * 7
    r0 = [r for r in rows if r["joint"] == "RWrist"]
    for t, r in enumerate(r0):
        if seen[t, 0]:
            assert float(r["RHand_x"]) == pytest.approx(res.hands[t, 0, 0], abs=1e-6)
        else:
            assert r["RHand_x"] == ""
    frames = json.loads(json_p.read_text())["frames"]
    t = int(np.flatnonzero(seen[:, 1])[0])
    assert frames[t]["LHand_z"] == pytest.approx(res.hands[t, 1, 2], abs=1e-6)
    # the .rrd: the hand bone per side from the chosen wrist to the hand
    hb = temporal(read_rows(out).get("/" + HAND_BONES, []))
    assert any(r.get("LineStrips3D:labels") for r in hb)


def test_hand_segment_off_keeps_the_old_layout(rendered):
    from tracker.io.config import load_config
    from tracker.run import pipeline, summary

    cfg = load_config(rendered[0], ["experimental.hand_segment=false"])
    res = pipeline.run(cfg, sink=None, offline=True, images=False, max_frames=8)
    assert res.hands is None
    assert not any(k.startswith(("RHand", "LHand")) for k in summary.result_columns(res))


@pytest.mark.parametrize("value, match", [("maybe", "experimental.hand_segment: must be true, false or 'auto', got 'maybe'"),
                                          ("1", "experimental.hand_segment: must be true, false or 'auto', got 1"),
                                          ("'Auto'", "experimental.hand_segment: must be true, false or 'auto'")])
def test_bad_hand_segment_value_names_the_key(rendered, value, match):
    from tracker.errors import ConfigError
    from tracker.io.config import load_config

    with pytest.raises(ConfigError) as ei:
        load_config(rendered[0], [f"experimental.hand_segment={value}"])
    assert match in str(ei.value) and "recording.toml" in str(ei.value), str(ei.value)
    assert "\n" not in str(ei.value)


def test_missing_wrist_keypoint_is_flagged_in_the_sources():
    from tracker.measure.measurement import measure_frame

    rng = np.random.default_rng(2)
    P = _pose(rng, 1.0, straight=(True, False))
    a = _camera(rng, P[:7].mean(axis=0))
    b = Camera("s", a.K, np.zeros(5), a.R, a.t + np.array([-0.12, 0.0, 0.0]), a.size_wh)
    kp = {}
    for name, cam in (("p", a), ("s", b)):
        uv = np.full((9, 2), np.nan)
        uv[:6] = cam.project(P[:6])
        kp[name] = uv
    kp["p"][J.R_WRIST] = np.nan
    m = measure_frame(0, {"p": a, "s": b}, ("p", "s"), "p", "s", kp, wrists_override=P[[7, 8]],
                      wrist_std_override=np.full(2, 0.02), neck_override=np.full(3, np.nan), hand_segment=True)
    assert m.mode == "chain4"
    assert "hand-segment:right-wrist-missing" in m.sources and "hand-segment:left-wrist-missing" not in m.sources
    assert np.array_equal(m.hands, P[[7, 8]]) and m.hand_std_m.tolist() == [0.02, 0.02]
    cands = build_candidates(m, PARAMS, a.forward)
    assert _found(cands, P, 1.0, list(range(6)))
    off = measure_frame(0, {"p": a, "s": b}, ("p", "s"), "p", "s", kp, wrists_override=P[[7, 8]],
                        wrist_std_override=np.full(2, 0.02), neck_override=np.full(3, np.nan))
    assert off.hands is None and not any(s.startswith("hand-segment") for s in off.sources)
    # the one rule behind that note, the stage's and the pipeline's "hand-segment-combined" flags
    assert wrist_rays_seen(m.ray_d).tolist() == [False, True]
    assert combined_sides(m.wrists, wrist_rays_seen(m.ray_d)) == ["right"]


def test_combined_sides_need_a_chain_end_and_no_wrist_keypoint():
    ends = np.array([[0.1, 0.2, 2.0], [np.nan, np.nan, np.nan]])
    assert combined_sides(ends, np.array([False, False])) == ["right"]   # no left chain end
    assert combined_sides(ends, np.array([True, False])) == []
    assert combined_sides(np.zeros((2, 3)), np.array([False, False])) == ["right", "left"]


@pytest.mark.parametrize("ends", [(False, True), (True, False), (False, False)])
def test_a_side_ending_at_its_measured_wrist(ends):
    """``Measurement.hand_ends`` False on a side: that chain ends at the measured wrist (n one less
    per such side) and the true pose is still a root; the refinement pins that wrist at its depth."""
    from dataclasses import replace as dc_replace

    from tracker.choose.hand_segment import hand_depth_terms

    rng = np.random.default_rng(5)
    P = _pose(rng, 1.0)
    cam = _camera(rng, P[:7].mean(axis=0))
    m = _measurement(P, cam)
    m = dc_replace(m, wrists=P[[J.R_WRIST, J.L_WRIST]].copy(), wrist_std_m=np.array([0.005, 0.006]),
                   hand_ends=np.array(ends))
    cands = build_candidates(m, PARAMS, cam.forward)
    assert {len(b) for b in cands.branch} == {6 - sum(not e for e in ends)}
    assert _found(cands, P, 1.0, list(range(6)))
    terms = hand_depth_terms(m, P[:7], cam)
    for s, w in enumerate((J.R_WRIST, J.L_WRIST)):
        (t,) = [t for t in terms if t[0] == w]
        assert t[2] == pytest.approx(float(cam.depth(P[w])))
        assert t[3] == (m.wrist_std_m[s] if not ends[s] else m.hand_std_m[s])
