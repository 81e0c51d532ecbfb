"""Semi-real recordings (tracker.synthetic.semireal, `tracker semireal`): real errors on virtual rigs."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from tracker.cli import main
from tracker.errors import InputError
from tracker.io.calibration import load_toml_calibration
from tracker.io.config import load_config
from tracker.io.keypoints import OpenPoseSequence
from tracker.run.summary import load_reference
from tracker.synthetic.semireal import (
    VirtualRig,
    load_source,
    make_semireal,
    metric_offsets,
    mixed_offsets,
    write_semireal,
)

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT / ".." / "shared" / "data" / "pose2sim-balancing"
CONFIG = ROOT / "configs" / "pose2sim-balancing.toml"
ARM = list(range(6))


def _pearson(x: np.ndarray, y: np.ndarray) -> float:
    ok = np.isfinite(x) & np.isfinite(y)
    a, b = x[ok] - x[ok].mean(), y[ok] - y[ok].mean()
    return float(np.sum(a * b) / np.sqrt(np.sum(a * a) * np.sum(b * b)))


# --------------------------------------------------------------------------- no data needed

def test_mixed_offsets_exact_correlation_shared_bias_same_spread():
    rng = np.random.default_rng(3)
    T = 200
    t = np.arange(T)[:, None, None]
    bias = np.array([[[0.02, -0.01], [0.0, 0.03], [-0.04, 0.01]]])
    slow = 0.01 * np.sin(2 * np.pi * t / 37.0 + np.arange(6).reshape(1, 3, 2))
    d = bias + slow + 0.005 * rng.standard_normal((T, 3, 2))
    d[[5, 17, 90], 1, :] = np.nan  # missing frames of one joint
    for rho in (0.5, 0.7, 0.85):
        e = mixed_offsets(d, rho, 40)
        assert e.shape == d.shape
        assert np.array_equal(np.isnan(e), np.isnan(d))  # missing stays missing, nothing else goes missing
        for k in range(3):
            for a in range(2):
                x, y = d[:, k, a], e[:, k, a]
                assert abs(_pearson(x, y) - rho) < 0.01
                assert np.nanmean(y) == pytest.approx(np.nanmean(x), abs=2e-4)  # the bias is shared
                assert np.nanstd(y) == pytest.approx(np.nanstd(x), rel=0.03)  # same spread

    # the whole error mixed: the bias grows by rho + sqrt(1 - rho^2) in the second view
    e = mixed_offsets(d, 0.7, 40, shared_bias=False)
    assert np.array_equal(np.isnan(e), np.isnan(d))
    ratio = np.nanmean(e, axis=0) / np.nanmean(d, axis=0)
    big = np.abs(bias[0]) > 0.005
    assert np.allclose(ratio[big], 0.7 + np.sqrt(1 - 0.49), rtol=0.05)

def test_virtual_rig_checks_its_fields():
    with pytest.raises(InputError, match="VirtualRig.rho"):
        VirtualRig("cam_01", rho=1.0)
    with pytest.raises(InputError, match="VirtualRig.baseline_m"):
        VirtualRig("cam_01", baseline_m=0.0)
    with pytest.raises(InputError, match="VirtualRig.wide_with"):
        VirtualRig("cam_01", wide_with="cam_01")
    with pytest.raises(InputError, match="VirtualRig.image_wh"):
        VirtualRig("cam_01", image_wh=(1280,))
    assert VirtualRig("cam_01", baseline_m=0.08, distance_m=2.0, rho=0.6).label == "cam_01-b8cm-d2.0m-rho0.60"
    assert VirtualRig("cam_01", wide_with="cam_04", distance_m=3.0).view_names() == ("from_cam_01", "from_cam_04")


# --------------------------------------------------------------------------- on the shared recording

@pytest.fixture(scope="module")
def source():
    if not SHARED.is_dir():
        pytest.skip(f"../shared/data/pose2sim-balancing not found ({SHARED}): semi-real rigs are built from it")
    return load_source(CONFIG)


def test_source_from_config_and_folder_agree(source):
    folder = load_source(SHARED)
    assert [c.name for c in folder.cameras] == [c.name for c in source.cameras] == ["cam_01", "cam_02", "cam_03",
                                                                                  "cam_04"]
    assert folder.fps == source.fps == 60.0
    assert source.uv_px.shape == (4, 100, 9, 2) and source.points.shape == (100, 9, 3)
    assert np.array_equal(folder.uv_px, source.uv_px, equal_nan=True)
    assert np.array_equal(folder.points, source.points, equal_nan=True)
    # the eyes are not in the reference: triangulated from the real views; the arms and the nose are the reference's
    assert source.triangulated.tolist() == [False] * 6 + [True, True, False]
    assert np.isfinite(source.points[:, 6:8, 0]).sum() >= 190


def test_rig_geometry(source):
    m = np.nanmean(source.points.reshape(-1, 3), axis=0)
    rig = VirtualRig("cam_02", baseline_m=0.12, distance_m=1.8, rho=0.6)
    rec = make_semireal(source, rig)
    left, right = rec.cameras
    assert np.linalg.norm(right.center - left.center) == pytest.approx(0.12, abs=1e-12)
    assert np.allclose(left.R, right.R)  # parallel axes
    centre = 0.5 * (left.center + right.center)
    assert np.linalg.norm(centre - m) == pytest.approx(1.8, abs=1e-12)
    real = source.camera("cam_02").center
    u = (real - m) / np.linalg.norm(real - m)
    assert np.allclose((centre - m) / 1.8, u, atol=1e-12)  # on the line towards the real camera
    assert np.allclose(left.forward, -u, atol=1e-12)  # looking at the person
    assert abs(left.R[0, 2]) < 1e-12  # level: image rows horizontal
    assert np.allclose(0.5 * (left.project(m) + right.project(m)), [(1280 - 1) / 2, (720 - 1) / 2])
    assert left.K[0, 0] == pytest.approx(source.camera("cam_02").K[0, 0] * 1280 / 1920)
    assert rec.real == ("cam_02", "cam_02")
    wide = make_semireal(source, VirtualRig("cam_01", wide_with="cam_04", distance_m=3.0))
    assert wide.real == ("cam_01", "cam_04") and wide.shift == 0
    for cam, name in zip(wide.cameras, ("cam_01", "cam_04")):
        r = source.camera(name).center
        assert np.allclose(cam.center, m + 3.0 * (r - m) / np.linalg.norm(r - m), atol=1e-12)


def test_zero_error_reprojects_the_reference_exactly(source, tmp_path):
    rig = VirtualRig("cam_01", baseline_m=0.1, distance_m=2.0, rho=0.7)
    rec = make_semireal(source, rig, error_scale=0.0)
    for v, cam in enumerate(rec.cameras):
        err = np.linalg.norm(rec.uv_px[v] - cam.project(source.points), axis=-1)
        assert np.nanmax(err) < 1e-6
        assert np.isfinite(err[:, ARM]).mean() > 0.95
    # the same through the files: JSON keypoints, calibration and reference as the tracker reads them
    cfg_path = write_semireal(rec, tmp_path / "rig")
    cfg = load_config(cfg_path)
    cams = load_toml_calibration(cfg.cameras.calibration)
    ref = load_reference(cfg, 100)
    assert np.nanmax(np.abs(ref[:, :6] - source.points[:, :6])) < 1e-9
    worst = 0.0
    for cam in rec.cameras:
        seq = OpenPoseSequence(cfg.keypoints.paths[cam.name], "BODY_25B", cfg.keypoints.min_confidence)
        uv = np.array([seq.read(t)[0] for t in range(len(seq))])
        err = np.linalg.norm(uv[:, ARM] - cams[cam.name].project(ref[:, :6]), axis=-1)
        worst = max(worst, float(np.nanmax(err)))
    assert worst < 1e-6


def test_offsets_have_the_real_residuals_size(source):
    for side, rho in (("cam_01", 0.5), ("cam_03", 0.85), ("cam_04", 0.7)):
        rec = make_semireal(source, VirtualRig(side, baseline_m=0.12, distance_m=3.0, rho=rho), seed=3)
        real = source.camera(side)
        rv = [c.name for c in source.cameras].index(side)
        r_px = np.linalg.norm(source.uv_px[rv] - real.project(source.points), axis=-1)[:, ARM]
        # the offset's size is |r| Z / f at the joint's depth
        d = np.linalg.norm(metric_offsets(source, side), axis=-1)[:, ARM]
        rz_f = r_px * real.depth(source.points[:, ARM]) / real.K[0, 0]
        ok = np.isfinite(d) & (r_px > 2.0)
        assert np.median(np.abs(d[ok] / rz_f[ok] - 1.0)) < 0.02
        back = [np.linalg.norm(real.project(source.points + rec.offsets[v]) - real.project(source.points), axis=-1)
                [:, ARM] for v in range(2)]
        both = np.isfinite(back[0]) & np.isfinite(back[1])
        assert both.mean() > 0.6
        assert np.max(np.abs(back[0][both] - r_px[both])) < 1e-6  # view 0: the real error itself
        rms = lambda a: float(np.sqrt(np.mean(a ** 2)))  # noqa: E731
        assert rms(back[1][both]) == pytest.approx(rms(r_px[both]), rel=0.05)  # view 1: mixed, same size


@pytest.mark.parametrize("rho", [0.5, 0.85])
def test_two_views_error_correlation_is_rho(source, rho):
    rec = make_semireal(source, VirtualRig("cam_02", baseline_m=0.1, distance_m=2.5, rho=rho), seed=1)
    res = np.stack([rec.uv_px[v] - c.project(source.points) for v, c in enumerate(rec.cameras)])
    corr = [_pearson(res[0, :, k, a], res[1, :, k, a]) for k in ARM for a in range(2)]
    assert abs(float(np.median(corr)) - rho) < 0.1
    # the metric errors themselves: rho per joint and axis
    real = source.camera("cam_02")
    off = np.stack([(rec.offsets[v] @ real.R.T)[..., :2] for v in range(2)])
    corr_m = [_pearson(off[0, :, k, a], off[1, :, k, a]) for k in ARM for a in range(2)]
    assert max(abs(c - rho) for c in corr_m) < 0.1


def test_missing_stays_missing(source, tmp_path):
    rec = make_semireal(source, VirtualRig("cam_04", baseline_m=0.07, distance_m=2.2, rho=0.6))
    src_conf = source.conf[3]
    for v in range(2):
        assert np.all(np.isnan(rec.uv_px[v][src_conf == 0]))
        assert np.all(rec.conf[v][src_conf == 0] == 0)
        assert np.array_equal(np.isnan(rec.uv_px[v, ..., 0]), rec.conf[v] == 0)
    assert np.all(np.isnan(rec.uv_px[:, :, 6:9]))  # cam_04 sees no face: nor do the views from its side
    # on disk: missing keypoints are (0, 0, 0) triplets, read back as unseen
    cfg = load_config(write_semireal(rec, tmp_path / "rig"))
    seq = OpenPoseSequence(cfg.keypoints.paths["left"], "BODY_25B", cfg.keypoints.min_confidence)
    uv = np.array([seq.read(t)[0] for t in range(len(seq))])
    assert np.array_equal(np.isnan(uv), np.isnan(rec.uv_px[0]))
    raw = json.loads((tmp_path / "rig" / "pose" / "left_json" / "left.0000.json").read_text())
    flat = raw["people"][0]["pose_keypoints_2d"]
    assert len(flat) == 75 and flat[0:3] == [0, 0, 0]  # BODY_25B 0 = Nose, unseen here


def test_seeded_and_byte_identical(source, tmp_path):
    rig = VirtualRig("cam_01", baseline_m=0.15, distance_m=4.0, rho=0.8)
    a = write_semireal(make_semireal(source, rig, seed=5), tmp_path / "a", name="x")
    b = write_semireal(make_semireal(source, rig, seed=5), tmp_path / "b", name="x")
    files_a = sorted(p.relative_to(a.parent) for p in a.parent.rglob("*") if p.is_file())
    files_b = sorted(p.relative_to(b.parent) for p in b.parent.rglob("*") if p.is_file())
    assert files_a == files_b and len(files_a) == 4 + 200
    for f in files_a:
        if f.name != "recording.toml":  # its paths name the folder
            assert (a.parent / f).read_bytes() == (b.parent / f).read_bytes(), f
    shifts = {make_semireal(source, rig, seed=s).shift for s in range(6)}
    assert len(shifts) > 1 and all(25 <= s <= 50 for s in shifts)
    assert make_semireal(source, VirtualRig("cam_01", shift_frames=30)).shift == 30


def test_tracker_runs_on_a_written_rig(source, tmp_path, capsys):
    out = tmp_path / "rig"
    rc = main(["semireal", str(CONFIG), str(out), "--side", "cam_02", "--baseline-cm", "10", "--distance-m", "2",
               "--rho", "0.7", "--frames", "40"])
    text = capsys.readouterr().out
    assert rc == 0
    assert "semi-real recording cam_02-b10cm-d2.0m-rho0.70" in text and "error from cam_02" in text
    info = json.loads((out / "semireal.json").read_text())
    assert info["frames_written"] == 40 and info["error_from"] == ["cam_02", "cam_02"]
    assert len(list((out / "pose" / "left_json").glob("*.json"))) == 40
    csv_path, rrd = tmp_path / "run.csv", tmp_path / "run.rrd"
    rc = main(["run", str(out / "recording.toml"), "--no-images", "--no-progress", "--out", str(rrd),
               "--export", str(csv_path), "--set", "measurements.joints=all-views"])
    text = capsys.readouterr().out
    assert rc == 0 and rrd.stat().st_size > 0
    assert "recording rig: 40 frames" in text and "final track: elbows/shoulders" in text and "vs reference" in text
    rows = list(csv.DictReader(csv_path.open()))
    assert len(rows) == 40 * 7
    xs = [r["x"] for r in rows if r["joint"] == "RElbow"]
    assert sum(1 for x in xs if x != "") >= 30


def test_cli_errors_name_the_option(source, tmp_path, capsys):
    assert main(["semireal", str(CONFIG), str(tmp_path / "x"), "--side", "cam_09"]) == 1
    assert "--side: no real camera 'cam_09'" in capsys.readouterr().err
    assert main(["semireal", str(CONFIG), str(tmp_path / "x"), "--side", "cam_01", "--rho", "1.5"]) == 1
    assert "--rho: must be in [0, 1)" in capsys.readouterr().err
    assert main(["semireal", str(CONFIG), str(tmp_path / "x"), "--side", "cam_01", "--size", "big"]) == 1
    assert "--size: must be WIDTHxHEIGHT" in capsys.readouterr().err
    assert main(["semireal", str(tmp_path), str(tmp_path / "x"), "--side", "cam_01"]) == 1
    assert "expected exactly one calibration *.toml" in capsys.readouterr().err



def test_a_rig_written_again_keeps_no_frames_of_the_earlier_one(source, tmp_path, capsys):
    """Written twice in one folder, the second with fewer frames: only its frames are there; a reference
    shorter than the keypoints is said in the headline instead of comparing fewer frames in silence."""
    rig = VirtualRig("cam_01", baseline_m=0.1, distance_m=2.0, rho=0.7)
    write_semireal(make_semireal(source, rig, seed=1), tmp_path / "rig")
    cfg_path = write_semireal(make_semireal(source, rig, seed=1), tmp_path / "rig", frames=40)
    assert len(list((tmp_path / "rig" / "pose" / "left_json").glob("*.json"))) == 40
    full = write_semireal(make_semireal(source, rig, seed=1), tmp_path / "full")
    (tmp_path / "full" / "reference.trc").write_bytes((tmp_path / "rig" / "reference.trc").read_bytes())
    assert cfg_path.exists()
    rc = main(["run", str(full), "--no-images", "--no-progress", "--online", "--out", str(tmp_path / "r.rrd"),
               "--no-export"])
    text = capsys.readouterr().out
    assert rc == 0 and "vs reference (it has 40 of the 100 frames)" in text, text
