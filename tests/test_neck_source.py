"""N's depth from the shoulders' stereo when the eyes are missing (``measurements.neck``, issue 12)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tracker.choose.refine import neck_depth_term
from tracker.errors import ConfigError
from tracker.geometry.skeleton import Joint
from tracker.io.config import load_config
from tracker.measure.measurement import NECK_EYES, NECK_SHOULDERS, measure_frame
from tracker.measure.neck import offset_neck
from tracker.synthetic.motion import MotionSpec
from tracker.synthetic.rig import RigSpec
from tracker.synthetic.sequence import make_sequence

SEQ = make_sequence(RigSpec(), MotionSpec(frames=12, fps=30.0), pixel_noise_px=0.0, seed=1)
CAMS = {c.name: c for c in SEQ.cameras}
VIEWS = tuple(CAMS)


def _kp(t: int, drop=()) -> dict:
    """Frame t's noise-free keypoints per view, the keypoints ``drop`` (indices) unseen in every view."""
    out = {}
    for i, v in enumerate(VIEWS):
        uv = SEQ.uv_px[i, t].copy()
        uv[list(drop)] = np.nan
        out[v] = uv
    return out


def _measure(t: int, neck_from: str, drop=()):
    return measure_frame(t, CAMS, VIEWS, VIEWS[0], VIEWS[1], _kp(t, drop), pixel_std_px=1.0, neck_from=neck_from)


def _seen(t: int, joints) -> bool:
    return all(np.all(np.isfinite(SEQ.uv_px[i, t, list(joints)])) for i in range(2))


@settings(max_examples=12, deadline=None)
@given(st.integers(0, 11))
def test_shoulders_put_n_at_their_mean_depth_on_ns_ray(t):
    if not _seen(t, (2, 3)):
        return
    P = CAMS[VIEWS[0]]
    m = _measure(t, "shoulders", drop=(0, 6, 7))      # right wrist and both eyes unseen
    zs = P.depth(SEQ.joints[t, [Joint.R_SHOULDER, Joint.L_SHOULDER]])
    assert NECK_SHOULDERS in m.sources
    assert float(P.depth(m.neck)) == pytest.approx(float(np.mean(zs)), abs=1e-6)
    # on the primary ray through N's pixel (the shoulders' mean pixel)
    assert np.allclose(P.project(m.neck), 0.5 * (SEQ.uv_px[0, t, 2] + SEQ.uv_px[0, t, 3]), atol=1e-6)
    assert np.isfinite(m.neck_std_m) and m.neck_std_m > 0
    assert m.mode == "occluded-right"


def test_eyes_only_leaves_n_unmeasured_without_eyes_and_auto_falls_back():
    t = next(t for t in range(12) if _seen(t, (2, 3, 6, 7)))
    eyes = _measure(t, "eyes", drop=(0, 6, 7))
    assert not np.any(np.isfinite(eyes.neck)) and eyes.mode == "none"
    auto = _measure(t, "auto", drop=(0, 6, 7))
    shoulders = _measure(t, "shoulders", drop=(0, 6, 7))
    assert NECK_SHOULDERS in auto.sources and NECK_EYES not in auto.sources
    assert np.allclose(auto.neck, shoulders.neck)
    # with the eyes seen, auto measures N from them, exactly as "eyes" does
    a, e = _measure(t, "auto"), _measure(t, "eyes")
    assert NECK_EYES in a.sources and NECK_SHOULDERS not in a.sources
    assert np.array_equal(a.neck, e.neck) and a.neck_std_m == e.neck_std_m
    assert float(CAMS[VIEWS[0]].depth(a.neck)) == pytest.approx(
        float(np.mean(CAMS[VIEWS[0]].depth(SEQ.eyes[t]))), abs=1e-6)


def test_offset_moves_eye_n_only():
    t = next(t for t in range(12) if _seen(t, (2, 3, 6, 7)))
    P = CAMS[VIEWS[0]]
    e, s = _measure(t, "eyes"), _measure(t, "shoulders")
    assert float(P.depth(offset_neck(P, e, 0.12).neck)) == pytest.approx(float(P.depth(e.neck)) + 0.12, abs=1e-9)
    assert offset_neck(P, s, 0.12) is s


def test_neck_depth_term_combines_stereo_and_offset_sigma():
    t = next(t for t in range(12) if _seen(t, (2, 3)))
    P = CAMS[VIEWS[0]]
    m = _measure(t, "shoulders")
    [(j, cam, z, sd)] = neck_depth_term(m, P, 0.04)
    assert j == Joint.NECK and cam is P
    assert z == pytest.approx(float(P.depth(m.neck)))
    assert sd == pytest.approx(float(np.hypot(m.neck_std_m, 0.04)))
    assert neck_depth_term(_measure(t, "eyes", drop=(6, 7)), P, 0.04) == []


def test_config_neck_choices():
    cfg = Path(__file__).resolve().parents[1] / "configs" / "pose2sim-balancing.toml"
    try:
        ok = load_config(cfg, ["measurements.neck=shoulders"])
    except ConfigError as e:
        pytest.skip(f"shared recording not available: {e}")
    assert ok.measurements.neck == "shoulders"
    with pytest.raises(ConfigError, match="measurements.neck"):
        load_config(cfg, ["measurements.neck=ears"])


@pytest.mark.parametrize("drop, source", [((), NECK_EYES), ((6, 7), NECK_SHOULDERS)])
def test_n_is_the_same_with_the_keypoint_wrists_fused_in(drop, source):
    """Hands mode with ``fuse_keypoint_wrists`` also triangulates the wrist keypoints in the batch:
    N must still come from the eyes (seen) or the shoulders (eyes unseen), as without the fusion."""
    t = next(t for t in range(12) if _seen(t, (0, 2, 3, 5, 6, 7)))
    hands = SEQ.joints[t, [Joint.R_WRIST, Joint.L_WRIST]] + np.array([0.0, 0.0, 0.05])
    kw = dict(pixel_std_px=1.0, neck_from="auto", wrists_override=hands, wrist_std_override=np.full(2, 0.02))
    plain = measure_frame(t, CAMS, VIEWS, VIEWS[0], VIEWS[1], _kp(t, drop), **kw)
    fused = measure_frame(t, CAMS, VIEWS, VIEWS[0], VIEWS[1], _kp(t, drop), fuse_keypoint_wrists=True, **kw)
    assert source in plain.sources and source in fused.sources
    assert np.array_equal(fused.neck, plain.neck) and fused.neck_std_m == plain.neck_std_m
