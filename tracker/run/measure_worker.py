"""The streaming pass's image work in a worker process beside the main one.

Decoding the videos, encoding the logged views' JPEGs and the image half of the measurement
(``stages.measure_images``: the hands' detection and stereo, the eyes) take about two thirds of
a frame's CPU time with hands mode, and most of it is Python under the interpreter lock, so a
thread cannot run it beside the solve, track and log stages (benchmarks/README.md, "Pipeline",
"A measuring process"). :class:`MeasureAhead` forks a child that runs them for frames
0 .. n_frames - 1 in order (reading ahead in its own thread, as ``run.prefetch`` does in this
process) and hands each frame back through a pipe: the keypoints, the frame's flags, the JPEGs,
the :class:`~tracker.run.stages.ImageMeasures` and the detections, with what the frame added to
the recording's input problems and the log records it emitted, so the parent
ends in the state it would have reached measuring the frames itself. The results are the same
bits: the child computes with the same code on the same inputs (tests/test_measure_worker.py).

Why fork: the child inherits the imported modules, the opened recording and the config at no
cost; a spawned interpreter needs 3-4 s to import and open them, longer than a short take. The
child touches only numpy, OpenCV (set to one thread) and numba's serial kernels, never the
Rerun SDK or the parent's threads; it freezes the inherited objects out of its garbage collector
and leaves with ``os._exit``, so nothing of the parent is finalised or flushed twice. Where the
platform cannot fork (``measurements.image_worker = "auto"``: Linux with 2 or more usable CPUs),
the frames are read in a thread (``run.prefetch``).

Failure handling: an error in the child is raised again in the parent at that frame; a parent
that stops early closes the pipe, and a child whose parent is gone (even SIGKILLed) fails its
next write and exits.
"""

from __future__ import annotations

import gc
import logging
import os
import pickle
import queue
import signal
import struct
import sys
import threading
import time
import traceback
import warnings
from typing import Callable, NamedTuple

from tracker.geometry import chain_solver
from tracker.run.cores import usable_cores
from tracker.run.prefetch import DEPTH, Prefetcher, ReadFrame
from tracker.run.recording import Recording
from tracker.run.stages import ImageMeasures, measure_images

log = logging.getLogger(__name__)

#: each message on a pipe (here and ``run.fork_map``): its pickle's length, then the pickle
HEADER = struct.Struct("<Q")
_inherited: list = []   # the child's references to what it must not finalise


class MeasuredFrame(NamedTuple):
    """One frame as the worker hands it over: the frame as read (``images`` empty: the parent
    needs only the JPEGs), its image measures and detections (``stages.measure_images``')."""

    read: ReadFrame
    image_measures: ImageMeasures
    detections: dict


def can_fork() -> bool:
    """Whether ``image_worker = "auto"`` forks here: Linux (fork is the safe, cheap start there)
    with at least 2 CPUs this process may use."""
    return sys.platform.startswith("linux") and hasattr(os, "fork") and usable_cores() >= 2


class _IssueLog(list):
    """Stands in for ``Recording.issues`` in the child: the (view, kind, where) of each ``add`` of one frame."""

    def add(self, view: str, kind: str, where: str) -> None:
        self.append((view, kind, where))


class _CountedReads:
    """The recording as the child's reader thread sees it: each frame's input problems kept by frame."""

    def __init__(self, rec: Recording) -> None:
        self.rec = rec
        self.issues: dict[int, list] = {}

    def read(self, t: int):
        self.rec.issues = _IssueLog()
        out = self.rec.read(t)
        self.issues[t] = self.rec.issues
        return out


class _Records(logging.Handler):
    """The child's log records, kept to be re-emitted by the parent (name, level, message)."""

    def __init__(self) -> None:
        super().__init__(logging.NOTSET)
        self.records: list[tuple[str, int, str]] = []

    def emit(self, record: logging.LogRecord) -> None:
        try:
            self.records.append((record.name, record.levelno, record.getMessage()))
        except Exception:  # noqa: BLE001 - a record that cannot be formatted is dropped, as logging does
            pass

    def take(self) -> list:
        out, self.records = self.records, []
        return out


def capture_logs() -> _Records:
    """In a forked child: the root logger's handlers replaced by one that keeps the records for
    the parent to say (the inherited handlers would write them beside the parent's)."""
    records = _Records()
    root = logging.getLogger()
    for h in list(root.handlers):
        root.removeHandler(h)
    root.addHandler(records)
    return records


