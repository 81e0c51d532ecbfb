"""Tests of tracker.measure.detectors on images drawn here with cv2 (and on the shared recording)."""

from __future__ import annotations

import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tracker.errors import InputError
from tracker.measure.detector_kernels import search_keep
from tracker.measure.detectors import (
    EyeDetection,
    HandParams,
    _cascade,
    detect_eyes,
    detect_hand,
    detect_hands,
    eye_search_region,
    skin_mask,
    torso_polygon,
)

SKIN = (120, 150, 210)  # BGR; YCrCb (165, 160, 103), inside the default skin box
BG = (90, 60, 40)  # dark blue-grey background, not skin
DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "pose2sim-balancing"


def scene(hand_center=(420, 330), torso=True, hand_axes=(18, 26)):
    """640x480 image: a skin torso rectangle, a skin forearm elbow -> wrist, a skin hand beyond it."""
    img = np.full((480, 640, 3), BG, np.uint8)
    if torso:
        cv2.rectangle(img, (220, 100), (380, 420), SKIN, -1)  # bare torso
    elbow, wrist = np.array([410.0, 220.0]), np.array([415.0, 300.0])
    cv2.line(img, tuple(int(v) for v in elbow), tuple(int(v) for v in wrist), SKIN, 14)
    cv2.ellipse(img, hand_center, hand_axes, 0, 0, 360, SKIN, -1)
    return img, wrist, elbow


def blob_centroid_beyond(img, wrist, elbow, margin=0.0):
    """Reference: centroid of the skin pixels beyond the wrist line, right of the torso."""
    m = skin_mask(img) > 0
    ys, xs = np.nonzero(m)
    u = (wrist - elbow) / np.linalg.norm(wrist - elbow)
    keep = ((xs - wrist[0]) * u[0] + (ys - wrist[1]) * u[1] >= margin) & (xs > 385)
    return np.array([xs[keep].mean(), ys[keep].mean()])


# ----------------------------------------------------------------------------- hands
def test_hand_beyond_wrist_found_not_torso():
    img, wrist, elbow = scene()
    det = detect_hand(img, wrist, elbow)
    assert det.found and det.centroid_px.shape == (2,)
    # the hand ellipse is centred at (420, 330); the torso's centroid is at x = 300
    assert np.linalg.norm(det.centroid_px - [420, 330]) < 6.0
    x, y, w, h = det.bbox_xywh
    assert x >= 385 and x + w <= 445 and y >= 290 and y + h <= 360
    assert 0.5 < det.quality <= 1.0
    assert det.mask is not None and det.mask.shape == (h, w) and det.mask.dtype == bool
    # area: the ellipse (pi 18 26 ~ 1470 px) plus the wrist stub, within the window
    assert 1000 < det.area_px < 2200


def test_hand_centroid_matches_skin_pixels_beyond_wrist():
    img, wrist, elbow = scene(torso=False)
    det = detect_hand(img, wrist, elbow, params=HandParams(max_work_px=400))  # full resolution
    ref = blob_centroid_beyond(img, wrist, elbow, margin=-0.04 * 80.2)
    assert np.linalg.norm(det.centroid_px - ref) < 1.5


def test_hand_touching_torso_cut_by_avoid_polygon():
    # hand hanging right next to the torso: the torso's skin is inside the search disc
    img = np.full((480, 640, 3), BG, np.uint8)
    cv2.rectangle(img, (220, 100), (380, 420), SKIN, -1)
    elbow, wrist = np.array([392.0, 220.0]), np.array([392.0, 300.0])
    cv2.line(img, (392, 220), (392, 300), SKIN, 12)
    cv2.ellipse(img, (394, 330), (12, 24), 0, 0, 360, SKIN, -1)  # overlaps the torso edge x = 380
    without = detect_hand(img, wrist, elbow)
    torso = np.array([[225, 100], [377, 100], [377, 420], [225, 420]], float)
    with_poly = detect_hand(img, wrist, elbow, avoid_polygon_px=torso)
    assert with_poly.found
    assert abs(with_poly.centroid_px[0] - 389) < 5.0  # hand part right of x = 377
    assert with_poly.centroid_px[0] > without.centroid_px[0] + 3.0  # the torso pulled it left
    assert with_poly.bbox_xywh[0] >= 376


def test_hand_without_elbow_uses_disc_on_wrist():
    img, wrist, _ = scene(torso=False, hand_center=(415, 305))
    det = detect_hand(img, wrist, None, params=HandParams(default_scale_px=80.0))
    assert det.found and np.linalg.norm(det.centroid_px - [415, 305]) < 12.0


def test_hand_missing_cases():
    img, wrist, elbow = scene()
    none = detect_hand(img, [np.nan, np.nan], elbow)
    assert not none.found and np.all(np.isnan(none.centroid_px)) and none.quality == 0.0 and none.bbox_xywh is None
    blank = np.full((480, 640, 3), BG, np.uint8)
    assert not detect_hand(blank, wrist, elbow).found
    # wrist outside the image: no crash, nothing found
    assert not detect_hand(img, [5000.0, 5000.0], [4990.0, 4900.0]).found


