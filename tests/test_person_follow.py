"""One person, followed (issue 27, item 2): ``tracker.measure.pose_detector.PersonFollower`` and the detector's
crop around the followed person.

The crop's logic (the person's box, the crop window, the crop's keypoints mapped back to the full image, the
start rule, the jump test, nobody rather than the other person, starting again after a long loss) is tested with
small fakes, without mediapipe. The last tests run the real detector on frames of the shared take with a second
person pasted beside the first (skipped without ../shared or mediapipe).
"""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from detector_fakes import need_real_detector
from tracker.measure import pose_detector
from tracker.measure.pose_detector import (
    CROP_SCALE,
    JUMP_FRACTION,
    MAX_LOST_FRAMES,
    N_BODY25,
    N_MEDIAPIPE,
    PersonFollower,
    PoseDetector,
    box_centre_size,
    crop_window,
    from_crop,
    nobody,
    person_box,
)

SHARED = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "pose2sim-balancing"


# --------------------------------------------------------------------------- box, crop, mapping back (pure)

def _person(cx: float, cy: float, r: float = 20.0) -> tuple[np.ndarray, np.ndarray]:
    """BODY_25 keypoints spread over the square ``cx +- r, cy +- r`` (px), all seen."""
    ang = np.linspace(0, 2 * np.pi, N_BODY25, endpoint=False)
    uv = np.stack([cx + r * np.clip(1.5 * np.cos(ang), -1, 1), cy + r * np.clip(1.5 * np.sin(ang), -1, 1)], axis=1)
    return uv, np.full(N_BODY25, 0.9)


def test_person_box_ignores_unseen_keypoints():
    uv, conf = _person(100.0, 50.0)
    uv[3] = [1000.0, 1000.0]
    conf[3] = 0.0            # unseen: not in the box
    uv[4] = np.nan           # no position: not in the box
    np.testing.assert_allclose(person_box(uv, conf), [80, 30, 120, 70])
    centre, size = box_centre_size(person_box(uv, conf))
    np.testing.assert_allclose(centre, [100, 50])
    assert size == 40
    assert person_box(*nobody()) is None
    one = np.zeros(N_BODY25)
    one[0] = 1.0
    assert person_box(uv, one) is None   # a single keypoint is no person


def test_crop_window_is_the_box_expanded_and_clipped():
    box = np.array([80.0, 30.0, 120.0, 90.0])    # size 60 (its height), centre (100, 60)
    half = CROP_SCALE * 60
    assert crop_window(box, 1000, 1000) == (int(np.floor(100 - half)), int(np.floor(60 - half)),
                                            int(np.ceil(100 + half)), int(np.ceil(60 + half)))
    x0, y0, x1, y1 = crop_window(box, 130, 100)   # clipped to a 130 x 100 image
    assert (x0, y0, x1, y1) == (int(np.floor(100 - half)), 15, 130, 100)
    assert crop_window(np.array([0.0, 0.0, 4.0, 4.0]), 1000, 1000) is None   # smaller than MIN_CROP_PX
    assert crop_window(np.array([1100.0, 100.0, 1300.0, 300.0]), 1000, 1000) is None   # off the image


def test_from_crop_shifts_by_the_window_origin():
    uv = np.array([[3.0, 4.0], [np.nan, np.nan]])
    np.testing.assert_allclose(from_crop(uv, (10, 20, 50, 60)), [[13.0, 24.0], [np.nan, np.nan]])


# --------------------------------------------------------------------------- the follower, with a fake scene

class Scene:
    """People at fixed places (full-image px); ``redetect(window)`` finds the first listed one whose centre lies in
    the window, as a crop detector would, and records the windows it was asked."""

    def __init__(self, people: list[tuple[float, float]]) -> None:
        self.people = people
        self.windows: list[tuple[int, int, int, int]] = []

    def redetect(self, window):
        self.windows.append(window)
        x0, y0, x1, y1 = window
        for cx, cy in self.people:
            if x0 <= cx < x1 and y0 <= cy < y1:
                return _person(cx, cy)
        return nobody()


