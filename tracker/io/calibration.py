"""Calibration files -> Camera objects.

Formats
- Pose2Sim/anipose TOML: tables ``[cam_NN]`` (any name; ``metadata`` is skipped) with keys
  ``name``, ``size`` [w, h], ``matrix`` (3x3), ``distortions`` (k1, k2, p1, p2), ``rotation``
  (Rodrigues, world -> camera), ``translation`` (metres, world -> camera).
- OpenCV ``stereoCalibrate`` output written with ``cv2.FileStorage`` (``.yml``, ``.yaml``,
  ``.xml``): ``K1``, ``D1``, ``K2``, ``D2``, ``R``, ``T`` and optionally the image size
  (``image_size`` / ``imageSize`` / ``size`` as [w, h], or ``image_width`` + ``image_height``).
  The first camera sits at the world origin (R = I, t = 0); the second maps world (= first
  camera frame) to its own frame with ``X_2 = R X_1 + T``. ``T`` must be in metres.

Every failure reading a file is a ``CalibrationError`` naming the file and the camera/key.
This module reads files; the camera model lives in ``tracker.geometry.camera``.
"""

from __future__ import annotations

import logging
import math
import tomllib
from pathlib import Path
from typing import Sequence

import cv2
import numpy as np

from tracker.errors import CalibrationError, InputError
from tracker.geometry.camera import Camera

log = logging.getLogger(__name__)

_TOML_KEYS = ("size", "matrix", "distortions", "rotation", "translation")
TOML_SUFFIXES = (".toml",)
OPENCV_SUFFIXES = (".yml", ".yaml", ".xml")
#: Largest image side accepted from a calibration file, pixels (guards against garbage sizes).
MAX_IMAGE_SIDE_PX = 100_000
#: Largest |component| of a translation accepted, metres. |t| is the camera's distance from the world
#: origin: a few metres for any rig (the shared one: 3-5 m), and 1e8 m is beyond Earth's
#: diameter (1.3e7 m), so even a georeferenced (UTM) world loads. Finite but huge values (1e154 m
#: and up) overflow the centre -R^T t, K [R | t] and the triangulation's squared distances.
MAX_TRANSLATION_M = 1e8
#: Largest |K| entry accepted, pixels: a focal length of 1e8 px on the largest image
#: (MAX_IMAGE_SIDE_PX) is a field of view under 0.06 degrees, beyond any real lens.
MAX_INTRINSIC_PX = 1e8
#: Largest Rodrigues-vector component accepted, radians: tools write angles in [0, pi]; 1e3 rad
#: leaves room for unwrapped angles (cv2.Rodrigues gives NaN from about 1e154 rad).
MAX_ROTATION_RAD = 1e3

#: Largest distance between two cameras' centres accepted, metres: a rig that sees one person's arms
#: spans a few metres (the shared one: 1.5-6 m); at 100 m a 1700 px lens sees a shoulder width in 8 px.
#: A calibration written in millimetres puts the shared rig's cameras 1.5-6 km apart.
MAX_RIG_SPAN_M = 100.0

# Exceptions that bad values can raise while building a Camera (converted to CalibrationError).
_BAD_VALUE = (InputError, TypeError, ValueError, OverflowError, cv2.error)


def _parse_size(value, path: Path, field: str) -> tuple[int, int]:
    """[w, h] (ints or integral floats, > 0) -> (w, h); CalibrationError otherwise."""
    if isinstance(value, (str, bytes, dict)) or not hasattr(value, "__len__"):
        raise CalibrationError(f"size must be [width, height], got {value!r}", path=path, field=field)
    vals = list(value)
    if len(vals) != 2:
        raise CalibrationError(f"size must be [width, height], got {value!r}", path=path, field=field)
    out = []
    for v in vals:
        if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
            raise CalibrationError(f"size must hold numbers, got {value!r}", path=path, field=field)
        if not math.isfinite(float(v)) or float(v) != int(v) or not 0 < int(v) <= MAX_IMAGE_SIDE_PX:
            raise CalibrationError(f"size must be whole numbers in 1..{MAX_IMAGE_SIDE_PX}, got {value!r}",
                                   path=path, field=field)
        out.append(int(v))
    return out[0], out[1]


def _numeric(value, path: Path, field: str) -> np.ndarray:
    """A (nested) list of numbers -> float64 array; rejects strings, bools, ragged lists."""
    def check(v) -> None:
        if isinstance(v, (list, tuple)):
            for x in v:
                check(x)
        elif isinstance(v, bool) or not isinstance(v, (int, float)):
            raise CalibrationError(f"must hold numbers, got {v!r}", path=path, field=field)

    check(value)
    try:
        return np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        raise CalibrationError(f"must be a regular array of numbers, got {value!r}", path=path, field=field) from None


