"""Left/right flips found and undone (issue 27, item 3): ``tracker.measure.lr_flips`` on synthetic keypoints with
whole-body flips planted in one view on known frames (3-4 views by the others' triangulation, 2 views by each
track's continuity), unseen joints left alone, no swap on the clean frames nor on the shared take's OpenPose
keypoints; and the detection stage (``tracker.run.detect``) writing the repaired labels, recording the swaps in the
manifest, checking again from the detector's own labels when the views change, and the run flagging
``lr-swap:<view>``.
"""

from __future__ import annotations

import itertools
from pathlib import Path

import cv2
import numpy as np
import pytest

from tracker.errors import InputError
from tracker.io import detections
from tracker.io.calibration import save_toml_calibration
from tracker.io.config import parse_config
from tracker.measure.lr_flips import find_lr_flips, mirror_permutation, repair_lr_flips, swap_lr
from tracker.run import detect
from tracker.synthetic.motion import MotionSpec
from tracker.synthetic.rig import RigSpec
from tracker.synthetic.sequence import make_sequence

SHARED = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "pose2sim-balancing"
#: the planted flips: a run of 12 frames, a single frame, a run of 5
FLIPPED = list(range(10, 22)) + [30] + list(range(45, 50))
SEEDS = range(4)


def _seq(n_views: int = 4, seed: int = 0, frames: int = 80):
    """Views 0 and 1 side by side in front, views 2 and 3 at -45 and +45 degrees (2 and 3 are 90 degrees apart)."""
    return make_sequence(RigSpec(n_views=n_views), MotionSpec(frames=frames, fps=30.0), pixel_noise_px=2.0, seed=seed)


def _plant(uv, conf, view: int, frames):
    truth = np.zeros(uv.shape[:2], dtype=bool)
    truth[view, frames] = True
    return (*swap_lr(uv, conf, truth), truth)


def _assert_same(a, b):
    np.testing.assert_array_equal(np.isnan(a), np.isnan(b))
    np.testing.assert_allclose(np.nan_to_num(a), np.nan_to_num(b))


# --------------------------------------------------------------------------- the swap itself

def test_mirror_permutation_is_the_body25_involution():
    perm = mirror_permutation(25)
    assert (perm[perm] == np.arange(25)).all()
    assert [perm[k] for k in (0, 1, 8)] == [0, 1, 8]           # Nose, Neck, MidHip are their own mirrors
    assert perm[2] == 5 and perm[4] == 7 and perm[15] == 16    # RShoulder <-> LShoulder, wrists, eyes
    with pytest.raises(InputError):
        mirror_permutation(4, ((1, 7),))


def test_swap_moves_labels_and_creates_no_point():
    rng = np.random.default_rng(0)
    uv = rng.uniform(0, 500, (2, 3, 25, 2))
    conf = rng.uniform(0.1, 1.0, (2, 3, 25))
    uv[0, 1, 5] = np.nan                        # LShoulder unseen in view 0, frame 1
    conf[0, 1, 5] = 0.0
    sw = np.zeros((2, 3), dtype=bool)
    sw[0, 1] = True
    new_uv, new_conf = swap_lr(uv, conf, sw)
    assert np.isnan(new_uv[0, 1, 2]).all() and new_conf[0, 1, 2] == 0.0    # now the RShoulder is the unseen one
    np.testing.assert_array_equal(new_uv[0, 1, 5], uv[0, 1, 2])
    assert np.isnan(new_uv).sum() == np.isnan(uv).sum()
    _assert_same(new_uv[~sw], uv[~sw])
    _assert_same(swap_lr(new_uv, new_conf, sw)[0], uv)                        # twice is none


# --------------------------------------------------------------------------- three views or more

