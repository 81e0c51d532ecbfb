"""Rerun recording of a tracking run: the ONLY module of the project that imports ``rerun``.

It owns the annotation context, the default blueprint, the sink that logs a run
(:class:`RerunSink`), the signal handlers, the viewer screenshot driver and the batch summary.
The entity paths, timelines, class ids and colours it logs under are in
:mod:`tracker.review.entities` (the full entity list is documented there); the arrays it draws
(float32 at the Rerun boundary, ray end points, skeletons split at missing joints) are computed
in :mod:`tracker.review.drawing`.

Crash safety
    The file is written as frames are logged; ``log_frame`` flushes every ``flush_every``
    frames (default 10, about the SDK batcher's own 200 ms at 60 fps), so a killed run
    (SIGKILL) leaves a readable prefix without a footer, missing at most the frames logged
    since the last flush (``rerun.chunk.RrdReader(path).stream()`` reads it, ``tracker
    repair`` adds the footer). ``flush_every=1`` loses nothing but costs about 1-2 ms per
    frame and makes the file several times larger (one chunk per entity per frame; see
    benchmarks/README.md). Every per-frame entity (images, keypoints, detections, rays,
    candidates, the chosen joints and bones, the measured points, the events, the scalars) is
    buffered and sent at each flush, one ``send_columns`` call per entity (partitioned
    columns); an entity with nothing at a frame gets an empty row there (nothing drawn), so
    the file holds one chunk per entity per flush and nothing reaches it between flushes.
    With ``flush_every=1`` there is nothing to batch: each entity is logged as it comes (one
    ``log`` call per entity, ``Clear`` where it has nothing) and flushed with its frame.
    SIGINT and SIGTERM: call :func:`install_signal_handlers` (or ``close()`` in a ``finally``;
    the sink is also a context manager): the footer is written before the process exits.

Replacement
    The file is written as ``NAME.partial.rrd`` beside ``NAME.rrd`` (:func:`partial_path`) and
    renamed to ``NAME.rrd`` when the sink closes complete, so a run that fails or is killed leaves
    an earlier ``NAME.rrd`` as it was, and what it recorded in the partial file.
"""

from __future__ import annotations

import logging
import signal
from pathlib import Path
from typing import Sequence

import numpy as np
import pyarrow as pa
import rerun as rr
import rerun.blueprint as rrb

from tracker.errors import ConfigError, InputError, MediaError
from tracker.geometry.camera import Camera
from tracker.geometry.skeleton import BONES, JOINT_NAMES, N_JOINTS
from tracker.review.drawing import (
    _batch_value,
    _f32,
    bone_segments_2d,
    candidate_strips,
    chosen_bones,
    detection_points,
    legend_markdown,
    logged_image_scale,
    logged_image_size,
    ray_strips,
    residual_segments,
    review_eye,
    sparse_track,
)
from tracker.review.entities import (
    BATCH,
    BATCH_EVENTS,
    BATCH_FIGURES,
    BATCH_TIMELINE,
    CANDIDATES,
    CHOSEN,
    CHOSEN_BONES,
    CLASS_CHOSEN,
    CLASS_KEYPOINTS,
    CLASS_TRACK,
    ERROR_FINAL,
    ERROR_SERIES,
    EVENTS,
    FINAL_BONE_RADIUS_M,
    FINAL_BONES,
    FINAL_ERROR_WIDTH_PX,
    FINAL_LABEL,
    FINAL_POINT_RADIUS_M,
    FINAL_TRACK,
    FIT_RGB,
    FRAME_TIMELINE,
    FRUSTUM_3D_M,
    HAND_BONES,
    JOINT_RGB,
    L_SUMMARY_RGB,
    LEFT_RGB,
    LEGEND,
    MEASURED,
    MEASURED_RADIUS_M,
    MEASURED_RGB,
    MODES,
    OFFLINE_TRACK,
    ONLINE_BONE_RADIUS_M,
    ONLINE_JOINT_RGB,
    ONLINE_POINT_RADIUS_M,
    PLOT_BRANCH,
    PLOT_L,
    PLOT_L_SUMMARY,
    PLOT_MAHALANOBIS,
    PLOT_MODE,
    PLOT_OFFLINE_L,
    PLOT_PLAUSIBLE,
    PLOT_RESIDUAL,
    PLOT_UNCERTAIN,
    PLOTS,
    RAY_RGBA,
    RAYS,
    REFERENCE_TRACK,
    REPROJ_SERIES,
    RIGHT_RGB,
    RUNNER_UP,
    SERIES_COLORS,
    SUMMARY,
    TIME_TIMELINE,
    TRACK_COLORS,
    TRACK_POINT_RADIUS_M,
    UNCERTAIN_RGB,
    WORLD,
    branch_index,
    camera_path,
    detections_path,
    fit_path,
    image_path,
    keypoints_path,
    residuals_path,
    series_path,
    track_path,
)
from tracker.types import FrameRecord

log = logging.getLogger(__name__)

_UP_AXES = {"+Z": rr.ViewCoordinates.RIGHT_HAND_Z_UP, "+Y": rr.ViewCoordinates.RIGHT_HAND_Y_UP,
            "+X": rr.ViewCoordinates.RIGHT_HAND_X_UP, "-Z": rr.ViewCoordinates.RIGHT_HAND_Z_DOWN,
            "-Y": rr.ViewCoordinates.RIGHT_HAND_Y_DOWN, "-X": rr.ViewCoordinates.RIGHT_HAND_X_DOWN}


def _annotation_context() -> rr.AnnotationContext:
    names = [rr.AnnotationInfo(id=j, label=n, color=tuple(int(c) for c in JOINT_RGB[j]))
             for j, n in enumerate(JOINT_NAMES)]
    return rr.AnnotationContext([
        rr.ClassDescription(info=rr.AnnotationInfo(id=CLASS_KEYPOINTS, label="keypoints", color=(255, 255, 0)),
                            keypoint_annotations=names, keypoint_connections=list(BONES)),
        rr.ClassDescription(info=rr.AnnotationInfo(id=CLASS_CHOSEN, label="online choice (thin, muted)",
                                                   color=tuple(int(c) for c in ONLINE_JOINT_RGB[-1])),
                            keypoint_annotations=names),
    ])