A, B = (100.0, 100.0), (300.0, 100.0)   # two people, 200 px apart, boxes 40 px: far beyond JUMP_FRACTION x 40


def test_follower_keeps_the_first_person_found_when_the_detector_jumps():
    f = PersonFollower()
    scene = Scene([A])
    assert person_box(*f.step(*nobody(), 400, 200, scene.redetect)) is None   # nobody yet: nothing to follow
    assert f.box is None and not scene.windows
    uv, _ = f.step(*_person(*A), 400, 200, scene.redetect)        # the first person found is followed
    np.testing.assert_allclose(box_centre_size(person_box(uv, np.ones(N_BODY25)))[0], A)
    moved = (A[0] + 0.9 * JUMP_FRACTION * 40, A[1])                 # a small move: the detector's result is kept
    uv, _ = f.step(*_person(*moved), 400, 200, scene.redetect)
    assert not scene.windows and np.allclose(box_centre_size(f.box)[0], moved)
    scene.people = [(moved[0] + 1, moved[1]), B]
    uv, conf = f.step(*_person(*B), 400, 200, scene.redetect)      # the detector jumps to B: the crop finds A
    assert len(scene.windows) == 1 and f.redetected == f.kept == 1
    x0, _, x1, _ = scene.windows[0]
    assert x0 <= moved[0] < x1 and not x0 <= B[0] < x1             # the crop is around A, B outside it
    np.testing.assert_allclose(box_centre_size(person_box(uv, conf))[0], (moved[0] + 1, moved[1]))


def test_follower_gives_nobody_rather_than_the_other_person():
    f = PersonFollower()
    near = (A[0] + 25.0, A[1])   # inside the crop around A (half side 0.75 x 40 = 30 px) but beyond 0.25 x 40 px
    scene = Scene([near])
    f.step(*_person(*A), 400, 200, scene.redetect)
    for _ in range(3):            # A hidden: the detector finds the other person, and so would the crop
        uv, conf = f.step(*_person(*near), 400, 200, scene.redetect)
        assert np.isnan(uv).all() and not conf.any()
        uv, conf = f.step(*nobody(), 400, 200, scene.redetect)          # or the detector finds nobody
        assert np.isnan(uv).all() and not conf.any()
    assert f.redetected == f.dropped == 6 and f.kept == 0 and f.lost == 6
    np.testing.assert_allclose(box_centre_size(f.box)[0], A)           # still waiting where A was
    scene.people = [A, near]
    uv, conf = f.step(*_person(*near), 400, 200, scene.redetect)      # A back: found in the crop
    np.testing.assert_allclose(box_centre_size(person_box(uv, conf))[0], A)
    assert f.lost == 0


def test_follower_starts_again_after_a_long_loss():
    f = PersonFollower(max_lost_frames=3)
    scene = Scene([])
    f.step(*_person(*A), 400, 200, scene.redetect)
    for _ in range(3):
        assert person_box(*f.step(*_person(*B), 400, 200, scene.redetect)) is None
    assert f.box is not None
    assert person_box(*f.step(*_person(*B), 400, 200, scene.redetect)) is None   # the 4th lost frame: given up
    assert f.box is None
    uv, conf = f.step(*_person(*B), 400, 200, scene.redetect)                   # whoever comes next is followed
    np.testing.assert_allclose(box_centre_size(person_box(uv, conf))[0], B)
    assert MAX_LOST_FRAMES >= 30   # the default waits at least half a second at 60 fps


# --------------------------------------------------------------------------- the detector, with fake models

RED, GREEN = (255, 0, 0), (0, 255, 0)   # RGB: the two "people" in the fake images
SPREAD = 20.0                           # px: the fake landmarks lie within +- this of a person's marker


