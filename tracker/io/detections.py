"""Detected 2D keypoints on disk: OpenPose-style JSON, one file per frame and view, and a manifest
that says for which video the set is complete (``keypoints.format = "detect"``, ``tracker detect``).

Layout, beside the outputs (``out_dir``: the folder of ``tracker run``'s ``.rrd``, by default
``<repository>/recordings``)::

    <out_dir>/keypoints-detected/<recording name>/<view>/<video stem>_<frame:012d>_keypoints.json
    <out_dir>/keypoints-detected/<recording name>/<view>.manifest.json

The frame files are OpenPose's own (its ``--write_json`` naming and fields): ``people[0].pose_keypoints_2d``
holds flat x, y, c triplets of the model ``DETECTED_MODEL`` (BODY_25), raw pixels, an unseen keypoint
as ``0, 0, 0``; a frame with nobody has ``people: []``. ``tracker.io.keypoints.OpenPoseSequence``
reads them as it reads OpenPose's, and so can other tools. The manifest is written last, after
every frame file: it records the video's fingerprint (resolved path, size in bytes, modification
time in ns; for an image folder the number of images, their total size and latest time), the
detector and the frame count. A set is reused when its manifest matches the video and the detector
and every frame file is there (:func:`is_complete`); otherwise the folder's frame files are
removed (:func:`clear`) and the view is detected again.

The labels are the repaired ones once the detection stage has checked the views together for
left/right flips (``tracker.run.detect.repair_flips``): the manifest's ``lr_swapped`` lists the
frames whose left and right keypoints were exchanged from the detector's output, ``lr_repair``
what the check was made with. :func:`read_frames` reads a view's frames back and
:func:`rewrite_frames` writes some again (after the manifest is removed, before it is rewritten).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from tracker.errors import KeypointsError
from tracker.io.export import write_atomic

DETECTED_DIR = "keypoints-detected"
#: the OpenPose model whose layout the detections are written in (``tracker.io.keypoints.MODELS``)
DETECTED_MODEL = "BODY_25"
#: its keypoint count (``tracker.io.keypoints.MODELS["BODY_25"][0]``; not imported: keypoints imports this module)
N_DETECTED = 25
#: the manifest's own format (a change detects again)
MANIFEST_VERSION = 1
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
_SUFFIX = "_keypoints.json"


def detection_folder(out_dir: str | Path, name: str, view: str) -> Path:
    """The folder of one view's detected keypoints."""
    return Path(out_dir) / DETECTED_DIR / name / view


def manifest_path(folder: str | Path) -> Path:
    """The manifest beside a view's folder (not inside: the reader takes every ``*.json`` there for a frame)."""
    folder = Path(folder)
    return folder.with_name(folder.name + ".manifest.json")


def frame_file(folder: str | Path, stem: str, t: int) -> Path:
    """Frame t's file (OpenPose's naming; the reader orders files by the last number in the name)."""
    return Path(folder) / f"{stem}_{int(t):012d}{_SUFFIX}"


def video_fingerprint(path: str | Path) -> dict[str, Any]:
    """What identifies a video (or an image folder) for reuse: resolved path, size, modification time.

    Raises FileNotFoundError / OSError when it cannot be looked at (the caller names the config field).
    """
    p = Path(path)
    if p.is_dir():
        files = sorted(f for f in p.iterdir() if f.suffix.lower() in IMAGE_SUFFIXES)
        stats = [f.stat() for f in files]
        return {"path": str(p.resolve()), "images": len(files), "size": int(sum(s.st_size for s in stats)),
                "mtime_ns": int(max((s.st_mtime_ns for s in stats), default=0))}
    st = p.stat()
    return {"path": str(p.resolve()), "size": int(st.st_size), "mtime_ns": int(st.st_mtime_ns)}


def _person(uv: np.ndarray, conf: np.ndarray) -> list[float]:
    """(K, 2) pixels and (K,) confidences -> OpenPose's flat x, y, c (unseen: 0, 0, 0)."""
    seen = np.all(np.isfinite(uv), axis=1) & np.isfinite(conf) & (conf > 0.0)
    flat: list[float] = []
    for (x, y), c, s in zip(uv.tolist(), np.clip(np.nan_to_num(conf), 0.0, 1.0).tolist(), seen.tolist()):
        flat += [round(x, 3), round(y, 3), round(c, 5)] if s else [0.0, 0.0, 0.0]
    return flat


def frame_json(uv: np.ndarray, conf: np.ndarray) -> str:
    """One frame as OpenPose JSON text: one person, or ``people: []`` when no keypoint is seen."""
    uv = np.asarray(uv, dtype=np.float64)
    conf = np.asarray(conf, dtype=np.float64)
    people = []
    if np.any(np.all(np.isfinite(uv), axis=1) & (conf > 0.0)):
        people.append({"person_id": [-1], "pose_keypoints_2d": _person(uv, conf), "face_keypoints_2d": [],
                       "hand_left_keypoints_2d": [], "hand_right_keypoints_2d": [],
                       "pose_keypoints_3d": [], "face_keypoints_3d": [], "hand_left_keypoints_3d": [],
                       "hand_right_keypoints_3d": []})
    return json.dumps({"version": 1.3, "people": people}, separators=(",", ":"))


