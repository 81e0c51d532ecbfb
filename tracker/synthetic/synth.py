"""Seeded synthetic recordings with ground truth: rig, arm motion, noisy keypoints, files.

Owns the synthetic data of tests, ``tracker demo`` and benchmarks, at two levels:

1. In memory: ``make_rig`` (cameras), ``make_motion`` (true joints and eyes),
   ``make_sequence`` (both plus noisy 2D keypoints per view) -> ``SynthSequence``.
2. On disk, in the layout the loaders read: ``write_recording`` (calibration TOML, OpenPose
   BODY_25 JSON per frame and view, rendered video or image folder, ``reference.npz`` /
   ``reference.trc`` and the ``recording.toml`` config) and ``write_keypoints_only``, a
   streaming writer for very long keypoints-only recordings.

Frames and units
- world: Z up, metres (like Pose2Sim). The person stands near the origin facing -Y, i.e.
  toward the rig; their right is world -X. Cameras are OpenCV RDF (``tracker.geometry.camera``).
  Camera 0 is the primary view, camera 1 its stereo partner, ``baseline_m`` to its right
  (+X), optical axes parallel (a rectified pair unless jitter is asked for).
- joints ``(T, 7, 3)`` in ``skeleton.JOINT_NAMES`` order (Neck = shoulder midpoint);
  pixels raw (distorted) with OpenCV's convention (origin at the top-left pixel's centre).
- Missing = NaN in arrays, (0, 0, 0) triplets in OpenPose JSON as OpenPose writes them.

Determinism: everything is drawn from ``numpy.random.default_rng`` seeded by ``seed``; the
per-frame noise comes in chunks of ``CHUNK_FRAMES`` frames, each with its own generator
``default_rng([seed, stream, chunk])``, so the in-memory and the streaming writers give
byte-identical files. No global RNG.

The motion: each arm is driven by four smooth bounded angles (sums of slow sinusoids pushed
through a sine, so poses dwell near the limits): upper-arm elevation from hanging, its
azimuth from sideways to forward (the arm points at the camera, where the depth-mirror
branches of the chain are near), elbow flexion (8 to 135 degrees) and the plane of the
bend. The torso yaws (about +/- 11 degrees), leans and sways a few centimetres, the head
turns a little. During ``MotionSpec.hidden_hand`` one hand is behind the back (it swings out
around the torso in the two seconds before and after); that wrist is NaN in every view and
its hand is not drawn. Keypoints are also unseen (NaN, conf 0) outside the image, behind the
torso box or a trouser leg (as the renderer paints them), and face points turned away.
Occlusion by the other arm or the head is not modelled (about 0.3 % of hand-frames).
"""

from __future__ import annotations

import io
import json
import logging
import math
import os
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

import numpy as np

from tracker.errors import InputError, MediaError
from tracker.geometry.camera import Camera
from tracker.geometry.skeleton import JOINT_NAMES, REFERENCE_HEIGHT_CM, Proportions
from tracker.io.calibration import save_toml_calibration
from tracker.io.keypoints import MODELS

log = logging.getLogger(__name__)

#: BODY_25 keypoint names in OpenPose's index order.
BODY25_NAMES: tuple[str, ...] = (
    "Nose", "Neck", "RShoulder", "RElbow", "RWrist", "LShoulder", "LElbow", "LWrist", "MidHip",
    "RHip", "RKnee", "RAnkle", "LHip", "LKnee", "LAnkle", "REye", "LEye", "REar", "LEar",
    "LBigToe", "LSmallToe", "LHeel", "RBigToe", "RSmallToe", "RHeel")
#: index into BODY25_NAMES of each ``keypoints_io.KEYPOINT_NAMES`` entry (its BODY_25 map).
KP_FROM_BODY25: tuple[int, ...] = MODELS["BODY_25"][1]
#: index into BODY25_NAMES of each skeleton joint (Neck = BODY_25 Neck, here the shoulder midpoint).
JOINTS_IN_BODY25: tuple[int, ...] = (4, 3, 2, 5, 6, 7, 1)
#: Frames per noise chunk (fixed: changing it changes every noisy value).
CHUNK_FRAMES = 1000
_REPO_ROOT = Path(__file__).resolve().parents[2]

# ---------------------------------------------------------------- body geometry, metres at L = 1
NECK_HEIGHT_L = 1.472        # shoulder midpoint above the floor (0.818 of the height)
TORSO_LENGTH_L = 0.52        # N to the hip midpoint
HIP_HALF_WIDTH_L = 0.09
KNEE_HEIGHT_L = 0.50
ANKLE_HEIGHT_L = 0.08
HEAD_ABOVE_N_L = 0.21        # head centre above N
HEAD_SEMI_AXES_L = (0.075, 0.095, 0.115)  # right, forward, up
EYE_FORWARD_L = 0.08
EYE_HALF_SEP_L = 0.032
EYE_UP_L = 0.005
HAND_OFFSET_L = 0.045        # hand centre beyond the wrist along the forearm (the blob is 9 cm long)
TORSO_HALF_DEPTH_L = 0.10
LEG_RADIUS_L = 0.075         # the trouser legs drawn from the hips down

# ---------------------------------------------------------------- motion ranges, radians
#: per arm: elevation from hanging, azimuth (0 sideways, pi/2 forward), elbow flexion, bend plane.
ARM_RANGES = ((0.25, 1.95), (-0.15, 1.35), (0.15, 2.35), (-0.4, 0.8))
#: the behind-the-back pose of a hidden hand (same four angles).
HIDDEN_POSE = (0.5, -math.pi / 2, 1.7, math.pi / 2)
HIDE_RAMP_S = 1.5  # seconds the hiding arm takes to reach behind the back (and to come back)
#: stages of the hiding ramp (fractions of it): swing back with a straight arm, turn the bend plane, bend.
_HIDE_STAGES = ((0.0, 0.6), (0.45, 0.75), (0.65, 1.0))
_HIDE_STRAIGHT_FLEX = 0.3
ARM_FREQ_HZ = (0.06, 0.26)
TORSO_FREQ_HZ = (0.04, 0.18)
#: torso/head channel amplitudes: yaw, lean sideways, lean forward (rad), sway x, y, bob (m), head yaw, pitch (rad).
TORSO_AMPS = (0.20, 0.05, 0.06, 0.03, 0.03, 0.008, 0.15, 0.08)
_N_SINES = 3


