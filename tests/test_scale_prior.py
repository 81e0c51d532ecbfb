"""Tests of the prior on the body scale L (tracker.choose.scale_prior) and the all-views calibration
within it (issue 12): a narrow rig's depth errors inflate every triangulated bone, and the prior
bounds the L they give; clean joints keep their own L."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from test_proportions import TRUE_PROPS, _convention, person  # noqa: E402  (the same synthetic person)

from tracker.choose.proportions import estimate_proportions_from_points, format_report
from tracker.choose.scale_prior import (
    DEFAULT_LOG_STD,
    DEFAULT_MEDIAN_L,
    KEYPOINT_CHAIN_FACTORS,
    STATURE_CM,
    ScalePrior,
    points_L_log_std,
)
from tracker.errors import InputError

PRIOR = ScalePrior()


def test_defaults_follow_from_their_sources_and_bound_the_runaway_L():
    assert DEFAULT_MEDIAN_L == pytest.approx(STATURE_CM / 180.0 * np.sqrt(np.prod(KEYPOINT_CHAIN_FACTORS)), abs=5e-4)
    # the shared recording's keypoint chain (140.3 cm for 172 cm) and a synthetic 175 cm body: within 1.2 sigma
    assert abs(PRIOR.sigma(140.33 / 177.84)) < 1.0
    assert 0.0 < PRIOR.sigma(175.0 / 180.0) < 1.2
    # the all-views runaways of benchmarks/README.md (1.5 on cam_01-b6cm-d1.5m, 1.9 synthetic): far out
    assert PRIOR.sigma(1.5) > 4.5 and PRIOR.sigma(1.9) > 6.5
    assert PRIOR.sigma(PRIOR.median_L) == pytest.approx(0.0)
    assert PRIOR.sigma(PRIOR.median_L * np.exp(DEFAULT_LOG_STD)) == pytest.approx(1.0)


def test_prior_rejects_bad_settings_with_the_field_name():
    with pytest.raises(InputError, match="log_std"):
        ScalePrior(log_std=0.0)
    with pytest.raises(InputError, match="median_L"):
        ScalePrior(median_L=float("nan"))


@settings(max_examples=80, deadline=None)
@given(st.floats(0.3, 3.0), st.floats(1e-3, 2.0), st.floats(-0.05, 0.05))
def test_map_minimises_data_plus_prior_and_lies_between_them(L_data, sd, step):
    m = PRIOR.map_L(L_data, sd)

    def obj(L):
        return (np.log(L / L_data) / sd) ** 2 + float(PRIOR.sigma(L)) ** 2

    assert obj(m) <= obj(m * np.exp(step)) + 1e-9
    lo, hi = sorted((L_data, PRIOR.median_L))
    assert lo * (1 - 1e-12) <= m <= hi * (1 + 1e-12)


def test_map_limits_and_nan():
    assert PRIOR.map_L(1.2, 1e-6) == pytest.approx(1.2, rel=1e-6)
    assert PRIOR.map_L(1.2, 1e3) == pytest.approx(PRIOR.median_L, rel=1e-6)
    assert np.isnan(PRIOR.map_L(float("nan"), 0.1))


def test_points_L_log_std_small_and_large_spread():
    w = [2 * 0.26, 2 * 0.28, 0.33]
    # a wide rig: 5 % spread over 500 samples -> the random part (0.05 / 10) and the 0.25 % inflation
    small = points_L_log_std([0.05, 0.05, 0.05], [500, 500, 250], w)
    assert small == pytest.approx(np.hypot(np.sqrt(sum((wi / sum(w)) ** 2 * (0.05 / 10) ** 2 * (2 if i == 2 else 1)
                                                       for i, wi in enumerate(w))), 0.05 ** 2), rel=1e-9)
    assert small < 0.005
    # a narrow rig's depth errors: 40-90 % spread -> at least the squared spread, far above the prior's 0.11
    large = points_L_log_std([0.46, 0.66, 0.90], [400, 400, 200], w)
    r = (w[0] * 0.46 + w[1] * 0.66 + w[2] * 0.90) / sum(w)
    assert large >= r ** 2 and large > 3 * DEFAULT_LOG_STD


def _depth_noise(sk: np.ndarray, std_m: float, seed: int) -> np.ndarray:
    """Joints with independent noise along the camera's z axis (a narrow rig's triangulation)."""
    rng = np.random.default_rng(seed)
    out = sk.copy()
    out[..., 2] += rng.normal(0.0, std_m, sk.shape[:2])
    return out


def test_all_views_calibration_keeps_clean_L_and_bounds_inflated_L():
    sk = person(300)
    _, L_true = _convention(TRUE_PROPS)
    clean = estimate_proportions_from_points(_depth_noise(sk, 0.005, 1), scale_prior=PRIOR)
    assert clean.L == pytest.approx(clean.L_data, rel=0.005)
    assert clean.L == pytest.approx(L_true, rel=0.02)
    # 30 cm depth noise per joint (a 6 cm pair at 1.5 m): the bones' L runs away, the MAP does not
    noisy = estimate_proportions_from_points(_depth_noise(sk, 0.30, 2), scale_prior=PRIOR)
    assert noisy.L_data > 1.3 * L_true
    assert noisy.L_prior_sigma > 2.0
    assert abs(np.log(noisy.L / L_true)) < 0.15
    assert noisy.proportions == estimate_proportions_from_points(_depth_noise(sk, 0.30, 2)).proportions
    text = format_report(noisy)
    assert "scale prior: the bones measure L = " in text and "is the MAP" in text
    # a known height keeps its L (the prior is not applied)
    rep = estimate_proportions_from_points(_depth_noise(sk, 0.30, 2), height_cm=172.0, scale_prior=PRIOR)
    assert rep.L == pytest.approx(172.0 / 180.0) and rep.L_data is None


def test_all_views_fit_takes_bones_only_where_the_triangulated_bones_spread_widely():
    from tracker.run import fit_setup

    assert fit_setup.fit_bone_gain(False, 0.64) == fit_setup.FIT_BONE_GAIN[1] == 3.0
    assert fit_setup.fit_bone_gain(False, fit_setup.FIT_BONE_MIN_SPREAD) == 3.0
    assert fit_setup.fit_bone_gain(False, 0.40) == fit_setup.FIT_NO_BONES
    assert fit_setup.fit_bone_gain(False, None) == fit_setup.FIT_NO_BONES
    assert fit_setup.fit_bone_gain(True, 0.05) == fit_setup.FIT_BONE_GAIN[0] == 1.0


def test_report_carries_the_weighted_bone_spread():
    sk = person(200)
    clean = estimate_proportions_from_points(_depth_noise(sk, 0.005, 3))
    noisy = estimate_proportions_from_points(_depth_noise(sk, 0.30, 3))
    assert 0.0 < clean.bone_rel_spread < 0.1
    assert noisy.bone_rel_spread > 0.45


def test_the_summary_says_when_the_scale_is_the_priors():
    # a narrow rig's triangulated bones (L 1.33 +-35 %) weigh less than the prior (+-11 %): said, with both
    from tracker.choose.body_model import prior_scale_note

    note = prior_scale_note(1.33, 0.35, ScalePrior())
    assert note.startswith("the body scale is mostly the prior's") and "L = 1.33 +-35 %" in note
    assert "0.86 +-11 %" in note
    assert prior_scale_note(0.81, 0.03, ScalePrior()) == ""     # a wide rig's bones: measured
    assert prior_scale_note(1.33, 0.35, None) == ""             # no prior: nothing to say
