"""Per-frame measurements: from 2D keypoints (and hand/eye depth) to what the solver needs.

Owns the choice of measurement mode per frame. Pure apart from the detectors it is handed:
arrays in, a ``Measurement`` out. Frames: world metres (the calibration's), pixels raw.

Modes
- ``chain4``: both wrists fixed in 3D -> one end-determined chain RWrist..LWrist, n = 4 inner
  joints on rays (the paper's main case).
- ``occluded-right`` / ``occluded-left``: that side's hand is not measured, N is (from the
  eyes' depth) -> the seen side is a chain wrist -> elbow -> shoulder -> N (n = 2), the hidden
  side an open chain from N with L from the seen side.
- ``neck-only``: neither wrist, N known -> two open chains from N with the tracked L.
- ``triangulated`` (``all-views`` only): no chain can be anchored (a wrist and N missing), but
  some inner joints are seen twice: the triangulated joints (and the measured wrist) are the
  frame's one candidate, instead of the tracker coasting over a frame that was measured.
- ``none``: nothing to anchor a chain and nothing triangulated; the tracker coasts.
With ``joints = "all-views"`` a joint seen in two or more views is fixed by triangulation,
which splits the chain into shorter end-determined pieces (the general form of eq. 9).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tracker.geometry.camera import Camera
from tracker.geometry.skeleton import Joint
from tracker.geometry.triangulation import triangulate
from tracker.measure.stereo import stereo_depths
from tracker.measure.wrist_depth import fuse_depths, hand_as_wrist_std

#: keypoint layout of tracker.io.keypoints (per view, per frame)
KP_NAMES = ("RWrist", "RElbow", "RShoulder", "LShoulder", "LElbow", "LWrist", "REye", "LEye", "Nose")
KP_R_EYE, KP_L_EYE = 6, 7
WRISTS = (Joint.R_WRIST, Joint.L_WRIST)
SHOULDERS = (Joint.R_SHOULDER, Joint.L_SHOULDER)
#: how N's depth is measured (``measurements.neck``): "eyes" (the paper), "shoulders" (the two shoulder
#: keypoints' own stereo depths, averaged), "auto" (the eyes where both views see them, else the shoulders)
NECK_FROM = ("eyes", "shoulders", "auto")
#: the ``sources`` entries of N measured from the eye keypoints and from the shoulder keypoints
NECK_EYES, NECK_SHOULDERS = "neck:eye-keypoint-stereo", "neck:shoulder-keypoint-stereo"
#: the ``sources`` entry of wrists whose depth combines the hand's and the wrist keypoints' (``fuse_keypoint_wrists``)
WRISTS_FUSED = "wrists:hand+keypoint-stereo"
#: 1-sigma (metres) added in quadrature to the stereo one of N measured from the shoulders: the
#: detector's shoulder bias, which the pixel noise does not model (benchmarks/neck_sources.py: on the
#: shared recording's 12 pairs the shoulders' depth sits -10 to +9 cm from N's, spread 1-3 cm)
NECK_SHOULDER_STD_M = 0.05


@dataclass(frozen=True, eq=False)
class Measurement:
    """One frame's measured quantities.

    uv_px : (V, 7, 2) raw pixels of the skeleton joints per view (Neck = mean of shoulders); NaN unseen.
    wrists : (2, 3) right/left wrist in world metres; NaN = not measured. wrist_std_m : (2,) depth 1-sigma.
    neck : (3,) N in world metres or NaN; neck_std_m : its depth 1-sigma (NaN when unmeasured).
    ray_o, ray_d : (7, 3) the ray each joint is placed on (primary view), NaN where unseen.
    fixed : (7, 3) joints fixed by triangulation (``all-views``), NaN elsewhere.
    mode : see the module docstring. sources : how wrists / N were measured.
    hands : (2, 3) right/left hand centres (world metres, NaN = not measured) when the hand segment
        is on (``measurements.hand_segment``: the hands end the chain, the wrist keypoints are inner
        joints on their rays; ``wrists`` then holds the same hand centres, the measured chain ends,
        or with ``fuse_keypoint_wrists`` the combined wrists where a hand is);
        None otherwise. hand_std_m : (2,) their depth 1-sigma, or None. hand_ends : (2,) bool, per
        side whether its chain ends at the hand (else at the measured wrist, fixed like the keypoint
        mode's: with ``fuse_keypoint_wrists``, where the combined wrist depth is tighter than the
        hand's own); None = at the hands wherever they are measured.
    segment_hands : with ``measurements.hand_segment = "auto"`` (this measurement the hand-as-wrist
        model's), the hand centres at their own pixels (2, 3) world metres and their depth 1-sigma
        (2,), NaN = not measured: what :func:`as_hand_segment` builds the hand segment's twin from.
        None otherwise.
    """

    frame: int
    uv_px: np.ndarray
    wrists: np.ndarray
    wrist_std_m: np.ndarray
    neck: np.ndarray
    neck_std_m: float
    ray_o: np.ndarray
    ray_d: np.ndarray
    fixed: np.ndarray
    mode: str
    sources: tuple[str, ...] = ()
    hands: np.ndarray | None = None
    hand_std_m: np.ndarray | None = None
    hand_ends: np.ndarray | None = None
    segment_hands: tuple[np.ndarray, np.ndarray] | None = None


def skeleton_pixels(kp_uv: np.ndarray) -> np.ndarray:
    """(..., 9, 2) keypoints (keypoints_io layout) -> (..., 7, 2) skeleton joints; Neck = mean of shoulders."""
    kp = np.asarray(kp_uv, dtype=np.float64)
    neck = 0.5 * (kp[..., 2, :] + kp[..., 3, :])
    return np.concatenate([kp[..., :6, :], neck[..., None, :]], axis=-2)


def _keypoint_depths(P: Camera, S: Camera, uv: np.ndarray, ip: int, is_: int, eyes_p: np.ndarray,
                     eyes_s: np.ndarray, eyes_ok: np.ndarray, *, wrists: bool, eyes: bool, shoulders: bool,
                     pixel_std_px: float) -> list:
    """The keypoints' two-view depths a frame needs, in one batched triangulation, in this order:
    the two wrists (``wrists``), the seen eyes (``eyes``), the two shoulders (``shoulders``).

    uv : (V, 7, 2) skeleton pixels; ip, is_ : the primary and stereo views' indices in it.
    eyes_p, eyes_s : (2, 2) the eye keypoints' raw pixels; eyes_ok : (2,) both views see that eye.
    """
    pairs_p, pairs_s = [], []
    if wrists:
        pairs_p += [uv[ip, j] for j in WRISTS]
        pairs_s += [uv[is_, j] for j in WRISTS]
    if eyes:
        pairs_p += [eyes_p[k] for k in np.flatnonzero(eyes_ok)]
        pairs_s += [eyes_s[k] for k in np.flatnonzero(eyes_ok)]
    if shoulders:
        pairs_p += [uv[ip, j] for j in SHOULDERS]
        pairs_s += [uv[is_, j] for j in SHOULDERS]
    return stereo_depths(P, S, np.reshape(pairs_p, (-1, 2)), np.reshape(pairs_s, (-1, 2)),
                         pixel_std_px=pixel_std_px) if pairs_p else []


def _override_wrists(P: Camera, uv_primary: np.ndarray, wrists_override: np.ndarray,
                     wrist_std_override: np.ndarray | None, depths: list, *, fuse: bool, hand_segment: bool,
                     src: list[str]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, list]:
    """The wrists from ``wrists_override`` (2, 3) world metres, with ``fuse`` combined with the wrist
    keypoints' depths (the first two of ``depths``, consumed). uv_primary : (7, 2) primary pixels.
    Returns (wrists (2, 3), wrist_std_m (2,), the override's own wrists (2, 3) and 1-sigma (2,), the depths left)."""
    wrists = np.asarray(wrists_override, dtype=np.float64).copy()
    wstd = np.asarray(wrist_std_override if wrist_std_override is not None else np.full(2, np.nan), float).copy()
    raw, raw_std = wrists.copy(), wstd.copy()
    if fuse:
        kd, depths = depths[:2], depths[2:]
        z_k = np.array([m.depth_m if m.valid else np.nan for m in kd])
        s_k = np.array([m.depth_std_m if m.valid else np.nan for m in kd])
        z, s = fuse_depths(P.depth(wrists), hand_as_wrist_std(wstd), z_k, s_k)
        w_px = uv_primary[list(WRISTS)]
        ok = np.isfinite(z) & np.isfinite(w_px).all(axis=1)
        wrists[ok] = P.point_at_depth(w_px[ok], z[ok])
        wstd = np.where(ok, s, np.nan)
        wrists[~ok] = np.nan
        if hand_segment:
            wrists, wstd = _segment_wrists(wrists, wstd, raw, raw_std)
        src.append(WRISTS_FUSED)
    return wrists, wstd, raw, raw_std, depths


def _keypoint_wrists(depths: list, src: list[str]) -> tuple[np.ndarray, np.ndarray, list]:
    """The wrists (2, 3) world metres and their depth 1-sigma (2,) from the wrist keypoints' stereo
    depths (the first two of ``depths``, consumed), NaN = not measured; and the depths left."""
    wrists = np.full((2, 3), np.nan)
    wstd = np.full(2, np.nan)
    for s, m in enumerate(depths[:2]):
        if m.valid:
            wrists[s], wstd[s] = m.point_world, m.depth_std_m
    depths = depths[2:]
    src.append("wrists:keypoint-stereo")
    return wrists, wstd, depths


def _keypoint_neck(P: Camera, neck_px: np.ndarray, eye_depths: list, shoulder_depths: list,
                   src: list[str]) -> tuple[np.ndarray, float]:
    """N (3,) world metres and its depth 1-sigma (m) from the eyes' stereo depths, else the shoulders';
    placed on the primary ray through ``neck_px`` (2,), the shoulders' mean pixel. NaN = not measured."""
    neck, nstd = np.full(3, np.nan), float("nan")
    for ms, name in ((eye_depths, NECK_EYES), (shoulder_depths, NECK_SHOULDERS)):
        if ms and all(m.valid for m in ms):
            # the mean of the points' depths, and its 1-sigma (independent points)
            zm = float(np.mean([m.depth_m for m in ms]))
            neck = P.point_at_depth(neck_px, zm)
            nstd = float(np.sqrt(np.sum([m.depth_std_m ** 2 for m in ms]))) / len(ms)
            if name == NECK_SHOULDERS:
                nstd = float(np.hypot(nstd, NECK_SHOULDER_STD_M))
            src.append(name)
            break
    return neck, nstd


def _triangulated_inner(cameras: dict[str, Camera], views: tuple[str, ...], uv: np.ndarray, ip: int) -> np.ndarray:
    """(7, 3) the inner joints the primary view sees and at least one other view, world metres, NaN elsewhere:
    the reprojection-minimising triangulation over every view that sees each one (NaN views are ignored)."""
    fixed = np.full((7, 3), np.nan)
    inner = [Joint.R_ELBOW, Joint.R_SHOULDER, Joint.L_SHOULDER, Joint.L_ELBOW]
    pts = triangulate([cameras[v] for v in views], uv[:, inner])  # (4, 3), NaN if < 2 views
    primary_sees = np.isfinite(uv[ip, inner]).all(axis=1)
    fixed[inner] = np.where(primary_sees[:, None], pts, np.nan)
    return fixed


def measure_frame(frame: int, cameras: dict[str, Camera], views: tuple[str, ...], primary: str, stereo: str,
                  kp_uv: dict[str, np.ndarray], *, joints_mode: str = "primary", pixel_std_px: float = 2.0,
                  wrists_override: np.ndarray | None = None, wrist_std_override: np.ndarray | None = None,
                  neck_override: np.ndarray | None = None, neck_std_override: float | None = None,
                  sources: tuple[str, ...] = (), hand_segment: bool = False,
                  fuse_keypoint_wrists: bool = False, neck_from: str = "eyes",
                  segment_hands: tuple[np.ndarray, np.ndarray] | None = None) -> Measurement:
    """Build one frame's measurement from keypoints (and optional detector-derived depths).

    Parameters
    ----------
    kp_uv : per view, (9, 2) raw pixels in keypoints_io order; NaN = unseen.
    wrists_override : (2, 3) wrists from hand stereo (world m), used instead of the wrist keypoints
        when given (``measurements.wrists = "hands"``); NaN rows = hand not found.
    neck_override : (3,) N from the eyes' stereo depth, or None to measure it from the keypoints
        as ``neck_from`` says (:data:`NECK_FROM`).
    neck_from : "eyes": N at the seen eyes' mean stereo depth; "shoulders": at the mean of the two
        shoulder keypoints' stereo depths (the same kind of measurement, of N itself: one depth on
        N's primary ray; the chain still solves each shoulder; primary mode only, in all-views the
        shoulders are triangulated); "auto": the eyes, else the shoulders.
    hand_segment : ``wrists_override`` are hand centres that end the chain (``Measurement.hands``),
        the wrist keypoints inner joints on their rays.
    fuse_keypoint_wrists : with ``wrists_override``, each wrist's depth is the hand's (1-sigma its
        own and ``HAND_AS_WRIST_STD_M`` in quadrature) and the wrist keypoints' two-view depth
        combined by their variances (``tracker.measure.wrist_depth``), on the primary wrist ray;
        either alone where the other is missing. With ``hand_segment`` these are ``wrists`` (what
        the proportions are calibrated on) and ``hands`` keeps the hand centres.
    segment_hands : kept as ``Measurement.segment_hands`` (the hands at their own pixels, for the
        hand segment's twin, :func:`as_hand_segment`); None: none.
    """
    P, S = cameras[primary], cameras[stereo]
    uv = np.stack([skeleton_pixels(kp_uv[v]) for v in views])  # (V, 7, 2)
    ip, is_ = views.index(primary), views.index(stereo)
    src = list(sources)

    # the keypoints' two-view depths this frame needs (wrists, eyes), in one batched triangulation
    fuse = wrists_override is not None and fuse_keypoint_wrists
    eyes_p = kp_uv[primary][[KP_R_EYE, KP_L_EYE]]
    eyes_s = kp_uv[stereo][[KP_R_EYE, KP_L_EYE]]
    eyes_ok = np.isfinite(eyes_p).all(axis=1) & np.isfinite(eyes_s).all(axis=1)
    neck_px_ok = bool(np.isfinite(uv[ip, Joint.NECK]).all())
    want_eyes = neck_override is None and neck_from != "shoulders" and eyes_ok.any() and neck_px_ok
    n_eyes = int(eyes_ok.sum()) if want_eyes else 0   # depths left after the wrists' are consumed
    # the shoulders' depths whenever they may be needed (in the same batch: the eyes' validity is
    # known only after it); each shoulder on its own ray, their mean depth placed on N's. Primary
    # mode only: in all-views the shoulders themselves are triangulated
    want_sh = (neck_override is None and neck_from != "eyes" and neck_px_ok and joints_mode == "primary"
               and bool(np.isfinite(uv[is_, list(SHOULDERS)]).all()))
    depths = _keypoint_depths(P, S, uv, ip, is_, eyes_p, eyes_s, eyes_ok, wrists=wrists_override is None or fuse,
                              eyes=want_eyes, shoulders=want_sh, pixel_std_px=pixel_std_px)

    # wrists: fixed ends of the chain
    if wrists_override is not None:
        wrists, wstd, raw, raw_std, depths = _override_wrists(P, uv[ip], wrists_override, wrist_std_override, depths,
                                                              fuse=fuse, hand_segment=hand_segment, src=src)
    else:
        wrists, wstd, depths = _keypoint_wrists(depths, src)

    # N: from the eyes' mean depth, placed on the primary ray through the shoulders' mean pixel
    if neck_override is not None:
        neck = np.asarray(neck_override, dtype=np.float64).copy()
        nstd = float(neck_std_override) if neck_std_override is not None else float("nan")
    else:
        neck, nstd = _keypoint_neck(P, uv[ip, Joint.NECK], depths[:n_eyes] if want_eyes else [],
                                    depths[n_eyes:] if want_sh else [], src)

    ray_o, ray_d = P.rays(uv[ip])
    fixed = _triangulated_inner(cameras, views, uv, ip) if joints_mode == "all-views" else np.full((7, 3), np.nan)
    mode = _mode(wrists, neck, fixed)
    hands = hstd = hand_ends = None
    if hand_segment and wrists_override is not None:
        hands, hstd = raw, raw_std
        hand_ends, extra = _segment_ends(wrists, wstd, raw_std, ray_d, fuse)
        src += extra
    return Measurement(frame, uv, wrists, wstd, neck, nstd, ray_o, ray_d, fixed, mode, tuple(src), hands, hstd,
                       hand_ends, segment_hands)


def _mode(wrists: np.ndarray, neck: np.ndarray, fixed: np.ndarray) -> str:
    """The frame's measurement mode (module docstring) from its measured wrists (2, 3), N (3,) and
    triangulated joints (7, 3), NaN = not measured."""
    w_ok = np.isfinite(wrists).all(axis=1)
    n_ok = bool(np.isfinite(neck).all())
    if w_ok.all():
        return "chain4"
    if w_ok[1] and n_ok:
        return "occluded-right"
    if w_ok[0] and n_ok:
        return "occluded-left"
    if n_ok:
        return "neck-only"
    if np.isfinite(fixed).all(axis=1).any():
        return "triangulated"
    return "none"


def _segment_wrists(wrists: np.ndarray, wstd: np.ndarray, raw: np.ndarray, raw_std: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray]:
    """The hand segment's chain ends from the combined wrists (2, 3) and their 1-sigma (2,) of
    ``fuse_keypoint_wrists``: a side is measured where its hand ``raw`` (2, 3) is, and a hand without
    its combined wrist (no wrist ray) ends that side itself, with the combined bone. World metres."""
    wrists, wstd = wrists.copy(), wstd.copy()
    ok = np.isfinite(wrists).all(axis=1)
    hand_ok = np.isfinite(raw).all(axis=1)
    wrists[~hand_ok], wstd[~hand_ok] = np.nan, np.nan
    keep = ~ok & hand_ok
    wrists[keep], wstd[keep] = raw[keep], raw_std[keep]
    return wrists, wstd


def _segment_ends(wrists: np.ndarray, wstd: np.ndarray, raw_std: np.ndarray, ray_d: np.ndarray,
                  fuse: bool) -> tuple[np.ndarray | None, list[str]]:
    """The hand segment's ``Measurement.hand_ends`` (with the fusion: a wrist measured more tightly
    than its hand ends its side's chain itself; None without) and the sources' notes of a measured
    side without its wrist keypoint."""
    seen = wrist_rays_seen(ray_d)
    hand_ends = None
    if fuse:
        hand_ends = ~(np.isfinite(wstd) & np.isfinite(raw_std) & (wstd < raw_std) & seen)
    return hand_ends, [f"hand-segment:{side}-wrist-missing" for side in combined_sides(wrists, seen)]


def wrist_rays_seen(ray_d: np.ndarray) -> np.ndarray:
    """(2,) bool, right/left: the primary view has the wrist keypoint's ray in ``ray_d`` (7, 3)."""
    return np.isfinite(ray_d[list(WRISTS)]).all(axis=1)


def combined_sides(chain_ends: np.ndarray, wrist_seen: np.ndarray) -> list[str]:
    """The hand segment's sides ("right", "left") measured without their wrist keypoint, whose chains
    end at the hand with forearm + hand as one bone: a chain end in ``chain_ends`` (2, 3), and
    ``wrist_seen`` (2,) bool false (the primary view has no wrist keypoint)."""
    ok = np.isfinite(chain_ends).all(axis=1)
    return [side for s, side in enumerate(("right", "left")) if ok[s] and not wrist_seen[s]]


def as_hand_segment(m: Measurement) -> Measurement:
    """The hand segment's measurement of a frame measured with the hand as the wrist (``measure_frame``
    with ``wrists_override`` on the wrist keypoints' rays and ``m.segment_hands`` the same hands at
    their own pixels): what ``measure_frame(..., hand_segment=True)`` gives on the same inputs, N as
    ``m`` has it. ``m`` itself when it has no ``segment_hands``. World metres."""
    if m.segment_hands is None:
        return m
    raw, raw_std = (np.asarray(a, dtype=np.float64) for a in m.segment_hands)
    fuse = WRISTS_FUSED in m.sources
    if fuse:
        wrists, wstd = _segment_wrists(m.wrists, m.wrist_std_m, raw, raw_std)
    else:
        wrists, wstd = raw.copy(), raw_std.copy()
    hand_ends, notes = _segment_ends(wrists, wstd, raw_std, m.ray_d, fuse)
    return Measurement(m.frame, m.uv_px, wrists, wstd, m.neck, m.neck_std_m, m.ray_o, m.ray_d, m.fixed,
                       _mode(wrists, m.neck, m.fixed), m.sources + tuple(notes), raw.copy(), raw_std.copy(),
                       hand_ends)


