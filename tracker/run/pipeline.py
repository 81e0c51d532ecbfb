"""The tracker end to end: recording config -> measurements -> candidates -> choice -> outputs.

Streaming pass (memory flat in the number of frames apart from the small per-frame
measurements kept for the offline pass): read keypoints (and frames when needed), measure,
solve every branch, choose online, log the frame to the sink. Offline passes, after the
stream: proportion calibration, global (Viterbi) choice on the recomputed candidates,
refinement and RTS smoothing, then the offline tracks and exports.

The sink is anything with ``log_frame``, ``log_track``, ``log_series``, ``log_event`` and
``close`` (``rerun_log.RerunSink``, or ``None`` for no recording); this module never imports
rerun itself.
"""

from __future__ import annotations

import logging
import signal
import sys
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from tracker.choose.candidates import CandidateParams, build_candidates, neck_depth_deviation, with_reprojection
from tracker.choose.kalman import TrackingParams
from tracker.choose.online import OnlineTracker
from tracker.choose.viterbi import neck_depth_costs
from tracker.errors import ConfigError, TrackerError
from tracker.geometry.camera import Camera
from tracker.geometry.plausibility import JointLimits
from tracker.geometry.skeleton import JOINT_NAMES, Joint, Proportions
from tracker.io.config import KNOWN_BONES_L_WINDOW, RecordingConfig, load_config
from tracker.io.keypoints import empty_record
from tracker.measure.measurement import KP_L_EYE, KP_R_EYE, Measurement, measure_frame, shift_neck, skeleton_pixels
from tracker.run.recording import Recording
from tracker.run.result import RunResult
from tracker.types import Choice, FrameCandidates, FrameRecord, ViewObservation

log = logging.getLogger(__name__)
ARM_JOINTS = [Joint.R_ELBOW, Joint.R_SHOULDER, Joint.L_SHOULDER, Joint.L_ELBOW]
#: longer recordings are written without the .rrd footer, whose metadata the SDK holds in memory
FOOTER_MAX_FRAMES = 20_000


class _Stop:
    """SIGINT/SIGTERM during the streaming pass: finish the current frame, keep what is done."""

    def __init__(self) -> None:
        self.signum: int | None = None
        self._prev = {}

    def __enter__(self) -> "_Stop":
        for s in (signal.SIGINT, signal.SIGTERM):
            try:
                self._prev[s] = signal.signal(s, self._handle)
            except ValueError:  # not the main thread
                pass
        return self

    def _handle(self, signum, frame) -> None:  # noqa: ARG002
        self.signum = signum

    def __exit__(self, *exc) -> None:
        for s, h in self._prev.items():
            signal.signal(s, h)


class _Progress:
    def __init__(self, total: int, enabled: bool) -> None:
        self.total, self.enabled = total, enabled and sys.stderr.isatty()
        self.t0 = time.perf_counter()
        self.last = 0.0

    def update(self, i: int) -> None:
        if not self.enabled:
            return
        now = time.perf_counter()
        if now - self.last < 0.2 and i + 1 < self.total:
            return
        self.last = now
        fps = (i + 1) / max(now - self.t0, 1e-9)
        width = 30
        done = int(width * (i + 1) / max(self.total, 1))
        sys.stderr.write(f"\r[{'#' * done}{'.' * (width - done)}] {i + 1}/{self.total} frames {fps:6.1f} fps")
        sys.stderr.flush()

    def close(self) -> None:
        if self.enabled:
            sys.stderr.write("\n")


def _tracking_params(cfg: RecordingConfig, cameras: dict[str, Camera]) -> TrackingParams:
    """The temporal stage's settings from the config.

    ``tracking.gate_chi2`` is a threshold on one joint's squared Mahalanobis distance (3 dof);
    the filter gates on the probability it stands for, applied to every measured dimension.
    """
    from scipy.stats import chi2

    P = cameras[cfg.cameras.primary]
    return TrackingParams(
        fps=cfg.fps, pixel_noise_px=cfg.measurements.pixel_noise_px, focal_px=float(abs(P.K[0, 0])),
        accel_std_m_s2=cfg.tracking.accel_std_m_s2, max_gap_frames=cfg.tracking.max_gap_frames,
        gate_chi2=float(min(chi2.cdf(cfg.tracking.gate_chi2, 3), 1.0 - 1e-12)))


