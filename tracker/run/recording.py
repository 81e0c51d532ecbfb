"""A recording's opened inputs: cameras, keypoint sequences and frame sources, with their warnings.

Problems found when opening are warned at once; per-frame problems (no people, a missing or bad
keypoint file, an undecodable frame) are counted per view and kind (:class:`InputIssues`) and
reported as one line each at the end of the streaming pass, the per-frame detail at DEBUG.
"""

from __future__ import annotations

import logging
import time
from dataclasses import replace

import numpy as np

from tracker.errors import ConfigError, KeypointsError, MediaError
from tracker.geometry.camera import Camera, cameras_up, nearest_axis
from tracker.io.config import RecordingConfig
from tracker.io.keypoints import N_KEYPOINTS, empty_record
from tracker.measure.lr_flips import find_lr_flips, mirror_permutation
from tracker.run.progress import notice
from tracker.run.verdict import TWO_VIEW_SHARE, two_view_share

log = logging.getLogger(__name__)


class InputIssues:
    """Per-frame input problems counted by view and kind, reported as one line each.

    ``add(view, kind, where)`` per frame and problem; :meth:`lines` gives, in order of first
    appearance, ``"cam_01: no people in 100 of 100 frames (first: cam01.0000.json)"``.
    """

    def __init__(self) -> None:
        self._seen: dict[tuple[str, str], list] = {}

    def add(self, view: str, kind: str, where: str) -> None:
        entry = self._seen.get((view, kind))
        if entry is None:
            self._seen[(view, kind)] = [1, where]
        else:
            entry[0] += 1

    def __bool__(self) -> bool:
        return bool(self._seen)

    def lines(self, n_frames: int) -> list[str]:
        """One line per view and kind; ``n_frames``: the frames read."""
        return [f"{v}: {k} in {c} of {n_frames} frames (first: {w})" for (v, k), (c, w) in self._seen.items()]


#: the left/right pairs of ``io.keypoints.KEYPOINT_NAMES`` (wrists, elbows, shoulders, eyes), the
#: arm joints' of them that decide a flip, and the labels' permutation a flip applies
KP_LR_PAIRS: tuple[tuple[int, int], ...] = ((0, 5), (1, 4), (2, 3), (6, 7))
KP_DECIDE_PAIRS: tuple[tuple[int, int], ...] = ((0, 5), (1, 4), (2, 3))
KP_MIRROR = mirror_permutation(N_KEYPOINTS, KP_LR_PAIRS)
#: a video (or a reference TRC) whose declared frame rate differs from the config's fps by more than this
#: share is said
FPS_TOLERANCE = 0.01
#: the input issue of a frame whose keypoints are all unseen without a reason of the source's own
NO_CONFIDENT_KEYPOINT = "no keypoint at keypoints.min_confidence or above (none listed, or all below it)"
#: frames x views from which the flip check says what it is doing (a few seconds of reading)
FLIPS_NOTICE_READS = 20_000


def read_all_keypoints(keypoints: dict, views: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray]:
    """Every frame of the views' keypoint sequences (``read_safe(t)`` -> ((9, 2) px, (9,) confidence,
    error), ``KEYPOINT_NAMES`` order) as (V, T, 9, 2) raw pixels (NaN unseen or unreadable) and
    (V, T, 9) confidences. The sequences are read once here, then set back (``reset``: a reader that
    follows one subject acquires again), so the streaming pass reads them as if first."""
    T = max(len(keypoints[v]) for v in views)
    if T * len(views) >= FLIPS_NOTICE_READS:   # about 0.2 ms a frame and view for OpenPose JSON
        notice("reading %d frames of %d views' keypoints (left/right flips, the measurement mode) ...", T, len(views))
    uv = np.full((len(views), T, N_KEYPOINTS, 2), np.nan)
    conf = np.zeros((len(views), T, N_KEYPOINTS))
    for i, v in enumerate(views):
        src = keypoints[v]
        for t in range(len(src)):
            u, c, err = src.read_safe(t)
            if not err:
                uv[i, t], conf[i, t] = u, c
        if hasattr(src, "reset"):
            src.reset()
    return uv, conf


def auto_joints(uv: np.ndarray) -> tuple[str, float]:
    """``measurements.joints = "auto"``'s mode from the views' keypoints ``uv`` (V, T, 9, 2) raw
    pixels (NaN unseen): "all-views" when two views or more see at least ``verdict.TWO_VIEW_SHARE`` of
    the elbows and shoulders seen at all (:func:`verdict.two_view_share`), else "primary"; and that
    share. On every rig measured, all-views had the lower median and worst decile
    (benchmarks/README.md, "Session 15")."""
    share = two_view_share(np.moveaxis(uv, 0, 1))   # the elbows and shoulders: 1-4 in both joint orders
    return ("all-views" if uv.shape[0] >= 2 and share >= TWO_VIEW_SHARE else "primary"), share


