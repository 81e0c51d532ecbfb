"""The online tracker's warm-up with primary mode's scale evidence (the shoulder width, the measured
bones, the inner joints' depths) measured on its own frames only (issue 12, (b))."""

from __future__ import annotations

import numpy as np
import pytest

from tracker.choose import body_model, warmup
from tracker.choose.candidates import CandidateParams, build_candidates
from tracker.choose.kalman import TrackingParams
from tracker.choose.body_model import WIDTH_L_GATE
from tracker.geometry.skeleton import Proportions
from tracker.measure.measurement import measure_frame
from tracker.synthetic.motion import MotionSpec
from tracker.synthetic.rig import RigSpec
from tracker.synthetic.sequence import make_sequence

T = 30
SEQ = make_sequence(RigSpec(baseline_m=0.6, distance_m=2.5), MotionSpec(frames=T, fps=30.0, height_cm=171.0),
                    pixel_noise_px=0.0, seed=3)
CAMS = {c.name: c for c in SEQ.cameras}
VIEWS = tuple(CAMS)
P = CAMS[VIEWS[0]]


def _build(cp: CandidateParams, L_prior: float, m):
    return build_candidates(m, cp, P.forward, L_prior=L_prior)


def _setup(**kw):
    meas = [measure_frame(t, CAMS, VIEWS, VIEWS[0], VIEWS[1], {v: SEQ.uv_px[i, t] for i, v in enumerate(VIEWS)},
                          pixel_std_px=1.0, neck_from="shoulders") for t in range(T)]
    cp = CandidateParams()
    cands = [_build(cp, cp.typical_L(), m) for m in meas]
    return warmup.warm_up(meas, cands, cp, TrackingParams(fps=30.0), P, _build, primary_mode=True, **kw)


def test_warm_up_keeps_to_the_widths_L():
    free = _setup()
    assert free.L_ref is not None
    props = Proportions()
    for rel in (0.9, 1.08):
        width = rel * free.L_ref * props.shoulder_width_cm / 100.0
        L_w = 100.0 * width / props.shoulder_width_cm
        got = _setup(width_m=width)
        assert got.L_ref is not None
        assert abs(got.L_ref / L_w - 1.0) <= WIDTH_L_GATE + 1e-9
        assert got.cparams.proportions == props   # one hypothesis: the configured proportions
        lo, hi = got.cparams.L_range                # the online candidates' L range around the width's L
        assert lo == pytest.approx(got.L_ref / (1.0 + body_model.ONLINE_L_WINDOW))
        assert hi == pytest.approx(got.L_ref * (1.0 + body_model.ONLINE_L_WINDOW))
    assert free.cparams.L_range == CandidateParams().L_range   # no width: the whole range


def test_warm_up_with_measured_bones_scores_at_the_widths_L_only():
    free = _setup()
    arms = Proportions(forearm_cm=30.0, upper_arm_cm=35.0, shoulder_width_cm=46.0)
    width = free.L_ref * Proportions().shoulder_width_cm / 100.0
    got = _setup(width_m=width, arms=arms)
    # the width_gate is 0: the winner's L is the width's L of its own proportions
    assert got.L_ref == pytest.approx(100.0 * width / got.cparams.proportions.shoulder_width_cm)
    assert got.cparams.proportions in (Proportions(), arms)


def test_warm_up_drops_a_width_whose_L_closes_nothing():
    free = _setup()
    got = _setup(width_m=3.0)   # L about 6: no chain closes in the window around it
    assert got.L_ref == pytest.approx(free.L_ref)
    assert got.cparams.L_range == CandidateParams().L_range


def test_warm_up_adds_the_depth_cost_to_its_choice():
    calls = []

    def cost(cands):
        calls.append(len(cands))
        return [np.zeros(len(c)) for c in cands]
    base = _setup()
    got = _setup(more_unary=cost)
    assert calls and all(n == T for n in calls)     # the scale choice's and the final choice's frames
    np.testing.assert_array_equal(got.index, base.index)   # a zero cost changes nothing


@pytest.fixture(scope="module")
def wide_recording(tmp_path_factory):
    from tracker.synthetic.writer import write_recording
    seq = make_sequence(RigSpec(baseline_m=0.6, distance_m=2.5), MotionSpec(frames=40), pixel_noise_px=0.5, seed=3)
    return write_recording(seq, tmp_path_factory.mktemp("wide"), images=False, name="wide40"), seq.view_names


@pytest.mark.parametrize("on", [True, False])
def test_stream_warm_up_follows_the_config_keys(wide_recording, monkeypatch, on):
    from tracker.io.config import load_config
    from tracker.run import pipeline, stream
    from tracker.run.params import make_params

    path, names = wide_recording
    seen = {}
    real = stream.warm_up

    def spy(*a, **kw):
        seen.update(kw)
        return real(*a, **kw)
    monkeypatch.setattr(stream, "warm_up", spy)
    k = str(on).lower()
    cfg = load_config(path, ["measurements.joints=primary", f"cameras.primary={names[0]}",
                             f"cameras.stereo={names[1]}", f'cameras.views=["{names[0]}", "{names[1]}"]',
                             f"experimental.shoulder_width={k}", f"experimental.joint_depths={k}"])
    rec = pipeline.open_recording(cfg, images=False, recorded=False)
    params = make_params(cfg, rec.cameras, rec.views)
    sp = stream.StreamPass(rec, params, None, keep=True, images=False, n_frames=rec.n_frames)
    for t in range(rec.n_frames):
        sp.step(t)
    rec.close()
    assert (seen["width_m"] is not None) is on
    assert (seen["more_unary"] is not None) is on
    assert (sp.widths is not None) is on
    assert np.isfinite(sp.online).any()


def _shoulders(widths: np.ndarray) -> np.ndarray:
    """(T, 2, 3) shoulder points ``widths`` metres apart."""
    pts = np.zeros((len(widths), 2, 3))
    pts[:, 0, 0], pts[:, 1, 0] = -0.5 * widths, 0.5 * widths
    pts[:, :, 2] = 2.5
    return pts


def test_running_width_costs_the_L_away_from_the_widths():
    from tracker.run.scale_evidence import RunningWidth
    rw = RunningWidth(frames=50, rel_std=0.01)
    rw.add(_shoulders(np.full(19, 0.38)))
    assert rw.L_cost(np.array([0.8]), 47.52) is None          # fewer than 20 frames
    rw.add(_shoulders(np.full(1, 0.38)))
    L_w = 38.0 / 47.52
    got = rw.L_cost(np.array([L_w, 1.01 * L_w, 0.95 * L_w, np.nan]), 47.52)
    np.testing.assert_allclose(got, [0.0, 1.0, 25.0, 0.0], atol=1e-9)
    rw.add(_shoulders(np.full(50, 0.42)))                      # the last 50 frames only
    assert rw.width_m() == pytest.approx(0.42)
    loose = RunningWidth()
    loose.add(_shoulders(np.random.default_rng(0).uniform(0.1, 0.9, 40)))
    assert loose.width_m() is None and loose.L_cost(np.array([0.8]), 47.52) is None   # spread gate