def write_frames(folder: str | Path, stem: str, uv: np.ndarray, conf: np.ndarray) -> list[Path]:
    """Write (T, K, 2) pixels (NaN unseen) and (T, K) confidences as T OpenPose JSON files.

    K must be the keypoint count of ``DETECTED_MODEL`` (``N_DETECTED``). Returns the files, in frame order.
    """
    uv = np.asarray(uv, dtype=np.float64)
    conf = np.asarray(conf, dtype=np.float64)
    if uv.ndim != 3 or uv.shape[1:] != (N_DETECTED, 2) or conf.shape != uv.shape[:2]:
        raise ValueError(f"expected (T, {N_DETECTED}, 2) and (T, {N_DETECTED}) arrays, got {uv.shape} and {conf.shape}")
    folder = Path(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
        out = []
        for t in range(len(uv)):
            path = frame_file(folder, stem, t)
            path.write_text(frame_json(uv[t], conf[t]), encoding="utf-8")
            out.append(path)
    except OSError as exc:
        raise KeypointsError(f"cannot write the detected keypoints ({exc})", path=folder) from None
    return out


def _read_person(path: Path) -> np.ndarray:
    """One frame file written by :func:`write_frames` -> (N_DETECTED, 3) x, y, c (nobody: zeros)."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        people = data["people"]
        if not people:
            return np.zeros((N_DETECTED, 3))
        flat = np.asarray(people[0]["pose_keypoints_2d"], dtype=np.float64)
        return flat.reshape(N_DETECTED, 3)
    except (OSError, UnicodeDecodeError, ValueError, RecursionError, KeyError, IndexError, TypeError) as exc:
        raise KeypointsError(f"cannot read the detected keypoints ({type(exc).__name__}: {exc})", path=path) from None


def read_frames(folder: str | Path, stem: str, frames: int) -> tuple[np.ndarray, np.ndarray]:
    """Frames ``0 .. frames - 1`` as :func:`write_frames` wrote them: (T, N_DETECTED, 2) pixels (NaN
    unseen) and (T, N_DETECTED) confidences (0 unseen); each person's first listed (there is one)."""
    kp = np.stack([_read_person(frame_file(folder, stem, t)) for t in range(frames)]) if frames > 0 \
        else np.zeros((0, N_DETECTED, 3))
    uv, conf = kp[..., :2].copy(), kp[..., 2].copy()
    unseen = ~(conf > 0.0)
    uv[unseen] = np.nan
    conf[unseen] = 0.0
    return uv, conf


def rewrite_frames(folder: str | Path, stem: str, uv: np.ndarray, conf: np.ndarray, frames) -> None:
    """Write again the listed frames ``t`` of (T, N_DETECTED, 2) pixels and (T, N_DETECTED) confidences,
    each file replaced at once. The manifest is removed first (the set is not complete until the
    caller writes it again: an interrupted rewrite is detected again)."""
    try:
        manifest_path(folder).unlink(missing_ok=True)
        for t in frames:
            write_atomic(frame_file(folder, stem, int(t)), frame_json(uv[t], conf[t]))
    except OSError as exc:
        raise KeypointsError(f"cannot write the detected keypoints ({exc})", path=folder) from None


def write_manifest(folder: str | Path, info: Mapping[str, Any]) -> Path:
    """Write the manifest (last, once every frame file is written): ``info`` plus the manifest version."""
    path = manifest_path(folder)
    try:
        write_atomic(path, json.dumps({"manifest": MANIFEST_VERSION, **info}, indent=1, sort_keys=True))
    except OSError as exc:
        raise KeypointsError(f"cannot write the manifest ({exc})", path=path) from None
    return path


def read_manifest(folder: str | Path) -> dict[str, Any] | None:
    """The manifest's content, or None when it is missing or unreadable (then the view is detected again)."""
    try:
        data = json.loads(manifest_path(folder).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError, RecursionError):
        return None
    return data if isinstance(data, dict) else None


def is_complete(folder: str | Path, expected: Mapping[str, Any]) -> bool:
    """True when the manifest matches ``expected`` (video fingerprint, detector, model) and every
    frame file it lists is there."""
    data = read_manifest(folder)
    if data is None or data.get("manifest") != MANIFEST_VERSION:
        return False
    if any(data.get(k) != v for k, v in expected.items()):
        return False
    frames, stem = data.get("frames"), data.get("stem")
    if not isinstance(frames, int) or frames <= 0 or not isinstance(stem, str):
        return False
    return all(frame_file(folder, stem, t).is_file() for t in range(frames))


def clear(folder: str | Path) -> None:
    """Remove a view's manifest and its frame files (before detecting again); other files stay."""
    folder = Path(folder)
    try:
        manifest_path(folder).unlink(missing_ok=True)
        if folder.is_dir():
            for f in folder.glob(f"*{_SUFFIX}"):
                f.unlink()
    except OSError as exc:
        raise KeypointsError(f"cannot clear the old detections ({exc})", path=folder) from None
