"""Tests of measure.hand_stereo, patch_match and hand_depth: rectification, the sub-pixel matcher, the hands' depth."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tracker.errors import InputError
from tracker.geometry.camera import Camera
from tracker.measure.detectors import HandDetection, detect_hand
from tracker.measure.hand_depth import HandDepthParams, measure_hands, pair_method, patch_hand, vergence_deg
from tracker.measure.hand_stereo import (
    disparity_window,
    hand_patch_depth,
    raw_to_rectified,
    rectified_patch,
    rectified_to_raw,
    rectified_to_world,
    rectify_pair,
)
from tracker.measure.patch_match import MatchParams, match_patch
from tracker.measure.stereo import hands_depth_from_detections
from tracker.synthetic.hand_scene import HandSceneSpec, render_hand_scene
from tracker.synthetic.rig import RigSpec, make_rig


def _rig(n_views=2, k1=-0.15, jitter=0.5, baseline=0.12):
    return make_rig(RigSpec(baseline_m=baseline, n_views=n_views, k1=k1, jitter_deg=jitter),
                    np.random.default_rng(3))


PAIRS = {"narrow": _rig()[:2], "wide": (_rig(3)[0], _rig(3)[2])}  # the wide pair's axes 45 degrees apart


@settings(max_examples=40, deadline=None)
@given(which=st.sampled_from(sorted(PAIRS)), view=st.sampled_from([0, 1]),
       u=st.floats(20, 620), v=st.floats(20, 460))
def test_rectification_round_trips_pixels(which, view, u, v):
    pair = rectify_pair(*PAIRS[which])
    uv = np.array([u, v])
    r = raw_to_rectified(pair, view, uv)
    back = rectified_to_raw(pair, view, r)
    assert np.all(np.isfinite(r))
    assert np.max(np.abs(back - uv)) < 0.01


@settings(max_examples=30, deadline=None)
@given(which=st.sampled_from(sorted(PAIRS)), x=st.floats(-0.4, 0.4), z=st.floats(0.9, 1.8), dy=st.floats(-0.5, 0.5))
def test_rectified_views_share_the_epipolar_line_and_give_the_point_back(which, x, z, dy):
    pair = rectify_pair(*PAIRS[which])
    X = np.array([x, dy, z])
    rp = raw_to_rectified(pair, 0, pair.primary.project(X))
    rs = raw_to_rectified(pair, 1, pair.stereo.project(X))
    other = 1 - pair.axis
    assert abs(rp[other] - rs[other]) < 1e-6
    d = rs[pair.axis] - rp[pair.axis] - pair.offset_px
    np.testing.assert_allclose(rectified_to_world(pair, rp, pair.shift_px / d), X, atol=1e-9)


def test_rectify_pair_reports_the_geometry_and_rejects_coincident_centres():
    narrow, wide = rectify_pair(*PAIRS["narrow"]), rectify_pair(*PAIRS["wide"])
    assert narrow.axis == 0 and abs(narrow.baseline_m - 0.12) < 0.01 and narrow.angle_deg < 4.0
    assert 42.0 < wide.angle_deg < 48.0
    cam = PAIRS["narrow"][0]
    with pytest.raises(InputError, match="coincide"):
        rectify_pair(cam, Camera("twin", cam.K, cam.dist, cam.R, cam.t, cam.size_wh))


def test_rectified_patch_samples_the_raw_image():
    pair = rectify_pair(*PAIRS["narrow"])
    img = np.tile(np.arange(640, dtype=np.float32), (480, 1))  # grey = raw x
    patch, valid = rectified_patch(pair, 1, img, 300, 200, 20, 10)
    ys, xs = np.mgrid[200:210, 300:320]
    raw = rectified_to_raw(pair, 1, np.stack([xs, ys], axis=-1).astype(float))
    assert valid.all()
    np.testing.assert_allclose(patch, raw[..., 0], atol=0.02)


def _texture(h, w, x_shift, seed=0):
    """(h, w) exactly shifted band-limited texture: a sum of sinusoids evaluated at x + x_shift."""
    rng = np.random.default_rng(seed)
    ys, xs = np.mgrid[0:h, 0:w].astype(float)
    out = np.full((h, w), 128.0)
    for _ in range(24):
        kx, ky = rng.uniform(-0.7, 0.7, 2)
        out += rng.uniform(4, 10) * np.sin(kx * (xs + x_shift) + ky * ys + rng.uniform(0, 2 * np.pi))
    return out


@settings(max_examples=40, deadline=None)
@given(shift=st.floats(0.0, 40.0), seed=st.integers(0, 50))
def test_matcher_recovers_a_known_sub_pixel_shift(shift, seed):
    rng = np.random.default_rng(seed)
    h, w = 31, 31
    strip = _texture(h + 4, 90, -(5.0 + shift), seed) + rng.normal(0, 2.0, (h + 4, 90))  # template at 5 + shift
    tpl = _texture(h + 4, w, 0.0, seed)[2:2 + h] + rng.normal(0, 2.0, (h, w))
    m = match_patch(tpl, strip)
    assert m.reason == "ok"
    assert m.row_px == 0
    assert abs(m.shift_px - (5.0 + shift)) < 0.1
    assert 0 < m.shift_std_px < 0.5


def test_the_shift_uncertainty_grows_with_noise():
    stds = []
    for noise in (1.0, 6.0, 15.0):
        rng = np.random.default_rng(1)
        strip = _texture(35, 80, -12.3) + rng.normal(0, noise, (35, 80))
        tpl = _texture(35, 31, 0.0)[2:33] + rng.normal(0, noise, (31, 31))
        stds.append(match_patch(tpl, strip, params=MatchParams(min_ncc=0.0)).shift_std_px)
    assert stds[0] < stds[1] < stds[2]


def test_the_gate_rejects_a_textureless_and_a_repetitive_patch():
    rng = np.random.default_rng(0)
    flat = match_patch(np.full((21, 21), 120.0) + rng.normal(0, 0.5, (21, 21)), 120 + rng.normal(0, 0.5, (25, 60)))
    assert flat.reason == "no-texture" and np.isnan(flat.shift_px)
    xs = np.arange(80)
    stripes = np.tile(128 + 40 * np.sin(2 * np.pi * xs / 10.0), (25, 1))
    rep = match_patch(stripes[2:23, 5:26], stripes, params=MatchParams(reweight=False))
    assert rep.reason == "ambiguous" and rep.ratio < 1.05
    noise = match_patch(rng.normal(128, 20, (21, 21)), rng.normal(128, 20, (25, 60)))
    assert noise.reason in ("low-score", "ambiguous")


def test_matcher_and_params_reject_bad_input():
    ok = np.ones((9, 9))
    with pytest.raises(InputError, match="template"):
        match_patch(np.ones(9), np.ones((9, 20)))
    with pytest.raises(InputError, match="finite"):
        match_patch(np.full((9, 9), np.nan), np.ones((9, 20)))
    with pytest.raises(InputError, match="3 px longer"):
        match_patch(ok, np.ones((9, 10)))
    with pytest.raises(InputError, match="weight"):
        match_patch(ok, np.ones((9, 20)), weight=np.zeros((9, 9)))
    with pytest.raises(InputError, match="min_ncc"):
        MatchParams(min_ncc=2.0)
    with pytest.raises(InputError, match="measurements.hand_depth"):
        HandDepthParams(method="fast")
    pair = rectify_pair(*PAIRS["narrow"])
    with pytest.raises(InputError, match="view"):
        raw_to_rectified(pair, 2, [1.0, 2.0])
    with pytest.raises(InputError, match="uv_px"):
        raw_to_rectified(pair, 0, [1.0, 2.0, 3.0])
    with pytest.raises(InputError, match="depth_range_m"):
        disparity_window(pair, (2.0, 1.0))
    img = np.zeros((480, 640, 3), np.uint8)
    with pytest.raises(InputError, match="centre_px"):
        hand_patch_depth(pair, img, img, [1.0, 2.0, 3.0], 10, disparity_range_px=(1, 5))


@pytest.fixture(scope="module")
def scene():
    return render_hand_scene(HandSceneSpec(baseline_m=0.1, distance_m=2.5, image_wh=(960, 540), focal_px=800.0), 3)


def _detections(scene):
    return [detect_hand(scene.images[v], cam.project(scene.wrist), cam.project(scene.elbow))
            for v, cam in enumerate(scene.cameras)]


def test_scene_is_seeded_and_the_stereo_camera_is_darker(scene):
    again = render_hand_scene(HandSceneSpec(baseline_m=0.1, distance_m=2.5, image_wh=(960, 540), focal_px=800.0), 3)
    assert np.array_equal(scene.images[0], again.images[0])
    assert scene.images[1].mean() < 0.9 * scene.images[0].mean()  # gain 0.8
    z = scene.cameras[0].depth(scene.hand_centre)
    assert 2.3 < z < 2.7


def test_patch_depth_on_a_rendered_scene_beats_the_centroids(scene):
    pair = rectify_pair(*scene.cameras)
    hp, hs = _detections(scene)
    assert hp.found and hs.found
    meas, reason, hsr = patch_hand(pair, *scene.images, hp, hs, hp.centroid_px, HandDepthParams(method="patch"))
    assert reason == "ok" and meas.source == "hand-patch"
    X = scene.hand_point(rectified_to_raw(pair, 0, hsr.centre_rect))
    z_true = float(scene.cameras[0].depth(X))
    assert abs(meas.depth_m - z_true) < 0.02  # 0.3 px at 32 px of disparity is 2.3 cm
    assert 0 < meas.depth_std_m < 0.05
    np.testing.assert_allclose(meas.point_world, scene.cameras[0].point_at_depth(hp.centroid_px, meas.depth_m))


def test_measure_hands_says_why_a_hand_has_no_depth(scene):
    pair = rectify_pair(*scene.cameras)
    hp, hs = _detections(scene)
    none = HandDetection.none()
    wrists = np.array([hp.centroid_px, [np.nan, np.nan], hp.centroid_px])
    for method, expect in (("centroid", ["not-detected:stereo", "no-wrist", "not-detected:primary"]),
                           ("patch", ["ok", "no-wrist", "not-detected:primary"])):
        got = measure_hands(*scene.cameras, pair, *scene.images, [hp, hp, none], [none, hs, hs], wrists,
                            HandDepthParams(method=method))
        assert [r for _, r in got] == expect
    # the patch matcher searches the whole depth range when the stereo view missed the hand
    (m, _), _, _ = measure_hands(*scene.cameras, pair, *scene.images, [hp, hp, none], [none, hs, hs], wrists,
                                 HandDepthParams(method="patch"))
    assert m.source == "hand-patch" and abs(m.depth_m - scene.cameras[0].depth(scene.hand_centre)) < 0.1


def test_auto_uses_the_patch_matcher_where_the_views_see_the_hand_alike():
    narrow, wide = rectify_pair(*PAIRS["narrow"]), rectify_pair(*PAIRS["wide"])
    auto = HandDepthParams(method="auto", auto_max_angle_deg=15.0)
    assert pair_method(narrow, auto) == "patch" and pair_method(wide, auto) == "centroid"
    assert pair_method(None, auto) == "centroid"
    assert pair_method(wide, HandDepthParams(method="patch")) == "patch"
    # a parallel rig: the rays' angle at the hand decides (12 cm at 0.3 m: 22.6 degrees; at 2.5 m: 2.7)
    far, near = narrow.primary.point_at_depth(np.array([320.0, 240.0]), np.array([2.5, 0.3]))
    assert abs(vergence_deg(narrow, far) - 2.75) < 0.3 and vergence_deg(narrow, near) > 20
    assert pair_method(narrow, auto, far) == "patch" and pair_method(narrow, auto, near) == "centroid"


def test_auto_keeps_the_centroids_full_depth_where_the_matcher_fails(scene):
    """"auto" triangulates the centroids without their 1-sigma to decide; where it keeps them (the
    gate said no, or a wide pair) the measurement is the centroid method's (to rounding)."""
    pair = rectify_pair(*scene.cameras)
    hp, hs = _detections(scene)
    wrists = np.array([hp.centroid_px, hp.centroid_px])
    full = hands_depth_from_detections(*scene.cameras, [hp, hp], [hs, hs], wrists)
    lean = hands_depth_from_detections(*scene.cameras, [hp, hp], [hs, hs], wrists, depth_std=False)
    assert np.isfinite(full[0].depth_std_m) and np.isnan(lean[0].depth_std_m)
    assert np.array_equal(full[0].point_world, lean[0].point_world) and full[0].reproj_px == lean[0].reproj_px
    # a gate no texture passes: the matcher fails, "auto" keeps the centroids
    strict = HandDepthParams(method="auto", match=MatchParams(min_texture=1e6))
    got = measure_hands(*scene.cameras, pair, *scene.images, [hp, hp], [hs, hs], wrists, strict)
    for (m, why), want in zip(got, full):
        assert why == "ok" and m.source == "hand-stereo"
        # the centroids' method, to rounding: "auto" triangulates this hand alone, ``full`` both in one
        # batch, and batched linear algebra may round the last bit by batch size (numpy 2.4); 1e-12 m
        # and 1e-9 relative are far below any depth difference between the methods (millimetres)
        np.testing.assert_allclose(m.point_world, want.point_world, rtol=0, atol=1e-12)
        np.testing.assert_allclose([m.depth_m, m.depth_std_m, m.reproj_px],
                                   [want.depth_m, want.depth_std_m, want.reproj_px], rtol=1e-9, atol=1e-12)
    # the patch method reports the gate instead
    got = measure_hands(*scene.cameras, pair, *scene.images, [hp], [hs], wrists[:1],
                        HandDepthParams(method="patch", match=MatchParams(min_texture=1e6)))
    assert got[0] == (None, "patch:no-texture")
