"""A stand-in for ``tracker.measure.pose_detector.PoseDetector`` in tests: a subclass says what it
detects in one frame (:meth:`FakeDetector.frame`); the frame loop, the progress callback and the
context manager are the detector's. :func:`need_real_detector` skips a test that needs the real one."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest


def need_real_detector(shared: Path) -> None:
    """Skip, with the reason, unless the shared recording and mediapipe are both there."""
    from tracker.errors import TrackerError
    from tracker.measure import pose_detector

    if not shared.is_dir():
        pytest.skip("../shared/data/pose2sim-balancing not found: the shared recording is needed for this test")
    try:
        pose_detector.import_mediapipe()
    except TrackerError as exc:
        pytest.skip(f"mediapipe is not installed ({exc})")


class FakeDetector:
    version = "fake"

    def frame(self, t: int, image) -> tuple[np.ndarray, np.ndarray]:
        """(25, 2) raw pixels (NaN unseen) and (25,) confidences of frame ``t``."""
        raise NotImplementedError

    def follow_from(self, box) -> None:
        """The start box (``video.person_boxes``): recorded, nothing else."""
        self.start_box = box

    def detect_window(self, image, window) -> tuple[np.ndarray, np.ndarray]:
        """The crop ``x0, y0, x1, y1`` of one frame detected again (the cross-view check): nobody here."""
        return np.full((25, 2), np.nan), np.zeros(25)

    def detect_frames(self, frames, on_frame=None):
        uvs, confs = [], []
        for t, img in enumerate(frames):
            uv, conf = self.frame(t, img)
            uvs.append(uv)
            confs.append(conf)
            if on_frame:
                on_frame(t)
        return np.stack(uvs), np.stack(confs)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        pass
