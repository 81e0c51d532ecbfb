"""tracker.synthetic.semireal_hands: the hand model's drawn measurement on a parallel rig."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tracker.errors import InputError
from tracker.geometry.camera import Camera
from tracker.geometry.skeleton import Joint, Proportions
from tracker.synthetic.semireal_hands import (
    HandErrors,
    draw_hands,
    hand_centres,
    hand_length_m,
)

F = 1100.0
WH = (1280, 720)
FLOOR = 0.02


def _rig(baseline_m: float) -> tuple[Camera, Camera]:
    K = np.array([[F, 0, 639.5], [0, F, 359.5], [0, 0, 1.0]])
    P = Camera("left", K, np.zeros(5), np.eye(3), np.zeros(3), WH)
    S = Camera("right", K, np.zeros(5), np.eye(3), np.array([-baseline_m, 0.0, 0.0]), WH)
    return P, S


def _joints(T: int, depth_m: float, seed: int = 0) -> np.ndarray:
    """(T, 7, 3) arms in front of the rig (camera frame = world), forearms 0.26 m."""
    rng = np.random.default_rng(seed)
    j = np.full((T, 7, 3), np.nan)
    for s, (w, e, sh) in enumerate(((Joint.R_WRIST, Joint.R_ELBOW, Joint.R_SHOULDER),
                                    (Joint.L_WRIST, Joint.L_ELBOW, Joint.L_SHOULDER))):
        x = -0.2 if s == 0 else 0.2
        j[:, sh] = [x, -0.3, depth_m]
        j[:, e] = j[:, sh] + [0.0, 0.28, 0.0]
        d = rng.normal(size=(T, 3)) * [0.3, 0.3, 0.3] + [0.0, -0.6, -0.5]
        j[:, w] = j[:, e] + 0.26 * d / np.linalg.norm(d, axis=1, keepdims=True)
    j[:, Joint.NECK] = 0.5 * (j[:, Joint.R_SHOULDER] + j[:, Joint.L_SHOULDER])
    return j


def _one_row(err_px=0.2, std_px=0.1, along_mm=5.0, across_mm=-3.0) -> HandErrors:
    return HandErrors.from_rows([(10, 2.5, 0, err_px, std_px, along_mm, across_mm)], center_along=False)


def _draw(joints, b, errors, seed=0, wrist_px=None):
    P, S = _rig(b)
    if wrist_px is None:
        wrist_px = P.project(joints[:, [Joint.R_WRIST, Joint.L_WRIST]])
    return draw_hands((P, S), joints, wrist_px, b, errors, hand_cm=7.8, std_floor_m=FLOOR, seed=seed), P


def test_hand_centre_on_the_forearm_extension():
    j = _joints(5, 2.5)
    h = hand_length_m(j, 7.8)
    assert h == pytest.approx(0.078 * 0.26 / (Proportions().forearm_cm / 100.0))
    H = hand_centres(j, h)
    assert H.shape == (5, 2, 3)
    for s, (w, e) in enumerate(((Joint.R_WRIST, Joint.R_ELBOW), (Joint.L_WRIST, Joint.L_ELBOW))):
        np.testing.assert_allclose(np.linalg.norm(H[:, s] - j[:, w], axis=1), h, rtol=1e-12)
        u = (j[:, w] - j[:, e]) / 0.26
        np.testing.assert_allclose((H[:, s] - j[:, w]) / h, u, atol=1e-12)


@settings(max_examples=40, deadline=None)
@given(depth=st.floats(1.5, 4.0), b=st.floats(0.06, 0.15), err=st.floats(-0.5, 0.5), std=st.floats(0.03, 0.5),
       along=st.floats(-10, 10), across=st.floats(-10, 10))
def test_the_drawn_error_is_what_the_measurement_carries(depth, b, err, std, along, across):
    j = _joints(4, depth)
    hands, P = _draw(j, b, _one_row(err, std, along, across))
    H = hands.centres
    Z = P.depth(H)
    fb = F * b
    ok = np.isfinite(hands.depth_m)
    assert ok.any()
    # depth: f b / (f b / Z + e), exactly; its 1-sigma as the matcher reports it, with the floor
    np.testing.assert_allclose(hands.depth_m[ok], fb / (fb / Z[ok] + err), rtol=1e-9)
    np.testing.assert_allclose(hands.depth_std_m[ok], np.hypot(hands.depth_m[ok] ** 2 / fb * std, FLOOR), rtol=1e-9)
    np.testing.assert_allclose(hands.disparity_err_px[ok], err)
    # pixel: the centroid error along / across the forearm's image direction, scaled by f / Z
    off = hands.uv_px - P.project(H)
    np.testing.assert_allclose(np.linalg.norm(off[ok], axis=-1), np.hypot(along, across) / 1000 * F / Z[ok],
                               rtol=1e-6, atol=1e-9)
    ax = P.project(H) - P.project(j[:, [Joint.R_ELBOW, Joint.L_ELBOW]])
    ax /= np.linalg.norm(ax, axis=-1, keepdims=True)
    np.testing.assert_allclose(np.sum(off * ax, axis=-1)[ok], along / 1000 * F / Z[ok], rtol=1e-6, atol=1e-9)
    # the measured point: on the primary ray through the pixel, at the measured depth
    np.testing.assert_allclose(P.project(hands.points[ok]), hands.uv_px[ok], atol=1e-6)
    np.testing.assert_allclose(P.depth(hands.points[ok]), hands.depth_m[ok], rtol=1e-9)


def test_depth_error_within_the_table_and_seeded():
    rng = np.random.default_rng(3)
    rows = np.column_stack([np.zeros(50), np.zeros(50), np.arange(50), rng.normal(0, 0.15, 50),
                            rng.uniform(0.05, 0.2, 50), rng.normal(30, 5, 50), rng.normal(0, 5, 50)])
    errs = HandErrors.from_rows(rows)
    assert np.median(errs.along_m) == pytest.approx(0.0, abs=1e-12)   # centred
    j = _joints(60, 2.5)
    a, P = _draw(j, 0.10, errs, seed=4)
    b, _ = _draw(j, 0.10, errs, seed=4)
    c, _ = _draw(j, 0.10, errs, seed=5)
    np.testing.assert_array_equal(a.depth_m, b.depth_m)
    assert not np.allclose(np.nan_to_num(a.depth_m), np.nan_to_num(c.depth_m))
    Z = P.depth(a.centres)
    emax = np.max(np.abs(errs.disparity_err_px))
    dz = np.abs(a.depth_m - Z)
    ok = np.isfinite(dz)
    assert ok.mean() > 0.9
    assert np.all(dz[ok] <= Z[ok] ** 2 / (F * 0.10) * emax / (1 - emax * Z[ok] / (F * 0.10)) + 1e-12)
    assert set(np.round(a.disparity_err_px[ok], 12)) <= set(np.round(errs.disparity_err_px, 12))


def test_missing_where_the_wrist_keypoint_or_the_image_says_so():
    j = _joints(6, 2.5)
    P, _ = _rig(0.1)
    w = P.project(j[:, [Joint.R_WRIST, Joint.L_WRIST]])
    w[2, 0] = np.nan                       # the right wrist keypoint unseen on frame 2
    j[4, Joint.L_ELBOW] = np.nan           # no reference elbow on frame 4
    j[5, Joint.R_WRIST] += [5.0, 0.0, 0.0]  # far outside the image on frame 5
    hands, _ = _draw(j, 0.1, _one_row(), wrist_px=w)
    seen = np.isfinite(hands.depth_m)
    assert not seen[2, 0] and seen[2, 1]
    assert not seen[4, 1] and seen[4, 0]
    assert not seen[5, 0]
    assert np.all(np.isnan(hands.points[~seen])) and np.all(np.isnan(hands.depth_std_m[~seen]))


def test_wrists_override_places_the_hand_as_the_product_does():
    j = _joints(3, 2.0)
    hands, P = _draw(j, 0.08, _one_row())
    seg_w, seg_s = hands.wrists_override(1, P, np.full((2, 2), np.nan), segment=True)
    np.testing.assert_array_equal(seg_w, hands.points[1])
    np.testing.assert_array_equal(seg_s, hands.depth_std_m[1])
    wp = P.project(j[1, [Joint.R_WRIST, Joint.L_WRIST]])
    wp[1] = np.nan
    w, s = hands.wrists_override(1, P, wp, segment=False)
    np.testing.assert_allclose(P.project(w[:1]), wp[:1], atol=1e-6)        # on the wrist keypoint's ray
    assert P.depth(w[0]) == pytest.approx(hands.depth_m[1, 0])              # at the hand's depth
    assert np.all(np.isnan(w[1])) and np.isnan(s[1]) and s[0] == hands.depth_std_m[1, 0]


def test_bad_inputs_say_what_is_wrong():
    with pytest.raises(InputError, match="one length"):
        HandErrors(np.zeros(3), np.ones(2), np.zeros(3), np.zeros(3))
    with pytest.raises(InputError, match="disparity_std_px must be > 0"):
        HandErrors(np.zeros(2), np.array([0.1, 0.0]), np.zeros(2), np.zeros(2))
    with pytest.raises(InputError, match="finite"):
        HandErrors(np.array([np.nan]), np.ones(1), np.zeros(1), np.zeros(1))
    j = _joints(3, 2.0)
    P, S = _rig(0.1)
    tilted = Camera("right", S.K, np.zeros(5), np.array([[0, 0, 1.0], [0, 1, 0], [-1, 0, 0]]), S.t, WH)
    wp = P.project(j[:, [Joint.R_WRIST, Joint.L_WRIST]])
    with pytest.raises(InputError, match="rectified parallel pair"):
        draw_hands((P, tilted), j, wp, 0.1, _one_row(), hand_cm=7.8, std_floor_m=FLOOR)
    with pytest.raises(InputError, match="not the baseline 0.2"):
        draw_hands((P, S), j, wp, 0.2, _one_row(), hand_cm=7.8, std_floor_m=FLOOR)
    with pytest.raises(InputError, match=r"wrist_px must be \(3, 2, 2\)"):
        draw_hands((P, S), j, wp[:2], 0.1, _one_row(), hand_cm=7.8, std_floor_m=FLOOR)
