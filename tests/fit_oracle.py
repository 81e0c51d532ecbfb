"""The scipy oracle of the track fit (tests only): ``scipy.optimize.least_squares`` on the product's own
residual function (``tracker.choose.track_fit.Problem``), so a test can check that the product's banded
solver ends at the same minimum. World metres, raw pixels.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import least_squares

from tracker.choose.refine import refinement_settings
from tracker.choose.track_fit import Problem, check_inputs
from tracker.geometry.camera import ViewStack


def scipy_minimum(pb: Problem, max_nfev: int = 200, x_scale=0.05, tol: float = 1e-8) -> np.ndarray:
    """(n_th,) scipy's minimum ("trf", dense Jacobian) of ``pb``'s cost from its start. "soft_l1_each":
    the raw residuals with scipy's own soft-l1 loss at ``f_scale`` (the product carries that loss by
    rescaling the residuals; the minimiser is the same); otherwise the rescaled residuals, linear.
    ``tol``: scipy's ftol, xtol and gtol (its default 1e-8)."""
    if pb.s.loss == "soft_l1_each":
        def fun(th):
            return pb.residuals(th, robust=False)

        def jac(th):
            return pb.jacobian(th, robust=False).toarray()
        loss = "soft_l1"
    else:
        def fun(th):
            return pb.residuals(th)

        def jac(th):
            return pb.jacobian(th).toarray()
        loss = "linear"
    return least_squares(fun, pb.theta0, jac=jac, method="trf", loss=loss, f_scale=pb.s.f_scale,
                         max_nfev=max_nfev, x_scale=x_scale, ftol=tol, xtol=tol, gtol=tol).x


def refinement_problem(x0, cameras, uv_px, pixel_std_px, bone_m, bone_std_m, depth_camera=None, depth_m=None,
                       depth_std_m=None, prior_mean=None, prior_cov=None, loss="linear", f_scale=3.0) -> Problem:
    """The :class:`Problem` that ``refine.refine_frames`` solves on these inputs (shapes as there)."""
    s = refinement_settings(pixel_std_px, bone_m, bone_std_m, loss, f_scale)
    T = len(x0)
    x0, valid, uv, z, zs, sig, prior = check_inputs(x0, np.ones(T, bool), cameras, uv_px, depth_m, depth_std_m, s,
                                                    prior_mean, prior_cov)
    return Problem(x0, valid, [ViewStack([c]) for c in cameras], uv, sig, s, depth_camera, z, zs, prior)


def refine_frame_oracle(x0, cameras, uv_px, pixel_std_px, bone_m, bone_std_m, depth_camera=None, depth_m=None,
                        depth_std_m=None, prior_mean=None, prior_cov=None, loss="linear", f_scale=3.0,
                        max_nfev: int = 200) -> np.ndarray:
    """One frame's refinement by scipy (the removed ``refine.refine_frame``): x0 (7, 3), uv_px (V, 7, 2),
    depth (7,), prior_mean (7, 3) as one frame of :func:`refinement_problem`. Returns (7, 3) world
    metres (the start where the problem has fewer residuals than unknowns; NaN where not placed)."""
    def one(a):
        return None if a is None else np.asarray(a, dtype=np.float64)[None]
    pb = refinement_problem(one(x0), cameras, one(uv_px), pixel_std_px, bone_m, bone_std_m, depth_camera,
                            one(depth_m), one(depth_std_m), one(prior_mean), prior_cov, loss, f_scale)
    if pb.n_th == 0 or not pb.solvable.all():
        return pb.joints(pb.theta0)[0]
    return pb.joints(scipy_minimum(pb, max_nfev))[0]
