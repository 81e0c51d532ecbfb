"""Tests of tracker.choose.track_fit: the one problem builder and banded solver of the track's least squares
(its two time-term forms, the robust losses, the normal equations, the per-frame components), against
finite differences, dense products and the scipy oracle (tests/fit_oracle.py)."""

from __future__ import annotations

import numpy as np
import pytest
from fit_oracle import scipy_minimum
from hypothesis import given, settings
from hypothesis import strategies as st
from test_sequence_fit import BONE6, CAMS, FPS, _depth_of, _unit, pixels, track

from tracker.choose.track_fit import FitSettings, Problem, check_inputs, fit_window, solve
from tracker.errors import InputError
from tracker.geometry.camera import ViewStack

VIEWS = [ViewStack([c]) for c in CAMS]
PRIOR_COV = np.tile(np.eye(3) * 0.03 ** 2, (7, 1, 1))


def _settings(form: str, loss: str, **kw) -> FitSettings:
    """The sequence fit's form ("second": second differences and the anchor) or the refinement's
    ("prior": no anchor, N's keypoint seen)."""
    base = dict(pixel_std_px=1.5, bone_m=BONE6, bone_std_m=0.02, loss=loss, f_scale=1.0 if loss == "soft_l1" else 3.0)
    if form == "second":
        base.update(accel_std_m=8.0 / FPS**2, anchor_std_m=1.0)
    else:
        base.update(accel_std_m=None, anchor_std_m=None, neck_seen=True)
    base.update(kw)
    return FitSettings(**base)