class FakePose:
    """mediapipe's ``Pose.process`` stand-in: finds a colour marker in the RGB image it is given and returns 33
    landmarks around it, normalised to that image's size (as mediapipe does for any image, a crop included).

    ``schedule(call)`` says which colours to look for, in order, at each call."""

    def __init__(self, schedule) -> None:
        self.schedule = schedule
        self.calls = 0
        self.sizes: list[tuple[int, int]] = []

    def process(self, rgb: np.ndarray):
        self.sizes.append((rgb.shape[1], rgb.shape[0]))
        colours = self.schedule(self.calls)
        self.calls += 1
        for colour in colours:
            ys, xs = np.nonzero(np.all(rgb == colour, axis=-1))
            if xs.size:
                h, w = rgb.shape[:2]
                ang = np.linspace(0, 2 * np.pi, N_MEDIAPIPE, endpoint=False)
                x = xs.mean() + SPREAD * np.clip(1.5 * np.cos(ang), -1, 1)
                y = ys.mean() + SPREAD * np.clip(1.5 * np.sin(ang), -1, 1)
                lms = [SimpleNamespace(x=xi / w, y=yi / h, visibility=0.9) for xi, yi in zip(x, y)]
                return SimpleNamespace(pose_landmarks=SimpleNamespace(landmark=lms))
        return SimpleNamespace(pose_landmarks=None)

    def close(self) -> None:
        pass


def _image(red: tuple[int, int] | None, green: tuple[int, int] | None, w: int = 200, h: int = 120) -> np.ndarray:
    """A BGR image (OpenCV's order) with a 4 x 4 px marker per person at (x, y) px (its top-left pixel)."""
    img = np.full((h, w, 3), 90, np.uint8)
    for pos, rgb in ((red, RED), (green, GREEN)):
        if pos is not None:
            img[pos[1]:pos[1] + 4, pos[0]:pos[0] + 4] = rgb[::-1]
    return img


def test_detector_maps_the_crops_keypoints_back_to_the_full_image():
    video = FakePose(lambda call: [RED] if call < 2 else [GREEN])   # the video model jumps to green at frame 2
    crops: list[FakePose] = []

    def make_crop():
        crops.append(FakePose(lambda call: [RED, GREEN]))            # the crop model: red, else green
        return crops[-1]

    det = PoseDetector.with_models(video, make_crop)
    red, green = (50, 60), (78, 60)   # 28 px apart: green is inside red's crop (+- 30 px) but beyond 10 px
    frames = [_image(red, green), _image((51, 60), green), _image((52, 61), green), _image((53, 61), green),
              _image(None, green), None, _image((54, 61), green)]
    uv, conf = det.detect_frames(frames)
    centres = [box_centre_size(b)[0] if (b := person_box(uv[t], conf[t])) is not None else None
               for t in range(len(frames))]
    for t, pos in ((0, red), (1, (51, 60)), (2, (52, 61)), (3, (53, 61)), (6, (54, 61))):
        np.testing.assert_allclose(centres[t], np.array(pos) + 1.5, atol=1e-9, err_msg=f"frame {t}")
    assert centres[4] is None and centres[5] is None   # red gone: nobody, although green is in the crop
    assert len(crops) == 1 and det.follower.redetected == 4 and det.follower.kept == 3 and det.follower.dropped == 1
    assert all(size != (200, 120) for size in crops[0].sizes)   # the crop model saw crops, never the whole image
    det.close()

    plain = PoseDetector.with_models(FakePose(lambda call: [RED] if call < 2 else [GREEN]), None)
    uv, conf = plain.detect_frames(frames[:4])
    np.testing.assert_allclose(box_centre_size(person_box(uv[3], conf[3]))[0], np.array(green) + 1.5)   # it jumps


def test_detector_name_says_it_follows():
    assert "followed" in PoseDetector.NAME


# --------------------------------------------------------------------------- the real detector, a second person

