"""Property tests of tracker.geometry.triangulation: pixel DLT and the reprojection-minimising triangulation."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import least_squares

from tracker.errors import InputError
from tracker.geometry.camera import Camera, project_views
from tracker.geometry.triangulation import (
    MIN_DEPTH_FRACTION,
    refine_reprojection,
    reprojection_cost,
    triangulate,
    triangulate_dlt,
)


def _look_at(rng, target, dist, coeffs, name="c", baseline_dir=None):
    """A camera `dist` m from `target`, looking at it (x right, y down), random focal and centre."""
    if baseline_dir is None:
        az, el = rng.uniform(0, 2 * np.pi), rng.uniform(-0.3, 0.3)
        baseline_dir = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    C = target + dist * baseline_dir
    z = (target - C) / np.linalg.norm(target - C)
    x = np.cross([0.0, 0.0, -1.0], z)
    x /= np.linalg.norm(x)
    R = np.vstack([x, np.cross(z, x), z])
    f = rng.uniform(600, 1800)
    K = np.array([[f, 0, rng.uniform(300, 700)], [0, f * rng.uniform(0.98, 1.02), rng.uniform(200, 900)], [0, 0, 1]])
    return Camera(name, K, coeffs, R, -R @ C, (1088, 1920))


def _coeffs(rng, model: str) -> np.ndarray:
    brown = [rng.uniform(-0.15, 0.15), rng.uniform(-0.04, 0.04), rng.uniform(-2e-3, 2e-3),
             rng.uniform(-2e-3, 2e-3)]
    if model == "4":
        return np.array(brown)
    if model == "5":
        return np.array(brown + [rng.uniform(-0.01, 0.01)])
    # OpenCV rational model: k1 k2 p1 p2 k3 k4 k5 k6
    return np.array(brown + [rng.uniform(-0.01, 0.01), rng.uniform(-0.05, 0.05), rng.uniform(-0.01, 0.01), 0.0])


def _rig(seed: int, views: int, model: str, spread: float = 1.0) -> list[Camera]:
    rng = np.random.default_rng(seed)
    return [_look_at(rng, rng.normal(0, 0.1 * spread, 3), rng.uniform(2.0, 5.0), _coeffs(rng, model), name=f"c{i}")
            for i in range(views)]


def _brute_force_cost(cams, uv_point, starts) -> float:
    """Smallest sum of squared pixel errors that scipy's least_squares finds from `starts` (one
    point) among its minima that are valid: in front of every view that sees the point by
    MIN_DEPTH_FRACTION of max(1 m, the views' largest distance); inf if none is."""
    seen = np.all(np.isfinite(uv_point), axis=1)
    cs, obs = [c for c, s in zip(cams, seen) if s], uv_point[seen]
    centres = np.stack([c.center for c in cs])
    z_min = MIN_DEPTH_FRACTION * max(1.0, np.max(np.linalg.norm(centres[:, None] - centres[None], axis=-1)))

    def f(x):
        return np.concatenate([c.project(x) - o for c, o in zip(cs, obs)])

    best = np.inf
    for x0 in starts:
        res = least_squares(f, x0, method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15)
        if np.all(project_views(cs, res.x[None])[1] >= z_min):
            best = min(best, 2.0 * res.cost)
    return best


MODELS = st.sampled_from(["4", "5", "8"])


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(2, 4), MODELS)
def test_noise_free_points_are_recovered(seed, views, model):
    cams = _rig(seed, views, model)
    pts = np.random.default_rng(seed + 1).uniform(-0.6, 0.6, (12, 3))
    uv = np.stack([c.project(pts) for c in cams])  # (C, N, 2)
    for f in (triangulate, triangulate_dlt, lambda c, u: triangulate_dlt(c, u, centred=True)):
        est = f(cams, uv)
        assert est.shape == (12, 3)
        assert np.max(np.abs(est - pts)) < 1e-9, np.max(np.abs(est - pts))
    # extra leading point dimensions are kept
    np.testing.assert_allclose(triangulate(cams, uv.reshape(views, 3, 4, 2)).reshape(12, 3), pts, atol=1e-9)


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(2, 4), MODELS, st.floats(0.5, 40.0), st.booleans())
def test_result_is_the_brute_force_reprojection_minimum(seed, views, model, noise_px, narrow):
    rng = np.random.default_rng(seed)
    if narrow:  # a 5-15 cm stereo pair (plus far views): depth poorly determined, a flat minimum
        base = rng.normal(size=3)
        base /= np.linalg.norm(base)
        cams = _rig(seed, views, model)
        d0 = rng.uniform(2.0, 4.0)
        side = np.cross(base, [0.0, 0.0, 1.0])
        side /= np.linalg.norm(side)
        second = d0 * base + rng.uniform(0.05, 0.15) * side
        cams[1] = _look_at(rng, np.zeros(3), np.linalg.norm(second), _coeffs(rng, model), "c1",
                           second / np.linalg.norm(second))
        cams[0] = _look_at(rng, np.zeros(3), d0, _coeffs(rng, model), "c0", base)
    else:
        cams = _rig(seed, views, model)
    pts = rng.uniform(-0.4, 0.4, (6, 3))
    uv = np.stack([c.project(pts) for c in cams]) + rng.normal(0, noise_px, (views, 6, 2))
    if views > 2:
        uv[rng.integers(0, views), 0] = np.nan  # one point loses a view
    est = triangulate(cams, uv)
    dlt = triangulate_dlt(cams, uv)
    cost = reprojection_cost(cams, uv, est)
    n_seen = np.sum(np.all(np.isfinite(uv), axis=2), axis=0)
    for i in range(6):
        starts = [dlt[i], triangulate_dlt(cams, uv[:, i:i + 1], centred=True)[0], pts[i], est[i]]
        starts += [est[i] + rng.normal(0, 0.02, 3) for _ in range(3)]
        best = _brute_force_cost(cams, uv[:, i], starts)
        # RMS reprojection error per view: never above the brute-force (valid) minimum by 1e-6 px
        assert np.sqrt(cost[i] / n_seen[i]) <= np.sqrt(best / n_seen[i]) + 1e-6, (i, cost[i], best)
        # and it is a minimum: the gradient of the cost vanishes (central differences, step 1e-7
        # of the nearest camera's depth: strong distortion can put a minimum near a camera)
        h = 1e-7 * np.min(np.abs(project_views(cams, est[i][None])[1]))
        g = [(reprojection_cost(cams, uv[:, i:i + 1], (est[i] + e)[None])[0]
              - reprojection_cost(cams, uv[:, i:i + 1], (est[i] - e)[None])[0]) / (2 * h) for e in np.eye(3) * h]
        J = project_views(cams, est[i][None], jacobian=True)[2][0]
        scale = np.sqrt(max(cost[i], 1e-12)) * np.max(np.abs(J))
        assert np.max(np.abs(g)) <= 1e-6 * scale + 1e-6, (g, scale)


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(2, 4), MODELS, st.floats(0.0, 80.0))
def test_never_worse_in_reprojection_than_the_dlt_start(seed, views, model, noise_px):
    rng = np.random.default_rng(seed)
    cams = _rig(seed, views, model)
    pts = rng.uniform(-0.5, 0.5, (20, 3))
    uv = np.stack([c.project(pts) for c in cams]) + rng.normal(0, noise_px, (views, 20, 2))
    dlt = triangulate_dlt(cams, uv, centred=True)  # the start of triangulate
    est = triangulate(cams, uv)
    c_est, c_dlt = reprojection_cost(cams, uv, est), reprojection_cost(cams, uv, dlt)
    assert np.all(np.isfinite(est))
    # never worse, to rounding: at zero noise both costs are ~1e-26 px^2 and differ by round-off of
    # pixel coordinates near 1e3 px (about 1e-13 px each); 1e-18 px^2 is a 1e-9 px residual
    assert np.all(c_est <= c_dlt + 1e-18), (c_est - c_dlt).max()
    # the local refinement stays on the start's side of every camera; triangulate may leave a
    # DLT that lies behind a camera for a cheaper minimum in front, never the other way
    z_dlt = project_views(cams, dlt)[1]
    np.testing.assert_array_equal(np.sign(project_views(cams, refine_reprojection(cams, uv, dlt))[1]), np.sign(z_dlt))
    front = np.all(z_dlt > 0, axis=1)
    assert np.all(project_views(cams, est[front])[1] > 0)


