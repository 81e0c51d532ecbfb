"""The synthetic person's body: BODY_25 points, shape constants and what hides a keypoint.

Shared by the motion (``motion``), the observation model (``sequence``) and the renderer
(``render``), so that keypoints are unseen exactly where the renderer paints something over them:

- ``BODY25_NAMES`` (OpenPose's index order) and its maps ``KP_FROM_BODY25``, ``JOINTS_IN_BODY25``.
- body-shape constants, metres at L = 1 (times the body scale L = height / 180 cm).
- ``torso_corners``: the torso box, (T, 8, 3) world metres; ``inside_box_silhouette``: pixels
  inside its projected silhouette; ``face_normals`` / ``facing_camera``: face points turned
  away; ``behind_legs``: pixels covered by a nearer trouser leg (hip-knee-ankle capsules).

Frames and units: world Z up, metres (like Pose2Sim). The person stands near the origin facing
-Y, i.e. toward the rig; their right is world -X. Pixels raw (distorted) with OpenCV's convention
(origin at the top-left pixel's centre). Occlusion by the other arm or the head is not modelled
(about 0.3 % of hand-frames).
"""

from __future__ import annotations

import numpy as np

from tracker.geometry.camera import Camera
from tracker.geometry.skeleton import Proportions
from tracker.io.keypoints import MODELS

#: BODY_25 keypoint names in OpenPose's index order.
BODY25_NAMES: tuple[str, ...] = (
    "Nose", "Neck", "RShoulder", "RElbow", "RWrist", "LShoulder", "LElbow", "LWrist", "MidHip",
    "RHip", "RKnee", "RAnkle", "LHip", "LKnee", "LAnkle", "REye", "LEye", "REar", "LEar",
    "LBigToe", "LSmallToe", "LHeel", "RBigToe", "RSmallToe", "RHeel")
#: index into BODY25_NAMES of each ``keypoints_io.KEYPOINT_NAMES`` entry (its BODY_25 map).
KP_FROM_BODY25: tuple[int, ...] = MODELS["BODY_25"][1]
#: index into BODY25_NAMES of each skeleton joint (Neck = BODY_25 Neck, here the shoulder midpoint).
JOINTS_IN_BODY25: tuple[int, ...] = (4, 3, 2, 5, 6, 7, 1)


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