#: at least this many confident keypoints of a view, all within 1 px of its image's origin, are in
#: normalised image coordinates (OpenPose's --keypoint_scale 3: [0, 1], 4: [-1, 1]), not raw pixels
NORMALISED_MIN_POINTS = 10


def check_pixel_units(uv: np.ndarray, cameras: dict, views: tuple[str, ...], cfg: RecordingConfig) -> None:
    """Raise KeypointsError for a view whose keypoints ``uv`` (V, T, 9, 2; NaN unseen) all lie within
    [-1, 1] px on an image of its calibration's size: normalised coordinates, which tracked in silence
    to a 'person of 0 cm' (all-views) or nothing (primary)."""
    for i, v in enumerate(views):
        pts = uv[i][np.isfinite(uv[i]).all(axis=-1)]
        w, h = cameras[v].size_wh
        if len(pts) >= NORMALISED_MIN_POINTS and min(w, h) > 2 and float(np.abs(pts).max()) <= 1.0:
            csv = cfg.keypoints.format == "csv"
            where = cfg.keypoints.csv if csv else cfg.keypoints.paths.get(v)
            raise KeypointsError(f"every keypoint lies within [-1, 1] of a {w:g} x {h:g} px image: normalised "
                                 "coordinates (OpenPose --keypoint_scale 3 or 4)? the keypoints must be raw pixels",
                                 path=where, field="keypoints.csv" if csv else f"keypoints.paths.{v}")


def model_doubts(cfg: RecordingConfig, keypoints: dict, views: tuple[str, ...]) -> list[str]:
    """The OpenPose folders whose files look like another model than ``keypoints.model``
    (``OpenPoseSequence.model_doubt``), one line each, logged."""
    out = []
    for v in views if cfg.keypoints.format == "openpose" else ():
        doubt = keypoints[v].model_doubt()
        if doubt:
            out.append(f"{cfg.keypoints.paths[v]}: {doubt}")
            log.warning(out[-1])
    return out


def resolve_joints(cfg: RecordingConfig, uv: np.ndarray | None) -> tuple[RecordingConfig, str]:
    """``measurements.joints = "auto"`` resolved on the views' keypoints ``uv`` (:func:`read_all_keypoints`'s
    pixels): the config holding the chosen mode and the line saying why; ``(cfg, "")`` when the config chose."""
    if cfg.measurements.joints != "auto":
        return cfg, ""
    mode, share = auto_joints(uv)
    note = (f'measurements.joints = "auto": {mode} (two or more views see '
            f"{100 * share:.0f} % of the elbows and shoulders seen)")
    log.info("%s", note)
    return replace(cfg, measurements=replace(cfg.measurements, joints=mode)), note


def rate_differs(rate: float | None, fps: float) -> bool:
    """A declared frame rate (Hz; None: none) more than ``FPS_TOLERANCE`` from the config's ``fps``."""
    return bool(rate) and abs(rate - fps) > FPS_TOLERANCE * fps


def reference_rate_warning(cfg: RecordingConfig) -> str:
    """A line when the reference TRC's ``DataRate`` is not the config's fps (a mocap system's rate: its
    rows are still compared with the frames one to one), else ""."""
    path = cfg.reference.path
    if path is None or path.suffix.lower() != ".trc":
        return ""
    from tracker.io.reference import trc_data_rate

    rate = trc_data_rate(path)
    if not rate_differs(rate, cfg.fps):
        return ""
    return (f"{path}: the reference's DataRate is {rate:g} Hz, the config's fps {cfg.fps:g}: its rows are compared "
            "with the recording's frames one to one (reference.path)")


#: the cameras' averaged image-up more than this far from the world's +Z: the world is not Z-up
UP_AXIS_MAX_DEG = 60.0
#: ... and within this of another world axis (signed): that axis is the world's up. A calibration in
#: a camera's own frame is within a few degrees of its -Y (the other cameras' relative turn,
#: averaged); a rig pitched steeply down is not, and keeps +Z with the warning
UP_AXIS_SNAP_DEG = 10.0


