"""Tests of the keypoint skeleton's prior (tracker.choose.proportion_prior) and the calibration
within it (issue 12, part 4): the MAP estimate, and the prior kept, with a message, when the data
do not identify the proportions."""

from __future__ import annotations

import logging

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from test_proportions import _convention, chain_inputs, person  # noqa: E402  (the same synthetic person)

from tracker.choose.proportion_prior import ProportionPrior, gaussian_map, log_ratios_of
from tracker.choose.proportions import (
    estimate_proportions_from_chains,
    estimate_proportions_from_points,
    format_report,
)
from tracker.errors import InputError
from tracker.geometry.chain_solver import solve_chain
from tracker.geometry.skeleton import HeightRange, Proportions

PRIOR = ProportionPrior()
#: the issue's absurd calibration (primary mode, a held-out take): shoulder width 63.9 cm at L = 1
ABSURD = Proportions(forearm_cm=20.9, upper_arm_cm=21.8, shoulder_width_cm=63.9)
#: a keypoint skeleton 1.4 sigma from the prior's median (ratios 0.80 and 0.90)
AWAY = Proportions(forearm_cm=28.0, upper_arm_cm=31.5, shoulder_width_cm=35.0)
FAST = dict(grid=13, levels=2, n_starts=3, max_frames=30)
WELL = dict(grid=17, levels=3, n_starts=3, max_frames=30)
TOTAL = 2 * 28.26 + 2 * 36.9 + 47.52


def _sigma(p: Proportions) -> float:
    return float(PRIOR.sigma(log_ratios_of(p)))


# ------------------------------------------------------------------------------ the prior itself
def test_prior_median_cost_and_proportions():
    assert PRIOR.cost(PRIOR.mean_log) == pytest.approx(0.0)
    p = PRIOR.proportions(TOTAL)
    assert 2 * p.forearm_cm + 2 * p.upper_arm_cm + p.shoulder_width_cm == pytest.approx(TOTAL)
    assert p.forearm_cm / p.shoulder_width_cm == pytest.approx(0.659)
    # both sources lie within 1.3 sigma; the absurd calibration is far outside
    from tracker.choose.proportion_prior import ANATOMICAL_RATIOS, MEASURED_KEYPOINT_RATIOS

    for r in (ANATOMICAL_RATIOS, MEASURED_KEYPOINT_RATIOS):
        assert PRIOR.sigma(np.log(r)) < 1.3
    assert _sigma(ABSURD) > 6.0
    # one sigma along the forearm ratio alone is log(1.09) * sqrt(2) / sqrt(1 - 0.25)... checked numerically
    d = np.array([np.sqrt(PRIOR.cov_log[0, 0]), 0.0])
    assert PRIOR.sigma(PRIOR.mean_log + d) == pytest.approx(1.0 / np.sqrt(1 - 0.25), rel=1e-9)


def test_prior_rejects_bad_settings_with_the_field_name():
    with pytest.raises(InputError, match="bone_rel_std"):
        ProportionPrior(bone_rel_std=0.0)
    with pytest.raises(InputError, match="forearm_ratio"):
        ProportionPrior(forearm_ratio=float("nan"))


@settings(max_examples=60, deadline=None)
@given(st.floats(-0.8, 0.8), st.floats(-0.8, 0.8), st.floats(0.01, 0.5), st.floats(0.01, 0.5),
       st.floats(-0.05, 0.05), st.floats(-0.05, 0.05))
def test_gaussian_map_minimises_data_plus_prior(dx, dy, sx, sy, px, py):
    """The MAP is the minimum of data Mahalanobis + prior cost: any step away costs more, and it
    lies no farther from the prior than the data do."""
    data = PRIOR.mean_log + np.array([dx, dy])
    cov = np.diag([sx ** 2, sy ** 2])
    m = gaussian_map(data, cov, PRIOR)

    def obj(x):
        d = x - data
        return float(d @ np.linalg.solve(cov, d) + PRIOR.cost(x))

    assert obj(m) <= obj(m + np.array([px, py])) + 1e-9
    assert PRIOR.cost(m) <= PRIOR.cost(data) + 1e-9