def write_message(fd: int, obj) -> None:
    """``obj`` pickled onto the pipe ``fd`` as one message (raises OSError when nobody reads)."""
    data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    view = memoryview(HEADER.pack(len(data)) + data)
    while view:
        n = os.write(fd, view)
        view = view[n:]


def read_exact(fd: int, n: int) -> bytes | None:
    """``n`` bytes from the pipe ``fd``, or None when it closes first."""
    chunks, got = [], 0
    while got < n:
        b = os.read(fd, min(n - got, 1 << 20))
        if not b:
            return None
        chunks.append(b)
        got += len(b)
    return b"".join(chunks)


def read_message(fd: int):
    """One message :func:`write_message` wrote on the pipe ``fd``; EOFError when it closes first."""
    head = read_exact(fd, HEADER.size)
    body = read_exact(fd, HEADER.unpack(head)[0]) if head is not None else None
    if body is None:
        raise EOFError("the pipe closed before a whole message")
    return pickle.loads(body)


def single_cv_thread() -> int:
    """Set OpenCV to one thread before a fork; returns the thread count to restore afterwards.

    OpenCV's own thread pool does not survive a fork (its threads are not in the child, and a
    parallel call or a reconfiguration there waits for them forever): one thread in the parent
    while a child lives, so neither side uses the pool; the results do not depend on it, and the
    child is the parallelism."""
    import cv2

    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    return threads


def fork_child(work: Callable[[int], None], what: str | None) -> tuple[int, int]:
    """Fork a child that runs ``work(fd)`` (``fd``: the write end of a pipe) and exits; returns
    (the child's pid, the read end) in the parent. Call :func:`single_cv_thread` first.

    In the child: the inherited objects frozen out of the garbage collector (never collected nor
    finalised there), SIGINT ignored (the parent decides when to stop), SIGTERM the default, and
    ``os._exit`` at the end, so nothing of the parent is flushed twice. An exception from ``work``
    is said on stderr as ``what: traceback`` (``what`` None: silently; the parent sees the pipe close).
    """
    r, w = os.pipe()
    sys.stdout.flush()
    sys.stderr.flush()
    # a Ctrl-C reaches the whole process group: blocked in this thread across the fork, so the
    # child cannot take it before it ignores it (it raised in the child's own after-fork hooks)
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        with warnings.catch_warnings():
            # Python 3.12+ warns on any fork of a process with threads (the Rerun SDK's, this
            # package's reader); the child uses none of them (module docstring)
            warnings.simplefilter("ignore", DeprecationWarning)
            pid = os.fork()
    except BaseException:
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)
        raise
    if pid == 0:
        code = 1
        try:
            signal.signal(signal.SIGINT, signal.SIG_IGN)
            signal.signal(signal.SIGTERM, signal.SIG_DFL)
            signal.pthread_sigmask(signal.SIG_SETMASK, mask)
            os.close(r)
            gc.freeze()
            chain_solver.PARALLEL_ALLOWED = False   # numba's OpenMP threads are not in the child
            work(w)
            code = 0
        except BaseException:  # noqa: BLE001 - the child's own failure: the parent reports the end
            if what is not None:
                os.write(2, (f"{what}: " + traceback.format_exc()).encode())
        finally:
            os._exit(code)
    try:
        os.close(w)
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)   # a Ctrl-C that came meanwhile is raised here
    except BaseException:
        os.kill(pid, signal.SIGKILL)
        os.waitpid(pid, 0)
        os.close(r)
        raise
    return pid, r


