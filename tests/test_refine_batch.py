"""Tests of tracker.choose.refine_batch: the batched refinement ends where scipy's least_squares
(``refine.refine_frame``, iterated to convergence) ends on the same problems."""

from __future__ import annotations

import numpy as np
import pytest
from test_refine import CAMS, L_TRUE, frame

from tracker.choose.refine import refine_frame
from tracker.choose.refine_batch import refine_costs, refine_frames
from tracker.errors import InputError
from tracker.geometry.skeleton import Joint, Proportions

BONE = Proportions().chain_m() * L_TRUE
PRIOR_STD = 0.03
PRIOR_COV = np.tile(np.eye(3) * PRIOR_STD ** 2, (7, 1, 1))


def problems(T: int, seed: int):
    """T frames with detector-like errors: 2 px noise, a bias of 3 px per view and joint, one
    point in eight 15-40 px off (a wrong limb), a joint missing from the chosen pose now and then
    (filled from the prior), a view that misses a joint, and wrist depths 3 cm off with their
    1-sigma. Returns (x0 (T, 7, 3), uv (T, 2, 7, 2), depth terms per frame, prior (T, 7, 3))."""
    rng = np.random.default_rng(seed)
    bias = rng.normal(0, 3.0, (2, 7, 2))
    X, U, Dm, Pm = [], [], [], []
    for t in range(T):
        sk, uv, x0 = frame(rng, CAMS, px_noise=2.0)
        uv = uv + bias
        off = rng.random((2, 7)) < 1 / 8
        uv[off] += rng.uniform(15, 40, (int(off.sum()), 1)) * rng.choice([-1, 1], (int(off.sum()), 2))
        if t % 5 == 1:
            uv[1, rng.integers(0, 7)] = np.nan
        prior = sk + rng.normal(0, 0.02, (7, 3))
        if t % 7 == 3:
            x0[rng.choice([Joint.L_WRIST, Joint.L_ELBOW])] = np.nan
        depth = [(j, CAMS[0], float(CAMS[0].depth(sk[j])) + rng.normal(0, 0.03), 0.03)
                 for j in (Joint.R_WRIST, Joint.L_WRIST) if rng.random() < 0.8]
        X.append(x0), U.append(uv), Dm.append(depth), Pm.append(prior)
    return np.array(X), np.array(U), Dm, np.array(Pm)


@pytest.mark.parametrize("loss, f_scale", [("soft_l1", 3.0), ("linear", 1.0)])
def test_batched_refinement_ends_where_scipy_does(loss, f_scale):
    """Every frame at scipy's converged cost (trf, 200 evaluations) or lower, to 1e-9 relative,
    and within 0.1 mm of its solution (the median within 10 micrometres, scipy stops at a relative
    cost change of 1e-8; the cost is flat along
    some directions, e.g. an elbow around its shoulder-wrist axis); refine_frame's default budget
    (10 evaluations) leaves some frames short of the minimum."""
    T = 40
    x0, uv, depth, prior = problems(T, seed=11)
    args = (CAMS, uv, 1.5, BONE, 0.02, depth)
    kw = dict(prior_mean=prior, prior_cov=PRIOR_COV, loss=loss, f_scale=f_scale)
    got = refine_frames(x0, *args, **kw)
    assert got.shape == (T, 7, 3)
    want = np.stack([refine_frame(x0[t], CAMS, uv[t], 1.5, BONE, 0.02, depth[t], prior_mean=prior[t],
                                  prior_cov=PRIOR_COV, loss=loss, f_scale=f_scale, max_nfev=200) for t in range(T)])
    short = np.stack([refine_frame(x0[t], CAMS, uv[t], 1.5, BONE, 0.02, depth[t], prior_mean=prior[t],
                                   prior_cov=PRIOR_COV, loss=loss, f_scale=f_scale) for t in range(T)])
    assert np.array_equal(np.isnan(got), np.isnan(want))
    dist = np.nanmax(np.abs(got - want), axis=(1, 2))
    assert dist.max() < 1e-4 and np.median(dist) < 1e-5, dist
    c_got, c_want, c_short = (refine_costs(j, x0, *args, **kw) for j in (got, want, short))
    c_start = refine_costs(np.where(np.isfinite(x0), x0, prior), x0, *args, **kw)
    assert np.all(c_got <= c_want * (1 + 1e-9)), (c_got - c_want) / c_want
    assert np.all(c_got <= c_short * (1 + 1e-9))
    assert np.median(c_got / c_start) < 0.8          # the starts were far from the minimum: the test has teeth


def test_frames_without_a_problem_keep_what_refine_frame_gives():
    """No joint at all: NaN; fewer residuals than unknowns (one view, no prior, no bones that
    fit): the start, as refine_frame returns it."""
    x0, uv, depth, prior = problems(3, seed=2)
    x0[0] = np.nan                           # nothing to refine
    uv[1] = np.nan                           # frame 1: no pixel in any view
    got = refine_frames(x0, CAMS, uv, 1.5, BONE, 0.02, [[], [], depth[2]], prior_mean=None)
    assert np.all(np.isnan(got[0]))
    want1 = refine_frame(x0[1], CAMS, uv[1], 1.5, BONE, 0.02, [])
    assert np.array_equal(got[1], want1, equal_nan=True)
    want2 = refine_frame(x0[2], CAMS, uv[2], 1.5, BONE, 0.02, depth[2], max_nfev=200)
    assert np.nanmax(np.abs(got[2] - want2)) < 2e-5


def test_bad_shapes_raise():
    x0, uv, depth, prior = problems(2, seed=0)
    with pytest.raises(InputError, match="uv_px"):
        refine_frames(x0, CAMS, uv[:, :1], 1.5, BONE, 0.02)
    with pytest.raises(InputError, match="pixel_std_px"):
        refine_frames(x0, CAMS, uv, 0.0, BONE, 0.02)
    with pytest.raises(InputError, match="loss"):
        refine_frames(x0, CAMS, uv, 1.5, BONE, 0.02, loss="huber")


def test_halves_through_a_forked_map_give_the_one_batch_result():
    """``map_fn`` (``run.fork_map``, as the offline pass passes it): the layout and the iterations on
    two halves of the frames, the second in a forked child, end bit for bit where the one batch ends."""
    from tracker.choose import refine_batch
    from tracker.run.fork_map import fork_map

    T = 2 * refine_batch.SPLIT_MIN_FRAMES + 3
    x0, uv, depth, prior = problems(T, seed=5)
    kw = dict(prior_mean=prior, prior_cov=PRIOR_COV, loss="soft_l1", f_scale=3.0)
    calls = []

    def halves(fn, items):
        calls.append(len(items))
        return fork_map(fn, items, min_items=2)

    one = refine_frames(x0, CAMS, uv, 1.5, BONE, 0.02, depth, **kw)
    two = refine_frames(x0, CAMS, uv, 1.5, BONE, 0.02, depth, map_fn=halves, **kw)
    assert calls == [2, 2]   # the layout's halves, then the iterations'
    assert one.tobytes() == two.tobytes()
    # below twice the split size the one batch runs, map_fn unused
    few = refine_frames(x0[:20], CAMS, uv[:20], 1.5, BONE, 0.02, depth[:20], map_fn=halves,
                        **{**kw, "prior_mean": prior[:20]})
    assert calls == [2, 2] and np.isfinite(few).any()
