"""The run's verdict on itself (tracker.run.verdict, issue 26 part 2): each check on constructed
tracks that agree with their keypoints, and on planted faults."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from tracker.run.verdict import CONSISTENT, DOUBTFUL, FAILED, Verdict, depth_bias, judge, triangulated
from tracker.synthetic.motion import MotionSpec
from tracker.synthetic.rig import RigSpec
from tracker.synthetic.sequence import make_sequence


def _scene(baseline_m: float = 0.3, noise_px: float = 1.0, azimuths=(), seed: int = 0):
    """(frames, true joints (T, 7, 3), keypoints (T, V, 7, 2), cameras): the joints seen by the rig with
    Gaussian pixel noise."""
    n = 2 + len(azimuths)
    seq = make_sequence(RigSpec(baseline_m=baseline_m, distance_m=2.5, n_views=n, extra_azimuths_deg=tuple(azimuths)),
                        MotionSpec(frames=60), pixel_noise_px=0.0, seed=seed)
    rng = np.random.default_rng(seed)
    X = seq.joints
    uv = np.stack([c.project(X.reshape(-1, 3)).reshape(len(X), 7, 2) for c in seq.cameras], axis=1)
    uv = uv + rng.normal(0.0, noise_px, uv.shape)
    return np.arange(len(X)), X, uv, list(seq.cameras)


def _judge(X, uv, cams, *, primary=True, **kw):
    fit = [0] if primary else list(range(len(cams)))
    return judge(np.arange(len(X)), X, uv, cams, fit_views=fit, held_out=1 if primary else None,
                 primary_mode=primary, pixel_noise_px=1.0, **kw)


@pytest.mark.parametrize("primary", [True, False])
def test_the_true_track_is_consistent(primary):
    _, X, uv, cams = _scene()
    v = _judge(X, uv, cams, primary=primary)
    assert v.kind == CONSISTENT and v.reasons == () and v.line() == "verdict: consistent", v
    assert v.figures["estimated_share"] == 1.0
    if primary:   # the held-out depths scatter about the track's within about one of their sigmas
        assert v.figures["held_out"]["q"] < 1.5


def test_depths_pushed_along_the_primary_rays_are_doubtful():
    """The track 15 % deeper along the primary view's rays (a wrong scale: the primary view cannot see
    it): the held-out view's elbows and shoulders say so."""
    _, X, uv, cams = _scene()
    c = cams[0].center
    wrong = c + 1.15 * (X - c)
    v = _judge(wrong, uv, cams)
    assert v.kind == DOUBTFUL and "the held-out view" in v.reasons[0], v
    fig, q_t = depth_bias(triangulated(cams, uv, 0), wrong)
    assert fig["q"] > 2.5 and fig["bias_m"] > 0.2     # 15 % of 2.5 m deeper, every frame
    assert q_t.shape == (len(X),) and np.all(q_t > 1.0)


def test_a_track_far_from_its_keypoints_fails():
    """Shifted 0.5 m sideways: every view misses it by tens of pixels, far beyond the triangulation."""
    _, X, uv, cams = _scene()
    v = _judge(X + np.array([0.5, 0.0, 0.0]), uv, cams, primary=False)
    assert v.kind == FAILED and v.line().startswith("verdict: failed (the final track's joints miss their keypoints")
    assert v.ranges == ((0, len(X) - 1, FAILED),)


def test_a_few_bad_frames_are_listed_without_failing_the_run():
    _, X, uv, cams = _scene()
    bad = X.copy()
    bad[20:22] += np.array([0.5, 0.0, 0.0])
    v = _judge(bad, uv, cams, primary=False)
    assert v.kind == CONSISTENT and (20, 21, FAILED) in v.ranges, v


@pytest.mark.parametrize("share, kind", [(0.4, FAILED), (0.8, DOUBTFUL), (0.95, CONSISTENT)])
def test_coverage(share, kind):
    _, X, uv, cams = _scene()
    track = X.copy()
    track[int(share * len(X)):] = np.nan
    v = _judge(track, uv, cams, primary=False)
    assert v.kind == kind, v
    assert v.figures["estimated_share"] == pytest.approx(int(share * len(X)) / len(X))


def test_the_scale_clause_comes_first_and_makes_it_doubtful():
    _, X, uv, cams = _scene()
    v = _judge(X, uv, cams, primary=False, scale_line="the data point to a height below 130 cm")
    assert v.kind == DOUBTFUL and v.reasons == ("the data point to a height below 130 cm",)


def test_primary_mode_on_a_wide_pair_is_doubtful():
    """Views 90 degrees apart at the person: their own triangulation beats one view's rays."""
    _, X, uv, cams = _scene(azimuths=(90.0,))
    cams, uv = [cams[0], cams[2]], uv[:, [0, 2]]
    v = _judge(X, uv, cams)
    assert v.kind == DOUBTFUL and any("deg apart at the person" in r for r in v.reasons), v
    assert 80.0 < v.figures["vergence_deg"] < 100.0
    assert _judge(X, uv, cams, primary=False).kind == CONSISTENT


