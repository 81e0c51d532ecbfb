"""Tests of tracker.choose.sequence_fit.OnlineFit, the sliding-window fit of the online estimate (its problem and
solver, ``choose.track_fit``'s: tests/test_track_fit.py)."""

from __future__ import annotations

import numpy as np
import pytest
from test_sequence_fit import BONE6, CAMS, _settings, _unit, pixels, track

from tracker.choose.sequence_fit import OnlineFit
from tracker.errors import InputError


def _noisy(T: int, seed: int):
    """A 10 cm pair's track seen with 1.5 px noise and a slow drift; the start (the online tracker's
    estimate) 10 cm off along the primary rays, frame by frame (a narrow rig's per-frame depth)."""
    rng = np.random.default_rng(seed)
    P = track(T, seed=seed)
    walk = np.cumsum(rng.normal(0, 0.1, (T, 2, 7, 2)), axis=0)
    uv = pixels(P) + walk + rng.normal(0, 1.5, (T, 2, 7, 2))
    x0 = P + _unit(P - CAMS[0].center) * rng.normal(0, 0.10, (T, 7, 1)) + rng.normal(0, 0.004, (T, 7, 3))
    x0[:, 6] = 0.5 * (x0[:, 2] + x0[:, 3])
    return P, uv, x0


def test_sliding_fit_lowers_the_error_of_its_start_and_stays_causal():
    T = 80
    P, uv, x0 = _noisy(T, 1)
    s = _settings(pixel_std_px=2.5, bone_std_m=10.0)

    def run(uv_in, frames):   # the bones as the online tracker learns them (here: the true ones)
        f = OnlineFit(CAMS, s, window=20, iters=3)
        return np.stack([f.step(x0[t], uv_in[t], bone_m=BONE6, bone_std_m=0.01) for t in range(frames)])

    out = run(uv, T)
    assert out.shape == (T, 7, 3)
    e0 = np.median(np.linalg.norm(x0 - P, axis=-1))
    e1 = np.median(np.linalg.norm(out - P, axis=-1))
    assert e1 < 0.7 * e0, (e0, e1)
    # frame t's estimate is the same whatever comes after t
    later = uv.copy()
    later[50:] += 40.0
    np.testing.assert_array_equal(run(later, T)[:50], out[:50])
    assert np.max(np.abs(run(later, T)[50:] - out[50:])) > 1e-3


def test_sliding_fit_keeps_nan_joints_and_resets():
    P, uv, x0 = _noisy(12, 2)
    f = OnlineFit(CAMS, _settings(pixel_std_px=2.0), window=5, iters=2)
    for t in range(6):
        f.step(x0[t], uv[t])
    miss = x0[6].copy()
    miss[0] = np.nan
    out = f.step(miss, uv[6])
    assert np.isnan(out[0]).all() and np.isfinite(out[1:]).all()
    assert np.isnan(f.step(np.full((7, 3), np.nan), uv[7])).all()
    f.reset()
    np.testing.assert_array_equal(np.isnan(f.step(x0[8], uv[8])), np.zeros((7, 3), bool))


@pytest.mark.parametrize("kw, msg", [({"window": 2}, "window must be >= 3"), ({"iters": 0}, "iters >= 1")])
def test_bad_settings_raise_a_clear_error(kw, msg):
    with pytest.raises(InputError) as e:
        OnlineFit(CAMS, _settings(), **kw)
    assert msg in str(e.value)
    with pytest.raises(InputError) as e:
        OnlineFit(CAMS, _settings()).step(np.zeros((6, 3)), np.zeros((2, 7, 2)))
    assert "joints must have shape (7, 3)" in str(e.value)


# ------------------------------------------------------------------ through the pipeline
@pytest.fixture(scope="module")
def narrow_rec(tmp_path_factory):
    """A 90-frame keypoints-only 12 cm stereo recording at 2.5 m with 2 px keypoint noise."""
    from tracker.synthetic.motion import MotionSpec
    from tracker.synthetic.rig import RigSpec
    from tracker.synthetic.sequence import make_sequence
    from tracker.synthetic.writer import write_recording
    seq = make_sequence(RigSpec(baseline_m=0.12, distance_m=2.5), MotionSpec(frames=90), pixel_noise_px=2.0, seed=5)
    return write_recording(seq, tmp_path_factory.mktemp("narrow"), images=False, name="narrow90")


def _online(path, fit: str, frames: int | None = None, mode: str = "all-views"):
    from tracker.io.config import load_config
    from tracker.run.pipeline import run
    from tracker.run.summary import load_reference
    cfg = load_config(path, [f"measurements.joints={mode}", f"experimental.online_fit={fit}"])
    res = run(cfg, sink=None, offline=False, images=False, max_frames=frames)
    return res.online, load_reference(cfg, len(res.frames))


def test_pipeline_online_fit_is_causal_and_changes_only_where_enabled(narrow_rec):
    """A run stopped at frame 50 gives the whole run's first 50 frames (past the 30-frame warm-up, the
    streaming pass's only look-ahead); "auto" fits this narrow all-views rig, not primary mode."""
    whole, ref = _online(narrow_rec, "auto")
    part, _ = _online(narrow_rec, "auto", frames=50)
    assert part.shape == (50, 7, 3)
    np.testing.assert_array_equal(part, whole[:50])
    off, _ = _online(narrow_rec, "off")
    np.testing.assert_array_equal(np.isnan(whole), np.isnan(off))
    assert np.nanmax(np.abs(whole - off)) > 1e-3
    prim_auto, _ = _online(narrow_rec, "auto", mode="primary")
    prim_off, _ = _online(narrow_rec, "off", mode="primary")
    np.testing.assert_array_equal(prim_auto, prim_off)


def test_online_fit_config_key_is_validated(tmp_path, narrow_rec):
    from tracker.errors import ConfigError
    from tracker.io.config import load_config
    with pytest.raises(ConfigError) as e:
        load_config(narrow_rec, ["experimental.online_fit=sometimes"])
    assert "online_fit" in str(e.value) and "\n" not in str(e.value)
