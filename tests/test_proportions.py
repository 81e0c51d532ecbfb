"""Tests of tracker.choose.proportions: both modes recover a detector-like skeleton's proportions."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tracker.choose.proportions import (
    bone_lengths,
    estimate_proportions_from_chains,
    estimate_proportions_from_points,
    format_report,
)
from tracker.errors import InputError
from tracker.geometry.chain_solver import solve_chain
from tracker.geometry.skeleton import HeightRange, Proportions

#: detector-like keypoint proportions (narrow shoulders), as on the shared real recording
TRUE_PROPS = Proportions(forearm_cm=26.0, upper_arm_cm=31.0, shoulder_width_cm=36.0)
HEIGHT_CM = 172.0
L_TRUE = HEIGHT_CM / 180.0


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def person(T: int, props: Proportions = TRUE_PROPS, L: float = L_TRUE, seed: int = 0) -> np.ndarray:
    """(T, 7, 3) skeleton with bones exactly L * props, ~3 m in front of a camera at the origin (RDF)."""
    rng = np.random.default_rng(seed)
    t = np.arange(T) / 30.0
    m = props.chain_m() * L
    fore, upper, width = m[0], m[1], m[2]

    def wave(c0, a, n):
        f = rng.uniform(0.2, 0.7, n)
        ph = rng.uniform(0, 2 * np.pi, n)
        return np.asarray(c0) + a * np.sin(2 * np.pi * f * t[:, None] + ph)

    N = wave([0.0, 0.1, 3.0], 0.05, 3)
    yaw = 0.3 * np.sin(2 * np.pi * 0.15 * t + rng.uniform(0, 6))
    half = 0.5 * width * np.stack([np.cos(yaw), np.zeros_like(yaw), -np.sin(yaw)], axis=-1)
    SR, SL = N - half, N + half
    ER = SR + upper * _unit(wave([-0.3, 0.8, -0.4], 0.4, 3))
    EL = SL + upper * _unit(wave([0.3, 0.8, -0.4], 0.4, 3))
    WR = ER + fore * _unit(wave([0.2, 0.2, -0.8], 0.5, 3))
    WL = EL + fore * _unit(wave([-0.2, 0.2, -0.8], 0.5, 3))
    return np.stack([WR, ER, SR, SL, EL, WL, N], axis=1)


def chain_inputs(joints: np.ndarray, ray_noise_rad: float, wrist_noise_m: float, seed: int) -> list:
    """Primary-view chain inputs per frame: noisy wrists, noisy rays to the 4 inner joints."""
    rng = np.random.default_rng(seed)
    out = []
    for sk in joints:
        d = _unit(sk[1:5]) + rng.normal(0, ray_noise_rad, (4, 3))
        out.append((sk[0] + rng.normal(0, wrist_noise_m, 3), sk[5] + rng.normal(0, wrist_noise_m, 3),
                    np.zeros((4, 3)), _unit(d)))
    return out


def _rel_err(est: Proportions, true: Proportions) -> np.ndarray:
    return np.array([est.forearm_cm / true.forearm_cm, est.upper_arm_cm / true.upper_arm_cm,
                     est.shoulder_width_cm / true.shoulder_width_cm]) - 1.0


def _convention(props: Proportions, reference: Proportions = Proportions()) -> tuple[Proportions, float]:
    """TRUE_PROPS at L_TRUE expressed in the estimate's scale convention (reference total)."""
    lengths = np.array([props.forearm_cm, props.upper_arm_cm, props.shoulder_width_cm]) * L_TRUE / 100
    total_ref = 2 * reference.forearm_cm + 2 * reference.upper_arm_cm + reference.shoulder_width_cm
    L = (2 * lengths[0] + 2 * lengths[1] + lengths[2]) * 100 / total_ref
    return Proportions(*(lengths * 100 / L)), L


def test_bone_lengths_shapes_and_values():
    sk = person(5)
    bl = bone_lengths(sk)
    assert bl["forearm"].shape == (5, 2) and bl["shoulder_width"].shape == (5, 1)
    assert np.allclose(bl["forearm"], TRUE_PROPS.forearm_cm / 100 * L_TRUE)
    assert np.allclose(bl["upper_arm"], TRUE_PROPS.upper_arm_cm / 100 * L_TRUE)
    assert np.allclose(bl["shoulder_width"], TRUE_PROPS.shoulder_width_cm / 100 * L_TRUE)
    with pytest.raises(InputError, match=r"\(T, 7, 3\)"):
        bone_lengths(sk[:, :6])


