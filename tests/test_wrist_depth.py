"""The wrist's depth in hands mode: the hand's depth and the wrist keypoints' stereo, combined."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from tracker.geometry.camera import Camera
from tracker.measure.measurement import measure_frame
from tracker.measure.stereo import stereo_depths
from tracker.measure.wrist_depth import HAND_AS_WRIST_STD_M, fuse_depths

finite = st.floats(0.5, 6.0)
sigma = st.floats(0.001, 0.5)


@settings(max_examples=60, deadline=None)
@given(finite, sigma, finite, sigma)
def test_fuse_depths_between_and_tighter(za, sa, zb, sb):
    z, s = fuse_depths(np.array([za]), np.array([sa]), np.array([zb]), np.array([sb]))
    assert min(za, zb) - 1e-12 <= z[0] <= max(za, zb) + 1e-12
    assert s[0] <= min(sa, sb) + 1e-15
    # the weights are the inverse variances
    assert np.isclose(z[0], (za / sa**2 + zb / sb**2) / (1 / sa**2 + 1 / sb**2))
    assert np.isclose(s[0], (1 / sa**2 + 1 / sb**2) ** -0.5)


def test_fuse_depths_missing_sides():
    z, s = fuse_depths(np.array([2.0, np.nan, np.nan, 2.0, 2.0]), np.array([0.1, 0.1, 0.1, 0.0, np.nan]),
                       np.array([np.nan, 3.0, np.nan, 3.0, 3.0]), np.array([0.2, 0.2, 0.2, 0.2, 0.3]))
    assert np.allclose(z[[0, 1, 3, 4]], [2.0, 3.0, 3.0, 3.0]) and np.isnan(z[2])
    assert np.allclose(s[[0, 1, 3, 4]], [0.1, 0.2, 0.2, 0.3]) and np.isnan(s[2])
    # equal sigmas: the mean
    z, s = fuse_depths(np.array([2.0]), np.array([0.1]), np.array([2.2]), np.array([0.1]))
    assert np.isclose(z[0], 2.1) and np.isclose(s[0], 0.1 / np.sqrt(2))


def _rig(baseline_m: float):
    K = np.array([[1000.0, 0, 640], [0, 1000.0, 360], [0, 0, 1]])
    R = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])    # looks along +Y, image y down = world -Z
    C = np.array([0.0, -2.5, 1.3])
    a = Camera("p", K, np.zeros(5), R, -R @ C, (1280, 720))
    b = Camera("s", K, np.zeros(5), R, -R @ (C + np.array([baseline_m, 0.0, 0.0])), (1280, 720))
    return a, b


def _frame(a: Camera, b: Camera, X: np.ndarray) -> dict:
    """Both views' keypoints (9, 2) of the 6 arm joints ``X`` (6, 3), the rest unseen."""
    out = {}
    for name, cam in (("p", a), ("s", b)):
        uv = np.full((9, 2), np.nan)
        uv[:6] = cam.project(X)
        out[name] = uv
    return out


ARMS = np.array([[-0.35, 0.0, 1.0], [-0.3, 0.0, 1.15], [-0.22, 0.0, 1.45],
                 [0.22, 0.0, 1.45], [0.3, 0.0, 1.15], [0.35, 0.05, 1.0]])


def test_measure_frame_combines_hand_and_keypoint_depths():
    a, b = _rig(0.6)
    kp = _frame(a, b, ARMS)
    kp["p"][[0, 5]] += np.array([[1.5, -0.5], [-1.0, 1.0]])   # the keypoints' own stereo is off a little
    # the hands' depth, on the wrist keypoints' rays, 5 cm beyond the wrists, 1 cm measurement sigma
    z_true = a.depth(ARMS[[0, 5]])
    hand_pts = a.point_at_depth(kp["p"][[0, 5]], z_true + 0.05)
    hstd = np.full(2, 0.01)
    kw = dict(wrists_override=hand_pts, wrist_std_override=hstd, neck_override=np.full(3, np.nan))
    m = measure_frame(0, {"p": a, "s": b}, ("p", "s"), "p", "s", kp, fuse_keypoint_wrists=True, **kw)
    k = stereo_depths(a, b, kp["p"][[0, 5]], kp["s"][[0, 5]], pixel_std_px=2.0)
    z_k, s_k = np.array([d.depth_m for d in k]), np.array([d.depth_std_m for d in k])
    s_h = np.hypot(hstd, HAND_AS_WRIST_STD_M)
    want = (z_k / s_k**2 + (z_true + 0.05) / s_h**2) / (1 / s_k**2 + 1 / s_h**2)
    assert np.allclose(a.depth(m.wrists), want, atol=1e-9)
    assert np.allclose(m.wrist_std_m, (1 / s_k**2 + 1 / s_h**2) ** -0.5)
    # on the primary wrist keypoints' rays
    assert np.allclose(a.project(m.wrists), kp["p"][[0, 5]], atol=1e-6)
    assert "wrists:hand+keypoint-stereo" in m.sources and m.mode == "chain4"
    # off: the hands' depth as it was
    off = measure_frame(0, {"p": a, "s": b}, ("p", "s"), "p", "s", kp, **kw)
    assert np.allclose(off.wrists, hand_pts) and "wrists:hand+keypoint-stereo" not in off.sources


