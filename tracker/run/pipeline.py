"""The tracker end to end: recording config -> measurements -> candidates -> choice -> outputs.

:func:`run` composes the stages: open the recording (``run.recording``), build the stages'
settings once (``run.params``), the streaming pass (``run.stream``: measure, candidates,
online choice, sink), the offline pass (``run.offline``: calibration, Viterbi, smoothing,
refinement), then the evaluation (``run.evaluation``: errors against the reference, the
final track's fit in every view), the offline tracks and the evaluation to the sink, and the
summary (``run.summary``).
:func:`run_to_files` adds the Rerun sink and the exports; :func:`command` is ``tracker run``.

The sink is anything with ``log_frame``, ``log_track``, ``log_series``, ``log_event``,
``log_uncertain``, ``log_summary_L``, ``send_review_blueprint``, ``style_series``, ``log_fit``,
``log_document``, ``log_hands`` and ``close`` (``review.rerun_log.RerunSink``, or ``None`` for no recording);
this module never imports rerun itself.
"""

from __future__ import annotations

import logging
import signal
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from tracker.choose.scale_prior import KEYPOINT_HEIGHT_MARGIN
from tracker.errors import ConfigError, MediaError, NothingTrackedError
from tracker.io.config import RecordingConfig, load_config
from tracker.measure.measurement import combined_sides, wrist_rays_seen
from tracker.run import hand_model, solver_warmup
from tracker.run.evaluation import (
    Evaluation,
    evaluate,
    evaluated_tracks,
    evaluation_summary,
    reference_miss_px,
    REFERENCE_MISS_SHARE,
)
from tracker.run.fit_setup import FIT_MAX_VERGENCE_DEG, fit_views
from tracker.run.fork_map import fork_map
from tracker.run.offline import OfflineTrack, run_offline
from tracker.run.params import candidate_params, make_params
from tracker.run.progress import Phase
from tracker.run.recording import Recording
from tracker.run.result import RunResult
from tracker.run.stages import hand_coverage
from tracker.run.stream import handling, stream
from tracker.run.summary import (
    L_edge_line,
    export_result,
    final_flags,
    frame_ranges,
    format_hands,
    format_summary,
    load_reference,
    result_columns,
    summarize,
    scale_reason,
    summary_markdown,
)
from tracker.run.verdict import (CONSISTENT, FAILED, VERDICT_RANGE_WHY, Triangulated, Verdict, judge, range_miss,
                                   triangulated)

log = logging.getLogger(__name__)
#: longer recordings are written without the .rrd footer, whose metadata the SDK holds in memory
FOOTER_MAX_FRAMES = 20_000


def open_recording(cfg: RecordingConfig, *, images: bool, recorded: bool, out_dir: Path | None = None,
                   progress: bool = False) -> Recording:
    """The recording's inputs, its videos opened when they are needed: for the ``.rrd``'s
    images (``images`` and ``recorded``: a sink is written) or for hand detection (eye detection
    runs only in hands mode, when a hand is hidden and the eye keypoints are missing).
    ``out_dir``, ``progress``: where ``keypoints.format = "detect"`` keeps its detections, and its progress."""
    return Recording(cfg, need_images=(images and recorded) or cfg.measurements.wrists == "hands",
                     out_dir=out_dir, progress=progress)


