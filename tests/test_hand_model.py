"""Hands mode's model of the hand chosen per recording (``measurements.hand_segment = "auto"``, run.hand_model)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from test_hand_segment import _camera, _pose, rendered  # noqa: F401  (the fixture is used by name)

from tracker.geometry.camera import Camera
from tracker.measure.measurement import as_hand_segment, measure_frame
from tracker.measure.wrist_depth import HAND_AS_WRIST_STD_M
from tracker.run import hand_model
from tracker.run.stages import on_wrist_rays


def _frame(seed: int, hide: tuple[int, ...], no_hand: tuple[int, ...], fuse: bool):
    """A random pose seen by a 12 cm pair; keypoints 0..5 with ``hide`` unseen in the primary view;
    the hands (true centres, depth 1-sigma 1-3 cm) with ``no_hand`` not measured."""
    rng = np.random.default_rng(seed)
    P = _pose(rng, float(rng.uniform(0.85, 1.1)))
    a = _camera(rng, P[:7].mean(axis=0))
    b = Camera("s", a.K, np.zeros(5), a.R, a.t + np.array([-0.12, 0.0, 0.0]), a.size_wh)
    kp = {}
    for name, cam in (("p", a), ("s", b)):
        uv = np.full((9, 2), np.nan)
        uv[:6] = cam.project(P[:6]) + rng.normal(0.0, 2.0, (6, 2))
        kp[name] = uv
    for j in hide:
        kp["p"][j] = np.nan
    hands = P[[7, 8]].copy()
    hstd = rng.uniform(0.01, 0.03, 2)
    for s in no_hand:
        hands[s], hstd[s] = np.nan, np.nan
    common = dict(neck_override=np.full(3, np.nan), fuse_keypoint_wrists=fuse)
    return {"p": a, "s": b}, kp, hands, hstd, common


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), hide=st.sets(st.sampled_from([0, 1, 2, 3, 4, 5]), max_size=3),
       no_hand=st.sets(st.sampled_from([0, 1]), max_size=2), fuse=st.booleans())
def test_the_twin_is_the_segment_measured_directly(seed, hide, no_hand, fuse):
    """``as_hand_segment`` of the hand-as-wrist measurement (with the hands kept at their own pixels)
    is what ``measure_frame(hand_segment=True)`` measures from the same hands and keypoints."""
    cams, kp, hands, hstd, common = _frame(seed, tuple(hide), tuple(no_hand), fuse)
    direct = measure_frame(0, cams, ("p", "s"), "p", "s", kp, wrists_override=hands, wrist_std_override=hstd,
                           hand_segment=True, **common)
    as_wrist = on_wrist_rays(cams["p"], hands, kp["p"][[0, 5]])
    w_std = np.where(np.isfinite(as_wrist).all(axis=1), hstd, np.nan)
    m = measure_frame(0, cams, ("p", "s"), "p", "s", kp, wrists_override=as_wrist, wrist_std_override=w_std,
                      segment_hands=(hands, hstd), **common)
    assert m.hands is None and m.segment_hands is not None
    twin = as_hand_segment(m)
    assert twin.mode == direct.mode
    np.testing.assert_allclose(twin.wrists, direct.wrists, atol=1e-9, equal_nan=True)
    np.testing.assert_allclose(twin.wrist_std_m, direct.wrist_std_m, atol=1e-12, equal_nan=True)
    np.testing.assert_array_equal(twin.hands, direct.hands)
    np.testing.assert_array_equal(twin.hand_std_m, direct.hand_std_m)
    if direct.hand_ends is None:
        assert twin.hand_ends is None
    else:
        np.testing.assert_array_equal(twin.hand_ends, direct.hand_ends)
    assert sorted(twin.sources) == sorted(direct.sources)


def test_a_measurement_without_kept_hands_is_its_own_twin():
    cams, kp, hands, hstd, common = _frame(3, (), (), True)
    m = measure_frame(0, cams, ("p", "s"), "p", "s", kp, wrists_override=hands, wrist_std_override=hstd, **common)
    assert as_hand_segment(m) is m


def test_on_wrist_rays_keeps_the_depth_and_drops_a_missing_wrist():
    cams, kp, hands, _, _ = _frame(5, (0,), (), True)
    P = cams["p"]
    w = on_wrist_rays(P, hands, kp["p"][[0, 5]])
    assert np.isnan(w[0]).all()
    assert P.depth(w[1]) == pytest.approx(P.depth(hands[1]), abs=1e-9)
    np.testing.assert_allclose(P.project(w[1]), kp["p"][5], atol=1e-6)


def test_hand_weight_is_the_hands_share_of_the_wrists_variance():
    cams, kp, hands, hstd, common = _frame(7, (), (), True)
    as_wrist = on_wrist_rays(cams["p"], hands, kp["p"][[0, 5]])
    m = measure_frame(0, cams, ("p", "s"), "p", "s", kp, wrists_override=as_wrist, wrist_std_override=hstd,
                      segment_hands=(hands, hstd), **common)
    # fused by variances: the hand's share is w_std^2 / (hand std^2 + HAND_AS_WRIST_STD_M^2), in [0, 1]
    want = m.wrist_std_m ** 2 / (hstd ** 2 + HAND_AS_WRIST_STD_M ** 2)
    assert hand_model.hand_weight([m]) == pytest.approx(float(np.median(want)))
    assert 0.0 < hand_model.hand_weight([m]) < 1.0
    alone = measure_frame(0, cams, ("p", "s"), "p", "s", kp, wrists_override=as_wrist, wrist_std_override=hstd,
                          segment_hands=(hands, hstd), neck_override=np.full(3, np.nan))
    assert hand_model.hand_weight([alone]) == 1.0      # no fusion: the wrist is the hand
    assert np.isnan(hand_model.hand_weight([]))


def test_agreement_is_the_median_depth_offset_in_sigmas():
    cam = _camera(np.random.default_rng(1), np.array([0.0, 0.0, 1.2]))
    T = 5
    pts = np.tile(cam.center + 2.5 * cam.forward, (T, 4, 1)) + np.random.default_rng(2).normal(0, 0.05, (T, 4, 3))
    std = np.full((T, 4), 0.1)
    track = np.full((T, 7, 3), np.nan)
    shift = np.array([0.0, 0.05, 0.1, 0.2, 0.4])    # metres along the primary axis, per frame
    for k, j in enumerate((1, 2, 3, 4)):
        track[:, j] = pts[:, k] + shift[:, None] * cam.forward
    assert hand_model.agreement(track, (pts, std), cam) == pytest.approx(1.0, abs=1e-9)   # median 0.1 m / 0.1
    std[:, 0] = np.nan   # a joint without a stereo depth is left out
    assert hand_model.agreement(track, (pts, std), cam) == pytest.approx(1.0, abs=1e-9)
    assert np.isnan(hand_model.agreement(track, (pts, np.full((T, 4), np.nan)), cam))


def _choice(rendered_path, weight_min, monkeypatch, agreements):
    """choose_hand_model on the rendered recording's measurements, the offline passes stubbed."""
    from tracker.io.config import load_config
    from tracker.run.params import make_params
    from tracker.run.recording import Recording

    cfg = load_config(rendered_path, ["experimental.hand_segment=auto", "measurements.wrists=hands"])
    rec = Recording(cfg, need_images=False)
    params = make_params(cfg, rec.cameras, rec.views)
    rec.close()
    monkeypatch.setattr(hand_model, "HAND_WEIGHT_MIN", weight_min)
    seq = iter(agreements)
    monkeypatch.setattr(hand_model, "agreement", lambda track, inner, primary: next(seq))
    cams, kp, hands, hstd, common = _frame(11, (), (), True)
    calls = []
    meas = [measure_frame(t, {cfg.cameras.primary: cams["p"], cfg.cameras.stereo: cams["s"]},
                          params.views, cfg.cameras.primary, cfg.cameras.stereo,
                          {cfg.cameras.primary: kp["p"], cfg.cameras.stereo: kp["s"]},
                          wrists_override=on_wrist_rays(cams["p"], hands, kp["p"][[0, 5]]), wrist_std_override=hstd,
                          segment_hands=(hands, hstd), **common) for t in range(3)]
    first = ("first", np.zeros((3, 7, 3)))

    def offline_of(ms):
        calls.append(ms)
        return ("second", np.ones((3, 7, 3)))
    return hand_model.choose_hand_model(meas, params, first, offline_of, lambda o: o[1]), meas, calls


