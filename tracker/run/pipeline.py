"""The tracker end to end: recording config -> measurements -> candidates -> choice -> outputs.

:func:`run` composes the stages: open the recording (``run.recording``), build the stages'
settings once (``run.params``), the streaming pass (``run.stream``: measure, candidates,
online choice, sink), the offline pass (``run.offline``: calibration, Viterbi, smoothing,
refinement), then the offline tracks to the sink and the summary (``run.summary``).
:func:`run_to_files` adds the Rerun sink and the exports; :func:`command` is ``tracker run``.

The sink is anything with ``log_frame``, ``log_track``, ``log_series``, ``log_event``,
``log_uncertain``, ``log_summary_L``, ``send_review_blueprint`` and ``close``
(``review.rerun_log.RerunSink``, or ``None`` for no recording); this module never imports
rerun itself.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import numpy as np

from tracker.errors import ConfigError
from tracker.io.config import RecordingConfig, load_config
from tracker.run.offline import OfflineTrack, run_offline
from tracker.run.params import make_params
from tracker.run.recording import Recording
from tracker.run.result import RunResult
from tracker.run.stream import stream
from tracker.run.summary import export_result, format_summary, result_columns, summarize

log = logging.getLogger(__name__)
#: longer recordings are written without the .rrd footer, whose metadata the SDK holds in memory
FOOTER_MAX_FRAMES = 20_000


def run(cfg: RecordingConfig, *, sink=None, offline: bool = True, images: bool = True, progress: bool = False,
        max_frames: int | None = None, on_frame=None) -> RunResult:
    """Run the whole tracker on a recording.

    Parameters
    ----------
    sink : recording sink (``review.rerun_log.RerunSink``) or None.
    offline : also run the offline passes (calibration, Viterbi, refinement, smoothing).
    images : pass JPEG images of the primary and stereo views to the sink.
    max_frames : stop after this many frames. on_frame : called with each frame index when done.
    """
    # frames are decoded only for the recording or for hand detection (eye detection runs only
    # in hands mode, when a hand is hidden and the eye keypoints are missing)
    need_images = (images and sink is not None) or cfg.measurements.wrists == "hands"
    rec = Recording(cfg, need_images=need_images)
    params = make_params(cfg, rec.cameras, rec.views)
    T = rec.n_frames if max_frames is None else min(rec.n_frames, max_frames)
    result, timings = stream(rec, params, sink, keep=offline, images=images, n_frames=T, progress=progress,
                             on_frame=on_frame)
    if offline and len(result.frames) > 0 and not result.interrupted:
        t0 = time.perf_counter()
        off = run_offline(result.measurements, result.candidates, result.L, params, cfg, online=result.online)
        _apply_offline(result, off)
        _apply_doubt(result, off, cfg.review.uncertain_margin)
        timings["offline"] += time.perf_counter() - t0
    rec.close()
    result.timings_s = dict(timings)
    if sink is not None:
        _log_offline(sink, result)
        _log_review(sink, result)
    result.summary = summarize(result, cfg)
    return result


def _apply_offline(result: RunResult, off: OfflineTrack) -> None:
    """The offline pass's choice into the run's result (its candidates replace the streaming ones)."""
    result.neck_offset_m = off.neck_offset_m
    result.proportions = off.proportions
    result.candidates = off.candidates
    result.offline_index = off.index
    result.offline = off.joints
    result.offline_margin = off.margin
    if off.L is not None:
        result.L = off.L
    result.smoothed = off.smoothed
    if off.source:   # how the offline pass filled a frame it had no candidate for (choose.fill's flags)
        result.flags = [fl + ((s,) if s else ()) for fl, s in zip(result.flags, off.source)]


def _apply_doubt(result: RunResult, off: OfflineTrack, max_margin: float) -> None:
    """The offline choice's runner-ups and uncertain frames (margin below ``max_margin``) into the result."""
    if off.runner_ups is not None:
        result.runner_ups = off.runner_ups
        result.uncertain = off.runner_ups.uncertain(max_margin)


def _log_offline(sink, result: RunResult) -> None:
    f = result.frames
    if result.offline is not None:
        sink.log_track("offline", f, result.offline)
    if result.smoothed is not None:
        sink.log_track("smoothed", f, result.smoothed)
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


def _check_export_paths(paths: list[str]) -> list[Path]:
    out = []
    for p in paths:
        path = Path(p)
        if path.suffix.lower() not in (".csv", ".json", ".trc"):
            raise ConfigError(f"export format must be .csv, .json or .trc, got {path.name!r}", field="--export")
        out.append(path)
    return out


def run_to_files(cfg: RecordingConfig, *, out: Path | None, exports: list[Path], offline: bool, images: bool,
                 progress: bool, on_frame=None) -> RunResult:
    """Run with a Rerun sink on ``out`` (None: no recording) and write the exports."""
    sink = None
    if out is not None:
        from tracker.io.keypoints import open_keypoints
        from tracker.review.rerun_log import RerunSink

        cams = cfg.load_cameras()
        n_frames = max(len(s) for s in open_keypoints(cfg.keypoints, tuple(cfg.views) or tuple(cams)).values())
        footer = n_frames <= FOOTER_MAX_FRAMES
        if not footer:
            log.warning("%d frames: %s is written without a footer to keep memory flat; `tracker repair %s` "
                        "adds it for the native viewer", n_frames, out, out)
        sink = RerunSink(out, recording_name=cfg.name, cameras=list(cams.values()), primary=cfg.cameras.primary,
                         stereo=cfg.cameras.stereo, fps=cfg.fps, images=images, write_footer=footer)
    try:
        result = run(cfg, sink=sink, offline=offline, images=images, progress=progress, on_frame=on_frame)
        if exports:
            export_result(result, cfg, exports)
        if sink is not None:
            s = result.summary
            sink.log_event(len(result.frames), "INFO", format_summary(s))
    finally:
        if sink is not None:
            sink.close()
    return result


def command(args) -> int:
    cfg = load_config(args.config, args.set)
    exports = _check_export_paths(args.export)
    offline = cfg.tracking.mode == "offline" if args.offline is None else args.offline
    images = cfg.output.images and not args.no_images
    out = Path(args.out) if args.out else cfg.root / "recordings" / f"{cfg.name}.rrd"
    result = run_to_files(cfg, out=out, exports=exports, offline=offline, images=images,
                          progress=not args.no_progress)
    print(format_summary(result.summary))
    print(f"  recording: {out}")
    for e in exports:
        print(f"  export: {e}")
    return 130 if result.interrupted else 0