def run(cfg: RecordingConfig, *, sink=None, offline: bool = True, images: bool = True, progress: bool = False,
        max_frames: int | None = None, on_frame=None, rec: Recording | None = None) -> RunResult:
    """Run the whole tracker on a recording.

    Parameters
    ----------
    sink : recording sink (``review.rerun_log.RerunSink``) or None.
    offline : also run the offline passes (calibration, Viterbi, refinement, smoothing).
    images : pass JPEG images of the primary and stereo views to the sink.
    max_frames : stop after this many frames. on_frame : called with each frame index when done.
    rec : the recording already opened (:func:`open_recording` with the same ``images`` and
        sink), else it is opened here. It is closed at the end of the streaming pass.
    """
    if rec is None:
        rec = open_recording(cfg, images=images, recorded=sink is not None, progress=progress)
    cfg = rec.cfg   # measurements.joints = "auto" resolved on the recording's keypoints
    params = make_params(cfg, rec.cameras, rec.views)
    T = rec.n_frames if max_frames is None else min(rec.n_frames, max_frames)
    result, timings = stream(rec, params, sink, keep=offline, images=images, n_frames=T, progress=progress,
                             on_frame=on_frame)
    tri = _triangulated(result, params)   # for primary mode's gate in the offline pass and the verdict
    if offline and len(result.frames) > 0 and not result.interrupted:
        t0 = time.perf_counter()
        result = _offline_pass(result, params, progress, tri)
        timings["offline"] += time.perf_counter() - t0
    rec.close()
    if any(m.hands is not None for m in result.measurements):   # the hand segment: the hands are exported
        result = replace(result, hands=np.stack([m.hands if m.hands is not None else np.full((2, 3), np.nan)
                                                 for m in result.measurements]))
    result = replace(result, timings_s=dict(timings))
    ev = _evaluate(result, cfg, tri)
    if sink is not None:
        _log_offline(sink, result)
        _log_evaluation(sink, ev)
        _log_review(sink, result)
    summary = summarize(result, cfg)
    hands = hand_coverage(cfg, result.hand_outcomes)
    if hands is not None:
        summary["hands"] = hands
        # said as a problem when fewer than 90 % of the hands seen by both views were measured (issue 13's target)
        (log.warning if (hands["share"] or 0.0) < 0.9 else log.info)("%s", format_hands(hands).strip())
    summary.update(evaluation_summary(ev))
    v = _verdict(result, params, summary, tri)
    summary["verdict"] = v.line()
    summary["verdict_detail"] = v.as_dict()
    edge = L_edge_line(summary)
    if edge and not v.figures.get("scale_edge_within_range"):   # the data contradict the range: a problem
        log.warning("%s", edge)
    if v.kind == FAILED:
        log.warning("%s", v.line())
    if sink is not None:   # the frame ranges that are not consistent, each an event where it starts
        for first, last, kind in v.ranges:
            sink.log_event(first, "WARN" if kind == FAILED else "INFO",
                           f"verdict: {kind} on frames {first}-{last} ({VERDICT_RANGE_WHY[kind]})")
    return replace(result, summary=summary)


def _offline_pass(result: RunResult, params, progress: bool, tri: Triangulated | None) -> RunResult:
    """The offline pass on the streamed result. SIGINT or SIGTERM during it stops it: the online track
    of every frame is kept, as a stop during the streaming pass keeps the frames done (``interrupted``:
    the summary, the exports and the .rrd's footer are written, exit 130). tri : :func:`_triangulated`."""
    try:
        with handling((signal.SIGTERM,), _interrupt), Phase("offline pass", progress):
            off = run_offline(result.measurements, result.candidates, _offline_start_L(result, params), params, tri)
            if hand_model.applies(params, result.measurements):
                result, off = _choose_hand_model(result, params, off, tri)
    except KeyboardInterrupt:
        log.warning("interrupted in the offline pass: keeping the online track of every frame")
        return replace(result, interrupted=True)
    return _with_offline(result, off, params.cfg.review.uncertain_margin)


def _interrupt(signum, frame):  # noqa: ARG001
    raise KeyboardInterrupt


def _triangulated(result: RunResult, params) -> Triangulated | None:
    """The views' own triangulation of the keypoints read (``run.verdict.triangulated``), depth sigmas along
    the first view the mode fits (``run.fit_setup.fit_views``: primary mode's primary); None: no keypoints kept."""
    if result.keypoints_px is None or not result.views:
        return None
    return triangulated([params.cameras[v] for v in result.views], result.keypoints_px, fit_views(params)[1][0])


def _verdict(result: RunResult, params, summary: dict, tri: Triangulated | None) -> Verdict:
    """The run's verdict on itself (``run.verdict.judge``), in the views read (``tri``: :func:`_triangulated`)."""
    cfg = params.cfg
    if tri is None:
        return Verdict(CONSISTENT, (), (), {"note": "no keypoints kept"})
    views, kp, cams = result.views, result.keypoints_px, list(tri.cams)
    fit = fit_views(params)[1]   # the views the mode fits (result.views are params.views)
    held = views.index(cfg.cameras.stereo) if params.primary_mode and cfg.cameras.stereo in views else None
    no_meas = [i for i, fl in enumerate(final_flags(result)) if "bridged" in fl or "held" in fl]
    bridges = frame_ranges(np.asarray(result.frames)[no_meas]) if no_meas else []
    return judge(result.frames, result.final, kp, cams, fit_views=fit, held_out=held,
                 primary_mode=params.primary_mode, pixel_noise_px=cfg.measurements.pixel_noise_px,
                 scale_line=scale_reason(summary),   # known bones: L (so the chain at L = 1) stands for no height
                 chain_m_at_L1=None if cfg.skeleton.known_bones else float(result.proportions.chain_m().sum()),
                 max_vergence_deg=FIT_MAX_VERGENCE_DEG, height_margin=KEYPOINT_HEIGHT_MARGIN,
                 scale=(result.L, tuple(summary["L_window"]), tuple(summary["height_range_cm"])),
                 bridges=bridges, max_gap_frames=cfg.tracking.max_gap_frames, tri=tri)


