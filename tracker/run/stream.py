"""The streaming pass: frame by frame, read -> measure -> candidates -> online choice -> sink.

Memory stays flat in the number of frames apart from the small per-frame measurements and
candidates kept for the offline pass. The first ``WARMUP_FRAMES`` frames are buffered and the
online tracker locks on their warm-up choice (its only look-ahead, ``tracker.choose.warmup``).
Primary mode: the warm-up takes the shoulder width, the measured bones and the inner joints'
depths of its own frames (``run.scale_evidence``, as the offline pass takes them on the whole
recording), and each later frame's choice the L cost of the shoulder width of the frames so far
(``scale_evidence.RunningWidth``; ``measurements.shoulder_width``).
A SIGINT/SIGTERM finishes the current frame and keeps what is done. World metres.
"""

from __future__ import annotations

import contextlib
import logging
import signal
import time
from collections import Counter
from dataclasses import replace

import numpy as np

from tracker.choose.online import OnlineTracker
from tracker.choose.sequence_fit import OnlineFit
from tracker.choose.online_refine import OnlineUpdate, make_update
from tracker.choose.warmup import WARMUP_FRAMES, OnlineSetup, warm_up
from tracker.io.config import RecordingConfig
from tracker.measure.neck import neck_depth_costs, neck_depth_deviation, offset_neck, shift_neck
from tracker.run import solver_warmup
from tracker.run.fit_setup import fit_settings, fit_views, frame_depths, narrow_all_views
from tracker.run.measure_worker import MeasureAhead, MeasuredFrame, can_fork
from tracker.run.params import RunParams
from tracker.run.prefetch import Prefetcher, ReadFrame, jpeg_encoder, read_frame
from tracker.run.progress import Progress
from tracker.run.recording import Recording
from tracker.run.result import RunResult
from tracker.run.scale_evidence import RunningWidth, depth_cost_fn, scale_evidence, shoulder_points_of
from tracker.run.stages import StreamFrame, frame_record, measure_images, measure_keypoints
from tracker.types import Choice

#: the running shoulder width takes the frames' shoulder points in batches of this many frames (a
#: call's cost is nearly all per-call overhead; its median does not feel a few frames' delay)
WIDTH_BATCH = 10

log = logging.getLogger(__name__)


@contextlib.contextmanager
def handling(signums, handler):
    """``handler(signum, frame)`` for the signals ``signums`` while the context runs, the previous
    handlers restored after (outside the main thread nothing changes)."""
    prev = {}
    for s in signums:
        try:
            prev[s] = signal.signal(s, handler)
        except ValueError:  # not the main thread
            pass
    try:
        yield
    finally:
        for s, h in prev.items():
            signal.signal(s, h)


class _Stop:
    """SIGINT/SIGTERM during the streaming pass (:func:`handling`): finish the current frame, keep what is done."""

    signum: int | None = None

    def __call__(self, signum, frame) -> None:  # noqa: ARG002
        self.signum = signum