#: the display name of each track in the viewer's legend and its class label
TRACK_LABELS = {FINAL_TRACK: f"{FINAL_LABEL} (smoothed, exported)", OFFLINE_TRACK: "offline choice (before smoothing)",
                REFERENCE_TRACK: "reference", RUNNER_UP.rsplit("/", 1)[1]: "runner-up (uncertain frames)"}
#: the names of the error view (its own view with a reference, else a tab) and of the legend under the 3D view
ERROR_VIEW = "error vs reference (mm)"
LEGEND_VIEW = "legend"


def default_blueprint(primary: str, stereo: str, *, fps: float | None = None,
                      eye: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
                      offline: bool = False, reference: bool = False, online_final: bool = False) -> rrb.Blueprint:
    """The 3D view (the legend under it) beside the primary and stereo camera views (one view when
    they are the same); below, the error against the reference (when there is one), the events and
    the other plots and the summary in tabs.

    fps : the recording's frame rate, frames per second: the time panel plays at it.
    eye : (position, look_target, eye_up) of the 3D view's eye, world metres
        (:func:`tracker.review.drawing.review_eye`); None leaves it to the viewer.
    offline : the offline pass ran, so the summary reports its L: the L view shows
        ``plots/offline_L`` (the online ``plots/L`` otherwise), with ``plots/L_summary``.
    reference : the recording has a reference: the error plots (``plots/error_mm``) get their own
        view in the bottom row, visible by default (else they sit in a tab).
    online_final : the online choice is the final track (no smoothed track): the 3D view draws
        ``world/skeleton/chosen`` and its bones at the final track's radii (component overrides).

    The candidates (``world/candidates``) and the offline choice before smoothing
    (``world/skeleton/offline``) are hidden in the 3D view, one click away (the eye icon of the
    entity in the blueprint panel).
    """
    cams = [rrb.Spatial2DView(origin=image_path(primary), name=primary)]
    if stereo != primary:
        cams.append(rrb.Spatial2DView(origin=image_path(stereo), name=stereo))
    eye_controls = None
    if eye is not None:
        position, target, up = (_f32(np.asarray(v, dtype=np.float64).reshape(3)) for v in eye)
        eye_controls = rrb.EyeControls3D(position=position, look_target=target, eye_up=up)
    overrides: dict = {CANDIDATES: rrb.EntityBehavior(visible=False),
                       track_path(OFFLINE_TRACK): rrb.EntityBehavior(visible=False)}
    if online_final:
        overrides[CHOSEN] = rr.Points3D.from_fields(radii=[FINAL_POINT_RADIUS_M])
        overrides[CHOSEN_BONES] = rr.LineStrips3D.from_fields(radii=[FINAL_BONE_RADIUS_M])
    view3d = rrb.Spatial3DView(origin=WORLD, name="3D", eye_controls=eye_controls, overrides=overrides)
    legend = rrb.TextDocumentView(origin=LEGEND, name=LEGEND_VIEW)
    top = rrb.Horizontal(rrb.Vertical(view3d, legend, row_shares=[3, 1]), *cams,
                         column_shares=[2] + [1] * len(cams))
    # 3 tracks x 7 joints: the plot's own legend would cover it; the colours are the tracks' (the
    # legend panel says which), a hover names the series
    error = rrb.TimeSeriesView(origin=series_path(ERROR_SERIES), name=ERROR_VIEW,
                               plot_legend=rrb.PlotLegend(visible=False))
    # the events: only the frame, level and message columns, so that the message has the width
    events = rrb.TextLogView(origin=EVENTS, name="events", columns=rrb.archetypes.TextLogColumns(
        timeline_columns=[rrb.encodings.TimelineColumn(timeline=FRAME_TIMELINE, visible=True)],
        text_log_columns=[rrb.encodings.TextLogColumn("LogLevel"), rrb.encodings.TextLogColumn("Body"),
                          rrb.encodings.TextLogColumn("EntityPath", visible=False)]))
    plots = [rrb.TimeSeriesView(origin=PLOTS, contents=[PLOT_OFFLINE_L if offline else PLOT_L, PLOT_L_SUMMARY],
                                name="L (height / 180 cm)"),
             rrb.TimeSeriesView(origin=PLOT_RESIDUAL, name="closing residual (m)"),
             rrb.TimeSeriesView(origin=PLOT_MAHALANOBIS, name="innovation (Mahalanobis^2)"),
             rrb.TimeSeriesView(origin=PLOTS, contents=[PLOT_PLAUSIBLE, PLOT_BRANCH, PLOT_MODE, PLOT_UNCERTAIN],
                                name="plausible / branch / mode / uncertain"),
             rrb.TimeSeriesView(origin=series_path(REPROJ_SERIES), name="reprojection (px)"),
             rrb.TextDocumentView(origin=SUMMARY, name="summary")]
    if reference:
        bottom = rrb.Horizontal(error, events, rrb.Tabs(*plots, active_tab=0), column_shares=[2, 2.5, 1.5])
    else:
        bottom = rrb.Horizontal(plots[0], events, rrb.Tabs(*plots[1:], error, active_tab=0),
                                column_shares=[1.5, 2.5, 1.5])
    fps = float(fps) if fps is not None and np.isfinite(fps) and fps > 0 else None
    return rrb.Blueprint(rrb.Vertical(top, bottom, row_shares=[3, 1]),
                         rrb.TimePanel(timeline=FRAME_TIMELINE, state="collapsed", fps=fps), collapse_panels=True)


#: the fields of each buffered entity kind (its rows all carry these, empty when it has nothing)
_KEYPOINT_FIELDS = ("positions", "class_ids", "keypoint_ids", "radii", "show_labels")
_DETECTION_FIELDS = ("positions", "labels", "colors", "radii", "show_labels")
_STRIP_FIELDS = ("strips", "labels", "colors", "radii", "show_labels")
_CHOSEN_FIELDS = ("positions", "class_ids", "keypoint_ids", "colors", "radii", "show_labels")
_MEASURED_FIELDS = ("positions", "labels", "colors", "radii", "show_labels")
#: an empty batch of each field, for a flush whose rows all lack it
_EMPTY = {"radii": np.empty(0, np.float32), "colors": np.empty((0, 4), np.uint8),
          "class_ids": np.empty(0, np.uint16), "keypoint_ids": np.empty(0, np.uint16),
          "show_labels": np.empty(0, bool)}