def test_the_wide_pair_is_named():
    """Three views, the third 90 degrees round: the clause names the widest pair, not the first two."""
    _, X, uv, cams = _scene(azimuths=(90.0,))
    v = _judge(X, uv, cams)
    said = [r for r in v.reasons if "deg apart at the person" in r]
    pairs = (f"({cams[0].name} and {cams[2].name})", f"({cams[1].name} and {cams[2].name})")
    assert len(said) == 1 and any(p in said[0] for p in pairs), said


def test_verdict_line_and_dict():
    v = Verdict(FAILED, ("a", "b"), ((3, 5, FAILED),), {"x": 1})
    assert v.line() == "verdict: failed (a; b)"
    assert v.as_dict() == {"kind": FAILED, "line": "verdict: failed (a; b)", "reasons": ["a", "b"],
                           "ranges": [[3, 5, FAILED]], "figures": {"x": 1}}


def test_a_failed_run_warns_and_exports_its_verdict(tmp_path, caplog, monkeypatch):
    """Through the pipeline: the summary line, the JSON export's "verdict", one WARNING when failed."""
    import json

    from tracker.io.config import load_config
    from tracker.run import pipeline
    from tracker.synthetic.writer import write_recording

    seq = make_sequence(RigSpec(baseline_m=0.3), MotionSpec(frames=30), pixel_noise_px=1.0, seed=2)
    cfg = load_config(write_recording(seq, tmp_path / "rec", images=False, name="v"))
    out = tmp_path / "v.json"
    res = pipeline.run_to_files(cfg, out=None, exports=[out], offline=True, images=False, progress=False)
    assert res.summary["verdict"].startswith("verdict: ")
    assert json.loads(out.read_text())["meta"]["verdict"] == res.summary["verdict"]
    assert pipeline.format_summary(res.summary).splitlines()[2] == "  " + res.summary["verdict"]
    # a planted fault: the final track moved half a metre sideways after the offline pass
    real = pipeline._with_offline

    def shifted(result, off, margin):
        r = real(result, off, margin)
        return pipeline.replace(r, smoothed=r.smoothed + np.array([0.5, 0.0, 0.0]))
    monkeypatch.setattr(pipeline, "_with_offline", shifted)
    sink = _Events()
    with caplog.at_level(logging.WARNING, logger="tracker"):
        res = pipeline.run(cfg, sink=sink, offline=True, images=False)
    assert res.summary["verdict_detail"]["kind"] == FAILED
    assert [r.getMessage() for r in caplog.records if r.getMessage().startswith("verdict: failed")] == \
        [res.summary["verdict"]]
    # the recording has the failed frames as one event where they start
    assert [(f, lvl) for f, lvl, text in sink.events if text.startswith("verdict: failed on frames 0-29")] == \
        [(0, "WARN")], sink.events


class _Events:
    """A sink that keeps its events and ignores the rest."""

    def __init__(self):
        self.events = []

    def log_event(self, frame, level, text):
        self.events.append((frame, level, text))

    def __getattr__(self, name):
        return lambda *a, **k: None


@pytest.mark.parametrize("joints, body25", [("elbows", [3, 6]), ("shoulders", [2, 5])])
def test_primary_mode_does_not_use_the_stereo_views_inner_joints(tmp_path, joints, body25):
    """Primary mode's estimate does not use the stereo view's elbows and shoulders (issue 26): shifted
    80 px there, the final track is the same to the bit, and the verdict, whose held-out check reads
    them, fails the run."""
    from tracker.io.config import load_config
    from tracker.run.pipeline import run
    from tracker.synthetic.writer import write_recording

    seq = make_sequence(RigSpec(baseline_m=0.3, distance_m=2.5), MotionSpec(frames=40), pixel_noise_px=1.0, seed=7)
    finals, verdicts = [], []
    for shift in (0.0, 80.0):
        uv = seq.uv25_px.copy()
        uv[1][:, body25, 0] += shift
        from dataclasses import replace
        cfg = load_config(write_recording(replace(seq, uv25_px=uv), tmp_path / f"s{shift:g}", images=False, name="h"))
        res = run(cfg, sink=None, offline=True, images=False)
        finals.append(res.final)
        verdicts.append(res.summary["verdict_detail"])
    np.testing.assert_array_equal(finals[0], finals[1])
    assert verdicts[0]["kind"] == CONSISTENT and verdicts[1]["kind"] == FAILED, verdicts
    assert "in the held-out view cam1, the elbows and shoulders miss their keypoints" in verdicts[1]["line"]


