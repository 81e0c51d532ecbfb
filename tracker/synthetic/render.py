"""Render the views of a ``sequence.SynthSequence`` to images, videos and image folders.

Projected 3D geometry drawn as 2D primitives (OpenCV, anti-aliased, 1/16-pixel precision),
in painter's order by camera depth of each part, far to near: legs (capsules, trousers),
torso (convex hull of a box, shirt), neck (capsule, skin), head (projected ellipsoid: hair,
skin-coloured face, two eyes with white sclera and dark pupils, brows, mouth), per arm the
upper arm and forearm (capsules, sleeves) and the hand (a skin ellipse 9 x 6 cm beyond the
wrist along the forearm). A deliberately hidden hand is not drawn. The background is plain
and neutral grey; only the hands, face and neck are skin-coloured (YCrCb skin box).

Images are BGR ``uint8 (H, W, 3)``; pixel centres follow OpenCV (origin at the top-left
pixel's centre), the same convention as ``Camera.project``. No ray tracing: about 1 ms per
640x480 frame (``benchmarks/synth_render.py``).
"""

from __future__ import annotations

import logging
import math
from pathlib import Path
from typing import Iterator, Sequence

import cv2
import numpy as np

from tracker.errors import InputError, MediaError
from tracker.synthetic.body import LEG_RADIUS_L, face_normals, facing_camera, torso_corners
from tracker.synthetic.sequence import SynthSequence

log = logging.getLogger(__name__)

# Colours, BGR. Skin falls in the YCrCb skin box (Cr ~161, Cb ~98); nothing else does.
BACKGROUND = (58, 55, 52)
SKIN = (120, 160, 220)
SHIRT = (150, 80, 30)
SLEEVE_UPPER = (140, 74, 28)
SLEEVE_FORE = (165, 95, 45)
TROUSERS = (70, 62, 58)
HAIR = (22, 22, 24)
SCLERA = (245, 245, 245)
PUPIL = (20, 15, 15)
BROW = (30, 30, 35)
MOUTH = (70, 70, 150)

_SHIFT = 4
_ONE = 1 << _SHIFT
_LIMIT_PX = 30000.0  # coordinates are clipped here so shifted ints stay in range

# radii and sizes, metres at L = 1
UPPER_ARM_RADIUS_L = 0.05
FOREARM_RADIUS_L = 0.04
NECK_RADIUS_L = 0.045
HAND_HALF_LENGTH_L = 0.045
HAND_HALF_WIDTH_L = 0.03
SCLERA_SEMI_L = (0.016, 0.008)
PUPIL_RADIUS_L = 0.008


def _fx(p: np.ndarray) -> tuple[int, int]:
    q = np.clip(np.nan_to_num(p, nan=-_LIMIT_PX), -_LIMIT_PX, _LIMIT_PX) * _ONE
    return int(round(float(q[0]))), int(round(float(q[1])))