def up_axis_of(cameras: list[Camera]) -> tuple[str, str]:
    """The world's up axis that the .rrd's 3D view, the exports' ``up_axis`` and the TRC's axes take,
    and a line when it is not +Z ("" otherwise). +Z unless the cameras' images' up, averaged, is more
    than ``UP_AXIS_MAX_DEG`` from it; then the signed axis within ``UP_AXIS_SNAP_DEG`` of that up (an
    OpenCV stereo file's world is its first camera's frame: -Y), or +Z with a warning when none is."""
    up = cameras_up(cameras)
    if float(np.degrees(np.arccos(np.clip(up[2], -1.0, 1.0)))) <= UP_AXIS_MAX_DEG:
        return "+Z", ""
    axis, off_deg = nearest_axis(up)
    if off_deg <= UP_AXIS_SNAP_DEG:
        return axis, (f"the world's up is {axis}, as the cameras stand (their images' up, averaged): the .rrd's "
                      "3D view, the exports' up_axis and the TRC's axes take it")
    return "+Z", (f"the cameras stand as if the world's up were {axis} (their images' up, averaged, "
                  f"{off_deg:.0f} deg off it), but the .rrd's 3D view, the exports' up_axis and the TRC's axes "
                  "take +Z as up")


def find_source_flips(uv: np.ndarray, conf: np.ndarray, cameras: list, views: tuple[str, ...],
                      min_confidence: float) -> dict[str, frozenset]:
    """The frames (per view) whose left and right labels a keypoint source has swapped, found over
    the whole take by ``measure.lr_flips.find_lr_flips`` (three views or more: each against the
    others' triangulation; two: their agreement and each view's continuity); {} with one view.

    uv, conf : :func:`read_all_keypoints` of the views."""
    if len(views) < 2:
        return {}
    t0 = time.perf_counter()
    swapped, _ = find_lr_flips(cameras, uv, conf, min_confidence=min_confidence, decide=KP_DECIDE_PAIRS)
    out = {v: frozenset(int(t) for t in np.flatnonzero(swapped[i])) for i, v in enumerate(views)}
    log.debug("left/right flips checked in %.2f s: %s", time.perf_counter() - t0,
              {v: len(f) for v, f in out.items()})
    return {v: f for v, f in out.items() if f}


