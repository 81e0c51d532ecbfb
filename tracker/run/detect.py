"""The detection stage: the person's body keypoints from the videos of ``[video.paths]``
(``keypoints.format = "detect"``, and ``tracker detect CONFIG`` for this step alone).

For each view used, the video (or image folder) is read frame by frame (``tracker.io.frames``),
the detector (``tracker.measure.pose_detector.PoseDetector``) finds the person, and the detections
are written once as OpenPose JSON beside the outputs (``tracker.io.detections``:
``<out_dir>/keypoints-detected/<name>/<view>/``). A later run whose manifest matches the video (its
path, size and modification time) and the detector reads them without detecting again. The run
then reads them as OpenPose BODY_25 (``tracker.io.keypoints.open_keypoints``).

The views to detect run one process each, as many at once as this process may use cores
(``run.cores.usable_cores``), spawned rather than forked (mediapipe's graph runs threads of its own);
one view, or one core, runs here. Progress: a status line on a terminal, redrawn at most 5 times a
second; off a terminal one notice line at least every ``NOTICE_EVERY_S``.

One person across the views (:func:`check_person`): once every view is detected (or reused), and
before the left/right check, the views' detections are checked against each other per frame
(``tracker.measure.person_check.check_views``). The person is the one seen consistently by the most
views (``video.person_boxes``: the one in those boxes, given to each boxed view's follower as its
start and to the check as the views the person's set must hold). A view-frame outside that set
whose detection is another person's is detected again (the frame decoded again, by the detector's
crop model: ``PoseDetector.detect_window``) in the crop around where the set's keypoints,
triangulated and projected, put the person; the crop's detection is kept if the check then puts the
view in the set, else the frame has nobody (missing keypoints, flagged ``no-keypoints:<view>``).
Those frames are written again with the detector's labels (their left/right record dropped: the
left/right check runs again) and listed in the manifest (``person_redetected``, ``person_dropped``).
Two views: one view cannot be triangulated into the other, so nothing says which of two that
disagree is wrong, and each view's own continuity is already the follower's: the frames where they
disagree are left as detected, listed (``person_disagree``) and said in one warning per view. The
check's record (``person_check``: its version, the views, the calibration,
``keypoints.min_confidence``, the boxes) makes a rerun with the same repeat nothing; the frames it
rewrote stay rewritten (a check with other views starts from them).

Left/right flips (:func:`repair_flips`): then the views' detections are checked together against the
calibration (``tracker.measure.lr_flips.repair_lr_flips``), and the frames where a view's left and
right labels are swapped are written again with the labels swapped back. Each view's manifest
records those frames (``lr_swapped``) and what the check was made with (``lr_repair``: its version,
the views, the calibration file's fingerprint, ``keypoints.min_confidence``); a run with the same
repeats nothing, one with other views or another calibration checks again from the detector's own
labels (the stored ones with the recorded swaps undone). The run flags those frames
``lr-swap:<view>`` (``run.recording``); ``tracker detect`` prints the count per view. No calibration
to read (``tracker detect`` before one exists): a warning, and neither check is made until a run
with the calibration.

Errors: a view without a video is a ``ConfigError``; a video that is missing, cannot be opened or
has no frame that decodes is one ``MediaError`` line naming the file and the config field
(``video.paths.<view>``). Frames that do not decode are written with nobody (read downstream as
missing keypoints, flagged ``no-keypoints:<view>``) and counted in one warning per view.
"""

from __future__ import annotations

import logging
import multiprocessing
import queue as queue_mod
import time
from concurrent.futures import FIRST_EXCEPTION, ProcessPoolExecutor, wait
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from tracker.errors import ConfigError, MediaError, TrackerError
from tracker.io import detections
from tracker.io.config import RecordingConfig
from tracker.measure.lr_flips import repair_lr_flips, swap_lr
from tracker.measure.person_check import MAX_VIEWS, check_views, predicted_box
from tracker.measure.pose_detector import PoseDetector, crop_window, native_stderr_quiet, nobody
from tracker.run.cores import usable_cores
from tracker.run.progress import StatusLine, notice

log = logging.getLogger(__name__)

#: off a terminal, a progress notice at least this often (seconds)
NOTICE_EVERY_S = 5.0
#: the detector a view is detected with (tests replace it); called with no argument
make_detector: Callable[[], PoseDetector] = PoseDetector
#: the left/right repair's version in the manifests (a change checks every view again)
LR_REPAIR_VERSION = 1
#: the cross-view person check's version in the manifests (a change checks every view again)
PERSON_CHECK_VERSION = 1