def _choose_hand_model(result: RunResult, params, off: OfflineTrack,
                       tri: Triangulated | None) -> tuple[RunResult, OfflineTrack]:
    """``measurements.hand_segment = "auto"`` (``run.hand_model``): the offline pass on the hand
    segment's twins of the measurements too, where the hands carry the wrists, and the better of the
    two by the elbows' and shoulders' own stereo depths. The chosen model's measurements replace the
    result's (its hands are exported); the summary says which and why."""
    L0 = _offline_start_L(result, params)

    def offline_of(meas: list) -> OfflineTrack:
        cands = fork_map(lambda m: params.candidates(params.cparams, L0, m), meas, enabled=params.forks)
        return run_offline(meas, cands, L0, params, tri)

    off, meas, choice = hand_model.choose_hand_model(result.measurements, params, off, offline_of,
                                                     lambda o: o.smoothed)
    flags = result.flags
    if choice.model == hand_model.SEGMENT:   # the frame flags the segment's measure stage would have set
        flags = [fl + tuple(f"hand-segment-combined:{side}" for side in combined_sides(m.wrists, wrist_rays_seen(m.ray_d)))
                 for fl, m in zip(flags, meas)]
    return replace(result, measurements=meas, hand_model=choice, flags=flags), off


def _offline_start_L(result: RunResult, params) -> float:
    """The offline pass's starting body scale: the warm-up's (settled before any online choice, so no
    online-only setting reaches the offline pass), else the middle of the solver's window."""
    return float(result.L_warmup) if result.L_warmup is not None else params.cparams.typical_L()


def _with_offline(result: RunResult, off: OfflineTrack, max_margin: float) -> RunResult:
    """The run's result with the offline pass's choice (its candidates replace the streaming ones),
    its fill flags, and its runner-ups with the uncertain frames (margin below ``max_margin``)."""
    flags = result.flags
    if off.source:   # how the offline pass filled a frame it had no candidate for (choose.fill's flags)
        flags = [fl + ((s,) if s else ()) for fl, s in zip(flags, off.source)]
    doubt = {}
    if off.runner_ups is not None:
        doubt = {"runner_ups": off.runner_ups, "uncertain": off.runner_ups.uncertain(max_margin)}
    return replace(result, neck_offset_m=off.neck_offset_m, calibration=off.calibration, proportions=off.proportions,
                   candidates=off.candidates, offline_index=off.index, offline=off.joints, offline_margin=off.margin,
                   L=off.L if off.L is not None else result.L, smoothed=off.smoothed, flags=flags,
                   sigma_m=off.sigma_m, refinement_gate=off.refinement_gate, **doubt)


def _log_offline(sink, result: RunResult) -> None:
    f = result.frames
    if result.offline is not None:
        sink.log_track("offline", f, result.offline)
    if result.smoothed is not None:
        sink.log_track("smoothed", f, result.smoothed)
        if result.hands is not None and getattr(result.hand_model, "model", None) == hand_model.SEGMENT:
            # "auto" kept the hand segment: the streaming pass's per-frame entities are the hand-as-wrist
            # model's, so the smoothed track's hands are drawn here
            sink.log_hands("smoothed", f, result.smoothed[:, [0, 5]], result.hands)
    if result.offline_index is not None:
        cols = result_columns(result)
        sink.log_series("offline_residual_m", f, np.asarray(cols["residual_m"], dtype=np.float64))
        sink.log_series("offline_L", f, np.asarray(cols["L"], dtype=np.float64))
    if result.offline_margin is not None:   # inf (no distinct alternative) is left out of the plot
        sink.log_series("offline_margin", f, result.offline_margin)


def _log_review(sink, result: RunResult) -> None:
    """What points a reviewer somewhere: the uncertain frames with their runner-ups, the
    summary's L as a line, and the blueprint framed on the final track."""
    f = result.frames
    if result.uncertain is not None and result.runner_ups is not None:
        ru = result.runner_ups
        runner = np.full((len(f), 7, 3), np.nan)
        for t in np.flatnonzero(ru.index >= 0):
            runner[t] = result.candidates[t].joints[ru.index[t]]
        sink.log_uncertain(f, result.uncertain, ru.margin, ru.distance_m, runner)
    sink.log_summary_L(f, result.L)
    sink.send_review_blueprint(result.final, offline=result.offline_index is not None)