#: Rerun's arrow type of a batch of 3D line strips: list<fixed_size_list<float32>[3]>
_STRIP3D_TYPE = rr.components.LineStrip3DBatch._ARROW_DATATYPE


def _strips_arrow(strips: list[np.ndarray]) -> pa.Array:
    """(P_i, 3) float32 line strips -> the arrow array Rerun's LineStrips3D conversion makes of them
    (the same values and type), built in one piece: the SDK converts each strip on its own (0.57 s
    of a 300-frame run went there, benchmarks/README.md)."""
    offsets = np.zeros(len(strips) + 1, np.int32)
    np.cumsum([len(x) for x in strips], out=offsets[1:])
    pts = np.concatenate(strips).reshape(-1) if strips else np.zeros(0, np.float32)
    inner = pa.FixedSizeListArray.from_arrays(pa.array(pts, pa.float32()), type=_STRIP3D_TYPE.value_type)
    return pa.ListArray.from_arrays(pa.array(offsets), inner, type=_STRIP3D_TYPE)


def _rgba(colors) -> np.ndarray:
    """(N, 3) RGB or (N, 4) RGBA colours -> (N, 4) uint8 RGBA (alpha 255 for RGB), as Rerun stores them."""
    c = np.asarray(colors, dtype=np.uint8).reshape(len(colors), -1)
    return c if c.shape[1] == 4 else np.concatenate([c, np.full((len(c), 1), 255, np.uint8)], axis=1)


#: the constant colours of the rays and the measured points, converted once (never written to)
_RAY_COLOR = _rgba([RAY_RGBA])
_MEASURED_COLOR = _rgba([MEASURED_RGB])
_RAY_COLOR.setflags(write=False)
_MEASURED_COLOR.setflags(write=False)


class _Rows:
    """One entity's rows since the last flush, sent as one partitioned ``send_columns`` call.

    Each row holds, per field, a sequence of instances (empty when the entity has nothing
    at that frame, so the viewer draws nothing there instead of the previous row)."""

    def __init__(self, archetype, fields: tuple[str, ...]) -> None:
        self.archetype, self.fields = archetype, fields
        self.frames: list[int] = []
        self.times: list[float] = []
        self.values: dict[str, list] = {f: [] for f in fields}
        self.lengths: dict[str, list[int]] = {f: [] for f in fields}

    def add(self, frame: tuple[int, float], fields: dict) -> None:
        self.frames.append(frame[0])
        self.times.append(frame[1])
        for f in self.fields:
            v = fields.get(f)
            n = 0 if v is None else len(v)
            if n:
                self.values[f].append(v)
            self.lengths[f].append(n)

    def time_columns(self) -> list:
        return [rr.TimeColumn(FRAME_TIMELINE, sequence=np.array(self.frames, np.int64)),
                rr.TimeColumn(TIME_TIMELINE, duration=np.array(self.times, np.float64))]

    def columns(self) -> list:
        groups: dict[tuple[int, ...], dict] = {}  # fields with the same partition share one columns() call
        for f in self.fields:
            parts = self.values[f]
            if f == "strips" and self.archetype is rr.LineStrips3D:
                data = _strips_arrow([x for p in parts for x in p])
            elif not parts:
                data = _EMPTY.get(f, [])
                if f == "positions":
                    data = np.empty((0, 3 if self.archetype is rr.Points3D else 2), np.float32)
            elif all(isinstance(p, np.ndarray) for p in parts):
                data = np.concatenate(parts)
            else:
                data = [x for p in parts for x in p]
            groups.setdefault(tuple(self.lengths[f]), {})[f] = data
        out = []
        for lengths, data in groups.items():
            # one offsets array per partition (the SDK's partition() takes a cumulative sum per column)
            offsets = np.zeros(len(lengths) + 1, np.int32)
            np.cumsum(lengths, out=offsets[1:])
            out += [rr.ComponentColumn(c.descriptor, c.component_batch, offsets=offsets)
                    for c in self.archetype.columns(**data)]
        return out


def partial_path(path: str | Path) -> Path:
    """Where :class:`RerunSink` writes ``path`` until it closes complete: ``NAME.partial.rrd``."""
    path = Path(path)
    return path.with_name(f"{path.stem}.partial{path.suffix}")