def test_measure_frame_one_measurement_alone():
    a, b = _rig(0.1)
    kp = _frame(a, b, ARMS)
    kp["s"][5] = np.nan                                        # left wrist: the stereo view misses it
    hand_pts = np.stack([np.full(3, np.nan), a.point_at_depth(kp["p"][5], a.depth(ARMS[5]) + 0.03)])
    m = measure_frame(0, {"p": a, "s": b}, ("p", "s"), "p", "s", kp, wrists_override=hand_pts,
                      wrist_std_override=np.array([np.nan, 0.004]), neck_override=np.full(3, np.nan),
                      fuse_keypoint_wrists=True)
    k = stereo_depths(a, b, kp["p"][[0]], kp["s"][[0]], pixel_std_px=2.0)[0]
    assert np.isclose(a.depth(m.wrists[0]), k.depth_m) and np.isclose(m.wrist_std_m[0], k.depth_std_m)
    assert np.allclose(m.wrists[1], hand_pts[1]) and np.isclose(m.wrist_std_m[1], np.hypot(0.004, HAND_AS_WRIST_STD_M))
    # the narrow rig's keypoint depth is poorer than the hand's: a 10 cm baseline at 2.5 m, 2 px
    assert k.depth_std_m > HAND_AS_WRIST_STD_M


def test_measure_frame_hand_segment_keeps_the_hands():
    """With the hand segment the combined wrists are the measured wrists and the hand centres stay the
    chain's ends; a side without a hand is unmeasured, a hand without its wrist keypoint keeps itself."""
    a, b = _rig(0.6)
    kp = _frame(a, b, ARMS)
    hands = ARMS[[0, 5]] + np.array([[0.0, -0.02, -0.07], [0.01, 0.0, -0.07]])   # beyond the wrists
    hstd = np.array([0.01, 0.02])
    kw = dict(wrists_override=hands, wrist_std_override=hstd, neck_override=np.full(3, np.nan), hand_segment=True,
              fuse_keypoint_wrists=True)
    m = measure_frame(0, {"p": a, "s": b}, ("p", "s"), "p", "s", kp, **kw)
    assert np.array_equal(m.hands, hands) and np.array_equal(m.hand_std_m, hstd)
    k = stereo_depths(a, b, kp["p"][[0, 5]], kp["s"][[0, 5]], pixel_std_px=2.0)
    z, s = fuse_depths(a.depth(hands), np.hypot(hstd, HAND_AS_WRIST_STD_M),
                       np.array([d.depth_m for d in k]), np.array([d.depth_std_m for d in k]))
    assert np.allclose(a.depth(m.wrists), z) and np.allclose(m.wrist_std_m, s)
    assert np.allclose(a.project(m.wrists), kp["p"][[0, 5]], atol=1e-6)
    # no right hand: the right side is not measured although its keypoints are; no left wrist
    # keypoint in the primary view: the left hand is that side's measurement (combined bone)
    kp2 = {v: u.copy() for v, u in kp.items()}
    kp2["p"][5] = np.nan
    h2 = hands.copy()
    h2[0] = np.nan
    m2 = measure_frame(0, {"p": a, "s": b}, ("p", "s"), "p", "s", kp2, **{**kw, "wrists_override": h2})
    assert np.all(np.isnan(m2.wrists[0])) and np.isnan(m2.wrist_std_m[0])
    assert np.allclose(m2.wrists[1], hands[1]) and np.isclose(m2.wrist_std_m[1], hstd[1])
    assert m2.mode == "occluded-right" or m2.mode == "none"