def _check_magnitude(arr: np.ndarray, limit: float, unit: str, path: Path, field: str, what: str) -> None:
    """CalibrationError unless every entry of ``arr`` (finite) is at most ``limit`` (in ``unit``) in absolute value."""
    worst = float(np.max(np.abs(arr), initial=0.0))
    if worst > limit:
        raise CalibrationError(f"{what} entries must be at most {limit:g} {unit} in absolute value, got {worst:g}",
                               path=path, field=field)


def _check_rig_span(cams: dict[str, Camera], path: Path, fields: dict[str, str]) -> None:
    """CalibrationError when two cameras' centres are more than ``MAX_RIG_SPAN_M`` apart (the
    translations are not in metres: millimetres put a rig of metres kilometres apart). ``fields``:
    each camera's translation field, for the message."""
    names = list(cams)
    if len(names) < 2:
        return
    centres = np.array([cams[n].center for n in names])
    d = np.linalg.norm(centres[:, None] - centres[None], axis=-1)
    i, j = np.unravel_index(int(np.argmax(d)), d.shape)
    if d[i, j] <= MAX_RIG_SPAN_M:
        return
    hint = (f"; in millimetres? they would be {d[i, j] / 1000.0:.2f} m apart"
            if d[i, j] / 1000.0 <= MAX_RIG_SPAN_M else "")
    a, b = sorted((names[i], names[j]))
    raise CalibrationError(f"cameras {a} and {b} are {d[i, j]:.0f} m apart (at most {MAX_RIG_SPAN_M:g} m for one "
                           f"person's rig): translations must be in metres{hint}", path=path, field=fields[b])


def load_toml_calibration(path: str | Path) -> dict[str, Camera]:
    """Read a Pose2Sim/anipose calibration TOML; returns cameras keyed by their ``name``.

    Raises
    ------
    CalibrationError
        The file is missing, unreadable, truncated, or a table lacks a key / holds a bad value
        (wrong type, NaN, inf, implausibly large, non-rotation, fisheye); the message names the file
        and table.key.
    """
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise CalibrationError("file not found", path=path) from None
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError, ValueError) as exc:
        raise CalibrationError(f"cannot read TOML ({exc})", path=path) from None
    cams: dict[str, Camera] = {}
    fields: dict[str, str] = {}
    for key, table in data.items():
        if key == "metadata" or not isinstance(table, dict):
            continue
        for k in _TOML_KEYS:
            if k not in table:
                raise CalibrationError(f"missing key '{k}'", path=path, field=key)
        raw_name = table.get("name", key)
        if not isinstance(raw_name, str) or not raw_name.strip():
            raise CalibrationError(f"name must be a non-empty string, got {raw_name!r}", path=path, field=f"{key}.name")
        name = raw_name.strip()
        if table.get("fisheye", False) is True:
            raise CalibrationError("fisheye cameras are not supported", path=path, field=f"{key}.fisheye")
        size = _parse_size(table["size"], path, f"{key}.size")
        arrays = {k: _numeric(table[k], path, f"{key}.{k}")
                  for k in ("matrix", "distortions", "rotation", "translation")}
        for k, arr in arrays.items():
            if not np.all(np.isfinite(arr)):
                raise CalibrationError("must be finite (no NaN or inf)", path=path, field=f"{key}.{k}")
        for k, limit, unit in (("matrix", MAX_INTRINSIC_PX, "px"), ("rotation", MAX_ROTATION_RAD, "rad"),
                               ("translation", MAX_TRANSLATION_M, "m")):
            _check_magnitude(arrays[k], limit, unit, path, f"{key}.{k}", f"camera {name} {k}")
        try:
            cam = Camera.from_rodrigues(name, arrays["matrix"], arrays["distortions"], arrays["rotation"],
                                        arrays["translation"], size)
        except _BAD_VALUE as exc:   # the camera's own check names the array it refused
            bad = next((k for k in ("distortions", "rotation", "matrix") if f" {k} " in str(exc)), None)
            raise CalibrationError(str(exc), path=path, field=f"{key}.{bad}" if bad else key) from None
        if name in cams:
            raise CalibrationError(f"duplicate camera name {name!r}", path=path, field=f"{key}.name")
        cams[name] = cam
        fields[name] = f"{key}.translation"
    if not cams:
        raise CalibrationError("no camera tables found", path=path)
    _check_rig_span(cams, path, fields)
    return cams