def _candidate_params(cfg: RecordingConfig) -> CandidateParams:
    try:
        limits = JointLimits.from_mapping(dict(cfg.limits))
    except TrackerError as exc:
        raise ConfigError(str(exc), path=cfg.source, field="limits") from None
    L_range = None
    if cfg.skeleton.known_bones:
        L_range = (1.0 / (1.0 + KNOWN_BONES_L_WINDOW), 1.0 + KNOWN_BONES_L_WINDOW)
    return CandidateParams(proportions=cfg.skeleton.proportions(),
                           height=cfg.skeleton.height_range(), limits=limits, L_range=L_range)


def _measure(rec: Recording, t: int, kp: dict, images: dict, flags: list[str],
             detections: dict[str, dict[str, np.ndarray]]) -> Measurement:
    """One frame's measurement, with hand and eye detection when the config asks for them.

    ``detections`` is filled per view with ``hands`` and ``eyes`` (2, 2) pixels for the recording.
    """
    from tracker.measure import detectors, stereo

    cfg = rec.cfg
    P, S = cfg.cameras.primary, cfg.cameras.stereo
    cams = rec.cameras
    uv = {v: kp[v][0] for v in rec.views}
    conf = {v: kp[v][1] for v in rec.views}
    noise = cfg.measurements.pixel_noise_px
    wrists = wstd = None
    sources: list[str] = []
    if cfg.measurements.wrists == "hands":
        wrists, wstd = np.full((2, 3), np.nan), np.full(2, np.nan)
        ip, is_ = images.get(P), images.get(S)
        if ip is None or is_ is None:
            flags.append("no-image")
        else:
            hands_p = detectors.detect_hands(ip, uv[P], conf[P])
            hands_s = detectors.detect_hands(is_, uv[S], conf[S])
            for v, hs in ((P, hands_p), (S, hands_s)):
                detections.setdefault(v, {})["hands"] = np.stack([h.centroid_px for h in hs])
            for side_i, wrist_kp in enumerate((0, 5)):
                # pixel noise from the blob size (stereo's default), not the keypoints' noise
                m = stereo.hand_depth_from_detections(cams[P], cams[S], hands_p[side_i], hands_s[side_i],
                                                      uv[P][wrist_kp])
                if m is not None and np.all(np.isfinite(m.point_world)):
                    wrists[side_i], wstd[side_i] = m.point_world, m.depth_std_m
            sources.append("wrists:hand-stereo")
    neck = nstd = None
    if cfg.measurements.neck == "eyes":
        eyes_kp_ok = all(np.all(np.isfinite(uv[v][[KP_R_EYE, KP_L_EYE]])) for v in (P, S))
        hands_missing = wrists is not None and not np.all(np.isfinite(wrists))
        if not eyes_kp_ok and hands_missing and images.get(P) is not None and images.get(S) is not None:
            # Haar is costly on a full frame: only when a hand is hidden, in the head's predicted region.
            dets = []
            for v in (P, S):
                region = detectors.eye_search_region(uv[v], conf[v])
                dets.append(detectors.detect_eyes(images[v], search_xywh=region))
                detections.setdefault(v, {})["eyes"] = np.asarray(dets[-1].eyes_px, dtype=np.float64)
            nk = skeleton_pixels(uv[P])[Joint.NECK]
            m = stereo.eyes_depth(cams[P], cams[S], dets[0], dets[1], nk, pixel_std_px=noise)
            if m is not None and np.all(np.isfinite(m.point_world)):
                neck, nstd = m.point_world, m.depth_std_m
                sources.append("neck:eye-detection")
    else:
        neck = np.full(3, np.nan)
        nstd = float("nan")
    return measure_frame(t, cams, rec.views, P, S, uv, joints_mode=cfg.measurements.joints, pixel_std_px=noise,
                         wrists_override=wrists, wrist_std_override=wstd, neck_override=neck,
                         neck_std_override=nstd, sources=tuple(sources))


def _skeleton_conf(conf9: np.ndarray) -> np.ndarray:
    """(9,) keypoint confidences -> (7,) skeleton joints' (Neck: the weaker shoulder), 0 = unseen."""
    c = np.nan_to_num(np.asarray(conf9, dtype=np.float64))
    return np.concatenate([c[:6], [min(c[2], c[3])]])


def _scoring_views(cfg: RecordingConfig, views: tuple[str, ...]) -> list[int]:
    """Views whose reprojection scores candidates: the primary only in "primary" mode (the paper's premise)."""
    if cfg.measurements.joints == "all-views":
        return list(range(len(views)))
    return [views.index(cfg.cameras.primary)]