class RerunSink:
    """Writes a tracking run to an .rrd file (no viewer, no global recording).

    Parameters
    ----------
    path : output .rrd; its parent directory is created. Written as :func:`partial_path` until
        :meth:`close` (module docstring, "Replacement").
    app_id : Rerun application id.
    recording_name : shown in the viewer.
    cameras : every calibrated view; logged statically at ``world/cams/<name>``.
    primary, stereo : the two camera names shown beside the 3D view.
    fps : frame rate, frames per second (the ``time`` timeline of batched data is ``frame / fps``).
    up_axis : world up axis of the calibration, ``"+Z"``, ``"+Y"``, ``"+X"`` or one of them negated
        (right-handed; ``run.recording.up_axis_of``).
    images : log the views' JPEG images.
    max_image_px : the images' longest side in the recording, pixels (``output.max_image_px``; 0 =
        full size). The JPEGs come scaled (``run.prefetch.jpeg_encoder``); with images, each camera's
        Pinhole (K and resolution) and the 2D overlays under its image (keypoints, detections, fit,
        residuals) are scaled by the same factor (``drawing.logged_image_scale``), so the 2D and 3D
        views stay aligned. The values logged are the scaled ones; the run's own are full resolution.
    flush_every : flush the file every this many frames, sending the frames buffered since the
        last flush in columns (1: a SIGKILL loses nothing logged, one log call per entity and
        frame; 10: loses at most the 9 frames since the last flush, cheaper and more compact).
    frustum_m : drawn distance of each camera's image plane, metres (small, so the cameras do not
        crowd the person in the 3D view).
    write_footer : write the footer (manifest) at close. The SDK keeps per-chunk metadata in
        memory for it (about 7 kB per frame here), so very long runs turn it off to keep memory
        flat; such a file reads with ``RrdReader.stream()`` and the web viewer, and ``tracker
        repair`` adds the footer for the native viewer.
    """

    def __init__(self, path: str | Path, *, app_id: str = "tracker", recording_name: str,
                 cameras: Sequence[Camera], primary: str, stereo: str, fps: float, up_axis: str = "+Z",
                 images: bool = True, flush_every: int = 10, frustum_m: float = FRUSTUM_3D_M,
                 write_footer: bool = True, max_image_px: int = 0) -> None:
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
        if int(max_image_px) < 0:
            raise ConfigError(f"max_image_px must be >= 0, got {max_image_px!r}", field="output.max_image_px")
        self.path = Path(path)
        self.writing = partial_path(self.path)
        self.fps = float(fps)
        self.images = bool(images)
        self.flush_every = int(flush_every)
        self.cameras = tuple(cameras)
        # per camera, the stored image's (width, height) and its pixels per full-resolution pixel
        # (full size and 1 without images)
        max_px = int(max_image_px) if self.images else 0
        self._image_size = {c.name: logged_image_size(c.size_wh, max_px) for c in cameras}
        self._px_scale = {c.name: logged_image_scale(c.size_wh, max_px) for c in cameras}
        self.primary, self.stereo, self.up_axis = primary, stereo, up_axis
        self._modes = {m: i for i, m in enumerate(MODES)}
        self._last_mode: str | None = None
        self._frames_logged = 0
        self._pending: dict[str, list[tuple[int, float, float]]] = {}
        self._empty: set[str] = set()  # entities whose last row is empty (nothing drawn)
        self._rows: dict[str, _Rows] = {}  # per-frame entities buffered since the last flush
        self._frame = (0, 0.0)  # (frame, time s) of the frame being logged
        self._tracks: set[str] = set()  # the batched tracks logged (log_track), for the legend and blueprint
        self._error_series = False  # a plots/error_mm/... series was logged (there is a reference)
        self._runner_up = False  # the runner-up track has a frame (an uncertain frame)
        # flush_every=1 has nothing to batch: one rec.log per entity and frame is cheaper there (a
        # flush of ~15 one-row send_columns calls costs more than the log calls); the tests set it
        # to compare the two paths
        self._per_call = self.flush_every == 1
        self._closed = False
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise MediaError(f"cannot create the output folder ({exc.strerror})", path=self.path.parent) from None
        self.rec = rr.RecordingStream(app_id)
        try:
            self.rec.save(self.writing, default_blueprint=default_blueprint(primary, stereo, fps=self.fps),
                          write_footer=write_footer)
        except (OSError, RuntimeError, ValueError) as exc:
            raise MediaError(f"cannot write the recording ({exc})", path=self.writing) from None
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
            K = np.diag([self._px_scale[cam.name]] * 2 + [1.0]) @ np.asarray(cam.K, dtype=np.float64)
            rec.log(image_path(cam.name), rr.Pinhole(image_from_camera=_f32(K),
                                                      resolution=list(self._image_size[cam.name]),
                                                      camera_xyz=rr.ViewCoordinates.RDF,
                                                      image_plane_distance=float(frustum_m)), static=True)
        for path, rgb in SERIES_COLORS.items():
            rec.log(path, rr.SeriesLines(colors=[rgb], names=[path.rsplit("/", 1)[-1]]), static=True)
        self._log_legend(final="unknown", reference=False, runner_up=False)

    def _scaled(self, view: str, px: np.ndarray) -> np.ndarray:
        """Full-resolution pixels (..., 2) of ``view`` in its stored image's pixels."""
        s = self._px_scale.get(view, 1.0)
        return px if s == 1.0 else np.asarray(px, dtype=np.float64) * s

    def _log_legend(self, **what) -> None:
        """The legend (static ``TextDocument`` at ``legend``, :func:`drawing.legend_markdown` of ``what``)."""
        self.rec.log(LEGEND, rr.TextDocument(legend_markdown(**what), media_type=rr.MediaType.MARKDOWN), static=True)

    # ------------------------------------------------------------------ per frame
    def log_frame(self, rec: FrameRecord) -> None:
        """Log everything of one frame at ``frame = rec.frame``, ``time = rec.time_s`` seconds.

        The frame's entities are buffered and sent in columns (one ``send_columns`` call per
        entity) at each flush, every ``flush_every`` frames, as the scalars are."""
        if self._closed:
            log.warning("log_frame(%d) after close() ignored", rec.frame)
            return
        self._frame = (int(rec.frame), float(rec.time_s))
        if self._per_call:
            self.rec.set_time(FRAME_TIMELINE, sequence=self._frame[0])
            self.rec.set_time(TIME_TIMELINE, duration=self._frame[1])
        for view in rec.views:
            self._log_view(view)
        self._log_rays(rec)
        self._log_candidates(rec)
        self._log_choice(rec)
        self._log_measured(rec)
        self._log_scalars(rec)
        for level, text in rec.events:
            self._put(EVENTS, rr.TextLog, text=[str(text)], level=[str(level)])
        self._frames_logged += 1
        if self._frames_logged % self.flush_every == 0:
            self._flush()

    def _put(self, path: str, archetype, **fields) -> None:
        """Buffer one row of ``path`` at the current frame: ``fields`` are the archetype's
        ``columns()`` arguments, each a sequence of this row's instances (length 1 = one value
        for all)."""
        self._empty.discard(path)
        if self._per_call:  # the former one log call per entity and frame (kept for the tests' comparison)
            if archetype is rr.EncodedImage:
                self.rec.log(path, rr.EncodedImage(contents=fields["blob"][0], media_type=fields["media_type"][0]))
            else:
                self.rec.log(path, archetype(**fields))
            return
        self._rows.setdefault(path, _Rows(archetype, tuple(fields))).add(self._frame, fields)

    def _clear(self, path: str, archetype, fields: Sequence[str]) -> None:
        """An entity that has nothing this frame: a row with every field empty (once: the empty
        row holds until the next one), so the viewer draws nothing of it at this frame."""
        if path in self._empty:
            return
        self._empty.add(path)
        if self._per_call:
            self.rec.log(path, rr.Clear(recursive=False))
            return
        self._rows.setdefault(path, _Rows(archetype, tuple(fields))).add(self._frame, {})

    def _log_view(self, view) -> None:
        if self.images and view.image_jpeg is not None:
            self._put(image_path(view.view), rr.EncodedImage, blob=[view.image_jpeg], media_type=["image/jpeg"])
        uv = np.asarray(view.uv_px, dtype=np.float64)
        ok = np.all(np.isfinite(uv), axis=1)
        if ok.any():
            self._put(keypoints_path(view.view), rr.Points2D, positions=_f32(self._scaled(view.view, uv[ok])),
                      class_ids=[CLASS_KEYPOINTS],
                      keypoint_ids=np.flatnonzero(ok), radii=[-3.0], show_labels=[False])
        else:
            self._clear(keypoints_path(view.view), rr.Points2D, _KEYPOINT_FIELDS)
        det = detection_points(view)
        if det is not None:
            points, labels, colors, radii = det
            self._put(detections_path(view.view), rr.Points2D, positions=_f32(self._scaled(view.view, points)),
                      labels=list(labels),
                      colors=_rgba(colors), radii=radii, show_labels=[False])
        else:
            self._clear(detections_path(view.view), rr.Points2D, _DETECTION_FIELDS)

    def _log_rays(self, rec: FrameRecord) -> None:
        rays = ray_strips(rec)
        if rays is None:
            self._clear(RAYS, rr.LineStrips3D, _STRIP_FIELDS)
            return
        strips, labels = rays
        self._put(RAYS, rr.LineStrips3D, strips=list(_f32(strips)), labels=list(labels or ()),
                  colors=_RAY_COLOR, radii=[0.002], show_labels=[False])

    def _log_candidates(self, rec: FrameRecord) -> None:
        strips, labels, colors = candidate_strips(rec.candidates)
        if strips:
            self._put(CANDIDATES, rr.LineStrips3D, strips=strips, labels=labels, colors=_rgba(colors), radii=[0.004],
                      show_labels=[False])
        else:
            self._clear(CANDIDATES, rr.LineStrips3D, _STRIP_FIELDS)

    def _log_choice(self, rec: FrameRecord) -> None:
        joints = np.asarray(rec.choice.joints, dtype=np.float64).reshape(N_JOINTS, 3)
        ok = np.all(np.isfinite(joints), axis=1)
        if not ok.any():
            self._clear(CHOSEN, rr.Points3D, _CHOSEN_FIELDS)
            self._clear(CHOSEN_BONES, rr.LineStrips3D, _STRIP_FIELDS)
            return
        coast = rec.choice.index < 0
        colors = ONLINE_JOINT_RGB[ok] // 2 if coast else ONLINE_JOINT_RGB[ok]
        self._put(CHOSEN, rr.Points3D, positions=_f32(joints[ok]), class_ids=[CLASS_CHOSEN],
                  keypoint_ids=np.flatnonzero(ok), colors=_rgba(colors), radii=[ONLINE_POINT_RADIUS_M],
                  show_labels=[False])
        strips, strip_colors, strip_labels = chosen_bones(joints, coast, name="online")
        if strips:
            self._put(CHOSEN_BONES, rr.LineStrips3D, strips=strips, labels=strip_labels, colors=_rgba(strip_colors),
                      radii=[ONLINE_BONE_RADIUS_M], show_labels=[False])
        else:
            self._clear(CHOSEN_BONES, rr.LineStrips3D, _STRIP_FIELDS)

    def _log_measured(self, rec: FrameRecord) -> None:
        pts = np.concatenate([np.asarray(rec.wrists, dtype=np.float64).reshape(2, 3),
                              np.asarray(rec.neck, dtype=np.float64).reshape(1, 3)])
        ok = np.all(np.isfinite(pts), axis=1)
        names = ["measured RHand", "measured LHand"] if rec.hands is not None else ["measured RWrist", "measured LWrist"]
        if rec.hands is not None:
            self._log_hand_bones(rec)
        if ok.any():
            labels = np.array(names + ["measured N"])[ok]
            self._put(MEASURED, rr.Points3D, positions=_f32(pts[ok]), labels=list(labels),
                      colors=_MEASURED_COLOR, radii=[MEASURED_RADIUS_M], show_labels=[False])
        else:
            self._clear(MEASURED, rr.Points3D, _MEASURED_FIELDS)

    def _log_hand_bones(self, rec: FrameRecord) -> None:
        """The hand segment: per side the bone from the chosen wrist to the measured hand centre."""
        joints = np.asarray(rec.choice.joints, dtype=np.float64)
        strips, labels = [], []
        for name, w, h in (("RHand", 0, 0), ("LHand", 5, 1)):
            seg = np.stack([joints[w], np.asarray(rec.hands[h], dtype=np.float64)])
            if np.all(np.isfinite(seg)):
                strips.append(_f32(seg))
                labels.append(name)
        if strips:
            self._put(HAND_BONES, rr.LineStrips3D, strips=strips, labels=labels, colors=_MEASURED_COLOR,
                      radii=[0.008], show_labels=[False])
        else:
            self._clear(HAND_BONES, rr.LineStrips3D, _STRIP_FIELDS)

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
            self._put(EVENTS, rr.TextLog, text=[f"mode {mode} (index {self._modes[mode]})"], level=["INFO"])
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
        for path, rows in self._rows.items():
            if rows.frames:
                self.rec.send_columns(path, indexes=rows.time_columns(), columns=rows.columns())
        self._rows.clear()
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

        The final track (``name == FINAL_TRACK``, the smoothed one that is exported) is drawn to
        stand out: its class is labelled "final", its points are the largest and coloured
        right/left apart (``JOINT_RGB``), and its bones are thick line strips at
        ``world/skeleton/smoothed/bones`` (one more ``send_columns`` call) instead of the viewer's
        thin keypoint connections. The other tracks get thin keypoint connections in their colour.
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
        final = name == FINAL_TRACK and color is None
        rgb = tuple(int(v) for v in (color if color is not None else TRACK_COLORS.get(name, (255, 255, 255))))
        path = track_path(name)
        self._tracks.add(name)
        names = [rr.AnnotationInfo(id=j, label=n) for j, n in enumerate(JOINT_NAMES)]
        self.rec.log(path, rr.AnnotationContext([rr.ClassDescription(
            info=rr.AnnotationInfo(id=CLASS_TRACK, label=TRACK_LABELS.get(name, name), color=rgb),
            keypoint_annotations=names, keypoint_connections=[] if final else list(BONES))]), static=True)
        if len(frames) == 0:
            return
        ok = np.all(np.isfinite(joints), axis=2)  # (T, 7)
        lengths = ok.sum(axis=1)
        ids = np.broadcast_to(np.arange(N_JOINTS), ok.shape)[ok]
        if final:   # per joint its side's colour, partitioned with the positions
            points = rr.Points3D.columns(positions=_f32(joints[ok]), keypoint_ids=ids,
                                         class_ids=np.full(len(ids), CLASS_TRACK),
                                         colors=np.broadcast_to(JOINT_RGB, (len(frames), N_JOINTS, 3))[ok])
            styles = rr.Points3D.columns(radii=np.full(len(frames), FINAL_POINT_RADIUS_M, np.float32),
                                         show_labels=np.zeros(len(frames), bool))
        else:
            points = rr.Points3D.columns(positions=_f32(joints[ok]), keypoint_ids=ids,
                                         class_ids=np.full(len(ids), CLASS_TRACK))
            styles = rr.Points3D.columns(colors=np.tile(np.array(rgb, np.uint8), (len(frames), 1)),
                                         radii=np.full(len(frames), TRACK_POINT_RADIUS_M, np.float32),
                                         show_labels=np.zeros(len(frames), bool))
        self.rec.send_columns(path, indexes=self._time_columns(frames),
                              columns=[*points.partition(lengths), *styles])
        if final:
            self._log_final_bones(frames, joints)
        self.rec.flush()

    def _log_final_bones(self, frames: np.ndarray, joints: np.ndarray) -> None:
        """The final track's bones at ``world/skeleton/smoothed/bones``: per frame its right arm
        (RWrist..Neck) and left arm as thick line strips, red/blue, labelled ``final right`` /
        ``final left``; a frame without two adjacent joints gets an empty row."""
        rows = _Rows(rr.LineStrips3D, _STRIP_FIELDS)
        for t, f in enumerate(frames.tolist()):
            strips, colors, labels = chosen_bones(joints[t], False, colors=(RIGHT_RGB, LEFT_RGB), name=FINAL_LABEL)
            fields = {} if not strips else {"strips": strips, "labels": labels, "colors": _rgba(colors),
                                            "radii": [FINAL_BONE_RADIUS_M], "show_labels": [False]}
            rows.add((f, f / self.fps), fields)
        self.rec.send_columns(FINAL_BONES, indexes=rows.time_columns(), columns=rows.columns())

    def log_hands(self, name: str, frames, wrists, hands) -> None:
        """The hand segment of a whole track at ``world/skeleton/<name>/hands``, in one ``send_columns``
        call: per frame and side the bone from the track's wrist to the measured hand centre.

        frames : (T,) int frame indices. wrists, hands : (T, 2, 3) right/left, world metres; a side
        with a NaN end has no bone that frame.
        """
        if self._closed:
            log.warning("log_hands(%s) after close() ignored", name)
            return
        frames = np.asarray(frames).astype(np.int64).reshape(-1)
        wrists, hands = (np.asarray(a, dtype=np.float64) for a in (wrists, hands))
        for what, a in (("wrists", wrists), ("hands", hands)):
            if a.shape != (len(frames), 2, 3):
                raise InputError(f"hands of track {name}: {what} must have shape ({len(frames)}, 2, 3), got {a.shape}")
        ok = np.isfinite(wrists).all(axis=2) & np.isfinite(hands).all(axis=2)   # (T, 2)
        rows = _Rows(rr.LineStrips3D, _STRIP_FIELDS)
        for t, f in enumerate(frames.tolist()):
            sides = np.flatnonzero(ok[t])
            fields = {} if not sides.size else {
                "strips": [_f32(np.stack([wrists[t, s], hands[t, s]])) for s in sides],
                "labels": [("RHand", "LHand")[s] for s in sides], "colors": _MEASURED_COLOR, "radii": [0.008],
                "show_labels": [False]}
            rows.add((f, f / self.fps), fields)
        if rows.frames:
            self.rec.send_columns(f"{track_path(name)}/hands", indexes=rows.time_columns(), columns=rows.columns())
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
        if name.startswith(ERROR_SERIES + "/"):
            self._error_series = True
        self.rec.send_columns(series_path(name), indexes=self._time_columns(frames[ok]),
                              columns=rr.Scalars.columns(scalars=values[ok]))
        self.rec.flush()

    def style_series(self, name: str, rgb: tuple[int, int, int], label: str) -> None:
        """Colour and legend name of the series ``plots/<name>`` (a static ``SeriesLines``). The
        final track's error series (``error_mm/final/...``) are drawn wider than the other tracks'."""
        if self._closed:
            return
        width = FINAL_ERROR_WIDTH_PX if name.startswith(f"{ERROR_SERIES}/{ERROR_FINAL}/") else 1.0
        self.rec.log(series_path(name), rr.SeriesLines(colors=[tuple(int(c) for c in rgb)], names=[str(label)],
                                                       widths=[width]), static=True)

    def log_fit(self, view: str, frames, projected_px, detected_px) -> None:
        """Log a view's fit over the whole run, in two ``send_columns`` calls.

        ``world/cams/<view>/image/fit``: the bones of the reprojected skeleton (one segment per
        bone with both ends finite, ``FIT_RGB``); ``.../fit/residuals``: a segment from each
        detected keypoint to its reprojection, coloured by its length (``drawing.residual_rgb``).
        Every frame gets a row, empty where nothing is drawn (so nothing lingers from an earlier frame).

        Parameters
        ----------
        view : a calibrated camera name.
        frames : (T,) int frame indices.
        projected_px, detected_px : (T, 7, 2) raw pixels, NaN = missing.
        """
        if self._closed:
            log.warning("log_fit(%s) after close() ignored", view)
            return
        if view not in {c.name for c in self.cameras}:
            raise InputError(f"log_fit: {view!r} is not a camera of the recording")
        frames = np.asarray(frames).astype(np.int64).reshape(-1)
        proj = np.asarray(projected_px, dtype=np.float64)
        det = np.asarray(detected_px, dtype=np.float64)
        for what, a in (("projected_px", proj), ("detected_px", det)):
            if a.shape != (len(frames), N_JOINTS, 2):
                raise InputError(f"log_fit({view}): {what} must have shape ({len(frames)}, {N_JOINTS}, 2), "
                                 f"got {a.shape}")
        if len(frames) == 0:
            return
        T = len(frames)
        segs, counts = bone_segments_2d(self._scaled(view, proj))
        self.rec.send_columns(
            fit_path(view), indexes=self._time_columns(frames),
            columns=[*rr.LineStrips2D.columns(strips=segs).partition(counts),
                     *rr.LineStrips2D.columns(colors=np.tile(np.array(FIT_RGB, np.uint8), (T, 1)),
                                              radii=np.full(T, -1.5, np.float32))])
        rsegs, rcolors, rcounts = residual_segments(det, proj)   # coloured by the full-resolution lengths
        rsegs = _f32(self._scaled(view, rsegs))
        self.rec.send_columns(
            residuals_path(view), indexes=self._time_columns(frames),
            columns=[*rr.LineStrips2D.columns(strips=rsegs, colors=rcolors).partition(rcounts),
                     *rr.LineStrips2D.columns(radii=np.full(T, -1.0, np.float32))])
        self.rec.flush()

    def log_document(self, markdown: str, path: str = SUMMARY) -> None:
        """A static markdown ``TextDocument`` at ``path`` (default ``summary``: the run's summary)."""
        if self._closed:
            log.warning("log_document(%s) after close() ignored", path)
            return
        self.rec.log(path, rr.TextDocument(str(markdown), media_type=rr.MediaType.MARKDOWN), static=True)

    def log_event(self, frame: int, level: str, text: str) -> None:
        """Log one event at ``events`` on ``frame`` (time ``frame / fps``); level INFO, WARN or ERROR."""
        if self._closed:
            log.warning("log_event(%d) after close() ignored", frame)
            return
        self.rec.set_time(FRAME_TIMELINE, sequence=int(frame))
        self.rec.set_time(TIME_TIMELINE, duration=float(frame) / self.fps)
        self.rec.log(EVENTS, rr.TextLog(str(text), level=str(level)))

    def log_summary_L(self, frames, L: float) -> None:
        """The L the run's summary reports as a constant line at ``plots/L_summary`` over ``frames``
        ((T,) int), labelled with its value; nothing when L is not finite."""
        if self._closed:
            log.warning("log_summary_L after close() ignored")
            return
        frames = np.asarray(frames).astype(np.int64).reshape(-1)
        if len(frames) == 0 or not np.isfinite(L):
            return
        self.rec.log(PLOT_L_SUMMARY, rr.SeriesLines(colors=[L_SUMMARY_RGB], names=[f"L = {L:.4f} (summary)"]),
                     static=True)
        ends = np.unique(frames[[0, -1]])
        self.rec.send_columns(PLOT_L_SUMMARY, indexes=self._time_columns(ends),
                              columns=rr.Scalars.columns(scalars=np.full(len(ends), float(L))))

    def log_uncertain(self, frames, uncertain, margin, distance_m, runner_up) -> None:
        """The frames where the offline choice's runner-up came close, for a reviewer.

        frames : (T,) int; uncertain : (T,) bool; margin : (T,) the runner-up's margin (-2 ln of
        a likelihood ratio); distance_m : (T,) its largest joint distance to the choice, metres;
        runner_up : (T, 7, 3) its joints, world metres (used on the uncertain frames only).
        Logs ``plots/uncertain`` (1 on uncertain frames, 0 on the others with a finite or
        infinite margin, i.e. with a choice), one WARN event per uncertain frame, and the
        ``runner_up`` track on those frames only (:func:`drawing.sparse_track`).
        """
        if self._closed:
            log.warning("log_uncertain after close() ignored")
            return
        frames = np.asarray(frames).astype(np.int64).reshape(-1)
        unc = np.asarray(uncertain, dtype=bool).reshape(-1)
        margin = np.asarray(margin, dtype=np.float64).reshape(-1)
        distance_m = np.asarray(distance_m, dtype=np.float64).reshape(-1)
        if not (unc.shape == margin.shape == distance_m.shape == frames.shape):
            raise InputError(f"log_uncertain: uncertain, margin and distance_m must have shape {frames.shape}")
        self.rec.log(PLOT_UNCERTAIN, rr.SeriesLines(colors=[UNCERTAIN_RGB], names=["uncertain"]), static=True)
        chosen = ~np.isnan(margin)
        self.log_series(PLOT_UNCERTAIN.split("/", 1)[1], frames[chosen], unc[chosen].astype(np.float64))
        for f, m, d in zip(frames[unc], margin[unc], distance_m[unc]):
            self.log_event(int(f), "WARN", f"frame {int(f)}: uncertain: runner-up {100 * d:.0f} cm away "
                                           f"at margin {m:.1f}")
        f2, j2 = sparse_track(frames, unc, runner_up)
        self.log_track(RUNNER_UP.rsplit("/", 1)[1], f2, j2)
        self._runner_up = bool(unc.any())

    def send_review_blueprint(self, skeleton=None, *, offline: bool = False) -> None:
        """Send the default blueprint again (made the viewer's default and active one), now framed
        on the person: the 3D eye from :func:`drawing.review_eye` on ``skeleton`` ((T, 7, 3) or
        (7, 3) world metres, e.g. the final track) from the primary camera's side; ``offline``
        as :func:`default_blueprint`. Without a finite joint the eye is left to the viewer.

        It knows what the run logged before it: with a reference (``log_track("reference")`` or
        an ``error_mm`` series) the error plots get their own view; without a final track
        (``log_track("smoothed")``) the online choice is the final one and is drawn thick. The
        legend is rewritten to say so."""
        if self._closed:
            log.warning("send_review_blueprint after close() ignored")
            return
        eye = None
        if skeleton is not None:
            cam = next(c for c in self.cameras if c.name == self.primary)
            eye = review_eye(skeleton, cam.center, self.up_axis)
        reference = REFERENCE_TRACK in self._tracks or self._error_series
        online_final = FINAL_TRACK not in self._tracks
        self._log_legend(final="online" if online_final else "offline", reference=reference,
                         runner_up=self._runner_up)
        self.rec.send_blueprint(default_blueprint(self.primary, self.stereo, fps=self.fps, eye=eye, offline=offline,
                                                  reference=reference, online_final=online_final))

    # ------------------------------------------------------------------ end
    def close(self, complete: bool = True) -> None:
        """Flush and disconnect: the footer is written. ``complete``: the file then replaces ``path``
        (an interrupted run is complete: it stops where asked); else it stays at ``writing``.
        Idempotent (the first call decides)."""
        if self._closed:
            return
        self._closed = True
        self._flush()
        self.rec.disconnect()
        if complete:
            try:
                self.writing.replace(self.path)
            except OSError as exc:
                raise MediaError(f"cannot rename {self.writing.name} to {self.path.name} ({exc.strerror})",
                                 path=self.path) from None

    @property
    def closed(self) -> bool:
        return self._closed

    def __enter__(self) -> "RerunSink":
        return self

    def __exit__(self, exc_type, *exc) -> None:
        self.close(complete=exc_type is None or issubclass(exc_type, (KeyboardInterrupt, SystemExit)))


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
#: longest wait for the viewer's picture to stop changing before a screenshot, seconds
SETTLE_S = 15.0