class Recording:
    """Opened inputs of a recording: cameras, keypoint sequences, optional frame sources."""

    def __init__(self, cfg: RecordingConfig, *, need_images: bool, out_dir=None, progress: bool = False) -> None:
        """``out_dir`` (``keypoints.format = "detect"``): the outputs' folder, where the detections are
        written and reused (default ``RecordingConfig.outputs_dir``); ``progress``: the detection's."""
        from tracker.io.frames import open_frames
        from tracker.io.keypoints import open_keypoints

        self.cfg = cfg
        self.cameras = cfg.load_cameras()
        self.views = tuple(cfg.views) or tuple(self.cameras)
        for v in (cfg.cameras.primary, cfg.cameras.stereo, *self.views):
            if v not in self.cameras:
                raise ConfigError(f"camera {v!r} is not in the calibration {cfg.cameras.calibration}",
                                  path=cfg.source, field="cameras")
        folders = None
        self.detections: dict = {}   # {view: run.detect.ViewDetection} (format detect)
        if cfg.keypoints.format == "detect":   # detected once, then read as OpenPose JSON
            from tracker.run.detect import ensure_detected

            self.detections = ensure_detected(cfg, self.views, out_dir=out_dir, progress=progress,
                                              cameras=self.cameras)
            folders = {v: d.folder for v, d in self.detections.items()}
        self.keypoints = open_keypoints(cfg.keypoints, self.views, folders=folders)
        self.warnings: list[str] = model_doubts(cfg, self.keypoints, self.views)
        # the frames whose left/right labels are swapped back, flagged lr-swap:<view>: the detection stage
        # stored them swapped back; any other source's are found across the views now, swapped as read
        self.swap_on_read = cfg.keypoints.format != "detect"
        auto = cfg.measurements.joints == "auto"
        every = (read_all_keypoints(self.keypoints, self.views)
                 if auto or (self.swap_on_read and len(self.views) >= 2) else None)
        if every is not None:
            check_pixel_units(every[0], self.cameras, self.views, cfg)
        self.lr_swapped = (find_source_flips(*every, [self.cameras[v] for v in self.views], self.views,
                                             cfg.keypoints.min_confidence) if self.swap_on_read and every is not None else
                           {v: frozenset(d.lr_swapped) for v, d in self.detections.items() if d.lr_swapped})
        # the recording's ``cfg`` holds the mode "auto" chose, which every stage reads; ``joints_note`` says why
        cfg, self.joints_note = resolve_joints(cfg, every[0] if auto else None)
        self.cfg = cfg
        # a view that stops early does not end the run: its later frames are unseen and flagged
        self.n_frames = max(len(s) for s in self.keypoints.values())
        lens = {v: len(s) for v, s in self.keypoints.items()}
        if len(set(lens.values())) > 1:
            self.warnings.append(f"views have different keypoint frame counts {lens}; running {self.n_frames} "
                                 "frames, a view's frames past its end are unseen")
            log.warning(self.warnings[-1])
        #: the world's up axis (``up_axis_of``): the .rrd's, the exports' and the TRC's
        self.up_axis, up = up_axis_of(list(self.cameras.values()))
        if up and self.up_axis == "+Z":
            self.warnings.append(up)
            log.warning("%s: %s", cfg.cameras.calibration, up)
        elif up:
            log.info("%s: %s", cfg.cameras.calibration, up)
        rate_line = reference_rate_warning(cfg)
        if rate_line:
            self.warnings.append(rate_line)
            log.warning(rate_line)
        self.issues = InputIssues()
        self.frames_read = 0
        # the hands' depth (``stages.hands_setup``: the pair's rectification and the settings, built on first use)
        self.hands_setup: tuple | None = None
        self.frames = {}
        if need_images and cfg.video.paths:
            # only the primary and stereo views' images are used (detection, the recording)
            pair = (cfg.cameras.primary, cfg.cameras.stereo)
            vids = {v: p for v, p in cfg.video.paths.items() if v in pair}
            self.frames = open_frames(vids, tuple(vids))
            self._check_videos(self.frames, lens)
        # the videos whose images are not read: a size that does not match the calibration is still said
        unread = tuple(v for v in self.views if v in cfg.video.paths and v not in self.frames)
        if unread:
            try:
                seen = open_frames(cfg.video.paths, unread)
            except MediaError as exc:   # not needed by this run: said, not fatal
                self.warnings.append(f"{exc}; its image size is not checked")
                log.warning(self.warnings[-1])
                seen = {}
            try:
                self._check_videos(seen, lens, counts=False)
            finally:
                for src in seen.values():
                    src.close()

    def _check_videos(self, sources: dict, lens: dict[str, int], counts: bool = True) -> None:
        """Each video's image size against the calibration's and (``counts``: its images are read) its
        frame count against its keypoints' (logged, and kept in ``warnings``)."""
        from tracker.io.calibration import check_image_size
        from tracker.io.frames import check_frame_counts

        for v, src in sources.items():
            msg = check_frame_counts(len(src), lens[v], v) if counts else None
            if msg:
                self.warnings.append(msg)
            msg = check_image_size(self.cameras[v], src.size_wh, src.path if hasattr(src, "path") else v)
            if msg:
                self.warnings.append(msg)  # already logged by check_image_size
            fps = getattr(src, "fps", None)
            if rate_differs(fps, self.cfg.fps):
                self.warnings.append(f"{getattr(src, 'path', v)}: the video declares {fps:g} fps, the config's fps is "
                                     f"{self.cfg.fps:g}: time_s and the motion model use the config's")
                log.warning(self.warnings[-1])

    def read(self, t: int) -> tuple[dict, dict, list[str]]:
        """Frame ``t``'s keypoints per view ((9, 2) px, (9,) confidence), images per view (None:
        unreadable) and the frame's input flags (a view ended, bad or empty keypoints, left/right
        labels swapped back, bad frame)."""
        frame_flags: list[str] = []
        kp = {}
        self.frames_read = max(self.frames_read, t + 1)
        for v in self.views:
            src = self.keypoints[v]
            if t >= len(src):   # said once when opened (different frame counts)
                uv, conf = empty_record()
                frame_flags.append(f"view-ended:{v}")
            else:
                uv, conf, err = src.read_safe(t)
                if err:
                    frame_flags.append(f"bad-keypoints:{v}")
                    log.debug("%s", err)
                    self.issues.add(v, "bad keypoints", err)
                else:
                    issue = getattr(src, "last_issue", None)
                    if issue is not None:
                        self.issues.add(v, *issue)
                    if not np.any(np.isfinite(uv)):
                        frame_flags.append(f"no-keypoints:{v}")
                        if issue is None:   # a person whose every keypoint is below the threshold: said too
                            self.issues.add(v, NO_CONFIDENT_KEYPOINT, f"frame {t}")
                    elif t in self.lr_swapped.get(v, ()):
                        frame_flags.append(f"lr-swap:{v}")
                        if self.swap_on_read:
                            uv, conf = uv[KP_MIRROR], conf[KP_MIRROR]
            kp[v] = (uv, conf)
        imgs = {}
        for v, src in self.frames.items():
            img = src.read(t)
            if img is None:
                frame_flags.append(f"bad-frame:{v}")
                issue = getattr(src, "last_issue", None)
                self.issues.add(v, *(issue or ("unreadable frame", f"frame {t}")))
            imgs[v] = img
        return kp, imgs, frame_flags

    def issue_lines(self) -> list[str]:
        """The per-frame input problems of the frames read so far, one line per view and kind."""
        return self.issues.lines(self.frames_read)

    def close(self) -> None:
        for src in self.frames.values():
            src.close()
