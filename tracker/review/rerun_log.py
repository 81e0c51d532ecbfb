"""Rerun recording of a tracking run: the ONLY module of the project that imports ``rerun``.

It owns the entity paths, colours, the annotation context, the default blueprint and the
float64 -> float32 conversion at the Rerun boundary. It does no geometry beyond drawing
(ray end points, splitting skeletons at missing joints).

Timelines
    ``frame`` (sequence, the pipeline's frame index) and ``time`` (duration in seconds;
    ``FrameRecord.time_s`` per frame, ``frame / fps`` for batched tracks and series).

Entity paths (module constants; ``<cam>`` is a camera name, ``<name>`` a track or series name)
    - ``world``: ViewCoordinates of the calibration's world (static; RIGHT_HAND_Z_UP for ``+Z``),
      and the AnnotationContext (joint names, 2D bones from ``skeleton.BONES``).
    - ``world/cams/<cam>``: Transform3D world -> camera, ChildFromParent with (R, t) (static).
    - ``world/cams/<cam>/image``: Pinhole K + resolution (static); EncodedImage (JPEG) per frame.
    - ``world/cams/<cam>/image/keypoints``: Points2D of the 7 joints, raw pixels (viewer draws the bones).
    - ``world/cams/<cam>/image/detections``: Points2D of the right/left hand centroids and eyes.
    - ``world/rays``: LineStrips3D, each joint ray from its camera centre, labelled ``<view>/<joint>``.
    - ``world/candidates``: LineStrips3D, every candidate skeleton dimmed (rejected ones fainter),
      labelled with branch, L and residual.
    - ``world/skeleton/chosen``: Points3D of the online choice, right/left coloured apart.
    - ``world/skeleton/chosen/bones``: LineStrips3D of its right arm (RWrist..Neck) and left arm.
    - ``world/skeleton/<name>``: Points3D per frame from :meth:`RerunSink.log_track`
      (``offline``, ``smoothed``), bones from the track's own AnnotationContext (its colour).
    - ``world/measured``: Points3D of the measured right/left wrist and N.
    - ``plots/L``: Scalars, body scale L of the choice (height / 180 cm).
    - ``plots/residual_m``: closing residual of the chosen candidate, metres.
    - ``plots/plausible``: number of plausible candidates.
    - ``plots/branch``: chosen branch as an index (:func:`branch_index`).
    - ``plots/mahalanobis``: Kalman innovation of the choice, squared Mahalanobis distance.
    - ``plots/mode``: mode as an index (:data:`MODES`, then new modes in order of appearance;
      each change is also written as text to ``events``).
    - ``plots/<name>``: Scalars from :meth:`RerunSink.log_series`.
    - ``events``: TextLog with level (INFO, WARN, ERROR).

Crash safety
    The file is written as frames are logged; ``log_frame`` flushes every ``flush_every``
    frames (default 10, about the SDK batcher's own 200 ms at 60 fps), so a killed run
    (SIGKILL) leaves a readable prefix without a footer, missing at most the frames logged
    since the last flush (``rerun.chunk.RrdReader(path).stream()`` reads it, ``tracker
    repair`` adds the footer). ``flush_every=1`` loses nothing but costs about 1-2 ms per
    frame and makes the file several times larger (one chunk per entity per frame; see
    benchmarks/README.md). The per-frame scalars are buffered and sent at each flush.
    SIGINT and SIGTERM: call :func:`install_signal_handlers` (or ``close()`` in a ``finally``;
    the sink is also a context manager): the footer is written before the process exits.
"""

from __future__ import annotations

import logging
import signal
from pathlib import Path
from typing import Sequence

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from tracker.errors import ConfigError, InputError, MediaError
from tracker.geometry.camera import Camera
from tracker.geometry.skeleton import BONES, JOINT_NAMES, N_JOINTS, Joint
from tracker.types import FrameRecord

log = logging.getLogger(__name__)

# ----------------------------------------------------------------------------- entity paths
WORLD = "world"
CAMS = "world/cams"
RAYS = "world/rays"
CANDIDATES = "world/candidates"
SKELETON = "world/skeleton"
CHOSEN = "world/skeleton/chosen"
CHOSEN_BONES = "world/skeleton/chosen/bones"
MEASURED = "world/measured"
PLOTS = "plots"
PLOT_L = "plots/L"
PLOT_RESIDUAL = "plots/residual_m"
PLOT_PLAUSIBLE = "plots/plausible"
PLOT_BRANCH = "plots/branch"
PLOT_MAHALANOBIS = "plots/mahalanobis"
PLOT_MODE = "plots/mode"
EVENTS = "events"