@dataclass(frozen=True)
class ViewDetection:
    """One view's detections: where, how many frames, in how many a person was found."""

    view: str
    folder: Path
    frames: int
    found: int
    undecodable: int = 0
    reused: bool = False
    seconds: float = 0.0
    cpu_s: float = 0.0
    #: the frames whose left and right labels were swapped back (``lr-swap:<view>``)
    lr_swapped: tuple[int, ...] = ()
    #: the frames whose detection was another person than the other views' and was detected again in
    #: the crop around the person they see; of them, those where the crop found nobody (missing)
    redetected: tuple[int, ...] = ()
    dropped: tuple[int, ...] = ()
    #: two views: the frames where the two disagree (left as they are)
    disagree: tuple[int, ...] = ()

    def line(self) -> str:
        how = "reused" if self.reused else f"detected in {self.seconds:.1f} s"
        bad = f", {self.undecodable} undecodable" if self.undecodable else ""
        lr = f", left/right swapped back in {len(self.lr_swapped)}" if self.lr_swapped else ""
        again = (f", another person's in {len(self.redetected)} (detected again, nobody in {len(self.dropped)})"
                 if self.redetected else "")
        odd = f", disagrees with the other view in {len(self.disagree)}" if self.disagree else ""
        return f"{self.view}: person in {self.found} of {self.frames} frames{bad}{again}{odd}{lr} ({how}): {self.folder}"


@dataclass(frozen=True)
class _Job:
    view: str
    video: str
    folder: str
    field: str
    fingerprint: dict
    frames: int   # as the video declares it (the progress's total)
    start_box: tuple[float, float, float, float] | None = None   # video.person_boxes.<view>


def detection_views(cfg: RecordingConfig) -> tuple[str, ...]:
    """The views to detect: the config's views (``keypoints.format = "detect"``: those of
    ``[video.paths]``), else every view with a video."""
    return tuple(cfg.views or cfg.video.paths)


def _expected(fingerprint: dict, start_box=None) -> dict:
    out = {"detector": PoseDetector.NAME, "model": detections.DETECTED_MODEL, "video": fingerprint}
    if start_box is not None:   # only when given: the detections made without one stay valid
        out["start_box"] = [float(b) for b in start_box]
    return out


def _plan(cfg: RecordingConfig, views: Sequence[str], out_dir: Path, force: bool
          ) -> tuple[list[_Job], dict[str, ViewDetection]]:
    """The views to detect (jobs) and those whose complete detections are reused."""
    from tracker.io.frames import FrameSource

    jobs: list[_Job] = []
    reused: dict[str, ViewDetection] = {}
    for v in views:
        field = f"video.paths.{v}"
        video = cfg.video.paths.get(v)
        if video is None:
            raise ConfigError(f'view {v!r} has no video to detect keypoints in (keypoints.format = "detect" '
                              'reads [video.paths])', path=cfg.source, field=field)
        video = Path(video)
        try:
            fp = detections.video_fingerprint(video)
        except FileNotFoundError:
            raise MediaError("video or image folder not found", path=video, field=field) from None
        except OSError as exc:
            raise MediaError(f"cannot read ({exc})", path=video, field=field) from None
        folder = detections.detection_folder(out_dir, cfg.name, v)
        box = cfg.video.person_boxes.get(v)
        if not force and detections.is_complete(folder, _expected(fp, box)):
            m = detections.read_manifest(folder) or {}
            reused[v] = ViewDetection(v, folder, int(m.get("frames", 0)), int(m.get("found", 0)),
                                      int(m.get("undecodable", 0)), reused=True)
            continue
        try:   # opened here too, so that a bad video is said before any detection starts
            with FrameSource(video) as src:
                n = len(src)
        except MediaError as exc:
            raise exc.naming(field) from None
        jobs.append(_Job(v, str(video), str(folder), field, fp, n, box))
    return jobs, reused