def save_toml_calibration(path: str | Path, cameras: Sequence[Camera]) -> None:
    """Write cameras in the Pose2Sim/anipose TOML schema (readable by aniposelib and Pose2Sim)."""
    def fmt(v) -> str:
        arr = np.asarray(v, dtype=np.float64)
        if arr.ndim == 2:
            return "[ " + ", ".join(fmt(r) for r in arr) + " ]"
        return "[ " + ", ".join(repr(float(x)) for x in arr) + " ]"

    lines = []
    for i, cam in enumerate(cameras):
        lines += [f"[cam_{i + 1:02d}]", f'name = "{cam.name}"', f"size = [ {cam.size_wh[0]}, {cam.size_wh[1]} ]",
                  f"matrix = {fmt(cam.K)}", f"distortions = {fmt(cam.dist[:4])}",
                  f"rotation = {fmt(cam.rvec)}", f"translation = {fmt(cam.t)}", "fisheye = false", ""]
    lines += ["[metadata]", "adjusted = false", "error = 0.0", ""]
    Path(path).write_text("\n".join(lines), encoding="utf-8")


# --------------------------------------------------------------------------- OpenCV stereo

def _fs_mat(fs: cv2.FileStorage, key: str, path: Path) -> np.ndarray | None:
    node = fs.getNode(key)
    if node.empty() or node.isNone():
        return None
    if node.isSeq():
        items = [node.at(i) for i in range(node.size())]
        if not all(it.isReal() or it.isInt() for it in items):
            raise CalibrationError("must be a list of numbers", path=path, field=key)
        return np.asarray([it.real() for it in items], dtype=np.float64)
    if node.isReal() or node.isInt():
        return np.asarray([node.real()], dtype=np.float64)
    mat = node.mat()
    if mat is None:
        raise CalibrationError("is not a matrix", path=path, field=key)
    return np.asarray(mat, dtype=np.float64)


def _opencv_size(fs: cv2.FileStorage, path: Path) -> tuple[tuple[int, int] | None, str]:
    for key in ("image_size", "imageSize", "size", "img_size"):
        arr = _fs_mat(fs, key, path)
        if arr is not None:
            return _parse_size(arr.ravel().tolist(), path, key), key
    w = _fs_mat(fs, "image_width", path)
    h = _fs_mat(fs, "image_height", path)
    if w is not None and h is not None:
        return _parse_size([float(w.ravel()[0]), float(h.ravel()[0])], path, "image_width"), "image_width"
    return None, ""