FRAME_TIMELINE = "frame"
TIME_TIMELINE = "time"


def camera_path(name: str) -> str:
    """``world/cams/<name>``: the camera's Transform3D."""
    return f"{CAMS}/{name}"


def image_path(name: str) -> str:
    """``world/cams/<name>/image``: Pinhole and JPEG image of that camera."""
    return f"{CAMS}/{name}/image"


def keypoints_path(name: str) -> str:
    return f"{image_path(name)}/keypoints"


def detections_path(name: str) -> str:
    return f"{image_path(name)}/detections"


def track_path(name: str) -> str:
    return f"{SKELETON}/{name}"


def series_path(name: str) -> str:
    return f"{PLOTS}/{name}"


# ----------------------------------------------------------------------------- styling
CLASS_KEYPOINTS = 1  # 2D keypoints of a view (bones drawn by the viewer)
CLASS_CHOSEN = 2  # chosen 3D joints (names only; bones are explicit line strips)
CLASS_TRACK = 3  # a batched track; each track entity has its own context (its colour)

RIGHT_RGB = (235, 64, 52)
LEFT_RGB = (52, 120, 235)
NECK_RGB = (245, 245, 245)
JOINT_RGB = np.array([RIGHT_RGB] * 3 + [LEFT_RGB] * 3 + [NECK_RGB], dtype=np.uint8)
CANDIDATE_RGBA = (230, 210, 90, 110)  # plausible candidates: dim yellow
REJECTED_RGBA = (150, 150, 150, 60)  # implausible candidates: faint grey
RAY_RGBA = (255, 170, 0, 140)
MEASURED_RGB = (40, 220, 90)
HAND_RGB = (255, 120, 200)
EYE_RGB = (80, 230, 230)
TRACK_COLORS = {"offline": (255, 150, 40), "smoothed": (40, 220, 120)}
SERIES_COLORS = {PLOT_L: (230, 210, 90), PLOT_RESIDUAL: (235, 64, 52), PLOT_PLAUSIBLE: (52, 120, 235),
                 PLOT_BRANCH: (200, 120, 240), PLOT_MAHALANOBIS: (40, 220, 120), PLOT_MODE: (245, 245, 245)}

#: Skeleton drawn as one path RWrist-RElbow-RShoulder-Neck-LShoulder-LElbow-LWrist (the BONES).
SKELETON_PATH = np.array([Joint.R_WRIST, Joint.R_ELBOW, Joint.R_SHOULDER, Joint.NECK,
                          Joint.L_SHOULDER, Joint.L_ELBOW, Joint.L_WRIST])
RIGHT_PATH = SKELETON_PATH[:4]
LEFT_PATH = SKELETON_PATH[3:]
#: Known measurement modes and their plotted index; unknown modes get the next indices in order of appearance.
MODES: tuple[str, ...] = ("chain4", "occluded-left", "occluded-right", "neck-only", "none", "triangulated")

_UP_AXES = {"+Z": rr.ViewCoordinates.RIGHT_HAND_Z_UP, "+Y": rr.ViewCoordinates.RIGHT_HAND_Y_UP,
            "+X": rr.ViewCoordinates.RIGHT_HAND_X_UP}


def branch_index(label: str) -> int:
    """Plot index of a branch label: its signs read as a binary number, ``+`` = 0, ``-`` = 1.

    ``"++++"`` -> 0, ``"+-++"`` -> 4, ``"----"`` -> 15; two chains ``"R+-|L-+"`` -> 0b0110 = 6.
    Returns -1 for a label without signs.
    """
    bits = [c for c in label if c in "+-"]
    if not bits:
        return -1
    return int("".join("1" if c == "-" else "0" for c in bits), 2)


def _f32(a) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float32)


def _finite_runs(points: np.ndarray) -> list[np.ndarray]:
    """Split a (P, 3) polyline at non-finite points into runs of >= 2 points."""
    ok = np.all(np.isfinite(points), axis=1)
    if ok.all():
        return [points]
    runs, start = [], None
    for i, good in enumerate(ok):
        if good and start is None:
            start = i
        elif not good and start is not None:
            if i - start >= 2:
                runs.append(points[start:i])
            start = None
    if start is not None and len(points) - start >= 2:
        runs.append(points[start:])
    return runs