@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("view", [0, 2, 3])
def test_four_views_find_exactly_the_planted_flips(seed, view):
    seq = _seq(4, seed)
    uv, conf, truth = _plant(seq.uv25_px, seq.conf25, view, FLIPPED)
    rep = repair_lr_flips(seq.cameras, uv, conf)
    assert rep.method == "views"
    np.testing.assert_array_equal(rep.swapped, truth)
    _assert_same(rep.uv, seq.uv25_px)
    np.testing.assert_allclose(rep.conf, seq.conf25)
    assert rep.counts()[view] == len(FLIPPED)


@pytest.mark.parametrize("seed", SEEDS)
def test_three_views_and_flips_in_two_views_on_different_frames(seed):
    seq = _seq(4, seed)
    uv, conf, t0 = _plant(seq.uv25_px, seq.conf25, 0, [5, 6, 7, 40])
    uv, conf, t2 = _plant(uv, conf, 2, [20, 21, 60, 61, 62])
    np.testing.assert_array_equal(find_lr_flips(seq.cameras, uv, conf)[0], t0 | t2)
    three = [0, 2, 3]
    swapped, method = find_lr_flips([seq.cameras[i] for i in three], uv[three], conf[three])
    assert method == "views"
    np.testing.assert_array_equal(swapped, (t0 | t2)[three])


@pytest.mark.parametrize("n_views", [2, 3, 4])
@pytest.mark.parametrize("seed", range(6))
def test_no_swap_on_clean_keypoints(n_views, seed):
    seq = _seq(4, seed)
    views = {2: [2, 3], 3: [0, 2, 3], 4: [0, 1, 2, 3]}[n_views]
    swapped, _ = find_lr_flips([seq.cameras[i] for i in views], seq.uv25_px[views], seq.conf25[views])
    assert not swapped.any()


# --------------------------------------------------------------------------- two views

@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("pair", [(2, 3), (0, 2), (1, 3)])
def test_two_views_find_the_flipped_view_by_continuity(seed, pair):
    seq = _seq(4, seed)
    views = list(pair)
    cams = [seq.cameras[i] for i in views]
    for k in (0, 1):
        uv, conf, truth = _plant(seq.uv25_px[views], seq.conf25[views], k, FLIPPED)
        rep = repair_lr_flips(cams, uv, conf)
        assert rep.method == "continuity"
        np.testing.assert_array_equal(rep.swapped, truth)
        _assert_same(rep.uv, seq.uv25_px[views])


def test_two_views_a_flip_from_the_first_frame():
    seq = _seq(4, 1)
    views = [2, 3]
    uv, conf, truth = _plant(seq.uv25_px[views], seq.conf25[views], 1, list(range(15)))
    np.testing.assert_array_equal(find_lr_flips([seq.cameras[i] for i in views], uv, conf)[0], truth)


# --------------------------------------------------------------------------- what is left alone

@pytest.mark.parametrize("n_views", [2, 4])
def test_unseen_joints_and_empty_frames_are_left_alone(n_views):
    seq = _seq(4, 2)
    views = [2, 3] if n_views == 2 else [0, 1, 2, 3]
    cams = [seq.cameras[i] for i in views]
    uv, conf, truth = _plant(seq.uv25_px[views], seq.conf25[views], 1, FLIPPED)
    uv[1, 15] = np.nan                       # nobody in the flipped view on a flipped frame
    conf[1, 15] = 0.0
    uv[1, 18, [3, 4]] = np.nan               # an elbow and a wrist unseen on another
    conf[1, 18, [3, 4]] = 0.0
    conf[1, 19, [2, 5]] = 0.05               # the shoulders below min_confidence: not compared, still swapped
    rep = repair_lr_flips(cams, uv, conf, min_confidence=0.1)
    expected = truth.copy()
    expected[1, 15] = False
    np.testing.assert_array_equal(rep.swapped, expected)
    assert np.isnan(rep.uv[1, 15]).all() and not rep.conf[1, 15].any()
    assert (np.isnan(rep.uv).sum(axis=(2, 3)) == np.isnan(uv).sum(axis=(2, 3))).all()
    assert np.isnan(rep.uv[1, 18, [6, 7]]).all()                     # the mirrors of the unseen ones
    assert rep.conf[1, 19, 2] == rep.conf[1, 19, 5] == 0.05


