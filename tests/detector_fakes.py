"""A stand-in for ``tracker.measure.pose_detector.PoseDetector`` in tests: a subclass says what it
detects in one frame (:meth:`FakeDetector.frame`); the frame loop, the progress callback and the
context manager are the detector's."""

from __future__ import annotations

import numpy as np


class FakeDetector:
    version = "fake"

    def frame(self, t: int, image) -> tuple[np.ndarray, np.ndarray]:
        """(25, 2) raw pixels (NaN unseen) and (25,) confidences of frame ``t``."""
        raise NotImplementedError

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