def _events(t: int, meas: Measurement, cands: FrameCandidates, choice: Choice, prev_mode: str | None,
            frame_flags: list[str]) -> list[tuple[str, str]]:
    ev = []
    if meas.mode != prev_mode:
        level = "INFO" if meas.mode == "chain4" else "WARN"
        ev.append((level, f"frame {t}: measurement mode {meas.mode}"))
    if len(cands) == 0:
        ev.append(("WARN", f"frame {t}: no feasible solution ({meas.mode})"))
    elif not np.any(cands.plausible):
        ev.append(("WARN", f"frame {t}: no plausible candidate among {len(cands)}"))
    for f in choice.flags:
        if f in ("coast", "reinit", "lost", "dropped"):
            ev.append(("WARN", f"frame {t}: tracker {f}"))
    for f in frame_flags:
        ev.append(("ERROR" if f.startswith("bad") else "WARN", f"frame {t}: {f}"))
    return ev


def run(cfg: RecordingConfig, *, sink=None, offline: bool = True, images: bool = True, progress: bool = False,
        max_frames: int | None = None, on_frame=None) -> RunResult:
    """Run the whole tracker on a recording.

    Parameters
    ----------
    sink : recording sink (``rerun_log.RerunSink``) or None.
    offline : also run the offline passes (calibration, Viterbi, refinement, smoothing).
    images : pass JPEG images of the primary and stereo views to the sink.
    max_frames : stop after this many frames. on_frame : called with each frame index when done.
    """
    timings = Counter()
    # frames are decoded only for the recording or for hand detection (eye detection runs only
    # in hands mode, when a hand is hidden and the eye keypoints are missing)
    need_images = (images and sink is not None) or cfg.measurements.wrists == "hands"
    rec = Recording(cfg, need_images=need_images)
    T = rec.n_frames if max_frames is None else min(rec.n_frames, max_frames)
    cams = rec.cameras
    P = cams[cfg.cameras.primary]
    forward = P.forward
    cparams = _candidate_params(cfg)
    tparams = _tracking_params(cfg, cams)
    score_idx = _scoring_views(cfg, rec.views)
    score_cams = [cams[rec.views[i]] for i in score_idx]
    logged_views = [v for v in (cfg.cameras.primary, cfg.cameras.stereo) if v in rec.frames]
    jpeg_q = [int(cv2.IMWRITE_JPEG_QUALITY), int(cfg.output.jpeg_quality)]

    tracker = OnlineTracker(tparams)
    from tracker.run.offline import WARMUP_FRAMES, warm_up

    warmup_frames = WARMUP_FRAMES
    warm: list[tuple] = []   # buffered warm-up frames: (t, meas, cands, flags, keypoints, jpegs, detections)
    setup = None             # offline.OnlineSetup once the warm-up is done
    log_s = [0.0]            # time spent logging inside the current frame
    measurements: list[Measurement] = []
    cand_seq: list[FrameCandidates] = []
    all_flags: list[tuple[str, ...]] = []
    online = np.full((T, 7, 3), np.nan)
    online_idx = np.full(T, -1)
    modes: list[str] = []
    chosen: dict[str, list] = {"branch": [], "L": [], "residual_m": []}
    keep = offline  # the offline pass needs every frame's candidates; online runs keep none
    bar = _Progress(T, progress)
    prev_mode = None
    L_track = cparams.typical_L()
    interrupted = False
    if sink is not None:
        for w in rec.warnings:
            sink.log_event(0, "WARN", w)
    def _emit(frame: tuple, choice: Choice) -> None:
        """Store one frame's online choice and log it to the sink (in frame order)."""
        nonlocal prev_mode
        t_log = time.perf_counter()
        t, meas, cands, frame_flags, kp, jpegs, dets = frame
        online[t] = choice.joints
        online_idx[t] = choice.index
        modes.append(meas.mode)
        k = choice.index
        chosen["branch"].append(cands.branch[k] if k >= 0 else "")
        chosen["L"].append(float(cands.L[k]) if k >= 0 else float("nan"))
        chosen["residual_m"].append(float(cands.residual[k]) if k >= 0 else float("nan"))
        flags = tuple(frame_flags) + tuple(choice.flags)
        if len(cands) == 0:
            flags += ("no-solution",)
        all_flags.append(flags)
        if sink is not None:
            views = []
            for i, v in enumerate(rec.views):
                d = dets.get(v, {})
                eyes = d.get("eyes", kp[v][0][[KP_R_EYE, KP_L_EYE]])  # detected, else the eye keypoints
                views.append(ViewObservation(v, meas.uv_px[i], _skeleton_conf(kp[v][1]),
                                             hands=d.get("hands", np.full((2, 2), np.nan)), eyes=eyes,
                                             image_jpeg=jpegs.get(v)))
            ro, rd, rl = [], [], []
            for j in ARM_JOINTS:
                if np.all(np.isfinite(meas.ray_d[j])):
                    ro.append(meas.ray_o[j])
                    rd.append(meas.ray_d[j])
                    rl.append(f"{cfg.cameras.primary}/{JOINT_NAMES[j]}")
            record = FrameRecord(t, t / cfg.fps, tuple(views), np.array(ro).reshape(-1, 3),
                                 np.array(rd).reshape(-1, 3), tuple(rl), meas.wrists, meas.neck, cands, choice,
                                 meas.mode, tuple(_events(t, meas, cands, choice, prev_mode, frame_flags)))
            sink.log_frame(record)
        prev_mode = meas.mode
        log_s[0] += time.perf_counter() - t_log

    def _finish_warmup():
        """Settle the online parameters on the buffered frames, lock on their choice, emit them."""
        nonlocal tracker, L_track
        w_meas = [f[1] for f in warm]
        su = warm_up(w_meas, [f[2] for f in warm], cparams, tparams, P,
                     lambda cp, L_prior, m: with_reprojection(build_candidates(m, cp, forward, L_prior=L_prior),
                                                              score_cams, m.uv_px[score_idx]),
                     primary_mode=cfg.measurements.joints != "all-views")
        tracker = OnlineTracker(su.tparams)
        var = su.tparams.L_std ** 2 if su.L_ref is not None else None
        choices = tracker.start_from(su.candidates, su.index, su.L_ref, var)
        for f, m, c, ch in zip(warm, su.measurements, su.candidates, choices):
            _emit((f[0], m, c) + f[3:], ch)
        if su.L_ref is not None:
            L_track = float(su.L_ref)
        log.info("online warm-up over %d frames: L %s, N offset correction %.3f m", len(warm), su.L_ref,
                 su.neck_correction_m)
        warm.clear()
        return su

    with _Stop() as stop:
        for t in range(T):
            if stop.signum is not None:
                interrupted = True
                log.warning("signal %d: stopping after frame %d; keeping what is computed", stop.signum, t)
                break
            t0 = time.perf_counter()
            frame_flags: list[str] = []
            kp = {}
            for v in rec.views:
                src = rec.keypoints[v]
                if t >= len(src):
                    uv, conf = empty_record()
                    frame_flags.append(f"view-ended:{v}")
                else:
                    uv, conf, err = src.read_safe(t)
                    if err:
                        frame_flags.append(f"bad-keypoints:{v}")
                        log.warning("%s", err)
                    elif not np.any(np.isfinite(uv)):
                        frame_flags.append(f"no-keypoints:{v}")
                kp[v] = (uv, conf)
            imgs = {}
            for v, src in rec.frames.items():
                img = src.read(t)
                if img is None:
                    frame_flags.append(f"bad-frame:{v}")
                imgs[v] = img
            t1 = time.perf_counter()
            timings["read"] += t1 - t0
            dets: dict[str, dict[str, np.ndarray]] = {}
            meas = shift_neck(P, _measure(rec, t, kp, imgs, frame_flags, dets), cfg.measurements.eye_neck_offset_m)
            t2 = time.perf_counter()
            timings["measure"] += t2 - t1
            if setup is not None and not keep:
                # online only: nobody needs the default-parameter candidates, build the online ones once
                meas = shift_neck(P, meas, setup.neck_correction_m)
                cands = build_candidates(meas, setup.cparams, forward, L_prior=L_track)
            else:
                cands = build_candidates(meas, cparams, forward, L_prior=L_track)
            cands = with_reprojection(cands, score_cams, meas.uv_px[score_idx])
            t3 = time.perf_counter()
            timings["solve"] += t3 - t2
            if keep:
                measurements.append(meas)
                cand_seq.append(cands)
            jpegs = {}
            if sink is not None and images:
                t_enc = time.perf_counter()
                for v in logged_views:
                    if imgs.get(v) is not None:
                        ok, buf = cv2.imencode(".jpg", imgs[v], jpeg_q)
                        jpegs[v] = buf.tobytes() if ok else None
                log_s[0] += time.perf_counter() - t_enc  # encoding is the recording's cost, not the tracker's
            frame = (t, meas, cands, frame_flags, kp, jpegs, dets)
            if setup is None:
                # warm-up: buffered; the tracker locks on the warm-up's choice (its only look-ahead)
                warm.append(frame)
                if len(warm) >= warmup_frames:
                    setup = _finish_warmup()
            else:
                m_on = meas if not keep else shift_neck(P, meas, setup.neck_correction_m)
                c_on = cands
                if keep and (setup.cparams is not cparams or m_on is not meas):
                    c_on = with_reprojection(build_candidates(m_on, setup.cparams, forward, L_prior=L_track),
                                             score_cams, m_on.uv_px[score_idx])
                extra = None
                if np.isfinite(setup.neck_std_m):
                    extra = neck_depth_costs([neck_depth_deviation(c_on, m_on, P)], [m_on.neck_std_m],
                                                      setup.neck_std_m)[0]
                choice = tracker.step(c_on, extra)
                if np.isfinite(choice.L):
                    L_track = float(choice.L)
                _emit((t, m_on, c_on, frame_flags, kp, jpegs, dets), choice)
            t4 = time.perf_counter()
            timings["track"] += t4 - t3 - log_s[0]
            timings["log"] += log_s[0]
            log_s[0] = 0.0
            bar.update(t)
            if on_frame is not None:
                on_frame(t)
    if setup is None and warm:   # a recording (or an interrupted run) shorter than the warm-up
        setup = _finish_warmup()
    bar.close()
    n = len(modes)
    online, online_idx = online[:n], online_idx[:n]
    frames = np.arange(n)
    Ls = np.asarray(chosen["L"], dtype=np.float64)
    L_med = float(np.nanmedian(Ls)) if np.any(np.isfinite(Ls)) else float("nan")
    result = RunResult(frames, online, None, None, online_idx, None, cand_seq, measurements, modes, chosen, all_flags,
                       cparams.proportions, cfg.skeleton.proportions(), L_med, interrupted=interrupted)
    if offline and n > 0 and not interrupted:
        t0 = time.perf_counter()
        from tracker.run.offline import run_offline

        run_offline(result, rec, cfg, cparams, tparams, score_cams, score_idx, forward)
        timings["offline"] += time.perf_counter() - t0
    rec.close()
    result.timings_s = dict(timings)
    if sink is not None:
        _log_offline(sink, result)
    result.summary = summarize(result, cfg)
    return result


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