def test_points_mode_recovers_proportions_with_noise_and_gaps():
    sk = person(80, seed=1)
    rng = np.random.default_rng(2)
    noisy = sk + rng.normal(0, 0.01, sk.shape)
    noisy[rng.random((80, 7)) < 0.2] = np.nan            # joints not triangulated
    noisy[5:9, 1] += 0.3                                  # a few gross outliers
    rep = estimate_proportions_from_points(noisy, height_cm=HEIGHT_CM)
    assert rep.method == "points"
    assert np.all(np.abs(_rel_err(rep.proportions, TRUE_PROPS)) < 0.03), format_report(rep)
    assert rep.L == pytest.approx(L_TRUE)
    # without a height: the reference's total chain length is kept, same shape
    rep2 = estimate_proportions_from_points(noisy)
    exp, L_exp = _convention(TRUE_PROPS)
    assert np.all(np.abs(_rel_err(rep2.proportions, exp)) < 0.03)
    assert rep2.L == pytest.approx(L_exp, rel=0.03)
    assert rep2.spread["forearm"]["n"] > 80
    assert abs(rep2.spread["upper_arm"]["asymmetry"]) < 0.05
    assert 0.005 < rep2.spread["forearm"]["robust_std_m"] < 0.03
    assert rep2.defaults.shoulder_width_cm == 47.52
    text = format_report(rep2)
    assert "shoulder_width" in text and "default 47.52" in text
    ratio = rep2.proportions.shoulder_width_cm / 47.52
    assert f"x{ratio:.3f}" in text.splitlines()[-1]                  # the row's estimate over its default


def test_points_mode_rejects_too_few_samples():
    sk = person(10)
    sk[:, [1, 4]] = np.nan   # no elbow ever triangulated
    with pytest.raises(InputError, match="bone forearm: 0 measured samples"):
        estimate_proportions_from_points(sk)


@pytest.mark.parametrize("noise", [0.0, 0.001])
def test_chains_mode_recovers_proportions(noise):
    """Exact rays: within 2.5 % (0.1 to 2 % over seeds 3..8). Rays with 1 mrad noise (about
    0.6 px at f = 600 px, 3 mm at 3 m) and 3 mm wrist noise: within 7 %; over seeds 3..8 the
    forearm comes out 1.4 to 7 % short and the upper arm 1 to 3.5 % long (a bias of this
    search under noise, along its weakly determined direction: see the report)."""
    sk = person(90, seed=3)
    inputs = chain_inputs(sk, ray_noise_rad=noise, wrist_noise_m=3 * noise, seed=4)
    rep = estimate_proportions_from_chains(solve_chain, inputs, Proportions(), HeightRange(),
                                           max_frames=60, L_rel_std=0.004 + 4 * noise)
    exp, L_exp = _convention(TRUE_PROPS)
    err = _rel_err(rep.proportions, exp)
    tol = 0.025 if noise == 0 else 0.07
    assert np.all(np.abs(err) < tol), (format_report(rep), err)
    assert rep.L == pytest.approx(L_exp, rel=tol)
    assert rep.spread["objective"] < rep.spread["objective_defaults"]
    assert rep.spread["inlier_fraction"] > (0.9 if noise == 0 else 0.5)
    # the default proportions do not fit this person
    assert np.any(np.abs(_rel_err(Proportions(), exp)) > 0.1)


def test_chains_mode_needs_frames():
    sk = person(6)
    inputs = chain_inputs(sk, 0.0, 0.0, 0)
    inputs = [(a, b, o, np.full_like(d, np.nan)) for a, b, o, d in inputs]
    with pytest.raises(InputError, match="at least 5 frames"):
        estimate_proportions_from_chains(solve_chain, inputs)