def test_hand_bad_input_raises():
    img, wrist, elbow = scene()
    with pytest.raises(InputError, match="image_bgr"):
        detect_hand(img[..., 0], wrist, elbow)
    with pytest.raises(InputError, match="image_bgr"):
        detect_hand(img.astype(np.float32), wrist, elbow)
    with pytest.raises(InputError, match="wrist_px"):
        detect_hand(img, [1.0, 2.0, 3.0], elbow)
    with pytest.raises(InputError, match="avoid_polygon_px"):
        detect_hand(img, wrist, elbow, avoid_polygon_px=[[0, 0], [1, 1]])
    with pytest.raises(InputError, match="hand_radius"):
        HandParams(hand_radius=0.0)


def keypoints_for_scene():
    """keypoints_io layout (9, 2): right arm on the image right is the subject's left, etc."""
    uv = np.full((9, 2), np.nan)
    conf = np.zeros(9)
    uv[2], uv[3] = [370.0, 120.0], [230.0, 120.0]  # RShoulder (image right for a facing subject), LShoulder
    uv[1], uv[0] = [410.0, 220.0], [415.0, 300.0]  # RElbow, RWrist
    uv[4], uv[5] = [190.0, 220.0], [185.0, 300.0]  # LElbow, LWrist
    uv[8] = [300.0, 60.0]
    conf[[0, 1, 2, 3, 4, 5, 8]] = 0.9
    return uv, conf


def test_detect_hands_order_and_torso_polygon():
    img, _, _ = scene()
    cv2.line(img, (190, 220), (185, 300), SKIN, 14)
    cv2.ellipse(img, (180, 330), (18, 26), 0, 0, 360, SKIN, -1)
    uv, conf = keypoints_for_scene()
    right, left = detect_hands(img, uv, conf)
    assert np.linalg.norm(right.centroid_px - [420, 330]) < 6.0
    assert np.linalg.norm(left.centroid_px - [180, 330]) < 6.0
    poly = torso_polygon(uv, conf)
    assert poly.shape == (4, 2)
    assert np.all(poly[2:, 1] > 120)  # swept away from the nose (down the image)
    conf2 = conf.copy()
    conf2[5] = 0.0  # left wrist unseen
    assert not detect_hands(img, uv, conf2)[1].found
    with pytest.raises(InputError, match=r"\(9, 2\)"):
        detect_hands(img, uv[:7], conf[:7])


def test_hand_detector_is_fast():
    img, wrist, elbow = scene()
    detect_hand(img, wrist, elbow)
    times = []
    for _ in range(30):
        t0 = time.process_time()
        detect_hand(img, wrist, elbow)
        times.append(time.process_time() - t0)
    assert np.median(times) < 3e-3  # ~0.2 ms here; generous for the shared machine


# ----------------------------------------------------------------------------- eyes
def face_image(center=(320, 200), eyes_dx=28, eye_y=-14):
    img = np.full((480, 640, 3), (70, 90, 60), np.uint8)
    cx, cy = center
    cv2.ellipse(img, center, (60, 78), 0, 0, 360, SKIN, -1)
    eyes = np.array([[cx - eyes_dx, cy + eye_y], [cx + eyes_dx, cy + eye_y]], float)
    for ex, ey in eyes:
        cv2.ellipse(img, (int(ex), int(ey)), (11, 6), 0, 0, 360, (245, 245, 245), -1)  # sclera
        cv2.circle(img, (int(ex), int(ey)), 5, (20, 20, 20), -1)  # pupil
    cv2.ellipse(img, (cx, cy + 40), (22, 7), 0, 0, 360, (60, 60, 150), -1)  # mouth (red, not dark)
    return img, eyes


def test_dark_blob_eyes_on_drawn_face():
    img, eyes = face_image()
    det = detect_eyes(img, search_xywh=(220, 100, 200, 200), use_haar=False)
    assert det.method == "dark-blob" and det.found and det.eyes_px.shape == (2, 2)
    np.testing.assert_allclose(det.eyes_px, eyes, atol=2.0)  # row 0 = image-left = subject's right
    assert det.eyes_px[0, 0] < det.eyes_px[1, 0]
    fx, fy, fw, fh = det.face_xywh
    assert abs(fx - 260) <= 3 and abs(fw - 121) <= 4
    assert 0 < det.quality <= 1


def test_eyes_with_haar_enabled_still_located():
    img, eyes = face_image()
    det = detect_eyes(img, search_xywh=(200, 80, 240, 240))
    assert det.method in ("haar", "dark-blob")
    np.testing.assert_allclose(det.eyes_px, eyes, atol=6.0)