def _settle(client, *, deadline_s: float, interval_s: float = 0.1, repeats: int = 2) -> bool:
    """Take small screenshots until ``repeats`` in a row are identical (the viewer has painted
    everything of the frame) or ``deadline_s`` (``time.monotonic()``) passes; True if it settled."""
    import time

    last, same = None, 0
    while time.monotonic() < deadline_s:
        shot = client.take_screenshot(max_size=320)
        same = same + 1 if shot == last else 0
        if same >= repeats - 1:
            return True
        last = shot
        time.sleep(interval_s)
    log.debug("the viewer's picture did not settle before the deadline")
    return False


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
        # A first capture makes the viewer paint (and decode the images of) that frame; the
        # per-frame entities can take a few more paints to appear, so wait for the picture to settle.
        _settle(client, deadline_s=min(deadline_s, time.monotonic() + SETTLE_S))
        client.save_screenshot(str(Path(out).resolve()))
    except (ConnectionError, RuntimeError, TimeoutError, OSError) as exc:
        raise MediaError(f"the viewer failed: {' '.join(str(exc).split())[:200]}", path=out) from None
    return int(frame)


# ----------------------------------------------------------------------------- the doubt, read back
def read_uncertain_frames(path: str | Path) -> list[int] | None:
    """The uncertain frames recorded in an .rrd (``plots/uncertain`` = 1), sorted; None when the
    file has no ``plots/uncertain`` series (an online run, or a file from an older version).
    Reads partial files too (``RrdReader.stream()``); MediaError when the file cannot be read."""
    from rerun.chunk import RrdReader

    want = "/" + PLOT_UNCERTAIN
    found, frames = False, set()
    try:
        for ch in RrdReader(str(path)).stream().to_chunks():
            if ch.entity_path != want or ch.is_static:
                continue
            rb = ch.to_record_batch()
            if FRAME_TIMELINE not in rb.schema.names or "Scalars:scalars" not in rb.schema.names:
                continue
            found = True
            for f, v in zip(rb.column(FRAME_TIMELINE).to_pylist(), rb.column("Scalars:scalars").to_pylist()):
                if f is not None and v and v[0] >= 0.5:
                    frames.add(int(f))
    except (OSError, ValueError, RuntimeError) as exc:
        raise MediaError(f"cannot read the recording ({' '.join(str(exc).split())[:200]})", path=path) from None
    return sorted(frames) if found else None


