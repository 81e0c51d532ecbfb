"""Tests of tracker.choose.sequence_fit: the whole-track least squares."""

from __future__ import annotations

import numpy as np
import pytest

from tracker.choose.refine import bones6
from tracker.choose.sequence_fit import fit_sequence, pixel_scale, window_bounds
from tracker.choose.track_fit import FitSettings
from tracker.errors import InputError
from tracker.geometry.camera import Camera, ViewStack
from tracker.geometry.skeleton import Proportions

L_TRUE = 0.95
F_PX = 800.0
FPS = 30.0


def _look(center, target, name, k1=0.0) -> Camera:
    z = (target - center) / np.linalg.norm(target - center)
    x = np.cross([0.0, 1.0, 0.0], z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    K = np.array([[F_PX, 0, 320.0], [0, F_PX, 240.0], [0, 0, 1]])
    return Camera(name, K, np.array([k1, 0, 0, 0, 0.0]), R, -R @ center, (640, 480))


# a 10 cm stereo pair 3 m from the person, the primary with some distortion
CAMS = (_look(np.zeros(3), np.array([0, 0, 3.0]), "c0", k1=-0.05),
        _look(np.array([0.1, 0, 0.0]), np.array([0, 0, 3.0]), "c1"))
BONE6 = bones6(Proportions().chain_m() * L_TRUE)


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def track(T: int, seed: int = 0) -> np.ndarray:
    """(T, 7, 3) a smooth arm motion with bones exactly L * m, about 3 m in front of the cameras."""
    rng = np.random.default_rng(seed)
    m = Proportions().chain_m() * L_TRUE
    t = np.arange(T) / FPS
    ph = rng.uniform(0, 2 * np.pi, 6)
    N = np.stack([0.1 * np.sin(0.7 * t + ph[0]), 0.05 * np.sin(0.5 * t + ph[1]), 3.0 + 0.2 * np.sin(0.4 * t)], 1)
    yaw = 0.3 * np.sin(0.6 * t + ph[2])
    half = 0.5 * m[2] * np.stack([np.cos(yaw), 0 * yaw, -np.sin(yaw)], 1)
    SR, SL = N - half, N + half
    a = 1.2 * np.sin(1.1 * t + ph[3])
    b = 0.8 * np.sin(0.9 * t + ph[4])
    ER = SR + m[1] * _unit(np.stack([-0.3 + 0 * a, 0.8 + 0 * a, -0.3 + 0.3 * a], 1))
    EL = SL + m[3] * _unit(np.stack([0.3 + 0 * b, 0.8 + 0 * b, -0.3 + 0.3 * b], 1))
    WR = ER + m[0] * _unit(np.stack([0.2 + 0.3 * np.cos(a), 0.2 * np.sin(a), -0.8 + 0 * a], 1))
    WL = EL + m[4] * _unit(np.stack([-0.2 - 0.3 * np.cos(b), 0.2 * np.sin(b), -0.8 + 0 * b], 1))
    return np.stack([WR, ER, SR, SL, EL, WL, N], 1)


def pixels(P: np.ndarray) -> np.ndarray:
    """(T, V, 7, 2) raw pixels of (T, 7, 3) joints in CAMS."""
    uv, _, _ = ViewStack(CAMS).project(P.reshape(-1, 3))
    return uv.reshape(P.shape[0], 7, len(CAMS), 2).transpose(0, 2, 1, 3)


def _settings(**kw) -> FitSettings:
    base = dict(pixel_std_px=1.0, bone_m=BONE6, bone_std_m=0.01, accel_std_m=8.0 / FPS**2)
    base.update(kw)
    return FitSettings(**base)


def test_noise_free_sequence_stays_put():
    """A pose moving at constant velocity: every term is 0 at the truth (second differences too)."""
    P = track(1)[0] + (np.arange(60) / FPS)[:, None, None] * np.array([0.3, -0.1, 0.5])
    out = fit_sequence(P, np.ones(60, bool), CAMS, pixels(P), _settings())
    assert np.max(np.abs(out - P)) < 1e-6


def _depth_of(P, rng, std):
    z = CAMS[0].depth(P.reshape(-1, 3)).reshape(P.shape[:2])
    zs = np.full(z.shape, np.nan)
    zs[:, [0, 5]] = std
    zm = np.where(np.isfinite(zs), z + rng.normal(0, std, z.shape), np.nan)
    return zm, zs


def test_realistic_noise_lowers_the_error_of_the_start():
    """Pixel noise with a per-joint bias and time correlation, a start 4 cm off along the primary rays."""
    rng = np.random.default_rng(3)
    T = 90
    P = track(T, seed=1)
    bias = rng.normal(0, 2.0, (1, 2, 7, 2))
    walk = np.cumsum(rng.normal(0, 0.5, (T, 2, 7, 2)), axis=0) * 0.3
    uv = pixels(P) + bias + walk + rng.normal(0, 1.0, (T, 2, 7, 2))
    ray = _unit(P - CAMS[0].center)
    x0 = P + ray * rng.normal(0, 0.04, (T, 7, 1)) + rng.normal(0, 0.004, (T, 7, 3))
    x0[:, 6] = 0.5 * (x0[:, 2] + x0[:, 3])
    zm, zs = _depth_of(P, rng, 0.05)
    out = fit_sequence(x0, np.ones(T, bool), CAMS, uv, _settings(pixel_std_px=2.5), CAMS[0], zm, zs)
    e0 = np.median(np.linalg.norm(x0 - P, axis=-1))
    e1 = np.median(np.linalg.norm(out - P, axis=-1))
    assert e1 < 0.6 * e0, (e0, e1)


def test_nan_frames_and_joints_are_handled():
    T = 40
    P = track(1)[0] + (np.arange(T) / FPS)[:, None, None] * np.array([0.3, -0.1, 0.5])
    x0 = P.copy()
    x0[10] = np.nan                # a frame without an estimate
    x0[20, 3] = np.nan             # a missing left shoulder: N free there
    uv = pixels(P)
    uv[15, 1] = np.nan             # a frame unseen by the second view
    uv[25, :, 0] = np.nan          # a wrist seen by no view
    valid = np.ones(T, bool)
    valid[30] = False
    out = fit_sequence(x0, valid, CAMS, uv, _settings())
    assert np.isnan(out[10]).all() and np.isnan(out[30]).all() and np.isnan(out[20, 3]).all()
    keep = np.isfinite(out)
    assert keep.sum() == 3 * (7 * (T - 2) - 1)
    assert np.max(np.abs(out[keep] - P[keep])) < 1e-6


def test_windows_join_continuously():
    rng = np.random.default_rng(5)
    T = 130
    P = track(T, seed=2)
    uv = pixels(P) + rng.normal(0, 2.0, (T, 2, 7, 2))
    x0 = P + rng.normal(0, 0.03, P.shape)
    whole = fit_sequence(x0, np.ones(T, bool), CAMS, uv, _settings(pixel_std_px=2.0, window=200))
    win = fit_sequence(x0, np.ones(T, bool), CAMS, uv, _settings(pixel_std_px=2.0, window=50, overlap=20))
    assert window_bounds(T, 50, 20) == [(0, 50), (30, 80), (60, 110), (80, 130)]
    # no jump at the seams: the frame-to-frame step never exceeds the whole fit's largest by much
    step_w = np.linalg.norm(np.diff(win, axis=0), axis=-1).max()
    step_1 = np.linalg.norm(np.diff(whole, axis=0), axis=-1).max()
    assert step_w < 1.5 * step_1
    assert np.median(np.linalg.norm(win - whole, axis=-1)) < 0.005


def test_pixel_scale_measures_the_noise():
    rng = np.random.default_rng(7)
    T = 400
    P = track(T)
    uv = pixels(P)
    uv[:, 0] += rng.normal(0, 2.0, (T, 7, 2))
    uv[:, 1] += rng.normal(0, 6.0, (T, 7, 2))
    s = pixel_scale(P, CAMS, uv, dof_views=False)
    assert s.shape == (2, 7)
    np.testing.assert_allclose(s[0], 2.0, rtol=0.15)
    np.testing.assert_allclose(s[1], 6.0, rtol=0.15)


@pytest.mark.parametrize("kw, arg, msg", [
    ({}, "x0", "x0 must have shape (T, 7, 3)"),
    ({}, "uv", "uv_px must have shape (5, 2, 7, 2)"),
    ({"pixel_std_px": 0.0}, None, "pixel_std_px must be positive"),
    ({"bone_m": np.ones(5)}, None, "bone_m must be 6 finite lengths"),
    ({"window": 10, "overlap": 10}, None, "overlap in [0, window)"),
])
def test_bad_input_raises_a_clear_error(kw, arg, msg):
    P = track(5)
    x0, uv = P, pixels(P)
    if arg == "x0":
        x0 = P[:, :6]
    if arg == "uv":
        uv = uv[:, :1]
    with pytest.raises(InputError) as e:
        fit_sequence(x0, np.ones(5, bool), CAMS, uv, _settings(**kw))
    assert msg in str(e.value) and "\n" not in str(e.value)


def test_auto_refinement_takes_the_fit_on_narrow_all_views_rigs_only(tmp_path):
    """tracking.refine = "auto": the sequence fit on a narrow all-views rig, the per-frame refinement
    on a wide one and in primary mode; "sequence" / "frame" force it."""
    from tracker.io.config import load_config
    from tracker.run.offline import _sequence_fit_applies
    from tracker.run.params import make_params
    from tracker.run.pipeline import open_recording
    from tracker.synthetic.motion import MotionSpec
    from tracker.synthetic.rig import RigSpec
    from tracker.synthetic.sequence import make_sequence
    from tracker.synthetic.writer import write_recording

    def applies(baseline_m: float, *sets: str) -> bool:
        seq = make_sequence(RigSpec(baseline_m=baseline_m), MotionSpec(frames=5), pixel_noise_px=0.5, seed=1)
        cfg = load_config(write_recording(seq, tmp_path / f"r{baseline_m}", images=False, name="r"), list(sets))
        rec = open_recording(cfg, images=False, recorded=False)
        params = make_params(cfg, rec.cameras, rec.views)
        rec.close()
        return _sequence_fit_applies(params, seq.joints)

    assert applies(0.12, "measurements.joints=all-views")
    assert not applies(2.5, "measurements.joints=all-views")
    assert not applies(0.12, "measurements.joints=primary")
    assert applies(2.5, "measurements.joints=all-views", "experimental.refine=sequence")
    assert not applies(0.12, "measurements.joints=all-views", "experimental.refine=frame")