def test_one_view_and_bad_shapes():
    seq = _seq(2, 0, frames=10)
    rep = repair_lr_flips(seq.cameras[:1], seq.uv25_px[:1], seq.conf25[:1])
    assert rep.method == "none" and not rep.swapped.any()
    with pytest.raises(InputError):
        find_lr_flips(seq.cameras, seq.uv25_px[:1], seq.conf25[:1])
    with pytest.raises(InputError):
        find_lr_flips(seq.cameras, seq.uv25_px, seq.conf25[..., :3])


@pytest.mark.shared
def test_no_swap_on_the_shared_openpose_keypoints():
    """The shipped OpenPose keypoints have no flip: nothing is swapped, with the 4 views, any 3 or any 2."""
    if not SHARED.is_dir():
        pytest.skip("../shared/data/pose2sim-balancing not found: the shared recording is needed for this test")
    from tracker.io.calibration import load_calibration
    from tracker.io.keypoints import OpenPoseSequence

    cal = load_calibration(SHARED / "calibration.toml")
    cams = ("cam_01", "cam_02", "cam_03", "cam_04")
    uv, conf = [], []
    for v in cams:
        seq = OpenPoseSequence(SHARED / "pose" / f"cam0{v[-1]}_json", "BODY_25B", 0.3)
        recs = [seq.read(t) for t in range(len(seq))]
        uv.append(np.stack([u for u, _ in recs]))
        conf.append(np.stack([c for _, c in recs]))
    uv, conf = np.stack(uv), np.stack(conf)
    # the 9-keypoint records: RWrist RElbow RShoulder LShoulder LElbow LWrist REye LEye Nose
    kw = {"pairs": ((0, 5), (1, 4), (2, 3), (6, 7)), "decide": ((0, 5), (1, 4), (2, 3))}
    for n in (4, 3, 2):
        for views in itertools.combinations(range(4), n):
            views = list(views)
            rep = repair_lr_flips([cal[cams[i]] for i in views], uv[views], conf[views], **kw)
            assert not rep.swapped.any(), [cams[i] for i in views]


# --------------------------------------------------------------------------- in the detection stage

T_STAGE = 40
STAGE_FLIPPED = list(range(8, 16)) + [25]