def _detect_view(job: _Job, report: Callable[[str, int, int], None]) -> ViewDetection:
    """Detect one view's video, write its frames and then its manifest."""
    from tracker.io.frames import FrameSource

    t0, c0 = time.perf_counter(), time.process_time()
    folder = Path(job.folder)
    try:
        src = FrameSource(job.video)
    except MediaError as exc:
        raise exc.naming(job.field) from None
    detections.clear(folder)   # a half-written set is never taken for a complete one
    n = len(src)
    issues: list[tuple[int, str]] = []
    stem = Path(job.video).stem if src.kind == "video" else job.view

    def frames():
        for t in range(n):
            img = src.read(t)
            if img is None:
                issues.append((t, (src.last_issue or ("unreadable frame", ""))[0]))
            yield img

    try:
        with native_stderr_quiet(), make_detector() as det:
            if job.start_box is not None:
                det.follow_from(job.start_box)
            uv, conf = det.detect_frames(frames(), on_frame=lambda t: report(job.view, t + 1, n))
            version = getattr(det, "version", "")
    finally:
        src.close()
    # a video that declares more frames than it holds: the missing tail is not written
    bad = {t for t, _ in issues}
    end = n
    while end > 0 and end - 1 in bad and dict(issues)[end - 1] == "no video frame":
        end -= 1
    if end == 0 or len(bad) >= n:
        raise MediaError("no frame could be decoded", path=job.video, field=job.field)
    uv, conf = uv[:end], conf[:end]
    undecodable = sum(1 for t in bad if t < end)
    found = int(sum(1 for t in range(end) if (conf[t] > 0).any()))
    detections.write_frames(folder, stem, uv, conf)
    detections.write_manifest(folder, {**_expected(job.fingerprint, job.start_box), "frames": end, "stem": stem, "found": found,
                                       "undecodable": undecodable, "mediapipe": version,
                                       "size_wh": list(src.size_wh), "lr_swapped": []})
    report(job.view, n, n)
    return ViewDetection(job.view, folder, end, found, undecodable, seconds=time.perf_counter() - t0,
                         cpu_s=time.process_time() - c0)


# --------------------------------------------------------------------------- worker processes

_QUEUE = None


def _init_worker(q) -> None:
    global _QUEUE
    _QUEUE = q
    try:
        import cv2

        cv2.setNumThreads(1)   # one core per process: the decoding's threads would compete
    except ImportError:  # pragma: no cover
        pass


def _worker(job: _Job) -> ViewDetection:
    last = [0.0]

    def report(view: str, done: int, total: int) -> None:
        now = time.perf_counter()
        if done >= total or now - last[0] >= 0.2:
            last[0] = now
            try:
                _QUEUE.put_nowait((view, done, total))
            except Exception:  # noqa: BLE001 - progress is never worth a failure
                pass

    return _detect_view(job, report)


class _Progress:
    """The stage's progress: per view frames done, shown as a status line or periodic notices."""

    def __init__(self, jobs: list[_Job], enabled: bool) -> None:
        self.done = {j.view: 0 for j in jobs}
        self.total = {j.view: j.frames for j in jobs}
        self.enabled = enabled
        self.line = StatusLine(enabled)
        self.t0 = self.last = time.perf_counter()

    def update(self, view: str, done: int, total: int) -> None:
        self.done[view], self.total[view] = done, total
        self.tick()

    def text(self) -> str:
        done, total = sum(self.done.values()), sum(self.total.values())
        fps = done / max(time.perf_counter() - self.t0, 1e-9)
        views = "  ".join(f"{v} {d}/{self.total[v] or '?'}" for v, d in self.done.items())
        return f"detecting keypoints: {done}/{total or '?'} frames {fps:5.1f} fps  {views}"

    def tick(self) -> None:
        """A redraw at most every 0.2 s on a terminal, else a notice every ``NOTICE_EVERY_S``."""
        now = time.perf_counter()
        if not self.enabled or now - self.last < (0.2 if self.line.enabled else NOTICE_EVERY_S):
            return
        self.last = now
        text = self.text()
        if not self.line.enabled:
            notice("%s", text)
        elif text != self.line.text:
            self.line.show(text)

    def close(self) -> None:
        if self.line.enabled:
            self.line.finish(self.text())