# =============================================================================== specs
@dataclass(frozen=True)
class RigSpec:
    """A stereo pair facing the person (as in the paper), plus optional extra views.

    baseline_m : distance between camera 0 and camera 1 (camera 1 to the right, +X), metres.
    distance_m : from the cameras to the person (along Y), metres.
    image_wh : image (width, height), pixels; the principal point is the image centre.
    focal_px : focal length, pixels.
    n_views : total number of cameras (>= 1); views 2.. stand on a circle of radius
        ``distance_m`` at the azimuths ``extra_azimuths_deg`` (0 = in front), looking at the person.
    camera_height_m : height of the optical centres above the floor (the axes are horizontal).
    jitter_deg, jitter_m : standard deviation of a random rotation / position error per camera
        (0 = ideal rig; drawn from the rng either way so seeds stay comparable).
    k1 : radial distortion coefficient of every camera (0 = none).
    """

    baseline_m: float = 0.12
    distance_m: float = 2.5
    image_wh: tuple[int, int] = (640, 480)
    focal_px: float = 600.0
    n_views: int = 2
    camera_height_m: float = 1.35
    extra_azimuths_deg: tuple[float, ...] = (-45.0, 45.0, -90.0, 90.0, -135.0, 135.0)
    jitter_deg: float = 0.0
    jitter_m: float = 0.0
    k1: float = 0.0

    def __post_init__(self) -> None:
        for name in ("distance_m", "focal_px", "camera_height_m"):
            _positive(f"RigSpec.{name}", getattr(self, name))
        for name in ("baseline_m", "jitter_deg", "jitter_m"):
            v = getattr(self, name)
            if not _is_number(v) or v < 0:
                raise InputError(f"RigSpec.{name} must be a finite number >= 0, got {v!r}")
        if not _is_number(self.k1) or abs(self.k1) > 1.0:
            raise InputError(f"RigSpec.k1 must be a finite number in [-1, 1], got {self.k1!r}")
        if (len(self.image_wh) != 2 or not all(isinstance(v, int) and 16 <= v <= 20000 for v in self.image_wh)):
            raise InputError(f"RigSpec.image_wh must be two integers in 16..20000, got {self.image_wh!r}")
        if not isinstance(self.n_views, int) or not 1 <= self.n_views <= 2 + len(self.extra_azimuths_deg):
            raise InputError(f"RigSpec.n_views must be an integer in 1..{2 + len(self.extra_azimuths_deg)}, "
                             f"got {self.n_views!r}")


@dataclass(frozen=True)
class MotionSpec:
    """The person and their motion.

    height_cm : body height; L = height / 180 and every bone is ``L * proportions`` exactly.
    frames : number of frames T (>= 1).
    fps : frame rate, frames per second.
    proportions : bone proportions (cm at L = 1).
    hidden_hand : frame range [start, stop) where one hand is hidden behind the back, or None.
    hidden_side : which hand hides, "right" or "left".
    gesture_speed : multiplies the arm frequencies (1 = wrists up to about 1.5-2 m/s).
    sway : multiplies the torso and head motion (0 = still torso).
    """

    height_cm: float = 175.0
    frames: int = 120
    fps: float = 30.0
    proportions: Proportions = Proportions()
    hidden_hand: tuple[int, int] | None = None
    hidden_side: str = "left"
    gesture_speed: float = 1.0
    sway: float = 1.0

    def __post_init__(self) -> None:
        if not _is_number(self.height_cm) or not 100.0 <= self.height_cm <= 250.0:
            raise InputError(f"MotionSpec.height_cm must be in 100..250, got {self.height_cm!r}")
        if not isinstance(self.frames, int) or isinstance(self.frames, bool) or self.frames < 1:
            raise InputError(f"MotionSpec.frames must be an integer >= 1, got {self.frames!r}")
        _positive("MotionSpec.fps", self.fps)
        _positive("MotionSpec.gesture_speed", self.gesture_speed)
        if not _is_number(self.sway) or self.sway < 0:
            raise InputError(f"MotionSpec.sway must be a finite number >= 0, got {self.sway!r}")
        if self.hidden_side not in ("right", "left"):
            raise InputError(f"MotionSpec.hidden_side must be 'right' or 'left', got {self.hidden_side!r}")
        if self.hidden_hand is not None:
            h = self.hidden_hand
            if (len(h) != 2 or not all(isinstance(v, int) for v in h) or not 0 <= h[0] < h[1]):
                raise InputError(f"MotionSpec.hidden_hand must be (start, stop) with 0 <= start < stop, got {h!r}")

    @property
    def L(self) -> float:
        """Body scale, height / 180 cm (dimensionless)."""
        return self.height_cm / REFERENCE_HEIGHT_CM

    @property
    def hidden_index(self) -> int:
        """0 for the right hand, 1 for the left."""
        return 0 if self.hidden_side == "right" else 1


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _positive(name: str, v) -> None:
    if not _is_number(v) or v <= 0:
        raise InputError(f"{name} must be a positive finite number, got {v!r}")


# =============================================================================== sequence
@dataclass(frozen=True, eq=False)
class SynthSequence:
    """A synthetic recording with its ground truth. V views, T frames.

    cameras : V cameras; 0 primary, 1 its stereo partner. World Z up, metres.
    joints : (T, 7, 3) true joints, world metres, ``skeleton.JOINT_NAMES`` order (Neck = shoulder midpoint).
    eyes : (T, 2, 3) true right / left eye centres, world metres.
    uv_px : (V, T, 9, 2) noisy raw pixels in ``keypoints_io.KEYPOINT_NAMES`` order; NaN = hidden
        (wrist of a hidden hand, behind the torso, behind the head or outside the image).
    conf : (V, T, 9) keypoint confidence in [0, 1]; 0 where hidden.
    hand_visible : (V, T, 2) bool, right / left hand visible in that view (drawn and in the image).
    fps : frames per second.  L : body scale (height / 180 cm).
    hands : (T, 2, 3) true right / left hand-blob centres (``HAND_OFFSET_L * L`` beyond the wrists), metres.
    points25 : (T, 25, 3) true BODY_25 points (``BODY25_NAMES``), world metres.
    uv25_px : (V, T, 25, 2) noisy BODY_25 pixels (``uv_px`` is a subset); NaN = unseen.
    conf25 : (V, T, 25) their confidences; 0 = unseen.
    torso_R, head_R : (T, 3, 3) torso / head axes in world, columns (right, forward, up) of the person.
    head_center : (T, 3) centre of the head ellipsoid, metres.
    hidden : (T, 2) bool, hand deliberately hidden (``MotionSpec.hidden_hand``); such a hand is not drawn.
    rig, motion, seed, pixel_noise_px : what made the sequence.
    """

    cameras: tuple[Camera, ...]
    joints: np.ndarray
    eyes: np.ndarray
    uv_px: np.ndarray
    conf: np.ndarray
    hand_visible: np.ndarray
    fps: float
    L: float
    hands: np.ndarray
    points25: np.ndarray
    uv25_px: np.ndarray
    conf25: np.ndarray
    torso_R: np.ndarray
    head_R: np.ndarray
    head_center: np.ndarray
    hidden: np.ndarray
    rig: RigSpec = field(default_factory=RigSpec)
    motion: MotionSpec = field(default_factory=MotionSpec)
    seed: int = 0
    pixel_noise_px: float = 0.5

    @property
    def n_frames(self) -> int:
        return int(self.joints.shape[0])

    @property
    def proportions(self) -> Proportions:
        return self.motion.proportions

    @property
    def view_names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.cameras)