class StreamPass:
    """The streaming pass's state over one recording; :meth:`step` takes one frame.

    keep : keep every frame's measurement and candidates (the offline pass needs them; an
    online-only run keeps none). images : pass JPEGs of the logged views to the sink.
    """

    def __init__(self, rec: Recording, params: RunParams, sink, *, keep: bool, images: bool, n_frames: int) -> None:
        cfg: RecordingConfig = rec.cfg
        self.rec, self.params, self.sink, self.keep, self.images = rec, params, sink, keep, images
        self.timings: Counter = Counter()
        self.hand_outcomes: Counter = Counter()   # hands mode: each frame's ImageMeasures.hand_outcomes
        self.tracker = OnlineTracker(params.tparams)
        self.warm: list[StreamFrame] = []   # buffered warm-up frames
        self.setup: OnlineSetup | None = None
        self.update: OnlineUpdate | None = None   # the online filter's anisotropic update (built at the warm-up)
        self.fit: OnlineFit | None = None         # the sliding-window fit of the online estimate (idem)
        self.fit_vidx: list[int] = []
        self.log_s = 0.0                     # time spent logging inside the current frame
        self.measurements: list = []
        self.cand_seq: list = []
        self.flags: list[tuple[str, ...]] = []
        self.online = np.full((n_frames, 7, 3), np.nan)
        self.online_idx = np.full(n_frames, -1)
        # each view's 2D joints (Measurement.uv_px), kept for the fit drawn after the offline pass:
        # 100k frames x 4 views = 22 MB
        self.keypoints_px = np.full((n_frames, len(rec.views), 7, 2), np.nan, dtype=np.float32)
        self.modes: list[str] = []
        self.chosen: dict[str, list] = {"branch": [], "L": [], "residual_m": []}
        self.prev_mode: str | None = None
        self.L_track = params.cparams.typical_L()
        # primary mode, ``measurements.shoulder_width``: the running shoulder width (built at the warm-up)
        self.widths: RunningWidth | None = None
        self.width_wait: list = []   # the measurements not yet in ``widths``
        self.logged_views = [v for v in (cfg.cameras.primary, cfg.cameras.stereo) if v in rec.frames]
        if sink is not None:
            for w in rec.warnings:
                sink.log_event(0, "WARN", w)

    def _emit(self, frame: StreamFrame, choice: Choice) -> None:
        """Store one frame's online choice and log it to the sink (in frame order)."""
        t_log = time.perf_counter()
        t, meas, cands = frame.t, frame.meas, frame.cands
        self.online[t] = choice.joints
        self.online_idx[t] = choice.index
        self.keypoints_px[t] = meas.uv_px
        self.modes.append(meas.mode)
        k = choice.index
        self.chosen["branch"].append(cands.branch[k] if k >= 0 else "")
        self.chosen["L"].append(float(cands.L[k]) if k >= 0 else float("nan"))
        self.chosen["residual_m"].append(float(cands.residual[k]) if k >= 0 else float("nan"))
        flags = tuple(frame.flags) + tuple(choice.flags)
        if len(cands) == 0:
            flags += ("no-solution",)
        self.flags.append(flags)
        if self.sink is not None:
            self.sink.log_frame(frame_record(self.rec, frame, choice, self.prev_mode))
        self.prev_mode = meas.mode
        self.log_s += time.perf_counter() - t_log

    def finish_warmup(self) -> None:
        """Settle the online parameters on the buffered frames, lock on their choice, emit them."""
        p = self.params
        meas = [f.meas for f in self.warm]
        # primary mode's scale evidence on the warm-up frames only (run.scale_evidence; none in all-views)
        ev = scale_evidence(meas, p, p.cparams.proportions)
        su = warm_up(meas, [f.cands for f in self.warm], p.cparams, p.tparams, p.primary,
                     p.candidates, primary_mode=p.primary_mode, width_m=ev.width_m, arms=ev.arms,
                     more_unary=depth_cost_fn(ev.inner, p.primary))
        self.tracker = OnlineTracker(su.tparams)
        var = su.tparams.L_std ** 2 if su.L_ref is not None else None
        if self.rec.cfg.tracking.online_refine:
            self.update = make_update(p.cameras, p.views, self.rec.cfg.cameras.primary, su.tparams.meas_std_m)
            for c, k in zip(su.candidates, su.index):   # the bones of the warm-up (its look-ahead)
                if k >= 0:
                    self.update.observe(c.joints[k])
        ups = None if self.update is None else [self.update.bound(m) for m in su.measurements]
        choices = self.tracker.start_from(su.candidates, su.index, su.L_ref, var, updates=ups)
        self._start_fit(su, choices)
        for f, m, c, ch in zip(self.warm, su.measurements, su.candidates, choices):
            self._emit(f._replace(meas=m, cands=c), self._fitted(m, ch))
        if su.L_ref is not None:
            self.L_track = float(su.L_ref)
        log.info("online warm-up over %d frames: L %s, N offset correction %.3f m", len(self.warm), su.L_ref,
                 su.neck_correction_m)
        if p.primary_mode and self.rec.cfg.measurements.shoulder_width:
            self.widths = RunningWidth()
            self.widths.add(ev.shoulders)   # the warm-up's own shoulder points (scale_evidence)
        self.warm.clear()
        self.setup = su

    def _start_fit(self, su: OnlineSetup, choices: list[Choice]) -> None:
        """Build the sliding-window fit when ``tracking.online_fit`` asks for it ("auto": where the
        offline pass takes the sequence fit, judged on the warm-up's choice), with the sequence fit's
        settings (bones from the warm-up's scale and spread)."""
        p, cfg = self.params, self.rec.cfg
        mode = cfg.tracking.online_fit
        warm = np.stack([c.joints for c in choices]) if choices else np.full((0, 7, 3), np.nan)
        if mode == "off" or not np.isfinite(warm).any():
            return
        if mode == "auto" and not narrow_all_views(p, warm, "online fit"):
            return
        cams, self.fit_vidx = fit_views(p)
        L = float(su.L_ref) if su.L_ref is not None else p.cparams.typical_L()
        self.fit = OnlineFit(cams, fit_settings(p, L, su.cparams.proportions, warm), p.primary)

    def _fitted(self, meas, choice: Choice) -> Choice:
        """The choice with its joints from the sliding-window fit (unchanged without one); a new
        or lost track starts a new window."""
        if self.fit is None:
            return choice
        if "reinit" in choice.flags or "lost" in choice.flags:
            self.fit.reset()
        z, zs = frame_depths(meas, self.params)
        b, bs = None, None
        if self.update is not None:   # this person's bones learned so far (the online update's)
            b = self.update.bones.lengths()
            bs = self.update.bone_rel_std * float(np.nanmean(b)) if np.isfinite(b).any() else None
        return replace(choice, joints=self.fit.step(choice.joints, meas.uv_px[self.fit_vidx], z, zs, b, bs))

    def _candidates(self, meas):
        """This frame's streaming candidates (and its measurement, N re-placed when online-only)."""
        p, su = self.params, self.setup
        if su is not None and not self.keep:
            # online only: nobody needs the default-parameter candidates, build the online ones once
            meas = shift_neck(p.primary, meas, su.neck_correction_m)
            return meas, p.candidates(su.cparams, self.L_track, meas)
        return meas, p.candidates(p.cparams, self.L_track, meas)

    def _choose(self, frame: StreamFrame) -> None:
        """The online choice of one frame after the warm-up (N re-placed by the learned correction)."""
        p, su = self.params, self.setup
        meas, cands = frame.meas, frame.cands
        m_on = meas if not self.keep else shift_neck(p.primary, meas, su.neck_correction_m)
        c_on = cands
        if self.keep and (su.cparams is not p.cparams or m_on is not meas):
            c_on = p.candidates(su.cparams, self.L_track, m_on)
        extra = None
        if np.isfinite(su.neck_std_m):
            extra = neck_depth_costs([neck_depth_deviation(c_on, m_on, p.primary)], [m_on.neck_std_m],
                                     su.neck_std_m)[0]
        if self.widths is not None:   # the running shoulder width's L (causal: the frames so far)
            self.width_wait.append(m_on)
            if len(self.width_wait) >= WIDTH_BATCH:
                self.widths.add(shoulder_points_of(self.width_wait, p))
                self.width_wait.clear()
            wc = self.widths.L_cost(c_on.L, su.cparams.proportions.shoulder_width_cm) if len(c_on) else None
            if wc is not None:
                extra = wc if extra is None else extra + wc
        choice = self.tracker.step(c_on, extra, None if self.update is None else self.update.bound(m_on))
        if self.update is not None and choice.index >= 0:
            self.update.observe(c_on.joints[choice.index])   # after its own frame: causal
        if np.isfinite(choice.L):
            self.L_track = float(choice.L)
        self._emit(frame._replace(meas=m_on, cands=c_on), self._fitted(m_on, choice))

    def encoder(self):
        """The JPEG encoder of the logged views (images -> bytes), or None when no JPEGs are logged."""
        if self.sink is None or not self.images:
            return None
        out = self.rec.cfg.output
        return jpeg_encoder(self.logged_views, int(out.jpeg_quality), int(out.max_image_px))

    def step(self, t: int, frame_read: ReadFrame | MeasuredFrame | None = None) -> None:
        """Read (unless ``frame_read`` holds frame ``t`` read ahead, or read and image-measured
        by the worker process), measure, solve and choose frame ``t`` (buffered during the warm-up)."""
        cfg, timings = self.rec.cfg, self.timings
        if frame_read is None:   # read here (stream() reads ahead in a thread and counts its time)
            frame_read = read_frame(self.rec, t, self.encoder(), timings)
            timings["log"] += timings.pop("encode")
        im = None
        if isinstance(frame_read, MeasuredFrame):   # the images measured by the worker process
            frame_read, im, dets = frame_read
        kp, imgs, frame_flags, jpegs = frame_read
        t1 = time.perf_counter()
        if im is None:
            dets: dict[str, dict[str, np.ndarray]] = {}
            im = measure_images(self.rec, t, kp, imgs, frame_flags, dets)
        self.hand_outcomes.update(im.hand_outcomes)
        meas = measure_keypoints(self.rec, t, kp, im)
        meas = offset_neck(self.params.primary, meas, cfg.measurements.eye_neck_offset_m)
        t2 = time.perf_counter()
        timings["measure"] += t2 - t1
        meas, cands = self._candidates(meas)
        t3 = time.perf_counter()
        timings["solve"] += t3 - t2
        if self.keep:
            self.measurements.append(meas)
            self.cand_seq.append(cands)
        frame = StreamFrame(t, meas, cands, frame_flags, kp, jpegs, dets)
        if self.setup is None:   # warm-up: buffered (module docstring)
            self.warm.append(frame)
            if len(self.warm) >= WARMUP_FRAMES:
                self.finish_warmup()
        else:
            self._choose(frame)
        t4 = time.perf_counter()
        timings["track"] += t4 - t3 - self.log_s
        timings["log"] += self.log_s
        self.log_s = 0.0

    def result(self, interrupted: bool) -> RunResult:
        """The online track of the frames done (warm-up frames still buffered are chosen first)."""
        if self.setup is None and self.warm:   # a recording (or an interrupted run) shorter than the warm-up
            self.finish_warmup()
        n = len(self.modes)
        Ls = np.asarray(self.chosen["L"], dtype=np.float64)
        L_med = float(np.nanmedian(Ls)) if np.any(np.isfinite(Ls)) else float("nan")
        return RunResult(np.arange(n), self.online[:n], None, None, self.online_idx[:n], None, self.cand_seq,
                         self.measurements, self.modes, self.chosen, self.flags, self.params.cparams.proportions,
                         self.rec.cfg.skeleton.proportions(), L_med, interrupted=interrupted, views=tuple(self.rec.views),
                         keypoints_px=self.keypoints_px[:n], hand_outcomes=dict(self.hand_outcomes),
                         joints_note=self.rec.joints_note, up_axis=self.rec.up_axis,
                         L_warmup=None if self.setup is None else self.setup.L_ref)