@pytest.fixture
def stage(tmp_path, monkeypatch):
    """4 synthetic views with flips planted in cam2, tiny videos, and a fake detector that returns each view's
    keypoints in turn (the views are detected in this process, in order)."""
    seq = _seq(4, 3, frames=T_STAGE)
    uv, conf, _ = _plant(seq.uv25_px, seq.conf25, 2, STAGE_FLIPPED)
    save_toml_calibration(tmp_path / "calib.toml", seq.cameras)
    names = seq.view_names
    for v in names:
        vw = cv2.VideoWriter(str(tmp_path / f"{v}.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), 30.0, (32, 24))
        for _ in range(T_STAGE):
            vw.write(np.full((24, 32, 3), 128, np.uint8))
        vw.release()
    calls = {"made": 0, "repairs": 0}

    class Fake:
        version = "fake"

        def __init__(self) -> None:
            self.i = calls["made"] % len(names)
            calls["made"] += 1

        def detect_frames(self, frames, on_frame=None):
            n = sum(1 for _ in frames)
            return uv[self.i, :n].copy(), conf[self.i, :n].copy()

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            pass

    real = detect.repair_lr_flips

    def counting(*a, **kw):
        calls["repairs"] += 1
        return real(*a, **kw)

    monkeypatch.setattr(detect, "make_detector", Fake)
    monkeypatch.setattr(detect, "usable_cores", lambda: 1)
    monkeypatch.setattr(detect, "repair_lr_flips", counting)

    def cfg(views=None):
        d = {"name": "lr", "fps": 30.0,
             "cameras": {"calibration": str(tmp_path / "calib.toml"), "primary": (views or names)[0],
                         "stereo": (views or names)[-1],
                         **({"views": views} if views else {})},
             "keypoints": {"format": "detect", "min_confidence": 0.3},
             "video": {"paths": {v: str(tmp_path / f"{v}.mp4") for v in names}}}
        return parse_config(d, root=tmp_path, check_files=False)

    return {"seq": seq, "planted": uv, "cfg": cfg, "calls": calls, "names": names, "out": tmp_path / "out"}


def test_stage_writes_the_repaired_labels_and_records_the_swaps(stage):
    seq, names, out = stage["seq"], stage["names"], stage["out"]
    found = detect.ensure_detected(stage["cfg"](), out_dir=out)
    assert stage["calls"]["repairs"] == 1
    for i, v in enumerate(names):
        d = found[v]
        assert d.lr_swapped == tuple(STAGE_FLIPPED if i == 2 else ())
        m = detections.read_manifest(d.folder)
        assert m["lr_swapped"] == list(d.lr_swapped) and m["lr_repair"]["views"] == list(names)
        assert detections.is_complete(d.folder, {"frames": T_STAGE})
        uv, _ = detections.read_frames(d.folder, m["stem"], T_STAGE)
        clean = np.where(seq.conf25[i][..., None] > 0, seq.uv25_px[i], np.nan)
        np.testing.assert_allclose(np.nan_to_num(uv), np.nan_to_num(clean), atol=1e-3)   # the JSON: repaired
    assert "left/right swapped back in 9" in found["cam2"].line()
    # a rerun: reused, nothing checked again, the same swaps
    again = detect.ensure_detected(stage["cfg"](), out_dir=out)
    assert all(d.reused for d in again.values()) and stage["calls"]["repairs"] == 1
    assert again["cam2"].lr_swapped == tuple(STAGE_FLIPPED)


def test_stage_checks_again_from_the_detectors_labels_when_the_views_change(stage):
    out = stage["out"]
    detect.ensure_detected(stage["cfg"](), out_dir=out)
    # two views: checked again (by continuity), from the detector's own labels, not the repaired ones
    pair = detect.ensure_detected(stage["cfg"](["cam2", "cam3"]), out_dir=out)
    assert stage["calls"]["repairs"] == 2 and stage["calls"]["made"] == 4
    assert pair["cam2"].lr_swapped == tuple(STAGE_FLIPPED) and pair["cam3"].lr_swapped == ()
    m = detections.read_manifest(pair["cam2"].folder)
    assert m["lr_repair"]["views"] == ["cam2", "cam3"]
    # the stored labels with the manifest's record undone are the detector's
    stored, conf = detections.read_frames(pair["cam2"].folder, m["stem"], T_STAGE)
    raw, _ = swap_lr(stored[None], conf[None], np.isin(np.arange(T_STAGE), m["lr_swapped"])[None])
    _assert_same(np.round(raw[0], 3), np.round(stage["planted"][2], 3))

def test_stage_without_a_calibration_leaves_the_labels(stage, caplog, tmp_path):
    (tmp_path / "calib.toml").unlink()
    found = detect.ensure_detected(stage["cfg"](), out_dir=stage["out"])
    assert stage["calls"]["repairs"] == 0 and not any(d.lr_swapped for d in found.values())
    assert "left/right flips not repaired" in caplog.text
    assert "lr_repair" not in detections.read_manifest(found["cam2"].folder)


def test_run_flags_the_swapped_frames(stage):
    from tracker.run.recording import Recording

    rec = Recording(stage["cfg"](), need_images=False, out_dir=stage["out"])
    flagged = [t for t in range(T_STAGE) if "lr-swap:cam2" in rec.read(t)[2]]
    assert flagged == STAGE_FLIPPED
    assert not any(f.startswith("lr-swap:") and f != "lr-swap:cam2" for t in range(T_STAGE) for f in rec.read(t)[2])
    rec.close()