def _problem(T: int, seed: int, form: str, loss: str, **kw) -> Problem:
    """A noisy T-frame problem: 3 px noise with a few 30 px outliers, a start 4 cm off along the rays,
    wrist depths 3 cm off; the prior form's prior 2 cm off the truth; a missing shoulder (N free) and a
    missing keypoint on odd seeds."""
    rng = np.random.default_rng(seed)
    P = track(T, seed=seed)
    uv = pixels(P) + rng.normal(0, 3, (T, 2, 7, 2))
    uv[rng.random((T, 2, 7)) < 0.08] += 30.0
    x0 = P + _unit(P - CAMS[0].center) * rng.normal(0, 0.04, (T, 7, 1))
    x0[:, 6] = 0.5 * (x0[:, 2] + x0[:, 3])
    if seed % 2:
        x0[T // 2, 3] = np.nan
        uv[1, 1, 4] = np.nan
    zm, zs = _depth_of(P, rng, 0.03)
    s = _settings(form, loss, **kw)
    pm = P + rng.normal(0, 0.02, P.shape) if form == "prior" else None
    x0, valid, uv, zm, zs, sig, prior = check_inputs(x0, np.ones(T, bool), CAMS, uv, zm, zs, s, pm,
                                                     PRIOR_COV if pm is not None else None)
    return Problem(x0, valid, VIEWS, uv, sig, s, CAMS[0], zm, zs, prior)


FORMS = [("second", "soft_l1"), ("second", "linear"), ("prior", "soft_l1_each"), ("prior", "linear"),
         ("prior", "soft_l1")]


@settings(max_examples=6, deadline=None)
@given(st.integers(0, 10_000))
@pytest.mark.parametrize("form, loss", FORMS)
def test_jacobian_matches_finite_differences(form, loss, seed):
    pb = _problem(4, seed, form, loss)
    th = pb.theta0 + np.random.default_rng(seed).normal(0, 0.01, pb.n_th)
    for robust in (True, False):
        J = pb.jacobian(th, robust).toarray()
        h = 1e-6
        Jn = np.stack([(pb.residuals(th + h * e, robust) - pb.residuals(th - h * e, robust)) / (2 * h)
                       for e in np.eye(pb.n_th)], 1)
        assert J.shape == Jn.shape == (pb.residuals(th).size, pb.n_th)
        np.testing.assert_allclose(J, Jn, atol=1e-4 * max(1.0, np.abs(Jn).max()))


@settings(max_examples=6, deadline=None)
@given(st.integers(0, 10_000))
@pytest.mark.parametrize("form, loss", FORMS)
def test_band_normal_equations_are_the_gauss_newton_model(form, loss, seed):
    """The band of J^T J and J^T r assembled from the entries equal the dense products; with the
    soft-l1 loss on every residual they are scipy's model, J^T diag(rho'') J and J^T rho'."""
    pb = _problem(6, seed, form, loss)
    th = pb.theta0
    r = pb.residuals(th)
    W, g = pb.normal(th, r)
    if loss == "soft_l1_each":
        raw = pb.residuals(th, robust=False)
        J = pb.jacobian(th, robust=False).toarray()
        s = np.sqrt(1 + (raw / pb.s.f_scale) ** 2)
        A, b = J.T @ (np.maximum(1 / s**3, 1e-12)[:, None] * J), J.T @ (raw / s)
    else:
        J = pb.jacobian(th).toarray()
        A, b = J.T @ J, J.T @ r
    i, j = np.tril_indices(pb.n_th)
    inside = i - j <= pb.u
    np.testing.assert_array_equal(A[i[~inside], j[~inside]], 0.0)       # nothing beyond the band
    np.testing.assert_allclose(W[i[inside], (i - j)[inside]], A[i[inside], j[inside]], rtol=1e-10, atol=1e-8)
    np.testing.assert_allclose(g, b, rtol=1e-10, atol=1e-8)


def test_second_difference_window_reaches_the_scipy_minimum():
    """The sequence fit's window (second differences, anchor, soft-l1 per point), iterated to convergence,
    ends at scipy's minimum of the same residuals: the cost within 1e-9 relative, the joints within 10 um."""
    pb = _problem(12, 3, "second", "soft_l1")
    got = solve(pb, 200, rtol=1e-15)
    want = scipy_minimum(pb, max_nfev=500, x_scale="jac", tol=1e-15)
    c_got, c_want = (float(pb.costs(pb.residuals(x))[0]) for x in (got, want))
    assert c_got <= c_want * (1 + 1e-9), (c_got, c_want)
    assert np.max(np.abs(got - want)) < 1e-5
    assert c_got < 0.5 * float(pb.costs(pb.residuals(pb.theta0))[0])   # the start was far: the test has teeth


def test_frames_without_second_differences_are_independent_problems():
    """The prior form: one component per frame, each with its own damping and stop, so a frame's
    result is bit for bit the one it gets alone."""
    pb = _problem(8, 5, "prior", "soft_l1_each", max_nfev=50, rtol=1e-12, xtol=1e-9)
    assert pb.C == 8 and pb.solvable.all()
    x0, fit = pb.lay.joints(pb.theta0), np.ones(8, bool)
    uv = pixels(x0) + np.random.default_rng(1).normal(0, 3, (8, 2, 7, 2))
    pm = x0 + 0.01
    prior = (pm, np.linalg.inv(np.linalg.cholesky(PRIOR_COV)))
    whole = fit_window(x0, fit, VIEWS, uv, np.full((2, 7), 1.5), pb.s, prior=prior)
    for t in (0, 3, 7):
        one = fit_window(x0[t:t + 1], fit[:1], VIEWS, uv[t:t + 1], np.full((2, 7), 1.5), pb.s,
                         prior=(pm[t:t + 1], prior[1]))
        assert one.tobytes() == whole[t:t + 1].tobytes()


def test_a_component_with_fewer_residuals_than_unknowns_keeps_its_start():
    s = _settings("prior", "linear")
    x0 = track(2)
    uv = pixels(x0)
    uv[1] = np.nan                          # frame 1: no pixel; no prior; only its bones
    pb = Problem(x0, np.ones(2, bool), VIEWS, uv, np.full((2, 7), 1.5), s)
    assert list(pb.solvable) == [True, False]
    out = pb.joints(solve(pb, 10))
    np.testing.assert_allclose(out[1], x0[1], rtol=0, atol=1e-12)   # N: the shoulders' midpoint
    assert np.max(np.abs(out[0] - x0[0])) < 1e-6                      # exact pixels: frame 0 stays too


@pytest.mark.parametrize("kw, msg", [
    ({"prior_cov": -PRIOR_COV}, "prior_cov is not positive definite"),
    ({"prior_cov": np.eye(21)}, "prior_cov must have shape (7, 3, 3)"),
    ({"prior_cov": None}, "prior_cov is required"),
    ({"loss": "huber"}, "loss must be one of"),
    ({"accel_std_m": 0.0}, "accel_std_m must be positive"),
])
def test_bad_inputs_raise_a_clear_error(kw, msg):
    P = track(3)
    kw = dict(kw)
    cov = kw.pop("prior_cov", PRIOR_COV)
    s = _settings("prior", kw.pop("loss", "linear"), **kw)
    with pytest.raises(InputError) as e:
        check_inputs(P, np.ones(3, bool), CAMS, pixels(P), None, None, s, P, cov, what="test")
    assert msg in str(e.value) and str(e.value).startswith("test: ") and "\n" not in str(e.value)