def goto_frame(url: str, frame: int, *, deadline_s: float) -> None:
    """Move a running viewer's time cursor to ``frame`` on the ``frame`` timeline, paused, once it
    has loaded its recording. url : the viewer's gRPC proxy, ``rerun+http://127.0.0.1:<port>/proxy``;
    deadline_s : ``time.monotonic()`` value after which waiting fails (MediaError)."""
    import time

    from rerun.experimental import ViewerClient

    client, state = None, None
    while True:
        try:
            if client is None:
                client = ViewerClient.connect(url)
            state = client.get_state()
            if state.active_recording is not None and not state.loading:
                break
        except (ConnectionError, RuntimeError, OSError, TimeoutError):
            client = None
        if time.monotonic() > deadline_s:
            raise MediaError(f"timed out waiting for the viewer at {url}", path=url)
        time.sleep(0.1)
    try:
        client.set_time(FRAME_TIMELINE, sequence=int(frame), play_state="paused")
    except (ConnectionError, RuntimeError, TimeoutError, OSError) as exc:
        raise MediaError(f"the viewer failed: {' '.join(str(exc).split())[:200]}", path=url) from None


def viewer_frame(url: str) -> int | None:
    """The ``frame`` the running viewer at ``url`` shows (its active recording's time cursor), or None."""
    from rerun.experimental import ViewerClient

    state = ViewerClient.connect(url).get_state()
    rec = next((r for r in state.recordings if r.store_id == state.active_recording), None)
    t = getattr(rec, "current_time", None) if rec is not None else None
    if t is None:
        return None
    return int(t)


# ----------------------------------------------------------------------------- batch summary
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