def load_opencv_stereo(path: str | Path, names: Sequence[str] = ("left", "right")) -> dict[str, Camera]:
    """Read OpenCV ``stereoCalibrate`` output (YAML/XML via ``cv2.FileStorage``).

    Parameters
    ----------
    path : file with ``K1, D1, K2, D2, R, T`` (optional image size, see the module docstring).
    names : the two camera names, first (world origin) then second.

    Returns
    -------
    {names[0]: Camera at the world origin, names[1]: Camera with R, T}; T in metres.
    Without an image size in the file, the size is guessed as (2 cx, 2 cy) and a warning logged.
    """
    path = Path(path)
    names = tuple(str(n) for n in names)
    if len(names) != 2 or names[0] == names[1] or not all(names):
        raise CalibrationError(f"need two different camera names, got {names!r}", path=path)
    if not path.is_file():
        raise CalibrationError("file not found", path=path)
    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ | cv2.FILE_STORAGE_FORMAT_AUTO)
    except (cv2.error, SystemError) as exc:  # the binding wraps cv2.error in a SystemError
        cause = exc.__cause__ if exc.__cause__ is not None else exc
        text = (str(cause).strip().splitlines() or ["invalid file"])[-1]
        raise CalibrationError(f"cannot parse as OpenCV YAML/XML ({text})", path=path) from None
    try:
        if not fs.isOpened():
            raise CalibrationError("cannot open as an OpenCV FileStorage file", path=path)
        try:
            mats = {k: _fs_mat(fs, k, path) for k in ("K1", "D1", "K2", "D2", "R", "T")}
            size, size_key = _opencv_size(fs, path)
        except (cv2.error, SystemError) as exc:
            raise CalibrationError(f"unreadable value ({(str(exc).strip().splitlines() or ['?'])[-1]})",
                                   path=path) from None
    finally:
        fs.release()
    for k, v in mats.items():
        if v is None:
            raise CalibrationError(f"missing key '{k}'", path=path, field=k)
        if not np.all(np.isfinite(v)):
            raise CalibrationError("must be finite (no NaN or inf)", path=path, field=k)
    K1, K2 = mats["K1"], mats["K2"]
    if size is None:
        try:
            size = _parse_size([round(2 * float(K1.ravel()[2])), round(2 * float(K1.ravel()[5]))], path, "K1")
        except (IndexError, CalibrationError):
            raise CalibrationError("no image size and K1 gives none", path=path, field="image_size") from None
        log.warning("%s: no image size; guessed %dx%d from the principal point", path, *size)
    for k, limit, unit, what in (("K1", MAX_INTRINSIC_PX, "px", f"camera {names[0]} matrix"),
                                 ("K2", MAX_INTRINSIC_PX, "px", f"camera {names[1]} matrix"),
                                 ("T", MAX_TRANSLATION_M, "m", f"camera {names[1]} translation")):
        _check_magnitude(mats[k], limit, unit, path, k, what)
    R = mats["R"]
    if R.size == 3:  # a Rodrigues vector (a matrix is checked by Camera: "not a rotation matrix")
        _check_magnitude(R, MAX_ROTATION_RAD, "rad", path, "R", f"camera {names[1]} rotation")
        try:
            R = cv2.Rodrigues(R.reshape(3))[0]
        except cv2.error as exc:
            raise CalibrationError(f"bad rotation vector ({exc})", path=path, field="R") from None
    cams: dict[str, Camera] = {}
    for name, K, D, Rm, t, fld in ((names[0], K1, mats["D1"], np.eye(3), np.zeros(3), "K1/D1"),
                                   (names[1], K2, mats["D2"], R, mats["T"].ravel(), "K2/D2/R/T")):
        try:
            cams[name] = Camera(name, K.reshape(3, 3) if K.size == 9 else K, D.ravel(),
                                Rm.reshape(3, 3) if Rm.size == 9 else Rm, t, size)
        except _BAD_VALUE as exc:
            raise CalibrationError(str(exc), path=path, field=fld) from None
    _check_rig_span(cams, path, {names[0]: "T", names[1]: "T"})
    log.debug("%s: read stereo pair %s (size from %s)", path, names, size_key or "principal point")
    return cams


def save_opencv_stereo(path: str | Path, first: Camera, second: Camera) -> None:
    """Write a pair in the ``load_opencv_stereo`` layout; ``first`` must sit at the world origin.

    R, T written are the second camera's world -> camera transform (= first -> second).
    """
    if not (np.allclose(first.R, np.eye(3)) and np.allclose(first.t, 0.0)):
        raise InputError(f"camera {first.name} must be at the world origin to write a stereo file")
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    try:
        fs.write("image_size", np.array(first.size_wh, dtype=np.float64).reshape(1, 2))
        fs.write("K1", first.K)
        fs.write("D1", first.dist.reshape(1, -1))
        fs.write("K2", second.K)
        fs.write("D2", second.dist.reshape(1, -1))
        fs.write("R", second.R)
        fs.write("T", second.t.reshape(3, 1))
    finally:
        fs.release()


def load_calibration(path: str | Path, names: Sequence[str] | None = None) -> dict[str, Camera]:
    """Load any supported calibration file, dispatching on its extension.

    ``.toml``: Pose2Sim/anipose (``names`` ignored). ``.yml/.yaml/.xml``: OpenCV stereo, the
    cameras named ``names`` (default ``("left", "right")``).
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix in TOML_SUFFIXES:
        return load_toml_calibration(path)
    if suffix in OPENCV_SUFFIXES:
        return load_opencv_stereo(path, tuple(names) if names else ("left", "right"))
    raise CalibrationError(f"unknown calibration format {suffix or '(no extension)'!r}; expected "
                           f"{', '.join(TOML_SUFFIXES + OPENCV_SUFFIXES)}", path=path)


def check_image_size(camera: Camera, size_wh: tuple[int, int], source: object) -> str | None:
    """Compare a calibration's image size with a video's; log and return a warning, or None.

    A mismatch is not fatal (real data: the shared cam01/cam02 videos are 1080 px wide while
    the calibration says 1088); pixels are used as they are.
    """
    w, h = (int(v) for v in size_wh)
    if (w, h) == tuple(camera.size_wh):
        return None
    msg = (f"{source}: image size {w}x{h} differs from the calibration of {camera.name} "
           f"({camera.size_wh[0]}x{camera.size_wh[1]}); pixels are used as they are")
    log.warning(msg)
    return msg