def _child(rec: Recording, n_frames: int, encode, fd: int, depth: int) -> None:
    """The worker's whole life (in the forked child): frames 0 .. n_frames - 1 to ``fd``."""
    out: queue.Queue = queue.Queue(maxsize=max(1, depth))

    def send() -> None:   # pickling and writing beside the measuring; a closed pipe ends the child
        while True:
            item = out.get()
            try:
                write_message(fd, item)
            except OSError:   # the parent is gone or stopped reading
                os._exit(0)
            if item is None or item[0] in ("end", "error"):
                os._exit(0)

    from tracker.io.frames import open_frames

    # the child's own decoders: FFmpeg's decoding threads of the parent's captures do not exist
    # here, and a capture shares its file offset with the parent's (which are left untouched)
    vids = {v: p for v, p in rec.cfg.video.paths.items() if v in rec.frames}
    _inherited.append(rec.frames)   # never released here: releasing waits for those threads
    rec.frames = open_frames(vids, tuple(rec.frames))
    records = capture_logs()
    reads = _CountedReads(rec)
    threading.Thread(target=send, name="tracker-measure-send", daemon=True).start()
    t = -1
    try:
        with Prefetcher(reads, n_frames, encode, depth) as ahead:
            for t in range(n_frames):
                fr = ahead.get(t)
                dets: dict = {}
                t0 = time.perf_counter()
                im = measure_images(rec, t, fr.keypoints, fr.images, fr.flags, dets)
                dt = time.perf_counter() - t0
                frame = MeasuredFrame(ReadFrame(fr.keypoints, {}, fr.flags, fr.jpegs), im, dets)
                out.put(("frame", t, frame, reads.issues.pop(t, []), records.take(), dt))
            out.put(("end", dict(ahead.timings), records.take()))
    except BaseException as exc:  # noqa: BLE001 - handed to the parent, raised there at this frame
        try:
            pickle.loads(pickle.dumps(exc))
        except Exception:  # noqa: BLE001 - an exception that does not survive pickling goes as text
            exc = RuntimeError(f"image worker, frame {t}: {type(exc).__name__}: {exc}\n"
                               + "".join(traceback.format_exception(exc)))
        out.put(("error", t, exc, records.take()))
    threading.Event().wait()   # the sender exits the process once the last message is written


class MeasureAhead:
    """Frames 0 .. n_frames - 1 of ``rec`` read, JPEG-encoded and image-measured in a forked
    child; :meth:`get` them in order as :class:`MeasuredFrame`.

    Use as a context manager (or call :meth:`close`). ``timings`` (seconds, complete after the
    last frame): ``read`` and ``encode`` (the child's reader thread), ``measure`` (the child's
    image measures), ``wait`` (what :meth:`get` waited). The parent's ``rec`` gets each frame's
    input problems and ``frames_read`` as the frame is taken.
    """

    def __init__(self, rec: Recording, n_frames: int, encode: Callable[[dict], dict] | None,
                 depth: int = DEPTH) -> None:
        self.rec, self.n_frames, self._next, self._done = rec, n_frames, 0, False
        self.timings: dict[str, float] = {"read": 0.0, "encode": 0.0, "measure": 0.0, "wait": 0.0}
        self._cv_threads = single_cv_thread()   # restored by close, once the child is reaped
        self.pid, self._fd = fork_child(lambda w: _child(rec, n_frames, encode, w, depth), "image worker")

    def get(self, t: int) -> MeasuredFrame:
        """Frame ``t`` (taken in order, from 0)."""
        if t != self._next:
            raise ValueError(f"measured frames are taken in order: expected frame {self._next}, got {t}")
        t0 = time.perf_counter()
        msg = self._recv()
        self.timings["wait"] += time.perf_counter() - t0
        if msg[0] == "error":
            _, _, exc, recs = msg
            _reemit(recs)
            self._done = True
            raise exc
        _, tt, frame, issues, recs, dt = msg
        _reemit(recs)
        rec = self.rec
        for item in issues:
            rec.issues.add(*item)
        rec.frames_read = max(rec.frames_read, tt + 1)
        self.timings["measure"] += dt
        self._next += 1
        return frame

    def _recv(self):
        try:
            return read_message(self._fd)
        except EOFError:
            raise RuntimeError(f"the image worker (pid {self.pid}) ended before frame {self._next}") from None

    def _finish(self) -> None:
        """After the last frame: the child's reader timings (its last message)."""
        try:
            msg = self._recv()
        except (RuntimeError, OSError):
            return
        if msg[0] == "end":
            _, timings, recs = msg
            _reemit(recs)
            self.timings["read"] += timings.get("read", 0.0)
            self.timings["encode"] += timings.get("encode", 0.0)

    def close(self) -> None:
        """Stop the child (it ends on its own after the last frame) and reap it."""
        if self._next == self.n_frames and not self._done:
            self._finish()
        import cv2

        os.close(self._fd)   # a child still writing fails its write and exits
        deadline = time.monotonic() + 5.0
        while not os.waitpid(self.pid, os.WNOHANG)[0]:
            if time.monotonic() > deadline:
                os.kill(self.pid, signal.SIGKILL)
                os.waitpid(self.pid, 0)
                break
            time.sleep(0.005)
        cv2.setNumThreads(self._cv_threads)

    def __enter__(self) -> "MeasureAhead":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _reemit(records: list) -> None:
    for name, level, msg in records:
        lg = logging.getLogger(name)
        if lg.isEnabledFor(level):
            lg.log(level, "%s", msg)
