"""One frame's stages: measure (keypoints and images -> ``Measurement``) and what the sink shows of it.

``measure`` runs the hand and eye detectors the config asks for and hands their stereo
depths to ``tracker.measure.measurement.measure_frame``; ``frame_record`` gathers a frame's
views, rays, candidates, choice and events for the recording. World metres, raw pixels.
"""

from __future__ import annotations

import logging
from typing import Mapping, NamedTuple

import numpy as np

from tracker.geometry.camera import Camera
from tracker.geometry.skeleton import JOINT_NAMES, Joint
from tracker.io.config import RecordingConfig
from tracker.measure.measurement import (KP_L_EYE, KP_R_EYE, Measurement, combined_sides, measure_frame,
                                         skeleton_pixels)
from tracker.run.recording import Recording
from tracker.run.summary import ARM_JOINTS
from tracker.types import Choice, FrameCandidates, FrameRecord, ViewObservation

log = logging.getLogger(__name__)


class StreamFrame(NamedTuple):
    """One frame as the streaming pass holds it until it is chosen and logged.

    keypoints : per view (uv (9, 2) px, conf (9,)); jpegs : per view JPEG bytes (or None);
    detections : per view ``hands`` / ``eyes`` (2, 2) px.
    """

    t: int
    meas: Measurement
    cands: FrameCandidates
    flags: list[str]
    keypoints: dict
    jpegs: dict
    detections: dict


class ImageMeasures(NamedTuple):
    """What one frame's images measured, for ``measure_frame``: the wrists (2, 3) world metres
    and their depth 1-sigma (2,) m from the hands (None: not hands mode), N (3,) and its depth
    1-sigma from the eyes (None: from the keypoints), and how (``Measurement.sources``); with
    ``measurements.hand_segment = "auto"`` also the hands at their own pixels and their 1-sigma
    (``Measurement.segment_hands``; the wrists are then the same hands on the wrist keypoints' rays)."""

    wrists: np.ndarray | None
    wrist_std_m: np.ndarray | None
    neck: np.ndarray | None
    neck_std_m: float | None
    sources: tuple[str, ...]
    segment_hands: tuple[np.ndarray, np.ndarray] | None = None
    #: each wrist seen by both views: how its hand was measured ("ok:<source>") or why not, for
    #: :func:`hand_coverage`
    hand_outcomes: tuple[str, ...] = ()