def test_the_model_that_agrees_better_is_kept(rendered, monkeypatch):   # noqa: F811
    (off, meas_out, choice), meas, calls = _choice(rendered[0], 0.0, monkeypatch, [0.8, 0.5])
    assert choice.model == hand_model.SEGMENT and off[0] == "second"
    assert choice.agreement == {hand_model.AS_WRIST: 0.8, hand_model.SEGMENT: 0.5}
    assert len(calls) == 1 and all(m.hands is not None for m in calls[0]) and meas_out is calls[0]
    assert choice.line().startswith("hand model: hand-segment (elbows and shoulders")
    (off, meas_out, choice), meas, _ = _choice(rendered[0], 0.0, monkeypatch, [0.5, 0.8])
    assert choice.model == hand_model.AS_WRIST and off[0] == "first" and meas_out is meas
    (off, _, choice), _, _ = _choice(rendered[0], 0.0, monkeypatch, [0.5, float("nan")])
    assert choice.model == hand_model.AS_WRIST     # a segment without stereo depths to compare keeps the default


def test_where_the_keypoints_carry_the_wrists_nothing_is_compared(rendered, monkeypatch):   # noqa: F811
    (off, meas_out, choice), meas, calls = _choice(rendered[0], 1.01, monkeypatch, [])
    assert calls == [] and off[0] == "first" and meas_out is meas
    assert choice.model == hand_model.AS_WRIST and choice.agreement == {hand_model.AS_WRIST: None,
                                                                        hand_model.SEGMENT: None}
    assert "not compared" in choice.line()