def _annotation_context() -> rr.AnnotationContext:
    names = [rr.AnnotationInfo(id=j, label=n, color=tuple(int(c) for c in JOINT_RGB[j]))
             for j, n in enumerate(JOINT_NAMES)]
    return rr.AnnotationContext([
        rr.ClassDescription(info=rr.AnnotationInfo(id=CLASS_KEYPOINTS, label="keypoints", color=(255, 255, 0)),
                            keypoint_annotations=names, keypoint_connections=list(BONES)),
        rr.ClassDescription(info=rr.AnnotationInfo(id=CLASS_CHOSEN, label="chosen", color=(255, 255, 255)),
                            keypoint_annotations=names),
    ])


def default_blueprint(primary: str, stereo: str) -> rrb.Blueprint:
    """3D view beside the primary and stereo camera views; time series and the event log below."""
    cams = [rrb.Spatial2DView(origin=image_path(primary), name=primary)]
    if stereo != primary:
        cams.append(rrb.Spatial2DView(origin=image_path(stereo), name=stereo))
    top = rrb.Horizontal(rrb.Spatial3DView(origin=WORLD, name="3D"), *cams,
                         column_shares=[2] + [1] * len(cams))
    bottom = rrb.Horizontal(
        rrb.TimeSeriesView(origin=PLOT_L, name="L (height / 180 cm)"),
        rrb.TimeSeriesView(origin=PLOT_RESIDUAL, name="closing residual (m)"),
        rrb.TimeSeriesView(origin=PLOT_MAHALANOBIS, name="innovation (Mahalanobis^2)"),
        rrb.TimeSeriesView(origin=PLOTS, contents=[PLOT_PLAUSIBLE, PLOT_BRANCH, PLOT_MODE],
                           name="plausible / branch / mode"),
        rrb.TextLogView(origin=EVENTS, name="events"),
    )
    return rrb.Blueprint(rrb.Vertical(top, bottom, row_shares=[3, 1]),
                         rrb.TimePanel(timeline=FRAME_TIMELINE, state="collapsed"), collapse_panels=True)