# ----------------------------------------------------------------------------- evaluation and summary
def load_reference(cfg: RecordingConfig, n_frames: int) -> np.ndarray | None:
    """Reference joints (T, 7, 3) world metres from the config's [reference], or None."""
    path = cfg.reference.path
    if path is None:
        return None
    if path.suffix == ".npz":
        with np.load(path) as z:
            ref = np.asarray(z["joints"], dtype=np.float64)
    else:
        from tracker.io.reference import load_reference_trc

        _, names, xyz = load_reference_trc(path, cfg.reference.axes)
        names = list(names)
        ref = np.full((xyz.shape[0], 7, 3), np.nan)
        for j, nm in enumerate(JOINT_NAMES):
            if nm in names:
                ref[:, j] = xyz[:, names.index(nm)]
        ref[:, Joint.NECK] = 0.5 * (ref[:, Joint.R_SHOULDER] + ref[:, Joint.L_SHOULDER])
    out = np.full((n_frames, 7, 3), np.nan)
    m = min(n_frames, ref.shape[0])
    out[:m] = ref[:m]
    return out


def arm_errors_mm(est: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """(T, 7, 3) estimate and reference -> (T, 4) elbow and shoulder errors in mm (NaN missing)."""
    return 1000.0 * np.linalg.norm(est[:, ARM_JOINTS] - ref[:, ARM_JOINTS], axis=-1)


def summarize(result: RunResult, cfg: RecordingConfig) -> dict:
    n = len(result.frames)
    modes = Counter(result.modes)
    flag_counts = Counter(f.split(":")[0] for fl in result.flags for f in set(fl))
    flagged = sum(1 for fl in result.flags if fl)
    s = {
        "recording": cfg.name,
        "frames": n,
        "modes": dict(modes),
        "frames_flagged": flagged,
        "flags": dict(flag_counts),
        "L": round(result.L, 5) if np.isfinite(result.L) else None,
        "height_cm": round(result.L * 180.0, 1) if np.isfinite(result.L) else None,
        "proportions_cm": _props(result.proportions),
        "proportions_default_cm": _props(result.proportions_default),
        # the person's bones as tracked, L * proportions (a detector's keypoints sit inside the
        # joints, so L * 180 cm is the height of a person with the reference proportions, not this one's)
        "bones_cm": ({k: round(v * result.L, 1) for k, v in
                      zip(("forearm", "upper_arm", "shoulder_width"), 100.0 * result.proportions.chain_m()[:3])}
                     if np.isfinite(result.L) else None),
        "eye_neck_offset_m": None if result.neck_offset_m is None else round(result.neck_offset_m, 3),
        "timings_s": {k: round(v, 3) for k, v in result.timings_s.items()},
        "interrupted": result.interrupted,
    }
    ref = load_reference(cfg, n)
    if ref is not None:
        err = {"online": float(np.nanmedian(arm_errors_mm(result.online, ref)))}
        if result.offline is not None:
            err["offline"] = float(np.nanmedian(arm_errors_mm(result.offline, ref)))
        if result.smoothed is not None:
            err["smoothed"] = float(np.nanmedian(arm_errors_mm(result.smoothed, ref)))
        s["median_arm_error_mm"] = {k: round(v, 1) for k, v in err.items()}
    return s


def _props(p: Proportions) -> dict:
    return {"forearm": round(p.forearm_cm, 2), "upper_arm": round(p.upper_arm_cm, 2),
            "shoulder_width": round(p.shoulder_width_cm, 2)}


def format_summary(s: dict) -> str:
    lines = [f"recording {s['recording']}: {s['frames']} frames" + (" (interrupted)" if s["interrupted"] else "")]
    lines.append("  modes: " + ", ".join(f"{k} {v}" for k, v in sorted(s["modes"].items())))
    fl = ", ".join(f"{k} {v}" for k, v in sorted(s["flags"].items())) or "none"
    lines.append(f"  frames flagged: {s['frames_flagged']} ({fl})")
    if s["L"] is not None:
        bones = ""
        if s.get("bones_cm"):
            bones = "; bones " + ", ".join(f"{k.replace('_', ' ')} {v:.1f}" for k, v in s["bones_cm"].items()) + " cm"
        lines.append(f"  L = {s['L']:.4f} (L x 180 cm = {s['height_cm']:.1f} cm{bones})")
    p, d = s["proportions_cm"], s["proportions_default_cm"]
    lines.append("  proportions (cm at L=1): " + ", ".join(f"{k} {p[k]:.2f} (default {d[k]:.2f})" for k in p))
    if "median_arm_error_mm" in s:
        lines.append("  median elbow/shoulder error vs reference: "
                     + ", ".join(f"{k} {v:.1f} mm" for k, v in s["median_arm_error_mm"].items()))
    lines.append("  time: " + ", ".join(f"{k} {v:.2f} s" for k, v in s["timings_s"].items()))
    return "\n".join(lines)


# ----------------------------------------------------------------------------- CLI
def result_columns(result: RunResult) -> dict[str, list]:
    """Per-frame export columns of the exported choice: branch, L, residual_m, mode, flags."""
    if result.offline_index is not None:
        cands, idx = result.candidates, result.offline_index
        cols = {"branch": [cands[t].branch[i] if i >= 0 else "" for t, i in enumerate(idx)],
                "L": [float(cands[t].L[i]) if i >= 0 else float("nan") for t, i in enumerate(idx)],
                "residual_m": [float(cands[t].residual[i]) if i >= 0 else float("nan") for t, i in enumerate(idx)]}
    else:
        cols = {k: list(v) for k, v in result.chosen.items()}
    cols["mode"] = list(result.modes)
    cols["flags"] = [";".join(f) for f in result.flags]
    return cols


def export_result(result: RunResult, cfg: RecordingConfig, paths: list[Path]) -> None:
    """Write the final joints (offline + smoothed if run, else online) to each export path."""
    from tracker.io.export import export

    meta = {"recording": cfg.name, "L": result.L, "height_cm": result.L * 180.0,
            "proportions_cm": _props(result.proportions), "up_axis": "+Z",
            "choice": "offline+smoothed" if result.smoothed is not None else "online"}
    cols = result_columns(result)
    columns = {k: (np.asarray(v, dtype=np.float64) if k in ("L", "residual_m") else v) for k, v in cols.items()}
    for p in paths:
        export(p, result.frames, result.final, columns=columns, fps=cfg.fps, meta=meta)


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