def _agreement_reference(Lc, L_grid, rel_std, cap):
    """The frame-by-frame loop ``proportions._agreement`` vectorises (a slow reference)."""
    lg = np.log(L_grid)
    per = np.full((lg.size, Lc.shape[0]), cap)
    for f, row in enumerate(Lc):
        v = np.sort(np.log(row[np.isfinite(row) & (row > 0)]))
        if v.size == 0:
            continue
        i = np.searchsorted(v, lg)
        lo = np.abs(lg - v[np.clip(i - 1, 0, v.size - 1)])
        hi = np.abs(v[np.clip(i, 0, v.size - 1)] - lg)
        per[:, f] = np.minimum((np.minimum(lo, hi) / rel_std) ** 2, cap)
    tot = per.sum(axis=1)
    g = int(np.argmin(tot))
    return float(tot[g]), float(L_grid[g]), per[g]


@settings(max_examples=200)
@given(st.integers(1, 40), st.integers(1, 24), st.floats(0.0, 0.7), st.floats(0.002, 0.05), st.integers(0, 2**32 - 1))
def test_agreement_matches_the_frame_loop(F, K, missing, rel_std, seed):
    from tracker.choose.proportions import _agreement

    rng = np.random.default_rng(seed)
    Lc = rng.uniform(0.5, 1.5, (F, K))
    Lc[rng.random((F, K)) < missing] = np.nan
    Lc[rng.random((F, K)) < 0.05] = -1.0            # non-positive L: not a closure
    Lc[rng.random(F) < 0.1] = np.nan                # frames without any L
    grid = np.exp(np.arange(np.log(0.6), np.log(1.4), rel_std / 4.0))
    want = _agreement_reference(Lc, grid, rel_std, 9.0)
    got = _agreement(Lc, grid, rel_std, 9.0)
    assert got[0] == pytest.approx(want[0], abs=1e-9)
    assert got[1] == want[1]
    assert np.allclose(got[2], want[2], atol=1e-12)


def _agreement_numpy(Lc, L_grid, rel_std, cap):
    """The vectorised numpy version of ``proportions._agreement`` (before its numba kernel): each
    frame's sorted log L shifted into a band of its own, one ``searchsorted`` for every frame."""
    lg = np.log(L_grid)
    F, K = Lc.shape
    G = lg.size
    ok = np.isfinite(Lc) & (Lc > 0)
    n_ok = ok.sum(axis=1)
    v = np.where(ok, np.log(np.where(ok, Lc, 1.0)), np.inf)
    v.sort(axis=1)
    K = max(int(n_ok.max()), 1)
    v = v[:, :K]
    span = float(max(np.max(np.abs(v[np.isfinite(v)]), initial=0.0), np.max(np.abs(lg))))
    band = 4.0 * span + 1.0
    off = band * np.arange(F)[:, None]
    last = np.take_along_axis(v, np.maximum(n_ok - 1, 0)[:, None], axis=1)
    v = np.where(np.arange(K)[None, :] < n_ok[:, None], v, np.where(n_ok[:, None] > 0, last, span + band / 2))
    flat = (v + off).ravel()
    q = (lg[None, :] + off).ravel()
    i = np.searchsorted(flat, q).reshape(F, G)
    row0 = (np.arange(F) * K)[:, None]
    lo = np.clip(i - 1, row0, row0 + K - 1)
    hi = np.clip(i, row0, row0 + K - 1)
    d = np.minimum(np.abs(lg[None, :] - v.ravel()[lo]), np.abs(v.ravel()[hi] - lg[None, :]))
    per = np.minimum((d / rel_std) ** 2, cap)
    per[n_ok == 0] = cap
    tot = per.sum(axis=0)
    g = int(np.argmin(tot))
    return float(tot[g]), float(L_grid[g]), per[:, g].copy()


@settings(max_examples=200)
@given(st.integers(1, 60), st.integers(1, 80), st.floats(0.0, 0.9), st.floats(0.002, 0.05), st.integers(0, 2**32 - 1),
       st.booleans())
