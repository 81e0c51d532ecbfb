"""Calibration files -> Camera objects.

Formats
- Pose2Sim/anipose TOML: tables ``[cam_NN]`` (any name; ``metadata`` is skipped) with keys
  ``name``, ``size`` [w, h], ``matrix`` (3x3), ``distortions`` (k1, k2, p1, p2), ``rotation``
  (Rodrigues, world -> camera), ``translation`` (metres, world -> camera).
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Sequence

import numpy as np

from tracker.camera import Camera
from tracker.errors import CalibrationError, InputError

_TOML_KEYS = ("size", "matrix", "distortions", "rotation", "translation")


def load_toml_calibration(path: str | Path) -> dict[str, Camera]:
    """Read a Pose2Sim/anipose calibration TOML; returns cameras keyed by their ``name``."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise CalibrationError("file not found", path=path) from None
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise CalibrationError(f"cannot read TOML ({exc})", path=path) from None
    cams: dict[str, Camera] = {}
    for key, table in data.items():
        if key == "metadata" or not isinstance(table, dict):
            continue
        for k in _TOML_KEYS:
            if k not in table:
                raise CalibrationError(f"missing key '{k}'", path=path, field=key)
        name = str(table.get("name", key))
        try:
            size = [int(v) for v in table["size"]]
            if len(size) != 2 or min(size) <= 0:
                raise InputError(f"size must be [width, height] > 0, got {table['size']!r}")
            cam = Camera.from_rodrigues(name, table["matrix"], table["distortions"], table["rotation"],
                                        table["translation"], tuple(size))
        except (InputError, TypeError, ValueError) as exc:
            raise CalibrationError(str(exc), path=path, field=key) from None
        cams[name] = cam
    if not cams:
        raise CalibrationError("no camera tables found", path=path)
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
