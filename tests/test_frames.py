"""FrameSource: tiny mp4 and image folders, sequential and backward reads, bad frames, count check."""

from __future__ import annotations

import logging
from pathlib import Path

import cv2
import numpy as np
import pytest

from tracker.errors import MediaError
from tracker.io.frames import FrameSource, check_frame_counts, open_frames

SHARED = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "pose2sim-balancing"
W, H, N = 64, 48, 12


def frame(i: int) -> np.ndarray:
    """A frame whose mean brightness encodes its index (survives mp4 compression)."""
    img = np.full((H, W, 3), 10 + 18 * i, np.uint8)
    img[:, : W // 4] = 0
    return img


def index_of(img: np.ndarray) -> int:
    return int(round((float(img[:, W // 2:].mean()) - 10) / 18))


@pytest.fixture(scope="module")
def video(tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("vid") / "tiny.mp4"
    vw = cv2.VideoWriter(str(p), cv2.VideoWriter_fourcc(*"mp4v"), 30.0, (W, H))
    assert vw.isOpened()
    for i in range(N):
        vw.write(frame(i))
    vw.release()
    return p


@pytest.fixture
def shared() -> Path:
    if not SHARED.is_dir():
        pytest.skip("../shared/data/pose2sim-balancing not found: the shared recording is needed for this test")
    return SHARED


def test_video_sequential(video):
    with FrameSource(video) as src:
        assert src.kind == "video" and len(src) == N and src.size_wh == (W, H)
        assert src.fps == pytest.approx(30.0)
        got = [index_of(src.read(t)) for t in range(N)]
    assert got == list(range(N))


def test_video_skip_and_backward(video, caplog):
    src = FrameSource(video)
    assert index_of(src.read(5)) == 5  # skip forward by grabbing
    assert index_of(src.read(9)) == 9
    assert index_of(src.read(2)) == 2  # backwards: a seek
    with caplog.at_level(logging.DEBUG, logger="tracker.io.frames"):
        assert src.read(N) is None
        assert src.last_issue == ("no video frame", f"frame {N}, past the last {N - 1}")
        assert src.read(-1) is None
    assert "out of range" in caplog.text
    assert index_of(src.read(3)) == 3 and src.last_issue is None
    src.close()
    with pytest.raises(MediaError, match="closed"):
        src.read(0)


def test_image_folder(tmp_path, caplog):
    d = tmp_path / "imgs"
    d.mkdir()
    for i in (0, 1, 2, 10):  # numeric, not lexicographic, order: 10 comes last
        cv2.imwrite(str(d / f"img_{i}.png"), frame(min(i, 3)))
    (d / "notes.txt").write_text("ignored")
    (d / "img_5.png").write_bytes(b"not a png")
    src = FrameSource(d)
    assert src.kind == "images" and len(src) == 5 and src.size_wh == (W, H) and src.fps is None
    issues = []
    with caplog.at_level(logging.DEBUG, logger="tracker.io.frames"):
        for t in range(5):
            issues.append((src.read(t), src.last_issue))
    got = [g for g, _ in issues]
    assert [index_of(g) for g in got[:3]] == [0, 1, 2]
    assert got[3] is None and "cannot decode" in caplog.text  # img_5 sorts before img_10
    assert [i for _, i in issues] == [None, None, None, ("undecodable image", "img_5.png"), None]
    assert index_of(got[4]) == 3
    np.testing.assert_array_equal(got[0], frame(0))  # PNG is lossless


def test_errors(tmp_path):
    with pytest.raises(MediaError, match="not found"):
        FrameSource(tmp_path / "missing.mp4")
    (tmp_path / "empty").mkdir()
    with pytest.raises(MediaError, match="no images"):
        FrameSource(tmp_path / "empty")
    bad = tmp_path / "bad.mp4"
    bad.write_bytes(b"\x00\x01garbage" * 100)
    with pytest.raises(MediaError) as ei:
        FrameSource(bad)
    assert str(bad) in str(ei.value)


def test_truncated_video_gives_none_not_crash(video, tmp_path):
    data = video.read_bytes()
    cut = tmp_path / "cut.mp4"
    cut.write_bytes(data[: len(data) * 2 // 3])
    try:
        src = FrameSource(cut)
    except MediaError:
        return  # unreadable header: a MediaError is within the contract
    got = [src.read(t) for t in range(len(src))]
    assert all(g is None or g.shape == (H, W, 3) for g in got)
    src.close()


def test_check_frame_counts(caplog):
    assert check_frame_counts(100, 100, "cam_01") is None
    with caplog.at_level(logging.WARNING, logger="tracker.io.frames"):
        msg = check_frame_counts(98, 100, "cam_01")
    assert msg == "view cam_01: video has 98 frames but keypoints have 100; using the first 98"
    assert msg in caplog.text


def test_open_frames(video, tmp_path):
    srcs = open_frames({"a": video}, ["a", "b"])
    assert list(srcs) == ["a"] and len(srcs["a"]) == N
    with pytest.raises(MediaError):
        open_frames({"a": video, "b": tmp_path / "none.mp4"}, ["a", "b"])


@pytest.mark.shared
def test_shared_videos(shared, caplog):
    from tracker.io.calibration import check_image_size, load_calibration

    cams = load_calibration(shared / "calibration.toml")
    for c in ("01", "04"):
        with FrameSource(shared / "videos" / f"cam{c}.mp4") as src:
            assert len(src) == 100
            img = src.read(0)
            assert img is not None and img.shape == (1920, src.size_wh[0], 3)
            msg = check_image_size(cams[f"cam_{c}"], src.size_wh, src.path)
            assert (msg is not None) == (c == "01")  # cam01 is 1080 wide, the calibration says 1088