def test_refinement_never_worse_than_a_bad_start_and_keeps_nan_starts():
    cams = _rig(7, 3, "5")
    pts = np.random.default_rng(7).uniform(-0.3, 0.3, (5, 3))
    uv = np.stack([c.project(pts) for c in cams]) + 2.0
    start = pts + np.array([0.3, -0.2, 0.25])  # 30 cm off
    start[4] = np.nan
    out = refine_reprojection(cams, uv, start, max_steps=2)
    c_out, c_start = reprojection_cost(cams, uv, out), reprojection_cost(cams, uv, start)
    assert np.all(c_out[:4] < c_start[:4])
    assert np.all(np.isnan(out[4]))
    # enough steps: the same minimum as from the DLT start
    np.testing.assert_allclose(refine_reprojection(cams, uv, start)[:4], triangulate(cams, uv)[:4], atol=1e-8)


@settings(max_examples=20, deadline=None)
@given(st.integers(0, 2**32 - 1), MODELS, st.floats(0.0, 20.0))
def test_nan_views_are_ignored(seed, model, noise_px):
    rng = np.random.default_rng(seed)
    cams = _rig(seed, 4, model)
    pts = rng.uniform(-0.5, 0.5, (8, 3))
    uv = np.stack([c.project(pts) for c in cams]) + rng.normal(0, noise_px, (4, 8, 2))
    mask = rng.random((4, 8)) < 0.35
    mask[:, 0] = [True, True, False, False]     # two views left
    mask[:, 1] = [True, True, True, False]      # one view left -> NaN
    mask[:, 2] = True                           # none -> NaN
    uv[mask] = np.nan
    uv[0, 3, 1] = np.nan                        # half a pixel missing = unseen
    for f in (triangulate, triangulate_dlt):
        est = f(cams, uv)
        for i in range(8):
            seen = np.flatnonzero(np.all(np.isfinite(uv[:, i]), axis=1))
            if len(seen) < 2:
                assert np.all(np.isnan(est[i])), (f.__name__, i)
            else:  # the same point as triangulating with only the views that see it
                alone = f([cams[k] for k in seen], uv[seen, i:i + 1])[0]
                np.testing.assert_allclose(est[i], alone, atol=1e-8, err_msg=f"{f.__name__} {i}")