# ------------------------------------------------------------------------------ all-views (points)
def _noisy_person(T: int, props: Proportions, noise_m: float, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    sk = person(T, props, seed=seed)
    return sk + rng.normal(0.0, noise_m, sk.shape)


def test_points_well_identified_stay_near_the_truth():
    rep = estimate_proportions_from_points(_noisy_person(200, AWAY, 0.005, 1), prior=PRIOR)
    assert rep.identified and rep.reason == ""
    est = rep.proportions
    assert est.forearm_cm / est.shoulder_width_cm == pytest.approx(0.80, rel=0.03)
    assert est.upper_arm_cm / est.shoulder_width_cm == pytest.approx(0.90, rel=0.03)
    assert "identified by the data" in format_report(rep)


def test_points_weak_evidence_is_pulled_to_the_prior():
    """Few, very noisy frames: the MAP moves most of the way to the prior's median."""
    sk = _noisy_person(12, AWAY, 0.06, 2)
    raw = estimate_proportions_from_points(sk)
    rep = estimate_proportions_from_points(sk, prior=PRIOR)
    assert rep.identified
    assert _sigma(rep.proportions) < 0.6 * _sigma(raw.proportions)


def test_points_absurd_on_weak_evidence_keep_the_prior_and_say_so(caplog):
    sk = _noisy_person(12, ABSURD, 0.03, 3)
    with caplog.at_level(logging.INFO, logger="tracker.choose.proportions"):
        rep = estimate_proportions_from_points(sk, prior=PRIOR, frames_per_sample=12.0)
    assert not rep.identified
    assert "sigma from the prior" in rep.reason and "weak evidence" in rep.reason
    assert "keeping the prior" in caplog.text
    p = rep.proportions
    assert p.forearm_cm / p.shoulder_width_cm == pytest.approx(PRIOR.forearm_ratio)
    assert p.upper_arm_cm / p.shoulder_width_cm == pytest.approx(PRIOR.upper_arm_ratio)
    assert "not identified" in format_report(rep) and "the prior is kept" in format_report(rep)


def test_points_too_few_frames_keep_the_prior():
    sk = _noisy_person(6, AWAY, 0.005, 4)
    rep = estimate_proportions_from_points(sk, prior=PRIOR)
    assert not rep.identified and rep.reason == "only 6 frames with every bone measured (need 10)"
    assert rep.proportions.forearm_cm / rep.proportions.shoulder_width_cm == pytest.approx(PRIOR.forearm_ratio)


# ------------------------------------------------------------------------------ primary (chains)
def _chains(props: Proportions, T: int, ray_noise: float, wrist_noise: float, seed: int) -> list:
    return chain_inputs(person(T, props, seed=seed), ray_noise, wrist_noise, seed)


def test_chains_well_identified_stay_near_the_truth():
    """Clean chains of a person 1.4 sigma from the prior's median: identified, and the MAP stays at the truth."""
    frames = _chains(AWAY, 30, 0.0005, 0.002, 5)
    rep = estimate_proportions_from_chains(solve_chain, frames, Proportions(), HeightRange(150, 200), prior=PRIOR,
                                           **WELL)
    assert rep.identified, rep.reason
    _, L = _convention(AWAY)
    est = rep.proportions
    assert est.forearm_cm / est.shoulder_width_cm == pytest.approx(0.80, rel=0.03)
    assert est.upper_arm_cm / est.shoulder_width_cm == pytest.approx(0.90, rel=0.03)
    assert rep.L == pytest.approx(L, rel=0.03)
    assert rep.evidence > 5.99 and rep.prior_sigma > 1.0


class _AgreesAt:
    """A stand-in for the chain solver whose frames all close at one L (0.9) only at the given
    proportion ratios: elsewhere each frame's closing L moves away by its own factor. The data of a
    sequence whose calibration goes to those ratios, whatever they are."""

    def __init__(self, props: Proportions, seed: int = 0):
        self.target = log_ratios_of(props)
        self.k = np.random.default_rng(seed).normal(0.0, 1.0, (200, 2))

    def __call__(self, A, B, O, D, bone_m, L_range):
        lr = np.log([bone_m[0] / bone_m[2], bone_m[1] / bone_m[2]]) - self.target
        L = 0.9 * np.exp(self.k[: len(A)] @ lr)
        return type("Roots", (), {"L": L[:, None, None]})()


def test_chains_absurd_calibration_keeps_the_prior_and_says_so(caplog):
    """A sequence whose chains agree best at the issue's absurd proportions (shoulder width 63.9 cm,
    forearm 20.9, upper arm 21.8 at L = 1): without the prior the calibration returns them; with it,
    the estimate is far outside the prior, so it keeps the prior's median, says why and logs it."""
    frames = _chains(AWAY, 30, 0.0, 0.0, 6)
    solve = _AgreesAt(ABSURD)
    kw = dict(FAST, ratio_span=2.5)
    raw = estimate_proportions_from_chains(solve, frames, Proportions(), HeightRange(150, 200), **kw)
    assert _sigma(raw.proportions) > 5.0 and raw.proportions.shoulder_width_cm > 55.0
    with caplog.at_level(logging.INFO, logger="tracker.choose.proportions"):
        rep = estimate_proportions_from_chains(solve, frames, Proportions(), HeightRange(150, 200), prior=PRIOR, **kw)
    assert not rep.identified
    assert "sigma from the prior (more than 3)" in rep.reason
    assert rep.rejected_sigma > 3.0
    assert "proportions not identified (chains, 30 frames)" in caplog.text and "keeping the prior" in caplog.text
    expected = PRIOR.proportions(TOTAL)
    got = rep.proportions
    assert (got.forearm_cm, got.upper_arm_cm, got.shoulder_width_cm) == pytest.approx(
        (expected.forearm_cm, expected.upper_arm_cm, expected.shoulder_width_cm))
    assert np.isfinite(rep.L)
    assert "proportions not identified (chains)" in format_report(rep)


def test_chains_too_few_frames_keep_the_prior():
    frames = _chains(AWAY, 12, 0.0005, 0.002, 7)
    rep = estimate_proportions_from_chains(solve_chain, frames, Proportions(), HeightRange(150, 200),
                                           prior=PRIOR, **FAST)
    assert not rep.identified and rep.reason == "only 12 usable frames (need 20)"
    assert rep.proportions.forearm_cm / rep.proportions.shoulder_width_cm == pytest.approx(PRIOR.forearm_ratio)
    # fewer than 5: nothing to search, the prior and no L
    rep = estimate_proportions_from_chains(solve_chain, frames[:3], Proportions(), HeightRange(150, 200),
                                           prior=PRIOR, **FAST)
    assert not rep.identified and not np.isfinite(rep.L) and "L: no estimate" in format_report(rep)


def test_chains_weak_evidence_is_pulled_to_the_prior():
    """Noisy rays and wrists on a short sequence: the MAP lies nearer the prior than the data-only estimate."""
    frames = _chains(AWAY, 24, 0.01, 0.03, 8)
    raw = estimate_proportions_from_chains(solve_chain, frames, Proportions(), HeightRange(150, 200), **FAST)
    rep = estimate_proportions_from_chains(solve_chain, frames, Proportions(), HeightRange(150, 200),
                                           prior=PRIOR, **FAST)
    assert _sigma(rep.proportions) <= _sigma(raw.proportions) + 1e-9
    if not rep.identified:   # flat or multi-modal: the prior's median, said so
        assert rep.reason and _sigma(rep.proportions) < 1e-9