def _evaluate(result: RunResult, cfg: RecordingConfig, tri: Triangulated | None) -> Evaluation:
    """The run against its reference (when the config has one) and the final track's fit in every view read
    (``tri``: :func:`_triangulated`, whose cameras are the views read)."""
    ref = load_reference(cfg, len(result.frames))
    tracks = evaluated_tracks(result.online, result.offline, result.final)
    kp = result.keypoints_px
    cams = list(tri.cams) if tri is not None else []
    if ref is not None and cams:
        miss = reference_miss_px(cams, ref, kp)
        longest = max(max(c.size_wh) for c in cams)
        if miss > REFERENCE_MISS_SHARE * longest:   # a wrong axes mapping or unit: its errors say nothing
            log.warning("%s: the reference's elbows and shoulders miss the views' keypoints by %.0f px median "
                        "(%.0f %% of the image): it is not in this take's world; check reference.axes (%s) and its "
                        "units", cfg.reference.path, miss, 100.0 * miss / longest, cfg.reference.axes)
    return evaluate(result.frames, tracks, result.final, ref, cams, kp)


def _log_evaluation(sink, ev: Evaluation) -> None:
    """The reference skeleton, the per-joint error series, and each view's fit and reprojection series."""
    from tracker.geometry.skeleton import JOINT_NAMES
    from tracker.review.entities import (
        ERROR_TRACK_COLORS,
        FIT_RGB,
        REFERENCE_TRACK,
        error_series_name,
        reproj_series_name,
    )

    f = ev.frames
    if ev.reference is not None:
        sink.log_track(REFERENCE_TRACK, f, ev.reference)
    for track, err in ev.errors_mm.items():
        for j, joint in enumerate(JOINT_NAMES):
            name = error_series_name(track, joint)
            sink.style_series(name, ERROR_TRACK_COLORS.get(track, (255, 255, 255)), f"{track} {joint}")
            sink.log_series(name, f, err[:, j])
    if ev.projected_px is not None:
        for v, view in enumerate(ev.views):
            sink.log_fit(view, f, ev.projected_px[:, v], ev.detected_px[:, v])
            name = reproj_series_name(view)
            sink.style_series(name, FIT_RGB, f"{view} reprojection (median px)")
            sink.log_series(name, f, ev.reproj_median_px[:, v])


def _check_export_paths(paths: list[str]) -> list[Path]:
    """The ``--export`` paths, each a .csv, .json or .trc in a folder this process can write to
    (checked before the run, so that a run is not lost to its last step)."""
    out = []
    for p in paths:
        path = Path(p)
        if path.suffix.lower() not in (".csv", ".json", ".trc"):
            raise ConfigError(f"export format must be .csv, .json or .trc, got {path.name!r}", field="--export")
        if path.is_dir():
            raise MediaError("is a folder, not a file", path=path, field="--export")
        if not path.parent.is_dir():
            raise MediaError("output folder does not exist", path=path.parent, field="--export")
        try:
            with tempfile.TemporaryFile(dir=path.parent):
                pass
        except OSError as exc:
            raise MediaError(f"cannot write in this folder ({exc.strerror or exc})", path=path.parent,
                             field="--export") from None
        out.append(path)
    return out


def run_to_files(cfg: RecordingConfig, *, out: Path | None, exports: list[Path], offline: bool, images: bool,
                 progress: bool, on_frame=None) -> RunResult:
    """Run with a Rerun sink on ``out`` (None: no recording) and write the exports."""
    # the [limits] table is checked here, before the recording and the sink open: a bad value found
    # once the sink had opened ``out`` left a stub in place of the previous run's recording
    candidate_params(cfg)
    solver_warmup.start()   # compiles (first run) or loads the solver while the recording opens
    rec = open_recording(cfg, images=images, recorded=out is not None,   # opened once: its warnings said once
                         out_dir=out.parent if out is not None else None, progress=progress)
    cfg = rec.cfg   # measurements.joints = "auto" resolved
    sink = None
    try:
        if out is not None:
            from tracker.review.rerun_log import RerunSink

            footer = rec.n_frames <= FOOTER_MAX_FRAMES
            if not footer:
                log.warning("%d frames: %s is written without a footer to keep memory flat; `tracker repair %s` "
                            "adds it for the native viewer", rec.n_frames, out, out)
            sink = RerunSink(out, recording_name=cfg.name, cameras=list(rec.cameras.values()),
                             primary=cfg.cameras.primary, stereo=cfg.cameras.stereo, fps=cfg.fps, images=images,
                             up_axis=rec.up_axis,
                             write_footer=footer,   # keypoints alone (no frames): the 2D views at full resolution
                             max_image_px=cfg.output.max_image_px if rec.frames else 0)
    except BaseException:
        rec.close()
        raise
    try:
        result = run(cfg, sink=sink, offline=offline, images=images, progress=progress, on_frame=on_frame, rec=rec)
        if exports:
            export_result(result, cfg, exports)
        if sink is not None:
            s = result.summary
            sink.log_event(len(result.frames), "INFO", format_summary(s))
            sink.log_document(summary_markdown(s))
    except Exception:
        if sink is not None and not sink.closed:   # an earlier recording at `out` stays as it was
            sink.close(complete=False)
            log.warning("the run did not finish: what it recorded is in %s%s", sink.writing,
                        f"; {out} is unchanged" if out.exists() else "")
        raise
    finally:
        if sink is not None:
            sink.close()   # complete, or stopped by a signal (the run stopped where asked)
    return result


