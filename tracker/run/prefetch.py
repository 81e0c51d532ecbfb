"""Read a recording's frames ahead of the streaming pass, in a background thread.

Decoding the videos (``cv2.VideoCapture.read``) and encoding the logged views' JPEGs
(``cv2.imencode``) release the interpreter lock, so a reader thread runs them beside the main
thread's measuring and solving (2 cores: benchmarks/README.md, "Pipeline"). The thread reads the
frames in order, exactly as the main thread would (``Recording.read``: the same keypoints,
images, flags and counted input problems), and hands them over through a short queue. A read
that raises (e.g. a keypoint file that cannot be read) is raised again in the main thread at
that frame. ``run.stream`` reads ahead only when the recording has frames to decode: keypoints
alone are parsed under the interpreter lock, where a thread adds only its overhead.
"""

from __future__ import annotations

import queue
import threading
import time
from typing import Callable, NamedTuple

import cv2

from tracker.review.drawing import logged_image_size
from tracker.run.recording import Recording

#: frames read ahead at most: 8 frames of 2 views of 640x480 hold about 15 MB
DEPTH = 8


class ReadFrame(NamedTuple):
    """One frame as read: keypoints per view (uv (9, 2) px, conf (9,)), BGR images per view
    (None: unreadable), the frame's input flags, and JPEG bytes per logged view (None: failed)."""

    keypoints: dict
    images: dict
    flags: list[str]
    jpegs: dict


def jpeg_encoder(views: list[str], quality: int, max_px: int = 0) -> Callable[[dict], dict]:
    """A function (images per view -> JPEG bytes per view of ``views``) at ``quality`` (0-100),
    each image first downscaled (area interpolation) to its longest side at most ``max_px`` pixels
    (``output.max_image_px``, ``review.drawing.logged_image_size``; 0 = full size). Only the
    recording's copy is scaled: the images measured are the ones passed in, untouched."""
    params = [int(cv2.IMWRITE_JPEG_QUALITY), int(quality)]

    def encode(images: dict) -> dict:
        out = {}
        for v in views:
            img = images.get(v)
            if img is not None:
                size = logged_image_size((img.shape[1], img.shape[0]), max_px)
                if size != (img.shape[1], img.shape[0]):
                    img = cv2.resize(img, size, interpolation=cv2.INTER_AREA)   # the array passed in is kept
                ok, buf = cv2.imencode(".jpg", img, params)
                out[v] = buf.tobytes() if ok else None
        return out

    return encode


def read_frame(rec: Recording, t: int, encode: Callable[[dict], dict] | None,
               timings: dict | None = None) -> ReadFrame:
    """Frame ``t`` read in this thread (``encode``: the JPEG encoder, or None for no JPEGs);
    adds the seconds spent to ``timings["read"]`` and ``timings["encode"]`` when given."""
    t0 = time.perf_counter()
    kp, imgs, flags = rec.read(t)
    t1 = time.perf_counter()
    jpegs = encode(imgs) if encode is not None else {}
    if timings is not None:
        timings["read"] = timings.get("read", 0.0) + t1 - t0
        timings["encode"] = timings.get("encode", 0.0) + time.perf_counter() - t1
    return ReadFrame(kp, imgs, flags, jpegs)


class Prefetcher:
    """Frames 0 .. n_frames - 1 of ``rec``, read ahead in a thread; :meth:`get` them in order.

    Use as a context manager (or call :meth:`close`): the thread is stopped and joined before the
    recording's sources are closed. ``timings`` (seconds, complete after :meth:`close`): ``read``
    and ``encode``, the thread's own time reading and encoding; ``wait``, the time :meth:`get`
    waited for a frame (what reading costs the caller).
    """

    def __init__(self, rec: Recording, n_frames: int, encode: Callable[[dict], dict] | None,
                 depth: int = DEPTH) -> None:
        self._q: queue.Queue = queue.Queue(maxsize=max(1, depth))
        self._stop = threading.Event()
        self._next = 0
        self.timings: dict[str, float] = {"read": 0.0, "encode": 0.0, "wait": 0.0}
        self._thread = threading.Thread(target=self._work, args=(rec, n_frames, encode), name="tracker-read",
                                        daemon=True)
        self._thread.start()

    def _put(self, item) -> bool:
        while not self._stop.is_set():
            try:
                self._q.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def _work(self, rec: Recording, n_frames: int, encode) -> None:
        for t in range(n_frames):
            if self._stop.is_set():
                return
            try:
                item = read_frame(rec, t, encode, self.timings)
            except BaseException as exc:  # noqa: BLE001 - handed to the main thread, raised there
                self._put(exc)
                return
            if not self._put(item):
                return

    def get(self, t: int) -> ReadFrame:
        """Frame ``t`` (frames are taken in order, from 0)."""
        if t != self._next:
            raise ValueError(f"prefetched frames are taken in order: expected frame {self._next}, got {t}")
        t0 = time.perf_counter()
        item = self._q.get()
        self.timings["wait"] += time.perf_counter() - t0
        self._next += 1
        if isinstance(item, BaseException):
            raise item
        return item

    def close(self) -> None:
        """Stop reading ahead and wait for the thread."""
        self._stop.set()
        self._thread.join()

    def __enter__(self) -> "Prefetcher":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