def test_agreement_kernel_is_the_numpy_version_to_the_bit(F, K, missing, rel_std, seed, on_grid):
    """The numba kernel gives numpy's costs bit for bit, also with L values on grid points, duplicated
    values and frames without any L (the search's pruning and the reports rely on the same sums)."""
    from tracker.choose.proportions import _agreement

    rng = np.random.default_rng(seed)
    grid = np.exp(np.arange(np.log(0.6), np.log(1.4), rel_std / 4.0))
    Lc = rng.uniform(0.5, 1.5, (F, K))
    if on_grid:                                      # exact ties between neighbours
        Lc[:, ::2] = rng.choice(grid, (F, (K + 1) // 2))
        Lc[:, 1::3] = Lc[:, :1]
    Lc[rng.random((F, K)) < missing] = np.nan
    Lc[rng.random((F, K)) < 0.05] = -1.0
    Lc[rng.random(F) < 0.1] = np.nan
    want = _agreement_numpy(Lc, grid, rel_std, 9.0)
    got = _agreement(Lc, grid, rel_std, 9.0)
    assert np.float64(got[0]).tobytes() == np.float64(want[0]).tobytes()
    assert got[1] == want[1]
    assert got[2].tobytes() == want[2].tobytes()


@pytest.mark.parametrize("seed, noise", [(3, 0.0), (5, 0.002)])
def test_staged_search_equals_the_exhaustive_one(monkeypatch, seed, noise):
    """The search that drops a ratio pair on its first frames' cost (a lower bound) ends where the
    exhaustive search (every pair solved on every frame) does, bit for bit, with and without the
    prior, on far fewer solved frames."""
    from tracker.choose import proportions as P
    from tracker.choose.proportion_prior import ProportionPrior

    sk = person(90, seed=seed)
    inputs = chain_inputs(sk, ray_noise_rad=noise, wrist_noise_m=3 * noise, seed=seed + 1)
    solved = []

    def counting_solve(*a, **k):
        solved.append(len(a[0]))
        return solve_chain(*a, **k)

    for prior in (None, ProportionPrior()):
        reps = {}
        for stages in ((1.0,), P.SEARCH_STAGES):
            monkeypatch.setattr(P, "SEARCH_STAGES", stages)
            solved.clear()
            reps[stages] = (estimate_proportions_from_chains(counting_solve, inputs, Proportions(), HeightRange(),
                                                             max_frames=60, L_rel_std=0.004 + 4 * noise,
                                                             prior=prior), sum(solved))
        (full, n_full), (staged, n_staged) = reps[(1.0,)], reps[P.SEARCH_STAGES]
        assert staged.proportions == full.proportions
        assert staged.L == full.L
        assert staged.spread["objective"] == full.spread["objective"]
        assert staged.identified == full.identified
        assert staged.spread["evaluations"] < full.spread["evaluations"]
        assert n_staged < 0.6 * n_full, (n_staged, n_full)


def test_the_search_through_a_forked_worker_gives_the_same_calibration():
    """The ratio search's solves through ``map_of`` (``run.fork_map.forked_map`` in the offline pass,
    stage blocks fetched ahead): the same report as the plain loop, bit for bit, with and without
    the prior, and the worker computed blocks of every stage."""
    from contextlib import contextmanager

    from tracker.run.fork_map import forked_map

    sk = person(60, seed=3)
    inputs = chain_inputs(sk, ray_noise_rad=0.004, wrist_noise_m=0.012, seed=4)
    stages = []

    @contextmanager
    def map_of(fn):
        with forked_map(fn) as m:
            def counted(items):
                stages.extend(t[1] for t in items[len(items) // 2:])   # the child's half
                return m(items)
            yield counted

    from tracker.choose.proportion_prior import ProportionPrior

    for prior in (None, ProportionPrior()):
        kw = dict(max_frames=60, L_rel_std=0.02, prior=prior)
        plain = estimate_proportions_from_chains(solve_chain, inputs, Proportions(), HeightRange(), **kw)
        stages.clear()
        par = estimate_proportions_from_chains(solve_chain, inputs, Proportions(), HeightRange(), map_of=map_of, **kw)
        assert par.proportions == plain.proportions and par.L == plain.L
        assert par.spread == plain.spread
        assert {k: v for k, v in vars(par).items() if k not in ("spread",)} == \
            {k: v for k, v in vars(plain).items() if k not in ("spread",)}
        assert stages.count(0) >= 25 * 25 // 2 and set(stages) == {0, 1, 2, 3}, sorted(set(stages))