def test_fewer_than_two_views_is_nan_and_bad_shapes_say_so():
    cams = _rig(3, 2, "4")
    uv = np.stack([c.project(np.zeros((3, 3))) for c in cams])
    uv[1, 0] = np.nan
    uv[:, 2] = np.nan
    for f in (triangulate, triangulate_dlt):
        est = f(cams, uv)
        assert np.all(np.isnan(est[[0, 2]])) and np.all(np.isfinite(est[1]))
        assert np.all(np.isnan(f(cams[:1], uv[:1])))  # one camera: nothing
    with pytest.raises(InputError, match=r"uv_px must have shape \(2, N, 2\)"):
        triangulate(cams, np.zeros((3, 4, 2)))
    with pytest.raises(InputError, match="uv_px must have shape"):
        triangulate_dlt(cams, np.zeros((2, 4, 3)))
    with pytest.raises(InputError, match="start_world must hold 3 points"):
        refine_reprojection(cams, uv, np.zeros((2, 3)))


def test_dlt_is_the_plain_pixel_dlt():
    """Without distortion the DLT's rows are exactly u P_3 - P_1, v P_3 - P_2 of P = K [R | t]."""
    rng = np.random.default_rng(11)
    cams = [_look_at(rng, np.zeros(3), 3.0, np.zeros(5), name=f"c{i}") for i in range(2)]
    X = np.array([0.1, -0.2, 0.05])
    uv = np.stack([c.project(X[None]) for c in cams]) + rng.normal(0, 5.0, (2, 1, 2))
    A = np.concatenate([np.stack([u[0, 0] * c.projection_matrix()[2] - c.projection_matrix()[0],
                                  u[0, 1] * c.projection_matrix()[2] - c.projection_matrix()[1]])
                        for c, u in zip(cams, uv)])
    h = np.linalg.svd(A)[2][-1]
    np.testing.assert_allclose(triangulate_dlt(cams, uv)[0], h[:3] / h[3], atol=1e-12)


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1), MODELS)
def test_project_views_matches_project_and_its_jacobian_finite_differences(seed, model):
    cams = _rig(seed, 3, model)
    X = np.random.default_rng(seed).uniform(-0.5, 0.5, (7, 3))
    uv, z, J = project_views(cams, X, jacobian=True)
    assert uv.shape == (7, 3, 2) and z.shape == (7, 3) and J.shape == (7, 3, 2, 3)
    for c, cam in enumerate(cams):
        np.testing.assert_allclose(uv[:, c], cam.project(X), atol=1e-9)
        np.testing.assert_allclose(z[:, c], cam.depth(X), atol=1e-12)
        h = 1e-5
        num = np.stack([(cam.project(X + e) - cam.project(X - e)) / (2 * h) for e in np.eye(3) * h], axis=-1)
        np.testing.assert_allclose(J[:, c], num, rtol=1e-5, atol=1e-3)
    assert project_views(cams, X)[2] is None