def _run_jobs(jobs: list[_Job], workers: int, prog: _Progress) -> list[ViewDetection]:
    if workers <= 1 or len(jobs) <= 1:
        return [_detect_view(j, prog.update) for j in jobs]
    ctx = multiprocessing.get_context("spawn")
    q = ctx.Queue()
    out: dict[str, ViewDetection] = {}
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_init_worker, initargs=(q,)) as ex:
        futures = {ex.submit(_worker, j): j for j in jobs}
        pending = set(futures)
        try:
            while pending:
                finished, pending = wait(pending, timeout=0.2, return_when=FIRST_EXCEPTION)
                while True:
                    try:
                        prog.update(*q.get_nowait())
                    except queue_mod.Empty:
                        break
                prog.tick()
                for f in finished:
                    out[futures[f].view] = f.result()   # a worker's error is raised here
        except BaseException:
            for f in pending:
                f.cancel()
            raise
    return [out[j.view] for j in jobs]


# --------------------------------------------------------------------------- left/right flips

def _lr_key(cfg: RecordingConfig, views: Sequence[str]) -> dict:
    """What a left/right check is made with (its manifest record): a change checks again."""
    try:
        calib = detections.video_fingerprint(cfg.cameras.calibration)
    except OSError:
        calib = {"path": str(cfg.cameras.calibration)}
    return {"version": LR_REPAIR_VERSION, "views": list(views), "calibration": calib,
            "min_confidence": float(cfg.keypoints.min_confidence)}


def _raw_views(found: dict[str, ViewDetection], manifests: dict[str, dict]
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The detector's own labels of every view: (V, T, 25, 2), (V, T, 25) (a shorter view padded
    unseen) and the (V, T) swaps recorded in the manifests, undone here."""
    T = max(d.frames for d in found.values())
    V = len(found)
    uv = np.full((V, T, detections.N_DETECTED, 2), np.nan)
    conf = np.zeros((V, T, detections.N_DETECTED))
    stored = np.zeros((V, T), dtype=bool)
    for i, (v, d) in enumerate(found.items()):
        m = manifests[v]
        uv[i, :d.frames], conf[i, :d.frames] = detections.read_frames(d.folder, m["stem"], d.frames)
        frames = [t for t in m.get("lr_swapped", []) if isinstance(t, int) and 0 <= t < d.frames]
        stored[i, frames] = True
    uv, conf = swap_lr(uv, conf, stored)
    return uv, conf, stored


def repair_flips(cfg: RecordingConfig, found: dict[str, ViewDetection], cameras: dict) -> dict[str, ViewDetection]:
    """Check the views' detections together for left/right flips and write the swapped frames again
    (module docstring); ``found`` again, each with its ``lr_swapped`` frames. ``cameras``: the
    calibration's, by view; views it lacks are not checked."""
    manifests = {v: detections.read_manifest(d.folder) or {} for v, d in found.items()}
    views = [v for v in found if v in cameras]
    key = _lr_key(cfg, views)
    if len(views) >= 2 and not all(manifests[v].get("lr_repair") == key for v in views):
        _repair_views(cfg, {v: found[v] for v in views}, manifests, [cameras[v] for v in views], key)
    out = {}
    for v, d in found.items():
        swapped = tuple(int(t) for t in manifests[v].get("lr_swapped", []))
        out[v] = replace(d, lr_swapped=swapped)
        if swapped:
            log.info("%s: left/right labels swapped back in %d of %d frames (flagged lr-swap:%s)",
                     v, len(swapped), d.frames, v)
    return out


def _repair_views(cfg: RecordingConfig, found: dict[str, ViewDetection], manifests: dict[str, dict],
                  cameras: list, key: dict) -> None:
    """Repair from the detector's own labels; rewrite the frames whose labels change and update
    ``manifests`` (on disk: removed before the frames are rewritten, written again after)."""
    uv, conf, stored = _raw_views(found, manifests)
    rep = repair_lr_flips(cameras, uv, conf, min_confidence=cfg.keypoints.min_confidence)
    for i, (v, d) in enumerate(found.items()):
        new = rep.swapped[i, :d.frames]
        changed = np.flatnonzero(new != stored[i, :d.frames])
        if changed.size:   # the manifest goes first: an interrupted rewrite is detected again
            detections.rewrite_frames(d.folder, manifests[v]["stem"], rep.uv[i], rep.conf[i], changed)
        manifests[v] = {**manifests[v], "lr_swapped": np.flatnonzero(new).tolist(), "lr_repair": key}
        manifests[v].pop("manifest", None)
        detections.write_manifest(d.folder, manifests[v])


# --------------------------------------------------------------------------- one person across the views