# =============================================================================== rig
def _look_rotation(forward_world: np.ndarray) -> np.ndarray:
    """(3, 3) world -> camera rotation of an RDF camera looking along ``forward_world`` (Z up)."""
    z = forward_world / np.linalg.norm(forward_world)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.stack([x, y, z])


def _small_rotation(rotvec: np.ndarray) -> np.ndarray:
    """(3, 3) rotation of a rotation vector (Rodrigues' formula)."""
    a = float(np.linalg.norm(rotvec))
    if a < 1e-15:
        return np.eye(3)
    k = rotvec / a
    Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(a) * Kx + (1 - math.cos(a)) * Kx @ Kx


def make_rig(spec: RigSpec, rng: np.random.Generator) -> tuple[Camera, ...]:
    """Cameras ``cam0 .. cam{V-1}`` of a rig.

    Parameters
    ----------
    spec : the rig.
    rng : draws the jitter (always 6 normals per camera, scaled by ``jitter_deg`` / ``jitter_m``).

    Returns
    -------
    V cameras, world Z up, metres: cam0 at (-b/2, -D, h), cam1 at (+b/2, -D, h), both looking
    along +Y; extra views on the circle of radius D around the origin, looking at (0, 0, h).
    """
    w, h = spec.image_wh
    K = np.array([[spec.focal_px, 0.0, (w - 1) / 2.0], [0.0, spec.focal_px, (h - 1) / 2.0], [0.0, 0.0, 1.0]])
    dist = np.array([spec.k1, 0.0, 0.0, 0.0, 0.0])
    H, D, b = spec.camera_height_m, spec.distance_m, spec.baseline_m
    cams = []
    for i in range(spec.n_views):
        if i < 2:
            center = np.array([(i - 0.5) * b, -D, H])
            fwd = np.array([0.0, 1.0, 0.0])
        else:
            az = math.radians(spec.extra_azimuths_deg[i - 2])
            center = np.array([D * math.sin(az), -D * math.cos(az), H])
            fwd = np.array([0.0, 0.0, H]) - center
        noise = rng.standard_normal(6)
        R = _small_rotation(np.radians(spec.jitter_deg) * noise[:3]) @ _look_rotation(fwd)
        center = center + spec.jitter_m * noise[3:]
        cams.append(Camera(f"cam{i}", K, dist, R, -R @ center, (w, h)))
    return tuple(cams)


# =============================================================================== motion
@dataclass(frozen=True, eq=False)
class _MotionParams:
    """Random draw of one motion: sinusoid banks, each (channels, _N_SINES)."""

    arm_freq: np.ndarray   # (8, S) Hz: right arm 4 angles then left arm
    arm_amp: np.ndarray
    arm_phase: np.ndarray
    arm_offset: np.ndarray  # (8,)
    torso_freq: np.ndarray  # (8, S)
    torso_amp: np.ndarray
    torso_phase: np.ndarray


def _draw_params(spec: MotionSpec, rng: np.random.Generator) -> _MotionParams:
    S = _N_SINES
    arm_freq = rng.uniform(*ARM_FREQ_HZ, size=(8, S)) * spec.gesture_speed
    arm_amp = rng.uniform(0.4, 0.75, size=(8, S))
    arm_phase = rng.uniform(0, 2 * np.pi, size=(8, S))
    arm_offset = rng.uniform(-np.pi, np.pi, size=8)
    torso_freq = rng.uniform(*TORSO_FREQ_HZ, size=(8, S))
    torso_amp = rng.uniform(0.5, 1.0, size=(8, S))
    torso_amp /= torso_amp.sum(axis=1, keepdims=True)  # the channel is bounded by its TORSO_AMPS
    torso_phase = rng.uniform(0, 2 * np.pi, size=(8, S))
    return _MotionParams(arm_freq, arm_amp, arm_phase, arm_offset, torso_freq, torso_amp, torso_phase)


def _sines(t_s: np.ndarray, freq: np.ndarray, amp: np.ndarray, phase: np.ndarray) -> np.ndarray:
    """(T,) times -> (T, C) sums of sinusoids."""
    return np.einsum("cs,tcs->tc", amp, np.sin(2 * np.pi * freq[None] * t_s[:, None, None] + phase[None]))


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def _hide_weight(spec: MotionSpec, frames: np.ndarray) -> np.ndarray:
    """(T,) in [0, 1], linear ramps: how far the hidden arm has gone to the behind-the-back pose."""
    if spec.hidden_hand is None:
        return np.zeros(len(frames))
    a, b = spec.hidden_hand
    ramp = max(HIDE_RAMP_S * spec.fps, 1.0)
    up = np.clip((frames - (a - ramp)) / ramp, 0.0, 1.0)
    down = np.clip(1.0 - (frames - (b - 1)) / ramp, 0.0, 1.0)
    return np.minimum(up, down)