def test_eyes_keypoints_path_and_none():
    kp = np.array([[100.0, 50.0], [130.0, 51.0]])
    img = np.full((120, 160, 3), 0, np.uint8)
    det = detect_eyes(img, keypoints_eyes_px=kp, keypoints_quality=0.7)
    assert det.method == "keypoints" and det.quality == 0.7
    np.testing.assert_array_equal(det.eyes_px, kp)
    none = detect_eyes(np.full((120, 160, 3), (70, 90, 60), np.uint8), use_haar=False)
    assert none.method == "none" and np.all(np.isnan(none.eyes_px)) and not none.found
    assert not EyeDetection.none().found
    with pytest.raises(InputError, match="keypoints_eyes_px"):
        detect_eyes(img, keypoints_eyes_px=np.zeros(3))
    with pytest.raises(InputError, match="search_xywh"):
        detect_eyes(img, search_xywh=(0, 0, np.nan, 5))


def test_cascades_load_once():
    a = _cascade("haarcascade_frontalface_default.xml")
    assert not a.empty() and a is _cascade("haarcascade_frontalface_default.xml")
    assert not _cascade("haarcascade_eye.xml").empty()
    with pytest.raises(InputError, match="cannot load"):
        _cascade("no_such_cascade.xml")


def test_eye_search_region_above_shoulders():
    uv, conf = keypoints_for_scene()
    x, y, w, h = eye_search_region(uv, conf)
    assert w == h and w >= 140
    assert x < 300 < x + w and y < 60 < y + h
    conf[2] = 0.0
    assert eye_search_region(uv, conf) is None


def test_haar_region_speed_on_small_region():
    img, _ = face_image()
    detect_eyes(img, search_xywh=(240, 120, 160, 160))
    # CPU time, the fastest of 5 calls: on a shared 2-core machine the wall clock and the mean also measure the other jobs
    times = []
    for _ in range(5):
        t0 = time.process_time()
        detect_eyes(img, search_xywh=(240, 120, 160, 160))
        times.append(time.process_time() - t0)
    assert min(times) < 0.05, times


# ----------------------------------------------------------------------------- shared data
@pytest.fixture(scope="module")
def shared():
    if not DATA.is_dir():
        pytest.skip(f"../shared/data/pose2sim-balancing not found: {DATA}")
    return DATA


@pytest.mark.shared
def test_hands_found_on_real_frames(shared):
    import json

    cap = cv2.VideoCapture(str(shared / "videos" / "cam01.mp4"))
    found = 0
    for t in range(0, 100, 10):
        cap.set(cv2.CAP_PROP_POS_FRAMES, t)
        ok, img = cap.read()
        assert ok
        people = json.loads((shared / "pose" / "cam01_json" / f"cam01.{t:04d}.json").read_text())["people"]
        best = max(people, key=lambda p: np.mean(np.reshape(p["pose_keypoints_2d"], (-1, 3))[5:11, 2]))
        k = np.reshape(best["pose_keypoints_2d"], (-1, 3))[[10, 8, 6, 5, 7, 9, 2, 1, 0]]
        right, left = detect_hands(img, k[:, :2], k[:, 2])
        for det, wrist in ((right, k[0, :2]), (left, k[5, :2])):
            if det.found:
                found += 1
                assert np.linalg.norm(det.centroid_px - wrist) < 120  # near its wrist (forearm ~ 150 px)
    assert found >= 18


def test_hand_downsampled_work_scale_consistent():
    img, wrist, elbow = scene(torso=False)
    full = detect_hand(img, wrist, elbow, params=HandParams(max_work_px=400))
    small = detect_hand(img, wrist, elbow, params=HandParams(max_work_px=24))  # crop shrunk ~3x
    assert np.linalg.norm(small.centroid_px - full.centroid_px) < 2.0
    assert abs(small.area_px - full.area_px) / full.area_px < 0.15
    x, y, w, h = small.bbox_xywh
    assert small.mask.shape == (h, w)


@settings(max_examples=60, deadline=None)
@given(hh=st.integers(2, 96), ww=st.integers(2, 96), x0=st.integers(0, 600), y0=st.integers(0, 400),
       f=st.floats(0.2, 1.0), c=st.tuples(st.floats(-50, 700), st.floats(-50, 500)), r=st.floats(1.0, 120.0),
       cut=st.booleans(), ang=st.floats(-3.2, 3.2), w=st.tuples(st.floats(-50, 700), st.floats(-50, 500)),
       lim=st.floats(-10.0, 0.0))
def test_compiled_search_mask_is_the_numpy_expression_bit_for_bit(hh, ww, x0, y0, f, c, r, cut, ang, w, lim):
    fx, fy = f, f * 0.97
    ux, uy = np.cos(ang), np.sin(ang)
    got = search_keep(hh, ww, x0, y0, fx, fy, c[0], c[1], r * r, cut, ux, uy, w[0], w[1], lim)
    xs = x0 + (np.arange(ww) + 0.5) / fx - 0.5
    ys = y0 + (np.arange(hh) + 0.5) / fy - 0.5
    dx, dy = xs[None, :] - c[0], ys[:, None] - c[1]
    want = dx * dx + dy * dy <= r * r
    if cut:
        want &= (xs[None, :] - w[0]) * ux + (ys[:, None] - w[1]) * uy >= lim
    assert got.shape == (hh, ww) and got.dtype == bool
    assert np.array_equal(got, want)