def check_person(cfg: RecordingConfig, found: dict[str, ViewDetection], cameras: dict) -> dict[str, ViewDetection]:
    """Check that the views follow one person and detect again the frames of a view that follows
    another (module docstring); ``found`` again, with the frames re-detected, dropped or disagreeing.
    ``cameras``: the calibration's, by view; views it lacks are not checked."""
    manifests = {v: detections.read_manifest(d.folder) or {} for v, d in found.items()}
    views = [v for v in found if v in cameras]
    key = {**_lr_key(cfg, views), "version": PERSON_CHECK_VERSION,
           "person_boxes": {v: list(b) for v, b in cfg.video.person_boxes.items() if v in views}}
    if len(views) > MAX_VIEWS:
        log.warning("%d views: the person is checked across at most %d; not checked", len(views), MAX_VIEWS)
    elif len(views) >= 2 and not all(manifests[v].get("person_check") == key for v in views):
        _check_person_views(cfg, {v: found[v] for v in views}, manifests, [cameras[v] for v in views], key)
    out = {}
    for v, d in found.items():
        m = manifests[v]
        out[v] = replace(d, found=int(m.get("found", d.found)),
                         **{k: tuple(int(t) for t in m.get(f"person_{k}", [])) for k in ("redetected", "dropped",
                                                                                          "disagree")})
        if out[v].redetected:
            log.info("%s: another person than the other views' in %d of %d frames, detected again around theirs "
                     "(nobody found in %d)", v, len(out[v].redetected), d.frames, len(out[v].dropped))
        if out[v].disagree:
            log.warning("%s: the two views see different people in %d of %d frames (two views cannot say which; "
                        "left as detected)", v, len(out[v].disagree), d.frames)
    return out


def _check_person_views(cfg: RecordingConfig, found: dict[str, ViewDetection], manifests: dict[str, dict],
                        cameras: list, key: dict) -> None:
    """The check on the detector's own labels; the re-detected frames written (raw labels, their left/right
    record removed and the left/right check made again) and ``manifests`` updated (on disk too)."""
    names = list(found)
    uv, conf, stored = _raw_views(found, manifests)
    mc = cfg.keypoints.min_confidence
    anchors = np.array([v in cfg.video.person_boxes for v in names])
    pv = check_views(cameras, uv, conf, min_confidence=mc, anchors=anchors)
    redone: dict[int, tuple[list[int], list[int]]] = {}
    disagree: dict[int, list[int]] = {}
    if len(names) == 2:
        with np.errstate(invalid="ignore"):
            odd = np.isfinite(pv.distance_px[:, 0, 1]) & (pv.distance_px[:, 0, 1] > pv.limit_px[:, 0, 1])
        disagree = {0: np.flatnonzero(odd).tolist(), 1: np.flatnonzero(odd).tolist()}
    else:
        for i, v in enumerate(names):
            frames = np.flatnonzero(pv.inconsistent[:found[v].frames, i])
            if frames.size:
                redone[i] = _detect_again(cfg, v, cameras, uv, conf, pv.person, i, frames, anchors)
    for i, (v, d) in enumerate(found.items()):
        m = dict(manifests[v])
        m.pop("manifest", None)
        redetected, dropped = redone.get(i, ([], []))
        if redetected:   # the manifest goes first (rewrite_frames): an interrupted rewrite is detected again
            detections.rewrite_frames(d.folder, m["stem"], uv[i], conf[i], redetected)
            m["lr_swapped"] = [t for t in m.get("lr_swapped", []) if t not in set(redetected)]
            m.pop("lr_repair", None)   # the new frames' labels are the detector's: checked again
            m["found"] = int(sum(1 for t in range(d.frames) if (conf[i, t] > 0).any()))
        m.update(person_check=key, person_redetected=redetected, person_dropped=dropped,
                 person_disagree=disagree.get(i, []))
        manifests[v] = m
        detections.write_manifest(d.folder, m)