def measure_images(rec: Recording, t: int, kp: dict, images: dict, flags: list[str],
                   detections: dict[str, dict[str, np.ndarray]]) -> ImageMeasures:
    """One frame's image measures: the hands' and eyes' detection and depth, when the config asks
    for them (what needs the frames; ``run.measure_worker`` runs it in a worker process;
    :func:`measure_keypoints` makes the frame's measurement of them). Fills ``detections`` per view
    with ``hands`` and ``eyes`` (2, 2) pixels, and ``flags``."""
    from tracker.measure import detectors, hand_depth, stereo

    cfg = rec.cfg
    P, S = cfg.cameras.primary, cfg.cameras.stereo
    cams = rec.cameras
    uv = {v: kp[v][0] for v in rec.views}
    conf = {v: kp[v][1] for v in rec.views}
    noise = cfg.measurements.pixel_noise_px
    wrists = wstd = segment_hands = None
    sources: list[str] = []
    outcomes: list[str] = []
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
            # the hand segment places each hand at its own centroid (the hand centre ends the chain);
            # otherwise at the wrist keypoint's pixel (the hand's depth stands for the wrist's). "auto"
            # measures at the centroid (the wrist's pixel where there is none: the same reasons) and
            # keeps both placements: the hand's depth does not depend on the ray it is placed on
            segment = cfg.measurements.hand_segment
            wrist_px = uv[P][[0, 5]]
            centroid_px = np.stack([h.centroid_px for h in hands_p[:2]])
            if segment == "auto":
                place = np.where(np.isfinite(centroid_px).all(axis=1, keepdims=True), centroid_px, wrist_px)
            else:
                place = centroid_px if segment else wrist_px
            pair, hparams = hands_setup(rec)
            res = hand_depth.measure_hands(cams[P], cams[S], pair, ip, is_, hands_p[:2], hands_s[:2], place, hparams)
            for side_i, (m, why) in enumerate(res):
                if m is not None and np.isfinite(m.point_world).all():
                    wrists[side_i], wstd[side_i] = m.point_world, m.depth_std_m
                if np.isfinite(uv[P][5 * side_i]).all() and np.isfinite(uv[S][5 * side_i]).all():
                    outcomes.append(why if m is None else f"ok:{m.source}")   # over wrist-frames seen twice
            sources.append("wrists:hand-stereo")
            if segment == "auto":
                segment_hands = (wrists, wstd)
                wrists = on_wrist_rays(cams[P], wrists, wrist_px)
                wstd = np.where(np.isfinite(wrists).all(axis=1), wstd, np.nan)
            elif segment:   # the hands end the chain (tracker.choose.hand_segment)
                flags += [f"hand-segment-combined:{side}"
                          for side in combined_sides(wrists, np.isfinite(wrist_px).all(axis=1))]
    neck = nstd = None
    if cfg.measurements.neck in ("eyes", "auto"):
        eyes_kp_ok = all(np.isfinite(uv[v][[KP_R_EYE, KP_L_EYE]]).all() for v in (P, S))
        hands_missing = wrists is not None and not np.isfinite(wrists).all()
        if not eyes_kp_ok and hands_missing and images.get(P) is not None and images.get(S) is not None:
            # Haar is costly on a full frame: only when a hand is hidden, in the head's predicted region.
            dets = []
            for v in (P, S):
                region = detectors.eye_search_region(uv[v], conf[v])
                dets.append(detectors.detect_eyes(images[v], search_xywh=region))
                detections.setdefault(v, {})["eyes"] = np.asarray(dets[-1].eyes_px, dtype=np.float64)
            nk = skeleton_pixels(uv[P])[Joint.NECK]
            m = stereo.eyes_depth(cams[P], cams[S], dets[0], dets[1], nk, pixel_std_px=noise)
            if m is not None and np.isfinite(m.point_world).all():
                neck, nstd = m.point_world, m.depth_std_m
                sources.append("neck:eye-detection")
    elif cfg.measurements.neck == "none":
        neck = np.full(3, np.nan)
        nstd = float("nan")
    return ImageMeasures(wrists, wstd, neck, nstd, tuple(sources), segment_hands, tuple(outcomes))


def on_wrist_rays(primary: Camera, hands: np.ndarray, wrist_px: np.ndarray) -> np.ndarray:
    """The hands (2, 3) world metres placed on the primary wrist keypoints' rays (``wrist_px`` (2, 2)
    raw pixels) at their own depths along the primary axis: the hand-as-wrist model's wrists. NaN
    where a hand or its wrist keypoint is missing."""
    out = np.full((2, 3), np.nan)
    ok = np.isfinite(hands).all(axis=1) & np.isfinite(wrist_px).all(axis=1)
    if ok.any():
        out[ok] = primary.point_at_depth(wrist_px[ok], primary.depth(hands[ok]))
    return out


def measure_keypoints(rec: Recording, t: int, kp: dict, im: ImageMeasures) -> Measurement:
    """One frame's measurement: ``measure_frame`` on the views' keypoints with the
    images' measures ``im``."""
    cfg = rec.cfg
    P, S = cfg.cameras.primary, cfg.cameras.stereo
    uv = {v: kp[v][0] for v in rec.views}
    return measure_frame(t, rec.cameras, rec.views, P, S, uv, joints_mode=cfg.measurements.joints,
                         pixel_std_px=cfg.measurements.pixel_noise_px,
                         wrists_override=im.wrists, wrist_std_override=im.wrist_std_m, neck_override=im.neck,
                         neck_std_override=im.neck_std_m, sources=im.sources,
                         hand_segment=cfg.measurements.wrists == "hands" and cfg.measurements.hand_segment is True,
                         fuse_keypoint_wrists=cfg.measurements.fuse_keypoint_wrists,
                         neck_from=cfg.measurements.neck if cfg.measurements.neck != "none" else "eyes",
                         segment_hands=im.segment_hands)