class RerunSink:
    """Writes a tracking run to an .rrd file (no viewer, no global recording).

    Parameters
    ----------
    path : output .rrd; its parent directory is created.
    app_id : Rerun application id.
    recording_name : shown in the viewer.
    cameras : every calibrated view; logged statically at ``world/cams/<name>``.
    primary, stereo : the two camera names shown beside the 3D view.
    fps : frame rate, frames per second (the ``time`` timeline of batched data is ``frame / fps``).
    up_axis : world up axis of the calibration, ``"+Z"``, ``"+Y"`` or ``"+X"`` (right-handed).
    images : log the views' JPEG images.
    flush_every : flush the file every this many frames (1: a SIGKILL loses nothing logged;
        10: loses at most 9 frames, and is cheaper and more compact).
    frustum_m : drawn distance of each camera's image plane, metres.
    write_footer : write the footer (manifest) at close. The SDK keeps per-chunk metadata in
        memory for it (about 7 kB per frame here), so very long runs turn it off to keep memory
        flat; such a file reads with ``RrdReader.stream()`` and the web viewer, and ``tracker
        repair`` adds the footer for the native viewer.
    """

    def __init__(self, path: str | Path, *, app_id: str = "tracker", recording_name: str,
                 cameras: Sequence[Camera], primary: str, stereo: str, fps: float, up_axis: str = "+Z",
                 images: bool = True, flush_every: int = 10, frustum_m: float = 0.5,
                 write_footer: bool = True) -> None:
        names = [c.name for c in cameras]
        for field, cam in (("primary", primary), ("stereo", stereo)):
            if cam not in names:
                raise ConfigError(f"camera {cam!r} is not in the calibration ({', '.join(names)})", field=field)
        if up_axis not in _UP_AXES:
            raise ConfigError(f"up axis must be one of {', '.join(_UP_AXES)}, got {up_axis!r}", field="up_axis")
        if not (np.isfinite(fps) and fps > 0):
            raise ConfigError(f"fps must be a positive number, got {fps!r}", field="fps")
        if int(flush_every) < 1:
            raise ConfigError(f"flush_every must be >= 1, got {flush_every!r}", field="flush_every")
        self.path = Path(path)
        self.fps = float(fps)
        self.images = bool(images)
        self.flush_every = int(flush_every)
        self.cameras = tuple(cameras)
        self._modes = {m: i for i, m in enumerate(MODES)}
        self._last_mode: str | None = None
        self._frames_logged = 0
        self._pending: dict[str, list[tuple[int, float, float]]] = {}
        self._empty: set[str] = set()  # entities whose last frame logged a Clear
        self._closed = False
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise MediaError(f"cannot create the output folder ({exc.strerror})", path=self.path.parent) from None
        self.rec = rr.RecordingStream(app_id)
        try:
            self.rec.save(self.path, default_blueprint=default_blueprint(primary, stereo), write_footer=write_footer)
        except (OSError, RuntimeError, ValueError) as exc:
            raise MediaError(f"cannot write the recording ({exc})", path=self.path) from None
        self.rec.send_recording_name(recording_name)
        self._log_static(up_axis, frustum_m)

    # ------------------------------------------------------------------ static
    def _log_static(self, up_axis: str, frustum_m: float) -> None:
        rec = self.rec
        rec.log(WORLD, _UP_AXES[up_axis], static=True)
        rec.log(WORLD, _annotation_context(), static=True)
        for cam in self.cameras:
            rec.log(camera_path(cam.name), rr.Transform3D(translation=_f32(cam.t), mat3x3=_f32(cam.R),
                                                           relation=rr.TransformRelation.ChildFromParent),
                    static=True)
            rec.log(image_path(cam.name), rr.Pinhole(image_from_camera=_f32(cam.K), resolution=list(cam.size_wh),
                                                      camera_xyz=rr.ViewCoordinates.RDF,
                                                      image_plane_distance=float(frustum_m)), static=True)
        for path, rgb in SERIES_COLORS.items():
            rec.log(path, rr.SeriesLines(colors=[rgb], names=[path.rsplit("/", 1)[-1]]), static=True)

    # ------------------------------------------------------------------ per frame
    def log_frame(self, rec: FrameRecord) -> None:
        """Log everything of one frame at ``frame = rec.frame``, ``time = rec.time_s`` seconds."""
        if self._closed:
            log.warning("log_frame(%d) after close() ignored", rec.frame)
            return
        r = self.rec
        r.set_time(FRAME_TIMELINE, sequence=int(rec.frame))
        r.set_time(TIME_TIMELINE, duration=float(rec.time_s))
        for view in rec.views:
            self._log_view(view)
        self._log_rays(rec)
        self._log_candidates(rec)
        self._log_choice(rec)
        self._log_measured(rec)
        self._log_scalars(rec)
        for level, text in rec.events:
            r.log(EVENTS, rr.TextLog(str(text), level=str(level)))
        self._frames_logged += 1
        if self._frames_logged % self.flush_every == 0:
            self._flush()

    def _put(self, path: str, archetype) -> None:
        self.rec.log(path, archetype)
        self._empty.discard(path)

    def _clear(self, path: str) -> None:
        """Clear an entity that has nothing this frame (once: the Clear holds until the next log)."""
        if path not in self._empty:
            self.rec.log(path, rr.Clear(recursive=False))
            self._empty.add(path)

    def _log_view(self, view) -> None:
        r = self.rec
        if self.images and view.image_jpeg is not None:
            r.log(image_path(view.view), rr.EncodedImage(contents=view.image_jpeg, media_type="image/jpeg"))
        uv = np.asarray(view.uv_px, dtype=np.float64)
        ok = np.all(np.isfinite(uv), axis=1)
        if ok.any():
            self._put(keypoints_path(view.view), rr.Points2D(_f32(uv[ok]), class_ids=CLASS_KEYPOINTS,
                                                          keypoint_ids=np.flatnonzero(ok), radii=-3.0,
                                                          show_labels=False))
        else:
            self._clear(keypoints_path(view.view))
        det = np.concatenate([np.asarray(view.hands, dtype=np.float64).reshape(2, 2),
                              np.asarray(view.eyes, dtype=np.float64).reshape(2, 2)])
        ok = np.all(np.isfinite(det), axis=1)
        if ok.any():
            labels = np.array(["R hand", "L hand", "R eye", "L eye"])[ok]
            colors = np.array([HAND_RGB, HAND_RGB, EYE_RGB, EYE_RGB], dtype=np.uint8)[ok]
            radii = np.array([-8.0, -8.0, -4.0, -4.0], dtype=np.float32)[ok]
            self._put(detections_path(view.view), rr.Points2D(_f32(det[ok]), labels=labels, colors=colors,
                                                           radii=radii, show_labels=False))
        else:
            self._clear(detections_path(view.view))

    def _log_rays(self, rec: FrameRecord) -> None:
        o = np.asarray(rec.ray_origins, dtype=np.float64).reshape(-1, 3)
        d = np.asarray(rec.ray_dirs, dtype=np.float64).reshape(-1, 3)
        ok = np.all(np.isfinite(o), axis=1) & np.all(np.isfinite(d), axis=1)
        if not ok.any():
            self._clear(RAYS)
            return
        # Each ray ends a little beyond the subject: 1.2 x the distance from its origin to the
        # centroid of the chosen (else measured, else candidate) joints; 5 m if there is none.
        pts = [np.asarray(rec.choice.joints).reshape(-1, 3), np.asarray(rec.wrists).reshape(-1, 3),
               np.asarray(rec.candidates.joints).reshape(-1, 3)]
        length = np.full(len(o), 5.0)
        for p in pts:
            p = p[np.all(np.isfinite(p), axis=1)]
            if len(p):
                length = 1.2 * np.linalg.norm(p.mean(axis=0) - o, axis=1)
                break
        ends = o + d * length[:, None]
        strips = np.stack([o, ends], axis=1)[ok]
        labels = [lab for lab, good in zip(rec.ray_labels, ok) if good] if len(rec.ray_labels) == len(o) else None
        self._put(RAYS, rr.LineStrips3D(_f32(strips), labels=labels, colors=[RAY_RGBA], radii=0.002,
                                           show_labels=False))

    def _log_candidates(self, rec: FrameRecord) -> None:
        c = rec.candidates
        strips, labels, colors = [], [], []
        joints = np.asarray(c.joints, dtype=np.float64)
        for k in range(len(c)):
            plausible = bool(c.plausible[k])
            label = f"{c.branch[k]} L={c.L[k]:.4f} res={1000.0 * c.residual[k]:.2f}mm"
            if not plausible:
                label += " (rejected)"
            for run in _finite_runs(joints[k, SKELETON_PATH]):
                strips.append(_f32(run))
                labels.append(label)
                colors.append(CANDIDATE_RGBA if plausible else REJECTED_RGBA)
        if strips:
            self._put(CANDIDATES, rr.LineStrips3D(strips, labels=labels, colors=colors, radii=0.004,
                                                     show_labels=False))
        else:
            self._clear(CANDIDATES)

    def _log_choice(self, rec: FrameRecord) -> None:
        joints = np.asarray(rec.choice.joints, dtype=np.float64).reshape(N_JOINTS, 3)
        ok = np.all(np.isfinite(joints), axis=1)
        if not ok.any():
            self._clear(CHOSEN)
            self._clear(CHOSEN_BONES)
            return
        coast = rec.choice.index < 0
        colors = JOINT_RGB[ok] // 2 if coast else JOINT_RGB[ok]
        self._put(CHOSEN, rr.Points3D(_f32(joints[ok]), class_ids=CLASS_CHOSEN, keypoint_ids=np.flatnonzero(ok),
                                         colors=colors, radii=0.02, show_labels=False))
        strips, strip_colors, strip_labels = [], [], []
        for side, path, rgb in (("right", RIGHT_PATH, RIGHT_RGB), ("left", LEFT_PATH, LEFT_RGB)):
            for run in _finite_runs(joints[path]):
                strips.append(_f32(run))
                strip_colors.append(tuple(v // 2 for v in rgb) if coast else rgb)
                strip_labels.append(side + (" (coast)" if coast else ""))
        if strips:
            self._put(CHOSEN_BONES, rr.LineStrips3D(strips, colors=strip_colors, labels=strip_labels,
                                                       radii=0.012, show_labels=False))
        else:
            self._clear(CHOSEN_BONES)

    def _log_measured(self, rec: FrameRecord) -> None:
        pts = np.concatenate([np.asarray(rec.wrists, dtype=np.float64).reshape(2, 3),
                              np.asarray(rec.neck, dtype=np.float64).reshape(1, 3)])
        ok = np.all(np.isfinite(pts), axis=1)
        if ok.any():
            labels = np.array(["measured RWrist", "measured LWrist", "measured N"])[ok]
            self._put(MEASURED, rr.Points3D(_f32(pts[ok]), labels=labels, colors=[MEASURED_RGB], radii=0.03,
                                               show_labels=False))
        else:
            self._clear(MEASURED)

    def _log_scalars(self, rec: FrameRecord) -> None:
        # Scalars are buffered and sent with send_columns at each flush (one call per series
        # instead of one per frame); a flush writes them with the rest of the frame.
        choice, c = rec.choice, rec.candidates
        put = self._put_scalar
        put(PLOT_PLAUSIBLE, rec, float(np.count_nonzero(c.plausible)))
        put(PLOT_L, rec, float(choice.L))
        put(PLOT_MAHALANOBIS, rec, float(choice.mahalanobis))
        if 0 <= choice.index < len(c):
            put(PLOT_RESIDUAL, rec, float(c.residual[choice.index]))
            b = branch_index(c.branch[choice.index])
            if b >= 0:
                put(PLOT_BRANCH, rec, float(b))
        mode = str(rec.mode)
        if mode not in self._modes:
            self._modes[mode] = len(self._modes)
        put(PLOT_MODE, rec, float(self._modes[mode]))
        if mode != self._last_mode:
            self.rec.log(EVENTS, rr.TextLog(f"mode {mode} (index {self._modes[mode]})", level="INFO"))
            self._last_mode = mode

    def _put_scalar(self, path: str, rec: FrameRecord, value: float) -> None:
        if np.isfinite(value):
            self._pending.setdefault(path, []).append((int(rec.frame), float(rec.time_s), value))

    def _flush(self) -> None:
        for path, rows in self._pending.items():
            if rows:
                f, t, v = (np.array(x) for x in zip(*rows))
                self.rec.send_columns(path, indexes=[rr.TimeColumn(FRAME_TIMELINE, sequence=f.astype(np.int64)),
                                                     rr.TimeColumn(TIME_TIMELINE, duration=t.astype(np.float64))],
                                      columns=rr.Scalars.columns(scalars=v.astype(np.float64)))
        self._pending.clear()
        self.rec.flush()

    # ------------------------------------------------------------------ batched
    def _time_columns(self, frames: np.ndarray) -> list:
        return [rr.TimeColumn(FRAME_TIMELINE, sequence=frames),
                rr.TimeColumn(TIME_TIMELINE, duration=frames.astype(np.float64) / self.fps)]

    def log_track(self, name: str, frames, joints, *, color: tuple[int, int, int] | None = None) -> None:
        """Log a whole skeleton track at ``world/skeleton/<name>`` in one ``send_columns`` call.

        Parameters
        ----------
        name : track name (``"offline"``, ``"smoothed"``); must not be ``"chosen"``.
        frames : (T,) int frame indices.
        joints : (T, 7, 3) world metres; NaN = no estimate (that joint is left out of the frame).
        color : RGB of the track's points and bones (default from ``TRACK_COLORS``, else white).
        """
        if self._closed:
            log.warning("log_track(%s) after close() ignored", name)
            return
        if not name or "/" in name or name == "chosen":
            raise InputError(f"track name must be a plain word other than 'chosen', got {name!r}")
        frames = np.asarray(frames).astype(np.int64).reshape(-1)
        joints = np.asarray(joints, dtype=np.float64)
        if joints.shape != (len(frames), N_JOINTS, 3):
            raise InputError(f"track {name}: joints must have shape ({len(frames)}, {N_JOINTS}, 3), got {joints.shape}")
        rgb = tuple(int(v) for v in (color if color is not None else TRACK_COLORS.get(name, (255, 255, 255))))
        path = track_path(name)
        names = [rr.AnnotationInfo(id=j, label=n) for j, n in enumerate(JOINT_NAMES)]
        self.rec.log(path, rr.AnnotationContext([rr.ClassDescription(
            info=rr.AnnotationInfo(id=CLASS_TRACK, label=name, color=rgb),
            keypoint_annotations=names, keypoint_connections=list(BONES))]), static=True)
        if len(frames) == 0:
            return
        ok = np.all(np.isfinite(joints), axis=2)  # (T, 7)
        lengths = ok.sum(axis=1)
        ids = np.broadcast_to(np.arange(N_JOINTS), ok.shape)[ok]
        self.rec.send_columns(
            path, indexes=self._time_columns(frames),
            columns=[*rr.Points3D.columns(positions=_f32(joints[ok]), keypoint_ids=ids,
                                          class_ids=np.full(len(ids), CLASS_TRACK)).partition(lengths),
                     *rr.Points3D.columns(colors=np.tile(np.array(rgb, np.uint8), (len(frames), 1)),
                                          radii=np.full(len(frames), 0.015, np.float32),
                                          show_labels=np.zeros(len(frames), bool))])
        self.rec.flush()

    def log_series(self, name: str, frames, values) -> None:
        """Log a whole scalar series at ``plots/<name>`` in one ``send_columns`` call.

        frames : (T,) int frame indices; values : (T,) float (NaN frames are left out).
        """
        if self._closed:
            log.warning("log_series(%s) after close() ignored", name)
            return
        if not name or name.startswith("/"):
            raise InputError(f"series name must be a relative entity path, got {name!r}")
        frames = np.asarray(frames).astype(np.int64).reshape(-1)
        values = np.asarray(values, dtype=np.float64).reshape(-1)
        if values.shape != frames.shape:
            raise InputError(f"series {name}: values must have shape {frames.shape}, got {values.shape}")
        ok = np.isfinite(values)
        if not ok.any():
            return
        self.rec.send_columns(series_path(name), indexes=self._time_columns(frames[ok]),
                              columns=rr.Scalars.columns(scalars=values[ok]))
        self.rec.flush()

    def log_event(self, frame: int, level: str, text: str) -> None:
        """Log one event at ``events`` on ``frame`` (time ``frame / fps``); level INFO, WARN or ERROR."""
        if self._closed:
            log.warning("log_event(%d) after close() ignored", frame)
            return
        self.rec.set_time(FRAME_TIMELINE, sequence=int(frame))
        self.rec.set_time(TIME_TIMELINE, duration=float(frame) / self.fps)
        self.rec.log(EVENTS, rr.TextLog(str(text), level=str(level)))

    # ------------------------------------------------------------------ end
    def close(self) -> None:
        """Flush and disconnect: the footer is written and the file is complete. Idempotent."""
        if self._closed:
            return
        self._closed = True
        self._flush()
        self.rec.disconnect()

    @property
    def closed(self) -> bool:
        return self._closed

    def __enter__(self) -> "RerunSink":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def install_signal_handlers(sink: RerunSink) -> None:
    """Close ``sink`` (footer written) on SIGINT or SIGTERM, then stop the program.

    SIGINT then raises ``KeyboardInterrupt`` (the CLI exits with 130) and SIGTERM raises
    ``SystemExit(143)``, so ``finally`` blocks still run; the previous handlers are restored
    once the sink is closed by a signal. Call from the main thread.
    """
    previous = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}

    def handler(signum, frame):  # noqa: ARG001 (signal handler signature)
        for s, h in previous.items():
            signal.signal(s, h)
        log.warning("signal %d: closing %s", signum, sink.path)
        sink.close()
        if signum == signal.SIGINT:
            raise KeyboardInterrupt
        raise SystemExit(128 + signum)

    for s in previous:
        signal.signal(s, handler)


# ----------------------------------------------------------------------------- screenshots
def capture_screenshot(url: str, out: str | Path, *, frame: int | None, deadline_s: float) -> int:
    """Drive a running viewer (e.g. ``rerun --headless``) to a frame and save a PNG of it.

    Parameters
    ----------
    url : the viewer's gRPC proxy, ``rerun+http://127.0.0.1:<port>/proxy``.
    out : PNG path, on this machine (the viewer writes it).
    frame : value on the ``frame`` timeline to show; None = the last frame.
    deadline_s : ``time.monotonic()`` value after which waiting fails.

    Returns the frame shown. Raises ``MediaError`` on timeout or a viewer error and
    ``ConfigError`` for a frame outside the recording.
    """
    import time

    from rerun.experimental import ViewerClient

    def wait(what: str) -> None:
        if time.monotonic() > deadline_s:
            raise MediaError(f"timed out waiting for the viewer ({what})", path=out)
        time.sleep(0.1)

    client = None
    while client is None:
        try:
            client = ViewerClient.connect(url)
            state = client.get_state()
        except (ConnectionError, RuntimeError, OSError):
            client = None
            wait("connection")
    try:
        while state.active_recording is None or state.loading:
            wait("loading")
            state = client.get_state()
        rec = next(r for r in state.recordings if r.store_id == state.active_recording)
        span = next((t for t in rec.timelines if t.name == FRAME_TIMELINE), None)
        if span is None:
            raise MediaError(f"the recording has no {FRAME_TIMELINE!r} timeline", path=out)
        if frame is None:
            frame = int(span.end)
        elif not span.start <= frame <= span.end:
            raise ConfigError(f"frame {frame} is outside the recording's frames {span.start}..{span.end}",
                              field="--frame")
        client.set_time(FRAME_TIMELINE, sequence=int(frame), play_state="paused")
        # A first capture makes the viewer paint (and decode the images of) that frame.
        client.take_screenshot(max_size=64)
        time.sleep(0.3)
        client.save_screenshot(str(Path(out).resolve()))
    except (ConnectionError, RuntimeError, TimeoutError, OSError) as exc:
        raise MediaError(f"the viewer failed: {' '.join(str(exc).split())[:200]}", path=out) from None
    return int(frame)


# ----------------------------------------------------------------------------- batch summary
BATCH = "batch"
BATCH_EVENTS = "batch/events"
BATCH_TIMELINE = "recording"
#: Figures of a batch row plotted by :func:`write_batch_summary` (``batch/<figure>``).
BATCH_FIGURES: tuple[str, ...] = ("frames", "frames_flagged", "L", "height_cm", "median_residual_m",
                                  "median_arm_error_mm", "wall_s")


def _batch_value(v) -> float:
    try:
        return float(v) if v not in (None, "") else float("nan")
    except (TypeError, ValueError):
        return float("nan")


def write_batch_summary(path: str | Path, rows: Sequence[dict], *, app_id: str = "tracker-batch") -> None:
    """Write a batch's per-recording figures as time series over recordings, to an .rrd file.

    Parameters
    ----------
    path : output .rrd (parent directory created).
    rows : one mapping per recording, in order, as ``tracker.run.batch`` writes ``summary.csv``: keys
        ``name``, ``status`` (ok | error | skipped), ``error`` and the figures of
        :data:`BATCH_FIGURES` (numbers, or None / "" when unknown: left out of the plot).

    Entities: ``batch/<figure>`` Scalars on the ``recording`` sequence timeline (row index i),
    and ``batch/events`` TextLog, one line per recording (level ERROR for failed ones).
    """
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise MediaError(f"cannot create the output folder ({exc.strerror})", path=path.parent) from None
    plots = [rrb.TimeSeriesView(origin=f"{BATCH}/{f}", name=f) for f in BATCH_FIGURES]
    bp = rrb.Blueprint(rrb.Vertical(rrb.Grid(*plots), rrb.TextLogView(origin=BATCH_EVENTS, name="recordings"),
                                    row_shares=[3, 1]),
                       rrb.TimePanel(timeline=BATCH_TIMELINE, state="collapsed"), collapse_panels=True)
    rec = rr.RecordingStream(app_id)
    try:
        rec.save(path, default_blueprint=bp)
    except (OSError, RuntimeError, ValueError) as exc:
        raise MediaError(f"cannot write the recording ({exc})", path=path) from None
    try:
        rec.send_recording_name("batch summary")
        idx = np.arange(len(rows), dtype=np.int64)
        for f in BATCH_FIGURES:
            v = np.array([_batch_value(r.get(f)) for r in rows], dtype=np.float64)
            ok = np.isfinite(v)
            rec.log(f"{BATCH}/{f}", rr.SeriesLines(names=[f]), static=True)
            if ok.any():
                rec.send_columns(f"{BATCH}/{f}", indexes=[rr.TimeColumn(BATCH_TIMELINE, sequence=idx[ok])],
                                 columns=rr.Scalars.columns(scalars=v[ok]))
        for i, r in enumerate(rows):
            status = str(r.get("status", ""))
            text = f"{r.get('name', '')}: {status}" + (f": {r['error']}" if r.get("error") else "")
            rec.set_time(BATCH_TIMELINE, sequence=i)
            rec.log(BATCH_EVENTS, rr.TextLog(text, level="ERROR" if status == "error" else "INFO"))
    finally:
        rec.flush()
        rec.disconnect()