def test_views_whose_keypoints_do_not_meet_in_3d_fail():
    """The stereo camera's calibration tilted by 10 degrees (the keypoints are the true camera's): the
    views' own triangulation misses them by far more than a detector's error, whatever the track."""
    from tracker.geometry.camera import Camera

    _, X, uv, cams = _scene()
    good = _judge(X, uv, cams)
    assert good.figures["triangulation_px"] < 2.0          # 1 px of noise per coordinate
    a = np.radians(10.0)
    tilt = np.array([[1.0, 0.0, 0.0], [0.0, np.cos(a), -np.sin(a)], [0.0, np.sin(a), np.cos(a)]])
    c = cams[1]
    wrong = [cams[0], Camera(c.name, c.K, c.dist, tilt @ c.R, tilt @ c.t, c.size_wh)]
    v = _judge(X, uv, wrong)
    longest = max(c.size_wh)
    assert v.kind == FAILED and v.reasons[0].startswith("the views' keypoints do not meet in 3D"), v
    assert v.figures["triangulation_px"] > 0.04 * longest


def test_the_depth_precision_follows_the_baseline():
    """The views' own triangulation's depth 1-sigma at the keypoints' noise: a 5 cm baseline fixes the
    depth about 6 x worse than a 30 cm one at the same distance (depth sigma ~ Z^2 / (f b))."""
    from tracker.run.summary import depth_line

    figs = {}
    for b in (0.3, 0.05):
        _, X, uv, cams = _scene(baseline_m=b)
        figs[b] = _judge(X, uv, cams).figures["depth_sigma_mm"]
    assert 4.0 < figs[0.05] / figs[0.3] < 8.0, figs
    line = depth_line({"verdict_detail": {"figures": {"depth_sigma_mm": 31.4}}})
    assert line.startswith("depth: the cameras fix the elbows' and shoulders' depth to +-31 mm (1-sigma")
    assert depth_line({"verdict_detail": {"figures": {}}}) == ""


def test_where_one_view_sees_the_arms_primary_is_not_told_to_run_all_views():
    """A wide pair (1.5 m at 2.5 m, about 33 degrees): primary is doubtful and told to run all-views,
    unless the stereo view sees no elbow nor shoulder; all-views on those keypoints is doubtful."""
    _, X, uv, cams = _scene(baseline_m=1.5)
    assert any(r.startswith("primary mode on views") for r in _judge(X, uv, cams).reasons)
    hidden = uv.copy()
    hidden[:, 1, 1:5] = np.nan
    v = _judge(X, hidden, cams)
    assert not any("run all-views" in r for r in v.reasons) and v.figures["inner_two_view_share"] == 0.0, v
    av = _judge(X, hidden, cams, primary=False)
    assert av.kind == DOUBTFUL and any(r.startswith("two or more views see only 0 % of the elbows and shoulders")
                                       for r in av.reasons), av


def _chain_at_L1() -> float:
    """The default proportions' keypoint chain at L = 1 (2 forearms, 2 upper arms, shoulders), metres."""
    from tracker.geometry.skeleton import Proportions

    return float(Proportions().chain_m().sum())


@pytest.mark.parametrize("L, window, range_cm, side", [
    (0.770, (0.483, 0.7778), (100.0, 140.0), "top"),    # the shared take against 100-140 cm, after the fix
    (0.740, (0.725, 1.111), (150.0, 200.0), None),      # near the foot, but the data point inside the range
    (0.620, (0.483, 0.7778), (100.0, 140.0), None),     # inside its window: nothing said, whatever the data
    (0.760, (0.483, 0.7778), (100.0, 140.0), None),     # 2.3 % below the top, data inside: nothing said
])
def test_an_L_near_its_windows_end_is_doubtful_only_where_the_data_point_beyond(L, window, range_cm, side):
    """The scale check beside the edge's: within 3 % of an end, doubtful when the views' own
    triangulation points to heights wholly beyond the range there, naming them."""
    _, X, uv, cams = _scene(azimuths=(60.0,))
    from tracker.choose.proportions import bone_lengths

    h = 180.0 * sum(b.sum(axis=1) for b in bone_lengths(X).values()).mean() / _chain_at_L1()
    if side is None and L == 0.760:   # a person the range admits: scale the scene's chain into it
        range_cm = (100.0, h + 1.0)
    v = _judge(X, uv, cams, primary=False, chain_m_at_L1=_chain_at_L1(), height_margin=0.21,
               scale=(L, window, range_cm))
    said = [r for r in v.reasons if r.startswith(f"L {L:.3f} is near the")]
    if side is None:
        assert not said, v.reasons
        return
    assert h > range_cm[1], h   # the scene's person is above 140 cm
    assert v.kind == DOUBTFUL and len(said) == 1, v.reasons
    named = v.figures["height_cm_triangulated"]
    assert abs(named - h) < 5.0, (named, h)   # 1 px noise, three views: the chain to a few cm
    assert f"near the {side} of the window the configured 100-140 cm allow" in said[0]
    assert f"point to a person of {named:.0f}-{1.21 * named:.0f} cm" in said[0], said[0]


