"""Video files and image folders, read lazily frame by frame.

``FrameSource(path)`` opens a video (anything ``cv2.VideoCapture`` reads) or a folder of
images (``.png .jpg .jpeg .bmp .tif .tiff``, ordered by the last number in the name, then by
name). Frames come back as BGR ``uint8 (H, W, 3)`` arrays. Reading in increasing order
decodes sequentially (skipped frames are grabbed, not decoded into arrays); reading
backwards seeks, which is slower and, for some codecs, approximate.

A frame that cannot be decoded, or an index past the end, gives ``None``, a DEBUG record and
its reason in ``last_issue`` (``run.recording`` groups them into one warning per view); only a
path that cannot be opened at all raises ``MediaError``.
"""

from __future__ import annotations

import logging
import re
from pathlib import Path
from typing import Mapping, Sequence

import cv2
import numpy as np

from tracker.errors import MediaError

log = logging.getLogger(__name__)

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
_NUM_RE = re.compile(r"\d+")


def _image_key(p: Path) -> tuple[int, int, str]:
    nums = _NUM_RE.findall(p.stem)
    return (0, int(nums[-1]), p.name) if nums else (1, 0, p.name)


class FrameSource:
    """Frames of one view.

    Attributes
    ----------
    path : the video file or image folder.
    kind : "video" | "images".
    size_wh : (width, height) pixels (of the first image for a folder).
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._cap: cv2.VideoCapture | None = None
        self._images: list[Path] = []
        self._next = 0
        #: why the last ``read`` gave None: (kind, where), e.g. ("undecodable image", "0020.jpg"), or None
        self.last_issue: tuple[str, str] | None = None
        if self.path.is_dir():
            self.kind = "images"
            self._images = sorted((p for p in self.path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES),
                                  key=_image_key)
            if not self._images:
                raise MediaError(f"no images ({' '.join(IMAGE_SUFFIXES)}) in the folder", path=self.path)
            first = cv2.imread(str(self._images[0]), cv2.IMREAD_COLOR)
            if first is None:
                raise MediaError("cannot decode the first image", path=self._images[0])
            self.size_wh = (int(first.shape[1]), int(first.shape[0]))
            self._count = len(self._images)
            return
        if not self.path.is_file():
            raise MediaError("video or image folder not found", path=self.path)
        self.kind = "video"
        cap = cv2.VideoCapture(str(self.path))
        if not cap.isOpened():
            cap.release()
            raise MediaError("cannot open as a video", path=self.path)
        self._cap = cap
        w = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH) or 0)
        h = int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT) or 0)
        n = cap.get(cv2.CAP_PROP_FRAME_COUNT)
        if w <= 0 or h <= 0:
            cap.release()
            self._cap = None
            raise MediaError("video reports no frame size", path=self.path)
        self.size_wh = (w, h)
        self._count = int(n) if np.isfinite(n) and n > 0 else self._count_by_reading()
        if self._count <= 0:
            self.close()
            raise MediaError("video holds no frames", path=self.path)

    def _count_by_reading(self) -> int:
        assert self._cap is not None
        n = 0
        while self._cap.grab():
            n += 1
        self._cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
        self._next = 0
        return n

    @property
    def fps(self) -> float | None:
        """Frame rate the video declares (None for image folders or when unknown)."""
        if self._cap is None:
            return None
        v = float(self._cap.get(cv2.CAP_PROP_FPS))
        return v if np.isfinite(v) and v > 0 else None

    def __len__(self) -> int:
        return self._count

    def read(self, t: int) -> np.ndarray | None:
        """Frame t as BGR uint8 (H, W, 3), or None if it cannot be had (the reason in
        ``last_issue``, the detail logged at DEBUG)."""
        self.last_issue = None
        if not 0 <= t < self._count:
            log.debug("%s: frame %d out of range 0..%d", self.path, t, self._count - 1)
            self.last_issue = ("no video frame", f"frame {t}, past the last {self._count - 1}")
            return None
        if self.kind == "images":
            img = cv2.imread(str(self._images[t]), cv2.IMREAD_COLOR)
            if img is None:
                log.debug("%s: cannot decode image", self._images[t])
                self.last_issue = ("undecodable image", self._images[t].name)
            return img
        if self._cap is None:
            raise MediaError("source is closed", path=self.path)
        if t < self._next:
            log.debug("%s: seeking back from %d to %d", self.path, self._next, t)
            self._cap.set(cv2.CAP_PROP_POS_FRAMES, t)
            self._next = t
        while self._next < t:  # skip forward without converting frames
            if not self._cap.grab():
                log.debug("%s: cannot reach frame %d (stream ended at %d)", self.path, t, self._next)
                self.last_issue = ("no video frame", f"frame {t}, the stream ended at {self._next}")
                return None
            self._next += 1
        ok, img = self._cap.read()
        self._next = t + 1
        if not ok or img is None:
            log.debug("%s: cannot decode frame %d", self.path, t)
            self.last_issue = ("undecodable video frame", f"frame {t}")
            return None
        return img

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None

    def __enter__(self) -> "FrameSource":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self) -> None:
        cap = getattr(self, "_cap", None)
        if cap is not None:
            cap.release()


def check_frame_counts(n_frames: int, n_keypoints: int, view: str) -> str | None:
    """A warning message when a view's video and keypoints disagree in length, else None.

    The pipeline uses the shorter; the message says so.
    """
    if int(n_frames) == int(n_keypoints):
        return None
    msg = (f"view {view}: video has {n_frames} frames but keypoints have {n_keypoints}; "
           f"using the first {min(n_frames, n_keypoints)}")
    log.warning(msg)
    return msg


def open_frames(paths: Mapping[str, Path], views: Sequence[str]) -> dict[str, FrameSource]:
    """One FrameSource per view that has a path (views without one are left out)."""
    out: dict[str, FrameSource] = {}
    try:
        for v in views:
            if v in paths:
                try:
                    out[v] = FrameSource(paths[v])
                except MediaError as exc:   # the config's field too: the file alone does not say which key
                    raise exc.naming(f"video.paths.{v}") from None
    except MediaError:
        for src in out.values():
            src.close()
        raise
    return out
