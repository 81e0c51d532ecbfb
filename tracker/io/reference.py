"""Ground-truth 3D markers for evaluation: Pose2Sim / OpenSim TRC files.

TRC layout (tab-separated): line 1 ``PathFileType ...``; line 2 header names and line 3 values
of ``DataRate CameraRate NumFrames NumMarkers Units ...``; line 4 ``Frame# Time`` then one
marker name per X, Y, Z triple; line 5 ``X1 Y1 Z1 ...``; data from line 6:
``frame, time, x, y, z, ...`` (empty cells = missing -> NaN). Units ``mm``/``cm`` are
converted to metres.

Axes: Pose2Sim writes Y-up columns; the project's world (the calibration's) is Z-up, with
world = (trc_Z, trc_X, trc_Y) (``axes="pose2sim-yup"``). ``axes="world"`` keeps the columns.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from tracker.errors import KeypointsError, read_text

AXES = ("pose2sim-yup", "world")
_UNIT_SCALE = {"m": 1.0, "cm": 0.01, "mm": 0.001}


def _trc_meta(keys_line: str, values_line: str) -> dict[str, str]:
    """A TRC's lines 2 and 3 (``DataRate``, ``Units``, ... and their values) as key -> value ("" missing)."""
    keys = [s.strip() for s in keys_line.split("\t")]
    vals = [s.strip() for s in values_line.split("\t")]
    out: dict[str, str] = {}
    for i, k in enumerate(keys):   # a repeated key: its first value
        out.setdefault(k, vals[i] if i < len(vals) else "")
    return out


def trc_data_rate(path: str | Path) -> float | None:
    """The ``DataRate`` a TRC file's line 3 declares, Hz (its first three lines read); None when it has
    none or it cannot be read (:func:`load_reference_trc` says why)."""
    try:
        with open(path, encoding="utf-8", errors="replace") as f:
            lines = [f.readline() for _ in range(3)]
        rate = float(_trc_meta(lines[1].rstrip("\r\n"), lines[2].rstrip("\r\n"))["DataRate"])
    except (OSError, ValueError, KeyError):
        return None
    return rate if math.isfinite(rate) and rate > 0 else None


def load_reference_trc(path: str | Path, axes: str = "pose2sim-yup") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Read a TRC file.

    Returns
    -------
    frames : (T,) int, the file's ``Frame#`` column (Pose2Sim numbers from 1).
    names : (M,) str marker names.
    xyz : (T, M, 3) float64 world metres (see ``axes``); NaN = missing.

    Raises
    ------
    KeypointsError naming the file, line and field for a malformed file.
    """
    path = Path(path)
    if axes not in AXES:
        raise KeypointsError(f"unknown axes {axes!r}; expected one of {', '.join(AXES)}", path=path, field="axes")
    text = read_text(path, KeypointsError)
    lines = text.splitlines()
    if len(lines) < 5:
        raise KeypointsError(f"only {len(lines)} lines; a TRC needs a 5-line header", path=path)
    meta = _trc_meta(lines[1], lines[2])
    scale = 1.0
    if "Units" in meta:
        unit = meta["Units"]
        if unit not in _UNIT_SCALE:
            raise KeypointsError(f"line 3: unknown units {unit!r}; expected m, cm or mm", path=path, field="Units")
        scale = _UNIT_SCALE[unit]
    head = lines[3].split("\t")
    if len(head) < 3 or head[0].strip() != "Frame#":
        raise KeypointsError("line 4 must start with Frame#, Time, then marker names", path=path, field="Frame#")
    names = [h.strip() for h in head[2:] if h.strip()]
    if not names:
        raise KeypointsError("line 4 names no markers", path=path, field="markers")
    if len(set(names)) != len(names):
        raise KeypointsError("line 4 repeats a marker name", path=path, field="markers")
    M = len(names)
    frames: list[int] = []
    rows: list[list[float]] = []
    for ln, line in enumerate(lines[5:], start=6):
        if not line.strip():
            continue
        cells = line.split("\t")
        if len(cells) < 2 + 3 * M:
            cells = cells + [""] * (2 + 3 * M - len(cells))  # trailing missing markers
        if len(cells) > 2 + 3 * M and any(c.strip() for c in cells[2 + 3 * M:]):
            raise KeypointsError(f"line {ln}: {len(cells)} cells, expected {2 + 3 * M}", path=path, field="row")
        try:
            fr = float(cells[0])
            if not math.isfinite(fr) or fr != int(fr):
                raise ValueError
            frames.append(int(fr))
        except (ValueError, OverflowError):
            raise KeypointsError(f"line {ln}: frame must be an integer, got {cells[0]!r}", path=path,
                                 field="Frame#") from None
        vals = []
        for k, c in enumerate(cells[2:2 + 3 * M]):
            s = c.strip()
            try:
                v = float(s) if s else math.nan
            except ValueError:
                raise KeypointsError(f"line {ln}: not a number {c!r}", path=path,
                                     field=f"{names[k // 3]}.{'XYZ'[k % 3]}") from None
            if math.isinf(v):
                raise KeypointsError(f"line {ln}: infinite value", path=path, field=f"{names[k // 3]}.{'XYZ'[k % 3]}")
            vals.append(v)
        rows.append(vals)
    if not rows:
        raise KeypointsError("no data rows (data start on line 6)", path=path)
    xyz = np.asarray(rows, dtype=np.float64).reshape(len(rows), M, 3) * scale
    if axes == "pose2sim-yup":
        xyz = xyz[..., [2, 0, 1]]  # world = (trc_Z, trc_X, trc_Y)
    return np.asarray(frames, dtype=np.int64), np.asarray(names), xyz