def test_a_bridge_longer_than_the_gap_the_tracker_allows_is_doubtful():
    """The final track estimated across frames 20-49 with no measurement of their own (the shared
    take's stereo view missing for its middle half bridged 50 frames, 0.36 m wrist errors there, and
    was 'consistent'): doubtful beyond tracking.max_gap_frames, naming the frames; shorter is not."""
    _, X, uv, cams = _scene()
    v = _judge(X, uv, cams, primary=False, bridges=[(3, 7), (20, 49)], max_gap_frames=15)
    assert v.kind == DOUBTFUL, v
    assert v.reasons == ("the final track bridges frames 20-49 (30) with no measurement of their own (more than "
                         "tracking.max_gap_frames = 15 in a row)",), v.reasons
    assert v.figures["long_bridges"] == [[20, 49]]
    assert _judge(X, uv, cams, primary=False, bridges=[(3, 7), (20, 34)], max_gap_frames=15).kind == CONSISTENT


def test_no_frame_seen_by_two_views_is_never_consistent():
    """Every view but one without keypoints (a stereo folder of empty frames, a wrong keypoints.model):
    nothing checks the track. With no estimate it was 'consistent' (a new user's sweep): failed."""
    _, X, uv, cams = _scene()
    one = uv.copy()
    one[:, 1] = np.nan
    v = _judge(np.full_like(X, np.nan), one, cams, primary=False)
    assert v.kind == FAILED and v.reasons == (
        "the final track estimates no frame, and no frame's keypoints are seen by two views",), v
    v = _judge(X, one, cams)
    assert v.kind == DOUBTFUL and v.reasons[0].startswith("no frame's keypoints are seen by two views"), v
    assert "(100 % of the frames estimated)" in v.reasons[0] and v.figures["estimated_share"] == 1.0


@pytest.mark.parametrize("range_cm, named", [((100.0, 101.0), True), ((150.0, 200.0), False)])
def test_a_track_with_no_estimate_names_a_height_range_that_excludes_the_person(range_cm, named):
    """Nothing estimated (L has no root in the window a 100-101 cm range allows): the coverage clause
    names the height the views' triangulation points to, outside the range (it said 0 % alone, and the
    run's error line 'no-estimate in 100 of 100 frames'; a new user's sweep). A range that admits the
    person adds nothing."""
    _, X, uv, cams = _scene(azimuths=(60.0,))
    v = _judge(np.full_like(X, np.nan), uv, cams, primary=False, chain_m_at_L1=_chain_at_L1(),
               height_margin=0.21, scale=(float("nan"), (0.48, 0.56), range_cm))
    assert v.kind == FAILED and v.reasons[0].startswith("the final track estimates 0 % of the frames two views see")
    said = "outside the configured 100-101 cm: widen skeleton.height_min_cm / skeleton.height_max_cm"
    assert (said in v.reasons[0]) is named, v.reasons
    assert v.figures.get("height_outside_range", False) is named
    if named:
        h = v.figures["height_cm_triangulated"]
        assert f"point to a person of {h:.0f}-{1.21 * h:.0f} cm" in v.reasons[0] and 150.0 < h < 200.0, v.reasons


def test_a_calibration_in_millimetres_is_named():
    """Translations written in millimetres on a narrow rig pass the calibration's rig-span check (a
    6 cm pair: 60 'm'), and the keypoints, being the same, agree: the views' triangulation points to
    a person of about 1.7 km, and the clause now says what that means (a new user's sweep)."""
    from tracker.geometry.camera import Camera

    _, X, uv, cams = _scene(baseline_m=0.06)
    mm = [Camera(c.name, c.K, c.dist, c.R, 1000.0 * c.t, c.size_wh) for c in cams]
    kw = dict(primary=False, chain_m_at_L1=_chain_at_L1(), height_margin=0.21,
              scale=(1.111, (0.725, 1.111), (150.0, 200.0)), scale_line="the data point to a height above 200 cm")
    v = _judge(1000.0 * X, uv, mm, **kw)
    assert v.kind == DOUBTFUL and v.figures["height_cm_triangulated"] > 100_000, v
    assert "; the calibration's translations in millimetres? they must be metres)" in v.reasons[0], v.reasons
    v = _judge(np.full_like(X, np.nan), uv, mm, **kw)   # nothing tracked: not sent to the height range
    said = [r for r in v.reasons if r.startswith("the final track estimates 0 %")]
    assert said and "millimetres" in said[0] and "widen" not in said[0], v.reasons
    assert "millimetres" not in " ".join(_judge(X, uv, cams, **kw).reasons)   # in metres: not said