class _ViewRenderer:
    """Per-view projections of every part for all frames, computed once (vectorised)."""

    def __init__(self, seq: SynthSequence, view: int) -> None:
        if not 0 <= view < len(seq.cameras):
            raise InputError(f"view must be in 0..{len(seq.cameras) - 1}, got {view}")
        cam = seq.cameras[view]
        self.cam = cam
        self.seq = seq
        self.w, self.h = cam.size_wh
        self.fx = float(abs(cam.K[0, 0]))
        self.background = np.empty((self.h, self.w, 3), np.uint8)
        self.background[:] = BACKGROUND
        L = seq.L
        J = seq.joints
        P = seq.points25
        hr, hf, hu = seq.head_R[:, :, 0], seq.head_R[:, :, 1], seq.head_R[:, :, 2]
        up = seq.torso_R[:, :, 2]
        hc = seq.head_center
        fore_dir = np.stack([J[:, 0] - J[:, 1], J[:, 5] - J[:, 4]], axis=1)
        fore_dir /= np.linalg.norm(fore_dir, axis=-1, keepdims=True)
        hands = seq.hands
        eyes = seq.eyes
        named = {
            "joints": J,                                                          # 7
            "hips": P[:, [9, 12]], "knees": P[:, [10, 13]], "ankles": P[:, [11, 14]],
            "neck_ends": np.stack([J[:, 6] + 0.02 * L * up, hc - 0.08 * L * hu], axis=1),
            "hands": hands,
            "hand_tips": hands + HAND_HALF_LENGTH_L * L * fore_dir,
            "head": np.stack([hc, hc + 0.115 * L * hu, hc + 0.02 * L * hu - 0.02 * L * hf,
                              hc - 0.015 * L * hu + 0.03 * L * hf], axis=1),  # centre, top, hair centre, face centre
            "eyes": eyes + 0.012 * L * hf[:, None],
            "brows": np.stack([eyes[:, 0] + L * (0.021 * hu + 0.016 * hr), eyes[:, 0] + L * (0.023 * hu - 0.014 * hr),
                               eyes[:, 1] + L * (0.023 * hu + 0.014 * hr), eyes[:, 1] + L * (0.021 * hu - 0.016 * hr)],
                              axis=1) + 0.012 * L * hf[:, None],
            "mouth": np.stack([hc + L * (0.088 * hf - 0.06 * hu + 0.022 * hr),
                               hc + L * (0.088 * hf - 0.06 * hu - 0.022 * hr)], axis=1),
            "torso": torso_corners({"torso_R": seq.torso_R, "joints": J}, L, seq.proportions),
        }
        self.uv = {k: cam.project(v) for k, v in named.items()}
        self.z = {k: cam.depth(v) for k, v in named.items()}
        self.eye_visible = facing_camera(cam, eyes, face_normals(seq.head_R)[:, 1:3])
        # view direction in the head frame: the silhouette of the ellipsoid widens in profile
        v = np.einsum("tdk,td->tk", seq.head_R, cam.center - hc)
        self.profile = np.abs(np.arctan2(v[:, 0], v[:, 1]))  # 0 = seen from the front
        self.L = L

    def _r(self, radius_m: float, z: float) -> float:
        return self.fx * radius_m / max(z, 1e-3)

    def _capsule(self, img, p0, p1, z0, z1, radius_m, color) -> None:
        if min(z0, z1) <= 0.05:
            return
        thick = max(1, int(round(2 * self._r(radius_m, 0.5 * (z0 + z1)))))
        cv2.line(img, _fx(p0), _fx(p1), color, thick, cv2.LINE_AA, _SHIFT)

    def _ellipse(self, img, c, semi_a, semi_b, angle_deg, color) -> None:
        axes = (max(1, int(round(semi_a * _ONE))), max(1, int(round(semi_b * _ONE))))
        cv2.ellipse(img, _fx(c), axes, angle_deg, 0, 360, color, -1, cv2.LINE_AA, _SHIFT)

    def draw(self, t: int, out: np.ndarray | None = None) -> np.ndarray:
        seq, z, L = self.seq, self.z, self.L
        img = out if out is not None else np.empty_like(self.background)
        np.copyto(img, self.background)
        items: list[tuple[float, int, str, int]] = []  # (depth, tiebreak, part, side)
        for s in (0, 1):
            items.append((float(np.mean([z["hips"][t, s], z["knees"][t, s], z["ankles"][t, s]])), 0, "leg", s))
        items.append((float(z["torso"][t].mean()) + 0.02 * L, 1, "torso", 0))
        items.append((float(z["neck_ends"][t].mean()), 2, "neck", 0))
        items.append((float(z["head"][t, 0]), 3, "head", 0))
        for s, (sh, el, wr) in enumerate(((2, 1, 0), (3, 4, 5))):
            zj = z["joints"][t]
            items.append((0.5 * float(zj[sh] + zj[el]), 4, "upper", s))
            items.append((0.5 * float(zj[el] + zj[wr]), 5, "fore", s))
            if not seq.hidden[t, s]:
                # never under its own forearm (whose round cap would cover it): the hand lies beyond the wrist
                z_fore = 0.5 * float(zj[el] + zj[wr])
                items.append((min(float(z["hands"][t, s]), z_fore - 1e-9), 6, "hand", s))
        items.sort(key=lambda it: (-it[0], it[1]))
        for _, _, part, s in items:
            getattr(self, f"_draw_{part}")(img, t, s)
        return img

    # ----------------------------------------------------------------- parts
    def _draw_leg(self, img, t, s) -> None:
        uv, z = self.uv, self.z
        pts = [uv["hips"][t, s], uv["knees"][t, s], uv["ankles"][t, s]]
        zs = [z["hips"][t, s], z["knees"][t, s], z["ankles"][t, s]]
        for a in range(2):
            self._capsule(img, pts[a], pts[a + 1], zs[a], zs[a + 1], LEG_RADIUS_L * self.L, TROUSERS)

    def _draw_torso(self, img, t, s) -> None:
        if np.min(self.z["torso"][t]) <= 0.05:
            return
        pts = np.clip(self.uv["torso"][t], -_LIMIT_PX, _LIMIT_PX)
        hull = cv2.convexHull(np.round(pts * _ONE).astype(np.int32))
        cv2.fillConvexPoly(img, hull, SHIRT, cv2.LINE_AA, _SHIFT)

    def _draw_neck(self, img, t, s) -> None:
        p, zz = self.uv["neck_ends"][t], self.z["neck_ends"][t]
        self._capsule(img, p[0], p[1], zz[0], zz[1], NECK_RADIUS_L * self.L, SKIN)

    def _draw_head(self, img, t, s) -> None:
        uv, z, L = self.uv["head"][t], self.z["head"][t], self.L
        if z.min() <= 0.05:
            return
        d = uv[1] - uv[0]  # projected head-up axis
        angle = math.degrees(math.atan2(d[0], -d[1]))
        zc = float(z[0])
        c, s_ = math.cos(self.profile[t]), math.sin(self.profile[t])
        self._ellipse(img, uv[2], self._r(math.hypot(0.08 * c, 0.098 * s_) * L, zc), self._r(0.118 * L, zc), angle, HAIR)
        self._ellipse(img, uv[3], self._r(math.hypot(0.07 * c, 0.08 * s_) * L, zc), self._r(0.1 * L, zc), angle, SKIN)
        if not self.eye_visible[t].any():
            return
        for e in (0, 1):
            if not self.eye_visible[t, e]:
                continue
            ce, ze = self.uv["eyes"][t, e], float(self.z["eyes"][t, e])
            self._ellipse(img, ce, max(0.5, self._r(SCLERA_SEMI_L[0] * L, ze) * c), self._r(SCLERA_SEMI_L[1] * L, ze),
                          angle, SCLERA)
            r = self._r(PUPIL_RADIUS_L * L, ze)
            cv2.circle(img, _fx(ce), max(1, int(round(r * _ONE))), PUPIL, -1, cv2.LINE_AA, _SHIFT)
        if not self.eye_visible[t].all():
            return
        b = self.uv["brows"][t]
        th = max(1, int(round(self._r(0.006 * L, zc))))
        cv2.line(img, _fx(b[0]), _fx(b[1]), BROW, th, cv2.LINE_AA, _SHIFT)
        cv2.line(img, _fx(b[2]), _fx(b[3]), BROW, th, cv2.LINE_AA, _SHIFT)
        m = self.uv["mouth"][t]
        cv2.line(img, _fx(m[0]), _fx(m[1]), MOUTH, th, cv2.LINE_AA, _SHIFT)

    def _draw_upper(self, img, t, s) -> None:
        sh, el = (2, 1) if s == 0 else (3, 4)
        p, zz = self.uv["joints"][t], self.z["joints"][t]
        self._capsule(img, p[sh], p[el], zz[sh], zz[el], UPPER_ARM_RADIUS_L * self.L, SLEEVE_UPPER)

    def _draw_fore(self, img, t, s) -> None:
        el, wr = (1, 0) if s == 0 else (4, 5)
        p, zz = self.uv["joints"][t], self.z["joints"][t]
        self._capsule(img, p[el], p[wr], zz[el], zz[wr], FOREARM_RADIUS_L * self.L, SLEEVE_FORE)

    def _draw_hand(self, img, t, s) -> None:
        c, tip = self.uv["hands"][t, s], self.uv["hand_tips"][t, s]
        zc = float(self.z["hands"][t, s])
        if zc <= 0.05:
            return
        semi_b = self._r(HAND_HALF_WIDTH_L * self.L, zc)
        d = tip - c
        semi_a = max(float(np.hypot(*d)), semi_b)
        angle = math.degrees(math.atan2(d[1], d[0]))
        self._ellipse(img, c, semi_a, semi_b, angle, SKIN)


