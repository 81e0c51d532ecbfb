"""Synthetic arm, torso and head motion with exact bone lengths: ``MotionSpec``, ``make_motion``.

Each arm is driven by four smooth bounded angles (sums of slow sinusoids pushed through a
sine, so poses dwell near the limits): upper-arm elevation from hanging, its azimuth from
sideways to forward (the arm points at the camera, where the depth-mirror branches of the
chain are near), elbow flexion (8 to 135 degrees) and the plane of the bend. The torso yaws
(about +/- 11 degrees), leans and sways a few centimetres, the head turns a little. During
``MotionSpec.hidden_hand`` one hand is behind the back (it swings out around the torso in the
two seconds before and after).

Frames and units: world Z up, metres; the person stands near the origin facing -Y, their
right is world -X. Joints ``(T, 7, 3)`` in ``skeleton.JOINT_NAMES`` order (Neck = shoulder
midpoint); BODY_25 points ``(T, 25, 3)`` in ``body.BODY25_NAMES`` order. Every random draw
comes from the ``numpy.random.Generator`` passed in (no global RNG).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tracker.errors import InputError
from tracker.geometry.skeleton import REFERENCE_HEIGHT_CM, Proportions
from tracker.synthetic.body import (
    ANKLE_HEIGHT_L,
    BODY25_NAMES,
    EYE_FORWARD_L,
    EYE_HALF_SEP_L,
    EYE_UP_L,
    HAND_OFFSET_L,
    HEAD_ABOVE_N_L,
    HIP_HALF_WIDTH_L,
    KNEE_HEIGHT_L,
    NECK_HEIGHT_L,
    TORSO_LENGTH_L,
)
from tracker.synthetic.checks import _is_number, _positive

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