def hands_setup(rec: Recording):
    """(the pair's RectifiedPair or None, HandDepthParams) for ``measurements.hand_depth``, built once per recording."""
    if rec.hands_setup is None:
        from tracker.measure.hand_depth import HandDepthParams
        from tracker.measure.hand_stereo import rectify_pair

        cfg = rec.cfg
        params = HandDepthParams(method=cfg.measurements.hand_depth)
        pair = None
        if params.method != "centroid":
            pair = rectify_pair(rec.cameras[cfg.cameras.primary], rec.cameras[cfg.cameras.stereo])
            log.info("hand depth %s on %s+%s: optical axes %.1f deg apart, baseline %.3f m", params.method,
                     cfg.cameras.primary, cfg.cameras.stereo, pair.angle_deg, pair.baseline_m)
        rec.hands_setup = (pair, params)
    return rec.hands_setup


def hand_coverage(cfg: RecordingConfig, counts: Mapping[str, int]) -> dict | None:
    """The hands' coverage over the wrist-frames seen in both views, for the summary (None without hands).

    Returns {"method", "wrist_frames", "measured", "share", "by_source": {"hand-patch" |
    "hand-stereo": count}, "no_hand": {reason: count}}; the reasons name the views
    ("not-detected:cam_04", "patch:low-score", "epipolar", ...).
    """
    if cfg.measurements.wrists != "hands" or not counts:
        return None
    names = {"primary": cfg.cameras.primary, "stereo": cfg.cameras.stereo}
    n = sum(counts.values())
    ok = {k.split(":", 1)[1]: v for k, v in counts.items() if k.startswith("ok:")}
    no_hand = {k.replace(":primary", ":" + names["primary"]).replace(":stereo", ":" + names["stereo"]): v
               for k, v in sorted(counts.items(), key=lambda kv: -kv[1]) if not k.startswith("ok:")}
    measured = sum(ok.values())
    return {"method": cfg.measurements.hand_depth, "wrist_frames": n, "measured": measured,
            "share": round(measured / n, 3) if n else None, "by_source": dict(sorted(ok.items())),
            "no_hand": no_hand}


def skeleton_conf(conf9: np.ndarray) -> np.ndarray:
    """(9,) keypoint confidences -> (7,) skeleton joints' (Neck: the weaker shoulder), 0 = unseen."""
    c = np.nan_to_num(np.asarray(conf9, dtype=np.float64))
    return np.concatenate([c[:6], [min(c[2], c[3])]])


def events(t: int, meas: Measurement, cands: FrameCandidates, choice: Choice, prev_mode: str | None,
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


def frame_record(rec: Recording, frame: StreamFrame, choice: Choice, prev_mode: str | None) -> FrameRecord:
    """Everything the sink shows of one frame: the views (keypoints, detections, JPEG), the
    primary rays of the elbows and shoulders, the measured ends, every candidate and the choice."""
    cfg = rec.cfg
    t, meas, cands, frame_flags, kp, jpegs, dets = frame
    views = []
    for i, v in enumerate(rec.views):
        d = dets.get(v, {})
        eyes = d.get("eyes", kp[v][0][[KP_R_EYE, KP_L_EYE]])  # detected, else the eye keypoints
        views.append(ViewObservation(v, meas.uv_px[i], skeleton_conf(kp[v][1]),
                                     hands=d.get("hands", np.full((2, 2), np.nan)), eyes=eyes,
                                     image_jpeg=jpegs.get(v)))
    ro, rd, rl = [], [], []
    for j in ARM_JOINTS:
        if np.isfinite(meas.ray_d[j]).all():
            ro.append(meas.ray_o[j])
            rd.append(meas.ray_d[j])
            rl.append(f"{cfg.cameras.primary}/{JOINT_NAMES[j]}")
    return FrameRecord(t, t / cfg.fps, tuple(views), np.array(ro).reshape(-1, 3),
                       np.array(rd).reshape(-1, 3), tuple(rl), meas.wrists, meas.neck, cands, choice,
                       meas.mode, tuple(events(t, meas, cands, choice, prev_mode, frame_flags)), hands=meas.hands)