def stream(rec: Recording, params: RunParams, sink, *, keep: bool, images: bool, n_frames: int,
           progress: bool = False, on_frame=None) -> tuple[RunResult, Counter]:
    """Run the streaming pass over the first ``n_frames`` frames; returns the online result and timings (s)."""
    sp = StreamPass(rec, params, sink, keep=keep, images=images, n_frames=n_frames)
    compile_s = solver_warmup.wait()   # the solver's kernels, compiled while the recording opened
    if compile_s >= 0.01:
        sp.timings["compile"] += compile_s
    sp.timings["read"] += 0.0   # the key made here: first in the summary's time line
    bar = Progress(n_frames, progress)
    interrupted = False
    ahead = None
    if rec.frames:   # images to decode (keypoints alone are not read ahead: run.prefetch)
        # the images' work in a forked process where it can run (run.measure_worker), else read ahead here
        worker = params.forks and can_fork() and n_frames > 1
        ahead = (MeasureAhead if worker else Prefetcher)(rec, n_frames, sp.encoder())
    stop = _Stop()
    with handling((signal.SIGINT, signal.SIGTERM), stop), (ahead or contextlib.nullcontext()):
        for t in range(n_frames):
            if stop.signum is not None:
                interrupted = True
                log.warning("signal %d: stopping after frame %d; keeping what is computed", stop.signum, t)
                break
            sp.step(t, ahead.get(t) if ahead is not None else None)
            bar.update(t)
            if on_frame is not None:
                on_frame(t)
        if stop.signum is not None and not interrupted:
            # a signal during the last frame: every frame is done, but the run stops here (no offline pass)
            interrupted = True
            log.warning("signal %d: stopping after the last frame; keeping what is computed", stop.signum)
    if ahead is not None:   # the reader thread's own time (beside the main thread's) and what waiting cost
        sp.timings["read"] += ahead.timings["read"]
        sp.timings["log"] += ahead.timings["encode"]   # the JPEGs are the recording's cost
        sp.timings["read_wait"] += ahead.timings["wait"]
        sp.timings["measure"] += ahead.timings.get("measure", 0.0)   # the worker's image measures
    # per-frame input problems, one line per view and kind (the frames' flags keep the detail)
    result = replace(sp.result(interrupted), input_issues=rec.issue_lines())
    bar.close()
    for line in result.input_issues:
        log.warning("%s", line)
    return result, sp.timings