def _size_text(n_bytes: float) -> str:
    """``1234567`` -> ``"1.2 MB"`` (decimal units, as ``ls -h --si`` and file managers say)."""
    for unit, scale in (("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n_bytes >= scale:
            return f"{n_bytes / scale:.1f} {unit}"
    return f"{int(n_bytes)} B"


def outputs_text(out: Path | None, exports: list[Path], *, frames: int, fps: float, images: bool = True) -> str:
    """The lines after the summary of ``tracker run`` and ``tracker demo``: the recording's size and what
    a 60 s take would reach at its rate (its bytes per frame so far x fps x 60; with ``images``, the key
    that bounds it), the recording with how to open it, then each export."""
    lines = []
    if out is not None:
        size = out.stat().st_size if out.is_file() else 0
        if size and frames > 0:
            per_frame = size / frames
            hint = "; output.max_image_px bounds the images" if images else ""
            lines.append(f"  recording size: {_size_text(size)} for {frames} frames ({_size_text(per_frame)} a frame; "
                         f"a 60 s take at {fps:g} fps: about {_size_text(per_frame * fps * 60)}{hint})")
        lines.append(f"  recording: {out}  (open with: tracker view {out})")
    lines += [f"  export: {e}" for e in exports]
    return "\n".join(lines)


def command(args) -> int:
    cfg = load_config(args.config, args.set)
    out = Path(args.out) if args.out else cfg.outputs_dir / f"{cfg.name}.rrd"
    if out.is_dir():   # said before the run (the sink's failure left a stray line of the Rerun SDK's log)
        raise MediaError("is a folder: --out takes the .rrd file to write", path=out, field="--out")
    if args.export:
        exports = _check_export_paths(args.export)
    else:   # as the demo: a CSV beside the .rrd unless --no-export
        exports = [] if getattr(args, "no_export", False) else [out.with_suffix(".csv")]
        if exports and exports[0].is_dir():   # found now, not after the run
            raise MediaError("is a folder: the CSV beside the .rrd cannot be written (give --export FILE or "
                             "--no-export)", path=exports[0])
    offline = cfg.tracking.mode == "offline" if args.offline is None else args.offline
    images = cfg.output.images and not args.no_images
    result = run_to_files(cfg, out=out, exports=exports, offline=offline, images=images,
                          progress=not args.no_progress)
    print(format_summary(result.summary))
    print(outputs_text(out, exports, frames=len(result.frames), fps=cfg.fps, images=images and bool(cfg.video.paths)))
    if result.interrupted:
        return 130
    check_tracked(result, cfg)
    return 0


def check_tracked(result: RunResult, cfg: RecordingConfig) -> None:
    """Raise :class:`NothingTrackedError` (exit 1) when no frame has an estimate, saying why."""
    n = len(result.frames)
    if n == 0 or np.isfinite(result.final).any(axis=-1).any():
        return
    why = "; ".join(result.input_issues)
    if not why:
        flags = result.summary.get("flags") or {}
        why = ", ".join(f"{k} in {v} of {n} frames" for k, v in sorted(flags.items())) or f"no candidate in {n} frames"
        fig = (result.summary.get("verdict_detail") or {}).get("figures") or {}
        if fig.get("height_outside_range"):   # the configured height range admits no candidate
            why += "; " + range_miss(fig["height_cm_triangulated"], KEYPOINT_HEIGHT_MARGIN,
                                     result.summary["height_range_cm"])
    raise NothingTrackedError(f"no frame of {cfg.source or cfg.name} could be tracked: {why}")