#: the scenario's frames: each half is a shared video's frame downscaled to HALF_W x HALF_H px; the left half is
#: cam_01 (the person followed), the right half cam_04 at the same time (the "other person", seen from behind).
HALF_W, HALF_H = 540, 960
N_FRAMES = 14
#: the other person is absent (right half grey) before this frame: the detector starts on the left person
OTHER_FROM = 3
#: frames where the followed person is blanked out (their box, from the shipped OpenPose keypoints, grey)
BLANKED = range(6, 10)


def _frames(cam: str, n: int) -> list[np.ndarray]:
    cap = cv2.VideoCapture(str(SHARED / "videos" / f"{cam}.mp4"))
    out = []
    try:
        for _ in range(n):
            ok, img = cap.read()
            assert ok, f"{cam}.mp4: could not read {n} frames"
            out.append(cv2.resize(img, (HALF_W, HALF_H), interpolation=cv2.INTER_AREA))
    finally:
        cap.release()
    return out


def _subject_box(t: int, scale: float) -> tuple[int, int, int, int]:
    """The subject's box in cam_01's frame t (OpenPose's most confident person), 15 % larger, scaled, px."""
    data = json.loads((SHARED / "pose" / "cam01_json" / f"cam01.{t:04d}.json").read_text())
    person = max(data["people"], key=lambda p: sum(p["pose_keypoints_2d"][2::3]))
    k = np.array(person["pose_keypoints_2d"]).reshape(-1, 3)
    pts = k[k[:, 2] > 0.1, :2] * scale
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    m = 0.15 * (hi - lo).max()
    x0, y0 = np.maximum(lo - m, 0).astype(int)
    x1, y1 = (hi + m).astype(int)
    return x0, y0, x1, y1


def two_people_frames() -> list[np.ndarray]:
    """The scenario: (HALF_H, 2 x HALF_W, 3) BGR frames, the followed person left, the other right."""
    left, right = _frames("cam01", N_FRAMES), _frames("cam04", N_FRAMES)
    scale = HALF_W / 1080.0   # cam01.mp4 is 1080 px wide
    out = []
    for t in range(N_FRAMES):
        a, b = left[t].copy(), right[t].copy()
        if t < OTHER_FROM:
            b[:] = 128
        if t in BLANKED:
            x0, y0, x1, y1 = _subject_box(t, scale)
            a[y0:y1, x0:x1] = 128
        out.append(np.hstack([a, b]))
    return out


def _halves(uv: np.ndarray, conf: np.ndarray) -> list[str]:
    """Per frame: "none" (nobody), "left", "right" (every keypoint on that half) or "both"."""
    out = []
    for t in range(len(uv)):
        seen = (conf[t] > 0) & np.isfinite(uv[t]).all(axis=1)
        x = uv[t, seen, 0]
        out.append("none" if x.size == 0 else "left" if (x < HALF_W).all() else "right" if (x >= HALF_W).all()
                   else "both")
    return out


@pytest.fixture(scope="module")
def detected() -> dict[bool, list[str]]:
    """The scenario's halves per frame, with (True) and without (False) following."""
    need_real_detector(SHARED)
    frames = two_people_frames()
    out = {}
    with pose_detector.native_stderr_quiet():
        for follow in (False, True):
            with PoseDetector(follow=follow) as det:
                out[follow] = _halves(*det.detect_frames(frames))
    return out


@pytest.mark.shared
def test_followed_person_never_jumps_to_the_other(detected):
    got = detected[True]
    assert all(h in ("left", "none") for h in got), f"followed: {got}"
    shown = [t for t in range(N_FRAMES) if t not in BLANKED]
    assert all(got[t] == "left" for t in shown), f"the followed person is in view but not found: {got}"


@pytest.mark.shared
def test_without_following_the_detector_jumps(detected):
    """The scenario is a real test: mediapipe's video mode alone ends on the other person."""
    got = detected[False]
    assert got[:BLANKED.start] == ["left"] * BLANKED.start, f"plain: {got}"
    assert "right" in got[BLANKED.start:], f"plain mediapipe did not jump here, so the scenario proves nothing: {got}"