def test_auto_on_rendered_images_compares_only_where_the_hands_carry_the_wrists(rendered):   # noqa: F811
    """End to end on rendered images (12 cm pair, 0.5 px keypoint noise). With the wrist keypoints'
    stereo combined (the default) the keypoints carry the wrists here: nothing is compared and the
    run is the hand-as-wrist model's. Without the combination the hands are the wrists: both models
    run, the summary says which was kept and why, and the kept model's measurements are the result's
    (hands exported only for the segment)."""
    from tracker.io.config import load_config
    from tracker.run import pipeline
    from tracker.run.summary import format_summary

    path, _ = rendered
    for fuse in ("true", "false"):
        over = [f"experimental.fuse_keypoint_wrists={fuse}"]
        res = pipeline.run(load_config(path, ["experimental.hand_segment=auto", *over]), sink=None, offline=True,
                           images=False)
        off = pipeline.run(load_config(path, ["experimental.hand_segment=false", *over]), sink=None, offline=True,
                           images=False)
        assert off.hand_model is None and "hand model" not in format_summary(off.summary)
        ch = res.hand_model
        assert res.summary["hand_model"] == ch.line() and ch.line() in format_summary(res.summary)
        # the streaming pass is the hand-as-wrist model's in both (the hands' depths placed on the
        # wrist rays from the centroids' rays: the same to rounding)
        np.testing.assert_allclose(res.online, off.online, atol=1e-6, equal_nan=True)
        if fuse == "true":
            assert ch.hand_weight < hand_model.HAND_WEIGHT_MIN and ch.model == hand_model.AS_WRIST
            assert set(ch.agreement.values()) == {None} and res.hands is None
            np.testing.assert_allclose(res.final, off.final, atol=1e-6, equal_nan=True)
        else:
            assert ch.hand_weight == 1.0
            assert all(np.isfinite(v) for v in ch.agreement.values())
            assert ch.model == min(ch.agreement, key=ch.agreement.get)
            assert (res.hands is not None) == (ch.model == hand_model.SEGMENT)


def test_a_kept_segment_is_exported_and_drawn(rendered, tmp_path, monkeypatch):   # noqa: F811
    """When "auto" keeps the hand segment (forced here: its agreement made the smaller), the
    exports carry the hands and the ``.rrd`` draws the smoothed track's hand bones."""
    import csv

    from test_rerun_log import read_rows, temporal

    from tracker.io.config import load_config
    from tracker.run.pipeline import run_to_files

    seq = iter([1.0, 0.5])
    monkeypatch.setattr(hand_model, "agreement", lambda track, inner, primary: next(seq))
    cfg = load_config(rendered[0], ["experimental.hand_segment=auto", "experimental.fuse_keypoint_wrists=false"])
    out, csv_p = tmp_path / "r.rrd", tmp_path / "r.csv"
    res = run_to_files(cfg, out=out, exports=[csv_p], offline=True, images=False, progress=False)
    assert res.hand_model.model == hand_model.SEGMENT and res.hands is not None
    assert all(m.hands is not None for m in res.measurements)
    rows = list(csv.DictReader(csv_p.open()))
    assert "RHand_x" in rows[0] and any(r["RHand_x"] for r in rows)
    hb = temporal(read_rows(out)["/world/skeleton/smoothed/hands"])
    assert len(hb) == len(res.frames) and any(r.get("LineStrips3D:labels") for r in hb)
    assert "hand model: hand-segment" in res.summary["hand_model"]


def test_a_failing_segment_pass_keeps_the_hand_as_the_wrist(rendered, monkeypatch, caplog):   # noqa: F811
    """The second model's offline pass failing loses nothing: the first is kept, and the log and the
    summary say why."""
    from tracker.io.config import load_config
    from tracker.run import pipeline

    real = pipeline.run_offline
    calls = []

    def flaky(meas, *a, **k):
        calls.append(meas)
        if len(calls) == 2:
            raise ValueError("no candidate in any frame")
        return real(meas, *a, **k)

    monkeypatch.setattr(pipeline, "run_offline", flaky)
    cfg = load_config(rendered[0], ["experimental.hand_segment=auto", "experimental.fuse_keypoint_wrists=false"])
    res = pipeline.run(cfg, sink=None, offline=True, images=False)
    assert len(calls) == 2 and res.smoothed is not None and np.isfinite(res.smoothed).any()
    assert res.hand_model.model == hand_model.AS_WRIST and res.hands is None
    assert res.summary["hand_model"] == ("hand model: hand-as-wrist (the hand segment's offline pass failed: "
                                         "no candidate in any frame)")
    assert "keeping the hand as the wrist" in caplog.text