def render_frame(seq: SynthSequence, view: int, frame: int) -> np.ndarray:
    """One frame of one view: (H, W, 3) uint8 BGR image."""
    if not 0 <= frame < seq.n_frames:
        raise InputError(f"frame must be in 0..{seq.n_frames - 1}, got {frame}")
    return _ViewRenderer(seq, view).draw(frame)


def iter_frames(seq: SynthSequence, view: int, frames: Sequence[int] | None = None) -> Iterator[np.ndarray]:
    """Render frames (default all) of one view; each yielded image is a fresh array."""
    r = _ViewRenderer(seq, view)
    for t in (range(seq.n_frames) if frames is None else frames):
        yield r.draw(int(t))


def write_video(seq: SynthSequence, view: int, path: str | Path) -> Path:
    """Render one view to an mp4 ('mp4v', ``seq.fps``); returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    r = _ViewRenderer(seq, view)
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), float(seq.fps), (r.w, r.h))
    if not vw.isOpened():
        raise MediaError("cv2.VideoWriter cannot open the file for mp4v", path=path)
    try:
        buf = np.empty_like(r.background)
        for t in range(seq.n_frames):
            vw.write(r.draw(t, buf))
    finally:
        vw.release()
    return path


def write_images(seq: SynthSequence, view: int, folder: str | Path, *, ext: str = "png") -> Path:
    """Render one view to ``folder/NNNN.<ext>`` (png or jpg, quality 95); returns the folder."""
    if ext not in ("png", "jpg"):
        raise InputError(f"ext must be 'png' or 'jpg', got {ext!r}")
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    r = _ViewRenderer(seq, view)
    width = max(4, len(str(seq.n_frames - 1)))
    params = [cv2.IMWRITE_JPEG_QUALITY, 95] if ext == "jpg" else [cv2.IMWRITE_PNG_COMPRESSION, 3]
    buf = np.empty_like(r.background)
    for t in range(seq.n_frames):
        p = folder / f"{t:0{width}d}.{ext}"
        if not cv2.imwrite(str(p), r.draw(t, buf), params):
            raise MediaError("cv2.imwrite failed", path=p)
    return folder