@settings(max_examples=20, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(2, 4), MODELS, st.floats(0.0, 30.0))
def test_moving_the_world_origin_moves_the_result_with_it(seed, views, model, noise_px):
    """The reprojection minimum does not depend on where the calibration put the world origin (the
    removed normalised DLT did: its rows were scaled by norms that hold the translation)."""
    rng = np.random.default_rng(seed)
    cams = _rig(seed, views, model)
    pts = rng.uniform(-0.5, 0.5, (10, 3))
    uv = np.stack([c.project(pts) for c in cams]) + rng.normal(0, noise_px, (views, 10, 2))
    s = rng.uniform(-5.0, 5.0, 3)
    moved = [Camera(c.name, c.K, c.dist, c.R, c.t - c.R @ s, c.size_wh) for c in cams]  # world' = world + s
    np.testing.assert_allclose(triangulate(moved, uv), triangulate(cams, uv) + s, atol=1e-7)


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(2, 4), st.sampled_from(["4", "5"]), st.floats(0.0, 20.0))
def test_compiled_kernels_match_the_numpy_reference(seed, views, model, noise_px):
    """The numba DLT and Levenberg-Marquardt (Brown-model views) give the numpy reference's points
    to rounding, with its validity flags, on noisy points with some views missing."""
    from tracker.geometry import triangulation as tri
    from tracker.geometry.camera import ViewStack

    cams = _rig(seed, views, model, spread=3.0)
    rng = np.random.default_rng(seed)
    pts = rng.normal(0, 0.4, (30, 3))
    uv = project_views(cams, pts)[0].transpose(1, 0, 2) + rng.normal(0, noise_px, (views, 30, 2))
    uv[rng.random((views, 30)) < 0.2] = np.nan
    seen = tri._seen(uv)
    vs = ViewStack(cams)
    dlt_ref = tri._dlt(cams, uv, seen, centred=True)
    dlt_nb = tri._dlt_start(cams, vs, uv, seen)
    np.testing.assert_array_equal(np.isnan(dlt_nb), np.isnan(dlt_ref))
    np.testing.assert_allclose(dlt_nb, dlt_ref, rtol=0, atol=1e-9)
    z_min = tri.MIN_DEPTH_FRACTION * tri._rig_size(cams, seen)
    X_ref, ok_ref = tri._refine(vs, uv, seen, dlt_ref.copy(), z_min, tri.MAX_STEPS)
    X_nb, ok_nb = tri._refine_any(vs, uv, seen, dlt_ref.copy(), z_min, tri.MAX_STEPS)
    np.testing.assert_array_equal(ok_nb, ok_ref)
    np.testing.assert_array_equal(np.isnan(X_nb), np.isnan(X_ref))
    fin = np.all(np.isfinite(X_ref), axis=1)
    # both are minima of the same cost from the same start: equal to the solver's tolerances
    np.testing.assert_allclose(X_nb[fin], X_ref[fin], rtol=0, atol=1e-7)
    c_ref = tri.reprojection_cost(cams, uv, X_ref)
    c_nb = tri.reprojection_cost(cams, uv, X_nb)
    np.testing.assert_allclose(c_nb[fin], c_ref[fin], rtol=1e-9, atol=1e-12)