def _hide_arm(ang: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Blend (T, 4) arm angles to HIDDEN_POSE along w (T,) so that the hand never crosses the torso.

    Stage 1 swings the arm back while straightening the elbow, stage 2 turns the bend plane
    medial, stage 3 bends the elbow behind the back (and the reverse on the way out).
    """
    s1, s2, s3 = (_smoothstep((w - lo) / (hi - lo)) for lo, hi in _HIDE_STAGES)
    out = ang.copy()
    for k in (0, 1):
        out[:, k] = (1 - s1) * ang[:, k] + s1 * HIDDEN_POSE[k]
    straight = (1 - s1) * ang[:, 2] + s1 * _HIDE_STRAIGHT_FLEX
    out[:, 2] = (1 - s3) * straight + s3 * HIDDEN_POSE[2]
    out[:, 3] = (1 - s2) * ang[:, 3] + s2 * HIDDEN_POSE[3]
    return out


def _rot_local(axis: int, ang: np.ndarray) -> np.ndarray:
    """(T, 3, 3) rotations about local axis 0 (x), 1 (y) or 2 (z)."""
    c, s = np.cos(ang), np.sin(ang)
    R = np.zeros(ang.shape + (3, 3))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    R[..., axis, axis] = 1.0
    R[..., i, i] = c
    R[..., j, j] = c
    R[..., i, j] = -s
    R[..., j, i] = s
    return R


def _rodrigues_apply(axis: np.ndarray, angle: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate (T, 3) vectors v about unit axes (T, 3) by angles (T,)."""
    c, s = np.cos(angle)[:, None], np.sin(angle)[:, None]
    return v * c + np.cross(axis, v) * s + axis * np.sum(axis * v, axis=1, keepdims=True) * (1 - c)


def _arm(shoulder, lateral, fwd, up, angles, upper_m, fore_m):
    """Elbow, wrist and forearm direction (each (T, 3)) from the four arm angles (T, 4).

    The upper arm hangs (-up), swings by ``elev`` toward h = cos(az) lateral + sin(az) fwd; the
    same swing rotation carries the torso's forward and medial directions to n0 and n1, and the
    forearm bends by ``flex`` toward cos(plane) n0 + sin(plane) n1: the elbow bends one way only.
    """
    elev, az, flex, plane = (angles[:, k] for k in range(4))
    h = np.cos(az)[:, None] * lateral + np.sin(az)[:, None] * fwd
    d_up = np.sin(elev)[:, None] * h - np.cos(elev)[:, None] * up
    axis = np.cross(-up, h)
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    n0 = _rodrigues_apply(axis, elev, fwd)
    n1 = _rodrigues_apply(axis, elev, -lateral)
    n = np.cos(plane)[:, None] * n0 + np.sin(plane)[:, None] * n1
    d_fore = np.cos(flex)[:, None] * d_up + np.sin(flex)[:, None] * n
    d_fore /= np.linalg.norm(d_fore, axis=1, keepdims=True)
    elbow = shoulder + upper_m * d_up
    wrist = elbow + fore_m * d_fore
    return elbow, wrist, d_fore


def _evaluate(spec: MotionSpec, p: _MotionParams, frames: np.ndarray) -> dict[str, np.ndarray]:
    """Geometry of the given frame indices (T,): every array world metres."""
    L = spec.L
    t_s = frames / spec.fps
    T = len(frames)
    # torso and head
    tor = _sines(t_s, p.torso_freq, p.torso_amp, p.torso_phase) * (np.array(TORSO_AMPS) * spec.sway)
    R0 = np.array([[-1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 1.0]]).T  # columns right, forward, up: facing -Y
    torso_R = R0 @ _rot_local(2, tor[:, 0]) @ _rot_local(1, tor[:, 1]) @ _rot_local(0, tor[:, 2])
    head_R = torso_R @ _rot_local(2, tor[:, 6]) @ _rot_local(0, tor[:, 7])
    right, fwd, up = torso_R[:, :, 0], torso_R[:, :, 1], torso_R[:, :, 2]
    neck = np.zeros((T, 3))
    neck[:, 0], neck[:, 1] = tor[:, 3], tor[:, 4]
    neck[:, 2] = NECK_HEIGHT_L * L + tor[:, 5]
    bones = L * spec.proportions.chain_m()  # forearm, upper arm, shoulders, upper arm, forearm
    r_sh = neck + 0.5 * bones[2] * right
    l_sh = neck - 0.5 * bones[2] * right
    # arms
    ang = p.arm_offset + _sines(t_s, p.arm_freq, p.arm_amp, p.arm_phase)  # (T, 8)
    lo = np.array([r[0] for r in ARM_RANGES] * 2)
    hi = np.array([r[1] for r in ARM_RANGES] * 2)
    ang = lo + (hi - lo) * (0.5 + 0.5 * np.sin(ang))
    w = _hide_weight(spec, frames.astype(np.float64))
    k = 4 * spec.hidden_index
    ang[:, k:k + 4] = _hide_arm(ang[:, k:k + 4], w)
    r_el, r_wr, r_dir = _arm(r_sh, right, fwd, up, ang[:, 0:4], bones[1], bones[0])
    l_el, l_wr, l_dir = _arm(l_sh, -right, fwd, up, ang[:, 4:8], bones[3], bones[4])
    joints = np.stack([r_wr, r_el, r_sh, l_sh, l_el, l_wr, neck], axis=1)
    hands = np.stack([r_wr + HAND_OFFSET_L * L * r_dir, l_wr + HAND_OFFSET_L * L * l_dir], axis=1)
    # head and face
    hr, hf, hu = head_R[:, :, 0], head_R[:, :, 1], head_R[:, :, 2]
    head_c = neck + HEAD_ABOVE_N_L * L * up + 0.01 * L * fwd
    eye_c = head_c + L * (EYE_FORWARD_L * hf + EYE_UP_L * hu)
    eyes = np.stack([eye_c + EYE_HALF_SEP_L * L * hr, eye_c - EYE_HALF_SEP_L * L * hr], axis=1)
    nose = head_c + L * (0.105 * hf - 0.02 * hu)
    r_ear = head_c + L * (0.075 * hr - 0.01 * hf)
    l_ear = head_c + L * (-0.075 * hr - 0.01 * hf)
    # legs: hips follow the torso, knees and ankles stand below the hips
    mid_hip = neck - TORSO_LENGTH_L * L * up
    r_hip = mid_hip + HIP_HALF_WIDTH_L * L * right
    l_hip = mid_hip - HIP_HALF_WIDTH_L * L * right

    def below(p_, height):
        q = p_.copy()
        q[:, 2] = height * L
        return q

    r_knee, l_knee = below(r_hip, KNEE_HEIGHT_L), below(l_hip, KNEE_HEIGHT_L)
    r_ank, l_ank = below(r_hip, ANKLE_HEIGHT_L), below(l_hip, ANKLE_HEIGHT_L)
    foot_fwd = np.array([0.0, -1.0, 0.0]) * L
    pts = {
        "Nose": nose, "Neck": neck, "RShoulder": r_sh, "RElbow": r_el, "RWrist": r_wr,
        "LShoulder": l_sh, "LElbow": l_el, "LWrist": l_wr, "MidHip": mid_hip,
        "RHip": r_hip, "RKnee": r_knee, "RAnkle": r_ank, "LHip": l_hip, "LKnee": l_knee, "LAnkle": l_ank,
        "REye": eyes[:, 0], "LEye": eyes[:, 1], "REar": r_ear, "LEar": l_ear,
        "LBigToe": below(l_ank + 0.16 * foot_fwd, 0.02), "LSmallToe": below(l_ank + 0.14 * foot_fwd - 0.04 * L * right, 0.02),
        "LHeel": below(l_ank - 0.05 * foot_fwd, 0.02),
        "RBigToe": below(r_ank + 0.16 * foot_fwd, 0.02), "RSmallToe": below(r_ank + 0.14 * foot_fwd + 0.04 * L * right, 0.02),
        "RHeel": below(r_ank - 0.05 * foot_fwd, 0.02),
    }
    hidden = np.zeros((T, 2), bool)
    if spec.hidden_hand is not None:
        a, b = spec.hidden_hand
        hidden[:, spec.hidden_index] = (frames >= a) & (frames < b)
    return {
        "joints": joints, "eyes": eyes, "hands": hands, "torso_R": torso_R, "head_R": head_R,
        "head_center": head_c, "points25": np.stack([pts[n] for n in BODY25_NAMES], axis=1), "hidden": hidden,
    }


def make_motion(spec: MotionSpec, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """True joints and eyes of a motion.

    Returns
    -------
    joints : (T, 7, 3) world metres, ``skeleton.JOINT_NAMES`` order; bone lengths ``L * m`` exactly.
    eyes : (T, 2, 3) right / left eye centres, world metres.
    """
    g = _evaluate(spec, _draw_params(spec, rng), np.arange(spec.frames))
    return g["joints"], g["eyes"]


# =============================================================================== keypoints
def torso_corners(geo: dict[str, np.ndarray], L: float, prop: Proportions) -> np.ndarray:
    """(T, 8, 3) corners of the torso box (shoulders to hips, front and back), world metres."""
    R = geo["torso_R"]
    right, fwd, up = R[:, None, :, 0], R[:, None, :, 1], R[:, None, :, 2]
    neck = geo["joints"][:, 6][:, None]
    top_w = 0.5 * prop.shoulder_width_cm / 100 * L * 0.92
    bot_w = 0.16 * L
    xs = np.array([top_w, -top_w, -bot_w, bot_w])[None, :, None]
    zs = np.array([0.03, 0.03, -TORSO_LENGTH_L - 0.02, -TORSO_LENGTH_L - 0.02])[None, :, None] * L
    face = neck + xs * right + zs * up
    d = TORSO_HALF_DEPTH_L * L * fwd
    return np.concatenate([face + d, face - d], axis=1)


def _inside_convex(poly: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """(T, P, 2) convex polygons (hull order, any orientation) and (T, Q, 2) points -> (T, Q) inside."""
    e = np.roll(poly, -1, axis=1) - poly                     # (T, P, 2)
    rel = pts[:, None, :, :] - poly[:, :, None, :]           # (T, P, Q, 2)
    cross = e[:, :, None, 0] * rel[..., 1] - e[:, :, None, 1] * rel[..., 0]
    return np.all(cross >= 0, axis=1) | np.all(cross <= 0, axis=1)


#: the six faces of the torso box as cycles of ``torso_corners`` indices.
BOX_FACES = ((0, 1, 2, 3), (4, 5, 6, 7), (0, 1, 5, 4), (3, 2, 6, 7), (0, 3, 7, 4), (1, 2, 6, 5))


def inside_box_silhouette(corners_px: np.ndarray, pts_px: np.ndarray) -> np.ndarray:
    """(T, 8, 2) projected torso-box corners and (T, Q, 2) pixels -> (T, Q) bool inside the silhouette.

    The silhouette of a convex box is the union of its projected faces (each a convex quad).
    """
    out = np.zeros(pts_px.shape[:2], bool)
    for f in BOX_FACES:
        out |= _inside_convex(corners_px[:, list(f)], pts_px)
    return out


def face_normals(head_R: np.ndarray) -> np.ndarray:
    """(T, 3, 3) head axes -> (T, 5, 3) outward normals of Nose, REye, LEye, REar, LEar (world)."""
    hr, hf = head_R[:, :, 0], head_R[:, :, 1]
    n = np.stack([hf, hf + 0.5 * hr, hf - 0.5 * hr, hr + hf, hf - hr], axis=1)
    return n / np.linalg.norm(n, axis=-1, keepdims=True)


def facing_camera(cam: Camera, points: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """(T, K, 3) surface points and their (T, K, 3) outward normals -> (T, K) bool, turned toward the camera."""
    return np.einsum("tkd,tkd->tk", cam.center - points, normals) > 0.0


def _segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance of (T, Q, 2) points to (T, 2) segments a-b, pixels -> (T, Q)."""
    ab = (b - a)[:, None]
    ap = p - a[:, None]
    u = np.clip(np.sum(ap * ab, axis=-1) / np.maximum(np.sum(ab * ab, axis=-1), 1e-12), 0.0, 1.0)
    return np.linalg.norm(ap - u[..., None] * ab, axis=-1)


def behind_legs(cam: Camera, points25: np.ndarray, pts_px: np.ndarray, pts_depth: np.ndarray, L: float) -> np.ndarray:
    """(T, Q) bool: pixels covered by a trouser leg (hip-knee-ankle capsules) that is nearer than the point.

    A leg's depth is the mean camera depth of its hip, knee and ankle (the renderer's painter key).
    """
    out = np.zeros(pts_px.shape[:2], bool)
    for hip, knee, ankle in ((9, 10, 11), (12, 13, 14)):
        leg = points25[:, [hip, knee, ankle]]
        uv = cam.project(leg)
        z = cam.depth(leg)
        r_px = abs(cam.K[0, 0]) * LEG_RADIUS_L * L / z.mean(axis=1)
        d = np.minimum(_segment_distance(pts_px, uv[:, 0], uv[:, 1]), _segment_distance(pts_px, uv[:, 1], uv[:, 2]))
        out |= (d < r_px[:, None]) & (pts_depth > z.mean(axis=1)[:, None])
    return out


def _observe(cams: tuple[Camera, ...], geo: dict[str, np.ndarray], L: float, prop: Proportions,
             noise_px: float, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Noisy BODY_25 keypoints and visibility of one chunk of frames, every view."""
    P = geo["points25"]
    T = P.shape[0]
    V = len(cams)
    corners = torso_corners(geo, L, prop)
    torso_c = corners.mean(axis=1)
    uv25 = np.empty((V, T, 25, 2))
    conf25 = np.empty((V, T, 25))
    hand_vis = np.empty((V, T, 2), bool)
    arm = [BODY25_NAMES.index(n) for n in ("RElbow", "RWrist", "LElbow", "LWrist")]
    wrist = [BODY25_NAMES.index("RWrist"), BODY25_NAMES.index("LWrist")]
    face = [BODY25_NAMES.index(n) for n in ("Nose", "REye", "LEye", "REar", "LEar")]
    for v, cam in enumerate(cams):
        w, h = cam.size_wh
        uv_true = cam.project(P)
        z = cam.depth(P)
        seen = (z > 0.05) & np.all((uv_true >= -0.5) & (uv_true <= np.array([w - 0.5, h - 0.5])), axis=-1)
        # behind the torso (inside its silhouette and farther than its centre) or a leg
        z_torso = cam.depth(torso_c)
        pts = np.concatenate([uv_true[:, arm], cam.project(geo["hands"])], axis=1)
        zs = np.concatenate([z[:, arm], cam.depth(geo["hands"])], axis=1)
        behind = inside_box_silhouette(cam.project(corners), pts) & (zs > z_torso[:, None])
        behind |= behind_legs(cam, P, pts, zs, L)
        seen[:, arm] &= ~behind[:, :4]
        # face points on the far side of the head
        seen[:, face] &= facing_camera(cam, P[:, face], face_normals(geo["head_R"]))
        huv = cam.project(geo["hands"])
        hz = cam.depth(geo["hands"])
        in_img = (hz > 0.05) & np.all((huv >= 0) & (huv <= np.array([w - 1, h - 1])), axis=-1)
        hv = in_img & ~behind[:, 4:] & ~geo["hidden"]
        seen[:, wrist] &= hv
        hand_vis[v] = hv
        noise = rng.standard_normal((T, 25, 2)) * noise_px
        c = rng.uniform(0.55, 0.95, size=(T, 25))
        uv25[v] = np.where(seen[..., None], uv_true + noise, np.nan)
        conf25[v] = np.where(seen, c, 0.0)
    return {"uv25_px": uv25, "conf25": conf25, "hand_visible": hand_vis}


def _chunks(n_frames: int) -> Iterator[tuple[int, int, int]]:
    for c, start in enumerate(range(0, n_frames, CHUNK_FRAMES)):
        yield c, start, min(start + CHUNK_FRAMES, n_frames)


class _Source:
    """Rig, motion parameters and chunked evaluation shared by the in-memory and streaming writers."""

    def __init__(self, rig: RigSpec, motion: MotionSpec, pixel_noise_px: float, seed: int) -> None:
        if not _is_number(pixel_noise_px) or pixel_noise_px < 0:
            raise InputError(f"pixel_noise_px must be a finite number >= 0, got {pixel_noise_px!r}")
        if not isinstance(seed, (int, np.integer)) or seed < 0:
            raise InputError(f"seed must be an integer >= 0, got {seed!r}")
        self.rig, self.motion, self.noise, self.seed = rig, motion, float(pixel_noise_px), int(seed)
        rng = np.random.default_rng(self.seed)
        self.cameras = make_rig(rig, rng)
        self.params = _draw_params(motion, rng)

    def chunk(self, c: int, start: int, stop: int) -> dict[str, np.ndarray]:
        geo = _evaluate(self.motion, self.params, np.arange(start, stop))
        rng = np.random.default_rng([self.seed, 1, c])
        geo.update(_observe(self.cameras, geo, self.motion.L, self.motion.proportions, self.noise, rng))
        return geo

    def chunks(self) -> Iterator[tuple[int, dict[str, np.ndarray]]]:
        for c, start, stop in _chunks(self.motion.frames):
            yield start, self.chunk(c, start, stop)


def make_sequence(rig: RigSpec = RigSpec(), motion: MotionSpec = MotionSpec(), *, pixel_noise_px: float = 0.5,
                  seed: int = 0) -> SynthSequence:
    """A whole synthetic recording in memory.

    Parameters
    ----------
    rig, motion : what to simulate.
    pixel_noise_px : standard deviation of the Gaussian noise added to each keypoint coordinate, pixels.
    seed : seeds every random draw (rig jitter, motion, noise, confidences).

    Returns
    -------
    SynthSequence (see its docstring for shapes). Memory is about 1.3 kB per frame and view.
    """
    src = _Source(rig, motion, pixel_noise_px, seed)
    parts = [g for _, g in src.chunks()]
    cat = {k: np.concatenate([p[k] for p in parts], axis=1 if k in ("uv25_px", "conf25", "hand_visible") else 0)
           for k in parts[0]}
    kp = list(KP_FROM_BODY25)
    return SynthSequence(
        cameras=src.cameras, joints=cat["joints"], eyes=cat["eyes"], uv_px=cat["uv25_px"][:, :, kp],
        conf=cat["conf25"][:, :, kp], hand_visible=cat["hand_visible"], fps=float(motion.fps), L=motion.L,
        hands=cat["hands"], points25=cat["points25"], uv25_px=cat["uv25_px"], conf25=cat["conf25"],
        torso_R=cat["torso_R"], head_R=cat["head_R"], head_center=cat["head_center"], hidden=cat["hidden"],
        rig=rig, motion=motion, seed=int(seed), pixel_noise_px=float(pixel_noise_px))


def elbow_flexion(joints: np.ndarray) -> np.ndarray:
    """(..., 7, 3) joints -> (..., 2) right / left elbow flexion in radians (0 = straight arm)."""
    j = np.asarray(joints, dtype=np.float64)
    out = []
    for w, e, s in ((0, 1, 2), (5, 4, 3)):
        u = j[..., e, :] - j[..., s, :]
        f = j[..., w, :] - j[..., e, :]
        c = np.sum(u * f, axis=-1) / (np.linalg.norm(u, axis=-1) * np.linalg.norm(f, axis=-1))
        out.append(np.arccos(np.clip(c, -1.0, 1.0)))
    return np.stack(out, axis=-1)


# =============================================================================== files
class _PoseWriter:
    """Writes OpenPose BODY_25 JSON, one file per frame and view, with optional spurious people."""

    def __init__(self, out_dir: Path, names: tuple[str, ...], n_frames: int, seed: int, spurious_rate: float,
                 image_wh: tuple[int, int]) -> None:
        if not _is_number(spurious_rate) or not 0.0 <= spurious_rate <= 1.0:
            raise InputError(f"spurious_rate must be in [0, 1], got {spurious_rate!r}")
        self.names, self.seed, self.rate, self.wh = names, seed, float(spurious_rate), image_wh
        self.width = max(4, len(str(n_frames - 1)))
        self.dirs = []
        for n in names:
            d = out_dir / "pose" / f"{n}_json"
            d.mkdir(parents=True, exist_ok=True)
            self.dirs.append(d)

    @staticmethod
    def _person(uv: np.ndarray, conf: np.ndarray) -> str:
        vals = [f"{x:.3f},{y:.3f},{c:.4f}" if x == x else "0,0,0"  # x != x: NaN, unseen
                for (x, y), c in zip(uv.tolist(), conf.tolist())]
        return ('{"person_id":[-1],"pose_keypoints_2d":[' + ",".join(vals) + '],"face_keypoints_2d":[],'
                '"hand_left_keypoints_2d":[],"hand_right_keypoints_2d":[],"pose_keypoints_3d":[],'
                '"face_keypoints_3d":[],"hand_left_keypoints_3d":[],"hand_right_keypoints_3d":[]}')

    def write_chunk(self, c: int, start: int, uv25: np.ndarray, conf25: np.ndarray) -> None:
        """uv25 (V, t, 25, 2), conf25 (V, t, 25) of frames start .. start + t."""
        rng = np.random.default_rng([self.seed, 2, c])
        V, t = uv25.shape[:2]
        spur = rng.uniform(size=(V, t)) < self.rate
        first = rng.uniform(size=(V, t)) < 0.5
        shift = rng.uniform(0.1, 0.9, size=(V, t, 2)) * np.array(self.wh)
        scale = rng.uniform(0.3, 0.5, size=(V, t))
        cscale = rng.uniform(0.2, 0.4, size=(V, t))
        for v in range(V):
            d, name = self.dirs[v], self.names[v]
            for i in range(t):
                people = [self._person(uv25[v, i], conf25[v, i])]
                if spur[v, i]:
                    # a smaller, less confident person elsewhere in the image (e.g. in the background)
                    uv = uv25[v, i]
                    ctr = np.nanmean(uv, axis=0) if np.isfinite(uv).any() else np.zeros(2)
                    suv = (uv - ctr) * scale[v, i] + shift[v, i]
                    people.insert(0 if first[v, i] else 1, self._person(suv, conf25[v, i] * cscale[v, i]))
                text = '{"version":1.3,"people":[' + ",".join(people) + "]}"
                with open(f"{d}{os.sep}{name}.{start + i:0{self.width}d}.json", "w", encoding="utf-8") as f:
                    f.write(text)


def _npz_bytes(arrays: dict[str, np.ndarray]) -> bytes:
    """An .npz archive with fixed timestamps (np.savez stamps the current time, so it is not reproducible)."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_STORED) as zf:
        for key, arr in arrays.items():
            info = zipfile.ZipInfo(f"{key}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            b = io.BytesIO()
            np.lib.format.write_array(b, np.asanyarray(arr), allow_pickle=False)
            zf.writestr(info, b.getvalue())
    return buf.getvalue()


def _reference_arrays(joints, eyes, hands, hand_visible, motion: MotionSpec, seed: int) -> dict[str, np.ndarray]:
    p = motion.proportions
    return {
        "joints": joints, "eyes": eyes, "hands": hands, "hand_visible": hand_visible,
        "L": np.float64(motion.L), "fps": np.float64(motion.fps), "height_cm": np.float64(motion.height_cm),
        "proportions": np.array([p.forearm_cm, p.upper_arm_cm, p.shoulder_width_cm]),
        "joint_names": np.array(JOINT_NAMES), "seed": np.int64(seed),
    }


_TRC_MARKERS = JOINT_NAMES + ("REye", "LEye")


def _trc_header(name: str, fps: float, n_frames: int) -> str:
    m = len(_TRC_MARKERS)
    lines = [
        f"PathFileType\t4\t(X/Y/Z)\t{name}.trc",
        "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames",
        f"{fps:g}\t{fps:g}\t{n_frames}\t{m}\tm\t{fps:g}\t1\t{n_frames}",
        "Frame#\tTime\t" + "\t".join(f"{mk}\t\t" for mk in _TRC_MARKERS).rstrip("\t"),
        "\t\t" + "\t".join(f"X{i + 1}\tY{i + 1}\tZ{i + 1}" for i in range(m)),
    ]
    return "\n".join(lines) + "\n"


def _trc_rows(start: int, joints: np.ndarray, eyes: np.ndarray, fps: float) -> str:
    """Rows of frames start..; TRC X, Y, Z = world Y, Z, X (Pose2Sim's Y-up); Time = index / fps."""
    pts = np.concatenate([joints, eyes], axis=1)[..., [1, 2, 0]].reshape(len(joints), -1)
    rows = []
    for i, row in enumerate(pts):
        k = start + i
        rows.append(f"{k + 1}\t{k / fps:.6f}\t" + "\t".join(f"{x:.6f}" for x in row))
    return "\n".join(rows) + "\n"


def _config_path(p: Path) -> str:
    """Repository-relative path when inside the repository, else absolute (POSIX separators)."""
    p = p.resolve()
    try:
        return p.relative_to(_REPO_ROOT).as_posix()
    except ValueError:
        return p.as_posix()


def _toml_str(s: str) -> str:
    return json.dumps(s)  # a JSON string is a valid TOML basic string


def _recording_toml(name: str, out_dir: Path, views: tuple[str, ...], fps: float, noise_px: float,
                    video: dict[str, Path] | None) -> str:
    def table(paths: dict[str, Path]) -> str:
        return "{ " + ", ".join(f"{k} = {_toml_str(_config_path(v))}" for k, v in paths.items()) + " }"

    kp = {v: out_dir / "pose" / f"{v}_json" for v in views}
    lines = [
        f"name = {_toml_str(name)}", f"fps = {float(fps)!r}", "",
        "[cameras]", f"calibration = {_toml_str(_config_path(out_dir / 'calibration.toml'))}",
        f"primary = {_toml_str(views[0])}",
    ]
    if len(views) > 1:
        lines.append(f"stereo = {_toml_str(views[1])}")
    lines += ["", "[keypoints]", 'format = "openpose"', 'model = "BODY_25"', "min_confidence = 0.3",
              f"paths = {table(kp)}", ""]
    if video:
        lines += ["[video]", f"paths = {table(video)}", ""]
    lines += ["[skeleton]", "height_min_cm = 150.0", "height_max_cm = 200.0", "",
              "[measurements]", 'joints = "primary"', f"wrists = {_toml_str('hands' if video else 'keypoints')}",
              'neck = "eyes"', f"pixel_noise_px = {float(noise_px)!r}", "",
              "[reference]", f"path = {_toml_str(_config_path(out_dir / 'reference.npz'))}", 'axes = "world"', ""]
    return "\n".join(lines)


def _prepare_dir(out_dir: str | os.PathLike) -> Path:
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise MediaError(f"cannot create the output folder ({exc})", path=out) from None
    return out


def write_recording(seq: SynthSequence, out_dir: str | os.PathLike, *, images: bool = True,
                    image_format: str = "video", image_ext: str = "png", name: str | None = None,
                    spurious_rate: float = 0.0) -> Path:
    """Write a sequence in the on-disk layout the loaders read; returns the ``recording.toml`` path.

    Parameters
    ----------
    seq : from ``make_sequence``.
    out_dir : folder (created). Contents: ``calibration.toml``, ``pose/<cam>_json/<cam>.NNNN.json``,
        ``videos/<cam>.mp4`` (``image_format="video"``, mp4v) or ``images/<cam>/NNNN.<ext>``
        (``"folder"``), ``reference.npz``, ``reference.trc`` and ``recording.toml``.
    images : render the views (else keypoints only; the config then measures wrists by keypoints).
    image_ext : "png" or "jpg" for image folders.
    name : recording name (default: the folder's name).
    spurious_rate : fraction of frames and views with a second, smaller and less confident person,
        listed first in half of those frames (exercises subject selection).

    Same seq and arguments give byte-identical files.
    """
    if image_format not in ("video", "folder"):
        raise InputError(f"image_format must be 'video' or 'folder', got {image_format!r}")
    if image_ext not in ("png", "jpg"):
        raise InputError(f"image_ext must be 'png' or 'jpg', got {image_ext!r}")
    out = _prepare_dir(out_dir)
    name = name or out.resolve().name
    views = seq.view_names
    T = seq.n_frames
    save_toml_calibration(out / "calibration.toml", seq.cameras)
    writer = _PoseWriter(out, views, T, seq.seed, spurious_rate, seq.rig.image_wh)
    for c, start, stop in _chunks(T):
        writer.write_chunk(c, start, seq.uv25_px[:, start:stop], seq.conf25[:, start:stop])
    video: dict[str, Path] | None = None
    if images:
        from tracker.synthetic.render import write_images, write_video  # noqa: PLC0415  (cv2 drawing only when asked)

        video = {}
        for v, vn in enumerate(views):
            if image_format == "video":
                video[vn] = write_video(seq, v, out / "videos" / f"{vn}.mp4")
            else:
                video[vn] = write_images(seq, v, out / "images" / vn, ext=image_ext)
    (out / "reference.npz").write_bytes(_npz_bytes(
        _reference_arrays(seq.joints, seq.eyes, seq.hands, seq.hand_visible, seq.motion, seq.seed)))
    with open(out / "reference.trc", "w", encoding="utf-8") as f:
        f.write(_trc_header(name, seq.fps, T))
        for _, start, stop in _chunks(T):
            f.write(_trc_rows(start, seq.joints[start:stop], seq.eyes[start:stop], seq.fps))
    cfg = out / "recording.toml"
    cfg.write_text(_recording_toml(name, out, views, seq.fps, seq.pixel_noise_px, video), encoding="utf-8")
    log.info("wrote synthetic recording %s (%d frames, %d views) to %s", name, T, len(views), out)
    return cfg


def write_keypoints_only(rig: RigSpec, motion: MotionSpec, out_dir: str | os.PathLike, *,
                         pixel_noise_px: float = 0.5, seed: int = 0, name: str | None = None,
                         spurious_rate: float = 0.0) -> Path:
    """Stream a keypoints-only recording to disk chunk by chunk (for very long recordings).

    Writes the files of ``write_recording(make_sequence(rig, motion, ...), out_dir, images=False)``,
    byte-identical, holding only ``CHUNK_FRAMES`` frames of keypoints in memory (plus the
    reference arrays, 0.4 kB per frame). Returns the ``recording.toml`` path.
    """
    src = _Source(rig, motion, pixel_noise_px, seed)
    out = _prepare_dir(out_dir)
    name = name or out.resolve().name
    views = tuple(c.name for c in src.cameras)
    T = motion.frames
    save_toml_calibration(out / "calibration.toml", src.cameras)
    writer = _PoseWriter(out, views, T, src.seed, spurious_rate, rig.image_wh)
    joints = np.empty((T, 7, 3))
    eyes = np.empty((T, 2, 3))
    hands = np.empty((T, 2, 3))
    hand_vis = np.empty((len(views), T, 2), bool)
    with open(out / "reference.trc", "w", encoding="utf-8") as trc:
        trc.write(_trc_header(name, float(motion.fps), T))
        for c, start, stop in _chunks(T):
            g = src.chunk(c, start, stop)
            writer.write_chunk(c, start, g["uv25_px"], g["conf25"])
            trc.write(_trc_rows(start, g["joints"], g["eyes"], float(motion.fps)))
            joints[start:stop], eyes[start:stop], hands[start:stop] = g["joints"], g["eyes"], g["hands"]
            hand_vis[:, start:stop] = g["hand_visible"]
    (out / "reference.npz").write_bytes(_npz_bytes(_reference_arrays(joints, eyes, hands, hand_vis, motion, src.seed)))
    cfg = out / "recording.toml"
    cfg.write_text(_recording_toml(name, out, views, float(motion.fps), src.noise, None), encoding="utf-8")
    log.info("streamed keypoints-only recording %s (%d frames, %d views) to %s", name, T, len(views), out)
    return cfg
