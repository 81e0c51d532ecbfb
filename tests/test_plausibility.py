"""Tests of tracker.geometry.plausibility: each limit, the paper's case, the real recording's reference."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from oracles import cross, pose_angles_numpy

from tracker.errors import ConfigError, InputError
from tracker.geometry.camera import Camera
from tracker.geometry.chain_solver import solve_chain
from tracker.geometry.plausibility import JointLimits, check_pose, pose_angles
from tracker.geometry.skeleton import JOINT_NAMES, Proportions

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "pose2sim-balancing"
FWD = np.array([0.0, 0.0, 1.0])  # camera looks along +z (OpenCV frame as world), y down


def _neutral_pose() -> np.ndarray:
    """Facing a camera on -z looking +z (world = camera frame: x right, y down): arms hanging,
    elbows slightly flexed forward (towards the camera, -z)."""
    rs = np.array([-0.2, 0.0, 3.0])
    ls = np.array([0.2, 0.0, 3.0])
    re = rs + [0.0, 0.3, 0.0]
    le = ls + [0.0, 0.3, 0.0]
    rw = re + 0.25 * np.array([0.0, np.cos(0.5), -np.sin(0.5)])
    lw = le + 0.25 * np.array([0.0, np.cos(0.5), -np.sin(0.5)])
    return np.array([rw, re, rs, ls, le, lw, (rs + ls) / 2])[None]


def test_neutral_pose_plausible_and_angles():
    J = _neutral_pose()
    ok, why = check_pose(J, JointLimits(), FWD)
    assert ok.tolist() == [True] and why == [()]
    a = pose_angles(J, FWD)
    np.testing.assert_allclose(a["elbow_flexion"], [[np.degrees(0.5)] * 2], atol=1e-9)
    np.testing.assert_allclose(a["upper_arm"], [[90.0, 90.0]], atol=1e-9)
    np.testing.assert_allclose(a["elbow_backbend"], [[0.0, 0.0]], atol=1e-9)
    assert a["shoulder_tilt"][0] == pytest.approx(0.0, abs=1e-9)


def test_each_limit_rejects_with_a_reason():
    base = _neutral_pose()[0]
    poses, expect = [], []
    # forearm bent backwards (away from the camera, +z) by 40 deg
    p = base.copy()
    p[0] = p[1] + 0.25 * np.array([0.0, np.cos(0.7), np.sin(0.7)])
    poses.append(p), expect.append("right elbow bends backwards by 40.1 deg > 30 deg")
    # forearm folded onto the upper arm: flexion 170 deg (forwards, not backwards)
    p = base.copy()
    ang = np.radians(170)
    p[5] = p[4] + 0.25 * np.array([0.0, np.cos(ang), -np.sin(ang)])
    poses.append(p), expect.append("left elbow flexion 170.0 deg > 160 deg")
    # right upper arm pointing through the other shoulder
    p = base.copy()
    p[1] = p[2] + [0.3, 0.0, 0.0]
    p[0] = p[1] + [0.0, 0.25, 0.0]
    poses.append(p), expect.append("right upper arm 180.0 deg from the outward shoulder line > 150 deg")
    # shoulders turned 75 deg in depth
    p = base.copy()
    c = p[6]
    t = np.radians(75)
    Ry = np.array([[np.cos(t), 0, np.sin(t)], [0, 1, 0], [-np.sin(t), 0, np.cos(t)]])
    p = (p - c) @ Ry.T + c
    poses.append(p), expect.append("shoulder line tilted 75.0 deg in depth > 60 deg")
    ok, why = check_pose(np.array(poses), JointLimits(), FWD)
    assert ok.tolist() == [False] * 4
    for w, e in zip(why, expect):
        assert e in w, (w, e)


def test_residual_test_and_nan_joints_skip():
    J = np.repeat(_neutral_pose(), 3, axis=0)
    J[2, 0] = np.nan  # right wrist unknown: its elbow tests are skipped
    J[2, 1] += [0.0, 0.0, 0.0]
    ok, why = check_pose(J, JointLimits(), FWD, residual=[0.0, 0.05, np.nan], residual_tol_m=0.01)
    assert ok.tolist() == [True, False, False]
    assert why[1] == ("closing residual 0.05 m > 0.01 m",)
    assert why[2] == ("closing residual nan m > 0.01 m",)
    a = pose_angles(J, FWD)
    assert np.isnan(a["elbow_flexion"][2, 0]) and np.isfinite(a["elbow_flexion"][2, 1])
    ok2, _ = check_pose(J[2:], JointLimits(), FWD)
    assert ok2.tolist() == [True]


def test_limits_from_mapping():
    lim = JointLimits.from_mapping({"elbow_flexion_max_deg": 150, "shoulder_tilt_max_deg": 45.5})
    assert lim.elbow_flexion_max_deg == 150.0 and lim.shoulder_tilt_max_deg == 45.5
    with pytest.raises(ConfigError) as exc:
        JointLimits.from_mapping({"elbow_max": 1.0}, path="x.toml")
    assert str(exc.value).startswith("x.toml: limits.elbow_max: unknown key")
    with pytest.raises(ConfigError, match=r"x.toml: limits.upper_arm_max_deg: must lie in \[0, 180\]"):
        JointLimits.from_mapping({"upper_arm_max_deg": 200}, path="x.toml")
    with pytest.raises(ConfigError, match="limits.elbow_flexion_min_deg"):
        JointLimits.from_mapping({"elbow_flexion_min_deg": 170.0})
    with pytest.raises(ConfigError, match="finite number"):
        JointLimits.from_mapping({"upper_arm_max_deg": "wide"})
    with pytest.raises(InputError, match="joints"):
        check_pose(np.zeros((2, 6, 3)), lim, FWD)


@settings(max_examples=25, deadline=None)
@given(st.floats(-3.0, 3.0), st.floats(0.3, 3.0), st.floats(-0.5, 0.5))
def test_invariant_under_translation_and_scale(shift, scale, yaw):
    """Angles depend on directions only; a rigid turn of subject and camera together changes nothing."""
    J = _neutral_pose()
    a0 = pose_angles(J, FWD)
    Ry = np.array([[np.cos(yaw), 0, np.sin(yaw)], [0, 1, 0], [-np.sin(yaw), 0, np.cos(yaw)]])
    J2 = (J * scale + shift) @ Ry.T
    a1 = pose_angles(J2, Ry @ FWD)
    for k in a0:
        np.testing.assert_allclose(a1[k], a0[k], atol=1e-7)


def test_paper_table1_exactly_one_plausible():
    cam = Camera.from_paper(658.0, 192.0, 144.0)
    px = np.array([[203.2393, 151.0104], [214.1267, 144.3912], [260.5413, 144.3912], [282.2992, 160.6717]])
    A = np.array([0.0, -20.0, 600.0]) / 100
    B = np.array([103.2781, -30.4861, 696.7372]) / 100
    o, d = cam.rays(px)
    r = solve_chain(A, B, o, d, Proportions().chain_m(), (150 / 180, 200 / 180))
    cands, res, labels = [], [], []
    for b, lab in enumerate(r.branches):
        for j in range(r.n_roots[b]):
            J = np.full((7, 3), np.nan)
            J[0], J[5], J[1:5] = A, B, r.joints[b, j]
            J[6] = (J[2] + J[3]) / 2
            cands.append(J), res.append(r.residual[b, j]), labels.append(lab)
    ok, why = check_pose(np.array(cands), JointLimits(), cam.forward, residual=res)
    assert int(ok.sum()) == 1 and labels[int(np.argmax(ok))] == "++++"
    # the 15 other branches' closest approaches all fail the residual test
    others = [b for b in range(16) if r.n_roots[b] == 0]
    assert len(others) == 15
    assert np.all(r.best_residual[others] > 0.01)


def _read_trc(path: Path) -> tuple[list[str], np.ndarray]:
    lines = path.read_text().splitlines()
    names = [n for n in lines[3].split("\t")[2:] if n]
    rows = [ln.split("\t") for ln in lines[5:] if ln.strip()]
    xyz = np.array([[float(v) for v in r[2:2 + 3 * len(names)]] for r in rows]).reshape(len(rows), len(names), 3)
    return names, xyz


def test_real_recording_reference_poses_pass():
    if not DATA.is_dir():
        pytest.skip(f"../shared/data/pose2sim-balancing not found: {DATA}")
    from tracker.io.calibration import load_toml_calibration

    names, xyz = _read_trc(DATA / "reference" / "triangulated-4cam.trc")
    world = np.stack([xyz[..., 2], xyz[..., 0], xyz[..., 1]], axis=-1)  # TRC is Y-up: world = (Z, X, Y)
    J = np.stack([world[:, names.index(n)] for n in JOINT_NAMES], axis=1)
    assert J.shape == (100, 7, 3)
    cams = load_toml_calibration(DATA / "calibration.toml")
    s = J[:, 3] - J[:, 2]
    front = np.cross(s, [0.0, 0.0, 1.0])  # world Z up
    front /= np.linalg.norm(front, axis=1, keepdims=True)
    facing = max(cams.values(), key=lambda c: float(np.mean(front @ -c.forward)))
    assert facing.name == "cam_02"
    ok, why = check_pose(J, JointLimits(), facing.forward)
    assert ok.all(), [w for w in why if w][:3]
    # a camera behind the subject: pass its reversed axis (the chest faces away from it)
    behind = cams["cam_04"]
    ok_b, _ = check_pose(J, JointLimits(), -behind.forward)
    assert ok_b.all()


_coord = st.one_of(st.floats(-1e6, 1e6, width=64), st.just(float("nan")))


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(_coord, _coord, _coord, _coord, _coord, _coord), min_size=1, max_size=9))
def test_oracle_cross_is_numpys_bit_for_bit(rows):
    """The oracle's cross product (tests/oracles.py) is np.cross's bits: the kernel's reference is numpy's."""
    ab = np.array(rows, dtype=np.float64)
    a, b = ab[:, :3], ab[:, 3:]
    assert cross(a, b).tobytes() == np.cross(a, b).tobytes()
    assert cross(a[0], b[0]).tobytes() == np.cross(a[0], b[0]).tobytes()


def _reasons_one_by_one(joints, limits, fwd, residual, tol):
    """The per-candidate reading of the limits (what check_pose computes at once)."""
    ang = pose_angles(joints, fwd, overhead_skip_deg=limits.overhead_skip_deg)
    out = []
    for k in range(len(joints)):
        why = []
        if not abs(residual[k]) <= tol:
            why.append(f"closing residual {abs(residual[k]):.3g} m > {tol:.3g} m")
        for col, side in enumerate(("right", "left")):
            flex = ang["elbow_flexion"][k, col]
            if flex > limits.elbow_flexion_max_deg:
                why.append(f"{side} elbow flexion {flex:.1f} deg > {limits.elbow_flexion_max_deg:g} deg")
            if flex < limits.elbow_flexion_min_deg:
                why.append(f"{side} elbow flexion {flex:.1f} deg < {limits.elbow_flexion_min_deg:g} deg")
            back = ang["elbow_backbend"][k, col]
            if back > limits.elbow_backbend_max_deg:
                why.append(f"{side} elbow bends backwards by {back:.1f} deg > {limits.elbow_backbend_max_deg:g} deg")
            arm = ang["upper_arm"][k, col]
            if arm > limits.upper_arm_max_deg:
                why.append(f"{side} upper arm {arm:.1f} deg from the outward shoulder line > "
                           f"{limits.upper_arm_max_deg:g} deg")
        tilt = ang["shoulder_tilt"][k]
        if tilt > limits.shoulder_tilt_max_deg:
            why.append(f"shoulder line tilted {tilt:.1f} deg in depth > {limits.shoulder_tilt_max_deg:g} deg")
        out.append(tuple(why))
    return out


def test_check_pose_reasons_match_the_per_candidate_reading():
    rng = np.random.default_rng(5)
    base = _neutral_pose()[0]
    joints = base[None] + rng.normal(scale=0.15, size=(200, 7, 3))
    joints[::17, 1] = np.nan                       # unknown joints skip their tests
    residual = np.abs(rng.normal(scale=0.02, size=200))
    residual[::23] = np.nan                        # a NaN residual fails
    limits = JointLimits()
    ok, why = check_pose(joints, limits, FWD, residual=residual, residual_tol_m=0.02)
    expect = _reasons_one_by_one(joints, limits, FWD, residual, 0.02)
    assert why == expect
    assert ok.tolist() == [not r for r in expect]
    assert 20 < int(ok.sum()) < 180                # both kinds present
    ok0, why0 = check_pose(joints[:0], limits, FWD, residual=residual[:0])
    assert ok0.shape == (0,) and why0 == []


@settings(max_examples=150, deadline=None)
@given(st.integers(1, 40), st.integers(0, 2**32 - 1), st.floats(0.0, 0.3))
def test_pose_angles_matches_the_numpy_oracle_bit_for_bit(K, seed, nan_share):
    """pose_angles (its numba pass) gives the plain-numpy oracle's bits, NaN joints, overhead arms,
    straight arms and coincident joints included (the kernel keeps numpy's order of operations)."""
    rng = np.random.default_rng(seed)
    J = np.tile(_neutral_pose(), (K, 1, 1)) + rng.normal(scale=0.2, size=(K, 7, 3))
    J[rng.random((K, 7)) < nan_share] = np.nan
    if K > 2:
        J[0, 1] = J[0, 2] + [0.0, -0.3, 0.0]            # right upper arm straight up (overhead)
        J[1, 0] = J[1, 1] + (J[1, 1] - J[1, 2])          # straight right arm
        J[2, 4] = J[2, 3]                                # zero-length left upper arm
    fwd = rng.normal(size=3)
    got = pose_angles(J, fwd)
    want = pose_angles_numpy(J, fwd / np.linalg.norm(fwd))
    assert set(got) == set(want)
    for key in want:
        assert got[key].shape == want[key].shape
        assert np.array_equal(got[key], want[key], equal_nan=True), key