def _detect_again(cfg: RecordingConfig, view: str, cameras: list, uv: np.ndarray, conf: np.ndarray,
                  person: np.ndarray, i: int, frames: np.ndarray, anchors: np.ndarray) -> tuple[list[int], list[int]]:
    """Detect view i's ``frames`` again in the crop around the person the other views see (their
    keypoints triangulated and projected, ``person_check.predicted_box``); ``uv``, ``conf`` (V, T, 25, ...)
    updated in place: the crop's detection if it is the others' person, else nobody. The frames
    detected again and, of them, those left with nobody."""
    from tracker.io.frames import FrameSource

    mc = cfg.keypoints.min_confidence
    dropped: list[int] = []
    with FrameSource(cfg.video.paths[view]) as src, native_stderr_quiet(), make_detector() as det:
        for t in frames.tolist():
            others = np.flatnonzero(person[t]).tolist()
            box = predicted_box(cameras, uv[:, t], conf[:, t], others, i, min_confidence=mc)
            img = src.read(t)
            window = None if box is None or img is None else crop_window(box, img.shape[1], img.shape[0])
            new = det.detect_window(img, window) if window is not None else nobody()
            trial_uv, trial_conf = uv[:, t:t + 1].copy(), conf[:, t:t + 1].copy()
            trial_uv[i, 0], trial_conf[i, 0] = new
            again = check_views(cameras, trial_uv, trial_conf, min_confidence=mc, anchors=anchors)
            if not again.person[0, i]:
                new = nobody()
                dropped.append(t)
            uv[i, t], conf[i, t] = new
    return frames.tolist(), dropped


def ensure_detected(cfg: RecordingConfig, views: Sequence[str] | None = None, *, out_dir: str | Path | None = None,
                    progress: bool = False, workers: int | None = None, force: bool = False,
                    cameras: dict | None = None) -> dict[str, ViewDetection]:
    """Detect the views whose complete detections are not on disk, then repair their left/right flips
    (:func:`repair_flips`); {view: ViewDetection}, in view order.

    Parameters
    ----------
    views : the views (default :func:`detection_views`).
    out_dir : the outputs' folder (default ``RecordingConfig.outputs_dir``); the detections go to
        ``out_dir/keypoints-detected/<name>/<view>``.
    progress : show progress (a status line on a terminal, notices otherwise).
    workers : processes at most (default: the usable cores); 1 runs every view here.
    force : detect again even where a complete set exists.
    cameras : the calibration's cameras (default: ``cfg.load_cameras()``), for the left/right repair.
    """
    views = tuple(views) if views is not None else detection_views(cfg)
    if not views:
        raise ConfigError("no view has a video to detect keypoints in", path=cfg.source, field="video.paths")
    out_dir = Path(out_dir) if out_dir is not None else cfg.outputs_dir
    jobs, reused = _plan(cfg, views, out_dir, force)
    done: dict[str, ViewDetection] = dict(reused)
    if jobs:
        n_workers = min(len(jobs), workers if workers is not None else usable_cores())
        if progress:
            notice("detecting keypoints in %d video%s (%s), %d process%s", len(jobs), "s" * (len(jobs) > 1),
                   ", ".join(j.view for j in jobs), max(1, n_workers), "es" * (n_workers > 1))
        prog = _Progress(jobs, progress)
        try:
            for r in _run_jobs(jobs, n_workers, prog):
                done[r.view] = r
        finally:
            prog.close()
    if cameras is None:
        try:
            cameras = cfg.load_cameras()
        except TrackerError as exc:
            log.warning("one person not checked across the views, left/right flips not repaired (%s); a run with "
                        "the calibration does it", exc)
            cameras = {}
    done = check_person(cfg, {v: done[v] for v in views}, cameras)
    done = repair_flips(cfg, done, cameras)
    for v in views:
        r = done[v]
        if r.undecodable:
            log.warning("%s: %d of %d frames of the video could not be decoded (read as nobody)",
                        v, r.undecodable, r.frames)
        if r.found < r.frames:
            log.info("%s: no person found in %d of %d frames", v, r.frames - r.found, r.frames)
    return {v: done[v] for v in views}


def command(args) -> int:
    """``tracker detect CONFIG``: the detection step alone."""
    from tracker.io.config import load_config

    cfg = load_config(args.config, args.set)
    if cfg.keypoints.format != "detect":
        notice('keypoints.format is "%s": tracker run reads those keypoints; set keypoints.format = "detect" to '
               "use the ones detected here", cfg.keypoints.format)
    views = [v for v in detection_views(cfg) if v in cfg.video.paths]
    skipped = [v for v in detection_views(cfg) if v not in cfg.video.paths]
    if cfg.keypoints.format != "detect" and skipped:
        notice("no video for %s: not detected", ", ".join(skipped))
    found = ensure_detected(cfg, views, out_dir=args.out_dir, progress=not args.no_progress, force=args.force)
    for r in found.values():
        print(r.line())
    return 0
