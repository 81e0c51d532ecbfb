"""The recording's shoulder width from the shoulders' stereo depths, and the scale choice it gates (issue 12)."""

from __future__ import annotations

import numpy as np
import pytest

from tracker.choose.candidates import CandidateParams, build_candidates
from tracker.choose.kalman import TrackingParams
from tracker.choose.body_model import choose_scale
from tracker.geometry.skeleton import Joint, Proportions
from tracker.measure.measurement import measure_frame
from tracker.measure.shoulder_width import measured_shoulder_width, shoulder_points
from tracker.synthetic.motion import MotionSpec
from tracker.synthetic.rig import RigSpec
from tracker.synthetic.sequence import make_sequence

T = 24
SEQ = make_sequence(RigSpec(baseline_m=0.6, distance_m=2.5), MotionSpec(frames=T, fps=30.0, height_cm=171.0),
                    pixel_noise_px=0.0, seed=3)
CAMS = {c.name: c for c in SEQ.cameras}
VIEWS = tuple(CAMS)
P, S = CAMS[VIEWS[0]], CAMS[VIEWS[1]]
TRUE_W = float(np.median(np.linalg.norm(SEQ.joints[:, Joint.R_SHOULDER] - SEQ.joints[:, Joint.L_SHOULDER], axis=-1)))


def _uv(noise_px: float = 0.0, seed: int = 0) -> list[np.ndarray]:
    """Per frame (V, 7, 2) skeleton pixels; the stereo view's shoulders with Gaussian noise ``noise_px``."""
    rng = np.random.default_rng(seed)
    out = []
    for t in range(T):
        uv = np.stack([SEQ.uv_px[i, t, :7] for i in range(len(VIEWS))]).astype(np.float64)
        uv[1, [Joint.R_SHOULDER, Joint.L_SHOULDER]] += rng.normal(0.0, noise_px, (2, 2)) if noise_px else 0.0
        out.append(uv)
    return out


def _width(uv: list[np.ndarray], **kw):
    return measured_shoulder_width(shoulder_points(uv, P, S, 0, 1), **kw)


def test_shoulder_points_are_the_true_shoulders():
    pts = shoulder_points(_uv(), P, S, 0, 1)
    assert pts.shape == (T, 2, 3)
    assert np.max(np.abs(pts - SEQ.joints[:, [Joint.R_SHOULDER, Joint.L_SHOULDER]])) < 1e-6
    uv = _uv()
    uv[3][1, Joint.L_SHOULDER] = np.nan          # unseen in the stereo view: no point, the other kept
    pts = shoulder_points(uv, P, S, 0, 1)
    assert np.isnan(pts[3, 1]).all() and np.isfinite(pts[3, 0]).all()


def test_noise_free_width_is_the_true_one():
    got = _width(_uv(), min_frames=10)
    assert got is not None
    med, spread, n = got
    assert med == pytest.approx(TRUE_W, abs=1e-3)
    assert n == T
    assert 0.0 <= spread < 0.005


def test_too_few_frames_or_too_noisy_gives_none():
    assert _width(_uv(), min_frames=T + 1) is None
    uv = _uv()
    for u in uv[: T // 2]:
        u[0, Joint.R_SHOULDER] = np.nan          # unseen in the primary view: not a width frame
    assert _width(uv, min_frames=T // 2 + 1) is None
    assert _width(uv, min_frames=T // 2)[2] == T // 2
    noisy = _uv(noise_px=25.0, seed=1)
    loose = _width(noisy, min_frames=10, max_rel_spread=10.0)
    assert loose is not None and loose[1] > 0.02
    assert _width(noisy, min_frames=10, max_rel_spread=0.5 * loose[1] / loose[0]) is None


def test_choose_scale_keeps_to_the_widths_L():
    meas = [measure_frame(t, CAMS, VIEWS, VIEWS[0], VIEWS[1], {v: SEQ.uv_px[i, t] for i, v in enumerate(VIEWS)},
                          pixel_std_px=1.0, neck_from="shoulders") for t in range(T)]
    cp = CandidateParams()
    cands = [build_candidates(m, cp, P.forward) for m in meas]
    tp = TrackingParams(fps=30.0)
    props = Proportions()
    free = choose_scale(meas, [(props, 0)], lambda pr: cands, P, tp, learn_offset=False)
    assert free is not None
    for rel in (0.9, 1.0, 1.08):
        width = rel * free[1] * props.shoulder_width_cm / 100.0   # the width at rel times the free choice's L
        L_w = 100.0 * width / props.shoulder_width_cm
        got = choose_scale(meas, [(props, 0)], lambda pr: cands, P, tp, learn_offset=False, width_m=width,
                           width_gate=0.05)
        assert got is not None
        assert abs(got[1] / L_w - 1.0) <= 0.05 + 1e-9


def test_config_key_is_validated():
    from pathlib import Path

    from tracker.errors import ConfigError
    from tracker.io.config import load_config

    cfg = Path(__file__).resolve().parents[1] / "configs" / "pose2sim-balancing.toml"
    try:
        off = load_config(cfg, ["experimental.shoulder_width=false"])
    except ConfigError as e:
        pytest.skip(f"shared recording not available: {e}")
    assert off.measurements.shoulder_width is False
    assert load_config(cfg).measurements.shoulder_width is True
    with pytest.raises(ConfigError, match="experimental.shoulder_width"):
        load_config(cfg, ['experimental.shoulder_width="yes"'])


def test_choose_scale_scores_hypotheses_in_parallel_to_the_same_pick():
    """``map_fn`` (``run.fork_map.fork_each``, as the offline pass passes it): each hypothesis scored in
    its own process gives the plain loop's pick, L, cost and path; the hypotheses really compete."""
    from tracker.run.fork_map import fork_each

    meas = [measure_frame(t, CAMS, VIEWS, VIEWS[0], VIEWS[1], {v: SEQ.uv_px[i, t] for i, v in enumerate(VIEWS)},
                          pixel_std_px=1.0, neck_from="shoulders") for t in range(T)]
    tp = TrackingParams(fps=30.0)
    hyps = [(Proportions(), 0), (Proportions(30.0, 33.0, 40.0), 2), (Proportions(24.0, 28.0, 34.0), 0)]

    def with_props(pr):
        return [build_candidates(m, CandidateParams(proportions=pr), P.forward) for m in meas]

    calls = []

    def mapped(fn, items):
        calls.append(len(items))
        return fork_each(fn, items)

    plain = choose_scale(meas, hyps, with_props, P, tp, learn_offset=False)
    par = choose_scale(meas, hyps, with_props, P, tp, learn_offset=False, map_fn=mapped)
    assert calls == [3]
    assert par[0] == plain[0] and par[1] == plain[1] and par[2] == plain[2]
    assert np.array_equal(par[4], plain[4])
    costs = {h[0]: choose_scale(meas, [h], with_props, P, tp, learn_offset=False)[2] for h in hyps}
    assert len(set(costs.values())) == 3 and plain[2] == min(costs.values())
