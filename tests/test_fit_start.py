"""The sequence fit starts off its chosen track's local outliers (issue 26: a last stage that made a
narrow rig's track worse than the choice it was given)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tracker.choose.smoothing import local_outliers
from tracker.io.config import load_config
from tracker.run import offline
from tracker.run.pipeline import run
from tracker.run.summary import arm_errors_mm, load_reference
from tracker.synthetic.semireal import VirtualRig, load_source, make_semireal, write_semireal

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT / ".." / "shared" / "data" / "pose2sim-balancing"


def _track(T: int = 120, seed: int = 0) -> np.ndarray:
    """A smooth (T, 7, 3) track, metres, with 5 mm of noise."""
    rng = np.random.default_rng(seed)
    t = np.arange(T)[:, None, None] / 60.0
    base = np.array([0.1 * j for j in range(7)])[None, :, None] + np.zeros((1, 7, 3))
    return base + 0.2 * np.sin(2.0 * t + np.arange(3)[None, None, :]) + rng.normal(0.0, 0.005, (T, 7, 3))


def test_local_outliers_finds_the_planted_ones_and_nothing_else():
    J = _track()
    valid = np.ones(len(J), bool)
    planted = [(10, 1), (11, 1), (60, 4), (100, 6)]
    for t, j in planted:
        J[t, j, 2] += 2.0                         # two metres off in depth
    out = local_outliers(J, valid)
    assert out.shape == (len(J), 7)
    assert sorted(zip(*np.nonzero(out))) == planted


def test_local_outliers_leave_noise_missing_and_invalid_frames_alone():
    J = _track(seed=3)
    valid = np.ones(len(J), bool)
    valid[40:50] = False
    J[45, 2] += 5.0                                # an invalid frame is not judged
    J[70:75, 3] = np.nan                           # a missing joint is not an outlier
    out = local_outliers(J, valid)
    assert not out.any()
    assert not local_outliers(J[:8], valid[:8]).any()      # too few frames to judge


@pytest.fixture(scope="module")
def narrow_rig(tmp_path_factory):
    """The issue's narrow rig: 6.8 cm at 1.78 m, rho 0.58, f 1000 px, from cam_01's side, seed 3."""
    if not SHARED.is_dir():
        pytest.skip(f"../shared/data/pose2sim-balancing not found ({SHARED}): the semi-real rig is built from it")
    rig = VirtualRig("cam_01", baseline_m=0.068, distance_m=1.78, rho=0.58, focal_px=1000.0)
    rec = make_semireal(load_source(ROOT / "configs" / "pose2sim-balancing.toml"), rig, seed=3)
    return write_semireal(rec, tmp_path_factory.mktemp("rig") / "rig")


def _final_over_choice(cfg) -> float:
    res = run(cfg, sink=None, offline=True, images=False)
    ref = load_reference(cfg, len(res.frames))
    return float(np.nanmedian(arm_errors_mm(res.final, ref)) / np.nanmedian(arm_errors_mm(res.offline, ref)))


def test_the_last_stage_does_not_undo_the_choice_on_a_narrow_rig(narrow_rig, monkeypatch):
    """All-views on the issue's rig: the final track within 5 % of the offline choice it was given (the
    issue's target; 0.37 x measured), where the fit started at the choice's outliers made it 1.56 x."""
    cfg = load_config(narrow_rig, ["measurements.joints=all-views"])
    assert _final_over_choice(cfg) <= 1.05
    # the planted fault: the fit started at every chosen joint, outliers included (the code before)
    monkeypatch.setattr(offline, "local_outliers", lambda j, v: np.zeros(j.shape[:2], bool))
    assert _final_over_choice(cfg) > 1.3


def _local_median_loop(J, valid, half_window):
    """The oracle: frame by frame, joint by joint, the median over the window's valid frames."""
    T = len(J)
    med = np.full_like(J, np.nan)
    for t in range(T):
        a, b = max(0, t - half_window), min(T, t + half_window + 1)
        seg = J[a:b][valid[a:b]]
        ok = np.isfinite(seg).all(axis=2)
        for j in np.flatnonzero(ok.any(axis=0)):
            med[t, j] = np.median(seg[ok[:, j], j], axis=0)
    return med


@pytest.mark.parametrize("seed", range(6))
def test_the_windowed_median_is_the_frame_by_frame_one(seed):
    """The blocked sliding-window median behind local_outliers equals the plain loop to the bit, with
    missing joints, partly missing coordinates and invalid frames (blocks of 4096 crossed once)."""
    from tracker.choose.smoothing import _local_median

    rng = np.random.default_rng(seed)
    T = 5000 if seed == 0 else int(rng.integers(1, 300))
    J = rng.normal(0.0, 1.0, (T, 7, 3))
    J[rng.random((T, 7)) < 0.1] = np.nan
    J[rng.random((T, 7, 3)) < 0.02] = np.nan
    valid = rng.random(T) > 0.1
    hw = int(rng.integers(1, 10))
    np.testing.assert_array_equal(_local_median(J, valid, hw), _local_median_loop(J, valid, hw))
